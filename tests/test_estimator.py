"""The autopilot's compiled estimator against independent methods: filterpy's KalmanFilter for
the position filter, a numpy Mahony step written from its definition for the attitude, and
physics (a level UAV at rest keeps its attitude; a constant acceleration integrates to
p = a t^2 / 2)."""

import math

import numpy as np
from filterpy.kalman import KalmanFilter

from tetherlab.autopilot.estimator import Estimator, G
from tetherlab.autopilot.params import Params
from tetherlab.bus import messages as m
from tetherlab.model.frames import EARTH_FIELD_ENU_GAUSS, quat_from_euler, quat_to_rot


def _reference_mahony(q, bias, acc_lp, gyro, accel, mag, dt, kp, ki):
    """The Mahony step from its definition, in numpy (docs/autopilot.md)."""
    R = quat_to_rot(q)
    f_exp = R.T @ (acc_lp + G * np.array([0.0, 0.0, 1.0]))
    err = np.cross(accel / np.linalg.norm(accel), f_exp / np.linalg.norm(f_exp))
    mag_w = R @ mag
    ref = EARTH_FIELD_ENU_GAUSS
    delta = math.atan2(ref[0] * mag_w[1] - ref[1] * mag_w[0], ref[0] * mag_w[0] + ref[1] * mag_w[1])
    err = err - delta * R[2]
    rates = gyro - bias
    bias = bias - ki * err * dt
    w = rates + kp * err
    angle = np.linalg.norm(w) * dt
    axis = w / np.linalg.norm(w)
    dq = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])
    w1, x1, y1, z1 = q
    w2, x2, y2, z2 = dq
    q = np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )
    return q / np.linalg.norm(q), bias, rates


def test_attitude_and_position_filter_match_independent_references():
    params = Params()
    est = Estimator(params)
    rng = np.random.default_rng(3)
    q0 = quat_from_euler(0.05, -0.03, 0.4)
    R0 = quat_to_rot(q0)
    mag_b = R0.T @ EARTH_FIELD_ENU_GAUSS
    est.on_imu(m.Imu(1, 0, R0.T @ [0, 0, G], np.zeros(3), mag_b), 0.0)  # levels from rest
    est.on_position(np.array([1.0, 2.0, 3.0]), 0.0, 0.02, 0.03)
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.x = est.x.copy()
    kf.P = est.P.copy()
    kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    q, bias, acc_lp, prev_vel = est.q.copy(), est.gyro_bias.copy(), np.zeros(3), np.zeros(3)
    sigma = params["EK_ACC_NOISE"]
    t, dt = 0.0, 0.005
    for k in range(400):
        t += dt
        gyro = rng.normal(0, 0.05, 3)
        accel = R0.T @ [0, 0, G] + rng.normal(0, 0.3, 3)
        mag = mag_b + rng.normal(0, 0.01, 3)
        est.on_imu(m.Imu(1, k + 1, accel, gyro, mag), t)
        q, bias, rates = _reference_mahony(
            q, bias, acc_lp, gyro, accel, mag, dt, params["AHRS_KP"], params["AHRS_KI"]
        )
        kf.F = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
        B = np.vstack([0.5 * dt * dt * np.eye(3), dt * np.eye(3)])
        kf.B, kf.Q = B, B @ B.T * sigma**2
        kf.predict(u=quat_to_rot(q) @ accel - [0, 0, G])
        a = np.clip((kf.x[3:] - prev_vel) / dt, -20, 20)
        prev_vel = kf.x[3:].copy()
        acc_lp = acc_lp + dt / (0.5 + dt) * (a - acc_lp)
        if k % 20 == 19:  # a 10 Hz GNSS fix with velocity
            z, v = rng.normal([1.0, 2.0, 3.0], 0.02), rng.normal(0, 0.05, 3)
            est.on_position(z, t, 0.02, 0.03, vel_enu=v, vel_sigma=0.05)
            kf.update(z, R=np.diag([0.02**2, 0.02**2, 0.03**2]))
            kf.update(v, R=np.eye(3) * 0.05**2, H=np.hstack([np.zeros((3, 3)), np.eye(3)]))
        np.testing.assert_allclose(est.q, q, atol=1e-9)
        np.testing.assert_allclose(est.gyro_bias, bias, atol=1e-12)
        np.testing.assert_allclose(est.rates, rates, atol=1e-12)
        np.testing.assert_allclose(est.x, kf.x, atol=1e-8)
        np.testing.assert_allclose(est.P, kf.P, rtol=1e-8, atol=1e-12)
    # at rest the attitude stays the true one (roll, pitch from gravity; yaw from the field)
    assert np.linalg.norm(est.q - q0) < 0.02 or np.linalg.norm(est.q + q0) < 0.02


