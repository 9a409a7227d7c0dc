"""Flight control laws, pure functions (no I/O). World ENU, body FLU, Euler Z-Y-X.

- thrust_and_attitude: the paper's eq. 27, from a commanded acceleration to thrust and
  desired roll and pitch.
- attitude_torques: the paper's eq. 38 with its typos fixed: u_2i uses the roll
  acceleration φ̈_d (the paper writes θ̈_d), and we return body torques (the paper's l u_2i,
  l u_3i, u_4i) rather than rotor force differences. Euler rates are taken as body rates (the
  small-angle form under which eq. 26 holds).
- velocity_setpoint, acceleration_setpoint: position -> velocity (P) -> acceleration (PI)
  with feed-forwards and limits; PositionLoop holds their gains and integrator.
- cascade: all of it for one control step, in one compiled call.

They run every control frame of every hosted UAV (three to sixteen in the world's thread):
compiled, so that a frame's control is one call instead of a few hundred Python operations
on 3-vectors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ..model.frames_kernels import euler_zyx
from ..model.tension import GRAVITY_M_S2
from .estimator import ATTITUDE_OK_IMU_SAMPLES, EstimatorRows

G = GRAVITY_M_S2

# what `cascade` starts from (the setpoints before it are ignored)
FROM_POSITION, FROM_VELOCITY, FROM_ACCELERATION, FROM_ATTITUDE = 0, 1, 2, 3

# PositionLoop.gains, in this order
KP_XY, KV_XY, KI_XY, KP_Z, KV_Z, KI_Z, V_XY_MAX, V_UP_MAX, V_DN_MAX, A_XY_MAX = range(10)
INTEGRATOR_LIMIT_M_S2 = 4.0  # anti-windup of the velocity loop's integrator, per axis
# LAND's touchdown: TOUCHDOWN_S at a thrust under TOUCHDOWN_THRUST_OF_WEIGHT of the weight,
# not sinking faster than TOUCHDOWN_SINK_M_S (Land.run and the rows' step alike)
TOUCHDOWN_S = 1.0
TOUCHDOWN_THRUST_OF_WEIGHT = 0.6
TOUCHDOWN_SINK_M_S = 0.1


@njit(cache=True)
def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@njit(cache=True)
def _limit_tilt(ax, ay, az, max_tilt_rad):
    up = max(az + G, 0.1 * G)
    h = math.hypot(ax, ay)
    hmax = up * math.tan(max_tilt_rad)
    if h > hmax:
        ax, ay = ax * hmax / h, ay * hmax / h
    return ax, ay, up - G


@njit(cache=True)
def limit_tilt(acc_enu, max_tilt_rad: float) -> np.ndarray:
    """Scale the horizontal part of a commanded acceleration so the thrust vector
    a - g stays within max_tilt of the vertical (vertical part kept, and kept above -g)."""
    ax, ay, az = _limit_tilt(acc_enu[0], acc_enu[1], acc_enu[2], max_tilt_rad)
    return np.array([ax, ay, az])


@njit(cache=True)
def _thrust_and_attitude(ax, ay, az, yaw_rad, mass_kg):
    ux, uy, uz = mass_kg * ax, mass_kg * ay, mass_kg * (az + G)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    pitch = math.atan2(ux * c + uy * s, uz)
    roll = math.atan2((ux * s - uy * c) * math.cos(pitch), uz)
    thrust = uz / (math.cos(roll) * math.cos(pitch))
    return thrust, roll, pitch


@njit(cache=True)
def thrust_and_attitude(acc_enu, yaw_rad: float, mass_kg: float):
    """Eq. 27: (f_d in N, roll_d, pitch_d in rad) making f R e3 = m (a - g)."""
    return _thrust_and_attitude(acc_enu[0], acc_enu[1], acc_enu[2], yaw_rad, mass_kg)


@njit(cache=True)
def _attitude_torques_into(out, euler, euler_d, rates, inertia, k3, k4):
    # the desired Euler accelerations and rates are zero: the paper's step and hold targets
    e0, e1 = euler[0] - euler_d[0], euler[1] - euler_d[1]
    e2 = wrap_pi(euler[2] - euler_d[2])
    p, q, r = rates[0], rates[1], rates[2]
    ix, iy, iz = inertia[0], inertia[1], inertia[2]
    out[0] = -q * r * (iy - iz) + ix * (-k3[0] * p - k4[0] * e0)
    out[1] = -p * r * (iz - ix) + iy * (-k3[1] * q - k4[1] * e1)
    out[2] = -p * q * (ix - iy) + iz * (-k3[2] * r - k4[2] * e2)


@njit(cache=True)
def attitude_torques(euler, euler_d, rates, inertia, k3, k4) -> np.ndarray:
    """Eq. 38 (corrected, see module doc): body torques in N m, with no feed-forward of
    the desired Euler accelerations and rates (the paper's step and hold targets)."""
    out = np.empty(3)
    _attitude_torques_into(out, euler, euler_d, rates, inertia, k3, k4)
    return out


@njit(cache=True)
def _velocity_setpoint(gains, pos, pos_sp, vel_ff):
    vx = vel_ff[0] + gains[KP_XY] * (pos_sp[0] - pos[0])
    vy = vel_ff[1] + gains[KP_XY] * (pos_sp[1] - pos[1])
    vz = vel_ff[2] + gains[KP_Z] * (pos_sp[2] - pos[2])
    h = math.hypot(vx, vy)
    vmax = gains[V_XY_MAX]
    if h > vmax:
        vx, vy = vx * vmax / h, vy * vmax / h
    vz = min(max(vz, -gains[V_DN_MAX]), gains[V_UP_MAX])
    return vx, vy, vz


@njit(cache=True)
def velocity_setpoint(gains, pos, pos_sp, vel_ff) -> np.ndarray:
    """P on position with the velocity feed-forward, within the speed limits."""
    vx, vy, vz = _velocity_setpoint(gains, pos, pos_sp, vel_ff)
    return np.array([vx, vy, vz])


@njit(cache=True)
def _acceleration_setpoint(gains, integ, vel, vx, vy, vz, acc_ff, dt):
    a = np.empty(3)
    sp = (vx, vy, vz)
    for i in range(3):
        ki = gains[KI_Z] if i == 2 else gains[KI_XY]
        kv = gains[KV_Z] if i == 2 else gains[KV_XY]
        err = sp[i] - vel[i]
        integ[i] = min(max(integ[i] + ki * err * dt, -INTEGRATOR_LIMIT_M_S2), INTEGRATOR_LIMIT_M_S2)
        a[i] = acc_ff[i] + kv * err + integ[i]
    h = math.hypot(a[0], a[1])
    amax = gains[A_XY_MAX]
    if h > amax:
        a[0], a[1] = a[0] * amax / h, a[1] * amax / h
    return a[0], a[1], a[2]


@njit(cache=True)
def acceleration_setpoint(gains, integ, vel, vel_sp, acc_ff, dt: float) -> np.ndarray:
    """PI on velocity with the acceleration feed-forward (integ updated in place), within
    the horizontal acceleration limit."""
    ax, ay, az = _acceleration_setpoint(
        gains, integ, vel, vel_sp[0], vel_sp[1], vel_sp[2], acc_ff, dt
    )
    return np.array([ax, ay, az])


@njit(cache=True)
def cascade(
    start,
    pos,
    vel,
    quat,
    rates,
    pos_sp,
    vel_sp,
    acc_sp,
    vel_ff,
    acc_ff,
    yaw_sp,
    attitude,
    gains,
    integ,
    max_tilt_rad,
    mass_kg,
    thrust_max_n,
    inertia,
    k3,
    k4,
    dt,
    torque_out,
):
    """One control step: position -> velocity -> acceleration -> thrust and attitude (eq.
    27) -> torques (eq. 38), from the level `start` says (FROM_*: the setpoints above it are
    not read; FROM_ATTITUDE takes (thrust N, roll, pitch) from `attitude`). The estimate is
    pos, vel (ENU), quat (FLU -> ENU) and rates (FLU). Returns the thrust (N, within
    [0, thrust_max_n]); the torques go to torque_out."""
    if start == FROM_ATTITUDE:
        thrust, roll_d, pitch_d = attitude[0], attitude[1], attitude[2]
    else:
        if start == FROM_ACCELERATION:
            ax, ay, az = acc_sp[0], acc_sp[1], acc_sp[2]
        else:
            if start == FROM_POSITION:
                vx, vy, vz = _velocity_setpoint(gains, pos, pos_sp, vel_ff)
            else:
                vx, vy, vz = vel_sp[0], vel_sp[1], vel_sp[2]
            ax, ay, az = _acceleration_setpoint(gains, integ, vel, vx, vy, vz, acc_ff, dt)
        ax, ay, az = _limit_tilt(ax, ay, az, max_tilt_rad)
        thrust, roll_d, pitch_d = _thrust_and_attitude(ax, ay, az, yaw_sp, mass_kg)
    thrust = min(max(thrust, 0.0), thrust_max_n)
    euler = euler_zyx(quat[0], quat[1], quat[2], quat[3])
    _attitude_torques_into(torque_out, euler, (roll_d, pitch_d, yaw_sp), rates, inertia, k3, k4)
    return thrust


@dataclass
class PositionLoop:
    """P on position, PI on velocity, feed-forward of velocity and acceleration: the gains
    and limits (from the parameter table, Vehicle.set_gains; the index names above) and the
    velocity integrator the compiled laws read and update."""

    gains: np.ndarray = field(
        default_factory=lambda: np.array([1.2, 2.5, 0.8, 1.5, 4.0, 2.0, 5.0, 1.5, 1.0, 5.0])
    )
    integ: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def reset(self) -> None:
        self.integ[:] = 0.0

    def acceleration_setpoint(self, vel, vel_sp, acc_ff, dt: float) -> np.ndarray:
        return acceleration_setpoint(
            self.gains, self.integ, vec3(vel), vec3(vel_sp), vec3(acc_ff), float(dt)
        )


# a setpoint the cascade does not read (writeable all the same: a read-only array would be
# another type for numba, and another compilation)
_UNUSED3 = np.zeros(3)


def vec3(v) -> np.ndarray:
    """A 3-vector as the compiled laws take it: contiguous float64 (one type, so one
    compilation); None (a setpoint not given, which the cascade does not read) as zeros."""
    return _UNUSED3 if v is None else np.ascontiguousarray(v, dtype=np.float64)


class ControlRows:
    """The control state of several built-in autopilots, a row each (the world's hosted
    ones; a lone autopilot's is one row): each Vehicle's gains, limits and integrator are
    views of its row, and so is its standing setpoint, the one its mode keeps flying until
    something happens (docs/autopilot.md, "Standing setpoints"). `step_rows` runs the
    control step of every row whose setpoint stands in one compiled call, and takes a
    snapshot of every row's estimate, the one that step (or the Python one) flew on."""

    def __init__(self, n: int):
        self.gains = np.tile(PositionLoop().gains, (n, 1))
        self.integ = np.zeros((n, 3))
        self.max_tilt_rad = np.zeros(n)
        self.mass_kg = np.ones(n)
        self.thrust_max_n = np.ones(n)
        self.inertia = np.ones((n, 3))
        self.k3 = np.zeros((n, 3))
        self.k4 = np.zeros((n, 3))
        self.ek_loss_s = np.zeros(n)  # EK_LOSS_S: a standing setpoint needs a fresh fix
        # the standing setpoint (FROM_* start level, ENU setpoints, yaw); standing False: the
        # Python control step decides this row's next frame
        self.standing = np.zeros(n, dtype=np.bool_)
        self.start = np.zeros(n, dtype=np.int64)
        self.pos_sp = np.zeros((n, 3))
        self.vel_sp = np.zeros((n, 3))
        self.acc_sp = np.zeros((n, 3))
        self.vel_ff = np.zeros((n, 3))
        self.acc_ff = np.zeros((n, 3))
        self.yaw_sp = np.zeros(n)
        # it stands while t - since_s <= limit_s (an offboard velocity or acceleration
        # target's GUID_TIMEOUT; inf: for good)
        self.since_s = np.zeros(n)
        self.limit_s = np.full(n, np.inf)
        # the hold position follows the estimate (as offboard's velocity and acceleration
        # targets have it): each step flown writes its estimated position here
        self.hold_follows = np.zeros(n, dtype=np.bool_)
        self.hold_pos = np.zeros((n, 3))
        # LAND's descent (modes.Land): its velocity setpoint is made at each step from the
        # estimate, over the hold position (x, y), P gain PSC_POSXY_P, down at LAND_SPEED;
        # and its touchdown (low thrust, not sinking, for over TOUCHDOWN_S, timed from
        # low_since; NaN: not low) ends the standing (the Python step touches down)
        self.descends = np.zeros(n, dtype=np.bool_)
        self.descend_over = np.zeros((n, 2))
        self.descent_kp = np.zeros(n)
        self.descent_vz = np.zeros(n)
        self.low_since = np.full(n, np.nan)
        self.last_thrust_n = np.zeros(n)  # the last step's thrust (Python's or the rows')
        # what step_rows did: the frame it stepped, whether the standing setpoint was flown
        # (then thrust and torque are the command), the estimate it took
        self.stepped_frame = np.full(n, -1, dtype=np.int64)
        self.flown = np.zeros(n, dtype=np.bool_)
        self.wrench = np.zeros((n, 4))  # [thrust N, body torques N m]: the command
        self.thrust_n, self.torque_nm = self.wrench[:, 0], self.wrench[:, 1:]
        self.est_pv = np.zeros((n, 6))  # [p, v] ENU
        self.est_quat = np.zeros((n, 4))
        self.est_rates = np.zeros((n, 3))
        self.est_healthy = np.zeros(n, dtype=np.bool_)
        self.est_attitude_ok = np.zeros(n, dtype=np.bool_)
        self.est_fix_type = np.zeros(n, dtype=np.int64)
        self._est = None  # the estimator rows step_rows's arguments were gathered for

    def step_rows(self, rows: np.ndarray, frame: int, t_s: float, dt: float, est) -> None:
        """The control step of frame `frame` at t_s for `rows`, on the estimator rows `est`
        (estimator.EstimatorRows)."""
        if est is not self._est:  # the arrays, gathered once (their look-up cost a µs)
            self._est = est
            self._est_args = (est.x, est.q, est.rates, est.t_pos, est.imu_count, est.fix_type)
            self._own_args = (
                self.ek_loss_s, self.standing, self.start, self.pos_sp, self.vel_sp,
                self.acc_sp, self.vel_ff, self.acc_ff, self.yaw_sp, self.since_s,
                self.limit_s, self.hold_follows, self.hold_pos,
                self.descends, self.descend_over, self.descent_kp, self.descent_vz,
                self.low_since, self.last_thrust_n,
                self.gains, self.integ, self.max_tilt_rad, self.mass_kg, self.thrust_max_n,
                self.inertia, self.k3, self.k4,
                self.stepped_frame, self.flown, self.wrench,
                self.est_pv, self.est_quat, self.est_rates, self.est_healthy,
                self.est_attitude_ok, self.est_fix_type,
            )  # fmt: skip
        _step_rows(rows, frame, t_s, dt, *self._est_args, *self._own_args)


@njit(cache=True)
def _step_rows(
    rows, frame, t_s, dt,
    x, q, rates, t_pos, imu_count, fix_type,
    ek_loss_s, standing, start, pos_sp, vel_sp, acc_sp, vel_ff, acc_ff, yaw_sp, since_s,
    limit_s, hold_follows, hold_pos,
    descends, descend_over, descent_kp, descent_vz, low_since, last_thrust_n,
    gains, integ, max_tilt_rad, mass_kg, thrust_max_n, inertia, k3, k4,
    stepped_frame, flown, wrench,
    est_pv, est_quat, est_rates, est_healthy, est_attitude_ok, est_fix_type,
):  # fmt: skip
    """ControlRows.step_rows: for each row, the estimate's snapshot (what
    Estimator.estimate gives at t_s), then, if its setpoint stands, has not timed out and
    the position estimate is healthy, the cascade on it (the same law, on the same numbers,
    as the Python step's call). A descent's row first does what LAND's Python step does
    before its cascade (Land.run, Vehicle.touched_down and descent_velocity), in its
    order and arithmetic; at its touchdown it does not fly, and the Python step touches
    down."""
    attitude = np.zeros(3)  # a standing setpoint never starts from an attitude
    for k in range(rows.shape[0]):
        i = rows[k]
        for c in range(6):
            est_pv[i, c] = x[i, c]
        for c in range(4):
            est_quat[i, c] = q[i, c]
        for c in range(3):
            est_rates[i, c] = rates[i, c]
        # no fix yet: t_pos is NaN, and a comparison with NaN is False
        healthy = t_s - t_pos[i] <= ek_loss_s[i]
        est_healthy[i] = healthy
        est_attitude_ok[i] = imu_count[i] > ATTITUDE_OK_IMU_SAMPLES
        est_fix_type[i] = fix_type[i]
        stepped_frame[i] = frame
        flown[i] = standing[i] and healthy and not t_s - since_s[i] > limit_s[i]
        if flown[i] and descends[i]:
            sinking = est_pv[i, 5] < -TOUCHDOWN_SINK_M_S
            low = last_thrust_n[i] < TOUCHDOWN_THRUST_OF_WEIGHT * mass_kg[i] * G
            if not sinking and low:
                if math.isnan(low_since[i]):
                    low_since[i] = t_s
                if t_s - low_since[i] > TOUCHDOWN_S:
                    flown[i] = False  # touched down: the Python step's
            else:
                low_since[i] = math.nan
            if flown[i]:
                vel_sp[i, 0] = descent_kp[i] * (descend_over[i, 0] - est_pv[i, 0])
                vel_sp[i, 1] = descent_kp[i] * (descend_over[i, 1] - est_pv[i, 1])
                vel_sp[i, 2] = descent_vz[i]
        if flown[i]:
            if hold_follows[i]:
                for c in range(3):
                    hold_pos[i, c] = x[i, c]
            wrench[i, 0] = cascade(
                start[i], est_pv[i, :3], est_pv[i, 3:], est_quat[i], est_rates[i], pos_sp[i],
                vel_sp[i], acc_sp[i], vel_ff[i], acc_ff[i], yaw_sp[i], attitude, gains[i],
                integ[i], max_tilt_rad[i], mass_kg[i], thrust_max_n[i], inertia[i], k3[i],
                k4[i], dt, wrench[i, 1:],
            )  # fmt: skip
            last_thrust_n[i] = wrench[i, 0]


def compile_kernels() -> None:
    """Compile (or load from numba's cache) what a control step calls: the cascade (every
    start level is one compilation) and the velocity loop an attitude target's climb rate
    uses. The laws' other entry points compile when first called (about 0.6 s more)."""
    z, q = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    loop = PositionLoop()
    cascade(
        FROM_POSITION, z, z, q, z, z, z, z, z, z, 0.0, z, loop.gains, loop.integ, 0.5, 1.0,
        20.0, np.ones(3), z, z, 0.01, np.zeros(3),
    )  # fmt: skip
    loop.acceleration_setpoint(z, z, z, 0.01)
    ControlRows(1).step_rows(np.zeros(1, dtype=np.int64), 0, 0.0, 0.01, EstimatorRows(1))
