"""The schemas of the JSON records of a run, and of a recorded table's row: checked wherever a
record is taken in, so that a record that does not fit never reaches a file or a figure.

- The ground station checks what comes off the bus: a world event (world/0/events), the
  world's status (world/0/status: the fields the station reads of it) and an agent's summary
  (agent/<I>/summary). A record that does not fit is dropped and counted, as a malformed
  binary sample is (docs/bus.md); a forged one had been recorded, and failed every report.
- `tetherlab report` checks every line it reads back: events.jsonl (the world's events as
  the station relayed them, and the station's own), world_events.jsonl, and the rows of
  truth.csv, agent<I>.csv and uwb.csv. A line that does not fit is skipped and named.

A world event is one of the kinds world/process.py and its drivers emit (`_event`,
`_mode_events`, the fault injector, a SITL's restart), with its own fields and nothing more; its
time is a step of the world (t_s = step / physics rate) within what a world can step. Pure:
data in, a checked copy or a RecordError out.
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Any, ClassVar, Literal

from pydantic import (
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from ..scenario.fields import _Strict
from ..scenario.loading import _key, _lookup
from ..scenario.schema import FAULT_KINDS
from .messages import MAX_TIME_MS, PHASES


class RecordError(ValueError):
    """A record that does not fit its schema; str() names the key, the value and why."""


# No world steps past MAVLink's time_boot_ms (its Clock decoder refuses a later clock), at
# most at the decoder's fastest physics rate, 10^6 Hz.
MAX_SIM_TIME_S = MAX_TIME_MS / 1000.0
MAX_STEP = MAX_TIME_MS * 1000
# A world event is a hundred bytes; a status or summary a few kB (with its autopilots' and
# parameters' figures): far above either, and a forged megabyte is not parsed.
EVENT_MAX_BYTES = 4096
SUMMARY_MAX_BYTES = 1 << 20

SimTime = Annotated[float, Field(ge=0.0, le=MAX_SIM_TIME_S)]
Step = Annotated[int, Field(ge=0, le=MAX_STEP)]
Count = Annotated[int, Field(ge=0, le=2**63 - 1)]
NonNegative = Annotated[float, Field(ge=0.0)]
Word = Annotated[str, Field(max_length=64)]  # a name: a mode, a scheduling class
Text = Annotated[str, Field(max_length=4096)]  # a sentence: a STATUSTEXT, a stop reason


class _Record(_Strict):
    """A record's schema: as a scenario's (no "1" -> 1 coercion, ints stand for floats, no
    nan or inf, no unknown key)."""


def _body_of_run(body: str, bodies: tuple[str, ...], info: ValidationInfo) -> str:
    """A body the scenario has: uav<I> (I in 1..n_uavs of the context), or one of `bodies`'
    others ("payload", "gcs")."""
    n = (info.context or {}).get("n_uavs")
    if body.startswith("uav") and "uav" in bodies:
        digits = body[3:]
        if digits.isascii() and digits.isdigit() and not digits.startswith("0"):
            if n is None or int(digits) <= n:
                return body
            raise ValueError(f"the scenario has UAVs 1..{n}")
    elif body in bodies:
        return body
    names = ["uav<I>" if b == "uav" else b for b in bodies]
    raise ValueError(f"expected {' or '.join(names)}")


class _Event(_Record):
    t_s: SimTime
    body: Annotated[str, Field(max_length=16)]
    BODIES: ClassVar[tuple[str, ...]] = ("uav",)

    @field_validator("body")
    @classmethod
    def _body(cls, body: str, info: ValidationInfo) -> str:
        return _body_of_run(body, cls.BODIES, info)


class _WorldEvent(_Event):
    step: Step

    @model_validator(mode="after")
    def _a_step_of_the_world(self, info: ValidationInfo):
        rate = (info.context or {}).get("physics_rate_hz")
        if rate and abs(self.t_s * rate - self.step) > 0.5:
            raise ValueError(f"t_s = {self.t_s} is not step {self.step} at {rate} Hz")
        return self


class TetherSlack(_WorldEvent):
    kind: Literal["tether_slack"]


class TetherTaut(_WorldEvent):
    kind: Literal["tether_taut"]
    impulse_n_s: float  # the snatch: the rigid tether's impulse
    peak_tension_n: float  # what a line of tethers.stiffness_n_m would have carried


class Contact(_WorldEvent):
    kind: Literal["touchdown", "liftoff"]
    BODIES: ClassVar[tuple[str, ...]] = ("uav", "payload")


class FaultEvent(_WorldEvent):
    kind: Literal["fault"]
    fault: Literal[FAULT_KINDS]  # type: ignore[valid-type]
    what: Literal["start", "end"]


class AutopilotRestart(_WorldEvent):
    kind: Literal["autopilot_restart"]
    what: Text


class LateFrame(_WorldEvent):
    """A realtime frame started more than a control period after its wall time."""

    kind: Literal["late_frame"]
    late_ms: Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
    BODIES: ClassVar[tuple[str, ...]] = ("world",)


WORLD_EVENTS: dict[str, type[_WorldEvent]] = {
    "tether_slack": TetherSlack,
    "tether_taut": TetherTaut,
    "touchdown": Contact,
    "liftoff": Contact,
    "fault": FaultEvent,
    "autopilot_restart": AutopilotRestart,
    "late_frame": LateFrame,
}


# ---- the ground station's own events (gcs/station.py), in events.jsonl ---------------------


class Phase(_WorldEvent):  # at the agent's tick, a step of the world
    kind: Literal["phase"]
    phase: Literal[PHASES]  # type: ignore[valid-type]


class VehicleEvent(_Event):
    kind: Literal["vehicle"]
    what: Literal["text", "mode", "armed", "disarmed"]
    vehicle_time_s: SimTime | None = None  # its time_boot_ms
    mode: Word | None = None
    severity: Annotated[int, Field(ge=0, le=255)] | None = None  # STATUSTEXT's, a uint8
    text: Text | None = None


class StationEvent(_Event):
    kind: Literal["gcs"]
    BODIES: ClassVar[tuple[str, ...]] = ("gcs",)
    what: Literal["mission", "run over"]
    reason: Text | None = None
    # the mission's schedule (station.py's self.mission)
    track_at_s: SimTime | None = None
    track_s: SimTime | None = None
    land_timeout_s: SimTime | None = None
    start_s: SimTime | None = None


class AgentLost(_Event):
    kind: Literal["agent_lost"]
    expected: bool


RECORDED_EVENTS: dict[str, type[_Event]] = {
    **WORLD_EVENTS,
    "phase": Phase,
    "vehicle": VehicleEvent,
    "gcs": StationEvent,
    "agent_lost": AgentLost,
}


# ---- what the station reads of the world's status and an agent's summary ------------------


class WorldStatus(_Record):
    """The world's status (its summary so far): the station reads these three."""

    model_config = ConfigDict(extra="allow")
    sim_time_s: SimTime
    real_time_factor: NonNegative
    sent_unix_ns: Count


