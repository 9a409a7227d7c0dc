"""The agent process: UAV I's onboard computer.

Inputs: its own position stream from the world (the configured position sensor: RTK-GPS,
OptiTrack or GPS) and the world clock, over Zenoh; nothing else (no payload, no truth, no other
UAV: `subscriptions` lists every key it listens to). Output: MAVLink to its autopilot, which
may be the built-in one, ArduPilot or PX4 (dialect from the HEARTBEAT, tables in
tetherlab.dialects): offboard mode, arm, take off, fly to the trajectory's start, then at the
agent rate the ESO (eq. 35) and eq. 37 (or the PID baseline) as acceleration targets, then land.

Time is the world's sim time (from the clock); the agent ticks when it crosses k / rate_hz.
So far the agent flies UAV trajectories given in the scenario ([[uav_trajectories]]); the
formation planner's r_id is issue 5's next step.
"""

from __future__ import annotations

import queue
import time

import numpy as np

from .. import frames
from ..bus import messages as m
from ..bus.keys import world_key
from ..bus.session import open_session
from ..config import Config, ConfigError
from ..dialects import dialect_of_heartbeat
from ..mavlink import mavlink2 as ml
from ..mavlink import mavutil
from ..model.trajectory import Sinusoid
from .control import Pid, eso_output_feedback
from .observer import EsoGains, FixedTimeEso

ACC_ONLY = (0b111 << 0) | (0b111 << 3) | (1 << 10) | (1 << 11)
POS_ONLY = (0b111 << 3) | (0b111 << 6) | (1 << 10) | (1 << 11)


