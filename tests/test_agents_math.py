"""The agents' observer (eq. 35) and controllers (eq. 37, PID) on a double integrator
r̈ = u + ξ (eq. 34) integrated at 1 kHz, sampled at the agent's 10 Hz with u held."""

import numpy as np
import pytest

from tetherlab.agents.control import Pid, eso_output_feedback
from tetherlab.agents.observer import EsoGains, FixedTimeEso, _bisect_error, sig

PERIOD = 0.1
CONST = np.array([0.8, -0.5, -4.9])  # a tether pulling down and sideways, per unit mass


def test_section5_gains_satisfy_condition_36():
    g = EsoGains()
    assert g.hurwitz()
    assert (g.a21, g.a22, g.a32) == pytest.approx((0.8, 1.2, 1.3))
    assert not EsoGains(g12=1.0, g22=1.0, g32=5.0).hurwitz()  # Routh: 1 * 1 < 5
    with pytest.raises(ValueError, match="Hurwitz"):
        FixedTimeEso(EsoGains(g12=1.0, g22=1.0, g32=5.0), PERIOD)


def test_sig():
    np.testing.assert_allclose(sig(np.array([-4.0, 0.0, 9.0]), 0.5), [-2.0, 0.0, 3.0])


def _circle(t, w):
    """simulate()'s desired path: a 0.5 m circle at 1 m, w rad/s (position, velocity, acc)."""
    rd = np.array([0.5 * np.cos(w * t), 0.5 * np.sin(w * t), 1.0])
    vd = np.array([-0.5 * w * np.sin(w * t), 0.5 * w * np.cos(w * t), 0.0])
    ad = np.array([-0.5 * w * w * np.cos(w * t), -0.5 * w * w * np.sin(w * t), 0.0])
    return rd, vd, ad


def simulate(xi_fn, seconds=30.0, controller="eso", k1=1.0, k2=2.0, observer=None):
    """Truth at 1 kHz; at each 10 Hz sample the observer takes r and the u held since the
    last sample, then the controller sets the next u. Desired: a slow circle."""
    eso = observer or FixedTimeEso(EsoGains(), PERIOD)
    pid = Pid()
    r, v, u = np.array([0.5, 0.0, 1.0]), np.zeros(3), np.zeros(3)
    w, dt, log = 0.3, 1e-3, []
    for k in range(int(seconds / PERIOD)):
        t = k * PERIOD
        rd, vd, ad = _circle(t, w)
        eso.update(t, r, u)
        if controller == "eso":
            u = eso_output_feedback(r, eso.velocity, eso.xi, rd, vd, ad, k1, k2)
        elif controller == "eso_without_xi":
            u = eso_output_feedback(r, eso.velocity, np.zeros(3), rd, vd, ad, k1, k2)
        elif controller == "pid":
            u = pid(r, v, rd, vd, ad, PERIOD)
        else:  # open loop: a known excitation
            u = np.array([np.sin(0.5 * t), np.cos(0.3 * t), 0.2 * np.sin(t)])
        log.append((t, np.linalg.norm(r - rd), eso.xi.copy(), xi_fn(t), eso.velocity, v.copy()))
        for j in range(100):
            v = v + dt * (u + xi_fn(t + j * dt))
            r = r + dt * v
    return log


def tail(log, seconds):
    return log[-int(seconds / PERIOD) :]


@pytest.mark.parametrize("controller", ["open", "eso"])
def test_constant_pull_is_estimated(controller):
    log = simulate(lambda t: CONST, controller=controller)
    for _, _, xi_hat, xi, v_hat, v in tail(log, 20):
        assert np.linalg.norm(xi_hat - xi) < 0.01 * np.linalg.norm(xi)
        assert np.linalg.norm(v_hat - v) < 0.01


def test_varying_pull_within_ten_percent():
    xi_fn = lambda t: CONST * (1 + 0.2 * np.sin(0.5 * t))  # noqa: E731 - tension ±20 %
    for _, _, xi_hat, xi, _, _ in tail(simulate(xi_fn, 40.0), 30):
        assert np.linalg.norm(xi_hat - xi) < 0.1 * np.linalg.norm(xi)


class ExplicitEso(FixedTimeEso):
    """The naive discretisation, for comparison: one forward-Euler step per sample."""

    def update(self, t_s, measured_pos, u_held):
        r = np.asarray(measured_pos, float)
        if self.x is None:
            self.reset(r, t_s)
            return
        g, T = self.g, t_s - self.t
        e = self.x - r
        th = self.t >= g.t_u_s
        dx = self.v - (g.g11 * sig(e, g.a11) if th else g.g12 * sig(e, g.a12))
        dv = u_held + self.xi - (g.g21 * sig(e, g.a21) if th else g.g22 * sig(e, g.a22))
        dxi = -(g.g31 * np.sign(e) if th else g.g32 * sig(e, g.a32))
        self.x, self.v, self.xi = self.x + T * dx, self.v + T * dv, self.xi + T * dxi
        self.t, self._u, self._T = t_s, np.asarray(u_held, float), T