class ReceiveLagSummary(_Record):
    """messages.ReceiveLag.summary(): no figures until a sample came."""

    of: Word
    samples: Count
    # a figure between hosts whose clocks differ may be negative
    p50: float | None = None
    p99: float | None = None
    max: float | None = None

    @model_validator(mode="after")
    def _figures_with_samples(self):
        if self.samples and None in (self.p50, self.p99, self.max):
            raise ValueError(f"{self.samples} samples and no p50, p99, max")
        return self


class AgentSummary(_Record):
    """An agent's summary as it ends (agents/process.py `summary`): the fields the report
    and the verdict read are typed; the others are kept as they came."""

    model_config = ConfigDict(extra="allow")
    uav: Annotated[int, Field(ge=1)]
    ticks: Count | None = None
    missed_ticks: Count | None = None
    jitter_ms_p99: NonNegative | None = None
    scheduling: Word | None = None
    dropped_samples: dict[Word, Count] | None = None
    link_fault_samples: dict[Word, Count] | None = None
    # [from, to] sim s with no position (to: none while it lasted to the end)
    position_losses: (
        list[Annotated[list[SimTime | None], Field(min_length=2, max_length=2)]] | None
    ) = None
    receive_lag_ms: ReceiveLagSummary | None = None

    @field_validator("uav")
    @classmethod
    def _uav_of_run(cls, uav: int, info: ValidationInfo) -> int:
        n = (info.context or {}).get("n_uavs")
        if n is not None and uav > n:
            raise ValueError(f"the scenario has UAVs 1..{n}")
        return uav


# ---- every process's summary, as run.json holds it (what the verdict reads) ----------------


