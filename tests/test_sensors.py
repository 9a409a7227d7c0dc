"""Sensor models: measured rates, noise, latency, dropouts and seeding match the profiles."""

import numpy as np
import pytest

from tetherlab.bus import messages as m
from tetherlab.model.frames import quat_from_euler
from tetherlab.scenario import PROFILE_DIR, load_sensor_profile
from tetherlab.scenario.profiles import GpsProfile, ImuProfile, RtkProfile
from tetherlab.world.sensors import Snapshot, make_sensors

RATE = 1000
N = 2


def snapshot(step, quat=None, accel=None):
    q = np.broadcast_to(quat_from_euler(0.1, -0.2, 0.3) if quat is None else quat, (N, 4))
    return Snapshot(
        step,
        np.array([[1.0, 2.0, 3.0], [-1.0, 0.5, 2.0]]),
        np.zeros((N, 3)),
        q.copy(),
        np.array([[0.1, 0.0, -0.1], [0.0, 0.2, 0.0]]),
        np.zeros((N, 3)) if accel is None else accel,
        np.array([0.0, 0.0, 1.0]),
    )


def messages(samples) -> list:
    """Every given row of the sensor's samples as its message, in order."""
    return [msg for s in samples for msg in s.messages()]


def run_sensor(profile, seconds=20.0, seed=0, rate=RATE):
    """Samples of a still scene over `seconds` at physics rate `rate` (step, message)."""
    sensor = make_sensors([profile], rate, N, seed)[0]
    out = []
    snap = snapshot(0)
    for step in range(int(seconds * rate)):
        snap.step = step
        sensor.sample(snap)  # measures only at the steps where a sample is due
        if sensor.queue:
            out += [(step, msg) for msg in messages(sensor.pop_due(step))]
    return sensor, out


@pytest.mark.parametrize("name", ["imu", "optitrack", "rtk", "gps", "uwb"])
def test_rates_match_profile(name):
    prof = load_sensor_profile(PROFILE_DIR / "sensor" / f"{name}.toml")
    _, out = run_sensor(prof, 10.0)
    per_body = 1 if name == "uwb" else N
    rate = len(out) / per_body / 10.0
    assert rate == pytest.approx(prof.rate_hz, rel=0.1)


def test_latency_is_applied():
    prof = load_sensor_profile(PROFILE_DIR / "sensor" / "rtk.toml")
    _, out = run_sensor(prof, 2.0)
    lags = {pub - msg.step for pub, msg in out}
    assert lags == {int(round(prof.latency_s * RATE))}


def test_imu_noise_and_specific_force():
    prof = ImuProfile(
        name="t", kind="imu", rate_hz=500, accel_noise_m_s2=0.05, gyro_noise_rad_s=0.003
    )
    _, out = run_sensor(prof, 20.0)
    acc = np.array([msg.accel_flu_m_s2 for _, msg in out if msg.uav == 1])
    gyr = np.array([msg.gyro_flu_rad_s for _, msg in out if msg.uav == 1])
    np.testing.assert_allclose(acc.std(axis=0), 0.05, rtol=0.1)
    np.testing.assert_allclose(gyr.std(axis=0), 0.003, rtol=0.1)
    # At rest the accelerometer reads +g along the world's up, seen in the tilted body.
    from tetherlab.model.frames import quat_to_rot

    R = quat_to_rot(quat_from_euler(0.1, -0.2, 0.3))
    np.testing.assert_allclose(acc.mean(axis=0), R.T @ [0, 0, 9.81], atol=0.01)
    np.testing.assert_allclose(gyr.mean(axis=0), [0.1, 0.0, -0.1], atol=0.001)


