"""Typed bus messages and their binary encoding.

Every message starts with a 2-byte header: schema version (SCHEMA_VERSION) and a type id.
The body is little-endian struct data: fixed layouts, plus a counted variable section for
Truth (N UAVs) and for Tick (the samples it carries). Vectors are in the world frame ENU (body
FLU for the IMU), SI units; `step` is the world's physics step at which the quantity was
measured (time = step / physics rate).
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np

# 2: Clock carries its world's scenario digest; 3: and its send time; 4: GnssFix its satellites;
# 5: an agent's tick is a Tick, its clock with its UAV's position samples
SCHEMA_VERSION = 5
_HEADER = struct.Struct("<BB")


class DecodeError(ValueError):
    """A message that is not what its key says: wrong size, version, type, or non-finite."""


MAX_TIME_MS = 2**32  # MAVLink's time_boot_ms (49.7 days): a later clock is not a world's


def _floats_ok(values) -> bool:
    return all(map(math.isfinite, values))


@dataclass(frozen=True)
class Message:
    """Base: subclasses declare TYPE_ID and LAYOUT [(field, struct code, count)]."""

    TYPE_ID: ClassVar[int]
    LAYOUT: ClassVar[list[tuple[str, str, int]]]
    # vector fields in which NaN means "not known yet" (never ±inf): an agent's state
    # before its first fix or tick
    MAY_BE_UNKNOWN: ClassVar[frozenset[str]] = frozenset()
    _struct: ClassVar[struct.Struct]
    COLUMNS: ClassVar[list[tuple[str, bool]]]  # (field, a vector) after uav and step
    PER_UAV: ClassVar[bool]  # its first field is the UAV's number

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        if "LAYOUT" in cls.__dict__:
            cls._struct = struct.Struct(
                "<" + "".join(f"{k}{c}" if k > 1 else c for _, c, k in cls.LAYOUT)
            )
            # a sample's columns (encode_rows): the fields after uav and step, vectors or not
            cls.COLUMNS = [(n, k > 1) for n, _, k in cls.LAYOUT if n not in ("uav", "step")]
            cls.PER_UAV = cls.LAYOUT[0][0] == "uav"

    def encode(self) -> bytes:
        vals = []
        for name, _, k in self.LAYOUT:
            v = getattr(self, name)
            if k > 1:
                vals.extend(np.asarray(v, dtype=float).ravel().tolist())
            else:
                vals.append(v)
        return _HEADER.pack(SCHEMA_VERSION, self.TYPE_ID) + self._struct.pack(*vals)

    @classmethod
    def encode_rows(cls, step: int, columns: dict, rows: list[int]) -> list[bytes]:
        """encode() of the message of each of `rows` of a sensor's sample (its fields as
        columns, row j for UAV j + 1), without a message object for each."""
        if not rows:
            return []
        every = len(rows) == len(next(iter(columns.values())))  # rows are then 0..n-1
        lists = [
            ((columns[n] if every else columns[n][rows]).tolist(), vector)
            for n, vector in cls.COLUMNS
        ]
        head = _HEADER.pack(SCHEMA_VERSION, cls.TYPE_ID)
        out = []
        for i, j in enumerate(rows):
            vals = [j + 1, step] if cls.PER_UAV else [step]
            for col, vector in lists:
                if vector:
                    vals.extend(col[i])
                else:
                    vals.append(col[i])
            out.append(head + cls._struct.pack(*vals))
        return out

    @classmethod
    def unpack_checked(cls, data: bytes) -> tuple:
        """The message's raw values, in LAYOUT order, checked as `decode` checks them before
        it makes the message (header, size, finite values): for a reader that wants a few
        fields of every message, not the message."""
        data = bytes(data)
        _check_header(data, cls.TYPE_ID)
        if len(data) != _HEADER.size + cls._struct.size:
            raise DecodeError(
                f"{cls.__name__}: {len(data)} bytes, expected {_HEADER.size + cls._struct.size}"
            )
        raw = cls._struct.unpack_from(data, _HEADER.size)
        i = 0
        for name, code, k in cls.LAYOUT:
            if code == "d":
                vals = raw[i : i + k]
                unknown = k > 1 and name in cls.MAY_BE_UNKNOWN and all(v != v for v in vals)
                if not unknown and not _floats_ok(vals):
                    raise DecodeError(f"{cls.__name__}.{name}: non-finite value")
            i += k
        return raw

    @classmethod
    def decode(cls, data: bytes):
        raw = cls.unpack_checked(data)
        out, i = {}, 0
        for name, _, k in cls.LAYOUT:
            out[name] = np.array(raw[i : i + k]) if k > 1 else raw[i]
            i += k
        msg = cls(**out)
        msg.check()
        return msg

    def check(self) -> None:
        """Raise DecodeError for well-formed values a receiver cannot act on."""


def _check_header(data: bytes, type_id: int) -> None:
    if len(data) < _HEADER.size:
        raise DecodeError(f"{len(data)} bytes: shorter than the header")
    version, tid = _HEADER.unpack_from(data)
    if version != SCHEMA_VERSION:
        raise DecodeError(f"schema version {version}, expected {SCHEMA_VERSION}")
    if tid != type_id:
        raise DecodeError(f"message type {tid}, expected {type_id}")


def other_world(clock, cfg, run: str) -> str:
    """Why a Clock from another world is refused (a leftover run of another scenario on
    this run name and endpoint, or another --set of its rates)."""
    return (
        f"a Clock of another world (its scenario digest {clock.world:#010x}, this one's "
        f"{cfg.world_id:#010x}: {cfg.scenario.name!r}, {cfg.n_uavs} UAV(s)) on run {run!r}: "
        "a world of another scenario is using this run name and endpoint (stop it, or use "
        "--instance K or another --run)"
    )


@dataclass(frozen=True)
class Clock(Message):
    """The world's clock at the start of control frame `frame` (lockstep: answer it)."""

    TYPE_ID = 1
    LAYOUT = [
        ("frame", "Q", 1),
        ("step", "Q", 1),
        ("physics_rate_hz", "I", 1),
        ("world", "I", 1),
        ("sent_unix_ns", "Q", 1),
    ]
    frame: int
    step: int
    physics_rate_hz: int
    world: int = 0  # the world's scenario digest (config.Config.world_id)
    # the world's wall clock (CLOCK_REALTIME) as it published this clock: a receiver's lag
    # (across hosts: plus the offset of their clocks, NTP's or PTP's business); 0: unstamped
    sent_unix_ns: int = 0

    def stamped(self) -> Clock:
        """This clock as it leaves the world now."""
        # built directly: dataclasses.replace costs twice as much, once a frame
        return Clock(self.frame, self.step, self.physics_rate_hz, self.world, time.time_ns())

    @property
    def time_s(self) -> float:
        return self.step / self.physics_rate_hz

    def check(self) -> None:
        if not 1 <= self.physics_rate_hz <= 1_000_000:
            raise DecodeError(f"Clock.physics_rate_hz = {self.physics_rate_hz}: not a rate")
        if self.step >= self.physics_rate_hz * MAX_TIME_MS // 1000:
            raise DecodeError(
                f"Clock.step = {self.step}: {self.time_s:.4g} s, beyond MAVLink's time_boot_ms"
            )


