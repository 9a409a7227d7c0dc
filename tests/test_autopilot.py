"""The autopilot's pure parts: eq. 27, eq. 38, dialect tables, vehicle logic, parameters."""

import numpy as np
import pytest

from tetherlab.autopilot.control import attitude_torques, limit_tilt, thrust_and_attitude
from tetherlab.autopilot.estimator import Estimate
from tetherlab.autopilot.modes import IN_AIR, LANDING, MODES, ON_GROUND, Target
from tetherlab.autopilot.params import Params
from tetherlab.autopilot.vehicle import Vehicle
from tetherlab.mavlink.dialects import ARDUPILOT, BEHAVIOURS, PX4, px4_custom_mode
from tetherlab.model import frames

G = 9.81


@pytest.mark.parametrize(
    "acc, yaw", [([1.0, -0.5, 0.3], 0.4), ([-2.0, 1.0, -1.0], -2.0), ([0.0, 0.0, 0.0], 1.0)]
)
def test_eq27_gives_the_commanded_thrust_vector(acc, yaw):
    f, roll, pitch = thrust_and_attitude(np.array(acc), yaw, 1.3)
    R = frames.quat_to_rot(frames.quat_from_euler(roll, pitch, yaw))
    np.testing.assert_allclose(f * R[:, 2], 1.3 * (np.array(acc) + [0, 0, G]), atol=1e-9)


def test_tilt_limit():
    a = limit_tilt(np.array([20.0, 0.0, 0.0]), np.radians(30))
    assert np.degrees(np.arctan2(a[0], a[2] + G)) == pytest.approx(30.0)


def test_eq38_closes_the_paper_error_dynamics():
    # With eq. 26's dynamics the torques give ë = -k3 ė - k4 e (eq. 43) on every axis.
    J = np.array([0.01, 0.0082, 0.0148])
    k3, k4 = np.array([45.0, 40.0, 14.0]), np.array([625.0, 500.0, 64.0])
    euler, euler_d = np.array([0.1, -0.05, 0.3]), np.array([0.0, 0.02, 0.25])
    rates = np.array([0.4, -0.2, 0.1])
    tau = attitude_torques(euler, euler_d, rates, J, k3, k4)
    p, q, r = rates
    acc = np.array(
        [
            (tau[0] + q * r * (J[1] - J[2])) / J[0],
            (tau[1] + p * r * (J[2] - J[0])) / J[1],
            (tau[2] + p * q * (J[0] - J[1])) / J[2],
        ]
    )
    np.testing.assert_allclose(acc, -k3 * rates - k4 * (euler - euler_d), rtol=1e-12)


def test_px4_custom_modes():
    # px4_custom_mode.h: OFFBOARD main 6; AUTO main 4 with LOITER 3, TAKEOFF 2, LAND 6
    assert PX4.custom_mode("offboard") == 6 << 16 == 393216
    assert PX4.custom_mode("hold") == (4 << 16) | (3 << 24) == 50593792
    assert PX4.custom_mode("takeoff") == 33816576
    assert PX4.custom_mode("land") == 100925440
    assert PX4.behaviour(px4_custom_mode(4, 6)) == "land"
    assert PX4.do_set_mode_params("offboard") == (1.0, 6.0, 0.0)
    assert PX4.mode_name(PX4.custom_mode("hold")) == "AUTO.LOITER"
    assert ARDUPILOT.custom_mode("offboard") == 4 and ARDUPILOT.custom_mode("land") == 9
    assert ARDUPILOT.behaviour(5) == "hold" and ARDUPILOT.behaviour(1) is None


def est(t, pos=(0.0, 0.0, 0.1), healthy=True, vel=(0.0, 0.0, 0.0)):
    return Estimate(
        t,
        np.array(pos, float),
        np.array(vel, float),
        np.array([1.0, 0, 0, 0]),
        np.zeros(3),
        healthy,
        True,
        6,
    )


def flying_vehicle(params=None):
    v = Vehicle(ARDUPILOT, 1.0, [0.01, 0.01, 0.02], 20.0, params or Params())
    v.update(est(0.0), 0.002)
    assert v.set_mode(4) is None
    assert v.arm(est(0.0)) is None
    assert v.takeoff(1.0) is None
    v.landed_state = IN_AIR
    v.behaviour = "offboard"
    return v


