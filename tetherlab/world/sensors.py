"""Sensor models: each with its own rate, noise, bias, latency, dropouts and seeded RNG.

A sensor samples the truth at the steps its rate falls on (step s is due when s * rate //
physics_rate changes: exact average rate for any integer rate, jitter under one step), and
its sample is published latency_s later. Every random draw comes from the sensor's own
generator, so adding a sensor never changes another one's noise.
"""

from __future__ import annotations

import math
import zlib
from collections import deque
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..bus import messages as m
from ..bus.messages import IMU_ACCEL_RANGE_M_S2, IMU_GYRO_RANGE_RAD_S, IMU_MAG_RANGE_GAUSS
from ..model.frames import EARTH_FIELD_ENU_GAUSS
from ..model.tension import GRAVITY_VEC_M_S2
from ..scenario.profiles import GpsProfile, ImuProfile, RtkProfile


@dataclass
class Snapshot:
    """What the sensors see at one step: the truth (views into the state)."""

    step: int
    uav_pos_m: np.ndarray  # (N, 3)
    uav_vel_m_s: np.ndarray
    uav_quat: np.ndarray  # (N, 4)
    uav_omega_rad_s: np.ndarray  # (N, 3) body
    uav_accel_m_s2: np.ndarray | None  # (N, 3) world; only when an IMU is due
    payload_pos_m: np.ndarray  # (3,)


class Samples:
    """One sample of a sensor for every UAV at once: its message's fields as columns, row j
    for UAV j + 1 (one row for the payload's UWB), and which rows were given (kept by the
    dropout, not lost to an outage or a fault). A message object is made only for a
    consumer that takes one (`message`); the bus's encodings come from the columns."""

    __slots__ = ("kind", "step", "columns", "given", "_rows")

    def __init__(
        self,
        kind: type[m.Message],
        step: int,
        columns: dict,
        given: np.ndarray,
        rows: list[int] | None = None,
    ):
        self.kind, self.step, self.columns, self.given = kind, step, columns, given
        self._rows = rows  # given_rows, if the sensor knows them already

    @property
    def per_uav(self) -> bool:
        return self.kind.PER_UAV

    def given_rows(self) -> list[int]:
        if self._rows is None:
            self._rows = np.flatnonzero(self.given).tolist()
        return self._rows

    def message(self, j: int) -> m.Message:
        """Row j as the sensor's message (a vector field a view of its row, a scalar a
        Python number)."""
        args = [j + 1, self.step] if self.per_uav else [self.step]
        for name, vector in self.kind.COLUMNS:
            v = self.columns[name][j]
            args.append(v if vector else v.item())
        return self.kind(*args)

    def messages(self) -> list[m.Message]:
        return [self.message(j) for j in self.given_rows()]

    def encoded(self, rows: list[int]) -> list[bytes]:
        return self.kind.encode_rows(self.step, self.columns, rows)


