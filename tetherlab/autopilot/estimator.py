"""The autopilot's state estimate, from the world's sensor streams only (never truth).

Attitude: a Mahony complementary filter on the gyro, corrected toward (a) the measured
specific-force direction against the expected one, R^T (â + g e3) with â the low-passed
derivative of the velocity estimate (a GNSS-aided AHRS: it stays right while the UAV
accelerates and while a tether pulls it), (b) the magnetometer for yaw, and (c) a motion-capture
attitude when one is available. An integral term estimates the gyro bias.

Position and velocity: a linear Kalman filter with state [p, v] in ENU, predicted with the
world-frame acceleration R f - g e3 from each IMU sample and corrected by each GNSS or
motion-capture position (and GNSS velocity), the covariance in Joseph form. The estimate is
healthy while a position measurement arrived within EK_LOSS_S.

Every IMU sample of every UAV goes through `_imu_step` (200 Hz each), so that step and the
measurement update are compiled (numba) and work in place on the estimator's arrays: in
numpy on 3-vectors they were most of a lockstep frame's cost (docs/vehicle-loop.md).
tests/test_estimator.py checks them against filterpy's KalmanFilter and a numpy Mahony step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..bus import messages as m
from ..model.frames import (
    EARTH_FIELD_ENU_GAUSS,
    euler_from_quat,
    quat_from_euler,
    quat_to_rot,
)
from ..model.frames_kernels import quat_to_rot_into
from ..model.tension import GRAVITY_M_S2

G = GRAVITY_M_S2
ACC_LP_TAU_S = 0.5  # the low-pass of the estimated acceleration (AHRS reference)
ACC_LP_CLIP_M_S2 = 20.0
MOTION_CAPTURE_SIGMA_M = 0.001  # what the filter takes a motion-capture position's σ for
GNSS_VELOCITY_SIGMA_M_S = 0.1  # and a GNSS velocity's
FIX_3D = m.FIX_3D  # a fix that positions (GPS_FIX_TYPE), as the kernels read it
ATTITUDE_OK_IMU_SAMPLES = 100  # IMU samples before the attitude estimate counts as settled


@njit(cache=True)
def _quat_mul_into(out, a, b):
    w1, x1, y1, z1 = a[0], a[1], a[2], a[3]
    w2, x2, y2, z2 = b[0], b[1], b[2], b[3]
    out[0] = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    out[1] = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
    out[2] = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
    out[3] = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2


@njit(cache=True)
def _integrate(q, w0, w1, w2, dt):
    """q <- q ⊗ exp(w dt / 2), normalised (body rates w)."""
    wn = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    if wn > 0:
        half = 0.5 * wn * dt
        sn = math.sin(half) / wn
        dq = np.array([math.cos(half), w0 * sn, w1 * sn, w2 * sn])
        out = np.empty(4)
        _quat_mul_into(out, q, dq)
        n = math.sqrt(out[0] ** 2 + out[1] ** 2 + out[2] ** 2 + out[3] ** 2)
        for k in range(4):
            q[k] = out[k] / n


@njit(cache=True)
def _imu_step(
    q, gyro_bias, rates, x, P, acc_lp, prev_vel, gyro, accel, mag, ref, dt, kp, ki, q_acc
):
    """One IMU sample, in place: the Mahony attitude step, then the Kalman predict with the
    world acceleration R f - g e3 (white acceleration noise of density q_acc, m/s^2)."""
    R = np.empty((3, 3))
    quat_to_rot_into(q[0], q[1], q[2], q[3], R)
    # Mahony correction: measured vs expected specific-force direction, R^T (â + g e3)
    a0, a1, a2 = acc_lp[0], acc_lp[1], acc_lp[2] + G
    fe0 = R[0, 0] * a0 + R[1, 0] * a1 + R[2, 0] * a2
    fe1 = R[0, 1] * a0 + R[1, 1] * a1 + R[2, 1] * a2
    fe2 = R[0, 2] * a0 + R[1, 2] * a1 + R[2, 2] * a2
    nf = math.sqrt(accel[0] ** 2 + accel[1] ** 2 + accel[2] ** 2)
    ne = math.sqrt(fe0 * fe0 + fe1 * fe1 + fe2 * fe2)
    e0 = e1 = e2 = 0.0
    if nf > 0.5 * G and ne > 0.5 * G:
        m0, m1, m2 = accel[0] / nf, accel[1] / nf, accel[2] / nf
        x0, x1, x2 = fe0 / ne, fe1 / ne, fe2 / ne
        e0, e1, e2 = m1 * x2 - m2 * x1, m2 * x0 - m0 * x2, m0 * x1 - m1 * x0
    mw0 = R[0, 0] * mag[0] + R[0, 1] * mag[1] + R[0, 2] * mag[2]
    mw1 = R[1, 0] * mag[0] + R[1, 1] * mag[1] + R[1, 2] * mag[2]
    if abs(mw0) + abs(mw1) > 1e-6:
        # yaw only: the angle δ from the reference field to the measured one, both
        # horizontal in the world; undo it as a world rotation about z: R^T (-δ e3)
        delta = math.atan2(ref[0] * mw1 - ref[1] * mw0, ref[0] * mw0 + ref[1] * mw1)
        e0 -= delta * R[2, 0]
        e1 -= delta * R[2, 1]
        e2 -= delta * R[2, 2]
    g0, g1, g2 = gyro[0] - gyro_bias[0], gyro[1] - gyro_bias[1], gyro[2] - gyro_bias[2]
    gyro_bias[0] -= ki * e0 * dt
    gyro_bias[1] -= ki * e1 * dt
    gyro_bias[2] -= ki * e2 * dt
    rates[0], rates[1], rates[2] = g0, g1, g2
    _integrate(q, g0 + kp * e0, g1 + kp * e1, g2 + kp * e2, dt)
    # Kalman predict, per axis k: [p_k, v_k] are coupled, the axes are not (F, Q per axis)
    quat_to_rot_into(q[0], q[1], q[2], q[3], R)
    h = 0.5 * dt * dt
    for k in range(3):
        u = R[k, 0] * accel[0] + R[k, 1] * accel[1] + R[k, 2] * accel[2] - (G if k == 2 else 0.0)
        x[k] += dt * x[k + 3] + h * u
        x[k + 3] += dt * u
    # P <- F P F^T + B B^T q_acc^2, F = [[I, dt I], [0, I]], B = [h I; dt I]
    FP = np.empty((6, 6))
    for i in range(3):
        for j in range(6):
            FP[i, j] = P[i, j] + dt * P[i + 3, j]
            FP[i + 3, j] = P[i + 3, j]
    s2 = q_acc * q_acc
    for i in range(6):
        for j in range(3):
            P[i, j] = FP[i, j] + dt * FP[i, j + 3]
            P[i, j + 3] = FP[i, j + 3]
    for k in range(3):
        P[k, k] += h * h * s2
        P[k, k + 3] += h * dt * s2
        P[k + 3, k] += h * dt * s2
        P[k + 3, k + 3] += dt * dt * s2
    # low-passed acceleration of the estimated velocity, for the AHRS reference
    c = dt / (ACC_LP_TAU_S + dt)
    for k in range(3):
        a = (x[k + 3] - prev_vel[k]) / dt
        a = min(max(a, -ACC_LP_CLIP_M_S2), ACC_LP_CLIP_M_S2)
        prev_vel[k] = x[k + 3]
        acc_lp[k] += c * (a - acc_lp[k])


@njit(cache=True)
def _kf_update(x, P, z, r_diag, first):
    """Kalman update with z measuring x[first:first+3] (noise variances r_diag), Joseph form:
    P <- (I - K H) P (I - K H)^T + K R K^T. Written out: the innovation's covariance S is
    3×3, symmetric and positive definite (P's block plus the noise), and is inverted by its
    adjugate. numba's np.linalg.inv and @ call LAPACK and BLAS, whose overhead on matrices
    this small was most of the update's time and half the estimator's compile
    (docs/vehicle-loop.md)."""
    f = first
    s00, s01, s02 = P[f, f] + r_diag[0], P[f, f + 1], P[f, f + 2]
    s10, s11, s12 = P[f + 1, f], P[f + 1, f + 1] + r_diag[1], P[f + 1, f + 2]
    s20, s21, s22 = P[f + 2, f], P[f + 2, f + 1], P[f + 2, f + 2] + r_diag[2]
    Si = np.empty((3, 3))  # S^-1 = adj(S) / det(S)
    Si[0, 0], Si[0, 1] = s11 * s22 - s12 * s21, s02 * s21 - s01 * s22
    Si[0, 2], Si[1, 0] = s01 * s12 - s02 * s11, s12 * s20 - s10 * s22
    Si[1, 1], Si[1, 2] = s00 * s22 - s02 * s20, s02 * s10 - s00 * s12
    Si[2, 0], Si[2, 1] = s10 * s21 - s11 * s20, s01 * s20 - s00 * s21
    Si[2, 2] = s00 * s11 - s01 * s10
    det = s00 * Si[0, 0] + s01 * Si[1, 0] + s02 * Si[2, 0]
    for i in range(3):
        for j in range(3):
            Si[i, j] /= det
    K = np.empty((6, 3))  # P H^T S^-1
    for i in range(6):
        for j in range(3):
            K[i, j] = P[i, f] * Si[0, j] + P[i, f + 1] * Si[1, j] + P[i, f + 2] * Si[2, j]
    y0, y1, y2 = z[0] - x[f], z[1] - x[f + 1], z[2] - x[f + 2]
    for i in range(6):
        x[i] += K[i, 0] * y0 + K[i, 1] * y1 + K[i, 2] * y2
    A = np.eye(6)  # I - K H
    for i in range(6):
        for j in range(3):
            A[i, f + j] -= K[i, j]
    AP = np.zeros((6, 6))
    for i in range(6):
        for k in range(6):
            a = A[i, k]
            if a != 0.0:
                for j in range(6):
                    AP[i, j] += a * P[k, j]
    for i in range(6):
        for j in range(6):
            v = 0.0
            for k in range(6):
                v += AP[i, k] * A[j, k]
            for k in range(3):
                v += K[i, k] * r_diag[k] * K[j, k]
            P[i, j] = v


_NO_VECTOR = np.zeros(3)
_NO_QUAT = np.array([1.0, 0.0, 0.0, 0.0])


@njit(cache=True)
def _fix_step(x, P, q, use_pos, pos, r_pos, use_vel, vel, vel_var, use_quat, quat):
    """One position fix, in place: the Kalman update with the position (use_pos; variances
    r_pos), then with the velocity (use_vel), then the attitude pulled toward a motion-capture
    one (use_quat: complementary, 5/s over 0.1 s)."""
    if use_pos:
        _kf_update(x, P, pos, r_pos, 0)
    if use_vel:
        _kf_update(x, P, vel, np.full(3, vel_var), 3)
    if use_quat:
        qe = np.empty(4)
        _quat_mul_into(qe, np.array([q[0], -q[1], -q[2], -q[3]]), quat)
        sgn = -1.0 if qe[0] < 0 else 1.0
        _integrate(q, sgn * 10.0 * qe[1], sgn * 10.0 * qe[2], sgn * 10.0 * qe[3], 0.1)


@njit(cache=True)
def _imu_samples(
    idx,
    src,
    t_s,
    q,
    gyro_bias,
    rates,
    x,
    P,
    acc_lp,
    prev_vel,
    t_imu,
    imu_count,
    gains,
    gyro,
    accel,
    mag,
    ref,
    first,
):
    """Estimator row idx[k] takes row src[k] of an IMU sample (every UAV's at once) at
    t_s: the time since its last, then _imu_step with its gains (AHRS_KP, AHRS_KI,
    EK_ACC_NOISE). A row with no sample yet (t_imu NaN) is left for the caller's first
    sample (levelling): their k in first[:count], the count returned."""
    count = 0
    for k in range(idx.size):
        i, j = idx[k], src[k]
        if math.isnan(t_imu[i]):
            first[count] = k
            count += 1
            continue
        dt = t_s - t_imu[i]
        t_imu[i] = t_s
        if dt <= 0:
            continue
        imu_count[i] += 1
        _imu_step(
            q[i], gyro_bias[i], rates[i], x[i], P[i], acc_lp[i], prev_vel[i],
            gyro[j], accel[j], mag[j], ref, dt, gains[i, 0], gains[i, 1], gains[i, 2],
        )  # fmt: skip
    return count


@njit(cache=True)
def _position_samples(
    idx,
    src,
    t_s,
    x,
    P,
    q,
    t_pos,
    have_pos,
    fix_type,
    pos,
    sigma_h,
    sigma_v,
    fix_types,
    use_vel,
    vel,
    vel_var,
    use_quat,
    quat,
):
    """Estimator row idx[k] takes row src[k] of a position sample at t_s (σ, fix type and,
    if used, velocity and attitude per row): nothing without a 3-D fix; the first fix
    starts the filter at its position and variances; then _fix_step."""
    for k in range(idx.size):
        i, j = idx[k], src[k]
        fix_type[i] = fix_types[j]
        if fix_types[j] < FIX_3D:
            continue
        rh, rv = max(sigma_h[j], 1e-3) ** 2, max(sigma_v[j], 1e-3) ** 2
        r_pos = np.array([rh, rh, rv])
        first = not have_pos[i]
        if first:
            for a in range(3):
                x[i, a] = pos[j, a]
                for b in range(3):
                    P[i, a, b] = r_pos[a] if a == b else 0.0
            have_pos[i] = True
        t_pos[i] = t_s
        _fix_step(
            x[i], P[i], q[i], not first, pos[j], r_pos, use_vel, vel[j], vel_var, use_quat,
            quat[j],
        )  # fmt: skip


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the estimator's kernels, on a scratch filter."""
    est = Estimator({"AHRS_KP": 1.0, "AHRS_KI": 0.0, "EK_ACC_NOISE": 1.0, "EK_LOSS_S": 1.0})
    imu = m.Imu(1, 0, np.array([0.0, 0.0, G]), np.zeros(3), EARTH_FIELD_ENU_GAUSS)
    est.on_imu(imu, 0.0)
    est.on_imu(imu, 0.005)
    est.on_position(np.zeros(3), 0.0, 1.0, 1.0, vel_enu=np.zeros(3), quat=est.q.copy())
    est.on_position(np.zeros(3), 0.0, 1.0, 1.0)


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


class EstimatorRows:
    """The filter states of several UAVs' estimators, a row each (the world's hosted
    autopilots; a lone autopilot's is one row): `imu_rows` and `position_rows` step every
    UAV of a sensor's sample in one compiled call. Each Estimator's arrays are views of its
    row."""

    def __init__(self, n: int):
        self.q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        self.gyro_bias = np.zeros((n, 3))
        self.rates = np.zeros((n, 3))
        self.x = np.zeros((n, 6))  # [p, v] ENU
        self.P = np.tile(np.diag([100.0] * 3 + [10.0] * 3), (n, 1, 1))
        self.acc_world_lp = np.zeros((n, 3))
        self.prev_vel = np.zeros((n, 3))
        self.t_imu = np.full(n, np.nan)  # the last IMU sample's time; NaN: none yet
        self.imu_count = np.zeros(n, dtype=np.int64)
        self.t_pos = np.full(n, np.nan)  # the last 3-D fix's; NaN: none yet
        self.have_pos = np.zeros(n, dtype=np.bool_)
        self.fix_type = np.zeros(n, dtype=np.int64)
        self.gains = np.zeros((n, 3))  # AHRS_KP, AHRS_KI, EK_ACC_NOISE (Estimator.set_gains)
        self.first = np.empty(n, dtype=np.int64)  # scratch: rows of a first IMU sample
        # what imu_rows and position_rows hand their kernels, gathered once
        self.imu_args = (
            self.q, self.gyro_bias, self.rates, self.x, self.P, self.acc_world_lp,
            self.prev_vel, self.t_imu, self.imu_count, self.gains,
        )  # fmt: skip
        self.position_args = (self.x, self.P, self.q, self.t_pos, self.have_pos, self.fix_type)


class Estimator:
    def __init__(self, params, rows: EstimatorRows | None = None, row: int = 0):
        self.params = params
        self.rows, self.row = rows or EstimatorRows(1), row
        r = self.rows
        self.q, self.gyro_bias, self.rates = r.q[row], r.gyro_bias[row], r.rates[row]
        self.x, self.P = r.x[row], r.P[row]
        self.acc_world_lp, self.prev_vel = r.acc_world_lp[row], r.prev_vel[row]
        self.set_gains()

    def set_gains(self) -> None:
        """The filter's gains from the parameters (again after a PARAM_SET)."""
        p = self.params
        self.rows.gains[self.row] = (p["AHRS_KP"], p["AHRS_KI"], p["EK_ACC_NOISE"])

    @property
    def t_imu(self) -> float | None:
        t = self.rows.t_imu[self.row]
        return None if math.isnan(t) else float(t)

    @property
    def t_pos(self) -> float | None:
        t = self.rows.t_pos[self.row]
        return None if math.isnan(t) else float(t)

    @property
    def have_pos(self) -> bool:
        return bool(self.rows.have_pos[self.row])

    @property
    def fix_type(self) -> int:
        return int(self.rows.fix_type[self.row])

    @property
    def imu_count(self) -> int:
        return int(self.rows.imu_count[self.row])

    # ---- inputs -------------------------------------------------------------------------

    def on_imu(self, msg: m.Imu, t_s: float) -> None:
        columns = {
            "accel_flu_m_s2": np.asarray(msg.accel_flu_m_s2, float)[None, :],
            "gyro_flu_rad_s": np.asarray(msg.gyro_flu_rad_s, float)[None, :],
            "mag_flu_gauss": np.asarray(msg.mag_flu_gauss, float)[None, :],
        }
        imu_rows([self], self.rows, columns, [0], t_s)

    def first_imu(self, accel: np.ndarray, mag: np.ndarray, t_s: float) -> None:
        """The first IMU sample that looks like rest (|f| within 20 % of g) levels the
        filter (a landed UAV's first samples can read free fall while its gear settles)."""
        if abs(math.sqrt(accel @ accel) - G) > 0.2 * G:
            return
        self.rows.t_imu[self.row] = t_s
        self._init_attitude(accel, mag)

    def _init_attitude(self, f: np.ndarray, mag: np.ndarray) -> None:
        """Level from the accelerometer, heading from the magnetometer (at rest)."""
        up_b = f / max(np.linalg.norm(f), 1e-9)
        roll = np.arctan2(up_b[1], up_b[2])
        pitch = np.arctan2(-up_b[0], np.hypot(up_b[1], up_b[2]))
        q0 = quat_from_euler(roll, pitch, 0.0)
        mag_w = quat_to_rot(q0) @ mag
        ref = EARTH_FIELD_ENU_GAUSS
        yaw = np.arctan2(ref[1], ref[0]) - np.arctan2(mag_w[1], mag_w[0])
        self.q[:] = quat_from_euler(roll, pitch, yaw)  # in place: a view of its row

    def on_position(
        self,
        pos_enu,
        t_s: float,
        sigma_h: float,
        sigma_v: float,
        vel_enu=None,
        vel_sigma: float = GNSS_VELOCITY_SIGMA_M_S,
        fix_type: int = m.FIX_3D,
        quat=None,
    ) -> None:
        one = lambda v: np.asarray(v, float)[None, :]  # noqa: E731 - a row of one sample
        _position_samples(
            np.array([self.row]),
            np.zeros(1, dtype=np.int64),
            t_s,
            self.rows.x,
            self.rows.P,
            self.rows.q,
            self.rows.t_pos,
            self.rows.have_pos,
            self.rows.fix_type,
            one(pos_enu),
            np.array([float(sigma_h)]),
            np.array([float(sigma_v)]),
            np.array([int(fix_type)]),
            vel_enu is not None,
            one(_NO_VECTOR if vel_enu is None else vel_enu),
            float(vel_sigma) ** 2,
            quat is not None,
            one(_NO_QUAT if quat is None else quat),
        )

    # ---- output -------------------------------------------------------------------------

    def estimate(self, t_s: float) -> Estimate:
        r, i = self.rows, self.row
        # no fix yet: t_pos is NaN, and a comparison with NaN is False
        healthy = t_s - float(r.t_pos[i]) <= self.params["EK_LOSS_S"]
        x = self.x
        return Estimate(
            t_s,
            x[:3].copy(),
            x[3:6].copy(),
            self.q.copy(),
            self.rates.copy(),
            healthy,
            int(r.imu_count[i]) > ATTITUDE_OK_IMU_SAMPLES,
            int(r.fix_type[i]),
        )


# ---- every UAV of one sensor's sample at once (the world's hosted autopilots) --------------


def imu_rows(
    estimators: list[Estimator], rows: EstimatorRows, columns, sample_rows, t_s, est_rows=None
):
    """Estimator k (row est_rows[k] of `rows`: by default its own) takes row sample_rows[k]
    of an IMU sample's columns (world/sensors.py Samples) at t_s, all in one compiled call."""
    accel, mag = columns["accel_flu_m_s2"], columns["mag_flu_gauss"]
    first = rows.first
    if est_rows is None:
        est_rows = np.array([e.row for e in estimators])
    sample_rows = np.asarray(sample_rows)
    count = _imu_samples(
        est_rows, sample_rows, t_s, *rows.imu_args,
        columns["gyro_flu_rad_s"], accel, mag, EARTH_FIELD_ENU_GAUSS, first,
    )  # fmt: skip
    for k in first[:count].tolist():
        j = sample_rows[k]
        estimators[k].first_imu(accel[j], mag[j], t_s)


_MOCAP_COLUMNS: dict[int, tuple] = {}  # by rows: motion capture's constant accuracy columns


def position_rows(
    estimators, rows: EstimatorRows, stream: str, columns, sample_rows, t_s, est_rows=None
):
    """Estimator k (row est_rows[k] of `rows`: by default its own) takes row sample_rows[k]
    of a position sample at t_s (motion capture's poses: position and attitude, σ
    MOTION_CAPTURE_SIGMA_M; a GNSS fix: position, velocity, accuracies, fix type), all in
    one compiled call."""
    pos = columns["pos_enu_m"]
    n = pos.shape[0]
    mocap = stream == "optitrack"
    if mocap:
        const = _MOCAP_COLUMNS.get(n)
        if const is None:
            sigma = np.full(n, MOTION_CAPTURE_SIGMA_M)
            const = _MOCAP_COLUMNS[n] = (sigma, sigma, np.full(n, m.FIX_3D))
        gnss = (*const, pos)  # no velocity: unread
        quat = columns["quat"]
    else:
        gnss = (columns["h_acc_m"], columns["v_acc_m"], columns["fix_type"], columns["vel_enu_m_s"])
        quat = pos  # no attitude: unread
    if est_rows is None:
        est_rows = np.array([e.row for e in estimators])
    _position_samples(
        est_rows, np.asarray(sample_rows), t_s, *rows.position_args,
        pos, gnss[0], gnss[1], gnss[2],
        not mocap, gnss[3], GNSS_VELOCITY_SIGMA_M_S**2, mocap, quat,
    )  # fmt: skip
