"""The agent process: UAV I's onboard computer.

Inputs: its own position (the world's stream of the configured sensor: OptiTrack, RTK-GPS or
GPS; or, for a real vehicle, the autopilot's LOCAL_POSITION_NED), the world's agent-rate tick,
and the ground station's mission, over Zenoh; nothing else: no payload, no truth, no other
UAV (`subscriptions` lists every key it listens to). Output: MAVLink to its autopilot, which
may be the built-in one, ArduPilot or PX4 (dialect from the HEARTBEAT, tables in
tetherlab.mavlink.dialects), and its state (AgentStatus: phase, measured and desired position,
ESO estimates, command) over Zenoh for the ground station.

The flight, in sim time: wait for the mission; on the ground, offboard mode, arm, take off
and fly to the trajectory's start; hold it until the mission's track_at_s; track for track_s
at the agent rate with the ESO (eq. 35) and eq. 37 (or the PID baseline) as acceleration-only
targets; land; wait for the disarm. An airborne start (armed, in the air) skips the take-off.

Lockstep. The agent publishes its state when it is about to wait for its next tick, with
release_step = that tick's step and mav_sent = MAVLink messages sent so far (with the
built-in autopilot, a tick's own are written just after it: _state_first); an autopilot
started with gate_agent answers no clock past release_step before it has handled mav_sent
messages from the agent. So every target lands on a determined control frame, commands and
their ACKs happen while sim time stands still, and a run is a function of its seed
(docs/agents.md).
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..backends import Backend, TimeMode
from ..backends.ardupilot.param_check import ParamCheck
from ..backends.ardupilot.params import read_parm
from ..backends.builtin import Builtin
from ..backends.px4.airframe import PX4_BOOT_PARAMS, PX4_OPTIONAL_PARAMS
from ..bus import messages as m
from ..bus.keys import agent_key, agent_summary_key, ended_key, mission_key, world_key
from ..bus.session import declare_presence, declare_publisher
from ..mavlink import mavlink2 as ml
from ..mavlink.ack import CommandAck
from ..mavlink.dialects import PX4, dialect_of_heartbeat
from ..runtime.sched import (
    agent_fifo_priority,
    ask_fifo,
    back_to_normal,
    freeze_start_up_objects,
)
from ..runtime.serve import BusyReporter
from ..runtime.shell import ProcessShell
from ..scenario import Config, ConfigError, uav_port
from ..scenario.faults import fault_windows, kill_step, sample_arrival_step
from .autopilot_link import AutopilotLink, LinkRefused, connect
from .control import Pid
from .flight_stats import FlightStats
from .observer import EsoGains
from .reference import reference_for
from .ticks import WallTicks, WorldTicks
from .tracking import TrackingLaw

ACC_ONLY = (0b111 << 0) | (0b111 << 3) | (1 << 10) | (1 << 11)
POS_ONLY = (0b111 << 3) | (0b111 << 6) | (1 << 10) | (1 << 11)
# velocity targets (zero in _target): "stay", in any frame, before the local origin is known
VEL_ONLY = (0b111 << 0) | (0b111 << 6) | (1 << 10) | (1 << 11)
IN_AIR = 2  # MAV_LANDED_STATE_IN_AIR
MAVLINK_POSITION_SIGMA_M = 0.01  # a vehicle's own estimate: of RTK's order (not published)


def _position_sigma_m(profile) -> float:
    """A position sensor profile's horizontal σ (its fix's, for RTK)."""
    if profile.kind == "optitrack":
        return profile.position_noise_m
    if profile.kind == "rtk":
        return profile.fix_noise_m[0]
    return profile.noise_m[0]


class AgentFailed(RuntimeError):
    pass


class Agent(ProcessShell):
    def __init__(
        self,
        cfg: Config,
        uav_id: int,
        *,
        run: str | None = None,
        endpoint: str | None = None,
        router: str | None = None,
        mavlink_url: str | None = None,
        controller: str | None = None,
        backend: type[Backend] = Builtin,
        sim_time_waits: bool = False,
        params_file: Path | None = None,
        write_params: bool = False,
    ):
        sc = cfg.scenario
        if not 1 <= uav_id <= cfg.n_uavs:
            raise ConfigError(f"--id {uav_id}: the scenario has UAVs 1..{cfg.n_uavs}")
        super().__init__(
            cfg, f"agent{uav_id}", run=run, endpoint=endpoint, router=router, who=f"agent {uav_id}"
        )
        self.cfg, self.id = cfg, uav_id
        a = sc.agent
        self.controller = controller or a.controller
        port = uav_port(sc.autopilot.tcp_base_port, uav_id)
        url = mavlink_url or backend.mavlink_url(cfg, uav_id) or a.mavlink_url
        self.mavlink_url = url.format(port=port)
        self.rate = sc.world.physics_rate_hz
        self.tick_steps = self.rate // a.rate_hz
        self.period = self.tick_steps / self.rate
        # on board: plans now, before READY, saying how far it is (the launcher's start-up
        # timeout follows that progress, not the clock)
        self.ref = reference_for(cfg, uav_id, BusyReporter("planning"))
        self.ref_at_step: dict = {}  # the tracking's reference, tick by tick (the mission's)
        self.source = src = cfg.agent_position_source
        self.position_latency_steps = next(
            (p.latency_steps(self.rate) for p in cfg.position_sensors if p.kind == src), 0
        )
        profile = backend.agent
        if sim_time_waits and profile.lockstep_time is TimeMode.LOCKSTEP_GATED:
            profile = dataclasses.replace(profile, lockstep_time=TimeMode.LOCKSTEP_SIM_TIME)
        # docs/agents.md: how each mode waits, ticks and releases the world
        self.time_mode = profile.time_mode(sc.world.mode, src)
        self.ticks = (
            WallTicks(self.rate)
            if self.wall_clock
            else WorldTicks(
                self.inbox,
                cfg.world_id,
                drop=self.drop,
                other_world=lambda tick: m.other_world(tick, cfg, self.run_name),
                realtime=self.realtime,
                tick_steps=self.tick_steps,
            )
        )
        self.position_sigma_m = next(
            (_position_sigma_m(p) for p in cfg.position_sensors if p.kind == src),
            MAVLINK_POSITION_SIGMA_M,
        )
        # ArduCopter parameters the run depends on, checked after connecting (and with
        # write_params, set): today's name -> value
        self.params_file = params_file
        self.required_params = read_parm(params_file) if params_file else {}
        self.write_params = write_params
        self.params_report: dict = {}
        self.stream: tuple | None = None  # PX4: the target sent again at each tick
        self.target_sent = False  # a target went out since the last tick
        # the lag model of the autopilot flown (an ArduCopter found by the parameter check
        # of a vehicle flown elsewhere takes [ardupilot] autopilot_lag_s)
        self.autopilot_lag_s = a.autopilot_lag_s
        self.position_latency_s = self.position_latency_steps / self.rate
        e = a.eso
        self.gains = EsoGains(e.g11, e.g21, e.g31, e.g12, e.g22, e.g32, e.a11, e.a12, e.t_u_s)
        self.pid = Pid(a.pid_kp, a.pid_kd, a.pid_ki)
        self.pid_accel_sigma = a.pid_accel_sigma_m_s2
        self.k1, self.k2 = a.k1, a.k2
        self.accel_max = (a.accel_max_xy_m_s2, a.accel_max_z_m_s2)
        self.subscriptions: list[str] = []
        self.mission: dict | None = None
        # samples that came with a tick but arrive later (a faulty link): (arrival step, message)
        self.position_later: list[tuple] = []
        self.pos: np.ndarray | None = None  # latest measured position, ENU
        self.pos_stamp: int | None = None  # when it was measured (world step, or boot ms)
        self.vel: np.ndarray | None = None  # measured velocity (GNSS) for the PID baseline
        self.step = 0  # the current tick's world step
        self.phase = m.PHASE["start"]
        self.last_hb_step = -(10**9)
        unknown = np.full(3, np.nan)  # not known yet: NaN in agentI.csv, not zeros
        self.log = {
            "pos_des_m": unknown,
            "vel_des_m_s": unknown,
            "vel_est_m_s": unknown,
            "xi_est_m_s2": unknown,
            "accel_cmd_m_s2": unknown,
        }
        self.stats = FlightStats()  # its summary's figures of the flight
        self.tracking = False
        self.tick_started = 0.0  # wall time at which the current tick was taken
        self.mission_late_s: float | None = None  # lockstep, sim time running: see _fly
        self.scheduling = "normal"  # what the flight got (realtime: sched.ask_fifo)
        # [[faults]] on this agent: its link's (timed when the mission comes), its kill
        self.faults = [
            f
            for f in sc.faults
            if f.uav == uav_id and f.kind in ("link_down", "link_burst", "agent_kill")
        ]
        self.link_windows: list = []
        self.kill_at_step: int | None = None
        self.link = {"samples": 0, "lost": 0, "delayed": 0}  # samples in a link fault
        self.position_loss_s = a.position_loss_s
        # once the flight opens them: the autopilot's link and the dialect its HEARTBEAT
        # says, the bus side (state and summary publishers, the presence token)
        self.autopilot: AutopilotLink | None = None
        self.dialect = None
        self.pub_state = None
        self.pub_summary = None
        self.presence = None
        self.last_state = b""  # the state last published, and when (wall clock)
        self.last_state_wall = 0.0

    # The time mode's parts, as the flight asks them:
    @property
    def wall_clock(self) -> bool:
        """A real vehicle: no world tick."""
        return self.time_mode is TimeMode.WALL_CLOCK

    @property
    def realtime(self) -> bool:
        """The world paces to the wall clock and waits for no agent, so a tick this agent is
        late for is stale (`_catch_up`), and sim time runs while it waits."""
        return self.time_mode is TimeMode.REALTIME

    @property
    def sim_time_waits(self) -> bool:
        """An autopilot that is not gated on this agent (a SITL) answers only as sim time
        runs, and in realtime sim time runs anyway: then every wait for it lets the world tick
        on."""
        return self.time_mode.waits_in_sim_time

    @property
    def autopilot_counts_mavlink(self) -> bool:
        """Lockstep with the built-in autopilot: it answers no frame past the release before
        it has handled the mav_sent messages the state counts. A SITL's bridge waits for the
        release alone, so there the MAVLink must be in SITL's socket before the state."""
        return self.time_mode.autopilot_counts_mavlink

    @property
    def t(self) -> float:
        return self.step / self.rate

    def _subscribe(self, session, key: str, handler):
        """Every subscription goes through here, so `subscriptions` is the whole truth."""
        self.subscriptions.append(key)
        return session.declare_subscriber(key, handler)

    # ---- the tick and the gate ----------------------------------------------------------

    def _publish_state(self, release_step: int) -> None:
        pos = self.pos if self.pos is not None else np.full(3, np.nan)
        msg = m.AgentStatus(
            self.id, self.phase, self.step, release_step, self.mav_sent, pos, **self.log
        )
        self.last_state = msg.encode()
        self.last_state_wall = time.monotonic()
        self.pub_state.put(self.last_state)
        if self.autopilot is not None and self.autopilot.held:
            self.autopilot.release(hold_on=True)

    @contextmanager
    def _state_first(self):
        """While flying targets: a tick's MAVLink goes out just after the state that
        counts it, not before. The gate waits for both (release_step and mav_sent), so
        what the world sees is the same; its two hops, Zenoh and TCP, overlap instead of one
        waiting for the other (measured: docs/vehicle-loop.md). Only with an autopilot that
        counts them (autopilot_counts_mavlink)."""
        if not self.autopilot_counts_mavlink:
            yield
            return
        with self.autopilot.holding():
            yield

    @property
    def mav_sent(self) -> int:
        """MAVLink messages sent to the autopilot so far (the state counts them)."""
        return self.autopilot.sent if self.autopilot is not None else 0

    def _keepalive(self) -> None:
        """While waiting, repeat the last state now and then: a sample published before a
        new subscriber's route exists is lost, and the gate must not stay shut for that."""
        if time.monotonic() - self.last_state_wall > 0.2:
            self.last_state_wall = time.monotonic()
            self.pub_state.put(self.last_state)

    def _read_position(self, step: int) -> None:
        """The newest usable position sample that the world published up to the tick's
        `step`, as an onboard computer reads the latest motion-capture frame or fix at its
        10 Hz tick. A sample measured at step k is published at k + the profile's latency,
        and the world hands it over with the first tick after that (m.Tick): so which
        sample a tick sees is what had been published before it, and fixed. A faulty link
        may deliver a sample later than its tick: it waits for the tick of its arrival."""
        held, later = self.position_later, []
        for data in self.ticks.take_samples() if not self.wall_clock else ():
            # a faulty link decides every sample's fate as it comes, read or not (decoding
            # each costs ~30 µs: only an agent with link faults does it)
            held.append(self._through_link(data) if self.link_windows else data)
        latency = self.position_latency_steps
        while held:  # newest first; an older one only if the newer is unusable
            item = held.pop()
            if item is None:
                continue  # lost on the link, or malformed
            if isinstance(item, tuple):  # through the link: (arrival step, message)
                arrival, msg = item
            else:
                msg = self._decode_position(item)
                if msg is None:
                    continue
                arrival = msg.step + latency
            if arrival > step:
                later.append((arrival, msg))
            elif self.pos_stamp is not None and msg.step <= self.pos_stamp:
                break  # a delayed sample older than the one in hand
            elif self.source == "optitrack":
                self.pos, self.pos_stamp = msg.pos_enu_m, msg.step
                break
            elif msg.fix_type >= m.FIX_3D:
                self.pos, self.vel = msg.pos_enu_m, msg.vel_enu_m_s
                self.pos_stamp = msg.step
                break
        held.clear()  # older than the one read
        held.extend(reversed(later))

    def _decode_position(self, data: bytes):
        try:
            return (m.Pose if self.source == "optitrack" else m.GnssFix).decode(data)
        except m.DecodeError as err:
            self.drop(self.source, err)
            return None

    def _through_link(self, data: bytes) -> tuple | None:
        """A sample through this agent's faulty link (faults.sample_arrival_step):
        (arrival step, message), or None if lost."""
        msg = self._decode_position(data)
        if msg is None:
            return None
        published = msg.step + self.position_latency_steps
        arrival = sample_arrival_step(
            self.link_windows, self.cfg.scenario.seed, self.id, published, self.rate
        )
        if any(w.active(published / self.rate) for w in self.link_windows):
            self.link["samples"] += 1
            if arrival is None:
                self.link["lost"] += 1
                return None
            self.link["delayed"] += arrival > published
        return None if arrival is None else (arrival, msg)

    def _open_mavlink(self):
        try:
            return connect(
                self.mavlink_url,
                self.id,
                self.cfg.scenario.agent.connect_timeout_s,
                stopped=lambda: self.stopped,
            )
        except LinkRefused as err:
            raise AgentFailed(str(err)) from None

    def _next_tick(self) -> None:
        """Release the world up to the next tick and wait for it (agents/ticks.py); at the
        tick, read the newest position sample (`_read_position`)."""
        if self.stream is not None and not self.target_sent:
            self._target(*self.stream)
        self.target_sent = False
        target = self.step + self.tick_steps
        self._publish_state(target)
        passed_over = self.ticks.passed_over
        self.step = self.ticks.wait(self.step, target, lambda: self.stopped, self._idle)
        if self.tracking:  # a tracking tick the agent was late for: counted
            self.stats.missed_ticks += self.ticks.passed_over - passed_over
        if self.kill_at_step is not None and self.step >= self.kill_at_step:
            self._killed()
        self._read_position(self.step)  # once, for the tick this period goes on from
        self.tick_started = time.monotonic()  # the period's start, for its jitter
        self._pump()
        self._companion_heartbeat()
        if self.stopped:
            raise AgentFailed(self.stop_reason or "stopped")

    def _idle(self) -> None:
        """While a tick is waited for: the autopilot's messages, and (with a world) the
        state repeated now and then."""
        self._pump()
        if not self.wall_clock:
            self._keepalive()

    def _killed(self) -> None:
        """A [[faults]] agent_kill: SIGKILL to this process at the tick's start, before it
        sends anything for the tick, so that every MAVLink message it ever sent was counted
        in a state it published (the autopilot's gate: docs/faults.md)."""
        print(
            f"agent {self.id}: killed at sim time {self.t:.3f} s by the scenario's faults "
            "(agent_kill: SIGKILL)",
            file=sys.stderr,
            flush=True,
        )
        os.kill(os.getpid(), signal.SIGKILL)

    def _wait_for(self, what: str, cond, timeout_s: float) -> None:
        limit = self.t + timeout_s
        while not cond():
            if self.t > limit:
                clock = "wall-clock" if self.wall_clock else "sim"
                raise AgentFailed(f"{what} not within {timeout_s:.0f} s of {clock} time")
            self._next_tick()

    # ---- MAVLink ------------------------------------------------------------------------

    def _pump(self) -> None:
        self.autopilot.pump()

    def _on_local_position(self, pos_enu, vel_enu, time_boot_ms: int) -> None:
        """A vehicle with no world: its position is its autopilot's (LOCAL_POSITION_NED)."""
        self.pos, self.vel, self.pos_stamp = pos_enu, vel_enu, time_boot_ms

    @property
    def hb(self):
        return self.autopilot.hb if self.autopilot is not None else None

    @property
    def armed(self) -> bool:
        return self.autopilot is not None and self.autopilot.armed

    def _companion_heartbeat(self) -> None:
        if self.step - self.last_hb_step >= self.rate:  # 1 Hz of sim time
            self.last_hb_step = self.step
            self.autopilot.send_heartbeat()

    def _command(self, cmd: int, *p: float, timeout: float = 10.0) -> CommandAck:
        """COMMAND_LONG and its ACK (not answered: no ACK within `timeout` s). In wall time,
        while in lockstep sim time stands still; with sim_time_waits, in sim time, ticking
        on."""
        ap = self.autopilot
        ap.send_command(cmd, *p)
        self._wait_autopilot(lambda: cmd in ap.acks, timeout)
        return ap.result(cmd)

    def _wait_autopilot(self, cond, timeout_s: float, at_least_s: float = 0.0) -> bool:
        """Wait for something the autopilot sends; False at the timeout. A stop (SIGINT,
        SIGTERM) ends the wait: on wall time it used to run out its timeout first. In sim
        time, not before `at_least_s` has passed either: for an answer whose sim time is not
        the autopilot's own to fix (a PARAM_VALUE: ParamCheck.read)."""
        if self.sim_time_waits:
            start = self.t
            limit = start + timeout_s
            while (not cond() or self.t < start + at_least_s - 1e-9) and self.t <= limit:
                self._next_tick()  # raises on a stop
            return cond()
        limit = time.monotonic() + timeout_s
        ap = self.autopilot
        while not cond() and time.monotonic() < limit and not self.stopped:
            # one message at a time, the condition looked at after each (as recv_match
            # gave them): what it does next must not depend on how many had come by then
            msg = ap.next_message()
            if msg is None:
                ap.select(0.05)
            self._keepalive()
            if msg is not None:
                ap.handle(msg)
        if self.stopped:
            raise AgentFailed(self.stop_reason or "stopped")
        return cond()

    def _until_accepted(self, what: str, timeout_s: float, cmd: int, *p: float) -> None:
        """Repeat a command until the autopilot accepts it (ArduPilot refuses GUIDED, arming
        and take-off until its estimator is ready), for timeout_s of sim time."""
        limit = self.t + timeout_s
        while not (ack := self._command(cmd, *p)).accepted:
            if self.t > limit:
                raise self._refused(f"{what} for {timeout_s:.0f} s, the last answer {ack}")
            for _ in range(5):
                self._next_tick()

    def _refused(self, what: str) -> AgentFailed:
        text = self.autopilot.last_text
        said = f" (it said: {text})" if text else ""
        return AgentFailed(f"the autopilot refused {what}{said}")

    def _target(self, mask: int, pos=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0)) -> None:
        """A target in the autopilot's local NED frame (from its GPS_GLOBAL_ORIGIN). PX4
        leaves OFFBOARD (or refuses it) without a stream of them: to a PX4 the last one is
        sent again at every tick that sends none (`_next_tick`)."""
        if self.dialect.streams_setpoints:
            self.stream = (mask, pos, acc)
        self.target_sent = True
        self.autopilot.send_target(int(self.t * 1000), mask, pos, acc)

    def _connect(self) -> None:
        sc = self.cfg.scenario
        self.autopilot = AutopilotLink(
            self._open_mavlink(),
            self.id,
            local_position=self.wall_clock,  # its own position, only without a world
            geo_origin=(
                sc.autopilot.origin_lat_deg,
                sc.autopilot.origin_lon_deg,
                sc.autopilot.origin_alt_m,
            ),
            on_position=self._on_local_position,
        )
        self._wait_autopilot(lambda: self.hb is not None, 60.0)
        if self.hb is None:
            raise AgentFailed(f"no HEARTBEAT from system {self.id} on {self.mavlink_url}")
        self.dialect = dialect_of_heartbeat(self.hb.autopilot)
        self.autopilot.param_bytewise = self.dialect.param_bytewise
        if self.wall_clock:  # LOCAL_POSITION_NED at twice the agent rate
            self._command(
                ml.MAV_CMD_SET_MESSAGE_INTERVAL,
                ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                self.period * 0.5e6,
            )

    # ---- ArduCopter's parameters --------------------------------------------------------

    # what the parameter check (backends/ardupilot/param_check.py) asks of its client
    def command(self, cmd: int, *p: float, timeout: float = 10.0) -> CommandAck:
        return self._command(cmd, *p, timeout=timeout)

    def wait(self, cond, timeout_s: float, at_least_s: float = 0.0) -> bool:
        return self._wait_autopilot(cond, timeout_s, at_least_s)

    @property
    def param_values(self) -> dict[str, float]:
        return self.autopilot.param_values

    @property
    def flight_custom_version(self) -> bytes | None:
        return self.autopilot.flight_custom_version

    @flight_custom_version.setter
    def flight_custom_version(self, value: bytes | None) -> None:
        self.autopilot.flight_custom_version = value

    def request_param(self, name: str) -> None:
        self.autopilot.request_param(name)

    def set_param(self, name: str, value: float) -> None:
        self.autopilot.set_param(name, value)

    def _check_params(self, timeout_s: float = 5.0) -> None:
        """The vehicle must run with every parameter of `params_file` (ParamCheck): an
        ArduCopter's (a .parm file: tetherlab's own autopilot, or one without GUID_OPTIONS,
        is not checked) or a PX4 board's (a .params file: PX4's own suffix); a file of the
        other firmware is skipped, saying so. One that differs refuses the flight, naming
        each parameter."""
        if not self.required_params:
            return
        px4_file = self.params_file.suffix == ".params"
        firmware = "PX4" if px4_file else "ArduCopter"
        if px4_file != (self.dialect is PX4):
            self.params_report = {"checked": 0, "skipped": f"a {self.dialect.name} vehicle"}
            return
        if px4_file:
            # a board takes these at boot: the run names them, never writes them
            check = ParamCheck(
                self,
                self.required_params,
                self.write_params,
                names=lambda n: (n,),
                never_write={n: "set it, then reboot the board" for n in PX4_BOOT_PARAMS},
                may_lack=PX4_OPTIONAL_PARAMS,
            )
        else:
            check = ParamCheck(self, self.required_params, self.write_params)
            skipped = check.not_an_ardupilot(timeout_s)
            if skipped:
                self.params_report = {"checked": 0, "skipped": skipped}
                return
            if self.wall_clock:  # an ArduCopter flown elsewhere: its acceleration path's lag
                self.autopilot_lag_s = self.cfg.scenario.ardupilot.autopilot_lag_s
        checked, written, problems = check.compare(timeout_s)
        self.params_report = {
            "checked": checked,
            "written": written,
            "autopilot_lag_s": self.autopilot_lag_s,
            "command_lag_s": self.command_lag_s,
        }
        if problems:
            hint = (
                "" if self.write_params else "; set them, or pass --write-params to tetherlab run"
            )
            raise AgentFailed(
                f"{firmware} parameters of system {self.id} are not what the run needs "
                f"({self.params_file}): {'; '.join(problems)}{hint}"
            )

    # ---- the flight ---------------------------------------------------------------------

    def run(self, ready=None) -> dict:
        try:
            with self.open_session() as session:
                return self._run(session, ready)
        finally:
            if self.autopilot is not None:
                self.autopilot.close()

    def _run(self, session, ready) -> dict:
        self.pub_state = declare_publisher(session, agent_key(self.run_name, self.id))
        self.pub_summary = declare_publisher(session, agent_summary_key(self.run_name, self.id))
        # while this process lives: its autopilot's gate and the ground station hear it go
        self.presence = declare_presence(session, agent_key(self.run_name, self.id))
        put = self.inbox.put
        subs = [
            self._subscribe(
                session, mission_key(self.run_name), lambda s: self._on_mission(s.payload)
            )
        ]
        if not self.wall_clock:  # a world to wait on: its end is this flight's too
            self.subscriptions.append(ended_key(self.run_name))
            subs.append(self.follow_world(session))
            # UAV I's own tick, which brings the samples of its position stream published
            # since the last one (m.Tick; no IMU: the autopilot's business)
            subs.append(
                self._subscribe(
                    session,
                    world_key(self.run_name, "tick", self.id),
                    lambda s: put((time.time_ns(), s.payload.to_bytes())),
                )
            )
        if self.realtime or self.wall_clock:  # from here on its period is the wall clock's
            # before its first state, which lets a realtime world start: a full collection
            # takes an agent about 30 ms of CPU, and three of them at once on two cores
            # made the world's first frames late
            freeze_start_up_objects()
        self._publish_state(0)  # the gate: nothing past step 0 without this agent
        self._connect()
        self._check_params()
        self.ticks.start()
        if ready:
            ready(
                {
                    "uav": self.id,
                    "mavlink": self.mavlink_url,
                    "dialect": self.dialect.name,
                    "controller": self.controller,
                    "position_source": self.source,
                    "subscriptions": self.subscriptions,
                }
            )
        if self.realtime or self.wall_clock:
            sc = self.cfg.scenario
            self.scheduling = ask_fifo(
                agent_fifo_priority(
                    sc.agent.realtime_priority,
                    sc.world.realtime_priority,
                    self.cfg.n_uavs,
                    self.id,
                )
            )
        try:
            self._fly()
            self.phase = m.PHASE["done"]
        except Exception as err:
            self.phase = m.PHASE["failed"]
            self.stop_reason = self.stop_reason or f"{type(err).__name__}: {err}"
            raise
        finally:
            if self.scheduling.startswith("SCHED_FIFO"):
                back_to_normal()  # its records and its exit must not hold back the world's
            # its figures to the ground station first, then the end: the station keeps
            # what has come when every agent has ended
            self.pub_summary.put(json.dumps(self.summary()))
            self._publish_state(m.RELEASE_ALL)  # done or failed: never hold the world
            for s in subs:
                s.undeclare()
        return self.summary()

    def _on_mission(self, payload) -> None:
        try:
            mission = json.loads(payload.to_bytes())
            float(mission["track_at_s"]), float(mission["track_s"])
            float(mission.get("start_s", 0.0))
        except (ValueError, KeyError, TypeError, RecursionError) as err:
            self.drop("mission", f"{type(err).__name__}: {err}")
            return
        if self.mission is None:
            self.mission = mission

    def _set_phase(self, name: str) -> None:
        self.phase = m.PHASE[name]

    def _wait_for_position(self) -> None:
        what = (
            "a position (LOCAL_POSITION_NED: has the vehicle's EKF an origin?)"
            if self.wall_clock
            else f"a position measurement ({self.source})"
        )
        self._wait_for(
            what, lambda: self.pos is not None, self.cfg.scenario.agent.position_timeout_s
        )

    def _fly(self) -> None:
        if self.wall_clock:
            # a vehicle elsewhere may take long to have a position (a SITL boots when its
            # first client connects): before the mission, whose schedule counts from when
            # every agent waits for it
            self._wait_for_position()
        self._set_phase("mission")
        self._publish_state(self.step)
        while self.mission is None:  # sim time stands still (lockstep) until the mission
            if self.stopped:
                raise AgentFailed(self.stop_reason or "stopped")
            if self.sim_time_waits or self.wall_clock:
                self._next_tick()  # sim time runs (SITL), or the wall clock does
                continue
            time.sleep(0.01)
            self._pump()
            self._keepalive()
        ms = self.mission
        track_at, track_s = float(ms["track_at_s"]), float(ms["track_s"])
        start_s = ms.get("start_s")
        if start_s is not None and self.sim_time_waits and not self.realtime:
            # sim time ran while the mission travelled (ArduPilot in lockstep): go on at the
            # step the ground station named, not at the tick that happened to bring it
            if self.t > start_s + 1e-9:
                self.mission_late_s = self.t - start_s
                print(
                    f"agent {self.id}: the mission came {self.mission_late_s:.1f} s of sim "
                    f"time after its start_s ({start_s:.1f} s): this run's schedule is not "
                    "the one every run with this seed has",
                    file=sys.stderr,
                    flush=True,
                )
            while self.t + 1e-9 < start_s:
                self._next_tick()
        windows = fault_windows(self.faults, track_at)
        self.link_windows = [w for w in windows if w.kind != "agent_kill"]
        self.kill_at_step = kill_step(windows, self.id, self.rate)
        if self.ref.plan is not None and track_s > self.ref.plan.t_s[-1] + 1e-9:
            raise AgentFailed(
                f"the mission tracks {track_s} s; this agent planned {self.ref.plan.t_s[-1]} s "
                f"(mission.track_s = {self.cfg.scenario.mission.track_s} s in its configuration, "
                f"plan.duration_s = {self.cfg.scenario.plan.duration_s} s): give the agent "
                "the ground station's mission.track_s"
            )
        # every tracking tick's reference, made now, before the flight: not in its ticks
        self.ref_at_step = self._reference_table(track_at, track_s)
        self._wait_for_position()
        start, _, _ = self.ref.sample(0.0)
        airborne = self.armed and self.autopilot.landed_state in (None, IN_AIR)
        ready_s = self.cfg.scenario.agent.arm_timeout_s
        if not airborne:
            self._set_phase("takeoff")
            if self.dialect.streams_setpoints:  # (PX4) OFFBOARD on a setpoint stream
                self._target(VEL_ONLY)
                for _ in range(5):
                    self._next_tick()
        self._set_mode("offboard", ready_s)
        if not airborne:
            self._arm(ready_s)
            self._set_mode("offboard", ready_s)  # still: arming may not have kept it
        self._learn_local_origin()
        if not airborne:
            self._takeoff(start)
        self._set_phase("formation")
        with self._state_first():
            while self.t + 1e-9 < track_at:
                self.log["pos_des_m"] = start
                self._target(POS_ONLY, pos=start)
                self._next_tick()
            self._set_phase("track")
            self.tracking = True
            self._track(track_at, track_s)
        self.tracking = False
        self._set_phase("land")
        # a vehicle that a failsafe has landed and disarmed already (a fault) is down
        if self.armed and not self._command(ml.MAV_CMD_NAV_LAND).accepted:
            raise self._refused("to land")
        self._wait_for(
            "landed and disarmed", lambda: not self.armed, float(ms.get("land_timeout_s", 60))
        )

    def _set_mode(self, behaviour: str, timeout_s: float) -> None:
        """Ask for the mode until a HEARTBEAT shows it: an ArduCopter still initialising
        accepts GUIDED, then applies its initial mode (STABILIZE) when its start-up ends."""
        want = self.dialect.custom_mode(behaviour)
        limit = self.t + timeout_s
        while self.hb.custom_mode != want:
            seen = self.autopilot.hb_count  # a HEARTBEAT from after the request tells
            self._until_accepted(
                f"the {behaviour} mode ({self.dialect.mode_name(want)})",
                max(limit - self.t, 0.0),
                ml.MAV_CMD_DO_SET_MODE,
                *self.dialect.do_set_mode_params(behaviour),
            )
            self._wait_autopilot(lambda s=seen: self.autopilot.hb_count > s, 3.0)
            if self.hb.custom_mode != want and self.t > limit:
                raise self._refused(f"the {behaviour} mode for {timeout_s:.0f} s")

    def _arm(self, timeout_s: float) -> None:
        if not self.armed:
            self._until_accepted("to arm", timeout_s, ml.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def _learn_local_origin(self) -> None:
        """Where the autopilot's local NED frame starts, in the world (GPS_GLOBAL_ORIGIN
        against [autopilot] origin_*): the built-in one's is the world origin, ArduPilot's is
        where its EKF first had a position. Position targets are sent in that frame."""
        ap = self.autopilot
        ap.local_origin_enu = None
        self._command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        if not self._wait_autopilot(lambda: ap.local_origin_enu is not None, 10.0):
            raise AgentFailed(
                "no GPS_GLOBAL_ORIGIN from the autopilot: position targets need the origin of "
                "its local frame"
            )

    def _takeoff(self, start: np.ndarray) -> None:
        alt = float(start[2] - self.pos[2])
        if self.dialect.takeoff_by_command:  # (ArduCopter) in GUIDED
            self._until_accepted(
                "the take-off", 10.0, ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt
            )
            self._wait_for("the take-off", lambda: self.pos[2] > start[2] - 0.3, 60.0)
        # both dialects: a position target to the start (PX4 OFFBOARD climbs to it)
        self._target(POS_ONLY, pos=start)

    @property
    def command_lag_s(self) -> float:
        """The lag the ESO is fed the command through: the autopilot's, and the position's
        latency (a sample at a tick shows the acceleration of latency_s before it): lag then
        delay, e^(-Ls) / (1 + τ s), is 1 / (1 + (τ + L) s) to first order (docs/agents.md).
        Outdoors RTK's 50 ms is half the autopilot's lag; motion capture's 5 ms is nothing."""
        return self.autopilot_lag_s + self.position_latency_s

    def _sample_time(self, track_at: float) -> float:
        """Plan time of the position sample in hand: measured at step pos_stamp, read as of
        its latency later (the command model's delay)."""
        return (self.pos_stamp + self.position_latency_steps) / self.rate - track_at

    def _reference_table(self, track_at: float, track_s: float) -> dict:
        """The reference at each step the tracking's ticks will come at (a tick apart from
        this one, from the first at track_at on), keyed by the step: the same samples as at
        each tick, with the same τ, made in one go. Lockstep only, where the world waits for
        each tick's work: inside a tick, among the other processes' work, a sample costs
        several times as much (docs/agents.md). In realtime a tick's cost sets no speed, and
        the table's burst of work at the mission would fall in the world's realtime frames;
        on the wall clock the ticks fall on no step grid. None then."""
        if self.wall_clock or self.realtime:
            return {}
        first = self.step
        while first / self.rate + 1e-9 < track_at:  # as the formation's ticks end
            first += self.tick_steps
        end = int((track_at + track_s) * self.rate) + self.tick_steps  # past the last tick
        return {
            s: self.ref.sample(s / self.rate - track_at) for s in range(first, end, self.tick_steps)
        }

    def _track(self, track_at: float, track_s: float) -> None:
        law = TrackingLaw(
            self.controller,
            self.gains,
            self.period,
            k1=self.k1,
            k2=self.k2,
            pid=self.pid,
            pid_accel_sigma_m_s2=self.pid_accel_sigma,
            position_sigma_m=self.position_sigma_m,
            accel_max_m_s2=self.accel_max,
            command_lag_s=self.command_lag_s,
        )
        used_stamp = None
        last_fresh_s = self.t
        ref_at_step = self.ref_at_step
        while True:
            tau = self.t - track_at
            if tau > track_s + 1e-9:
                self.stats.regain_position(self.t)  # a loss to the end lasted to it
                return
            ref = ref_at_step.pop(self.step, None)
            rd, vd, ad = ref if ref is not None else self.ref.sample(tau)
            r = self.pos.copy()
            law.tick()
            fresh = self.pos_stamp != used_stamp
            if fresh:
                # the observers at the sample's own time: an older sample, read when the
                # newer ones were lost, is not taken for one of the tick's time
                t_obs = tau if self.wall_clock else self._sample_time(track_at)
                if self.stats.regain_position(self.t):  # back after a loss
                    law.restart(r, t_obs)
                law.measured(t_obs, r)
                used_stamp = self.pos_stamp
                last_fresh_s = self.t
            else:
                r = law.predicted(tau)
                self.stats.stale_ticks += 1
                if self.t - last_fresh_s > self.position_loss_s + 1e-9:
                    # lost: no targets, so that the autopilot's own failsafe acts (ArduPilot
                    # GUIDED: brake and hold after GUID_TIMEOUT; PX4: offboard loss)
                    if self.stats.lose_position(self.t):
                        self.stream = None
                    self.log.update(pos_des_m=rd, vel_des_m_s=vd, accel_cmd_m_s2=np.full(3, np.nan))
                    self.stats.tracked(float(np.linalg.norm(r - rd)), self.tick_started)
                    self._next_tick()
                    continue
            u = law.command(r, rd, vd, ad, self.vel if fresh else None)
            self._target(ACC_ONLY, acc=u)
            self.log.update(
                pos_des_m=rd,
                vel_des_m_s=vd,
                vel_est_m_s=law.velocity_estimate,
                xi_est_m_s2=law.disturbance_estimate,
                accel_cmd_m_s2=u,
            )
            self.stats.tracked(float(np.linalg.norm(r - rd)), self.tick_started)
            self._next_tick()

    def summary(self) -> dict:
        return {
            **self.shell_summary.as_dict(),
            **self.stats.figures(),
            "mission_late_s": self.mission_late_s,
            "uav": self.id,
            "controller": self.controller,
            "phase": m.PHASES[self.phase],
            "mav_sent": self.mav_sent,
            "stop_reason": self.stop_reason or "landed",
            "link_fault_samples": self.link,
            "receive_lag_ms": self.ticks.receive_lag.summary(),
            "scheduling": self.scheduling,
            "params": self.params_report,
        }
