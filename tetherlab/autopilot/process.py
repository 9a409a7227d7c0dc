"""The autopilot process: the world link (Zenoh), the vehicle, and MAVLink service.

One thread does the work, in arrival order: sensor samples into the estimator, each Clock
into one control step and an ActuatorCommand back (lockstep: the world waits for it), MAVLink
bytes into messages and their answers. Zenoh and sockets only feed its inbox. Telemetry is
scheduled in sim time. Frames: the world is ENU/FLU, MAVLink NED/FRD; tetherlab.frames converts.
"""

from __future__ import annotations

import math
import queue
import sys
import time
from dataclasses import dataclass

import numpy as np

from ..bus import messages as m
from ..bus.keys import PREFIX, actuator_key, agent_key
from ..bus.messages import other_world
from ..bus.session import declare_publisher, on_departure
from ..mavlink import mavlink2 as ml
from ..mavlink.dialects import DIALECTS, MAV_TYPE_QUADROTOR
from ..model import frames
from ..runtime.serve import busy_while, compile_turn
from ..runtime.shell import ProcessShell
from ..scenario import Config, ConfigError, uav_port
from .control import ControlRows
from .control import compile_kernels as compile_control_kernels
from .estimator import MOTION_CAPTURE_SIGMA_M, Estimate, Estimator, EstimatorRows
from .estimator import compile_kernels as compile_estimator_kernels
from .link import Link, Peer
from .mission import MissionService, legs_of
from .modes import SEV_INFO, SEV_WARNING, Target
from .params import scenario_params
from .telemetry import BUILDERS, TelemetryFrame
from .vehicle import Vehicle

# A stream due at a multiple of its interval is sent on the frame at that sim time: a frame's
# time (step / rate) and the multiple (sums of 0.1 s) are both rounded, either way.
DUE_SLACK_S = 1e-9

# Autopilot.last_cmd of a frame answered by `answer_standing`: its host's driver holds it
STANDING = m.ActuatorCommand(0, -1, m.ACT_WRENCH, np.zeros(4))

# Default stream intervals, s of sim time (ArduPilot SITL streams about these to a GCS).
DEFAULT_INTERVALS = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "SYSTEM_TIME": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "ATTITUDE": 0.1,
    "ATTITUDE_QUATERNION": 0.1,
    "LOCAL_POSITION_NED": 0.1,
    "GLOBAL_POSITION_INT": 0.1,
    "GPS_RAW_INT": 0.5,
    "HOME_POSITION": 2.0,
    "VFR_HUD": 0.25,
    "MISSION_CURRENT": 1.0,
    "POSITION_TARGET_LOCAL_NED": 0.5,
}


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the autopilot's kernels: the estimator's and the
    control laws'."""
    compile_estimator_kernels()
    compile_control_kernels()


MSG_IDS = {
    name: getattr(ml, f"MAVLINK_MSG_ID_{name}")
    for name in [*DEFAULT_INTERVALS, "AUTOPILOT_VERSION", "GPS_GLOBAL_ORIGIN"]
}
# REQUEST_DATA_STREAM groups (MAV_DATA_STREAM) -> messages.
DATA_STREAMS = {
    ml.MAV_DATA_STREAM_EXTENDED_STATUS: ["SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE"],
    ml.MAV_DATA_STREAM_POSITION: ["GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"],
    ml.MAV_DATA_STREAM_EXTRA1: ["ATTITUDE", "ATTITUDE_QUATERNION"],
    ml.MAV_DATA_STREAM_EXTRA2: ["VFR_HUD"],
}
# the world's streams an autopilot reads, by the key's last part
_DECODERS = {
    "clock": m.Clock,
    "imu": m.Imu,
    "optitrack": m.Pose,
    "rtk": m.GnssFix,
    "gps": m.GnssFix,
}
FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force


def _int(x: float) -> int:
    """A command parameter as an integer (NaN, which clients send for unused, is 0)."""
    return int(x) if math.isfinite(x) else 0


def _bits(mask: int, *bits: int) -> bool:
    """ArduPilot's rule: any ignore bit of a group ignores the whole group."""
    return any(mask & (1 << b) for b in bits)


@dataclass(frozen=True)
class CommandResult:
    """What a command gets: its COMMAND_ACK result, the STATUSTEXT that says why (a refusal),
    and what follows the ACK: the new state to every client, a reply to the asker alone."""

    result: int
    text: str | None = None
    heartbeat: bool = False
    reply: object | None = None

    @classmethod
    def of(cls, reason: str | None, refused: int = ml.MAV_RESULT_DENIED, heartbeat=False):
        """Accepted (and then the heartbeat, if asked) when the vehicle gave no reason, else
        `refused` with the reason."""
        if reason:
            return cls(refused, reason)
        return cls(ml.MAV_RESULT_ACCEPTED, heartbeat=heartbeat)


