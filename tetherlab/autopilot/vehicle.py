"""The flight logic of the built-in autopilot: arming, requests, targets, failsafes and the
control cascade around the flight modes (autopilot/modes.py, one class per mode). Pure: it
takes estimates and requests, returns actuator commands and messages.

Failsafes, as ArduPilot's, checked before the mode runs: position estimate lost for
EK_LOSS_S while flying -> land; landed -> disarm; armed on the ground DISARM_DELAY without
taking off -> disarm; in offboard (the mode's own), stale velocity / acceleration / attitude
targets -> brake and hold, then land. Non-finite or out-of-envelope targets are refused (and
said why).
"""

from __future__ import annotations

import math

import numpy as np

from ..mavlink.dialects import Dialect
from ..model.frames import euler_from_quat
from .control import (
    FROM_ACCELERATION,
    FROM_ATTITUDE,
    FROM_POSITION,
    FROM_VELOCITY,
    TOUCHDOWN_S,
    TOUCHDOWN_SINK_M_S,
    TOUCHDOWN_THRUST_OF_WEIGHT,
    ControlRows,
    G,
    PositionLoop,
    cascade,
    vec3,
)
from .estimator import Estimate
from .mission import Leg
from .modes import (
    IN_AIR,
    LANDING,
    MODES,
    ON_GROUND,
    SEV_CRITICAL,
    SEV_INFO,
    TAKEOFF,
    FlightMode,
    Output,
    Setpoint,
    Target,
)

_LAZY = object()  # last_est: the estimate of the last step, built when first asked for
_ROW = object()  # hold_pos: the control row's, where the rows' step left it


