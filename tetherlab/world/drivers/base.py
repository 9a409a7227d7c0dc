"""The interface every vehicle driver implements, and what a driver may use of the world.

The world loop, per control frame k at step s (world/process.py):

    announce(Clock k)     before realtime pacing: vehicles computing elsewhere start now
    start_frame(Clock k)  at the frame's wall time: vehicles stepped here compute now
    wait                  until no driver has `missing(k)` UAVs (lockstep; some always)
    apply(s, rotor_cmd)   each driver writes its UAVs' rotor commands
    ... the physics steps the frame; on_sample(...) for every sensor sample ...
    end_frame(s + f)      each driver answers what it owes for the frame (a SITL's reply)

While the world waits it calls `serve()` on every driver (work that must run on the world's
thread) and sleeps on the one condition in `WorldPort.cond`, which every driver's receiving
thread notifies when it brings something: one wait covers every kind of vehicle.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...bus import messages as m
from ...bus.session import log_drop
from ...scenario import Config

log = logging.getLogger("tetherlab.world")


@dataclass
class Counters:
    """The world's, for its summary; drivers count their own in `summary()`."""

    frames: int = 0
    lockstep_timeouts: dict = field(default_factory=dict)  # uav -> count
    deadline_misses: int = 0
    dropped_commands: dict = field(default_factory=dict)  # reason -> count
    stalls: int = 0  # realtime: pacing restarted after falling behind by over STALL_S


@dataclass
class WorldPort:
    """What a driver may use of the world."""

    cfg: Config
    run: str
    gate_agents: bool  # lockstep: no vehicle steps past what its agent has released
    rate_hz: int  # physics steps per second
    record_dir: Path | None
    physics: object  # world.system.Physics: the state, and `evaluate` for accelerations
    counters: Counters
    # every driver's receiving thread notifies this one condition (an RLock's: World.stop
    # may take it from a signal handler in the waiting thread)
    cond: threading.Condition = field(default_factory=threading.Condition)
    event: Callable = lambda step, kind, body, **detail: None
    # wait(missing_now, deadline) -> UAVs still missing: serves every driver meanwhile
    wait: Callable = lambda missing_now, deadline: []
    # with agents (--gate-agents): uav -> the step its agent last released (none yet: absent)
    agent_release: dict = field(default_factory=dict)

    def drop(self, reason: str, detail: str) -> None:
        """A vehicle's message refused: counted by reason, logged (docs/bus.md)."""
        with self.cond:
            d = self.counters.dropped_commands
            d[reason] = n = d.get(reason, 0) + 1
        log_drop("world", f"actuator message ({reason})", detail, n)

    def lockstep_timeout(self, uav: int, what: str) -> None:
        self.counters.lockstep_timeouts[uav] = self.counters.lockstep_timeouts.get(uav, 0) + 1
        log.warning("lockstep timeout: %s", what)


class Driver:
    """One way that UAVs' actuator commands reach the physics. The defaults do nothing."""

    kind = ""
    answers = True  # the world waits for these vehicles (the start-up barrier, lockstep)
    reads_agent_release = False  # gated in lockstep by WorldPort.agent_release
    realtime_only = False  # vehicles on their own clocks (a board in HITL): never lockstep

    def __init__(self, port: WorldPort, uavs: list[int]):
        self.port = port
        self.uavs = list(uavs)

    def warm_up(self) -> None:
        """Compile what the driver runs per sample, before the world says READY (in the
        turn of `compile_group`: runtime/serve.py compile_in_turns)."""

    @property
    def compile_group(self) -> str:
        """Whose kernels warm_up compiles: processes compiling the same group take turns."""
        return self.kind

    def open(self, session) -> None:
        """Subscribe, bind, start threads: before READY."""

    def ready_info(self) -> dict:
        """Keys merged into the world's READY line (where clients reach these vehicles)."""
        return {}

    def on_samples(self, stream: str, samples, rows: list[int]) -> list[int]:
        """A sensor's sample (world/sensors.py Samples: every UAV's row at once) for this
        driver's UAVs at `rows` (UAV - 1); the rows that need not go on the bus (nobody
        there reads them). By default each row's message to `on_sample`."""
        return [j for j in rows if self.on_sample(j + 1, stream, samples.message(j))]

    def sensor_lane(self, sensor) -> Callable | None:
        """For a sensor every row of which this driver takes (the world asks a driver of
        every UAV) and nobody on the bus reads: `take(snapshot)`, which samples it and hands
        the sample on in one go, in place of the sample's record and `on_samples`; or None.
        The world takes the general path while a fault holds the sensor."""
        return None

    def on_sample(self, uav: int, stream: str, msg) -> bool:
        """A sensor sample of `uav` as the world measured it; True when it needs not go on
        the bus (nobody there reads it)."""
        return False

    def announce(self, clock: m.Clock) -> None:
        """Frame `clock.frame` begins: before realtime pacing."""

    def start_frame(self, clock: m.Clock) -> None:
        """Frame `clock.frame` begins: at its wall time."""

    def serve(self) -> None:
        """On the world's thread while it waits: handle what has arrived. Never blocks."""

    def has_work(self) -> bool:
        """Called with `port.cond` held: something arrived that `serve` would handle."""
        return False

    def missing(self, frame: int, lockstep: bool) -> list[int]:
        """Called with `port.cond` held: UAVs that have not answered `frame` yet and that the
        world must wait for (`lockstep` False: only those that always block, a SITL)."""
        return []

    def missing_text(self, uavs: list[int]) -> str:
        return f"no answer from UAV(s) {uavs} ({self.kind})"

    def apply(self, step: int, rotor_cmd: np.ndarray, tension_n: np.ndarray) -> None:
        """Write this driver's UAVs' rows of `rotor_cmd` (N, 4) for the frame from `step`."""

    def end_frame(self, step: int, rotor_cmd: np.ndarray, wind, force) -> None:
        """The frame has been stepped up to `step` with `rotor_cmd` held, under `wind`
        (m/s) and external `force` (N): answer what is owed for it."""

    def restore_vehicle(self, u: int, initial) -> None:
        """UAV I's state as `initial` (the run's start): a restarted SITL's vehicle."""
        i, s = u - 1, self.port.physics.state
        for name in ("uav_pos_m", "uav_vel_m_s", "uav_quat", "uav_omega_rad_s", "rotor_speed"):
            getattr(s, name)[i] = getattr(initial, name)[i]
        s.engaged[i] = initial.engaged[i]

    def summary(self) -> dict:
        """Keys merged into the world's summary."""
        return {}

    def close(self, reason: str | None) -> None:
        """Undo `open`; `reason` is why the world stopped."""
