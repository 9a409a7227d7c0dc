"""The autopilot's state estimate, from the world's sensor streams only (never truth).

Attitude: a Mahony complementary filter on the gyro, corrected toward (a) the measured
specific-force direction against the expected one, R^T (â + g e3) with â the low-passed
derivative of the velocity estimate (a GNSS-aided AHRS: it stays right while the UAV
accelerates and while a tether pulls it), (b) the magnetometer for yaw, and (c) a motion-capture
attitude when one is available. An integral term estimates the gyro bias.

Position and velocity: a linear Kalman filter (filterpy) with state [p, v] in ENU, predicted
with the world-frame acceleration R f + g from each IMU sample and corrected by each GNSS or
motion-capture position (and GNSS velocity). The estimate is healthy while a position
measurement arrived within EK_LOSS_S.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from ..bus import messages as m
from ..frames import euler_from_quat, quat_to_rot
from ..world.sensors import EARTH_FIELD_ENU_GAUSS

E3 = np.array([0.0, 0.0, 1.0])
G = 9.81


def _rot(q) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _cross(a, b) -> np.ndarray:
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


@dataclass
class Estimate:
    t_s: float
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    quat: np.ndarray  # body FLU -> ENU
    rates_flu_rad_s: np.ndarray  # gyro, bias removed
    healthy: bool  # position valid
    attitude_ok: bool
    last_fix_type: int

    @property
    def euler(self) -> tuple[float, float, float]:
        return euler_from_quat(self.quat)


class Estimator:
    def __init__(self, params):
        self.params = params
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.gyro_bias = np.zeros(3)
        self.rates = np.zeros(3)
        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        self.kf.x = np.zeros(6)
        self.kf.P = np.diag([100.0] * 3 + [10.0] * 3)
        self.kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self.kf_vel_h = np.hstack([np.zeros((3, 3)), np.eye(3)])
        self.acc_world_lp = np.zeros(3)
        self.prev_vel = np.zeros(3)
        self.t_imu: float | None = None
        self.t_pos: float | None = None
        self.have_pos = False
        self.fix_type = 0
        self.imu_count = 0
        self._dt_cache = None

    # ---- inputs -------------------------------------------------------------------------

    def on_imu(self, msg: m.Imu, t_s: float) -> None:
        if self.t_imu is None:
            # level from the first sample that looks like rest (|f| within 20 % of g): a
            # landed UAV's first samples can read free fall while its gear settles
            f = np.asarray(msg.accel_flu_m_s2, float)
            if abs(math.sqrt(f @ f) - G) > 0.2 * G:
                return
            self.t_imu = t_s
            self._init_attitude(msg)
            return
        dt = t_s - self.t_imu
        self.t_imu = t_s
        if dt <= 0:
            return
        self.imu_count += 1
        p = self.params
        gyro = np.asarray(msg.gyro_flu_rad_s) - self.gyro_bias
        R = _rot(self.q)
        # Mahony correction: measured vs expected specific-force direction, R^T (â + g e3)
        f_exp = R.T @ (self.acc_world_lp + G * E3)
        f_meas = np.asarray(msg.accel_flu_m_s2)
        nf, ne = math.sqrt(f_meas @ f_meas), math.sqrt(f_exp @ f_exp)
        err = _cross(f_meas / nf, f_exp / ne) if nf > 0.5 * G and ne > 0.5 * G else np.zeros(3)
        mag_w = R @ np.asarray(msg.mag_flu_gauss)
        if abs(mag_w[0]) + abs(mag_w[1]) > 1e-6:
            # yaw only: the angle δ from the reference field to the measured one, both
            # horizontal in the world; undo it as a world rotation about z.
            ref = EARTH_FIELD_ENU_GAUSS
            delta = math.atan2(
                ref[0] * mag_w[1] - ref[1] * mag_w[0], ref[0] * mag_w[0] + ref[1] * mag_w[1]
            )
            err = err - delta * R[2]  # R^T (-δ e3) = -δ (third row of R)
        self.gyro_bias -= p["AHRS_KI"] * err * dt
        self.rates = gyro
        self._integrate(gyro + p["AHRS_KP"] * err, dt)
        # position filter: predict with the world acceleration R f - g e3
        acc_w = _rot(self.q) @ f_meas - G * E3
        if self._dt_cache != dt:
            self._dt_cache = dt
            F = np.eye(6)
            F[:3, 3:] = np.eye(3) * dt
            B = np.vstack([np.eye(3) * 0.5 * dt * dt, np.eye(3) * dt])
            self.kf.F, self.kf.B = F, B
            self._bbt = B @ B.T
        self.kf.Q = self._bbt * p["EK_ACC_NOISE"] ** 2
        self.kf.predict(u=acc_w)
        # low-passed acceleration of the estimated velocity (tau 0.5 s) for the AHRS reference
        vel = self.kf.x[3:6]
        a_est = (vel - self.prev_vel) / dt
        self.prev_vel = vel.copy()
        self.acc_world_lp += dt / (0.5 + dt) * (np.clip(a_est, -20, 20) - self.acc_world_lp)

    def _init_attitude(self, msg: m.Imu) -> None:
        """Level from the accelerometer, heading from the magnetometer (at rest)."""
        f = np.asarray(msg.accel_flu_m_s2, float)
        up_b = f / max(np.linalg.norm(f), 1e-9)
        roll = np.arctan2(up_b[1], up_b[2])
        pitch = np.arctan2(-up_b[0], np.hypot(up_b[1], up_b[2]))
        from ..frames import quat_from_euler

        q0 = quat_from_euler(roll, pitch, 0.0)
        mag_w = quat_to_rot(q0) @ np.asarray(msg.mag_flu_gauss, float)
        ref = EARTH_FIELD_ENU_GAUSS
        yaw = np.arctan2(ref[1], ref[0]) - np.arctan2(mag_w[1], mag_w[0])
        self.q = quat_from_euler(roll, pitch, yaw)

    def _integrate(self, w: np.ndarray, dt: float) -> None:
        wn = math.sqrt(w @ w)
        if wn > 0:
            half = 0.5 * wn * dt
            sn = math.sin(half) / wn
            q = _quat_mul(self.q, (math.cos(half), w[0] * sn, w[1] * sn, w[2] * sn))
            self.q = q / math.sqrt(q @ q)

    def on_position(
        self,
        pos_enu,
        t_s: float,
        sigma_h: float,
        sigma_v: float,
        vel_enu=None,
        vel_sigma: float = 0.1,
        fix_type: int = m.FIX_3D,
        quat=None,
    ) -> None:
        self.fix_type = fix_type
        if fix_type < m.FIX_3D:
            return
        R = np.diag([max(sigma_h, 1e-3) ** 2] * 2 + [max(sigma_v, 1e-3) ** 2])
        if not self.have_pos:
            self.kf.x[:3] = pos_enu
            self.kf.P[:3, :3] = R
            self.have_pos = True
        else:
            self.kf.update(np.asarray(pos_enu, float), R=R)
        if vel_enu is not None:
            self.kf.update(np.asarray(vel_enu, float), R=np.eye(3) * vel_sigma**2, H=self.kf_vel_h)
        if quat is not None:
            # motion capture attitude: pull the estimate toward it (complementary, 1/s gain)
            qe = _quat_mul(np.array([self.q[0], *-self.q[1:]]), np.asarray(quat, float))
            if qe[0] < 0:
                qe = -qe
            self._integrate(2.0 * qe[1:] * 5.0, 0.1)
        self.t_pos = t_s

    # ---- output -------------------------------------------------------------------------

    def estimate(self, t_s: float) -> Estimate:
        healthy = (
            self.have_pos
            and self.t_pos is not None
            and t_s - self.t_pos <= self.params["EK_LOSS_S"]
        )
        return Estimate(
            t_s,
            self.kf.x[:3].copy(),
            self.kf.x[3:6].copy(),
            self.q.copy(),
            self.rates.copy(),
            bool(healthy),
            self.imu_count > 100,
            self.fix_type,
        )