class Vehicle:
    """One built-in autopilot's flight logic: its state (armed, mode, home, target, mission),
    the requests a MAVLink command makes, and `update`, the control step.

    Standing setpoints. In the air in LOITER, or in GUIDED / OFFBOARD on a position,
    velocity or acceleration target (or none), a mode's step is the same every frame until a
    request, a failsafe or one of its timers changes it: `update` then leaves the setpoint
    standing in its control row (control.ControlRows), and the rows' compiled step flies it,
    frame after frame, for every UAV at once, without calling `update` again
    (`flew_standing` keeps the state `update` would have). Every request takes the setpoint
    down (`_changed`), and so do an unhealthy position estimate and a target's GUID_TIMEOUT
    (the compiled step checks both as `update` would). LAND's descent stands as well: the
    compiled step makes its velocity setpoint from the estimate at each step and times its
    touchdown, and leaves the touchdown's frame to `update`."""

    def __init__(
        self,
        dialect: Dialect,
        mass_kg: float,
        inertia_kg_m2,
        thrust_max_n: float,
        params,
        control_row: tuple[ControlRows, int] | None = None,
    ):
        self.dialect = dialect
        self.params = params
        self.rows, self.row = control_row or (ControlRows(1), 0)
        r, k = self.rows, self.row
        self.mass = r.mass_kg[k] = float(mass_kg)
        r.inertia[k] = inertia_kg_m2
        self.inertia = r.inertia[k]
        self.thrust_max = r.thrust_max_n[k] = float(thrust_max_n)
        # the estimate requests act on: the last step's (Autopilot sets the source of a
        # standing step's, built only if asked for)
        self._last_est = None
        self.estimate_source = None
        self.armed = False
        self.mode: FlightMode = MODES[dialect.boot_behaviour](self)
        self.custom_mode = dialect.custom_mode(self.behaviour)
        self.landed_state = ON_GROUND
        self.loop = PositionLoop(gains=r.gains[k], integ=r.integ[k])  # views of the row
        self.target: Target | None = None
        self._hold_pos: np.ndarray | None = None
        self._hold_follows = False  # the standing setpoint's hold position follows the estimate
        self.hold_yaw = 0.0
        self.home: np.ndarray | None = None
        self.takeoff_z: float | None = None
        self.texts: list[tuple[int, str]] = []
        self.t = 0.0
        self.armed_t = 0.0
        self.stale_since: float | None = None
        self.est_lost_since: float | None = None
        self.awaiting_estimate = False  # airborne start, before the first good estimate
        self.ground_z = 0.0
        self.legs: list[Leg] = []  # AUTO: what is left of the mission, the current first
        self.leg_arrived_t: float | None = None  # when the current waypoint was reached
        self.reached: list[int] = []  # mission items reached since the telemetry looked
        self.mission_seq: int | None = None  # the item flown now (MISSION_CURRENT)
        self._setpoint = None  # the last (pos, vel, acc, yaw) flown, ENU, for feedback
        self._setpoint_follows = False  # a descent's: the rows' step makes it every step
        self.set_gains()

    @property
    def last_est(self) -> Estimate | None:
        if self._last_est is _LAZY:  # (a Vehicle with no source has none to give)
            self._last_est = self.estimate_source() if self.estimate_source else None
        return self._last_est

    @last_est.setter
    def last_est(self, est: Estimate | None) -> None:
        self._last_est = est

    @property
    def hold_pos(self) -> np.ndarray | None:
        if self._hold_pos is _ROW:  # the last step flown by the rows left it there
            self._hold_pos = self.rows.hold_pos[self.row].copy()
        return self._hold_pos

    @hold_pos.setter
    def hold_pos(self, pos: np.ndarray | None) -> None:
        self._hold_pos = pos

    @property
    def setpoint(self) -> tuple | None:
        """The last (pos, vel, acc, yaw) flown, ENU, for feedback."""
        if self._setpoint is _ROW:  # a descent the rows' step flew: its velocity there
            r, k = self.rows, self.row
            self._setpoint = (None, r.vel_sp[k].copy(), None, float(r.yaw_sp[k]))
        return self._setpoint

    @setpoint.setter
    def setpoint(self, sp: tuple | None) -> None:
        self._setpoint = sp

    # the thrust of the last step and the start of a spell of low thrust (NaN: none), in
    # the control row: LAND's touchdown times them whichever step flies it
    @property
    def last_thrust(self) -> float:
        return float(self.rows.last_thrust_n[self.row])

    @last_thrust.setter
    def last_thrust(self, thrust_n: float) -> None:
        self.rows.last_thrust_n[self.row] = thrust_n

    @property
    def low_thrust_since(self) -> float | None:
        t = float(self.rows.low_since[self.row])
        return None if math.isnan(t) else t

    @low_thrust_since.setter
    def low_thrust_since(self, t_s: float | None) -> None:
        self.rows.low_since[self.row] = math.nan if t_s is None else t_s

    def _changed(self) -> None:
        """A request or a parameter changed what the next step flies: no setpoint stands."""
        self.rows.standing[self.row] = False

    def _stands(self, step: Setpoint) -> bool:
        """Whether this step's setpoint is what the mode flies every step from now on, until
        a request, a failsafe or a timer changes it: in the air, LOITER, or GUIDED / OFFBOARD
        on a position, velocity or acceleration target (the last two until GUID_TIMEOUT) or
        on none while no target went stale; with no yaw rate to integrate and no attitude
        target. Or LAND's descent over its hold position, the rows' step making its velocity
        setpoint at each step and timing its touchdown as Land.run would."""
        if step.att is not None:
            return False
        if self.behaviour == "land":
            return self.landed_state == LANDING and self.hold_pos is not None
        if self.landed_state != IN_AIR:
            return False
        if self.behaviour == "hold":
            return True
        if self.behaviour != "offboard":
            return False
        tgt = self.target
        if tgt is None:
            return self.stale_since is None
        return tgt.att_quat is None and tgt.yaw_rate is None

    def flew_standing(self, t_s: float) -> None:
        """The rows' compiled step flew this vehicle's standing setpoint at t_s: what
        `update` would have kept of that step."""
        self.t = t_s
        self._last_est = _LAZY
        if self._hold_follows:
            self._hold_pos = _ROW
        if self._setpoint_follows:
            self._setpoint = _ROW

    def start_airborne(self, ground_z_m: float) -> None:
        """Boot flying (the paper's simulation starts in the air): armed, in the offboard
        mode, holding where the first good estimate puts it, home on the ground below. Until
        that estimate, hover level on the model's thrust."""
        self._changed()
        self.armed = True
        self.behaviour = "offboard"
        self.custom_mode = self.dialect.custom_mode("offboard")
        self.landed_state = IN_AIR
        self.awaiting_estimate = True
        self.ground_z = ground_z_m

    def _first_estimate(self, est: Estimate) -> None:
        self.awaiting_estimate = False
        self.hold_pos = est.pos_enu_m.copy()
        self.hold_yaw = est.euler[2]
        self.home = np.array([est.pos_enu_m[0], est.pos_enu_m[1], self.ground_z])
        self.target = Target(self.t, pos=self.hold_pos.copy())
        self.loop.reset()
        self.say(SEV_INFO, "Airborne start: holding")

    def say(self, severity: int, text: str) -> None:
        self.texts.append((severity, text[:50]))

    def set_gains(self) -> None:
        """The control laws' gains and limits from the parameter table (again after every
        PARAM_SET)."""
        self._changed()
        p = self.params
        self.loop.gains[:] = [
            p["PSC_POSXY_P"],
            p["PSC_VELXY_P"],
            p["PSC_VELXY_I"],
            p["PSC_POSZ_P"],
            p["PSC_VELZ_P"],
            p["PSC_VELZ_I"],
            p["WPNAV_SPEED"] / 100,
            p["WPNAV_SPEED_UP"] / 100,
            p["WPNAV_SPEED_DN"] / 100,
            p["WPNAV_ACCEL"] / 100,
        ]
        r, k = self.rows, self.row
        r.k3[k] = (p["ATC_RAT_RLL_K3"], p["ATC_RAT_PIT_K3"], p["ATC_RAT_YAW_K3"])
        r.k4[k] = (p["ATC_ANG_RLL_K4"], p["ATC_ANG_PIT_K4"], p["ATC_ANG_YAW_K4"])
        self.k3, self.k4 = r.k3[k], r.k4[k]
        self.max_tilt_rad = r.max_tilt_rad[k] = math.radians(p["ANGLE_MAX"] / 100)
        r.ek_loss_s[k] = p["EK_LOSS_S"]

    @property
    def flying(self) -> bool:
        return self.armed and self.landed_state != ON_GROUND

    @property
    def mode_name(self) -> str:
        return self.dialect.mode_name(self.custom_mode)

    @property
    def behaviour(self) -> str:
        return self.mode.behaviour

    @behaviour.setter
    def behaviour(self, behaviour: str) -> None:
        """The mode switched without a request's side effects (GUIDED after its take-off)."""
        self._changed()
        self.mode = MODES[behaviour](self)

    # ---- requests (each returns None if accepted, else the reason) ----------------------

    def enter(self, behaviour: str, custom_mode: int | None = None) -> None:
        """Switch to a mode on a request: hold where it is, forget the target, and what the
        mode does on entry (RTL starts its climb, LAND its descent)."""
        self.behaviour = behaviour
        self.custom_mode = (
            self.dialect.custom_mode(behaviour) if custom_mode is None else custom_mode
        )
        est = self.last_est
        if est is not None:
            self.hold_pos = est.pos_enu_m.copy()
            self.hold_yaw = est.euler[2]
        self.target = None
        self.stale_since = None
        self.mode.enter(est)

    def set_mode(self, custom_mode: int) -> str | None:
        self._changed()
        behaviour = self.dialect.behaviour(custom_mode)
        if behaviour is None:
            return f"mode {self.dialect.mode_name(custom_mode)} not supported"
        if behaviour == "takeoff":
            return self.takeoff(None)
        if behaviour == "auto" and not self.legs:
            return "Mode AUTO: no mission (upload one first)"
        if behaviour == "rtl" and self.home is None:
            return "Mode RTL: no home yet"
        self.enter(behaviour, custom_mode)
        self.say(SEV_INFO, f"Mode {self.mode_name}")
        return None

    def load_mission(self, legs: list[Leg]) -> None:
        """The legs AUTO flies from now (a new mission, or a new current item)."""
        self._changed()
        self.legs = list(legs)
        self.leg_arrived_t = None
        self.mission_seq = legs[0].seq if legs else None
        if not legs and self.behaviour == "auto":
            self.enter("hold")

    def reposition(self, pos_enu: np.ndarray) -> str | None:
        """DO_REPOSITION: go to and hold a position (ArduPilot: in GUIDED; PX4: AUTO.LOITER)."""
        self._changed()
        if not self.flying:
            return "Reposition: not flying"
        if self.dialect.reposition_in_offboard:
            if self.behaviour != "offboard":
                self.enter("offboard")
            return self.set_target(Target(self.t, pos=np.asarray(pos_enu, float)))
        reason = self.set_target(Target(self.t, pos=np.asarray(pos_enu, float)))
        if reason is None:
            self.enter("hold")
            self.hold_pos = np.asarray(pos_enu, float).copy()
        return reason

    def arm(self, est: Estimate, force: bool = False) -> str | None:
        self._changed()
        if self.armed:
            return None
        if not force and self.params["ARMING_CHECK"]:
            if not est.attitude_ok:
                return "PreArm: attitude estimate not settled"
            if not est.healthy:
                return "PreArm: need position estimate"
            if self.behaviour == "land":
                return "PreArm: mode LAND does not arm"
        self.armed = True
        self.armed_t = self.t
        if self.home is None or not self._in_air_guess(est):
            self.home = est.pos_enu_m.copy()  # ArduPilot sets home again at each arming
        self.landed_state = ON_GROUND if not self._in_air_guess(est) else IN_AIR
        self.hold_pos = est.pos_enu_m.copy()
        self.hold_yaw = est.euler[2]
        self.loop.reset()
        self.say(SEV_INFO, "Arming motors")
        return None

    def _in_air_guess(self, est: Estimate) -> bool:
        return self.home is not None and est.pos_enu_m[2] - self.home[2] > 0.5

    def disarm(self, force: bool = False) -> str | None:
        self._changed()
        if self.flying and not force:
            return "Disarm: still flying (land first or force)"
        self.armed = False
        self.landed_state = ON_GROUND
        self.takeoff_z = None
        self.say(SEV_INFO, "Disarming motors")
        return None

    def takeoff(self, alt_rel_m: float | None) -> str | None:
        """Climb alt_rel_m above home (None: the dialect's default altitude)."""
        self._changed()
        if not self.armed:
            return "Takeoff: not armed"
        # ArduCopter takes off in GUIDED, on the command
        guided = self.dialect.takeoff_by_command
        if guided and self.behaviour not in ("offboard", "takeoff"):
            return "Takeoff: need GUIDED"
        if self.landed_state not in (ON_GROUND, TAKEOFF):
            return "Takeoff: already flying"
        p = self.params
        if alt_rel_m is None or not np.isfinite(alt_rel_m) or alt_rel_m <= 0:
            name, per_m = self.dialect.takeoff_alt_param
            alt_rel_m = p[name] / per_m
            alt_rel_m = max(alt_rel_m, 0.5)
        if alt_rel_m > p["FENCE_ALT_MAX"]:
            return f"Takeoff: {alt_rel_m:.1f} m above FENCE_ALT_MAX"
        est = self.last_est
        base = self.home[2] if self.home is not None else est.pos_enu_m[2]
        cm = self.custom_mode if guided else None  # (GUIDED it stays)
        self.enter("takeoff", cm)
        self.takeoff_z = base + alt_rel_m
        self.landed_state = TAKEOFF
        self.loop.reset()
        self.say(SEV_INFO, f"Takeoff to {alt_rel_m:.2f} m")
        return None

    def land(self) -> str | None:
        self._changed()
        if not self.armed:
            return "Land: not armed"
        self.enter("land")
        self.say(SEV_INFO, "Landing")
        return None

    def set_target(self, tgt: Target) -> str | None:
        """A SET_POSITION_TARGET / SET_ATTITUDE_TARGET setpoint (already in ENU)."""
        self._changed()
        for name in ("pos", "vel", "acc", "att_quat"):
            v = getattr(tgt, name)
            if v is not None and not np.all(np.isfinite(v)):
                return f"Target rejected: non-finite {name}"
        for name in ("yaw", "yaw_rate", "thrust"):
            v = getattr(tgt, name)
            if v is not None and not np.isfinite(v):
                return f"Target rejected: non-finite {name}"
        p = self.params
        home = self.home if self.home is not None else np.zeros(3)
        if tgt.pos is not None:
            if np.hypot(*(tgt.pos[:2] - home[:2])) > p["FENCE_RADIUS"]:
                return "Target rejected: beyond FENCE_RADIUS"
            if tgt.pos[2] - home[2] > p["FENCE_ALT_MAX"]:
                return "Target rejected: above FENCE_ALT_MAX"
        if tgt.vel is not None and np.linalg.norm(tgt.vel) > 20.0:
            return "Target rejected: speed over 20 m/s"
        if tgt.acc is not None and np.linalg.norm(tgt.acc) > 20.0:
            return "Target rejected: acceleration over 20 m/s2"
        if tgt.thrust is not None and not 0.0 <= tgt.thrust <= 1.0:
            return "Target rejected: thrust outside 0..1"
        if tgt.att_quat is not None:
            nq = np.linalg.norm(tgt.att_quat)
            if abs(nq - 1.0) > 1e-3:
                return "Target rejected: attitude quaternion not unit"
        # Kept in any mode (PX4 clients stream setpoints before switching to OFFBOARD); flown
        # only in offboard.
        self.target = tgt
        self.stale_since = None
        return None

    # ---- the control step ---------------------------------------------------------------

    def update(self, est: Estimate, dt: float) -> Output:
        """One control step: the failsafes' checks, the ground's, then the mode's setpoint
        through the cascade."""
        self.t = est.t_s
        self.last_est = est
        p = self.params
        if not self.armed:
            if self.home is None and est.healthy and est.attitude_ok:
                self.home = est.pos_enu_m.copy()  # as ArduPilot: once it knows where it is
            return Output(False)
        if self.awaiting_estimate:
            if not (est.healthy and est.attitude_ok):
                att = Target(self.t, thrust=None)
                return self._cascade(est, None, None, None, np.zeros(3), att, est.euler[2], dt)
            self._first_estimate(est)
        # failsafe: position estimate lost while flying
        if not est.healthy and self.flying:
            if self.est_lost_since is None:
                self.est_lost_since = self.t
            if self.behaviour != "land":
                self.enter("land")
                self.say(SEV_CRITICAL, "EKF failsafe: position lost, landing")
        else:
            self.est_lost_since = None
        if self.landed_state == ON_GROUND:
            offboard_go = (
                self.dialect.offboard_takes_off
                and self.behaviour == "offboard"
                and self.target is not None
                and self.target.pos is not None
                and self.target.pos[2] > est.pos_enu_m[2] + 0.3
            )
            auto_go = self.behaviour == "auto" and bool(self.legs) and self.legs[0].kind != "land"
            if offboard_go or auto_go:
                self.landed_state = TAKEOFF
            else:
                if p["DISARM_DELAY"] > 0 and self.t - self.armed_t > p["DISARM_DELAY"]:
                    self.disarm()
                    self.say(SEV_INFO, "Auto disarm: not flying")
                    return Output(False)
                return Output(True, 0.0, np.zeros(3))
        pos = est.pos_enu_m
        sp = Setpoint(pos=self.hold_pos if self.hold_pos is not None else pos, yaw=self.hold_yaw)
        mode = self.mode
        step = mode.run(est, dt, sp)
        if isinstance(step, Output):
            return step
        self.setpoint = (step.pos, step.vel, step.acc, step.yaw)
        # a step that switched the mode (a take-off done) is not what the new mode flies
        self._leave_standing(step if self.mode is mode else None)
        return self._cascade(
            est, step.pos, step.vel, step.acc, step.vel_ff, step.att, step.yaw, dt, step.acc_ff
        )

    def _leave_standing(self, step: Setpoint | None) -> None:
        """This step's setpoint into the control row, standing if it `_stands` (the start
        level as _cascade picks it: an acceleration before a velocity before a position)."""
        r, k = self.rows, self.row
        r.standing[k] = stands = step is not None and self._stands(step)
        self._hold_follows = self._setpoint_follows = False
        if not stands:
            return
        descends = r.descends[k] = self._setpoint_follows = self.behaviour == "land"
        if descends:  # Land.run's descent_velocity, its numbers as it takes them
            p = self.params
            r.descend_over[k] = self.hold_pos[:2]
            r.descent_kp[k] = p["PSC_POSXY_P"]
            r.descent_vz[k] = -p["LAND_SPEED"] / 100
        tgt = self.target
        # Offboard's timeout of a target without a position (modes.py), and its hold
        # position, which such a target moves to the estimate at every step
        timing = tgt is not None and tgt.times_out
        r.since_s[k] = tgt.t_s if timing else 0.0
        r.limit_s[k] = float(self.params["GUID_TIMEOUT"]) if timing else math.inf
        self._hold_follows = r.hold_follows[k] = (
            tgt is not None and tgt.pos is None and (tgt.vel is not None or tgt.acc is not None)
        )
        if step.acc is not None:
            r.start[k] = FROM_ACCELERATION
        elif step.vel is not None:
            r.start[k] = FROM_VELOCITY
        else:
            r.start[k] = FROM_POSITION
        r.pos_sp[k], r.vel_sp[k], r.acc_sp[k] = vec3(step.pos), vec3(step.vel), vec3(step.acc)
        r.vel_ff[k], r.acc_ff[k] = vec3(step.vel_ff), vec3(step.acc_ff)
        r.yaw_sp[k] = float(step.yaw)

    # ---- what the modes share ---------------------------------------------------------

    def descent_velocity(self, pos) -> np.ndarray:
        """The landing's velocity setpoint: over hold_pos, down at LAND_SPEED."""
        p = self.params
        xy = self.hold_pos if self.hold_pos is not None else pos
        kp = p["PSC_POSXY_P"]
        if self.landed_state != ON_GROUND:
            self.landed_state = LANDING
        return np.array([kp * (xy[0] - pos[0]), kp * (xy[1] - pos[1]), -p["LAND_SPEED"] / 100])

    def touch_down(self) -> Output:
        self.landed_state = ON_GROUND
        self.say(SEV_INFO, "Land complete")
        self.disarm(force=True)
        return Output(False)

    def next_leg(self) -> None:
        leg = self.legs.pop(0)
        self.reached.append(leg.seq)
        self.leg_arrived_t = None
        self.mission_seq = self.legs[0].seq if self.legs else leg.seq
        if not self.legs:
            self.say(SEV_INFO, "Mission complete")

    def _cascade(self, est, pos_sp, vel_sp, acc_sp, vel_ff, att, yaw_sp, dt, acc_ff=None):
        """Position -> velocity -> acceleration (or an attitude target) -> thrust and
        attitude (eq. 27) -> torques (eq. 38): control.cascade from the highest setpoint
        given (an acceleration before a velocity before a position)."""
        attitude = vec3(None)
        if att is not None:
            roll_d, pitch_d = 0.0, 0.0
            if att.att_quat is not None:
                roll_d, pitch_d, yaw_sp = euler_from_quat(att.att_quat)
            thrust = self._attitude_thrust(att.thrust, est.vel_enu_m_s, roll_d, pitch_d, dt)
            start, attitude = FROM_ATTITUDE, np.array([thrust, roll_d, pitch_d], dtype=float)
        elif acc_sp is not None:
            start = FROM_ACCELERATION
        elif vel_sp is not None:
            start = FROM_VELOCITY
        else:
            start = FROM_POSITION
        torque = np.empty(3)
        thrust = cascade(
            start,
            est.pos_enu_m,
            est.vel_enu_m_s,
            est.quat,
            est.rates_flu_rad_s,
            vec3(pos_sp),
            vec3(vel_sp),
            vec3(acc_sp),
            vec3(vel_ff),
            vec3(acc_ff),
            float(yaw_sp),
            attitude,
            self.loop.gains,
            self.loop.integ,
            self.max_tilt_rad,
            self.mass,
            self.thrust_max,
            self.inertia,
            self.k3,
            self.k4,
            float(dt),
            torque,
        )
        self.last_thrust = thrust
        return Output(True, thrust, torque)

    def _attitude_thrust(
        self, thr: float | None, vel, roll: float, pitch: float, dt: float
    ) -> float:
        """Thrust under an attitude target. PX4: thr is the normalised thrust. ArduPilot
        (GUID_OPTIONS bit 3 clear): thr is a climb-rate demand, 0.5 holds altitude."""
        if not self.dialect.thrust_is_climb_rate:
            return (thr if thr is not None else self.mass * G / self.thrust_max) * self.thrust_max
        p = self.params
        demand = 0.5 if thr is None else thr
        vz = (
            (demand - 0.5)
            * 2.0
            * (p["WPNAV_SPEED_UP"] if demand >= 0.5 else p["WPNAV_SPEED_DN"])
            / 100
        )
        vel_sp = np.array([vel[0], vel[1], vz])
        az = self.loop.acceleration_setpoint(vel, vel_sp, np.zeros(3), dt)[2]
        return self.mass * max(az + G, 0.0) / max(np.cos(roll) * np.cos(pitch), 0.3)

    def touched_down(self, vel) -> bool:
        """Descending was asked for but the UAV no longer sinks and needs little thrust."""
        sinking = vel[2] < -TOUCHDOWN_SINK_M_S
        low = self.last_thrust < TOUCHDOWN_THRUST_OF_WEIGHT * self.mass * G
        if not sinking and low:
            if self.low_thrust_since is None:
                self.low_thrust_since = self.t
            return self.t - self.low_thrust_since > TOUCHDOWN_S
        self.low_thrust_since = None
        return False