def test_imu_feels_tether_pull():
    # Hovering with a tether pulling 2 N sideways: the IMU sees thrust/m, not g.
    prof = ImuProfile(
        name="t", kind="imu", rate_hz=1000, accel_noise_m_s2=0.0, gyro_noise_rad_s=0.0
    )
    s = make_sensors([prof], RATE, N, 0)[0]
    s.sample(snapshot(0, quat=np.array([1.0, 0, 0, 0]), accel=np.zeros((N, 3))))
    level = messages(s.pop_due(0))[0].accel_flu_m_s2
    np.testing.assert_allclose(level, [0, 0, 9.81], atol=1e-12)
    a = np.array([[2.0, 0.0, 0.0]] * N)  # 2 m/s² of unbalanced pull on a 1 kg UAV
    s.sample(snapshot(1, quat=np.array([1.0, 0, 0, 0]), accel=a))
    np.testing.assert_allclose(messages(s.pop_due(1))[0].accel_flu_m_s2, [2.0, 0, 9.81], atol=1e-12)


def rtk(**kw):
    """An RTK profile at 10 Hz with the shipped profile's errors per state."""
    errors = dict(fix_noise_m=[0.01, 0.02], float_noise_m=[0.2, 0.4], none_noise_m=[1.5, 3.0])
    return RtkProfile(name="t", kind="rtk", rate_hz=10, **errors, **kw)


def test_rtk_noise_per_state_and_chain():
    prof = rtk(
        fix_to_float_per_s=0.05,
        float_to_fix_per_s=0.1,
        float_to_none_per_s=0.05,
        none_to_float_per_s=0.2,
    )
    _, out = run_sensor(prof, 2000.0, rate=10)
    truth = np.array([1.0, 2.0, 3.0])
    by = {}
    for _, msg in out:
        if msg.uav == 1:
            by.setdefault(msg.fix_type, []).append(msg.pos_enu_m - truth)
    assert set(by) == {m.FIX_RTK_FIXED, m.FIX_RTK_FLOAT, m.FIX_3D}
    for fix, (h, v) in (
        (m.FIX_RTK_FIXED, (0.01, 0.02)),
        (m.FIX_RTK_FLOAT, (0.2, 0.4)),
        (m.FIX_3D, (1.5, 3.0)),
    ):
        e = np.array(by[fix])
        np.testing.assert_allclose(e.std(axis=0), [h, h, v], rtol=0.1)
    # stationary shares of the fix / float / none chain
    a, b, c, d = 0.05, 0.1, 0.05, 0.2  # fix->float, float->fix, float->none, none->float
    pi = np.array([b * d, a * d, a * c])
    pi /= pi.sum()
    counts = np.array([len(by[m.FIX_RTK_FIXED]), len(by[m.FIX_RTK_FLOAT]), len(by[m.FIX_3D])])
    np.testing.assert_allclose(counts / counts.sum(), pi, atol=0.05)


def test_gps_bias_and_noise():
    prof = GpsProfile(
        name="t",
        kind="gps",
        rate_hz=10,
        noise_m=[0.5, 1.0],
        bias_m=[1.0, 2.0],
        bias_time_constant_s=5.0,
    )
    _, out = run_sensor(prof, 3000.0, rate=10)
    e = np.array([msg.pos_enu_m for _, msg in out if msg.uav == 1]) - [1.0, 2.0, 3.0]
    np.testing.assert_allclose(e.std(axis=0), np.hypot([0.5, 0.5, 1.0], [1.0, 1.0, 2.0]), rtol=0.1)
    # the bias is correlated over its time constant: lag-1 s autocorrelation e^-(1/5)
    x = e[:, 0] - e[:, 0].mean()
    lag = 10
    rho = (x[:-lag] @ x[lag:]) / (x @ x)
    assert rho == pytest.approx(np.exp(-1 / 5) * 1.0 / (1.0 + 0.25), abs=0.05)


def test_dropouts():
    prof = load_sensor_profile(PROFILE_DIR / "sensor" / "uwb.toml").model_copy(
        update={"dropout_prob": 0.3}
    )
    _, out = run_sensor(prof, 100.0, rate=50)
    assert len(out) / (100.0 * 50) == pytest.approx(0.7, abs=0.03)