@dataclass(frozen=True)
class Tick(Message):
    """Agent I's tick (world/I/tick): the world's Clock at the agents' rate, with the samples
    of UAV I's position stream that the world published since its previous tick, oldest
    first, each as the stream encodes it. An onboard computer reads, at its tick, what its
    network buffer holds of a 120 Hz stream: handed over with the tick, those samples cost
    one bus delivery a tick instead of one each (docs/bus.md). The stream itself is still
    published, for anyone else who reads it."""

    TYPE_ID = 9
    clock: Clock
    samples: tuple = ()  # bytes, each one sample's encoding

    _COUNT = struct.Struct("<H")  # the samples, then each one's length before it
    MAX_SAMPLES = 2**16 - 1

    @classmethod
    def encode_clock(cls, clock: Clock) -> bytes:
        """A tick's first part, the same for every UAV's tick of a step (the world encodes
        it once a step, then each UAV's samples: `encode_samples`)."""
        return _HEADER.pack(SCHEMA_VERSION, cls.TYPE_ID) + clock.encode()[_HEADER.size :]

    @classmethod
    def encode_samples(cls, samples) -> bytes:
        if len(samples) > cls.MAX_SAMPLES:
            raise ValueError(f"Tick: {len(samples)} samples, at most {cls.MAX_SAMPLES}")
        count = cls._COUNT.pack
        return count(len(samples)) + b"".join(count(len(x)) + x for x in samples)

    def encode(self) -> bytes:
        return self.encode_clock(self.clock) + self.encode_samples(self.samples)

    @classmethod
    def decode(cls, data: bytes):
        data = bytes(data)
        _check_header(data, cls.TYPE_ID)
        at = _HEADER.size + Clock._struct.size
        if len(data) < at + cls._COUNT.size:
            raise DecodeError(f"Tick: {len(data)} bytes, shorter than its clock and count")
        clock = Clock(*Clock._struct.unpack_from(data, _HEADER.size))
        clock.check()
        (count,) = cls._COUNT.unpack_from(data, at)
        at += cls._COUNT.size
        samples = []
        for k in range(count):
            if len(data) < at + cls._COUNT.size:
                raise DecodeError(f"Tick: truncated at sample {k + 1} of {count}")
            (size,) = cls._COUNT.unpack_from(data, at)
            at += cls._COUNT.size
            if len(data) < at + size:
                raise DecodeError(f"Tick: sample {k + 1} of {count} truncated")
            samples.append(data[at : at + size])
            at += size
        if at != len(data):
            raise DecodeError(f"Tick: {len(data) - at} bytes after its {count} samples")
        return cls(clock, tuple(samples))


