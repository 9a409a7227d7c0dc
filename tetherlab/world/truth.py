"""The truth row, pure: every body's true numbers at one step in messages.Truth's order (per
UAV position, velocity, quaternion, body rates, tension, collective thrust; then the
payload's position and velocity and the wind at it), written into one array by one compiled
call. The world makes a row at every truth step, for the bus and truth.csv."""

from __future__ import annotations

import numpy as np
from numba import njit

PER_UAV = 3 + 3 + 4 + 3 + 1 + 1
TAIL = 3 + 3 + 3


def row_length(n: int) -> int:
    return n * PER_UAV + TAIL


@njit(cache=True)
def values_into(
    pos, vel, quat, omega, rotor_speed, thrust_max_n, tension, payload_pos, payload_vel, wind, out
):
    """messages.Truth.values() of these numbers, into `out`; the thrust is each rotor's
    thrust_max_n times its speed squared, summed over the four in their order."""
    n = pos.shape[0]
    for i in range(n):
        o = i * PER_UAV
        for a in range(3):
            out[o + a] = pos[i, a]
            out[o + 3 + a] = vel[i, a]
            out[o + 10 + a] = omega[i, a]
        for a in range(4):
            out[o + 6 + a] = quat[i, a]
        out[o + 13] = tension[i]
        thrust = 0.0
        for r in range(4):
            thrust += thrust_max_n[i] * (rotor_speed[i, r] * rotor_speed[i, r])
        out[o + 14] = thrust
    o = n * PER_UAV
    for a in range(3):
        out[o + a] = payload_pos[a]
        out[o + 3 + a] = payload_vel[a]
        out[o + 6 + a] = wind[a]


def compile_kernels() -> None:
    z3, z4 = np.zeros((1, 3)), np.zeros((1, 4))
    values_into(z3, z3, z4, z3, z4, np.ones(1), np.zeros(1), np.zeros(3), np.zeros(3), np.zeros(3),
                np.zeros(row_length(1)))  # fmt: skip