def test_prearm_needs_a_position():
    v = Vehicle(ARDUPILOT, 1.0, [0.01, 0.01, 0.02], 20.0, Params())
    assert "PreArm" in v.arm(est(0.0, healthy=False))
    assert not v.armed


def test_velocity_target_timeout_brakes_then_lands():
    p = Params({"GUID_TIMEOUT": 1.0, "FS_GUID_LAND_S": 2.0})
    v = flying_vehicle(p)
    assert v.set_target(Target(1.0, vel=np.array([0.5, 0, 0]))) is None
    t = 1.0
    while t < 2.1:
        v.update(est(t, (0, 0, 1.1)), 0.002)
        t += 0.002
    assert v.target is None and any("Guided timeout" in s for _, s in v.texts)
    while t < 4.2:
        v.update(est(t, (0, 0, 1.1)), 0.002)
        t += 0.002
    assert v.behaviour == "land" and v.landed_state == LANDING
    assert v.mode_name == "LAND"


def test_position_target_does_not_time_out():
    v = flying_vehicle(Params({"GUID_TIMEOUT": 1.0}))
    v.set_target(Target(0.0, pos=np.array([1.0, 0, 1.0])))
    for k in range(3000):
        v.update(est(k * 0.002, (0, 0, 1.0)), 0.002)
    assert v.behaviour == "offboard" and v.target is not None


def test_position_loss_lands_and_landing_disarms():
    v = flying_vehicle()
    v.update(est(0.5, (0, 0, 1.0), healthy=False), 0.002)
    assert v.behaviour == "land" and any("EKF failsafe" in s for _, s in v.texts)
    # on the ground: no sink, little thrust for over a second -> landed, disarmed
    t = 0.5
    while v.armed and t < 5:
        out = v.update(est(t, (0, 0, 0.1)), 0.002)
        v.last_thrust = 0.2 * G  # what a landed UAV needs
        t += 0.002
    assert not v.armed and v.landed_state == ON_GROUND and not out.armed


def test_every_behaviour_is_a_mode_class():
    """A dialect's behaviour without a FlightMode could be asked for and fail at its step."""
    assert set(MODES) == set(BEHAVIOURS)
    assert all(MODES[b].behaviour == b for b in BEHAVIOURS)


def test_rtl_climbs_returns_over_home_then_descends():
    """RTL's three phases, each seen in the setpoint the cascade is given: up to RTL_ALT
    above home where it is, home at that height, then down at LAND_SPEED over home."""
    p = Params({"RTL_ALT": 300.0})  # cm
    v = flying_vehicle(p)
    home = v.home.copy()
    v.update(est(1.0, (4.0, 0.0, 1.0)), 0.002)
    assert v.set_mode(6) is None and v.behaviour == "rtl"  # ArduCopter's RTL
    rtl_z = home[2] + 3.0
    v.update(est(1.1, (4.0, 0.0, 1.0)), 0.002)
    pos_sp, vel_sp, _, _ = v.setpoint
    np.testing.assert_allclose(pos_sp, [4.0, 0.0, rtl_z])
    assert vel_sp is None
    v.update(est(1.2, (4.0, 0.0, rtl_z)), 0.002)  # at height: the return starts
    v.update(est(1.3, (2.0, 0.0, rtl_z)), 0.002)
    np.testing.assert_allclose(v.setpoint[0], [home[0], home[1], rtl_z])
    v.update(est(1.4, (home[0], home[1], rtl_z)), 0.002)  # over home: the landing
    v.update(est(1.5, (home[0], home[1], rtl_z)), 0.002)
    pos_sp, vel_sp, _, _ = v.setpoint
    assert pos_sp is None
    np.testing.assert_allclose(vel_sp, [0.0, 0.0, -p["LAND_SPEED"] / 100])
    assert v.landed_state == LANDING


@pytest.mark.parametrize(
    "bad",
    [
        Target(0.0, pos=np.array([np.nan, 0.0, 1.0])),
        Target(0.0, pos=np.array([900.0, 0.0, 1.0])),
        Target(0.0, pos=np.array([0.0, 0.0, 500.0])),
        Target(0.0, vel=np.array([30.0, 0.0, 0.0])),
        Target(0.0, att_quat=np.array([1.0, 1.0, 0.0, 0.0])),
    ],
)
def test_bad_targets_refused_and_not_applied(bad):
    v = flying_vehicle()
    good = Target(0.0, pos=np.array([1.0, 0.0, 1.0]))
    v.set_target(good)
    assert v.set_target(bad) is not None
    assert v.target is good