def test_seeding():
    prof = load_sensor_profile(PROFILE_DIR / "sensor" / "uwb.toml")
    a = [msg.pos_enu_m for _, msg in run_sensor(prof, 1.0, seed=1)[1]]
    b = [msg.pos_enu_m for _, msg in run_sensor(prof, 1.0, seed=1)[1]]
    c = [msg.pos_enu_m for _, msg in run_sensor(prof, 1.0, seed=2)[1]]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_the_imu_saturates_at_its_full_scale():
    """A touchdown or a snatch load can ask more of an accelerometer than its ±16 g: it
    reads full scale, as a MEMS IMU does, and the sample stays one a decoder takes
    (bus/messages.py refuses values beyond full scale from anyone else)."""
    prof = load_sensor_profile(PROFILE_DIR / "sensor" / "imu.toml")
    sensor = make_sensors([prof], RATE, N, 0)[0]
    sensor.sample(snapshot(0, quat=np.array([1.0, 0, 0, 0]), accel=np.full((N, 3), 400.0)))
    ((_, samples),) = sensor.queue
    imu = samples.message(0)
    assert imu.accel_flu_m_s2.tolist() == [m.IMU_ACCEL_RANGE_M_S2] * 3
    assert m.Imu.decode(imu.encode()).accel_flu_m_s2.max() == m.IMU_ACCEL_RANGE_M_S2


def test_an_rtk_fix_wanders_with_its_stated_correlation_time():
    """Issue 13: RTK error was white; a real fix wanders (multipath), correlated over
    seconds. With a share f of the variance in a Gauss-Markov error of time constant τ the
    error's autocorrelation at lag τ is f e^-1 (the white rest is uncorrelated), at lag 0.1 s
    f e^(-0.1/τ), and its standard deviation stays the state's σ."""
    prof = rtk(fix_to_float_per_s=0.0, correlated_fraction=0.9, correlation_time_s=5.0)
    _, out = run_sensor(prof, 4000.0, rate=10)
    e = np.array([msg.pos_enu_m for _, msg in out if msg.uav == 1]) - [1.0, 2.0, 3.0]
    np.testing.assert_allclose(e.std(axis=0), [0.01, 0.01, 0.02], rtol=0.1)

    def rho(x, lag):
        x = x - x.mean()
        return float(x[:-lag] @ x[lag:] / (x @ x))

    for axis in range(3):
        assert rho(e[:, axis], 50) == pytest.approx(0.9 * np.exp(-1.0), abs=0.06)
        assert rho(e[:, axis], 1) == pytest.approx(0.9 * np.exp(-0.1 / 5.0), abs=0.03)


def test_outages_start_and_last_as_the_profile_says():
    """Issue 13: occlusions are not independent losses but outages: the fraction of samples
    lost is rate·mean / (1 + rate·mean) (a two-state chain's stationary share), each
    outage lasts mean seconds on average, and they start at the stated rate."""
    rate, mean = 0.5, 0.3
    prof = load_sensor_profile(PROFILE_DIR / "sensor" / "uwb.toml").model_copy(
        update={"outage_per_s": rate, "outage_mean_s": mean}
    )
    _, out = run_sensor(prof, 2000.0, rate=50)
    steps = np.array([s for s, _ in out])
    gaps = np.diff(steps) / 50.0 - 1.0 / 50  # each outage's length (physics at 50 Hz too)
    gaps = gaps[gaps > 1e-9]
    T = 1.0 / 50
    p_start, p_end = 1 - np.exp(-rate * T), 1 - np.exp(-T / mean)
    lost = 1 - len(out) / (2000.0 * 50)
    assert lost == pytest.approx(p_start / (p_start + p_end), rel=0.1)
    assert gaps.mean() == pytest.approx(T / p_end, rel=0.1)  # ≈ mean, on the sample grid
    # outages per second of visibility
    assert len(gaps) / (2000.0 * (1 - lost)) == pytest.approx(rate, rel=0.1)