@njit(cache=True)
def _to_body(q, v):
    """R(q)^T v for one unit quaternion [w, x, y, z] (body FLU -> ENU) and a world vector."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    a, b, c = v[0], v[1], v[2]
    return (
        (1 - 2 * (y * y + z * z)) * a + 2 * (x * y + w * z) * b + 2 * (x * z - w * y) * c,
        2 * (x * y - w * z) * a + (1 - 2 * (x * x + z * z)) * b + 2 * (y * z + w * x) * c,
        2 * (x * z + w * y) * a + 2 * (y * z - w * x) * b + (1 - 2 * (x * x + y * y)) * c,
    )


@njit(cache=True)
def _imu_measure(
    quat, accel_w, omega_b, accel_bias, gyro_bias, z, g_vec, field, wa, wg, sa, sg, sm, out
):
    """Every UAV's specific force R^T (a - g) (the tether's pull included, as an
    accelerometer reads it), body rate and magnetic field, with their biases (first
    walked by z[0:2] scaled by wa, wg) and the white noise z[2:5] scaled by the densities
    sa, sg, sm, each saturated at the full scale of a MEMS IMU (bus/messages.py: a snatch
    load or a touchdown reads ±16 g, as on a vehicle). Into out[0], out[1], out[2].
    Compiled: it runs every IMU sample."""
    n = quat.shape[0]
    for i in range(n):
        for k in range(3):
            accel_bias[i, k] += wa * z[0, i, k]
            gyro_bias[i, k] += wg * z[1, i, k]
    acc, gyr, mag = out[0], out[1], out[2]
    for i in range(n):
        f = _to_body(quat[i], accel_w[i] - g_vec)
        b = _to_body(quat[i], field)
        for k in range(3):
            acc[i, k] = _saturate(f[k] + accel_bias[i, k] + sa * z[2, i, k], IMU_ACCEL_RANGE_M_S2)
            gyr[i, k] = _saturate(
                omega_b[i, k] + gyro_bias[i, k] + sg * z[3, i, k], IMU_GYRO_RANGE_RAD_S
            )
            mag[i, k] = _saturate(b[k] + sm * z[4, i, k], IMU_MAG_RANGE_GAUSS)


@njit(cache=True)
def _keep(u_drop, p_drop, u_out, out, p_start, p_end, faulted, given):
    """Which rows a sample gives (into `given`), and how many: each row kept by the dropout
    (u_drop >= p_drop), and not lost. A row is lost to an outage (`out`, per row, updated in
    place when u_out has its draws: an outage starts with p_start a sample and ends with
    p_end) or to a fault (`faulted`). Returns (rows given, rows lost, rows lost and kept by
    the dropout): a sensor that reports while it cannot measure (NO_SIGNAL) gives those."""
    n = given.shape[0]
    count = lost_count = lost_kept = 0
    outages = u_out.shape[0] == n
    for i in range(n):
        if outages:
            out[i] = u_out[i] >= p_end if out[i] else u_out[i] < p_start
        kept = u_drop[i] >= p_drop
        lost = (outages and out[i]) or faulted[i]
        given[i] = kept and not lost
        count += given[i]
        lost_count += lost
        lost_kept += lost and kept
    return count, lost_count, lost_kept


@njit(cache=True)
def _saturate(x, limit):
    return min(max(x, -limit), limit)


@njit(cache=True)
def _pose_measure(pos, quat, z, s_pos, s_att, p_out, q_out):
    """Motion-capture poses: position plus white noise z[0] * s_pos, attitude rotated by a
    small random body rotation (rotation vector z[1] * s_att), into p_out and q_out."""
    n = pos.shape[0]
    for i in range(n):
        r0, r1, r2 = s_att * z[1, i, 0], s_att * z[1, i, 1], s_att * z[1, i, 2]
        angle = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        c, sn = math.cos(0.5 * angle), (math.sin(0.5 * angle) / angle if angle > 0 else 0.0)
        x2, y2, z2 = r0 * sn, r1 * sn, r2 * sn
        w1, x1, y1, z1 = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
        q_out[i, 0] = w1 * c - x1 * x2 - y1 * y2 - z1 * z2
        q_out[i, 1] = w1 * x2 + x1 * c + y1 * z2 - z1 * y2
        q_out[i, 2] = w1 * y2 - x1 * z2 + y1 * c + z1 * x2
        q_out[i, 3] = w1 * z2 + x1 * y2 - y1 * x2 + z1 * c
        for k in range(3):
            p_out[i, k] = pos[i, k] + s_pos * z[0, i, k]


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the measurement kernels, on dummy data."""
    q, v, z = np.tile([1.0, 0.0, 0.0, 0.0], (1, 1)), np.zeros((1, 3)), np.zeros((5, 1, 3))
    _imu_measure(
        q, v, v, v, v, z, GRAVITY_VEC_M_S2, EARTH_FIELD_ENU_GAUSS, 0.0, 0.0, 0.0, 0.0, 0.0,
        np.empty((3, 1, 3)),
    )  # fmt: skip
    _pose_measure(v, q, z, 0.0, 0.0, np.empty((1, 3)), np.empty((1, 4)))
    b = np.zeros(1, dtype=np.bool_)
    _keep(np.zeros(1), 0.0, np.zeros(0), b, 0.0, 0.0, b, b.copy())


