"""The IMU straight into the hosted estimators: measured, kept or dropped, and taken by
every UAV's estimator in one compiled call a sample.

The general path makes a sample's record (world/sensors.py Samples), queues it for its
latency, hands it to the driver, which finds each row's estimator and steps them in a
compiled call of its own. For an IMU with no latency whose every row a hosted autopilot
reads, none of that is needed: nobody on the bus reads an IMU a hosted autopilot takes, and
the sample is used where it is made. The draws, the kernels and their order are the general
path's (`Sensor.sample`, `estimator.imu_rows`), so the estimates are the same to the bit
(tests/test_sensors.py holds the two side by side).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ...autopilot.estimator import Estimator, EstimatorRows, _imu_samples
from ...model.frames import EARTH_FIELD_ENU_GAUSS
from ...model.tension import GRAVITY_VEC_M_S2
from ...world.sensors import ImuSensor, Snapshot, _imu_measure, _keep


@njit(cache=True)
def _imu_into_rows(
    quat, accel_w, omega_b, accel_bias, gyro_bias, z, g_vec, field, wa, wg, sa, sg, sm, out,
    u_drop, p_drop, u_out, outage, p_start, p_end, faulted, given,
    est_of, idx, src, t_s,
    q, gyro_bias_est, rates, x, P, acc_lp, prev_vel, t_imu, imu_count, gains, ref, first,
):  # fmt: skip
    """_imu_measure into `out`, _keep into `given`, then _imu_samples: estimator row
    est_of[j] takes row j of every row given. Returns the count of rows with no sample yet
    (their k in first[:count], the row src[k]: levelled by the caller)."""
    _imu_measure(
        quat, accel_w, omega_b, accel_bias, gyro_bias, z, g_vec, field, wa, wg, sa, sg, sm, out
    )  # fmt: skip
    _keep(u_drop, p_drop, u_out, outage, p_start, p_end, faulted, given)
    k = 0
    for j in range(given.shape[0]):
        if given[j]:
            idx[k], src[k] = est_of[j], j
            k += 1
    return _imu_samples(
        idx[:k], src[:k], t_s, q, gyro_bias_est, rates, x, P, acc_lp, prev_vel, t_imu,
        imu_count, gains, out[1], out[0], out[2], ref, first,
    )  # fmt: skip


class ImuLane:
    """`sensor`'s samples to `estimators` (the one of UAV j + 1 at index j, every UAV's),
    rows of `rows`. Only for an IMU with no latency and while no fault holds it (the
    world's general path counts a fault's samples)."""

    def __init__(
        self,
        sensor: ImuSensor,
        rows: EstimatorRows,
        estimators: list[Estimator],
        physics_rate_hz: int,
    ):
        if sensor.latency_steps or sensor.NO_SIGNAL is not None:
            raise ValueError(f"{sensor.stream}: a lane takes an IMU with no latency")
        n = sensor.rows
        self.sensor, self.rows, self.estimators = sensor, rows, estimators
        self.rate = physics_rate_hz
        self.out = np.empty((3, n, 3))  # used at once: no one keeps a row of it
        self.given = np.empty(n, dtype=np.bool_)
        self.est_of = np.array([e.row for e in estimators], dtype=np.int64)
        self.idx, self.src = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
        self.p_drop = sensor.profile.dropout_prob
        # the outages' start and end probabilities, and no row faulted (_keep's)
        self._outage = (sensor.p_outage_start, sensor.p_outage_end, sensor._none_faulted)

    def __call__(self, snap: Snapshot) -> None:
        x = self.sensor
        x.advance(snap.step)
        inputs = x.measure_inputs(snap)
        u_drop, u_out, outage = x.keep_draws()
        t_s = snap.step / self.rate
        out, r = self.out, self.rows
        count = _imu_into_rows(
            *inputs, out, u_drop, self.p_drop, u_out, outage, *self._outage,
            self.given, self.est_of, self.idx, self.src, t_s, *r.imu_args,
            EARTH_FIELD_ENU_GAUSS, r.first,
        )  # fmt: skip
        for k in r.first[:count].tolist():
            j = self.src[k]
            self.estimators[j].first_imu(out[0, j], out[2, j], t_s)


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the lane's kernel, on scratch rows."""
    rows = EstimatorRows(1)
    q, v, z = np.tile([1.0, 0.0, 0.0, 0.0], (1, 1)), np.zeros((1, 3)), np.zeros((5, 1, 3))
    b, i = np.zeros(1, dtype=np.bool_), np.zeros(1, dtype=np.int64)
    _imu_into_rows(
        q, v, v, v.copy(), v.copy(), z, GRAVITY_VEC_M_S2, EARTH_FIELD_ENU_GAUSS, 0.0, 0.0,
        0.0, 0.0, 0.0, np.empty((3, 1, 3)), np.ones(1), 0.0, np.zeros(0), b, 0.0, 0.0, b,
        b.copy(), i, i.copy(), i.copy(), 0.0, *rows.imu_args, EARTH_FIELD_ENU_GAUSS,
        rows.first,
    )  # fmt: skip