def test_constant_climb_acceleration_integrates_to_half_a_t_squared():
    """A level UAV accelerating up at a: the specific force stays vertical (no tilt), and
    the predicted height is a t^2 / 2, its speed a t."""
    est = Estimator(Params())
    field = EARTH_FIELD_ENU_GAUSS
    est.on_imu(m.Imu(1, 0, np.array([0.0, 0.0, G]), np.zeros(3), field), 0.0)
    est.on_position(np.zeros(3), 0.0, 0.01, 0.01)
    a, dt, n = 0.5, 0.005, 200
    for k in range(n):
        est.on_imu(m.Imu(1, k + 1, np.array([0.0, 0.0, G + a]), np.zeros(3), field), (k + 1) * dt)
    t = n * dt
    np.testing.assert_allclose(est.x[2], 0.5 * a * t * t, rtol=1e-9)
    np.testing.assert_allclose(est.x[5], a * t, rtol=1e-9)
    np.testing.assert_allclose(est.x[[0, 1, 3, 4]], 0.0, atol=1e-12)


def test_estimators_in_rows_each_follow_their_own_uav():
    """The hosted autopilots' estimators are rows of one set of arrays, stepped for every
    UAV of a sample at once (imu_rows, position_rows). Each row must end where a lone
    estimator fed only its UAV's samples ends, whatever rows a sample carries: a UAV whose
    sample was dropped (here UAV 2's every third IMU sample) or that uses another row."""
    from tetherlab.autopilot.estimator import EstimatorRows, imu_rows, position_rows

    params = Params()
    n = 3
    rows = EstimatorRows(n)
    fleet = [Estimator(params, rows, k) for k in range(n)]
    alone = [Estimator(params) for _ in range(n)]
    rng = np.random.default_rng(11)
    tilt = [quat_from_euler(0.05 * k, -0.03 * k, 0.4 * k) for k in range(n)]
    dt = 0.005
    for s in range(400):
        t = s * dt
        accel = np.array([quat_to_rot(q).T @ np.array([0.0, 0.0, G]) for q in tilt])
        cols = {
            "accel_flu_m_s2": accel + rng.normal(0, 0.05, (n, 3)),
            "gyro_flu_rad_s": rng.normal(0, 0.01, (n, 3)),
            "mag_flu_gauss": np.array([quat_to_rot(q).T @ EARTH_FIELD_ENU_GAUSS for q in tilt]),
        }
        given = [j for j in range(n) if not (j == 1 and s % 3 == 0)]
        imu_rows([fleet[j] for j in given], rows, cols, given, t)
        for j in given:
            msg = m.Imu(
                j + 1,
                s,
                cols["accel_flu_m_s2"][j],
                cols["gyro_flu_rad_s"][j],
                cols["mag_flu_gauss"][j],
            )
            alone[j].on_imu(msg, t)
        if s % 2 == 0:  # motion capture at half the rate, the UAVs in reverse order
            pose = {"pos_enu_m": rng.normal(0, 1, (n, 3)), "quat": np.array(tilt)}
            order = [2, 0, 1]
            position_rows([fleet[j] for j in order], rows, "optitrack", pose, order, t)
            for j in order:
                alone[j].on_position(pose["pos_enu_m"][j], t, 0.001, 0.001, quat=pose["quat"][j])
    for a, b in zip(fleet, alone, strict=True):
        for name in ("q", "gyro_bias", "rates", "x", "P"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert (a.t_imu, a.t_pos, a.imu_count, a.fix_type) == (
            b.t_imu,
            b.t_pos,
            b.imu_count,
            b.fix_type,
        )
    assert fleet[1].imu_count < fleet[0].imu_count  # its dropped samples were not stepped