def test_uwb_error_is_anisotropic_as_ground_anchors_make_it():
    """Issue 13: four ground anchors see the tag from below: the profile's vertical σ is three
    times its horizontal one, and the samples' errors have those σ axis by axis."""
    prof = load_sensor_profile(PROFILE_DIR / "sensor" / "uwb.toml")
    h, v = prof.noise_m
    assert v == pytest.approx(3 * h)
    _, out = run_sensor(prof, 200.0, rate=50)
    err = np.array([msg.pos_enu_m for _, msg in out]) - snapshot(0).payload_pos_m
    assert err.std(axis=0) == pytest.approx([h, h, v], rel=0.05)
    assert np.abs(err.mean(axis=0)).max() < 0.01


def test_rtk_reports_the_satellites_of_its_state_as_a_receiver_does():
    """Issue 13: the count goes out with the fix, each state's (22 fixed, 18 float, 12
    single-point) within ±2, stepping by one at the profile's rate (0.05 / s shipped); the
    count's own draws leave the position noise as it was."""
    chain = dict(
        fix_to_float_per_s=0.05,
        float_to_fix_per_s=0.1,
        float_to_none_per_s=0.05,
        none_to_float_per_s=0.2,
    )
    _, out = run_sensor(rtk(**chain, satellites_change_per_s=0.5), 2000.0, rate=10)
    nominal = {m.FIX_RTK_FIXED: 22, m.FIX_RTK_FLOAT: 18, m.FIX_3D: 12}
    ones = [msg for _, msg in out if msg.uav == 1]
    for msg in ones:
        assert abs(msg.satellites - nominal[msg.fix_type]) <= 2
    offsets = np.array([msg.satellites - nominal[msg.fix_type] for msg in ones])
    assert set(offsets) == {-2, -1, 0, 1, 2}
    # the offset steps at 0.5 / s: 1 - e^(-0.05) a sample, less the steps a bound stops
    changes = np.count_nonzero(np.diff(offsets))
    # (the walk's stationary law is uniform on -2..2: at ±2, half the steps are stopped)
    expected = len(ones) * (1 - np.exp(-0.5 / 10)) * (1 - 0.5 * 2 / 5)
    assert changes == pytest.approx(expected, rel=0.12)  # ~780 steps: Poisson σ 3.6 %
    _, still = run_sensor(rtk(**chain, satellites_change_per_s=0.0), 200.0, rate=10)
    assert all(msg.satellites == nominal[msg.fix_type] for _, msg in still if msg.uav == 1)
    for (_, a), (_, b) in zip(out[: len(still)], still, strict=True):
        assert np.array_equal(a.pos_enu_m, b.pos_enu_m) and a.fix_type == b.fix_type


@pytest.mark.parametrize("name", ["rtk-typical", "rtk-harsh"])
def test_the_field_rtk_profiles_reach_every_state_in_their_chain_s_shares(name):
    """Issue 34: the datasheet RTK could never lose its solution. The field profiles reach
    float and single-point (none), each for the share of time its rates give: the stationary
    law of the fix -> float -> none chain, π ∝ [b d, a d, a c]."""
    prof = load_sensor_profile(PROFILE_DIR / "sensor" / f"{name}.toml")
    _, out = run_sensor(prof, 2000.0, rate=10)
    fixes = np.array([msg.fix_type for _, msg in out])
    a, b = prof.fix_to_float_per_s, prof.float_to_fix_per_s
    c, d = prof.float_to_none_per_s, prof.none_to_float_per_s
    pi = np.array([b * d, a * d, a * c])
    pi /= pi.sum()
    shares = [np.mean(fixes == f) for f in (m.FIX_RTK_FIXED, m.FIX_RTK_FLOAT, m.FIX_3D)]
    assert min(shares) > 0  # every state reached, single-point included
    # harsh: states that last 20 s leave 2000 s of two UAVs about 200 independent stays
    np.testing.assert_allclose(shares, pi, atol=0.07 if name == "rtk-harsh" else 0.02)