def test_implicit_scheme_does_not_chatter():
    def ripple(observer):
        with np.errstate(all="ignore"):
            log = simulate(lambda t: CONST, 30.0, controller="open", observer=observer)
        xi = np.array([x[2] for x in tail(log, 10)])
        return float(np.max(np.ptp(xi, axis=0))) if np.all(np.isfinite(xi)) else np.inf

    implicit = ripple(FixedTimeEso(EsoGains(), PERIOD))
    explicit = ripple(ExplicitEso(EsoGains(), PERIOD))
    assert implicit < 0.1  # m/s²
    assert explicit > 1.0  # chatters by about γ31 T = 5 m/s², or diverges


def _plain_bisection(w, T, g1, a1, g2, a2, g3, a3, sign_branch):
    """The observer's inclusion solved by all 60 bisections, as first written."""
    out = []
    for wk in w.tolist():
        target = abs(wk) - T**3 * g3 if sign_branch else abs(wk)
        lo, hi = 0.0, max(target, 0.0)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            f = mid + T * g1 * mid**a1 + T * T * g2 * mid**a2
            if not sign_branch:
                f += T**3 * g3 * mid**a3
            lo, hi = (mid, hi) if f < target else (lo, mid)
        e = 0.5 * (lo + hi) if target > 0 else 0.0
        out.append(e if wk > 0 else (-e if wk < 0 else 0.0))
    return np.array(out)


def test_the_early_stopping_bisection_is_the_full_one_bit_for_bit():
    rng = np.random.default_rng(3)
    solved = 0  # cases with an e+ other than 0 (not the sliding case)
    for trial in range(3000):
        w = rng.standard_normal(3) * 10.0 ** rng.uniform(-9, 1, 3)
        if trial % 10 == 0:
            w[rng.integers(3)] = 0.0
        T = 0.1 + 1e-3 * rng.standard_normal()
        g1, g2, g3 = rng.uniform(1, 60, 3)
        a1 = rng.uniform(0.5, 1.0)
        a2, a3 = 2 * a1 - 1, rng.uniform(1.0, 1.5)
        sign_branch = bool(rng.random() < 0.5)
        got = np.empty(3)
        _bisect_error(w, T, g1, a1, g2, a2, g3, a3, sign_branch, got)
        want = _plain_bisection(w, T, g1, a1, g2, a2, g3, a3, sign_branch)
        assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
        solved += bool(np.any(want != 0.0))
    assert solved > 1500


def test_compensation_removes_the_tether_offset():
    def mean_err(controller):
        return np.mean([x[1] for x in tail(simulate(lambda t: CONST, controller=controller), 10)])

    with_xi, without, pid = mean_err("eso"), mean_err("eso_without_xi"), mean_err("pid")
    assert with_xi < 0.01
    # without ξ̂, eq. 37 settles where k2 e balances the pull: |e| = |ξ| / k2
    assert without == pytest.approx(np.linalg.norm(CONST) / 2.0, rel=0.1)
    assert pid < 0.05  # the integral removes it too


def test_the_pid_s_velocity_filter_is_filterpy_s_kalman_filter():
    """agents/velocity.py against filterpy's KalmanFilter with the same model (discrete
    white-noise acceleration, Q_discrete_white_noise): the same estimate at every sample."""
    from filterpy.common import Q_discrete_white_noise
    from filterpy.kalman import KalmanFilter

    from tetherlab.agents.velocity import VelocityKalman

    T, sa, sp = 0.1, 2.0, 0.01
    rng = np.random.default_rng(3)
    t = np.arange(0, 20, T)
    truth = np.stack([np.sin(0.5 * t), 0.3 * t, 0.2 * np.cos(t)], axis=1)
    z = truth + sp * rng.standard_normal(truth.shape)
    ours = VelocityKalman(sa, sp)
    theirs = []
    for k in range(3):
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.x = np.array([z[0, k], 0.0])
        kf.P = np.diag([sp**2, 1.0])
        kf.F = np.array([[1.0, T], [0.0, 1.0]])
        kf.H = np.array([[1.0, 0.0]])
        kf.R = np.array([[sp**2]])
        kf.Q = Q_discrete_white_noise(dim=2, dt=T, var=sa**2)
        theirs.append(kf)
    vel = np.stack([0.5 * np.cos(0.5 * t), np.full_like(t, 0.3), -0.2 * np.sin(t)], axis=1)
    ours.update(t[0], z[0])
    err = []
    for i in range(1, len(t)):
        v = ours.update(t[i], z[i])
        for k, kf in enumerate(theirs):
            kf.predict()
            kf.update(z[i, k])
            assert v[k] == pytest.approx(kf.x[1], rel=1e-9, abs=1e-12)
        err.append(v - vel[i])
    # and it is the velocity: after its transient, the error's RMS is the filter's own σ_v
    # (the trajectories' accelerations, at most 0.2 m/s², are well inside σ_a)
    rms = np.sqrt(np.mean(np.square(err[50:]), axis=0))
    sigma_v = np.sqrt(ours.P[:, 1, 1])
    assert np.all(rms < 1.3 * sigma_v) and np.all(rms > 0.5 * sigma_v), (rms, sigma_v)


