"""The world process: steps the physics, publishes clock, sensors and truth over Zenoh, and
takes each UAV's actuator commands (or flies it by script).

Time. Sim time is an integer count of physics steps. The world advances in control frames
of physics_rate / control_rate steps. At the start of frame k (step s) it publishes Clock(k),
after every sensor sample due at or before s; each bus-driven UAV answers with its
ActuatorCommand for frame k. Lockstep: the world waits for every answer (up to
lockstep_timeout_s, then holds the last command and counts a timeout), so a run is a pure
function of its configuration and seed. Realtime: frames are paced to the wall clock, the
latest command is used, and a frame started late is a deadline miss.

UAVs flown by ArduPilot SITL (`ardupilot_uavs`) answer through the JSON bridge instead: a new
SITL frame per control frame, in both modes, and the world's reply carries the state at the
frame's end (json_bridge.py; with gate_agents, not before the UAV's agent released it).

Robustness. A malformed, wrong-version or non-finite command, or one for another UAV, is
dropped, counted and logged; the last good command is held. Nothing received can raise in
the loop. A run that stops early (signal, error) still writes its recording and summary.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..autopilot.estimator import compile_kernels as compile_estimator_kernels
from ..autopilot.host import AutopilotHost, wait_until
from ..bus import messages as m
from ..bus.keys import actuator_key, agent_key, world_key
from ..bus.session import bus_links, declare_publisher, open_session
from ..config import Config
from ..records import truth_columns
from ..serve import announce
from . import ardupilot_json as aj
from . import physics as ph
from .disturbance import GaussMarkovForce
from .json_bridge import JsonBridge
from .scripted import TrackingController
from .sensors import Snapshot, make_sensors
from .sensors import compile_kernels as compile_sensor_kernels
from .system import Physics, initial_state, params_from_config
from .wind import DrydenTurbulence, gust_velocity

log = logging.getLogger("tetherlab.world")
STALL_S = 0.25


@dataclass
class Counters:
    frames: int = 0
    lockstep_timeouts: dict = field(default_factory=dict)  # uav -> count
    deadline_misses: int = 0
    dropped_commands: dict = field(default_factory=dict)  # reason -> count
    stalls: int = 0  # realtime: pacing restarted after falling behind by over STALL_S
    json_resends: dict = field(default_factory=dict)  # uav -> servo packets sent again
    json_restarts: dict = field(default_factory=dict)  # uav -> SITL restarts (vehicle reset)


class _Inbox:
    """Latest good actuator command per UAV, filled from Zenoh callbacks."""

    def __init__(self, uavs: list[int], counters: Counters):
        self.cond = threading.Condition()
        self.latest: dict[int, m.ActuatorCommand] = {}
        self.uavs = uavs
        self.counters = counters
        self.bridge = None  # the JSON bridge of the UAVs flown by ArduPilot SITL, if any
        # UAVs whose agent gates the world (their autopilot cannot): uav -> released step
        self.release: dict[int, int] = {}
        self.stopping = False  # set by World.stop: every wait ends
        # the frame the world has announced: no autopilot can answer a later one, so a
        # command for a later frame is forged (it would stand for every frame up to it)
        self.frame = 0

    def wake_for_stop(self) -> None:
        with self.cond:  # an RLock: safe from a signal handler in the waiting thread
            self.stopping = True
            self.cond.notify_all()

    def _drop(self, reason: str, detail: str) -> None:
        with self.cond:
            self.counters.dropped_commands[reason] = (
                self.counters.dropped_commands.get(reason, 0) + 1
            )
        log.warning("dropped actuator message: %s", detail)

    def on_sample(self, uav: int, payload: bytes) -> None:
        """An ActuatorCommand from the bus: decoded, then taken as `take`."""
        try:
            msg = m.ActuatorCommand.decode(payload)
        except m.DecodeError as err:
            self._drop("malformed", f"uav {uav}: {err}")
            return
        except Exception as err:  # noqa: BLE001 - nothing received may crash the world
            self._drop("malformed", f"uav {uav}: {type(err).__name__}: {err}")
            return
        self.take(uav, msg)

    def take(self, uav: int, msg: m.ActuatorCommand) -> None:
        """UAV `uav`'s command, checked: the newest of each UAV is what the next frame flies
        (a hosted autopilot's arrive here by a call)."""
        if msg.uav != uav:
            self._drop("wrong_uav", f"key of uav {uav} carried uav {msg.uav}")
            return
        if msg.frame > self.frame:
            self._drop("future_frame", f"uav {uav}: frame {msg.frame}, announced {self.frame}")
            return
        v = msg.values
        if msg.kind == m.ACT_ROTOR and (np.any(v < -1e-6) or np.any(v > 1 + 1e-6)):
            self._drop("out_of_range", f"uav {uav}: rotor command {msg.values.tolist()}")
            return
        with self.cond:
            old = self.latest.get(uav)
            if old is None or msg.frame >= old.frame:
                self.latest[uav] = msg
            self.cond.notify_all()

    def on_agent(self, uav: int, payload: bytes) -> None:
        try:
            st = m.AgentStatus.decode(payload)
        except m.DecodeError as err:
            log.warning("dropped agent state of UAV %d: %s", uav, err)
            return
        if st.uav == uav:
            with self.cond:
                self.release[uav] = st.release_step
                self.cond.notify_all()

    def wait_for_frame(
        self, frame: int, deadline: float, commands: bool = True, host=None
    ) -> list[int]:
        """Block until every UAV has answered `frame`: a new SITL frame from each bridged
        UAV and, with `commands`, a command for `frame` or later from each bus UAV. Returns
        the UAVs still missing at the deadline. With a host of autopilots, this thread
        serves them meanwhile (they answer only when it does)."""
        missing_now = lambda: self._missing_answers(frame, commands)  # noqa: E731
        if host is None:
            return self._wait(deadline, missing_now)

        def wait_other(timeout_s: float) -> None:
            with self.cond:
                if missing_now() and not self.stopping:
                    self.cond.wait(timeout_s)

        wait_until(host, lambda: self.stopping or not missing_now(), deadline, wait_other)
        with self.cond:
            return [] if self.stopping else missing_now()

    def wait_released(self, step: int, deadline: float) -> list[int]:
        """Block until every gating agent has released `step`; the ones that have not."""
        return self._wait(deadline, lambda: [u for u, r in self.release.items() if step > r])

    def _missing_answers(self, frame: int, commands: bool) -> list[int]:
        missing = []
        if commands:
            missing = [u for u in self.uavs if u not in self.latest or self.latest[u].frame < frame]
        if self.bridge is not None:
            missing += self.bridge.missing()
        return missing

    def _wait(self, deadline: float, missing_now) -> list[int]:
        with self.cond:
            while True:
                missing = missing_now()
                if not missing or self.stopping:
                    return []
                left = deadline - time.monotonic()
                if left <= 0:
                    return missing
                self.cond.wait(left)

    def snapshot(self) -> dict[int, m.ActuatorCommand]:
        with self.cond:
            return dict(self.latest)


class World:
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
        ardupilot_uavs=(),
        gate_agents: bool = False,
        json_capture: Path | None = None,
        supervised: bool = False,
        hosted_uavs=(),
    ):
        sc = cfg.scenario
        # started by a launcher that watches the start-up itself: the barrier waits for
        # every autopilot however long the others take to start (their planning, SITL boot)
        self.supervised = supervised
        self.cfg = cfg
        self.run_name, self.endpoint, self.router = bus_links(sc.bus, run, endpoint, router)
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
        profiles = (
            ([cfg.imu] if cfg.imu else []) + list(cfg.position_sensors) + list(cfg.payload_sensors)
        )
        self.sensors = make_sensors(profiles, self.rate, n, self.seed)
        self.imu_sensors = [s for s in self.sensors if s.needs_accel]
        scripted = set(w.scripted.uavs) if w.scripted else set()
        self.json_uavs = sorted(set(ardupilot_uavs))
        self.instance_base = sc.ardupilot.instance_base  # SITL -I{base + I - 1}
        bad = [u for u in self.json_uavs if not 1 <= u <= n or u in scripted]
        if bad:
            raise ValueError(
                f"--ardupilot {bad}: not UAVs of the scenario (1..{n}) flown by an autopilot"
            )
        self.scripted_mask = np.array([i + 1 in scripted for i in range(n)])
        hosted = sorted(set(hosted_uavs))
        bad = [u for u in hosted if not 1 <= u <= n or u in scripted or u in self.json_uavs]
        if bad:
            raise ValueError(
                f"--host-autopilots {bad}: not UAVs of the scenario (1..{n}) flown by an "
                "autopilot, or flown by ArduPilot"
            )
        # every UAV a tetherlab autopilot flies: in this process (hosted) or in its own
        # (remote, over Zenoh); both answer each frame with an ActuatorCommand
        self.bus_uavs = [
            i + 1 for i in range(n) if i + 1 not in scripted and i + 1 not in self.json_uavs
        ]
        self.remote_uavs = [u for u in self.bus_uavs if u not in hosted]
        self.gate_agents = gate_agents and self.mode == "lockstep"
        self.host = (
            AutopilotHost(cfg, hosted, run=self.run_name, gate_agents=self.gate_agents)
            if hosted
            else None
        )
        self.json_capture = json_capture
        self.controller = TrackingController(self.params) if scripted else None
        self.hold_pos = self.physics.state.uav_pos_m.copy()
        self.counters = Counters(lockstep_timeouts={u: 0 for u in self.bus_uavs + self.json_uavs})
        self.inbox = _Inbox(self.bus_uavs, self.counters)
        self.rotor_cmd = self.physics.hover_command()
        self.initial = self.physics.state.copy()  # what a restarted SITL's vehicle gets back
        # SITL's --home: the ground below the world's origin; its NED positions count from it
        self.json_home_enu = np.array([0.0, 0.0, w.ground.height_m])
        self._warm_up()
        self.wind_rng = np.random.default_rng(np.random.SeedSequence([self.seed, 1]))
        wc = sc.wind
        self.steady_wind = np.asarray(wc.steady_m_s, float)
        self.turbulence = None
        if wc.turbulence_w20_m_s > 0:
            alt = float(np.mean(self.hold_pos[:, 2]) - w.ground.height_m)
            self.turbulence = DrydenTurbulence(
                wc.turbulence_w20_m_s,
                max(alt, 3.0),
                self.steady_wind,
                1.0 / wc.turbulence_rate_hz,
                self.wind_rng,
            )
        self.turb_every = max(1, self.rate // wc.turbulence_rate_hz)
        self.turb_now = np.zeros(3)
        self.truth_every = max(1, self.rate // w.truth_rate_hz)
        dc = sc.disturbance
        self.disturbance = None
        if dc.uav_force_sigma_n > 0:
            self.disturbance = GaussMarkovForce(
                n,
                dc.uav_force_sigma_n,
                dc.correlation_time_s,
                1.0 / dc.rate_hz,
                np.random.default_rng(np.random.SeedSequence([self.seed, 2])),
            )
        self.dist_every = max(1, self.rate // dc.rate_hz)
        self.tick_steps = self.rate // sc.agent.rate_hz
        self.forces = [(self._body_index(f.body), f) for f in sc.forces]
        self.events: list[dict] = []
        self.contact = np.zeros(n + 1, dtype=bool)
        self.stop_reason: str | None = None
        self._stop = threading.Event()

    def _warm_up(self) -> None:
        """Compile (or load from the cache) every numba kernel now, on a copy of the state,
        so that READY means ready to step at full speed."""
        announce("BUSY", {"what": "compiling the physics"})
        trial = Physics(self.params, self.physics.state.copy())
        trial.step(self.rotor_cmd)
        trial.evaluate(self.rotor_cmd)
        p = self.params
        ph.rotor_command_from_wrench(
            np.zeros(1), np.zeros((1, 3)), p.mix_inv[:1], p.rotor_thrust_max_n[:1]
        )
        compile_sensor_kernels()
        if self.host is not None:
            compile_estimator_kernels()
        if self.controller is not None:
            self.controller.command(trial.state, np.zeros(self.n), self.hold_pos)

    def _body_index(self, body: str) -> int:
        return self.n if body == "payload" else int(body[3:]) - 1

    # ---- inputs -------------------------------------------------------------------------

    def wind_at(self, step: int) -> np.ndarray:
        if self.turbulence is not None and step % self.turb_every == 0:
            self.turb_now = self.turbulence.step()
        t = step / self.rate
        return self.steady_wind + self.turb_now + gust_velocity(t, self.cfg.scenario.wind.gusts)

    def forces_at(self, step: int) -> np.ndarray:
        f = np.zeros((self.n + 1, 3))
        if self.disturbance is not None:
            if step % self.dist_every == 0 and step > 0:
                self.disturbance.step()
            f[: self.n] += self.disturbance.force_n
        t = step / self.rate
        for idx, fs in self.forces:
            if fs.start_s <= t < fs.start_s + fs.duration_s:
                f[idx] += fs.force_n
        return f

    def _apply_commands(self, cmds: dict[int, m.ActuatorCommand]) -> None:
        wrench = []  # (index, [F, tau_x, tau_y, tau_z]): mixed together, one call
        for uav, c in cmds.items():
            if c.kind == m.ACT_ROTOR:
                self.rotor_cmd[uav - 1] = c.values
            else:
                wrench.append((uav - 1, c.values))
        if wrench:
            idx = [i for i, _ in wrench]
            w = np.array([v for _, v in wrench])
            self.rotor_cmd[idx] = ph.rotor_command_from_wrench(
                np.maximum(w[:, 0], 0.0),
                w[:, 1:4],
                self.params.mix_inv[idx],
                self.params.rotor_thrust_max_n[idx],
            )

    def _scripted_commands(self, tension: np.ndarray) -> None:
        if self.controller is None:
            return
        cmd = self.controller.command(self.physics.state, tension, self.hold_pos)
        self.rotor_cmd[self.scripted_mask] = cmd[self.scripted_mask]

    # ---- outputs ------------------------------------------------------------------------

    def _event(self, step: int, kind: str, body: str, **detail) -> None:
        ev = {"t_s": step / self.rate, "step": step, "kind": kind, "body": body, **detail}
        self.events.append(ev)
        self.pub_events.put(json.dumps(ev))
        if self.events_file:
            self.events_file.write(json.dumps(ev) + "\n")

    def _sample_sensors(self, step: int, wind, force) -> None:
        s = self.physics.state
        due = [x for x in self.sensors if x.due(step)]
        if due:
            accel = None
            if any(x.needs_accel for x in due):
                accel = self.physics.evaluate(self.rotor_cmd, wind, force).accel_m_s2[: self.n]
            snap = Snapshot(
                step,
                s.uav_pos_m,
                s.uav_vel_m_s,
                s.uav_quat,
                s.uav_omega_rad_s,
                accel,
                s.payload_pos_m,
            )
            for x in due:
                x.sample(snap)
        host = self.host
        for x in self.sensors:
            if x.queue and x.queue[0][0] <= step:
                for msg in x.pop_due(step):
                    uav = getattr(msg, "uav", 0)
                    if host is not None and uav in host.aps:
                        host.on_sample(uav, x.stream, msg)
                        if x.stream == "imu":
                            continue  # only an autopilot reads IMU: no one on the bus
                    self.sensor_pubs[(x.stream, uav)].put(msg.encode())

    def _truth(self, step: int, tension, wind) -> None:
        s = self.physics.state
        thrust = self.params.rotor_thrust_max_n[:, None] * s.rotor_speed**2
        msg = m.Truth(
            step,
            s.uav_pos_m,
            s.uav_vel_m_s,
            s.uav_quat,
            s.uav_omega_rad_s,
            tension,
            thrust.sum(axis=1),
            s.payload_pos_m,
            s.payload_vel_m_s,
            wind,
        )
        values = msg.values()  # once, for the bus and the record
        self.pub_truth.put(msg.encode(values))
        if self.truth_file:
            # records.truth_columns' order; one format for the row (a csv writer with a
            # format per value cost a lockstep frame three times as much)
            row = (step / self.rate, step, *values.tolist())
            self.truth_file.write(self._truth_format % row)

    def truth_header(self) -> list[str]:
        return truth_columns(self.n)

    def summary(self, wall_s: float) -> dict:
        steps = self.physics.step_count
        return {
            "run": self.run_name,
            "scenario": self.cfg.scenario.name,
            "mode": self.mode,
            "speedup": self.speedup if self.mode == "realtime" else None,
            "seed": self.seed,
            "steps": steps,
            "sim_time_s": steps / self.rate,
            "wall_time_s": wall_s,
            "real_time_factor": (steps / self.rate) / max(wall_s, 1e-9),
            "frames": self.counters.frames,
            "lockstep_timeouts": self.counters.lockstep_timeouts,
            "deadline_misses": self.counters.deadline_misses,
            "stalls": self.counters.stalls,
            "dropped_commands": self.counters.dropped_commands,
            "ardupilot_uavs": self.json_uavs,
            "json_resends": self.counters.json_resends,
            "json_restarts": self.counters.json_restarts,
            "events": len(self.events),
            "stop_reason": self.stop_reason,
            "autopilots": self.host.summaries() if self.host else {},
        }

    # ---- the loop -----------------------------------------------------------------------

    def stop(self, reason: str) -> None:
        self.stop_reason = reason
        self._stop.set()
        self.inbox.wake_for_stop()

    def _open(self, session) -> None:
        run = self.run_name
        # the clock once for observers (world/0) and once per UAV, under its own key, so
        # that autopilot I hears its clock and its sensors on one subscriber (world/I/*),
        # in the order they were published
        hosted = self.host.uavs if self.host else []
        self.pub_clocks = [
            declare_publisher(session, world_key(run, "clock", i))
            for i in range(self.n + 1)
            if i not in hosted
        ]
        # one tick per UAV, under its own key: agent I hears its tick and its sensors on
        # one subscriber (world/I/*), so in the order they were published
        self.pub_ticks = [
            declare_publisher(session, world_key(run, "tick", i)) for i in range(1, self.n + 1)
        ]
        self.pub_truth = declare_publisher(session, world_key(run, "truth"))
        self.pub_events = declare_publisher(session, world_key(run, "events"))
        self.pub_status = declare_publisher(session, world_key(run, "status"))
        self.sensor_pubs = {}
        for x in self.sensors:
            ids = [0] if x.stream == "uwb" else range(1, self.n + 1)
            for i in ids:
                self.sensor_pubs[(x.stream, i)] = declare_publisher(
                    session, world_key(run, x.stream, i)
                )
        self.subs = [
            session.declare_subscriber(
                actuator_key(run, u),
                lambda sample, u=u: self.inbox.on_sample(u, sample.payload.to_bytes()),
            )
            for u in self.remote_uavs  # a hosted autopilot answers by a call, not the bus
        ]
        if self.host is not None:
            self.host.start(session, self.inbox.take)
        if self.gate_agents:
            for u in self.json_uavs:
                self.inbox.release[u] = 0  # nothing past step 0 before the agent says so
                self.subs.append(
                    session.declare_subscriber(
                        agent_key(run, u),
                        lambda sample, u=u: self.inbox.on_agent(u, sample.payload.to_bytes()),
                    )
                )

    def run(self, ready=None) -> dict:
        """Run until duration_s of sim time, a stop(), or a fatal error. `ready(info)` is
        called once the session is up."""
        self.truth_file = None
        self.events_file = None
        truth_file = None
        if self.record_dir:
            self.record_dir.mkdir(parents=True, exist_ok=True)
            truth_file = open(self.record_dir / "truth.csv", "w", newline="")  # noqa: SIM115
            self.truth_file = truth_file
            header = self.truth_header()
            truth_file.write(",".join(header) + "\n")
            self._truth_format = ",".join(["%.10g"] * len(header)) + "\n"
            self.events_file = open(self.record_dir / "world_events.jsonl", "w")  # noqa: SIM115
        wall0 = time.monotonic()
        if self.json_uavs:
            self.inbox.bridge = JsonBridge(
                self.json_uavs, self.inbox.cond, self.counters, instance_base=self.instance_base
            )
            self.inbox.bridge.start(self.json_capture)
        try:
            with open_session(
                self.endpoint, listen=self.router is None, router=self.router
            ) as session:
                self._open(session)
                if ready:
                    ready(
                        {
                            "run": self.run_name,
                            "endpoint": self.endpoint,
                            "mode": self.mode,
                            "bus_uavs": self.bus_uavs,
                            "autopilots": self.host.ready_info() if self.host else [],
                            "ardupilot_uavs": {
                                u: f"udp:127.0.0.1:{aj.port_for(u, self.instance_base)}"
                                for u in self.json_uavs
                            },
                            "physics_rate_hz": self.rate,
                        }
                    )
                wall0 = time.monotonic()
                self._loop()
        except Exception as err:
            self.stop_reason = f"error: {type(err).__name__}: {err}"
            raise
        finally:
            if self.inbox.bridge is not None:
                self.inbox.bridge.close()
            if self.host is not None:
                self.host.close(self.stop_reason)
            wall = time.monotonic() - getattr(self, "step_wall0", wall0)
            summary = self.summary(wall)
            if truth_file:
                truth_file.close()
                self.events_file.close()
                (self.record_dir / "world_summary.json").write_text(
                    json.dumps(summary, indent=1) + "\n"
                )
        return summary

    def _loop(self) -> None:
        total = int(round(self.duration_s * self.rate))
        lockstep = self.mode == "lockstep"
        timeout = self.cfg.scenario.world.lockstep_timeout_s
        first = self.physics.evaluate(self.rotor_cmd)
        tension = first.tension_n.copy()
        step = 0
        self.contact = first.contact_n > 0
        wind = self.wind_at(0)
        force = self.forces_at(0)
        if self.bus_uavs or self.json_uavs:
            # both modes: an airborne start must not fall before anyone flies it
            self._startup_barrier()
        # The real-time factor and realtime pacing count from here: the barrier waits for
        # the other processes to start, which is not stepping.
        self.step_wall0 = time.monotonic()
        self.wall0 = self.step_wall0  # the pacing base (moves forward after a stall)
        # after the barrier, so that every process is listening to the first samples
        self._sample_sensors(0, wind, force)
        self._truth(0, tension, wind)
        last_status = time.monotonic()
        frame = 0
        while step < total and not self._stop.is_set():
            clock = m.Clock(frame, step, self.rate)
            self._publish_clock(clock, hosted=False)  # autopilots elsewhere start on it now
            if not lockstep:
                self._pace(step)
            if self.host is not None:  # on the frame's wall time, with the latest MAVLink
                self._publish_clock(clock, bus=False)
            if (lockstep and self.bus_uavs) or self.json_uavs:
                # ArduPilot SITL blocks on its reply in both modes: its frames are lockstep
                missing = self.inbox.wait_for_frame(
                    frame, time.monotonic() + timeout, commands=lockstep, host=self.host
                )
                for u in missing:
                    self.counters.lockstep_timeouts[u] += 1
                    log.warning("lockstep timeout: no command from UAV %d for frame %d", u, frame)
            if step % self.tick_steps == 0:
                # after every autopilot answered this frame (and sent its telemetry for it),
                # so an agent's tick sees all of it (docs/agents.md, lockstep)
                tick = m.Clock(frame, step, self.rate).encode()
                for pub in self.pub_ticks:
                    pub.put(tick)
            if self.bus_uavs:
                self._apply_commands(self.inbox.snapshot())
            answered = self._take_sitl_frames(step) if self.json_uavs else []
            self._scripted_commands(tension)
            for _ in range(self.frame_steps):
                wind = self.wind_at(step)
                force = self.forces_at(step)
                out = self.physics.step(self.rotor_cmd, wind, force)
                tension = out.tension_n.copy()
                step += 1
                if out.slackened.any() or out.tautened.any():
                    for i in np.flatnonzero(out.slackened):
                        self._event(step, "tether_slack", f"uav{i + 1}")
                    for i in np.flatnonzero(out.tautened):
                        self._event(step, "tether_taut", f"uav{i + 1}")
                contact = out.contact_n > 0
                if (contact != self.contact).any():
                    for i in np.flatnonzero(contact != self.contact):
                        body = "payload" if i == self.n else f"uav{i + 1}"
                        self._event(step, "touchdown" if contact[i] else "liftoff", body)
                self.contact = contact
                self._sample_sensors(step, wind, force)
                if step % self.truth_every == 0:
                    self._truth(step, out.tension_n, wind)
            self._check_finite(step)
            if answered:
                self._reply_sitl(answered, step, wind, force)
            frame += 1
            self.counters.frames = frame
            now = time.monotonic()
            if now - last_status > 1.0:
                last_status = now
                summary = self.summary(now - self.step_wall0)
                self.pub_status.put(json.dumps(summary))
                self._flush(summary)
        if self.stop_reason is None:
            self.stop_reason = "duration reached"

    # ---- ArduPilot SITL (JSON bridge) -------------------------------------------------------

    def _take_sitl_frames(self, step: int) -> list[int]:
        """Each bridged UAV's new frame: its motor PWM through the profile's motor model."""
        answered = []
        for u in self.json_uavs:
            pkt, restarted = self.inbox.bridge.take(u)
            if restarted:
                self._reset_uav(u, step)
            if pkt is not None:
                self.rotor_cmd[u - 1] = aj.rotor_commands_from_pwm(pkt.pwm)
                answered.append(u)
        return answered

    def _reset_uav(self, u: int, step: int) -> None:
        """A restarted SITL gets its vehicle back as the run began: pose, rates, rotors."""
        i, s, s0 = u - 1, self.physics.state, self.initial
        for name in ("uav_pos_m", "uav_vel_m_s", "uav_quat", "uav_omega_rad_s", "rotor_speed"):
            getattr(s, name)[i] = getattr(s0, name)[i]
        s.engaged[i] = s0.engaged[i]
        self.rotor_cmd[i] = s0.rotor_speed[i]
        self._event(step, "autopilot_restart", f"uav{u}", what="ArduPilot SITL restarted")

    def _reply_sitl(self, answered: list[int], step: int, wind, force) -> None:
        """The state at `step` to each SITL that asked. Lockstep with agents: not before
        the UAV's agent has released `step`, so what it sent SITL for this step is there
        before SITL computes the next frame (docs/agents.md, the gate)."""
        if self.gate_agents:
            deadline = time.monotonic() + self.cfg.scenario.world.lockstep_timeout_s
            for u in self.inbox.wait_released(step, deadline):
                self.counters.lockstep_timeouts[u] += 1
                log.warning("lockstep timeout: agent %d did not release step %d", u, step)
        s = self.physics.state
        accel = self.physics.evaluate(self.rotor_cmd, wind, force).accel_m_s2
        t = step / self.rate
        for u in answered:
            i = u - 1
            self.inbox.bridge.reply(
                u,
                aj.reply_from_state(
                    t,
                    s.uav_pos_m[i],
                    s.uav_vel_m_s[i],
                    s.uav_quat[i],
                    s.uav_omega_rad_s[i],
                    accel[i],
                    self.json_home_enu,
                ),
            )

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
            if lag > STALL_S:
                self.counters.stalls += 1
                self.wall0 += lag

    def _publish_clock(self, clock: m.Clock, bus: bool = True, hosted: bool = True) -> None:
        """The frame's Clock to observers and every autopilot elsewhere (Zenoh, `bus`) and
        to the hosted ones (a call, `hosted`: each answers now, or once its agent releases
        the step)."""
        self.inbox.frame = clock.frame  # before anyone can answer it
        if bus:
            data = clock.encode()
            for pub in self.pub_clocks:
                pub.put(data)
        if hosted and self.host is not None:
            self.host.serve(0)  # MAVLink that arrived since the last frame, first
            self.host.on_clock(clock)

    def _startup_barrier(self) -> None:
        """Re-announce frame 0 until every UAV has answered once (a bus autopilot's command,
        a SITL's first frame). Alone, give up after startup_timeout_s; supervised, wait, and
        say now and then what is missing (the launcher has the timeout)."""
        timeout = self.cfg.scenario.world.startup_timeout_s
        start = time.monotonic()
        limit = float("inf") if self.supervised else start + timeout
        said = start
        while not self._stop.is_set():
            self._publish_clock(m.Clock(0, 0, self.rate))
            missing = self.inbox.wait_for_frame(
                0, min(time.monotonic() + 0.05, limit), host=self.host
            )
            if not missing:
                announce("STEPPING", {"waited_s": round(time.monotonic() - start, 3)})
                return
            now = time.monotonic()
            if now >= limit:
                raise RuntimeError(f"{self._missing_text(missing)} within {timeout} s of start")
            if now - said >= 5.0:
                said = now
                announce(
                    "BUSY", {"what": "start-up barrier", "missing": self._missing_text(missing)}
                )

    def _missing_text(self, missing: list[int]) -> str:
        """What the start-up barrier still waits for, by who should send it."""
        bus = sorted(u for u in set(missing) if u in self.bus_uavs)
        sitl = sorted(u for u in set(missing) if u in self.json_uavs)
        parts = []
        if bus:
            gated = (
                " (in lockstep an autopilot gated on its agent answers once the agent has "
                "released step 0)"
                if self.mode == "lockstep"
                else ""
            )
            parts.append(f"no actuator command from autopilot(s) {bus}{gated}")
        if sitl:
            parts.append(f"no JSON frame from ArduPilot SITL of UAV(s) {sitl}")
        return "; ".join(parts) + f" on run {self.run_name!r}, endpoint {self.endpoint}"

    def _flush(self, summary: dict) -> None:
        """Once a second: what is recorded reaches the disk (a kill -9 loses at most the
        last second), with the summary so far."""
        if self.truth_file is not None:
            self.truth_file.flush()
            self.events_file.flush()
            (self.record_dir / "world_summary.json").write_text(
                json.dumps(summary, indent=1) + "\n"
            )

    def _check_finite(self, step: int) -> None:
        if not np.all(np.isfinite(self.physics.state.y)):
            raise FloatingPointError(f"the state became non-finite at step {step}")
