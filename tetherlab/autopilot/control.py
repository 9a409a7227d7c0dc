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

from dataclasses import dataclass, field

import numpy as np

G = 9.81


def wrap_pi(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def limit_tilt(acc_enu: np.ndarray, max_tilt_rad: float) -> np.ndarray:
    """Scale the horizontal part of a commanded acceleration so the thrust vector
    a - g stays within max_tilt of the vertical (vertical part kept, and kept above -g)."""
    a = np.array(acc_enu, dtype=float)
    up = max(a[2] + G, 0.1 * G)
    a[2] = up - G
    h = np.hypot(a[0], a[1])
    hmax = up * np.tan(max_tilt_rad)
    if h > hmax:
        a[:2] *= hmax / h
    return a


def thrust_and_attitude(acc_enu: np.ndarray, yaw_rad: float, mass_kg: float):
    """Eq. 27: (f_d in N, roll_d, pitch_d in rad) making f R e3 = m (a - g)."""
    ux, uy, uz = mass_kg * acc_enu[0], mass_kg * acc_enu[1], mass_kg * (acc_enu[2] + G)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    pitch = np.arctan2(ux * c + uy * s, uz)
    roll = np.arctan2((ux * s - uy * c) * np.cos(pitch), uz)
    thrust = uz / (np.cos(roll) * np.cos(pitch))
    return float(thrust), float(roll), float(pitch)


def attitude_torques(
    euler, euler_d, rates, inertia, k3, k4, euler_dd=(0.0, 0.0, 0.0), rates_d=(0.0, 0.0, 0.0)
) -> np.ndarray:
    """Eq. 38 (corrected, see module doc): body torques in N m."""
    e = np.asarray(euler, float) - np.asarray(euler_d, float)
    e[2] = wrap_pi(e[2])
    de = np.asarray(rates, float) - np.asarray(rates_d, float)
    p, q, r = rates
    ix, iy, iz = inertia
    k3 = np.asarray(k3, float)
    k4 = np.asarray(k4, float)
    dd = np.asarray(euler_dd, float)
    return np.array(
        [
            -q * r * (iy - iz) + ix * (dd[0] - k3[0] * de[0] - k4[0] * e[0]),
            -p * r * (iz - ix) + iy * (dd[1] - k3[1] * de[1] - k4[1] * e[1]),
            -p * q * (ix - iy) + iz * (dd[2] - k3[2] * de[2] - k4[2] * e[2]),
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
        v = np.asarray(vel_ff, float) + np.array([self.kp_xy, self.kp_xy, self.kp_z]) * (
            np.asarray(pos_sp, float) - pos
        )
        h = np.hypot(v[0], v[1])
        if h > self.v_xy_max:
            v[:2] *= self.v_xy_max / h
        v[2] = np.clip(v[2], -self.v_dn_max, self.v_up_max)
        return v

    def acceleration_setpoint(self, vel, vel_sp, acc_ff, dt: float) -> np.ndarray:
        err = np.asarray(vel_sp, float) - vel
        ki = np.array([self.ki_xy, self.ki_xy, self.ki_z])
        self.integ = np.clip(self.integ + ki * err * dt, -4.0, 4.0)  # anti-windup, m/s²
        a = (
            np.asarray(acc_ff, float)
            + np.array([self.kv_xy, self.kv_xy, self.kv_z]) * err
            + self.integ
        )
        h = np.hypot(a[0], a[1])
        if h > self.a_xy_max:
            a[:2] *= self.a_xy_max / h
        return a