class Agent:
    def __init__(
        self,
        cfg: Config,
        uav_id: int,
        *,
        run: str | None = None,
        endpoint: str | None = None,
        router: str | None = None,
        mavlink_url: str | None = None,
    ):
        sc = cfg.scenario
        if sc.uav_trajectories is None:
            raise ConfigError(
                f"{cfg.path}: the agent needs [[uav_trajectories]] (planning "
                "r_id from the payload plan on board is not there yet)"
            )
        self.cfg, self.id = cfg, uav_id
        self.run_name = run or sc.bus.run
        self.endpoint = endpoint or sc.bus.world_endpoint
        self.router = router if router is not None else sc.bus.router
        a = sc.agent
        port = sc.autopilot.tcp_base_port + 10 * (uav_id - 1)
        self.mavlink_url = (mavlink_url or a.mavlink_url).format(port=port)
        self.period = 1.0 / a.rate_hz
        self.traj = Sinusoid.from_config(sc.uav_trajectories[uav_id - 1])
        kinds = [p.kind for p in cfg.position_sensors]
        self.source = next(k for k in ("optitrack", "rtk", "gps") if k in kinds)
        e = a.eso
        self.gains = EsoGains(e.g11, e.g21, e.g31, e.g12, e.g22, e.g32, e.a11, e.a12, e.t_u_s)
        self.pid = Pid(a.pid_kp, a.pid_kd, a.pid_ki)
        self.rate = sc.world.physics_rate_hz
        self.inbox: queue.Queue = queue.Queue()
        self.subscriptions: list[str] = []
        self.pos: np.ndarray | None = None  # latest measured position, ENU
        self.vel: np.ndarray | None = None  # measured velocity (GNSS) for the PID baseline
        self.t = 0.0
        self.errors: list[float] = []  # ||r - r_d|| at each tracking tick
        self.stop_reason: str | None = None
        self._stop = False

    def _subscribe(self, session, key: str):
        """Every subscription goes through here, so `subscriptions` is the whole truth."""
        self.subscriptions.append(key)
        return session.declare_subscriber(
            key, lambda s: self.inbox.put((str(s.key_expr), s.payload.to_bytes()))
        )

    # ---- inputs -------------------------------------------------------------------------

    def _drain(self, timeout: float = 0.05) -> None:
        try:
            items = [self.inbox.get(timeout=timeout)]
        except queue.Empty:
            return
        while True:
            try:
                items.append(self.inbox.get_nowait())
            except queue.Empty:
                break
        for key, data in items:
            try:
                if key.endswith("/clock"):
                    self.t = max(self.t, m.Clock.decode(data).time_s)
                elif key.endswith("/optitrack"):
                    self.pos = m.Pose.decode(data).pos_enu_m
                else:
                    fix = m.GnssFix.decode(data)
                    if fix.fix_type >= m.FIX_3D:
                        self.pos, self.vel = fix.pos_enu_m, fix.vel_enu_m_s
            except m.DecodeError:
                continue

    def _wait_sim(self, t_s: float) -> None:
        while self.t < t_s and not self._stop:
            self._drain()
            self._pump()

    # ---- MAVLink ------------------------------------------------------------------------

    def _pump(self):
        while True:
            msg = self.mav.recv_match(blocking=False)
            if msg is None:
                return
            if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == self.id:
                self.hb = msg

    def _command(self, cmd: int, *p: float, timeout: float = 10.0) -> int | None:
        p = list(p) + [0.0] * (7 - len(p))
        self.mav.mav.command_long_send(self.id, 1, cmd, 0, *p)
        limit = time.monotonic() + timeout
        while time.monotonic() < limit:
            ack = self.mav.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
            self._drain(0.0)
            if ack is not None and ack.command == cmd:
                return ack.result
        return None

    def _target(self, mask: int, pos=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0)) -> None:
        p, a = frames.enu_to_ned(pos), frames.enu_to_ned(acc)
        self.mav.mav.set_position_target_local_ned_send(
            int(self.t * 1000), self.id, 1, ml.MAV_FRAME_LOCAL_NED, mask, *p, 0, 0, 0, *a, 0, 0
        )

    def _offboard_and_arm(self, start_enu: np.ndarray) -> None:
        d = self.dialect
        if d.name == "px4":  # PX4 wants setpoints streaming before OFFBOARD
            for _ in range(5):
                self._target(POS_ONLY, pos=self.pos)
        if self._command(ml.MAV_CMD_DO_SET_MODE, *d.do_set_mode_params("offboard")) != 0:
            raise RuntimeError("the autopilot refused the offboard (GUIDED/OFFBOARD) mode")
        limit = time.monotonic() + 60
        while self._command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) != 0:
            if time.monotonic() > limit:
                raise RuntimeError("the autopilot refused to arm for 60 s")
            self._wait_sim(self.t + 0.5)
        alt = start_enu[2] - self.pos[2]
        if d.name == "ardupilot":
            if self._command(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) != 0:
                raise RuntimeError("the autopilot refused the take-off")
        else:  # PX4 in OFFBOARD takes off by following the setpoint up
            pass

    def _fly_to(self, target_enu: np.ndarray, tol: float = 0.1, timeout_s: float = 60.0):
        limit = self.t + timeout_s
        while not self._stop and self.t < limit:
            self._target(POS_ONLY, pos=target_enu)
            self._wait_sim(self.t + self.period)
            if self.pos is not None and np.linalg.norm(self.pos - target_enu) < tol:
                return
        raise RuntimeError(f"did not reach the trajectory's start {target_enu.tolist()}")

    # ---- the flight ---------------------------------------------------------------------

    def run(self, ready=None) -> dict:
        a = self.cfg.scenario.agent
        with open_session(self.endpoint, listen=False, router=self.router) as session:
            subs = [
                self._subscribe(session, world_key(self.run_name, "clock")),
                self._subscribe(session, world_key(self.run_name, self.source, self.id)),
            ]
            self.mav = mavutil.mavlink_connection(
                self.mavlink_url, source_system=self.id, source_component=191
            )
            self.hb = self.mav.wait_heartbeat(timeout=60)
            if self.hb is None:
                raise RuntimeError(f"no HEARTBEAT on {self.mavlink_url}")
            self.dialect = dialect_of_heartbeat(self.hb.autopilot)
            if ready:
                ready(
                    {
                        "uav": self.id,
                        "mavlink": self.mavlink_url,
                        "dialect": self.dialect.name,
                        "subscriptions": self.subscriptions,
                    }
                )
            while self.pos is None and not self._stop:
                self._drain()
            start = self.traj.sample([0.0]).pos_m[0]
            self._offboard_and_arm(start)
            self._fly_to(start)
            self._track(a)
            self._command(ml.MAV_CMD_NAV_LAND)
            limit = time.monotonic() + 120
            while self.hb.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED and not self._stop:
                self._wait_sim(self.t + 0.5)
                if time.monotonic() > limit:
                    break
            for s in subs:
                s.undeclare()
        err = np.array(self.errors) if self.errors else np.zeros(1)
        last = err[len(err) // 2 :]  # the steady second half
        return {
            "uav": self.id,
            "controller": a.controller,
            "ticks": len(self.errors),
            "mean_error_m": float(last.mean()),
            "std_error_m": float(last.std(ddof=1)) if last.size > 1 else 0.0,
            "max_error_m": float(last.max()),
            "stop_reason": self.stop_reason or "landed",
        }

    def _track(self, a) -> None:
        eso = FixedTimeEso(self.gains, self.period)
        t0 = self.t
        u = np.zeros(3)
        k = 0
        while not self._stop and self.t - t0 < a.track_s:
            tk = t0 + k * self.period
            self._wait_sim(tk)
            ref = self.traj.sample([self.t - t0])
            rd, vd, ad = ref.pos_m[0], ref.vel_m_s[0], ref.acc_m_s2[0]
            r = self.pos.copy()
            eso.update(self.t - t0, r, u)
            if a.controller == "eso":
                u = eso_output_feedback(r, eso.velocity, eso.xi, rd, vd, ad, a.k1, a.k2)
            else:
                v = self.vel if self.vel is not None else eso.velocity
                u = self.pid(r, v, rd, vd, ad, self.period)
            if not np.all(np.isfinite(u)):
                raise FloatingPointError("the controller produced a non-finite command")
            self._target(ACC_ONLY, acc=u)
            self.errors.append(float(np.linalg.norm(r - rd)))
            k += 1

    def stop(self, reason: str) -> None:
        self.stop_reason = reason
        self._stop = True