def gauss_markov(x, decay, z):
    """One exact step of a first-order Gauss-Markov process (decay = e^(-dt/τ)) driven by
    the white draw z of the process's own standard deviation: the variance stays stationary."""
    return decay * x + np.sqrt(1.0 - decay**2) * z


class Sensor:
    """Scheduling, dropouts and latency; subclasses measure."""

    stream: str
    kind: type[m.Message]  # the message of a sample's row
    needs_accel = False
    # what the sensor reports of a UAV it cannot measure (an outage, a fault): nothing (None:
    # a motion-capture body lost from view), or these fields (a GNSS receiver that lost lock
    # reports NO_FIX)
    NO_SIGNAL: dict | None = None

    def __init__(self, profile, physics_rate_hz: int, n_uavs: int, rng: np.random.Generator):
        self.profile = profile
        self.rate_hz = profile.rate_hz
        self.physics_rate_hz = physics_rate_hz
        self.n = n_uavs
        self.rng = rng
        self.latency_steps = profile.latency_steps(physics_rate_hz)
        self.queue: deque = deque()
        self.dt_s = 1.0 / profile.rate_hz
        # the next step at which a sample is due: where step * rate // physics_rate changes
        # (step 0 included); it stays due until taken
        self.next_step = 0
        # outages: per stream (UAV or tag), out or not; drawn only for a profile with them,
        # so that another profile's noise stays as it was
        self.out: np.ndarray | None = None
        self.p_outage_start = 1.0 - np.exp(-profile.outage_per_s * self.dt_s)
        self.p_outage_end = 1.0 - np.exp(-self.dt_s / profile.outage_mean_s)
        # UAVs this sensor does not measure now (a [[faults]] sensor_outage), and how many of
        # their samples it did not give; the draws are made all the same, so the noise
        # after an outage is the run's without it
        self.faulted: set[int] = set()
        self.faulted_samples: dict[int, int] = {}
        self._no_draws = np.zeros(0)  # u_out without outages
        self._none_faulted = np.zeros(self.rows, dtype=bool)
        self._all_rows = list(range(self.rows))
        self._u_drop, self._u_out = np.empty(self.rows), np.empty(self.rows)  # used at once

    def sample(self, snap: Snapshot) -> None:
        """Measure (if due), queue for publication after the latency, dropping some."""
        if snap.step < self.next_step:
            return
        self.advance(snap.step)
        columns = self.measure(snap)
        rows = self.rows
        u_drop, u_out, out = self.keep_draws()
        faulted = self._none_faulted
        if self.faulted and self.kind.PER_UAV:
            faulted = np.zeros(rows, dtype=bool)
            for uav in self.faulted:
                if 1 <= uav <= rows:
                    self.faulted_samples[uav] = self.faulted_samples.get(uav, 0) + 1
                    faulted[uav - 1] = True
        given = np.empty(rows, dtype=bool)
        count, lost, lost_kept = _keep(
            u_drop,
            self.profile.dropout_prob,
            u_out,
            out,
            self.p_outage_start,
            self.p_outage_end,
            faulted,
            given,
        )
        if lost and self.NO_SIGNAL is not None:
            # it reports NO_FIX: the rows lost are given all the same (if the dropout kept them)
            lost_rows = self.out | faulted if self.out is not None else faulted
            for name, value in self.NO_SIGNAL.items():
                columns[name][lost_rows] = value
            given |= lost_rows & (u_drop >= self.profile.dropout_prob)
            count += lost_kept
        if count:
            known = list(self._all_rows) if count == rows else None  # every row given
            self.queue.append(
                (
                    snap.step + self.latency_steps,
                    Samples(self.kind, snap.step, columns, given, known),
                )
            )

    def advance(self, step: int) -> None:
        """The sample of `step` is taken: the next one is due where step * rate //
        physics_rate next changes."""
        r, p = self.rate_hz, self.physics_rate_hz
        k = (step * r) // p + 1  # the next sample's index: due at ceil(k p / r)
        self.next_step = -(-k * p // r)

    def keep_draws(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A sample's draws after its measurement, in this order: the dropout's, then the
        outage's (a profile with them); and the rows' outage state. `_keep`'s arguments."""
        u_drop = self.rng.random(out=self._u_drop)  # into buffers: the same numbers
        u_out = self._no_draws
        if self.p_outage_start > 0:
            if self.out is None:
                self.out = np.zeros(self.rows, dtype=bool)
            u_out = self.rng.random(out=self._u_out)
        return u_drop, u_out, self.out if self.out is not None else self._none_faulted

    @property
    def rows(self) -> int:
        return self.n

    def pop_due(self, step: int) -> list[Samples]:
        out = []
        while self.queue and self.queue[0][0] <= step:
            out.append(self.queue.popleft()[1])
        return out

    def measure(self, snap: Snapshot) -> dict[str, np.ndarray]:
        """The sample's columns (every row measured: the draws do not depend on who gets it)."""
        raise NotImplementedError


class ImuSensor(Sensor):
    """Accelerometer, gyroscope and magnetometer of the flight controller."""

    stream = "imu"
    kind = m.Imu
    needs_accel = True

    def __init__(self, profile: ImuProfile, physics_rate_hz, n_uavs, rng):
        super().__init__(profile, physics_rate_hz, n_uavs, rng)
        self.accel_bias = rng.normal(0.0, profile.accel_bias_m_s2, (n_uavs, 3))
        self.gyro_bias = rng.normal(0.0, profile.gyro_bias_rad_s, (n_uavs, 3))
        self._z = np.empty((5, n_uavs, 3))  # a sample's draws, used at once
        p, sq = profile, np.sqrt(self.dt_s)
        self._constants = (
            GRAVITY_VEC_M_S2,
            EARTH_FIELD_ENU_GAUSS,
            float(p.accel_bias_walk_m_s2_sqrt_s * sq),
            float(p.gyro_bias_walk_rad_s_sqrt_s * sq),
            p.accel_noise_m_s2,
            p.gyro_noise_rad_s,
            p.mag_noise_gauss,
        )

    def measure(self, snap: Snapshot) -> dict[str, np.ndarray]:
        out = np.empty((3, self.n, 3))  # a sample's own: it may wait in the queue
        _imu_measure(*self.measure_inputs(snap), out)
        return {"accel_flu_m_s2": out[0], "gyro_flu_rad_s": out[1], "mag_flu_gauss": out[2]}

    def measure_inputs(self, snap: Snapshot) -> tuple:
        """`_imu_measure`'s arguments but its output, with the sample's draws: one per
        sample, in this order: accel and gyro bias walks, then accel, gyro and
        magnetometer white noise (into a buffer: the same numbers)."""
        z = self.rng.standard_normal(out=self._z)
        return (
            snap.uav_quat,
            snap.uav_accel_m_s2,
            snap.uav_omega_rad_s,
            self.accel_bias,
            self.gyro_bias,
            z,
            *self._constants,
        )


class OptiTrackSensor(Sensor):
    stream = "optitrack"
    kind = m.Pose
    _z = None  # a sample's draws, used at once

    def measure(self, snap: Snapshot) -> dict[str, np.ndarray]:
        p = self.profile
        if self._z is None:
            self._z = np.empty((2, self.n, 3))
        z = self.rng.standard_normal(out=self._z)  # position, then attitude noise
        pos, quat = np.empty((self.n, 3)), np.empty((self.n, 4))
        _pose_measure(
            snap.uav_pos_m, snap.uav_quat, z, p.position_noise_m, p.attitude_noise_rad, pos, quat
        )
        return {"pos_enu_m": pos, "quat": quat}


RTK_FIX, RTK_FLOAT, RTK_NONE = 0, 1, 2
_RTK_FIX_TYPE = np.array([m.FIX_RTK_FIXED, m.FIX_RTK_FLOAT, m.FIX_3D])  # by RTK state


NO_FIX_SATELLITES = 3  # fewer than a 3-D solution needs
_PLUS_MINUS = np.array((-1, 1))
# a receiver that tracks too few satellites still reports, with fix type NO_FIX
GNSS_NO_FIX = {
    "fix_type": m.FIX_NONE,
    "satellites": NO_FIX_SATELLITES,
    "pos_enu_m": 0.0,
    "vel_enu_m_s": 0.0,
    "h_acc_m": 9999.0,
    "v_acc_m": 9999.0,
}


class SatelliteCount:
    """Satellites used per UAV: the solution state's count plus an offset within ±2 that
    steps by one at `change_per_s` (config.Satellites). Its own generator, spawned from the
    sensor's without drawing from it: the position noise is what it was without counts."""

    SPREAD = 2

    def __init__(self, n_uavs: int, change_per_s: float, dt_s: float, rng):
        self.rng = rng.spawn(1)[0]
        self.p_change = 1.0 - np.exp(-change_per_s * dt_s)
        self.offset = np.zeros(n_uavs, dtype=int)

    def count(self, nominal: np.ndarray) -> np.ndarray:
        # minimum/maximum, not np.clip: the same integers at a fifth of the cost per sample
        step = (self.rng.random(self.offset.size) < self.p_change).astype(int)
        # rng.choice((-1, 1), n)'s own draws (it takes integers(0, 2, n)), at half its cost
        step *= _PLUS_MINUS[self.rng.integers(0, 2, self.offset.size)]
        self.offset = np.minimum(np.maximum(self.offset + step, -self.SPREAD), self.SPREAD)
        return np.minimum(np.maximum(nominal + self.offset, NO_FIX_SATELLITES + 1), 40)


class RtkSensor(Sensor):
    """A fix / float / none (single-point) Markov chain per UAV, each with its own noise."""

    stream = "rtk"
    kind = m.GnssFix
    NO_SIGNAL = GNSS_NO_FIX

    def __init__(self, profile: RtkProfile, physics_rate_hz, n_uavs, rng):
        super().__init__(profile, physics_rate_hz, n_uavs, rng)
        self.state = np.full(n_uavs, RTK_FIX)
        p = profile
        dt = self.dt_s
        up = lambda rate: 1.0 - np.exp(-rate * dt)  # noqa: E731
        # per-sample transition probabilities out of each state: (to worse, to better)
        self.p_worse = np.array([up(p.fix_to_float_per_s), up(p.float_to_none_per_s), 0.0])
        self.p_better = np.array([0.0, up(p.float_to_fix_per_s), up(p.none_to_float_per_s)])
        self.noise = np.array([p.fix_noise_m, p.float_noise_m, p.none_noise_m])  # (3, 2)
        self.noise_xyz = self.noise[:, [0, 0, 1]]  # (3, 3): h, h, v per state
        self.nominal_satellites = np.asarray(p.satellites)
        # the correlated error, per UAV and axis, in units of the current state's σ:
        # stationary from the start (drawn only if there is one: a white-only profile's
        # draws stay as they were)
        self.decay = np.exp(-dt / p.correlation_time_s)
        self.wander = rng.standard_normal((n_uavs, 3)) if p.correlated_fraction > 0 else None
        self.satellites = SatelliteCount(n_uavs, p.satellites_change_per_s, dt, rng)

    def measure(self, snap: Snapshot) -> dict[str, np.ndarray]:
        u = self.rng.random(self.n)
        worse = u < self.p_worse[self.state]
        better = (~worse) & (u > 1.0 - self.p_better[self.state])
        self.state = np.minimum(np.maximum(self.state + worse - better.astype(int), 0), 2)
        sig = self.noise[self.state]  # (N, 2): h, v
        std = self.noise_xyz[self.state]
        frac = self.profile.correlated_fraction
        white = self.rng.standard_normal((self.n, 3))
        vel = snap.uav_vel_m_s + self.rng.normal(0.0, self.profile.velocity_noise_m_s, (self.n, 3))
        if self.wander is not None:
            self.wander = gauss_markov(
                self.wander, self.decay, self.rng.standard_normal((self.n, 3))
            )
            err = (np.sqrt(frac) * self.wander + np.sqrt(1.0 - frac) * white) * std
        else:
            err = white * std
        pos = snap.uav_pos_m + err
        return {
            "fix_type": _RTK_FIX_TYPE[self.state],
            "satellites": self.satellites.count(self.nominal_satellites[self.state]),
            "pos_enu_m": pos,
            "vel_enu_m_s": vel,
            "h_acc_m": sig[:, 0].copy(),
            "v_acc_m": sig[:, 1].copy(),
        }


class GpsSensor(Sensor):
    """White noise on a Gauss-Markov bias (exact discretisation of its first-order process)."""

    stream = "gps"
    kind = m.GnssFix
    NO_SIGNAL = GNSS_NO_FIX

    def __init__(self, profile: GpsProfile, physics_rate_hz, n_uavs, rng):
        super().__init__(profile, physics_rate_hz, n_uavs, rng)
        b = np.array([profile.bias_m[0], profile.bias_m[0], profile.bias_m[1]])
        self.bias_sigma = b
        self.bias = rng.standard_normal((n_uavs, 3)) * b
        self.decay = np.exp(-self.dt_s / profile.bias_time_constant_s)
        w = profile.noise_m
        self.white = np.array([w[0], w[0], w[1]])
        self.satellites = SatelliteCount(n_uavs, profile.satellites_change_per_s, self.dt_s, rng)

    def measure(self, snap: Snapshot) -> dict[str, np.ndarray]:
        p = self.profile
        self.bias = gauss_markov(
            self.bias, self.decay, self.bias_sigma * self.rng.standard_normal((self.n, 3))
        )
        pos = snap.uav_pos_m + self.bias + self.rng.standard_normal((self.n, 3)) * self.white
        vel = snap.uav_vel_m_s + self.rng.normal(0.0, p.velocity_noise_m_s, (self.n, 3))
        h = float(np.hypot(p.noise_m[0], p.bias_m[0]))
        v = float(np.hypot(p.noise_m[1], p.bias_m[1]))
        return {
            "fix_type": np.full(self.n, m.FIX_3D),
            "satellites": self.satellites.count(np.full(self.n, p.satellites)),
            "pos_enu_m": pos,
            "vel_enu_m_s": vel,
            "h_acc_m": np.full(self.n, h),
            "v_acc_m": np.full(self.n, v),
        }


class UwbSensor(Sensor):
    stream = "uwb"
    kind = m.PayloadPosition

    @property
    def rows(self) -> int:
        return 1  # the payload

    def __init__(self, profile, physics_rate_hz, n_uavs, rng):
        super().__init__(profile, physics_rate_hz, n_uavs, rng)
        h, v = profile.noise_m
        self.sigma_m = np.array([h, h, v])

    def measure(self, snap: Snapshot) -> dict[str, np.ndarray]:
        pos = snap.payload_pos_m + self.rng.normal(0.0, 1.0, 3) * self.sigma_m
        return {"pos_enu_m": pos[None, :]}


SENSOR_CLASSES = {
    "imu": ImuSensor,
    "optitrack": OptiTrackSensor,
    "rtk": RtkSensor,
    "gps": GpsSensor,
    "uwb": UwbSensor,
}


def make_sensors(profiles, physics_rate_hz: int, n_uavs: int, seed: int) -> list[Sensor]:
    """One Sensor per profile. Each generator is seeded by (run seed, sensor kind): adding or
    removing one sensor does not change another's noise."""
    return [
        SENSOR_CLASSES[p.kind](
            p,
            physics_rate_hz,
            n_uavs,
            np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(p.kind.encode())])),
        )
        for p in profiles
    ]