class Autopilot(ProcessShell):
    def __init__(
        self,
        cfg: Config,
        uav_id: int,
        *,
        run: str | None = None,
        endpoint: str | None = None,
        router: str | None = None,
        dialect: str | None = None,
        tcp_port: int | None = None,
        signing_key_hex: str | None = None,
        gate_agent: bool = False,
        inbox=None,
        estimator_row: tuple[EstimatorRows, int] | None = None,
        control_row: tuple[ControlRows, int] | None = None,
    ):
        sc = cfg.scenario
        ap = sc.autopilot
        if not 1 <= uav_id <= cfg.n_uavs:
            raise ConfigError(f"--id {uav_id}: the scenario has UAVs 1..{cfg.n_uavs}")
        # what the MAVLink threads (and, in its own process, Zenoh) hand to the one thread
        # that does the work; a host of several autopilots passes one that tags each item
        super().__init__(
            cfg,
            f"autopilot{uav_id}",
            run=run,
            endpoint=endpoint,
            router=router,
            who=f"autopilot {uav_id}",
            inbox=inbox,
        )
        self.on_stop(lambda: self.inbox.put(("stop", None, b"")))
        self.cfg, self.id = cfg, uav_id
        self.dialect = DIALECTS[dialect or ap.dialect]
        self.params = scenario_params(cfg)
        self.params.fix("SYSID_THISMAV", uav_id)
        # a host's autopilots: rows of one set of arrays, stepped together (host.py)
        self.est = Estimator(self.params, *(estimator_row or ()))
        self.vehicle = Vehicle(
            self.dialect,
            cfg.uav.mass_kg,
            cfg.uav.inertia_kg_m2,
            cfg.uav.thrust_max_n,
            self.params,
            control_row,
        )
        self.vehicle.estimate_source = self._est
        self.ctl, self.ctl_row = self.vehicle.rows, self.vehicle.row
        self._ctl_rows = np.array([self.ctl_row])  # step_rows' argument for this one
        if sc.initial.kind == "airborne":
            self.vehicle.start_airborne(sc.world.ground.height_m)
        self.dt = 1.0 / sc.world.control_rate_hz
        self.rate = sc.world.physics_rate_hz
        self.frame_steps = sc.world.physics_rate_hz // sc.world.control_rate_hz
        base = ap.tcp_base_port if tcp_port is None else tcp_port
        self.tcp_port = uav_port(base, uav_id) if base else None
        if tcp_port is not None:
            self.tcp_port = tcp_port
        udp = []
        self.udp_out = udp
        for ep in ap.udp_out:
            host, _, port = ep.rpartition(":")
            udp.append((host, uav_port(int(port), uav_id)))
        key_hex = signing_key_hex or ap.signing_key_hex
        self.link = Link(
            uav_id,
            1,
            ap.bind,
            self.tcp_port,
            udp,
            self.inbox,
            bytes.fromhex(key_hex) if key_hex else None,
        )
        kinds = {p.kind for p in cfg.position_sensors}
        src = ap.position_source
        if src == "auto":
            src = next((k for k in ("optitrack", "rtk", "gps") if k in kinds), None)
        elif src not in kinds:
            raise ConfigError(
                f"{cfg.path}: key 'autopilot.position_source' = {src!r}: the scenario's "
                f"sensors carry {sorted(kinds)}"
            )
        self.position_source = src
        self.origin = (ap.origin_lat_deg, ap.origin_lon_deg, ap.origin_alt_m)
        self.mission = MissionService(
            self.dialect.mission_item0_is_home,
            send=lambda msg, peer: self.link.send(msg, only=peer),
            say=lambda text: self.statustext(SEV_INFO, text),
        )
        self.t = 0.0
        self.last_gnss: m.GnssFix | None = None
        self.counters = {
            "bad_frames": 0,
            "rejected_signature": 0,
            "commands": 0,
            "frames": 0,
            "rejected_targets": 0,
            "skipped_clocks": 0,
        }
        self.receive_lag = m.ReceiveLag("world clock")  # a bus autopilot's (hosted: none)
        self.frame = -1
        self.gate_agent = gate_agent
        self.gate: tuple[int, int] | None = None  # the agent's (release_step, mav_sent)
        self.companion_msgs = 0
        self.pending_clock: m.Clock | None = None
        self.last_cmd: m.ActuatorCommand | None = None
        self._ned_of = None  # the estimate _ned_cache was made from
        # where each frame's ActuatorCommand goes: Zenoh in a process of its own (run), the
        # world's inbox by a call when the world hosts it (autopilot/host.py)
        self.send_command = lambda cmd: None
        self.clock_est = None
        self.stepped = False  # a control step has taken a snapshot of the estimate
        # the earliest sim time a stream is due for a client (-inf: look), as of when
        # link.peers_added was _peers_seen
        self._telemetry_due = -math.inf
        self._peers_seen = 0
        self._sender: tuple[int, int] | None = None  # who sent the message being handled
        self.boot_wall = time.time()

    # ---- geodesy ------------------------------------------------------------------------

    def to_global(self, pos_enu) -> tuple[int, int, int]:
        lat, lon, alt = frames.enu_to_geodetic(self.origin, pos_enu)
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3))

    def to_enu(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> np.ndarray:
        return frames.geodetic_to_enu(self.origin, lat_deg, lon_deg, alt_amsl_m)

    def _home_enu(self) -> np.ndarray:
        """Home, or before there is one the ground below the estimate (where arming puts it)."""
        v = self.vehicle
        if v.home is not None:
            return v.home
        pos = self._est().pos_enu_m
        return np.array([pos[0], pos[1], v.ground_z if v.awaiting_estimate else pos[2]])

    def _sync_mission(self) -> None:
        """A new mission, or a new current item: the vehicle's legs from it."""
        ms = self.mission
        if ms.changed:
            ms.changed = False
            self.vehicle.load_mission(legs_of(ms.items, ms.current, self.to_enu, self._home_enu()))
            self._mission_current(None)

    # ---- the world ----------------------------------------------------------------------

    def on_world(self, key: str, data: bytes) -> None:
        """A sample from the bus (world/I/stream): decoded, then handled as `on_sample`."""
        parts = key.split("/")
        uav, stream = int(parts[3]), parts[4]
        if stream != "clock" and (uav != self.id or stream not in _DECODERS):
            return
        try:
            msg = self._clock_of(data) if stream == "clock" else _DECODERS[stream].decode(data)
        except m.DecodeError as err:
            self.drop(stream, err)
            return
        self.on_sample(stream, msg)

    def _clock_of(self, data: bytes) -> m.Clock:
        """A Clock from the bus that this world could have sent: the scenario's physics rate
        and a step at the start of its frame (the world's frame k starts at step k times
        the frame's steps). Anything else is dropped: a forged frame number far ahead would
        hold every real clock back, a forged rate would rescale time."""
        c = m.Clock.decode(data)
        if c.world != self.cfg.world_id:
            raise m.DecodeError(other_world(c, self.cfg, self.run_name))
        if c.physics_rate_hz != self.rate:
            raise m.DecodeError(f"Clock.physics_rate_hz = {c.physics_rate_hz}, not {self.rate}")
        if c.step != c.frame * self.frame_steps:
            raise m.DecodeError(
                f"Clock frame {c.frame} at step {c.step}: frames are {self.frame_steps} steps"
            )
        return c

    def on_sample(self, stream: str, msg) -> None:
        """One of the world's messages for this UAV: its Clock, an IMU sample, a position."""
        if stream == "clock":
            self.pending_clock = msg  # a newer clock replaces a held one
            self._try_clock()
        elif stream == "imu":
            self.est.on_imu(msg, msg.step / self.rate)
        elif stream == self.position_source:
            if stream == "optitrack":
                t = msg.step / self.rate
                s = MOTION_CAPTURE_SIGMA_M
                self.est.on_position(msg.pos_enu_m, t, s, s, quat=msg.quat)
            else:
                self.last_gnss = msg
                self.est.on_position(
                    msg.pos_enu_m,
                    msg.step / self.rate,
                    msg.h_acc_m,
                    msg.v_acc_m,
                    vel_enu=msg.vel_enu_m_s,
                    fix_type=msg.fix_type,
                )
        elif stream in ("rtk", "gps"):
            self.last_gnss = msg

    def on_clock(self, clock: m.Clock) -> None:
        if not self.steps_on(clock):
            cmd = self.last_cmd
            if clock.frame == self.frame and cmd is not None and cmd is not STANDING:
                # the world re-announces a frame (its start-up barrier): the same answer
                # again, not a second control step (lockstep runs must not depend on how often;
                # a standing answer is held by the host's driver as it is)
                self.send_command(cmd)
            return
        ctl, k = self.ctl, self.ctl_row
        t_s = clock.time_s
        if ctl.stepped_frame[k] != clock.frame:  # not stepped with the others (host.py)
            ctl.step_rows(self._ctl_rows, clock.frame, t_s, self.dt, self.est.rows)
        ctl.stepped_frame[k] = -1  # taken: a frame number seen again is stepped again
        if ctl.flown[k]:
            wrench = ctl.wrench[k].copy()
            self.answer(clock.frame, t_s, wrench, float(wrench[0]))
        else:
            self.answer(clock.frame, t_s, None, 0.0)

    def answer(self, frame: int, t_s: float, standing, thrust: float) -> None:
        """Frame `frame`'s command at t_s, its control row stepped (ControlRows.step_rows):
        `standing` is the wrench [thrust, torques] the compiled step flew for the standing
        setpoint (an array nothing writes again: the command holds it; `thrust` its first),
        or None when `Vehicle.update` decides (any other mode, or the setpoint taken
        down)."""
        self.frame = frame
        self.t = t_s
        self.clock_est = None  # built from the step's snapshot if anyone asks (_est)
        self.stepped = True
        if standing is not None:  # the standing setpoint, flown by the compiled step
            wrench = standing
            self.vehicle.flew_standing(t_s)
        else:
            out = self.vehicle.update(self._est(), self.dt)
            thrust = out.thrust_n if out.armed else 0.0
            if thrust > 0:
                wrench = np.empty(4)  # not np.array([t, *torque]): 3 µs
                wrench[0], wrench[1:] = out.thrust_n, out.torque_nm
        if thrust > 0:
            cmd = m.ActuatorCommand(self.id, frame, m.ACT_WRENCH, wrench)
        else:
            cmd = m.ActuatorCommand(self.id, frame, m.ACT_ROTOR, np.zeros(4))
        self.mission.tick(self.t)
        if self.vehicle.reached:
            for seq in self.vehicle.reached:
                self.link.send(ml.MAVLink_mission_item_reached_message(seq))
            self.vehicle.reached.clear()
            self._mission_current(None)
        # telemetry first: it is on its way to the agent before the world can go on
        self._telemetry()
        for sev, text in self.vehicle.texts:
            self.statustext(sev, text)
        self.vehicle.texts.clear()
        self.last_cmd = cmd
        self.send_command(cmd)
        self.counters["frames"] += 1

    def answer_standing(self, frame: int, t_s: float) -> bool:
        """Frame `frame`'s answer at t_s when the compiled step flew the standing setpoint
        (`answer` with `standing`) and nothing else falls due on this frame: no mission
        upload to chase, no item reached, no text, no telemetry. Then `answer`'s command
        would be the row's wrench, which the host's driver flies from the rows it is handed
        (backends/builtin/driver.py): no command object is made. False, with nothing done,
        when something is due: call `answer`."""
        v = self.vehicle
        if (
            t_s + DUE_SLACK_S >= self._telemetry_due
            or self.link.peers_added != self._peers_seen
            or self.mission.upload is not None
            or v.reached
            or v.texts
        ):
            return False
        self.frame = frame
        self.t = t_s
        self.clock_est = None
        self.stepped = True
        v.flew_standing(t_s)
        self.last_cmd = STANDING
        self.counters["frames"] += 1
        return True

    def steps_on(self, clock: m.Clock) -> bool:
        """Whether `clock` is answered by a control step (not a frame answered already)."""
        if clock.frame == self.frame and self.last_cmd is not None:
            return False
        return not (clock.frame < self.frame and clock.frame != 0)

    def answers_now(self, clock: m.Clock) -> bool:
        """Whether `clock`, given now, is answered at once by a control step."""
        return self._gate_open(clock) and self.steps_on(clock)

    def _est(self):
        """The estimate of the last control step: what MAVLink requests act on (the
        snapshot the step took: the live estimator may already hold samples of the next
        frame, depending on arrival timing); before any step, the live one."""
        if self.clock_est is None:
            if not self.stepped:
                return self.est.estimate(self.t)
            c, k = self.ctl, self.ctl_row
            pv = c.est_pv[k]
            self.clock_est = Estimate(
                self.t,
                pv[:3].copy(),
                pv[3:].copy(),
                c.est_quat[k].copy(),
                c.est_rates[k].copy(),
                bool(c.est_healthy[k]),
                bool(c.est_attitude_ok[k]),
                int(c.est_fix_type[k]),
            )
        return self.clock_est

    # ---- the agent gate (lockstep with the onboard computer) -----------------------------

    def on_agent(self, data: bytes) -> None:
        try:
            uav, release_step, mav_sent = m.AgentStatus.gate_of(data)
        except m.DecodeError as err:
            self.drop("agent state", err)
            return
        if uav == self.id:
            self.gate = (release_step, mav_sent)

    def on_agent_gone(self) -> None:
        """The agent's process is gone (its presence token ended: killed, crashed, or done):
        it holds no step back; what it sent before is still waited for."""
        self.gate = (m.RELEASE_ALL, self.gate[1] if self.gate else 0)

    def _gate_open(self, clock: m.Clock) -> bool:
        """With gate_agent, a clock is answered only once the agent has released its step
        and every MAVLink message it sent before releasing has been handled here."""
        if not self.gate_agent:
            return True
        if self.gate is None:
            return False
        release, sent = self.gate
        return clock.step <= release and self.companion_msgs >= sent

    def _try_clock(self) -> None:
        if self.pending_clock is not None and self._gate_open(self.pending_clock):
            clock, self.pending_clock = self.pending_clock, None
            self.on_clock(clock)

    # ---- telemetry ----------------------------------------------------------------------

    def statustext(self, severity: int, text: str) -> None:
        self.link.send(ml.MAVLink_statustext_message(severity, text.encode()[:50]))

    def _telemetry(self) -> None:
        """Each client's streams at its own rates (a TCP client is like a serial port of
        ArduPilot's: what one asks for changes nobody else's); a message due for several
        is built once."""
        t = self.t + DUE_SLACK_S
        # most frames nothing is due for anyone (streams run at 1-50 Hz): known without
        # looking at the clients, until one is added or a stream's interval set
        if t < self._telemetry_due and self.link.peers_added == self._peers_seen:
            return
        self._peers_seen = self.link.peers_added
        peers = self.link.clients()
        self._telemetry_due = min((peer.first_due for peer in peers), default=math.inf)
        if t < self._telemetry_due:
            return
        due: dict[str, list] = {}
        for peer in peers:
            if peer.intervals is None:  # a new client: the default streams
                self._default_streams(peer)
            next_due = peer.next_due
            for name, interval in peer.intervals.items():
                if interval <= 0 or t < next_due[name]:
                    continue
                # on the grid of multiples of the interval from sim time 0: a skipped clock
                # does not lower the rate, and a client that connected late (or was behind)
                # joins the same grid, whenever that was
                d = next_due[name] + interval
                next_due[name] = (
                    d if d > t - interval else (math.floor(t / interval) + 1) * interval
                )
                due.setdefault(name, []).append(peer)
            peer.first_due = min(
                (next_due[n] for n, interval in peer.intervals.items() if interval > 0),
                default=math.inf,
            )
        self._telemetry_due = min(peer.first_due for peer in peers)
        est = self._est()
        with self.link.batch():
            for name, peers in due.items():
                msg = self.build(name, est)
                if msg is not None:
                    self.link.send(msg, only=peers)

    def _default_streams(self, peer: Peer) -> None:
        """Due at once, then on multiples of each interval from sim time 0, whenever the
        client connected: in lockstep a client that connects one frame later (wall-clock
        timing) hears the same frames' telemetry."""
        peer.intervals = dict(DEFAULT_INTERVALS)
        peer.next_due = dict.fromkeys(DEFAULT_INTERVALS, 0.0)
        peer.first_due = self._telemetry_due = -math.inf

    def _set_interval(self, peer: Peer, name: str, interval_s: float) -> None:
        """One client's stream: interval_s > 0, or -1 (off)."""
        if peer.intervals is None:
            self._default_streams(peer)
        peer.intervals[name] = interval_s
        peer.next_due[name] = self.t
        # the next frame looks at every stream again
        peer.first_due = self._telemetry_due = -math.inf

    def heartbeat(self):
        v = self.vehicle
        base = (
            ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | ml.MAV_MODE_FLAG_GUIDED_ENABLED
            | ml.MAV_MODE_FLAG_STABILIZE_ENABLED
        )
        if v.armed:
            base |= ml.MAV_MODE_FLAG_SAFETY_ARMED
        status = ml.MAV_STATE_ACTIVE if v.armed else ml.MAV_STATE_STANDBY
        return ml.MAVLink_heartbeat_message(
            MAV_TYPE_QUADROTOR, self.dialect.autopilot, base, v.custom_mode, status, 3
        )

    def _ned(self, est) -> tuple:
        """The estimate in MAVLink's frames (NED, body FRD), once per estimate: several
        messages of one frame share it."""
        if self._ned_of is not est:
            # scalar math: at a 1 Hz boundary every stream is due at once, for every UAV,
            # in the frame an agent's tick starts (realtime: the frame that must not run late)
            q_ned = frames.quat_enu_flu_to_ned_frd(est.quat)
            p, q, r = (float(c) for c in est.rates_flu_rad_s)
            e, n, u = (float(c) for c in est.pos_enu_m)
            ve, vn, vu = (float(c) for c in est.vel_enu_m_s)
            self._ned_of = est
            self._ned_cache = (
                q_ned,
                frames.euler_from_quat(q_ned),
                (p, -q, -r),
                (n, e, -u),
                (vn, ve, -vu),
            )
        return self._ned_cache

    def build(self, name: str, est):
        """Message `name` of this autopilot's telemetry now, or None (telemetry.BUILDERS)."""
        builder = BUILDERS.get(name)
        if builder is None:
            return None
        # t is step / rate, rounded: a whole ms must not read as the one before
        boot_ms = int((self.t + DUE_SLACK_S) * 1000)
        return builder(self, est, TelemetryFrame(boot_ms, self._ned(est)))

    # ---- MAVLink in ---------------------------------------------------------------------

    def on_bytes(self, peer: Peer, data: bytes) -> None:
        try:
            msgs = peer.parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - garbage must never stop the autopilot
            self.counters["bad_frames"] += 1
            peer.parser.buf = bytearray()
            peer.parser.buf_index = 0
            return
        for msg in msgs:
            if (msg.get_srcSystem(), msg.get_srcComponent()) == (
                self.id,
                ml.MAV_COMP_ID_ONBOARD_COMPUTER,
            ):
                self.companion_msgs += 1
            if msg.get_type() == "BAD_DATA":
                reason = str(getattr(msg, "reason", ""))
                key = "rejected_signature" if "signature" in reason.lower() else "bad_frames"
                self.counters[key] += 1
                continue
            try:
                self.handle(peer, msg)
            except Exception as err:  # noqa: BLE001
                self.counters["bad_frames"] += 1
                print(f"autopilot {self.id}: {msg.get_type()}: {err}", file=sys.stderr)

    def _for_me(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        return ts in (0, self.id)

    def ack(self, peer: Peer, command: int, result: int, text: str | None = None) -> None:
        if text:
            self.statustext(SEV_WARNING, text)
        sender = self._sender or (0, 0)
        self.link.send(
            ml.MAVLink_command_ack_message(command, result, 0, 0, sender[0], sender[1]), only=peer
        )

    def handle(self, peer: Peer, msg) -> None:
        t = msg.get_type()
        self._sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if not self._for_me(msg):
            return
        if t.startswith("MISSION_") and self.mission.handle(
            peer, msg, self.t, self.to_global(self._home_enu()), self._sender
        ):
            self._sync_mission()
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            self.counters["commands"] += 1
            p = [msg.param1, msg.param2, msg.param3, msg.param4]
            if t == "COMMAND_LONG":
                p += [msg.param5, msg.param6, msg.param7]
                frame = ml.MAV_FRAME_GLOBAL  # a COMMAND_LONG's positions: AMSL, degrees
            else:
                p += [msg.x / 1e7, msg.y / 1e7, msg.z]
                frame = msg.frame
            try:
                self.command(peer, msg.command, p, frame)
            except Exception as err:  # noqa: BLE001 - answer, never crash
                self.ack(peer, msg.command, ml.MAV_RESULT_FAILED, f"Command failed: {err}")
        elif t == "SET_MODE":
            reason = self.vehicle.set_mode(msg.custom_mode)
            if reason:
                self.statustext(SEV_WARNING, reason)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self.position_target(msg)
        elif t == "SET_POSITION_TARGET_GLOBAL_INT":
            self.global_position_target(msg)
        elif t == "SET_ATTITUDE_TARGET":
            self.attitude_target(msg)
        elif t == "PARAM_REQUEST_LIST":
            names = self.params.names
            for i, n in enumerate(names):
                self.link.send(self._param_value(n, i), only=peer)
        elif t == "PARAM_REQUEST_READ":
            names = self.params.names
            name = (
                msg.param_id.rstrip("\x00")
                if isinstance(msg.param_id, str)
                else msg.param_id.decode().rstrip("\x00")
            )
            if msg.param_index >= 0 and msg.param_index < len(names):
                name = names[msg.param_index]
            if name in names:
                self.link.send(self._param_value(name, names.index(name)), only=peer)
        elif t == "PARAM_SET":
            name = (
                msg.param_id.rstrip("\x00")
                if isinstance(msg.param_id, str)
                else msg.param_id.decode().rstrip("\x00")
            )
            err = self.params.set(name, float(msg.param_value))
            if err:
                self.statustext(SEV_WARNING, f"Param refused: {err}")
            if name in self.params.names:
                self.vehicle.set_gains()
                self.est.set_gains()
                self.link.send(self._param_value(name, self.params.names.index(name)))
        elif t == "REQUEST_DATA_STREAM":
            for name in (
                DATA_STREAMS.get(msg.req_stream_id, [])
                if msg.req_stream_id
                else [n for g in DATA_STREAMS.values() for n in g]
            ):
                rate = min(msg.req_message_rate, 1.0 / self.dt)  # uint16: finite
                self._set_interval(peer, name, (1.0 / rate) if msg.start_stop and rate else -1)
        elif t == "TIMESYNC":
            if msg.tc1 == 0:
                self.link.send(ml.MAVLink_timesync_message(int(self.t * 1e9), msg.ts1), only=peer)

    def _param_value(self, name: str, index: int):
        return ml.MAVLink_param_value_message(
            name.encode(),
            self.params[name],
            ml.MAV_PARAM_TYPE_REAL32,
            len(self.params.names),
            index,
        )

    def command(self, peer: Peer, cmd: int, p: list[float], frame: int) -> CommandResult:
        """A COMMAND_LONG / COMMAND_INT (params 1-7, positions' `frame`): its handler in
        COMMANDS decides, the ACK says what it decided (and a STATUSTEXT why, if refused),
        and what follows the ACK goes after it."""
        est = self._est()
        self.vehicle.last_est = est
        handler = COMMANDS.get(cmd)
        r = (
            handler(self, peer, p, frame, est)
            if handler
            else CommandResult(ml.MAV_RESULT_UNSUPPORTED)
        )
        self.ack(peer, cmd, r.result, r.text)
        if r.heartbeat:  # the new state at once, also while sim time stands still
            self.link.send(self.heartbeat())
        if r.reply is not None:
            self.link.send(r.reply, only=peer)
        return r

    # ---- the commands' handlers: (peer, params, frame, estimate) -> CommandResult ---------

    def _arm_disarm(self, peer, p, frame, est) -> CommandResult:
        force = _int(p[1]) == FORCE_MAGIC
        v = self.vehicle
        reason = v.arm(est, force) if p[0] >= 0.5 else v.disarm(force)
        return CommandResult.of(reason, refused=ml.MAV_RESULT_FAILED, heartbeat=True)

    def _do_set_mode(self, peer, p, frame, est) -> CommandResult:
        if not _int(p[0]) & ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return CommandResult(ml.MAV_RESULT_UNSUPPORTED, "Set mode: only custom modes")
        reason = self.vehicle.set_mode(self.dialect.custom_mode_from_command(p[1], p[2]))
        return CommandResult.of(reason, heartbeat=True)

    def _takeoff(self, peer, p, frame, est) -> CommandResult:
        v, alt = self.vehicle, p[6]
        if self.dialect.takeoff_alt_amsl and math.isfinite(alt):
            alt = alt - self.origin[2] - (v.home[2] if v.home is not None else 0.0)
        return CommandResult.of(v.takeoff(alt if math.isfinite(alt) else None))

    def _land(self, peer, p, frame, est) -> CommandResult:
        return CommandResult.of(self.vehicle.land())

    def _return_to_launch(self, peer, p, frame, est) -> CommandResult:
        return CommandResult.of(self.vehicle.set_mode(self.dialect.custom_mode("rtl")))

    def _mission_start(self, peer, p, frame, est) -> CommandResult:
        first = _int(p[0])
        reason = self.mission.set_current(first) if first > 0 else None
        self._sync_mission()
        return CommandResult.of(reason or self.vehicle.set_mode(self.dialect.custom_mode("auto")))

    def _set_mission_current(self, peer, p, frame, est) -> CommandResult:
        reason = self.mission.set_current(_int(p[0]))
        self._sync_mission()
        return CommandResult.of(reason)

    def _reposition(self, peer, p, frame, est) -> CommandResult:
        goal = self._global_goal(p[4], p[5], p[6], frame, est)
        return CommandResult.of(
            "Reposition: frame not supported" if goal is None else self.vehicle.reposition(goal)
        )

    def _set_message_interval(self, peer, p, frame, est) -> CommandResult:
        name = next((n for n, i in MSG_IDS.items() if i == _int(p[0])), None)
        if name is None or name == "AUTOPILOT_VERSION":
            return CommandResult(ml.MAV_RESULT_UNSUPPORTED)
        us = p[1]
        if not math.isfinite(us) or (us < 0 and us != -1):
            return CommandResult(ml.MAV_RESULT_DENIED, f"interval {us}: not -1, 0 or microseconds")
        # no faster than the control frames that carry telemetry
        interval = DEFAULT_INTERVALS[name] if us == 0 else (-1 if us < 0 else us / 1e6)
        self._set_interval(peer, name, interval if interval < 0 else max(interval, self.dt))
        return CommandResult(ml.MAV_RESULT_ACCEPTED)

    def _request_message(self, peer, p, frame, est, mid: int | None = None) -> CommandResult:
        mid = _int(p[0]) if mid is None else mid
        name = next((n for n, i in MSG_IDS.items() if i == mid), None)
        reply = self.build(name, est) if name else None
        if reply is None:
            return CommandResult(ml.MAV_RESULT_UNSUPPORTED)
        return CommandResult(ml.MAV_RESULT_ACCEPTED, reply=reply)

    def _request_capabilities(self, peer, p, frame, est) -> CommandResult:
        return self._request_message(peer, p, frame, est, mid=MSG_IDS["AUTOPILOT_VERSION"])

    def _global_goal(self, lat, lon, alt, frame, est) -> np.ndarray | None:
        """A global position (NaN or 0 latitude / longitude: where it is; NaN altitude: its
        height) in ENU; frames GLOBAL(_INT) are AMSL, GLOBAL_RELATIVE_ALT(_INT) above home."""
        here = est.pos_enu_m
        rel = frame in (ml.MAV_FRAME_GLOBAL_RELATIVE_ALT, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        if not rel and frame not in (ml.MAV_FRAME_GLOBAL, ml.MAV_FRAME_GLOBAL_INT):
            return None
        keep_xy = not (math.isfinite(lat) and math.isfinite(lon)) or (lat == 0 and lon == 0)
        goal = here.copy() if keep_xy else self.to_enu(lat, lon, 0.0)
        if math.isfinite(alt):
            goal[2] = (self._home_enu()[2] + alt) if rel else self.to_enu(0.0, 0.0, alt)[2]
        else:
            goal[2] = here[2]
        return goal

    def global_position_target(self, msg) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT: a position in a global frame (velocity and
        acceleration groups, yaw: as the local message's)."""
        mask = msg.type_mask
        if _bits(mask, 0, 1, 2):
            self._reject("Target rejected: a global target needs its position")
            return
        goal = self._global_goal(
            msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt, msg.coordinate_frame, self._est()
        )
        if goal is None:
            self._reject(f"Target rejected: frame {msg.coordinate_frame}")
            return
        vel = (
            None if _bits(mask, 3, 4, 5) else frames.ned_to_enu(np.array([msg.vx, msg.vy, msg.vz]))
        )
        yaw = None if _bits(mask, 10) else math.pi / 2 - msg.yaw
        reason = self.vehicle.set_target(Target(self.t, pos=goal, vel=vel, yaw=yaw))
        if reason:
            self._reject(reason)

    def _mission_current(self, peer) -> None:
        """MISSION_CURRENT now (an item reached, a new mission): not only on its stream."""
        msg = self.build("MISSION_CURRENT", self._est())
        self.link.send(msg, only=peer)

    def _reject(self, reason: str) -> None:
        self.counters["rejected_targets"] += 1
        self.statustext(SEV_WARNING, reason)

    def position_target(self, msg) -> None:
        mask = msg.type_mask
        frame = msg.coordinate_frame
        if frame not in (
            ml.MAV_FRAME_LOCAL_NED,
            ml.MAV_FRAME_LOCAL_OFFSET_NED,
            ml.MAV_FRAME_BODY_NED,
            ml.MAV_FRAME_BODY_OFFSET_NED,
        ):
            self._reject(f"Target rejected: frame {frame}")
            return
        groups = [
            None if _bits(mask, *bits) else np.array(v, dtype=float)
            for bits, v in (
                ((0, 1, 2), (msg.x, msg.y, msg.z)),
                ((3, 4, 5), (msg.vx, msg.vy, msg.vz)),
                ((6, 7, 8), (msg.afx, msg.afy, msg.afz)),
            )
        ]
        if all(g is None for g in groups) and _bits(mask, 10) and _bits(mask, 11):
            return
        scalars = [x for b, x in ((10, msg.yaw), (11, msg.yaw_rate)) if not _bits(mask, b)]
        if any(g is not None and not np.all(np.isfinite(g)) for g in groups) or not all(
            math.isfinite(x) for x in scalars
        ):
            self._reject("Target rejected: non-finite value")
            return
        est = self._est()
        if frame in (ml.MAV_FRAME_BODY_NED, ml.MAV_FRAME_BODY_OFFSET_NED):
            # forward-right-down axes turned by the heading: rotate into NED
            yaw_ned = math.pi / 2 - est.euler[2]
            c, s = math.cos(yaw_ned), math.sin(yaw_ned)
            groups = [
                None if g is None else np.array([c * g[0] - s * g[1], s * g[0] + c * g[1], g[2]])
                for g in groups
            ]
        pos, vel, acc = (None if g is None else frames.ned_to_enu(g) for g in groups)
        if (
            frame in (ml.MAV_FRAME_LOCAL_OFFSET_NED, ml.MAV_FRAME_BODY_OFFSET_NED)
            and pos is not None
        ):
            pos = est.pos_enu_m + pos
        yaw = None if _bits(mask, 10) else math.pi / 2 - msg.yaw
        yaw_rate = None if _bits(mask, 11) else -msg.yaw_rate
        reason = self.vehicle.set_target(
            Target(self.t, pos=pos, vel=vel, acc=acc, yaw=yaw, yaw_rate=yaw_rate)
        )
        if reason:
            self._reject(reason)

    def attitude_target(self, msg) -> None:
        mask = msg.type_mask
        quat = None
        if not mask & ml.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            q = np.asarray(msg.q, float)
            if not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1) > 1e-3:
                self._reject("Target rejected: attitude quaternion not unit")
                return
            r = frames.rot_enu_flu_to_ned_frd(frames.quat_to_rot(q))  # involution: NED->ENU
            quat = frames.rot_to_quat(r)
        thrust = None if mask & ml.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE else msg.thrust
        reason = self.vehicle.set_target(Target(self.t, att_quat=quat, thrust=thrust))
        if reason:
            self._reject(reason)

    # ---- the loop -----------------------------------------------------------------------

    def _process(self, batch: list) -> None:
        """Handle queued items in order. Only the newest Clock of a batch is answered: in
        realtime a backlog of clocks means this process fell behind, and answering stale
        frames would only add latency (lockstep never queues more than one)."""
        clocks: dict[int, m.Clock | None] = {}  # batch index -> its clock (None: malformed)
        now = time.time_ns()  # a batch is taken as soon as its first item has come
        for k, (kind, who, data) in enumerate(batch):
            if kind == "world" and who.endswith("/clock"):
                try:  # a malformed sample must not stand in for the real Clock
                    clocks[k] = self._clock_of(data)
                    self.receive_lag.add(clocks[k].sent_unix_ns, now)
                except m.DecodeError as err:
                    clocks[k] = None
                    self.drop("clock", err)
        good = [k for k, c in clocks.items() if c is not None]
        self.counters["skipped_clocks"] += max(len(good) - 1, 0)
        newest = good[-1] if good else None
        for k, item in enumerate(batch):
            if k == newest:
                self.on_sample("clock", clocks[k])  # decoded once, above
            elif k not in clocks:
                self.handle_item(item)

    def handle_item(self, item) -> None:
        """One inbox item: a world sample, MAVLink bytes, the agent's state, a new client."""
        kind, who, data = item
        if kind == "world":
            self.on_world(who, data)
        elif kind == "mav":
            self.on_bytes(who, data)
            self._try_clock()
        elif kind == "agent":
            self.on_agent(data)
            self._try_clock()
        elif kind == "agent_gone":
            self.on_agent_gone()
            self._try_clock()
        elif kind == "peer_open":
            # a new client hears a HEARTBEAT at once, even while sim time stands still
            self.link.send(self.heartbeat(), only=who)

    def run(self, ready=None) -> dict:
        with (
            compile_turn("autopilot", "the autopilot's kernels"),
            busy_while("compiling the estimator and the control laws"),
        ):
            compile_kernels()
        self.link.start()
        try:
            with self.open_session() as session:
                pub = declare_publisher(session, actuator_key(self.run_name, self.id))
                self.send_command = lambda cmd: pub.put(cmd.encode())
                # one subscriber for its own world streams (clock, IMU, positioning): one
                # ordered callback stream, so every sample published before a Clock is
                # handled before it (lockstep determinism)
                subs = [
                    session.declare_subscriber(
                        f"{PREFIX}/{self.run_name}/world/{self.id}/*",
                        lambda s: self.inbox.put(("world", str(s.key_expr), s.payload.to_bytes())),
                    )
                ]
                # a world that ends leaves nothing to fly: stop, saying so
                subs.append(self.follow_world(session))
                if self.gate_agent:
                    key = agent_key(self.run_name, self.id)
                    subs.append(
                        session.declare_subscriber(
                            key, lambda s: self.inbox.put(("agent", None, s.payload.to_bytes()))
                        )
                    )
                    subs.append(
                        on_departure(
                            session, key, lambda _k: self.inbox.put(("agent_gone", None, b""))
                        )
                    )
                if ready:
                    ready(
                        {
                            "uav": self.id,
                            "gate_agent": self.gate_agent,
                            "dialect": self.dialect.name,
                            "mavlink": f"tcp:127.0.0.1:{self.tcp_port}" if self.tcp_port else None,
                            "udp_out": [f"udp:{h}:{p}" for h, p in self.udp_out],
                            "sysid": self.id,
                            "run": self.run_name,
                            "position_source": self.position_source,
                        }
                    )
                while not self.stopped:
                    try:
                        batch = [self.inbox.get(timeout=0.5)]
                    except queue.Empty:
                        continue
                    while True:  # take all that is waiting
                        try:
                            batch.append(self.inbox.get_nowait())
                        except queue.Empty:
                            break
                    self._process(batch)
                for sub in subs:
                    sub.undeclare()
        finally:
            self.link.close()
        return self.summary()

    def summary(self) -> dict:
        return {
            **self.shell_summary.as_dict(),
            "uav": self.id,
            **self.counters,
            # informative, not the run's fault: a slow client dropped, strangers' datagrams
            "dropped_clients": self.link.dropped_clients,
            "ignored_datagrams": self.link.ignored_datagrams,
            "unsendable_messages": self.link.unsendable,
            "receive_lag_ms": self.receive_lag.summary(),
        }


# MAV_CMD -> its handler (Autopilot._<name>); a command not here is UNSUPPORTED
COMMANDS = {
    ml.MAV_CMD_COMPONENT_ARM_DISARM: Autopilot._arm_disarm,
    ml.MAV_CMD_DO_SET_MODE: Autopilot._do_set_mode,
    ml.MAV_CMD_NAV_TAKEOFF: Autopilot._takeoff,
    ml.MAV_CMD_NAV_LAND: Autopilot._land,
    ml.MAV_CMD_NAV_RETURN_TO_LAUNCH: Autopilot._return_to_launch,
    ml.MAV_CMD_MISSION_START: Autopilot._mission_start,
    ml.MAV_CMD_DO_SET_MISSION_CURRENT: Autopilot._set_mission_current,
    ml.MAV_CMD_DO_REPOSITION: Autopilot._reposition,
    ml.MAV_CMD_SET_MESSAGE_INTERVAL: Autopilot._set_message_interval,
    ml.MAV_CMD_REQUEST_MESSAGE: Autopilot._request_message,
    ml.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Autopilot._request_capabilities,
}
