"""Flight control laws, pure functions (no I/O). World ENU, body FLU, Euler Z-Y-X.

- thrust_and_attitude: the paper's eq. 27, from a commanded acceleration to thrust and
  desired roll and pitch.
- attitude_torques: the paper's eq. 38 with its typos fixed: u_2i uses the roll
  acceleration φ̈_d (the paper writes θ̈_d), and we return body torques (the paper's l u_2i,
  l u_3i, u_4i) rather than rotor force differences. Euler rates are taken as body rates (the
  small-angle form under which eq. 26 holds).
- PositionLoop: position -> velocity (P) -> acceleration (PI) with feed-forwards and limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

G = 9.81


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


# These run every control frame of every UAV on 3-vectors: scalar math, not numpy (whose
# per-call overhead on three numbers was most of a frame's control cost).


def limit_tilt(acc_enu, max_tilt_rad: float) -> np.ndarray:
    """Scale the horizontal part of a commanded acceleration so the thrust vector
    a - g stays within max_tilt of the vertical (vertical part kept, and kept above -g)."""
    ax, ay, az = float(acc_enu[0]), float(acc_enu[1]), float(acc_enu[2])
    up = max(az + G, 0.1 * G)
    h = math.hypot(ax, ay)
    hmax = up * math.tan(max_tilt_rad)
    if h > hmax:
        ax, ay = ax * hmax / h, ay * hmax / h
    return np.array([ax, ay, up - G])


def thrust_and_attitude(acc_enu, yaw_rad: float, mass_kg: float):
    """Eq. 27: (f_d in N, roll_d, pitch_d in rad) making f R e3 = m (a - g)."""
    ux, uy, uz = mass_kg * acc_enu[0], mass_kg * acc_enu[1], mass_kg * (acc_enu[2] + G)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    pitch = math.atan2(ux * c + uy * s, uz)
    roll = math.atan2((ux * s - uy * c) * math.cos(pitch), uz)
    thrust = uz / (math.cos(roll) * math.cos(pitch))
    return float(thrust), float(roll), float(pitch)


def attitude_torques(
    euler, euler_d, rates, inertia, k3, k4, euler_dd=(0.0, 0.0, 0.0), rates_d=(0.0, 0.0, 0.0)
) -> np.ndarray:
    """Eq. 38 (corrected, see module doc): body torques in N m."""
    e0, e1 = euler[0] - euler_d[0], euler[1] - euler_d[1]
    e2 = wrap_pi(float(euler[2] - euler_d[2]))
    p, q, r = float(rates[0]), float(rates[1]), float(rates[2])
    de0, de1, de2 = p - rates_d[0], q - rates_d[1], r - rates_d[2]
    ix, iy, iz = inertia
    return np.array(
        [
            -q * r * (iy - iz) + ix * (euler_dd[0] - k3[0] * de0 - k4[0] * e0),
            -p * r * (iz - ix) + iy * (euler_dd[1] - k3[1] * de1 - k4[1] * e1),
            -p * q * (ix - iy) + iz * (euler_dd[2] - k3[2] * de2 - k4[2] * e2),
        ]
    )


@dataclass
class PositionLoop:
    """P on position, PI on velocity, feed-forward of velocity and acceleration. Gains and
    limits from the parameter table (set_gains)."""

    kp_xy: float = 1.2
    kv_xy: float = 2.5
    ki_xy: float = 0.8
    kp_z: float = 1.5
    kv_z: float = 4.0
    ki_z: float = 2.0
    v_xy_max: float = 5.0
    v_up_max: float = 1.5
    v_dn_max: float = 1.0
    a_xy_max: float = 5.0
    integ: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def reset(self) -> None:
        self.integ[:] = 0.0

    def velocity_setpoint(self, pos, pos_sp, vel_ff) -> np.ndarray:
        k = (self.kp_xy, self.kp_xy, self.kp_z)
        v = [float(vel_ff[i]) + k[i] * (float(pos_sp[i]) - float(pos[i])) for i in range(3)]
        h = math.hypot(v[0], v[1])
        if h > self.v_xy_max:
            v[0], v[1] = v[0] * self.v_xy_max / h, v[1] * self.v_xy_max / h
        v[2] = min(max(v[2], -self.v_dn_max), self.v_up_max)
        return np.array(v)

    def acceleration_setpoint(self, vel, vel_sp, acc_ff, dt: float) -> np.ndarray:
        ki = (self.ki_xy, self.ki_xy, self.ki_z)
        kv = (self.kv_xy, self.kv_xy, self.kv_z)
        integ, a = self.integ, [0.0, 0.0, 0.0]
        for i in range(3):
            err = float(vel_sp[i]) - float(vel[i])
            integ[i] = min(max(integ[i] + ki[i] * err * dt, -4.0), 4.0)  # anti-windup, m/s²
            a[i] = float(acc_ff[i]) + kv[i] * err + integ[i]
        h = math.hypot(a[0], a[1])
        if h > self.a_xy_max:
            a[0], a[1] = a[0] * self.a_xy_max / h, a[1] * self.a_xy_max / h
        return np.array(a)