class ReceiveLag:
    """How late a process receives the world's stamped messages, on the wall clock (ms):
    the network's and the middleware's cost, as a user of a multi-host run needs to see it."""

    CAP = 1_000_000  # samples kept (8 MB): an hour of 200 Hz clocks and more

    def __init__(self, of: str):
        self.of = of
        self.ms: list[float] = []

    def add(self, sent_unix_ns: int, received_unix_ns: int) -> None:
        if sent_unix_ns and len(self.ms) < self.CAP:
            self.ms.append((received_unix_ns - sent_unix_ns) / 1e6)

    def summary(self) -> dict:
        if not self.ms:
            return {"of": self.of, "samples": 0}
        a = np.asarray(self.ms)
        return {
            "of": self.of,
            "samples": int(a.size),
            "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)),
            "max": float(a.max()),
        }


@dataclass(frozen=True)
class Imu(Message):
    """Specific force (it includes the tether's pull), angular rate and magnetic field, in
    body FLU."""

    TYPE_ID = 2
    LAYOUT = [
        ("uav", "B", 1),
        ("step", "Q", 1),
        ("accel_flu_m_s2", "d", 3),
        ("gyro_flu_rad_s", "d", 3),
        ("mag_flu_gauss", "d", 3),
    ]
    uav: int
    step: int
    accel_flu_m_s2: np.ndarray
    gyro_flu_rad_s: np.ndarray
    mag_flu_gauss: np.ndarray

    def check(self) -> None:
        _within(self, "accel_flu_m_s2", IMU_ACCEL_RANGE_M_S2)
        _within(self, "gyro_flu_rad_s", IMU_GYRO_RANGE_RAD_S)
        _within(self, "mag_flu_gauss", IMU_MAG_RANGE_GAUSS)


@dataclass(frozen=True)
class Pose(Message):
    """Motion capture: position ENU and attitude (body FLU -> ENU quaternion [w, x, y, z])."""

    TYPE_ID = 3
    LAYOUT = [("uav", "B", 1), ("step", "Q", 1), ("pos_enu_m", "d", 3), ("quat", "d", 4)]
    uav: int
    step: int
    pos_enu_m: np.ndarray
    quat: np.ndarray

    def check(self) -> None:
        _within(self, "pos_enu_m", POSITION_RANGE_M)
        if abs(math.sqrt(float(self.quat @ self.quat)) - 1.0) > 0.01:
            raise DecodeError("Pose.quat: not a unit quaternion")


# AgentStatus.release_step of an agent that is done (or gone): it holds no step back
RELEASE_ALL = 2**63 - 1

FIX_NONE, FIX_3D, FIX_RTK_FLOAT, FIX_RTK_FIXED = 1, 3, 5, 6  # GPS_RAW_INT's fix_type values

# What a sensor can report at all, per axis: a MEMS IMU's full scale (±16 g, ±2000 °/s,
# ±16 gauss) and a flight's reach from the world origin. A sample beyond is not a
# measurement (the world's models stay far inside): dropped, so that a forged 1e300 cannot
# overflow an estimator into nan.
IMU_ACCEL_RANGE_M_S2 = 16 * 9.80665
IMU_GYRO_RANGE_RAD_S = math.radians(2000.0)
IMU_MAG_RANGE_GAUSS = 16.0
POSITION_RANGE_M = 100_000.0
VELOCITY_RANGE_M_S = 1_000.0