@pytest.mark.parametrize("gap", ["predict", "held"])
def test_a_lost_sample_is_predicted_not_read_as_a_standing_uav(gap):
    """Issue 13: a dropped fix or an occlusion leaves a tick without a sample. The observer
    then predicts (its model, ξ̂ held); the next sample's step starts from there and ξ̂
    stays within 0.05 m/s² of the pull it had. Fed the held (stale) position instead, the
    observer reads the missing motion as a pull: ξ̂ jumps by metres per second squared."""
    eso = FixedTimeEso(EsoGains(), PERIOD)
    u = np.array([np.sin(0.5), np.cos(0.3), 0.2])  # a known, held command
    r, v, dt = np.zeros(3), np.array([1.0, -0.5, 0.2]), 1e-3
    held, xi_before, jump = r.copy(), np.zeros(3), 0.0
    for k in range(300):  # 30 s: converged on the constant pull
        t = k * PERIOD
        if k == 250:  # the lost sample
            xi_before = eso.xi.copy()
            if gap == "predict":
                eso.predict(t, u)
            else:
                eso.update(t, held, u)
        else:
            eso.update(t, r, u)
        if 250 <= k <= 252:  # the gap and the two samples after it
            jump = max(jump, float(np.linalg.norm(eso.xi - xi_before)))
        held = r.copy()
        for _ in range(100):
            v = v + dt * (u + CONST)
            r = r + dt * v
    assert np.linalg.norm(xi_before - CONST) < 0.01 * np.linalg.norm(CONST)
    if gap == "predict":
        assert jump < 0.05
    else:
        assert jump > 1.0


def _law(controller="eso", lag_s=0.0, k1=1.0, k2=2.0):
    from tetherlab.agents.tracking import TrackingLaw

    return TrackingLaw(
        controller,
        EsoGains(),
        PERIOD,
        k1=k1,
        k2=k2,
        pid=Pid(),
        pid_accel_sigma_m_s2=0.5,
        position_sigma_m=0.001,
        accel_max_m_s2=(1e9, 1e9),
        command_lag_s=lag_s,
    )


def _fly_law(law, xi_fn, seconds=30.0):
    """simulate()'s truth and circle, flown by a TrackingLaw (the agent's, tick by tick)."""
    r, v = np.array([0.5, 0.0, 1.0]), np.zeros(3)
    w, dt, log = 0.3, 1e-3, []
    for k in range(int(seconds / PERIOD)):
        t = k * PERIOD
        rd, vd, ad = _circle(t, w)
        law.tick()
        law.measured(t, r)
        u = law.command(r, rd, vd, ad, v)
        log.append((t, np.linalg.norm(r - rd), law.disturbance_estimate.copy(), xi_fn(t)))
        for j in range(100):
            v = v + dt * (u + xi_fn(t + j * dt))  # delivered at once: no lag
            r = r + dt * v
    return log


@pytest.mark.parametrize("controller", ["eso", "pid"])
def test_the_agent_s_tracking_law_is_the_paper_s_equations_composed(controller):
    """agents/tracking.TrackingLaw, with an autopilot that delivers the command at once, flies
    what eq. 35 and eq. 37 (or the PID) composed by hand fly (simulate above), and
    under a constant pull its ESO estimates the pull within 1 %."""
    by_hand = simulate(lambda t: CONST, controller=controller)
    law = _fly_law(_law(controller), lambda t: CONST)
    # (to rounding: the delivered acceleration is u through a lag of factor 1, d + 1 (u - d))
    np.testing.assert_allclose([e for _, e, *_ in law], [e for _, e, *_ in by_hand], rtol=1e-9)
    if controller == "eso":
        for _, _, xi_hat, xi in tail(law, 20):
            assert np.linalg.norm(xi_hat - xi) < 0.01 * np.linalg.norm(xi)


def test_the_tracking_law_s_delivered_acceleration_lags_the_command():
    """The ESO's input is the command through the autopilot's first-order lag: after a step
    of u, the delivered acceleration covers 1 - e^(-n T / τ) of it in n ticks; a restart (back
    after a position loss) zeroes both."""
    law = _law(lag_s=0.3)
    law.u = np.array([1.0, 0.0, 0.0])
    for n in range(1, 6):
        law.tick()
        assert law.delivered[0] == pytest.approx(1.0 - np.exp(-n * PERIOD / 0.3))
    law.restart(np.zeros(3), 0.0)
    assert not law.u.any() and not law.delivered.any()
    with pytest.raises(ValueError, match="controller 'lqr'"):
        _law("lqr")