# The GPS SPS Performance Standard (4th ed., 2008, sec. 3.8), 95 % horizontal / vertical (m)
SPS_GLOBAL_AVERAGE_95_M = (9.0, 15.0)
SPS_WORST_SITE_95_M = (17.0, 37.0)


@pytest.mark.parametrize(
    "name, bound", [("gps-typical", SPS_GLOBAL_AVERAGE_95_M), ("gps-harsh", SPS_WORST_SITE_95_M)]
)
def test_the_field_gps_profiles_sit_within_the_sps_standard(name, bound):
    """Issue 34: single-point GNSS profiles from the GPS standard's position accuracy. The
    samples' 95 % horizontal radius and vertical error are a Gaussian's (2.448 σ for a circle,
    1.96 σ on a line, σ the bias's and the white noise's together) and within the bound the
    profile cites; its losses of lock are reached."""
    prof = load_sensor_profile(PROFILE_DIR / "sensor" / f"{name}.toml")
    sh, sv = np.hypot(prof.noise_m, prof.bias_m)
    assert 2.448 * sh <= bound[0] and 1.96 * sv <= bound[1]
    _, out = run_sensor(prof, 4000.0, rate=prof.rate_hz)
    truth = snapshot(0).uav_pos_m
    fixed = [msg for _, msg in out if msg.fix_type == m.FIX_3D]
    err = np.array([msg.pos_enu_m - truth[msg.uav - 1] for msg in fixed])
    # 2 UAVs × 4000 s over a bias correlated for 20-30 s: 130-200 independent draws
    assert np.percentile(np.hypot(err[:, 0], err[:, 1]), 95) == pytest.approx(2.448 * sh, rel=0.15)
    assert np.percentile(np.abs(err[:, 2]), 95) == pytest.approx(1.96 * sv, rel=0.15)
    assert any(msg.fix_type == m.FIX_NONE for _, msg in out)


def test_a_gnss_receiver_that_loses_lock_reports_no_fix():
    """Issue 34: an outage of a GNSS receiver is a loss of lock: its samples go on at the
    rate, with fix type NO_FIX, for the outage chain's share of the time (a motion-capture
    body's outage sends nothing: test above)."""
    rate, mean = 0.5, 1.0
    prof = load_sensor_profile(PROFILE_DIR / "sensor" / "gps.toml").model_copy(
        update={"outage_per_s": rate, "outage_mean_s": mean, "dropout_prob": 0.0}
    )
    seconds = 2000.0
    _, out = run_sensor(prof, seconds, rate=prof.rate_hz)
    assert len(out) == seconds * prof.rate_hz * N  # nothing dropped
    T = 1.0 / prof.rate_hz
    p_start, p_end = 1 - np.exp(-rate * T), 1 - np.exp(-T / mean)
    lost = [msg for _, msg in out if msg.fix_type == m.FIX_NONE]
    # about 1,300 outages: their share's σ about 4 %
    assert len(lost) / len(out) == pytest.approx(p_start / (p_start + p_end), rel=0.12)
    assert all(msg.satellites < 4 and msg.h_acc_m > 1000 for msg in lost)