def test_params_ranges():
    p = Params()
    assert p.set("LAND_SPEED", 5.0) is not None and p["LAND_SPEED"] == 50.0
    assert p.set("NOPE", 1.0) is not None
    assert p.set("GUID_TIMEOUT", float("nan")) is not None
    with pytest.raises(ValueError):
        Params({"ANGLE_MAX": 1.0})


def test_attitude_target_thrust_semantics():
    # ArduPilot (GUID_OPTIONS bit 3 clear): thrust is a climb-rate demand, 0.5 holds altitude.
    v = flying_vehicle()
    q = frames.quat_from_euler(0.1, 0.0, 0.0)
    assert v.set_target(Target(0.0, att_quat=q, thrust=0.5)) is None
    out = v.update(est(0.01, (0, 0, 1.0)), 0.002)
    assert out.thrust_n == pytest.approx(1.0 * G / np.cos(0.1), rel=0.01)
    v.set_target(Target(0.02, att_quat=q, thrust=0.9))
    assert v.update(est(0.03, (0, 0, 1.0)), 0.002).thrust_n > 1.2 * G
    # PX4: normalised thrust of f_max
    p = Vehicle(PX4, 1.0, [0.01, 0.01, 0.02], 20.0, Params())
    p.update(est(0.0), 0.002)
    p.arm(est(0.0))
    p.landed_state, p.behaviour = IN_AIR, "offboard"
    p.set_target(Target(0.0, att_quat=q, thrust=0.6))
    assert p.update(est(0.01, (0, 0, 1.0)), 0.002).thrust_n == pytest.approx(12.0)


def test_the_compiled_cascade_is_its_laws_one_after_the_other():
    """control.cascade (one compiled call a frame) against eqs. 27 and 38 and the position
    loop called one by one, from each level a setpoint can start at."""
    from tetherlab.autopilot import control as c
    from tetherlab.model.frames_kernels import euler_zyx

    rng = np.random.default_rng(3)
    J, k3, k4 = np.array([0.01, 0.0082, 0.0148]), np.array([45.0, 40.0, 14.0]), np.ones(3) * 9
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        assert euler_zyx(*q) == pytest.approx(frames.euler_from_quat(q), abs=1e-12)
        pos, vel, rates, sp, ff, acc = (rng.normal(size=3) for _ in range(6))
        yaw, dt, tilt = rng.uniform(-3, 3), 0.005, np.radians(35)
        for start in (c.FROM_POSITION, c.FROM_VELOCITY, c.FROM_ACCELERATION):
            ref, fast = c.PositionLoop(), c.PositionLoop()
            ref.integ[:] = fast.integ[:] = rng.normal(size=3)
            a = acc
            if start == c.FROM_POSITION:
                v = c.velocity_setpoint(ref.gains, pos, sp, ff)
                a = ref.acceleration_setpoint(vel, v, ff, dt)
            elif start == c.FROM_VELOCITY:
                a = ref.acceleration_setpoint(vel, sp, ff, dt)
            f, roll, pitch = thrust_and_attitude(limit_tilt(a, tilt), yaw, 1.3)
            f = min(max(f, 0.0), 25.0)
            tau = attitude_torques(frames.euler_from_quat(q), (roll, pitch, yaw), rates, J, k3, k4)
            out = np.empty(3)
            thrust = c.cascade(
                start, pos, vel, q, rates, sp, sp, acc, ff, ff, yaw, np.zeros(3),
                fast.gains, fast.integ, tilt, 1.3, 25.0, J, k3, k4, dt, out,
            )  # fmt: skip
            assert thrust == pytest.approx(f, rel=1e-12)
            np.testing.assert_allclose(out, tau, rtol=1e-10, atol=1e-12)
            np.testing.assert_array_equal(fast.integ, ref.integ)