def _within(msg, field: str, limit: float) -> None:
    v = getattr(msg, field)
    if float(np.abs(v).max()) > limit:
        raise DecodeError(f"{type(msg).__name__}.{field}: beyond ±{limit:g}, not a measurement")


@dataclass(frozen=True)
class GnssFix(Message):
    """A GNSS (plain or RTK) solution in local ENU metres from the world origin. fix_type is
    MAVLink's GPS_FIX_TYPE (1 no fix, 3 3-D, 5 RTK float, 6 RTK fixed); accuracies are 1 σ;
    satellites: the number the solution uses, as a receiver reports it (GPS_RAW_INT's)."""

    TYPE_ID = 4
    LAYOUT = [
        ("uav", "B", 1),
        ("step", "Q", 1),
        ("fix_type", "B", 1),
        ("satellites", "B", 1),
        ("pos_enu_m", "d", 3),
        ("vel_enu_m_s", "d", 3),
        ("h_acc_m", "d", 1),
        ("v_acc_m", "d", 1),
    ]
    uav: int
    step: int
    fix_type: int
    satellites: int
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    h_acc_m: float
    v_acc_m: float

    def check(self) -> None:
        _within(self, "pos_enu_m", POSITION_RANGE_M)
        _within(self, "vel_enu_m_s", VELOCITY_RANGE_M_S)
        for name in ("h_acc_m", "v_acc_m"):
            if not 0.0 <= getattr(self, name) <= POSITION_RANGE_M:
                raise DecodeError(f"GnssFix.{name} = {getattr(self, name)}: not an accuracy")


@dataclass(frozen=True)
class PayloadPosition(Message):
    """UWB position of the payload, ENU (validation only: never for agents)."""

    TYPE_ID = 5
    LAYOUT = [("step", "Q", 1), ("pos_enu_m", "d", 3)]
    step: int
    pos_enu_m: np.ndarray


ACT_ROTOR = 0  # values: normalised rotor speed commands 0..1, ArduPilot quad-X order
ACT_WRENCH = 1  # values: collective thrust N, body FLU torques N m


@dataclass(frozen=True)
class ActuatorCommand(Message):
    """A UAV's actuator command for control frame `frame`."""

    TYPE_ID = 6
    LAYOUT = [("uav", "B", 1), ("frame", "Q", 1), ("kind", "B", 1), ("values", "d", 4)]
    uav: int
    frame: int
    kind: int
    values: np.ndarray

    @classmethod
    def decode(cls, data: bytes):
        msg = super().decode(data)
        if msg.kind not in (ACT_ROTOR, ACT_WRENCH):
            raise DecodeError(f"ActuatorCommand.kind {msg.kind}: unknown")
        return msg