def test_the_compiled_keep_is_the_dropout_the_outage_chain_and_the_faults():
    # _keep against the same rules in numpy, on random draws: a row is given when the
    # dropout keeps it and neither an outage (a two-state chain per row) nor a fault has
    # it; the outage chain moves on every sample's draw.
    from tetherlab.world.sensors import _keep

    rng = np.random.default_rng(3)
    n, p_drop, p_start, p_end = 7, 0.2, 0.1, 0.3
    out_ref = np.zeros(n, bool)
    out = out_ref.copy()
    for _ in range(500):
        u_drop, u_out = rng.random(n), rng.random(n)
        faulted = rng.random(n) < 0.1
        out_ref = np.where(out_ref, u_out >= p_end, u_out < p_start)
        lost = out_ref | faulted
        want = (u_drop >= p_drop) & ~lost
        given = np.empty(n, bool)
        count, n_lost, lost_kept = _keep(u_drop, p_drop, u_out, out, p_start, p_end, faulted, given)
        assert np.array_equal(out, out_ref) and np.array_equal(given, want)
        assert (count, n_lost, lost_kept) == (
            want.sum(),
            lost.sum(),
            (lost & (u_drop >= p_drop)).sum(),
        )
    # without outages (no draws for them): only the dropout and the faults
    given, none = np.empty(n, bool), np.zeros(n, bool)
    u_drop = rng.random(n)
    assert (
        _keep(u_drop, p_drop, np.zeros(0), none, p_start, p_end, none, given)[0]
        == (u_drop >= p_drop).sum()
    )
    assert np.array_equal(given, u_drop >= p_drop) and not none.any()


def test_the_imu_lane_gives_the_estimators_what_the_general_path_gives():
    """An IMU with no latency that the hosted autopilots take whole goes straight into
    their estimators in one compiled call (backends/builtin/imu.py). Every estimator row,
    the sensor's biases, outage state and generator must end where the general path (the
    sample's record, then imu_rows) ends, bit for bit: through dropouts, outages, a tilt
    that changes each step, and the first sample's levelling, which comes late for UAV 2
    (it reads free fall at first)."""
    from tetherlab.autopilot.estimator import Estimator, EstimatorRows, imu_rows
    from tetherlab.autopilot.params import Params
    from tetherlab.backends.builtin.imu import ImuLane

    prof = load_sensor_profile(PROFILE_DIR / "sensor" / "imu.toml").model_copy(
        update={"rate_hz": 200, "dropout_prob": 0.2, "outage_per_s": 2.0, "outage_mean_s": 0.05}
    )
    general, lane_sensor = (make_sensors([prof], RATE, N, 5)[0] for _ in range(2))
    params = Params()
    rows_a, rows_b = EstimatorRows(N), EstimatorRows(N)
    ests_a = [Estimator(params, rows_a, k) for k in range(N)]
    ests_b = [Estimator(params, rows_b, k) for k in range(N)]
    lane = ImuLane(lane_sensor, rows_b, ests_b, RATE)
    rng = np.random.default_rng(2)
    taken = 0
    for step in range(4000):
        quat = np.array([quat_from_euler(*rng.normal(0.0, 0.1, 3)) for _ in range(N)])
        accel = rng.normal(0.0, 0.5, (N, 3))
        if step < 300:  # UAV 2 in free fall: its estimator waits to level
            accel[1] = [0.0, 0.0, -9.81]
        snap = snapshot(step, quat=quat, accel=accel)
        if step < general.next_step:
            continue
        general.sample(snap)
        for s in general.pop_due(step):
            given = s.given_rows()
            taken += len(given)
            imu_rows([ests_a[j] for j in given], rows_a, s.columns, given, step / RATE)
        lane(snap)
        assert lane_sensor.next_step == general.next_step
    assert 0.7 * 800 * N < taken < 0.85 * 800 * N  # the dropout and the outages took some
    # UAV 2 levelled late (its first 300 steps, about 60 samples, read free fall), yet it did
    assert not np.isnan(rows_a.t_imu).any() and rows_a.imu_count[1] < rows_a.imu_count[0] - 30
    for name in ("q", "gyro_bias", "rates", "x", "P", "acc_world_lp", "prev_vel", "t_imu"):
        np.testing.assert_array_equal(getattr(rows_b, name), getattr(rows_a, name), err_msg=name)
    np.testing.assert_array_equal(rows_b.imu_count, rows_a.imu_count)
    for name in ("accel_bias", "gyro_bias", "out"):
        np.testing.assert_array_equal(getattr(lane_sensor, name), getattr(general, name))
    assert lane_sensor.rng.random() == general.rng.random()  # the same draws, no more
