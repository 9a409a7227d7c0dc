"""The world process: steps the physics, publishes clock, sensors and truth over Zenoh, and
takes each UAV's actuator commands from its vehicle driver (world/drivers/).

Time. Sim time is an integer count of physics steps. The world advances in control frames
of physics_rate / control_rate steps. At the start of frame k (step s) it announces Clock(k),
after every sensor sample due at or before s; each UAV's vehicle answers for frame k (an
autopilot's ActuatorCommand, a SITL's servo frame). Lockstep: the world waits for every
answer (up to lockstep_timeout_s, then holds the last command and counts a timeout), so a run
is a pure function of its configuration and seed. Realtime: frames are paced to the wall
clock, the latest command is used (a SITL, which blocks on its reply, is still waited for),
and a frame started late is a deadline miss.

Which driver flies which UAV: `drivers` ({kind: UAVs}, `world --driver KIND:UAVS`); every
UAV neither named nor scripted by the scenario is a `bus` autopilot (its own process).

Robustness. A malformed, wrong-version or non-finite command, or one for another UAV, is
dropped, counted and logged; the last good command is held. Nothing received can raise in
the loop. A run that stops early (signal, error) still writes its recording and summary.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from ..bus import messages as m
from ..bus.keys import agent_key, mission_key, over_key
from ..bus.session import intruder_counts, on_departure
from ..runtime.sched import ask_fifo, ask_nice, freeze_start_up_objects
from ..runtime.serve import announce, busy_while, compile_in_turns
from ..runtime.shell import ProcessShell
from ..scenario import Config, ConfigError
from . import drivers as vehicle_drivers
from . import kernels as ph
from . import truth
from .drivers import Counters, WorldPort, assign
from .environment import Environment
from .fault_injector import FaultInjector
from .physics import Physics, initial_state, params_from_config
from .publishers import WorldPublishers
from .record import WorldRecord
from .sensors import Snapshot, make_sensors
from .sensors import compile_kernels as compile_sensor_kernels

log = logging.getLogger("tetherlab.world")
STALL_S = 0.25
LATE_FRAME_EVENTS = 20  # a realtime run's first late frames, each an event (the rest counted)
ROTOR_FULL = 1.0 - 1e-9  # a rotor command this high is at full speed


class StartupTimeout(RuntimeError):
    """A vehicle the world waits for gave no first answer within world.startup_timeout_s."""


class World(ProcessShell):
    """One run of the world. `run()` returns its summary (also on early stop)."""

    def __init__(
        self,
        cfg: Config,
        *,
        run: str | None = None,
        mode: str | None = None,
        seed: int | None = None,
        duration_s: float | None = None,
        record_dir: Path | None = None,
        endpoint: str | None = None,
        router: str | None = None,
        speedup: float | None = None,
        drivers: dict[str, list[int]] | None = None,
        gate_agents: bool = False,
        supervised: bool = False,
    ):
        sc = cfg.scenario
        # started by a launcher that watches the start-up itself: the barrier waits for
        # every autopilot however long the others take to start (their planning, SITL boot)
        self.supervised = supervised
        # hosted autopilots are the world's: its certificate is theirs
        super().__init__(cfg, "world", run=run, endpoint=endpoint, router=router)
        self.on_stop(self._halt)
        self.cfg = cfg
        self.world_id = cfg.world_id  # on every Clock: vehicles of another scenario refuse it
        self.mode = mode or sc.world.mode
        self.speedup = speedup or sc.world.speedup
        self.seed = sc.seed if seed is None else seed
        self.duration_s = duration_s if duration_s is not None else sc.plan.duration_s
        self.record_dir = record_dir
        w = sc.world
        self.rate = w.physics_rate_hz
        self.frame_steps = w.physics_rate_hz // w.control_rate_hz
        self.params = params_from_config(cfg)
        self.physics = Physics(self.params, initial_state(cfg, self.params))
        n = self.params.n
        self.n = n
        # a snatch impulse J to the peak tension of an elastic line: J sqrt(k / μ)
        p = self.params
        mu = p.uav_mass_kg * p.payload_mass_kg / np.maximum(p.uav_mass_kg + p.payload_mass_kg, 1e-9)
        k = sc.tethers.stiffness_n_m if sc.tethers else 0.0
        self._snatch_gain = np.sqrt(k / np.maximum(mu, 1e-9))
        profiles = (
            ([cfg.imu] if cfg.imu else []) + list(cfg.position_sensors) + list(cfg.payload_sensors)
        )
        self.sensors = make_sensors(profiles, self.rate, n, self.seed)
        self._accel_sensors = [x for x in self.sensors if x.needs_accel]
        self._snapshot: Snapshot | None = None  # what the sensors see (_sample_sensors)
        self.hold_pos = self.physics.state.uav_pos_m.copy()
        self.counters = Counters()
        self.saturated_steps = np.zeros(self.n, dtype=np.int64)  # per UAV, a rotor at full
        self.stopping = False  # set by stop(): every wait ends
        # the run has agents: in lockstep they gate every step (a hosted autopilot or a SITL
        # frame waits for its agent's release); in realtime they gate the start only, so
        # that their start-up (planning, on the same cores) is not paced against the clock
        self.gate_agents = gate_agents and self.mode == "lockstep"
        self.start_gate = gate_agents and self.mode != "lockstep"
        self.port = WorldPort(
            cfg=cfg,
            run=self.run_name,
            gate_agents=self.gate_agents,
            rate_hz=self.rate,
            record_dir=record_dir,
            physics=self.physics,
            counters=self.counters,
            event=self._event,
            wait=self._wait,
        )
        scripted = list(w.scripted.uavs) if w.scripted else []
        self.assignment = assign(n, scripted, drivers or {})  # ValueError names the flag
        kinds = vehicle_drivers.drivers()
        self.drivers = [kinds[k](self.port, uavs) for k, uavs in self.assignment.items()]
        for d in self.drivers:
            if d.realtime_only and self.mode != "realtime":
                raise ValueError(
                    f"driver {d.kind}: its vehicles run on their own clocks and cannot be "
                    "stepped in lockstep; run the world with --realtime"
                )
        # each driver's rows of a sensor sample (UAV - 1)
        self.driver_rows = [(d, frozenset(u - 1 for u in d.uavs)) for d in self.drivers]
        # a sensor one driver takes whole, off the bus: its lane (Driver.sensor_lane)
        self._lanes = {}
        for x in self.sensors:
            for d, mine in self.driver_rows:
                lane = d.sensor_lane(x) if len(mine) == x.rows else None
                if lane is not None:
                    self._lanes[x] = lane
        self.counters.lockstep_timeouts = {u: 0 for d in self.drivers if d.answers for u in d.uavs}
        self.rotor_cmd = self.physics.hover_command()
        self._warm_up()
        # the wind, turbulence, disturbance and timed forces the bodies meet
        self.env = Environment(cfg, n, self.rate, self.frame_steps, self.seed, self.hold_pos)
        self.truth_every = max(1, self.rate // w.truth_rate_hz)
        self._truth_values = np.empty(truth.row_length(n))  # each truth row, reused
        self.tick_steps = self.rate // sc.agent.rate_hz
        self.events: list[dict] = []
        # the faults the world injects (a tether that breaks, a sensor that stops), timed
        # once the mission says when tracking starts
        self.faults = FaultInjector(
            sc.faults,
            self.physics.break_tether,
            self.sensors,
            lambda step, body, **detail: self._event(step, "fault", body, **detail),
        )
        self.last_summary: dict | None = None  # run()'s, also when it raised (cli/common.py)
        self.over_reason: str | None = None  # the ground station's word that the run is over
        # (step, monotonic wall time) of the agents' recent ticks, and the one the run ended
        # at: the figures' end
        self.tick_walls: deque[tuple[int, float]] = deque(maxlen=4096)
        # the stream the agents position on, and per UAV its samples published since the
        # last tick: they go out with the next one (m.Tick)
        try:
            self.tick_stream: str | None = cfg.agent_position_source
        except ConfigError:  # no agent can fly this scenario; each says why, not the world
            self.tick_stream = None
        self.since_tick: list[list[bytes]] = [[] for _ in range(n)]
        self.run_end: tuple[int, float] | None = None
        self._stepping_ends = threading.Event()  # at a stop, or when the run is over
        self.scheduling = "normal"  # what _ask_priority got
        # the bus side, once `run` has opened its session: publishers, the drivers opened,
        # the subscriptions to the agents and the station
        self.pubs: WorldPublishers | None = None
        self._opened: list = []
        self.agent_subs: list = []
        # the record (--record DIR), open while the world runs
        self.record: WorldRecord | None = None
        # monotonic wall times: stepping began, the pacing base (moves on after a stall),
        # stepping ended
        self.step_wall0: float | None = None
        self.wall0: float | None = None
        self.step_wall1: float | None = None

    def _warm_up(self) -> None:
        """Compile (or load from the cache) every numba kernel now, on a copy of the state,
        so that READY means ready to step at full speed. BUSY lines through each compile:
        on a first run under load one takes tens of seconds, and a launcher counts its
        start-up timeout from the last line. Each group in its own turn (serve.py): two
        worlds starting on a fresh install compile different groups side by side."""
        groups = [
            ("physics", "the physics", self._compile_physics),
            ("sensors", "the sensors", self._compile_sensors),
        ]
        groups += [
            (d.compile_group, f"{type(d).__name__}'s kernels", lambda d=d: self._compile_driver(d))
            for d in self.drivers
        ]
        compile_in_turns(groups)

    @staticmethod
    def _compile_driver(driver) -> None:
        with busy_while(f"compiling {type(driver).__name__}"):
            driver.warm_up()

    def _compile_physics(self) -> None:
        trial = Physics(self.params, self.physics.state.copy())
        with busy_while("compiling the physics", 0, 3):
            trial.step(self.rotor_cmd)
        with busy_while("compiling the physics", 1, 3):
            trial.evaluate(self.rotor_cmd)
        p = self.params
        with busy_while("compiling the physics", 2, 3):
            ph.all_finite(trial.state.y)
            ph.any_at_least(self.rotor_cmd, ROTOR_FULL)
            ph.mix_into(
                np.zeros((1, 4)),
                np.zeros(1, np.int64),
                1,
                p.mix_inv,
                p.rotor_thrust_max_n,
                self.rotor_cmd.copy(),
            )

    def _compile_sensors(self) -> None:
        with busy_while("compiling the sensors"):
            compile_sensor_kernels()
            truth.compile_kernels()

    def _next_output_step(self, step: int) -> int:
        """The next step after which the world has something to do: a sensor's sample or
        publication, a truth row (never `step` itself: what was due there is done)."""
        nxt = (step // self.truth_every + 1) * self.truth_every
        for x in self.sensors:
            nxt = min(nxt, x.next_step)
            if x.queue:
                nxt = min(nxt, x.queue[0][0])
        return max(nxt, step + 1)

    # ---- outputs ------------------------------------------------------------------------

    def _event(self, step: int, kind: str, body: str, **detail) -> None:
        ev = {"t_s": step / self.rate, "step": step, "kind": kind, "body": body, **detail}
        self.events.append(ev)
        line = json.dumps(ev)
        self.pubs.events.put(line)
        if self.record is not None:
            self.record.event(line)

    def _mode_events(self, step: int, out) -> None:
        for i in np.flatnonzero(out.slackened):
            self._event(step, "tether_slack", f"uav{i + 1}")
        for i in np.flatnonzero(out.tautened):
            # the snatch: the impulse the rigid tether took, and the peak a line of the
            # scenario's stiffness would have carried for it (tethers.stiffness_n_m)
            j = float(out.impulse_n_s[i])
            self._event(
                step,
                "tether_taut",
                f"uav{i + 1}",
                impulse_n_s=round(j, 6),
                peak_tension_n=round(j * self._snatch_gain[i], 3),
            )
        for i in np.flatnonzero(out.contact_flipped):
            body = "payload" if i == self.n else f"uav{i + 1}"
            touch = out.contact_n[i] > 0
            self._event(step, "touchdown" if touch else "liftoff", body)

    def _sample_sensors(self, step: int, wind, force) -> None:
        s = self.physics.state
        due = [x for x in self.sensors if step >= x.next_step]
        if due:
            accel = None
            if any(x.needs_accel for x in due):
                ev = self.physics.evaluated  # made with the step to here, when it was asked
                if ev is None:
                    ev = self.physics.evaluate(self.rotor_cmd, wind, force)
                accel = ev.accel_m_s2[: self.n]
            snap = self._snapshot  # views into the state: only the step and accel change
            if snap is None:
                snap = self._snapshot = Snapshot(
                    step,
                    s.uav_pos_m,
                    s.uav_vel_m_s,
                    s.uav_quat,
                    s.uav_omega_rad_s,
                    accel,
                    s.payload_pos_m,
                )
            snap.step, snap.uav_accel_m_s2 = step, accel
            lanes = self._lanes
            for x in due:
                lane = lanes.get(x)
                if lane is not None and not x.faulted:
                    lane(snap)
                else:
                    x.sample(snap)
        for x in self.sensors:
            if x.queue and x.queue[0][0] <= step:
                for samples in x.pop_due(step):
                    self._deliver(x.stream, samples)

    def _deliver(self, stream: str, samples) -> None:
        """A sample's rows to the drivers of their UAVs, and to the bus the rows nobody's
        vehicle took for itself (nobody on the bus reads those)."""
        rows = samples.given_rows()
        pubs = self.pubs.sensors
        if not samples.per_uav:  # the payload's
            pubs[(stream, 0)].put(samples.encoded(rows)[0])
            return
        taken: list[int] = []
        for d, mine in self.driver_rows:
            theirs = rows if len(mine) == self.n else [j for j in rows if j in mine]
            if theirs:
                taken += d.on_samples(stream, samples, theirs)
        if len(taken) == len(rows):  # every row had its taker (a hosted autopilot's IMU)
            return
        if taken:
            taken_set = set(taken)
            rows = [j for j in rows if j not in taken_set]
        held = self.since_tick if stream == self.tick_stream else None
        for j, data in zip(rows, samples.encoded(rows), strict=True):
            pubs[(stream, j + 1)].put(data)
            if held is not None:
                held[j].append(data)

    def _truth(self, step: int, tension, wind) -> None:
        s, values = self.physics.state, self._truth_values  # once, for the bus and the record
        truth.values_into(
            s.uav_pos_m,
            s.uav_vel_m_s,
            s.uav_quat,
            s.uav_omega_rad_s,
            s.rotor_speed,
            self.params.rotor_thrust_max_n,
            tension,
            s.payload_pos_m,
            s.payload_vel_m_s,
            wind[-1],  # the wind at the payload
            values,
        )
        self.pubs.truth.put(m.Truth.encode_values(step, self.n, values))
        if self.record is not None:
            self.record.truth_row(step, values)

    def summary(self, wall_s: float) -> dict:
        steps = self.physics.step_count
        sim_s = steps / self.rate
        if self.run_end is not None:  # the figures end where the run did, not where stepping did
            sim_s, wall_s = self.run_end[0] / self.rate, self.run_end[1] - self.step_wall0
        return {
            "run": self.run_name,
            "scenario": self.cfg.scenario.name,
            "mode": self.mode,
            "speedup": self.speedup if self.mode == "realtime" else None,
            "seed": self.seed,
            "steps": steps,
            "stepped_s": steps / self.rate,  # to the stop, past the run's end
            "sim_time_s": sim_s,
            "wall_time_s": wall_s,
            "real_time_factor": sim_s / max(wall_s, 1e-9),
            "frames": self.counters.frames,
            "lockstep_timeouts": self.counters.lockstep_timeouts,
            "deadline_misses": self.counters.deadline_misses,
            "stalls": self.counters.stalls,
            "scheduling": self.scheduling,
            "dropped_commands": self.counters.dropped_commands,
            "bus_intruders": intruder_counts(),  # a secured bus's intruders (bus/session.py)
            # sim time with a rotor of the UAV at its full command (thrust saturated)
            "rotor_saturated_s": {
                str(i + 1): float(k) / self.rate for i, k in enumerate(self.saturated_steps)
            },
            "events": len(self.events),
            # a sensor_outage's effect: the samples each stopped sensor did not give a UAV
            "fault_samples": {
                f"{x.stream}/uav{u}": k for x in self.sensors for u, k in x.faulted_samples.items()
            },
            **self.shell_summary.as_dict(),
            "drivers": self.assignment,
            "autopilots": {},  # the hosted ones' (a driver's summary replaces it)
            **{k: v for d in self.drivers for k, v in d.summary().items()},
        }

    # ---- the loop -----------------------------------------------------------------------

    def _halt(self) -> None:
        """Stepping ends (every wait with it)."""
        self._stepping_ends.set()
        with self.port.cond:  # an RLock: safe from a signal handler in the waiting thread
            self.stopping = True
            self.port.cond.notify_all()

    def _open(self, session) -> None:
        self.pubs = WorldPublishers.declare(session, self.run_name, self.n, self.sensors)
        run = self.run_name
        for d in self.drivers:
            d.open(session)
            self._opened.append(d)
        for u in self.counters.lockstep_timeouts if self._track_releases() else []:
            self.agent_subs += [
                session.declare_subscriber(
                    agent_key(run, u), lambda s, u=u: self._agent_state(u, s.payload.to_bytes())
                ),
                # an agent whose process is gone (killed, crashed) holds nothing back
                on_departure(session, agent_key(run, u), lambda _key, u=u: self._agent_gone(u)),
            ]
        # the ground station's end of the run: no step after it counts, none is made
        self.agent_subs.append(
            session.declare_subscriber(over_key(run), lambda s: self._on_over(s.payload.to_bytes()))
        )
        if self.faults.faults:
            self.agent_subs.append(
                session.declare_subscriber(
                    mission_key(run), lambda s: self._on_mission(s.payload.to_bytes())
                )
            )

    def _track_releases(self) -> bool:
        """Whether the world reads the agents' states: for the realtime start gate, or for a
        driver gated on them in lockstep (a hosted autopilot reads its agent's itself)."""
        gated = self.gate_agents and any(d.reads_agent_release for d in self.drivers)
        return self.start_gate or gated

    def _agent_state(self, uav: int, payload: bytes) -> None:
        """An agent's state: the step it has released (its first says it is up)."""
        try:
            of_uav, release_step, _ = m.AgentStatus.gate_of(payload)
        except m.DecodeError as err:
            self.drop(f"agent{uav} state", err)
            return
        if of_uav == uav:
            with self.port.cond:
                self.port.agent_release[uav] = release_step
                self.port.cond.notify_all()

    def _agent_gone(self, uav: int) -> None:
        with self.port.cond:
            self.port.agent_release[uav] = m.RELEASE_ALL
            self.port.cond.notify_all()

    def _on_over(self, payload: bytes) -> None:
        """The ground station's end of the run (JSON: reason, t_s, the agents' last tick):
        stepping ends, the figures end at that tick (its step, and the wall time the world
        ticked it at), and under a launcher the world waits for its stop with its drivers
        open (a SITL that lost its simulator would exit first and be taken for a failure)."""
        if self.over_reason is None and not self.stopped:
            try:
                over = json.loads(payload)
                reason, t_s = str(over["reason"])[:200], float(over["t_s"])
            except (ValueError, KeyError, TypeError, RecursionError):
                reason, t_s = payload.decode(errors="replace")[:200], None
            self.over_reason = reason
            self.stop_reason = f"run over ({reason})"
            if t_s is not None and math.isfinite(t_s):
                end = round(t_s * self.rate)
                ticked = [(k, w) for k, w in list(self.tick_walls) if k <= end]
                self.run_end = ticked[-1] if ticked else None
        self._halt()

    def _on_mission(self, payload: bytes) -> None:
        """The mission's start of tracking times the world's faults (once)."""
        if self.faults.armed:
            return
        try:
            track_at = float(json.loads(payload)["track_at_s"])
        except (ValueError, KeyError, TypeError, RecursionError) as err:
            self.drop("mission", f"{type(err).__name__}: {err}")
            return
        self.faults.arm(track_at)

    def run(self, ready=None) -> dict:
        """Run until duration_s of sim time, a stop(), or a fatal error. `ready(info)` is
        called once the session is up."""
        if self.record_dir:
            self.record = WorldRecord(self.record_dir, self.n, self.rate)
        wall0 = time.monotonic()
        # before the session and the drivers start their threads: they inherit it
        self.scheduling = self._ask_priority()
        try:
            with self.open_session(listen=self.router is None) as session:
                try:
                    self._open(session)
                    if ready:
                        info = {
                            "run": self.run_name,
                            "endpoint": self.endpoint,
                            "mode": self.mode,
                            "drivers": self.assignment,
                            "physics_rate_hz": self.rate,
                        }
                        for d in self.drivers:
                            info.update(d.ready_info())
                        ready(info)
                    wall0 = time.monotonic()
                    self._loop()
                    while self.over_reason and self.supervised and not self.wait_stopped(0.2):
                        pass
                except Exception as err:
                    self.stop_reason = f"error: {type(err).__name__}: {err}"
                    raise
                finally:  # while the session is still open: drivers undeclare what they hold
                    # each stage of the end said as it starts: the launcher's grace runs
                    # from the last line (a loaded machine's clean end takes longer)
                    announce("BUSY", {"what": "stopping: the drivers"})
                    if self.pubs is not None:  # the others stop with it, saying why
                        try:
                            self.pubs.ended.put(self.stop_reason or "stopped")
                        except Exception as err:  # noqa: BLE001 - the drivers close all the same
                            log.warning("world/0/ended not sent: %s", err)
                    for d in self._opened:
                        d.close(self.stop_reason)
                    for s in self.agent_subs:
                        s.undeclare()
                    announce("BUSY", {"what": "stopping: the bus session"})
        except Exception as err:
            self.stop_reason = self.stop_reason or f"error: {type(err).__name__}: {err}"
            raise
        finally:
            end = self.step_wall1 or time.monotonic()
            wall = end - (self.step_wall0 if self.step_wall0 is not None else wall0)
            summary = self.last_summary = self.summary(wall)
            if self.record is not None:
                announce("BUSY", {"what": "stopping: the record"})
                self.record.close(summary)
        return summary

    def _ask_priority(self) -> str:
        """Realtime: SCHED_FIFO at [world] realtime_priority; lockstep: the nice value
        [world] lockstep_nice; for this thread and the ones it starts, if Linux grants it.
        A realtime frame late by more than a control period (a deadline miss) was, at normal
        priority, mostly the scheduler running another of the run's processes first; in
        lockstep the same preemptions slowed the run. What the world got, for its summary."""
        w = self.cfg.scenario.world
        # every thread so far (the control channel's too); the ones started later inherit it
        if self.mode == "realtime":
            return ask_fifo(w.realtime_priority)
        return ask_nice(w.lockstep_nice)

    def _loop(self) -> None:
        total = int(round(self.duration_s * self.rate))
        lockstep = self.mode == "lockstep"
        timeout = self.cfg.scenario.world.lockstep_timeout_s
        first = self.physics.evaluate(self.rotor_cmd)
        tension = first.tension_n.copy()
        step = 0
        wind = self.env.wind_at(0, self.physics.state)
        force = self.env.forces_at(0)
        if any(d.answers for d in self.drivers):
            # both modes: an airborne start must not fall before anyone flies it
            self._startup_barrier()
        # The real-time factor and realtime pacing count from here: the barrier waits for
        # the other processes to start, which is not stepping.
        if not lockstep:  # a realtime loop's deadlines: no full collection's pause
            freeze_start_up_objects()
        self.step_wall0 = time.monotonic()
        # after the barrier, so that every process is listening to the first samples
        self._sample_sensors(0, wind, force)
        self._truth(0, tension, wind)
        # the pacing base (moves forward after a stall): frame 0 is due once its first
        # samples are out, whose first calls cost a few ms more than any later ones
        self.wall0 = time.monotonic()
        last_status = time.monotonic()
        frame = 0
        drivers = self.drivers
        mid_tick = self.tick_steps // 2
        while step < total and not self._stepping_ends.is_set():
            if self.faults.armed:
                self.faults.apply(step, self.rate)
            clock = m.Clock(frame, step, self.rate, self.world_id)
            self._announce(clock)  # vehicles computing elsewhere start on it now
            ticking = step % self.tick_steps == 0
            if not lockstep:
                self._pace(step)
                if ticking:  # realtime: the agents' period is the wall clock's: now
                    self._tick(clock)
            for d in drivers:  # on the frame's wall time
                d.start_frame(clock)
            # lockstep: every answer; realtime: only a SITL's, which blocks on its reply
            missing = self._wait(
                lambda k=frame: [u for d in drivers for u in d.missing(k, lockstep)],
                time.monotonic() + timeout,
            )
            for u in missing:
                self.port.lockstep_timeout(u, f"no answer from UAV {u} for frame {frame}")
            if ticking and lockstep:
                # after every autopilot answered this frame (and sent its telemetry for it),
                # so an agent's tick sees all of it (docs/agents.md, lockstep)
                self._tick(clock)
            for d in drivers:
                d.apply(step, self.rotor_cmd, tension)
            # a rotor at its full command: the thrust asked for is more than it gives (the
            # truth's thrust, clipped, cannot show it)
            if ph.any_at_least(self.rotor_cmd, ROTOR_FULL):  # rare
                full = (self.rotor_cmd >= ROTOR_FULL).any(axis=1)
                self.saturated_steps += full * self.frame_steps
            frame_end = step + self.frame_steps
            while step < frame_end:
                wind = self.env.wind_at(step, self.physics.state)
                force = self.env.forces_at(step)
                # one compiled call up to the next step with an output or new inputs: the
                # same steps, in the same order, as one call each
                upto = min(frame_end, self._next_output_step(step), self.env.next_change(step))
                # an IMU due where the steps end reads the derivative there: made in the
                # same compiled call, not in one of its own (a cold call costs a few µs)
                accel_due = any(x.next_step <= upto for x in self._accel_sensors)
                out = self.physics.step(self.rotor_cmd, wind, force, upto - step, accel_due)
                step += self.physics.steps_done
                if out.changes:
                    self._mode_events(step, out)
                self._sample_sensors(step, wind, force)
                if step % self.truth_every == 0:
                    self._truth(step, out.tension_n, wind)
            tension = out.tension_n.copy()  # the step's outputs are reused by the next
            self._check_finite(step)
            for d in drivers:
                d.end_frame(step, self.rotor_cmd, wind, force)
            frame += 1
            self.counters.frames = frame
            now = time.monotonic()
            # mid-way between agent ticks: the status and the flush (a few ms) stay clear of
            # the frames around a tick, when the agents and the autopilots are busiest
            # (or late, if no frame ever falls mid-period: frames as long as a tick)
            since = now - last_status
            if since > 1.0 and (step % self.tick_steps >= mid_tick or since > 1.5):
                last_status = now
                summary = self.summary(now - self.step_wall0)
                self.pubs.status.put(json.dumps({**summary, "sent_unix_ns": time.time_ns()}))
                self._flush(summary)
        self.step_wall1 = time.monotonic()  # the figures' end: stepping ended here
        if self.stop_reason is None:
            self.stop_reason = "duration reached"

    def _wait(self, missing_now, deadline: float) -> list[int]:
        """Until `missing_now()` (called with the condition held) is empty, a stop, or the
        deadline: the UAVs still missing then. Meanwhile every driver is served on this
        thread (a hosted autopilot answers only when it is), and between the two the
        thread sleeps on the one condition every driver's receiving thread notifies."""
        cond, drivers = self.port.cond, self.drivers
        while True:
            for d in drivers:
                d.serve()
            with cond:
                if self.stopping:
                    return []
                missing = missing_now()
                if not missing:
                    return []
                if any(d.has_work() for d in drivers):
                    continue  # it came after `serve`: handle it first
                left = deadline - time.monotonic()
                if left <= 0:
                    return missing
                # not longer than 0.1 s: a stop() that came between the check and the wait
                # found no one to wake
                cond.wait(min(left, 0.1))

    def _pace(self, step: int) -> None:
        """Realtime: sleep until the frame's wall time; a frame started more than one
        control period late is a deadline miss. After a stall of over STALL_S the pacing
        restarts from now instead of racing to catch up (a burst of sim time no real-time
        partner could follow); stalls are counted."""
        lag = time.monotonic() - (self.wall0 + step / (self.rate * self.speedup))
        if lag < 0:
            time.sleep(-lag)
        elif lag > 1.0 / self.cfg.scenario.world.control_rate_hz:
            self.counters.deadline_misses += 1
            if self.counters.deadline_misses <= LATE_FRAME_EVENTS:  # when, and by how much
                self._event(step, "late_frame", "world", late_ms=round(lag * 1e3, 3))
            if lag > STALL_S:
                self.counters.stalls += 1
                self.wall0 += lag

    def _tick(self, clock: m.Clock) -> None:
        """Agent I's tick on world/I/tick: its period begins, with the samples of its
        position stream published since its last tick."""
        self.tick_walls.append((clock.step, time.monotonic()))
        head, tail = m.Tick.encode_clock(clock.stamped()), m.Tick.encode_samples
        for pub, held in zip(self.pubs.ticks, self.since_tick, strict=True):
            pub.put(head + tail(held))
            held.clear()

    def _announce(self, clock: m.Clock) -> None:
        """The frame's Clock to every driver, then to observers (world/0/clock): a driver
        takes answers for the frame only once it has been announced to it, and anyone may
        answer what they hear on world/0."""
        clock = clock.stamped()
        for d in self.drivers:
            d.announce(clock)
        self.pubs.clock.put(clock.encode())

    def _startup_barrier(self) -> None:
        """Re-announce frame 0 until every UAV has answered once (an autopilot's command, a
        SITL's first frame). Alone, give up after startup_timeout_s; supervised, wait, and
        say now and then what is missing (the launcher has the timeout)."""
        timeout = self.cfg.scenario.world.startup_timeout_s
        start = time.monotonic()
        limit = float("inf") if self.supervised else start + timeout
        said = start
        clock = m.Clock(0, 0, self.rate, self.world_id)
        agents = [u for u in self.counters.lockstep_timeouts if self.start_gate]

        def missing_now() -> list[tuple[str, int]]:
            out = [("vehicle", u) for d in self.drivers for u in d.missing(0, True)]
            return out + [("agent", u) for u in agents if u not in self.port.agent_release]

        while not self._stepping_ends.is_set():
            self._announce(clock)
            for d in self.drivers:
                d.start_frame(clock)
            missing = self._wait(missing_now, min(time.monotonic() + 0.05, limit))
            if not missing:
                announce("STEPPING", {"waited_s": round(time.monotonic() - start, 3)})
                return
            now = time.monotonic()
            if now >= limit:
                raise StartupTimeout(f"{self._missing_text(missing)} within {timeout} s of start")
            if now - said >= 5.0:
                said = now
                announce(
                    "BUSY", {"what": "start-up barrier", "missing": self._missing_text(missing)}
                )

    def _missing_text(self, missing: list[tuple[str, int]]) -> str:
        """What the start-up barrier still waits for, by who should send it."""
        vehicles = {u for who, u in missing if who == "vehicle"}
        parts = [
            d.missing_text(sorted(vehicles & set(d.uavs)))
            for d in self.drivers
            if vehicles & set(d.uavs)
        ]
        agents = sorted(u for who, u in missing if who == "agent")
        if agents:
            parts.append(f"no state from the agent(s) of UAV(s) {agents} (realtime start gate)")
        return "; ".join(parts) + f" on run {self.run_name!r}, endpoint {self.endpoint}"

    def _flush(self, summary: dict) -> None:
        """Once a second: what is recorded reaches the disk (a kill -9 loses at most the
        last second), with the summary so far."""
        if self.record is not None:
            self.record.flush(summary)

    def _check_finite(self, step: int) -> None:
        if not ph.all_finite(self.physics.state.y):
            raise FloatingPointError(f"the state became non-finite at step {step}")