class AutopilotSummary(_Record):
    """An autopilot's summary (autopilot/process.py), in a process of its own or hosted by
    the world: the MAVLink input it refused, the world's clocks it passed over."""

    model_config = ConfigDict(extra="allow")
    skipped_clocks: Count = 0
    bad_frames: Count = 0
    rejected_signature: Count = 0
    rejected_targets: Count = 0
    dropped_samples: dict[Word, Count] = {}  # malformed bus samples, by stream

    def refused(self) -> dict[str, int]:
        keys = ("bad_frames", "rejected_signature", "rejected_targets")
        out = {k: getattr(self, k) for k in keys if getattr(self, k)}
        if sum(self.dropped_samples.values()):
            out["dropped_samples"] = sum(self.dropped_samples.values())
        return out


class RoundTrip(_Record):
    """Wall ms from a HIL_SENSOR to its HIL_ACTUATOR_CONTROLS (backends/px4/link.py)."""

    p50: NonNegative
    p99: NonNegative
    max: NonNegative
    of: Count


class HitlLink(_Record):
    """A HITL board's serial link (backends/px4_hitl/serial_link.py figures)."""

    model_config = ConfigDict(extra="allow")
    device: Text
    late_frames: Count = 0
    to_board_bytes_s: NonNegative = 0.0
    from_board_bytes_s: NonNegative = 0.0
    closed: Text | None = None


class WorldSummary(_Record):
    """The world's summary as it ends (world/process.py `summary`)."""

    model_config = ConfigDict(extra="allow")
    sim_time_s: SimTime | None = None
    real_time_factor: NonNegative | None = None
    speedup: NonNegative | None = None  # realtime: the pace asked for
    frames: Count = 0
    deadline_misses: Count = 0
    stalls: Count = 0
    lockstep_timeouts: dict[Word, Count] = {}  # UAV -> count
    dropped_commands: dict[Word, Count] = {}  # reason -> count
    autopilots: dict[Word, AutopilotSummary | None] = {}  # hosted, by UAV
    bus_intruders: dict[Word, Any] | None = None
    dropped_samples: dict[Word, Count] | None = None  # malformed agent states, missions
    scheduling: Text | None = None  # what the world's loop got (sched.py)
    px4_round_trip_ms: dict[Word, RoundTrip | None] | None = None  # PX4, SITL or HITL
    px4_hitl: dict[Word, HitlLink] | None = None  # HITL boards, by UAV


class StationSummary(_Record):
    """The ground station's summary (gcs/station.py)."""

    model_config = ConfigDict(extra="allow")
    stop_reason: Text | None = None
    dropped_samples: dict[Word, Count] | None = None
    bus_intruders: dict[Word, Any] | None = None


class RunSummaries:
    """run.json's `summaries`, each checked by its process's schema: `world`, `station`,
    `agents` and `autopilots` by UAV; `unfit` names each that did not fit (a process that
    died before its summary has none, which is not a misfit)."""

    def __init__(self, summaries: dict | None, n_uavs: int | None = None):
        self.world: WorldSummary | None = None
        self.station: StationSummary | None = None
        self.agents: dict[int, AgentSummary] = {}
        self.autopilots: dict[int, AutopilotSummary] = {}
        self.unfit: list[str] = []
        for name, raw in sorted((summaries or {}).items()):
            if not raw:
                continue
            if name == "world":
                self.world = self._take(name, WorldSummary, raw, n_uavs)
            elif name == "gcs":
                self.station = self._take(name, StationSummary, raw, n_uavs)
            elif name.startswith("agent") and name[5:].isdigit():
                agent = self._take(name, AgentSummary, raw, n_uavs)
                if agent is not None:
                    self.agents[agent.uav] = agent
            elif name.startswith("autopilot") and name[9:].isdigit():
                ap = self._take(name, AutopilotSummary, raw, n_uavs)
                if ap is not None:
                    self.autopilots[int(name[9:])] = ap
        for u, ap in ((self.world.autopilots if self.world else None) or {}).items():
            if ap is not None and u.isdigit():
                self.autopilots[int(u)] = ap

    def _take(self, name: str, model: type[_Record], raw: Any, n_uavs: int | None):
        try:
            return model.model_validate(raw, context={"n_uavs": n_uavs})
        except ValidationError as err:
            e = err.errors()[0]
            self.unfit.append(f"{name}: key '{_key(tuple(e['loc']))}': {e['msg']}")
            return None


# ---- checking ----------------------------------------------------------------------------


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:60] + f"... ({len(text)} characters)"