def _set_estimate_row(rows, i, t, rng, t_pos):
    """A moving estimate in row i of EstimatorRows `rows`, the same for every row asked."""
    rows.x[i] = rng.normal(0.0, 0.3, 6) + [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    q = rng.normal(0.0, 0.05, 4) + [1.0, 0.0, 0.0, 0.0]
    rows.q[i] = q / np.linalg.norm(q)
    rows.rates[i] = rng.normal(0.0, 0.2, 3)
    rows.t_pos[i], rows.imu_count[i], rows.fix_type[i] = t_pos, 500, 6


def _step_fast_and_ref(ctl, er, fast, ref, frame, t, dt):
    """One frame of two vehicles on the same estimates (rows of `er`): `fast` on control row
    0, flown by the rows' compiled step whenever its setpoint stands, and `ref` on row 1,
    the reference, by Vehicle.update on every frame. Their commands and integrators must be
    the same to the last bit. The rows' snapshots, and whether row 0's step was compiled."""
    ctl.standing[1] = False  # the reference: snapshot only, always the Python step
    ctl.step_rows(np.array([0, 1]), frame, t, dt, er)
    snaps = [
        Estimate(
            t,
            ctl.est_pv[i, :3].copy(),
            ctl.est_pv[i, 3:].copy(),
            ctl.est_quat[i].copy(),
            ctl.est_rates[i].copy(),
            bool(ctl.est_healthy[i]),
            bool(ctl.est_attitude_ok[i]),
            int(ctl.est_fix_type[i]),
        )
        for i in (0, 1)
    ]
    want = ref.update(snaps[1], dt)
    flew = bool(ctl.flown[0])
    if flew:
        fast.flew_standing(t)
        got_thrust, got_torque = float(ctl.thrust_n[0]), ctl.torque_nm[0]
    else:
        got = fast.update(snaps[0], dt)
        got_thrust, got_torque = got.thrust_n, got.torque_nm
    assert got_thrust == want.thrust_n, frame
    if want.torque_nm is not None:
        assert np.array_equal(got_torque, want.torque_nm), frame
    assert np.array_equal(ctl.integ[0], ctl.integ[1]), frame
    return snaps, flew


def test_a_standing_setpoint_flies_as_the_python_step_would():
    # Row 0 takes the rows' compiled step whenever its setpoint stands; row 1 is the
    # independent reference, Vehicle.update on every frame. Same estimates, same requests:
    # the same command, integrator and state, to the last bit, through position targets, a
    # yaw-rate target (which never stands), an acceleration and a velocity target (standing
    # until GUID_TIMEOUT, their hold position following the estimate), an estimate gone
    # stale (the EKF failsafe) and the landing after it.
    from tetherlab.autopilot.control import ControlRows
    from tetherlab.autopilot.estimator import EstimatorRows

    params = Params({"GUID_TIMEOUT": 1.0, "FS_GUID_LAND_S": 0.0})
    ctl, er = ControlRows(2), EstimatorRows(2)
    fast, ref = (
        Vehicle(PX4, 1.2, [0.01, 0.01, 0.02], 25.0, params, control_row=(ctl, i)) for i in (0, 1)
    )
    for v in (fast, ref):
        v.start_airborne(-2.0)
    requests = {
        300: Target(0.0, pos=np.array([0.5, -0.2, 1.5])),
        500: Target(0.0, pos=np.array([0.0, 0.3, 1.2]), yaw=0.4),
        600: Target(0.0, pos=np.array([0.1, 0.3, 1.2]), yaw_rate=0.2),
        700: Target(0.0, pos=np.array([0.1, 0.0, 1.0])),
        800: Target(0.0, acc=np.array([0.2, -0.1, 0.05])),  # times out at frame 1000
        1100: Target(0.0, vel=np.array([0.3, 0.0, -0.1])),  # times out at frame 1300
    }
    rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
    dt, flown, t_pos = 0.005, 0, 0.0
    for frame in range(1700):
        t = frame * dt
        if t < 7.0:
            t_pos = t  # fixes arrive; from 7 s on none does (EK_LOSS_S later: failsafe)
        _set_estimate_row(er, 0, t, rng_a, t_pos)
        _set_estimate_row(er, 1, t, rng_b, t_pos)
        if frame in requests:  # as MAVLink brings them, stamped now
            for v in (fast, ref):
                tgt = requests[frame]
                assert (
                    v.set_target(Target(t, tgt.pos, tgt.vel, tgt.acc, tgt.yaw, tgt.yaw_rate))
                    is None
                )
        snaps, flew = _step_fast_and_ref(ctl, er, fast, ref, frame, t, dt)
        flown += flew
        assert snaps[1].healthy == (t - t_pos <= params["EK_LOSS_S"])
        state = lambda v: (v.behaviour, v.landed_state, v.armed, v.stale_since, v.hold_yaw)  # noqa: E731
        assert state(fast) == state(ref), frame
        if frame % 7 == 0:  # (asking resolves it: not every frame, so that both ways run)
            assert np.array_equal(fast.hold_pos, ref.hold_pos), frame
    texts = [text for _, text in ref.texts]
    assert [text for _, text in fast.texts] == texts
    assert texts.count("Guided timeout: braking, holding") == 2  # the two timeouts, in both
    assert ref.behaviour == "land"  # and the failsafe
    # most frames were the compiled step's; a yaw rate, the failsafe and the landing not
    assert 1000 < flown < 1500, flown


def test_a_landing_descends_and_touches_down_as_the_python_step_would():
    # LAND (ArduPilot's) from a hover: row 0 flies the descent in the rows' compiled step,
    # row 1, the reference, by Vehicle.update every frame. The same estimates, sinking to the
    # ground and then still on it: the same command, integrator, setpoint (what
    # POSITION_TARGET_LOCAL_NED reports), thrust and low-thrust timer, to the last bit,
    # through the touchdown (low thrust, not sinking, for a second: disarmed, the same frame).
    from tetherlab.autopilot.control import ControlRows
    from tetherlab.autopilot.estimator import EstimatorRows

    params = Params({})
    ctl, er = ControlRows(2), EstimatorRows(2)
    fast, ref = (
        Vehicle(ARDUPILOT, 1.2, [0.01, 0.01, 0.02], 25.0, params, control_row=(ctl, i))
        for i in (0, 1)
    )
    for v in (fast, ref):
        v.start_airborne(0.0)
    rng = np.random.default_rng(11)
    dt, land_frame, flown, descending, prev = 0.005, 200, 0, 0, None
    fast.estimate_source = lambda: prev  # the estimate a request acts on: the last step's
    for frame in range(1800):
        t = frame * dt
        since = max(t - land_frame * dt, 0.0)
        z = max(1.0 - 0.5 * since, 0.0)
        vz = -0.5 if 0.0 < z < 1.0 else 0.0
        x = np.array([0.1, -0.2, z, 0.0, 0.0, vz]) + rng.normal(0.0, [0.02] * 5 + [0.01])
        if 4.0 <= since < 4.8 and frame % 40 == 0:
            x[5] = -0.105  # a bump on the ground, just sinking: the touchdown's timer restarts
        q = rng.normal(0.0, 0.01, 4) + [1.0, 0.0, 0.0, 0.0]
        rates = rng.normal(0.0, 0.05, 3)
        for i in (0, 1):
            er.x[i], er.q[i], er.rates[i] = x, q / np.linalg.norm(q), rates
            er.t_pos[i], er.imu_count[i], er.fix_type[i] = t, 500, 6
        if frame == land_frame:
            for v in (fast, ref):
                assert v.set_mode(ARDUPILOT.custom_mode("land")) is None
        snaps, flew = _step_fast_and_ref(ctl, er, fast, ref, frame, t, dt)
        prev = snaps[0]
        state = lambda v: (  # noqa: E731
            v.behaviour,
            v.landed_state,
            v.armed,
            v.last_thrust,
            v.low_thrust_since,
        )
        assert state(fast) == state(ref), frame
        if frame % 5 == 0:  # (asking builds it from the row: not every frame)
            for a, b in zip(fast.setpoint, ref.setpoint, strict=True):
                assert (a is None and b is None) or np.array_equal(a, b), frame
        if ref.landed_state == LANDING:
            descending += 1
            flown += flew
    texts = [text for _, text in ref.texts]
    assert [text for _, text in fast.texts] == texts
    assert "Land complete" in texts and not ref.armed and ref.landed_state == ON_GROUND
    # the descent's frames were the compiled step's, but its first (the request's)
    assert flown == descending - 1 and descending > 600, (flown, descending)