@dataclass(frozen=True)
class Truth(Message):
    """Ground truth of every body, for recording only."""

    TYPE_ID = 7
    step: int
    uav_pos_m: np.ndarray  # (N, 3)
    uav_vel_m_s: np.ndarray  # (N, 3)
    uav_quat: np.ndarray  # (N, 4)
    uav_omega_rad_s: np.ndarray  # (N, 3) body FLU
    tension_n: np.ndarray  # (N,)
    thrust_n: np.ndarray  # (N,) collective rotor thrust
    payload_pos_m: np.ndarray  # (3,)
    payload_vel_m_s: np.ndarray  # (3,)
    wind_m_s: np.ndarray  # (3,): at the payload (each body has its own: world/wind.py)

    _HEAD = struct.Struct("<QB")
    _PER_UAV = 3 + 3 + 4 + 3 + 1 + 1
    _TAIL = 9

    def values(self) -> np.ndarray:
        """The body's numbers in order: per UAV position, velocity, quaternion, body rates,
        tension, thrust; then the payload's position and velocity and the wind (the order of
        truth.csv's columns after t_s and step: records.truth_columns)."""
        per = np.hstack(
            [
                self.uav_pos_m,
                self.uav_vel_m_s,
                self.uav_quat,
                self.uav_omega_rad_s,
                self.tension_n[:, None],
                self.thrust_n[:, None],
            ]
        )
        tail = np.concatenate([self.payload_pos_m, self.payload_vel_m_s, self.wind_m_s])
        return np.concatenate([per.ravel(), tail])

    def encode(self, values: np.ndarray | None = None) -> bytes:
        """`values`: this message's values(), if the caller has them already."""
        values = self.values() if values is None else values
        return self.encode_values(self.step, self.tension_n.shape[0], values)

    @classmethod
    def encode_values(cls, step: int, n: int, values: np.ndarray) -> bytes:
        """The message of `n` UAVs at `step` whose values() are `values`, without the
        message (the world's truth rows: world/truth.py)."""
        return (
            _HEADER.pack(SCHEMA_VERSION, cls.TYPE_ID)
            + cls._HEAD.pack(step, n)
            + values.astype("<f8").tobytes()
        )

    @classmethod
    def decode(cls, data: bytes):
        data = bytes(data)
        _check_header(data, cls.TYPE_ID)
        if len(data) < _HEADER.size + cls._HEAD.size:
            raise DecodeError("Truth: truncated")
        step, n = cls._HEAD.unpack_from(data, _HEADER.size)
        start = _HEADER.size + cls._HEAD.size
        want = 8 * (n * cls._PER_UAV + cls._TAIL)
        if len(data) - start != want:
            raise DecodeError(f"Truth: {len(data) - start} body bytes for {n} UAVs, want {want}")
        vals = np.frombuffer(data, dtype="<f8", offset=start)
        if not np.all(np.isfinite(vals)):
            raise DecodeError("Truth: non-finite value")
        per = vals[: n * cls._PER_UAV].reshape(n, cls._PER_UAV)
        tail = vals[n * cls._PER_UAV :]
        return cls(
            step,
            per[:, 0:3].copy(),
            per[:, 3:6].copy(),
            per[:, 6:10].copy(),
            per[:, 10:13].copy(),
            per[:, 13].copy(),
            per[:, 14].copy(),
            tail[0:3].copy(),
            tail[3:6].copy(),
            tail[6:9].copy(),
        )


# AgentStatus.phase
PHASES = ("start", "mission", "takeoff", "formation", "track", "land", "done", "failed")
PHASE = {name: k for k, name in enumerate(PHASES)}


@dataclass(frozen=True)
class AgentStatus(Message):
    """Agent I at its tick `step`: phase, what it measured and wanted, its observer's
    estimates, its command. ENU, SI. Also the lockstep gate: the agent's autopilot may answer
    clocks up to `release_step` once it has received `mav_sent` MAVLink messages from it
    (tetherlab.autopilot.process, docs/agents.md)."""

    TYPE_ID = 8
    MAY_BE_UNKNOWN = frozenset(
        ["pos_meas_m", "pos_des_m", "vel_des_m_s", "vel_est_m_s", "xi_est_m_s2", "accel_cmd_m_s2"]
    )
    LAYOUT = [
        ("uav", "B", 1),
        ("phase", "B", 1),
        ("step", "Q", 1),
        ("release_step", "Q", 1),
        ("mav_sent", "Q", 1),
        ("pos_meas_m", "d", 3),
        ("pos_des_m", "d", 3),
        ("vel_des_m_s", "d", 3),
        ("vel_est_m_s", "d", 3),
        ("xi_est_m_s2", "d", 3),
        ("accel_cmd_m_s2", "d", 3),
    ]
    uav: int
    phase: int
    step: int
    release_step: int
    mav_sent: int
    pos_meas_m: np.ndarray
    pos_des_m: np.ndarray
    vel_des_m_s: np.ndarray
    vel_est_m_s: np.ndarray
    xi_est_m_s2: np.ndarray  # ξ̂ of eq. 35: the tether's pull and disturbances per unit mass
    accel_cmd_m_s2: np.ndarray  # u of eq. 34 / 37, sent as the acceleration target

    @staticmethod
    def _check_phase(phase: int) -> None:
        if phase >= len(PHASES):
            raise DecodeError(f"AgentStatus.phase {phase}: unknown")

    @classmethod
    def decode(cls, data: bytes):
        msg = super().decode(data)
        cls._check_phase(msg.phase)
        return msg

    @classmethod
    def gate_of(cls, data: bytes) -> tuple[int, int, int]:
        """(uav, release_step, mav_sent) of a state that `decode` would take, without the
        message: what a lockstep gate reads of every state, on the world's critical path."""
        uav, phase, _, release_step, mav_sent = cls.unpack_checked(data)[:5]
        cls._check_phase(phase)
        return uav, release_step, mav_sent


def field_names(cls) -> list[str]:
    return [f.name for f in fields(cls)]