def _check(model: type[_Record], obj: Any, context: dict) -> dict:
    try:
        rec = model.model_validate(obj, context=context)
    except ValidationError as err:
        whys = []
        for e in err.errors():
            loc = tuple(e["loc"])
            msg = e["msg"].removeprefix("Value error, ")
            if e["type"] == "missing":
                whys.append(f"missing key '{_key(loc)}'")
            elif e["type"] == "extra_forbidden":
                whys.append(f"unknown key '{_key(loc)}'")
            elif not loc:
                whys.append(msg)
            else:
                whys.append(f"key '{_key(loc)}' = {_short(_lookup(obj, loc))}: {msg}")
        raise RecordError("; ".join(whys)) from None
    checked = rec.model_dump(exclude_unset=True)
    return {k: checked[k] for k in obj}  # in the writer's order


def json_object(data: bytes | str, max_bytes: int) -> dict:
    """A JSON object of at most `max_bytes`, or a RecordError (an array, null, garbage, bytes
    that are not UTF-8, nesting too deep to parse)."""
    if len(data) > max_bytes:
        raise RecordError(f"{len(data)} bytes: more than the {max_bytes} a record may have")
    try:
        obj = json.loads(data)
    except (ValueError, RecursionError):  # UnicodeDecodeError is a ValueError
        raise RecordError("not JSON") from None
    if not isinstance(obj, dict):
        raise RecordError(f"not a JSON object (a {type(obj).__name__})")
    return obj


def _event(obj: Any, kinds: dict, what: str, n_uavs: int, physics_rate_hz: int) -> dict:
    if not isinstance(obj, dict):
        obj = json_object(obj, EVENT_MAX_BYTES)
    kind = obj.get("kind")
    model = kinds.get(kind) if isinstance(kind, str) else None
    if model is None:
        raise RecordError(f"kind = {_short(kind)}: not {what} ({', '.join(kinds)})")
    return _check(model, obj, {"n_uavs": n_uavs, "physics_rate_hz": physics_rate_hz})


def world_event(data: bytes | dict, *, n_uavs: int, physics_rate_hz: int) -> dict:
    """A world event off the bus (or a line of world_events.jsonl), checked."""
    return _event(data, WORLD_EVENTS, "an event the world sends", n_uavs, physics_rate_hz)


def recorded_event(data: bytes | dict, *, n_uavs: int, physics_rate_hz: int) -> dict:
    """A line of events.jsonl: a world event the station relayed, or one of its own."""
    return _event(data, RECORDED_EVENTS, "an event a run records", n_uavs, physics_rate_hz)


def world_status(data: bytes | dict) -> dict:
    obj = data if isinstance(data, dict) else json_object(data, SUMMARY_MAX_BYTES)
    return _check(WorldStatus, obj, {})


def agent_summary(data: bytes | dict, *, n_uavs: int) -> dict:
    obj = data if isinstance(data, dict) else json_object(data, SUMMARY_MAX_BYTES)
    return _check(AgentSummary, obj, {"n_uavs": n_uavs})


# ---- a recorded table's row ----------------------------------------------------------------


def table_row(
    header: list[str], fields: list[str], *, words: dict[str, tuple] | None = None, nan_ok=False
) -> list:
    """A CSV row of a recorded table (records.py's columns), its numbers as floats: one
    field per column; `words` are the columns that hold one of their names (agent<I>.csv's
    phase), every other a number, finite but where `nan_ok` (an agent's vector it does not
    know yet is nan, as its AgentStatus was); t_s and step a time of the run."""
    if len(fields) != len(header):
        raise RecordError(f"{len(fields)} fields, the header has {len(header)}")
    out: list = []
    for name, text in zip(header, fields, strict=True):
        allowed = (words or {}).get(name)
        if allowed is not None:
            if text not in allowed:
                raise RecordError(f"key '{name}' = {_short(text)}: expected one of {allowed}")
            out.append(text)
            continue
        try:
            x = float(text)
        except ValueError:
            raise RecordError(f"key '{name}' = {_short(text)}: not a number") from None
        limit = {"t_s": MAX_SIM_TIME_S, "step": MAX_STEP}.get(name)
        if limit is not None:
            if not 0.0 <= x <= limit:  # nan too
                raise RecordError(f"key '{name}' = {_short(text)}: not a time of the run")
        elif math.isinf(x) or (math.isnan(x) and not nan_ok):
            raise RecordError(f"key '{name}' = {_short(text)}: not finite")
        out.append(x)
    return out
