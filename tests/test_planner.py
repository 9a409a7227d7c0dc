"""Tension distribution (section 3): residuals, bounds, statics by hand, continuity."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import approx_fprime

from tetherlab.model.formation import tether_directions
from tetherlab.model.planner import (
    NEAR_PAIR_FACTOR,
    FormationLimits,
    PlanInfeasible,
    PlanSolverStopped,
    _Sample,
    _slsqp,
    _slsqp_near_pairs,
    initial_tension_vectors,
    plan_tensions,
)
from tetherlab.model.tension import GRAVITY_VEC_M_S2
from tetherlab.model.trajectory import Sinusoid
from tetherlab.scenario import (
    formation_limits,
    initial_directions,
    load_config,
    payload_trajectory,
    plan_scenario,
)

CONFIGS = __import__("pathlib").Path(__file__).parents[1] / "configs"


def limits(n=3, mp=0.5, beta_deg=60.0, t_min=0.5, f_max=20.0, d=None):
    return FormationLimits(
        np.full(n, 1.0),
        np.full(n, f_max),
        np.full(n, t_min),
        np.full(n, 1.0),
        mp,
        np.radians(beta_deg),
        d,
    )


def hover(z=1.0):
    return Sinusoid(np.zeros(3), np.zeros(3), np.zeros(3), np.array([0.0, 0.0, z]))


Q0 = tether_directions(np.full(3, np.radians(30.0)), np.radians([90, 210, 330]))


def check_plan(plan, lim):
    omega = lim.payload_mass_kg * (plan.payload.acc_m_s2 - GRAVITY_VEC_M_S2)
    wt = np.einsum("tni,tn->ti", plan.directions, plan.tension_n)
    assert np.abs(wt - omega).max() < 1e-6  # Σ T_i q_i = ω_p
    assert plan.tension_n.min() >= lim.tension_min_n.min() - 1e-6
    tvec = plan.directions * plan.tension_n[:, :, None]
    # thrust limit with the acceleration the planner used (the payload's), i.e. T <= T_max
    f_used = np.linalg.norm(
        lim.uav_mass_kg[None, :, None] * (plan.payload.acc_m_s2[:, None, :] - GRAVITY_VEC_M_S2)
        + tvec,
        axis=2,
    )
    assert f_used.max() <= lim.thrust_max_n.max() + 1e-6
    n = lim.n
    for a in range(n):
        for b in range(a + 1, n):
            cos = np.einsum("tk,tk->t", plan.directions[:, a], plan.directions[:, b])
            assert np.degrees(np.arccos(cos.max())) >= np.degrees(lim.min_tether_angle_rad) - 1e-4


def test_static_hover_tensions_by_hand():
    # β = 60°, three tethers: the least-tension formation has pairwise angles of exactly 60°,
    # i.e. inclination acos(sqrt(2/3)), and T_i = m_p g / (3 cos θ) = 0.5 * 9.81 / (3 sqrt(2/3)).
    lim = limits()
    plan = plan_tensions(hover().sample(np.arange(5) * 0.01), lim, Q0)
    np.testing.assert_allclose(plan.tension_n, 0.5 * 9.81 / (3 * np.sqrt(2 / 3)), rtol=1e-6)
    np.testing.assert_allclose(plan.directions[:, :, 2], np.sqrt(2 / 3), atol=1e-6)
    check_plan(plan, lim)


def test_without_angle_constraint_tethers_hang_vertical():
    lim = limits(beta_deg=0.0)
    plan = plan_tensions(hover().sample(np.arange(3) * 0.01), lim, Q0)
    np.testing.assert_allclose(plan.tension_n, 0.5 * 9.81 / 3, rtol=1e-5)
    np.testing.assert_allclose(plan.directions[:, :, 2], 1.0, atol=1e-5)


def test_heading_kept_in_hover():
    # Rotating a hover formation about z costs nothing; the plan keeps the configured heading.
    lim = limits()
    plan = plan_tensions(hover().sample(np.arange(50) * 0.01), lim, Q0)
    az = np.degrees(np.arctan2(plan.directions[:, :, 1], plan.directions[:, :, 0]))
    np.testing.assert_allclose(az, np.broadcast_to([90.0, -150.0, -30.0], az.shape), atol=1e-4)


def test_paper_figure_eight_plan():
    cfg = load_config(CONFIGS / "simulation.toml")
    lim = formation_limits(cfg)
    t = np.arange(0, 40.0 + 1e-9, 0.01)  # one full period of the figure-eight
    plan = plan_tensions(payload_trajectory(cfg).sample(t), lim, initial_directions(cfg))
    check_plan(plan, lim)
    dt = 0.01
    # Continuity: samples move no further than the speed allows, derivatives agree.
    step = np.linalg.norm(np.diff(plan.uav_pos_m, axis=0), axis=2)
    speed = np.linalg.norm(plan.uav_vel_m_s, axis=2)
    assert step.max() <= 1.05 * speed.max() * dt
    np.testing.assert_allclose(
        np.diff(plan.uav_pos_m, axis=0) / dt,
        (plan.uav_vel_m_s[1:] + plan.uav_vel_m_s[:-1]) / 2,
        atol=2e-4,
    )
    np.testing.assert_allclose(
        np.diff(plan.uav_vel_m_s, axis=0) / dt,
        (plan.uav_acc_m_s2[1:] + plan.uav_acc_m_s2[:-1]) / 2,
        atol=2e-3,
    )
    # r̈_id is continuous: no jump bigger than a few times the payload's own change per step.
    jump = np.abs(np.diff(plan.uav_acc_m_s2, axis=0)).max(axis=(1, 2))
    assert jump.max() < 0.05  # the first samples settle onto the optimum
    assert jump[100:].max() < 5 * np.abs(np.diff(plan.payload.acc_m_s2, axis=0)).max()
    # Tethers stay taut and UAVs above the payload; the true thrust stays below f_max.
    assert plan.directions[:, :, 2].min() > 0.5
    assert plan.thrust_n.max() < cfg.uav.thrust_max_n
    # Spline evaluation between samples agrees with the samples.
    traj = payload_trajectory(cfg)
    k = 1234
    r, v, a = plan.uav_reference(plan.t_s[k], traj.sample([plan.t_s[k]]))
    np.testing.assert_allclose(r, plan.uav_pos_m[k], atol=1e-12)
    np.testing.assert_allclose(a, plan.uav_acc_m_s2[k], atol=1e-9)
    t_mid = (plan.t_s[k] + plan.t_s[k + 1]) / 2  # between samples: second-order close
    r, v, a = plan.uav_reference(t_mid, traj.sample([t_mid]))
    np.testing.assert_allclose(r, (plan.uav_pos_m[k] + plan.uav_pos_m[k + 1]) / 2, atol=1e-4)
    # an agent's own row (uav_reference_row) is the formation's row, bit for bit
    for t in (plan.t_s[k], t_mid, plan.t_s[-1] - 1e-3):
        whole = plan.uav_reference(t, traj.sample([t]))
        for i in range(plan.tension_n.shape[1]):
            row = plan.uav_reference_row(t, traj.sample([t]), i)
            for got, want in zip(row, whole, strict=True):
                assert np.array_equal(got, want[i]), (t, i)


def test_a_shorter_horizon_plans_the_same_samples():
    """An agent plans only what its mission tracks (agents/reference.py): the first samples of
    the whole plan, the same to the last bit (each sample is warm-started from the ones
    before it); only the spline's end conditions differ, within its last few samples."""
    cfg = load_config(CONFIGS / "simulation.toml", {"plan.duration_s": 12.0})
    whole, part = plan_scenario(cfg), plan_scenario(cfg, horizon_s=5.0)
    assert part.t_s.size == 501 and whole.t_s.size == 1201
    np.testing.assert_array_equal(part.tension_n, whole.tension_n[:501])
    np.testing.assert_array_equal(part.directions, whole.directions[:501])
    k = 480  # 0.2 s before the horizon's end
    np.testing.assert_allclose(part.uav_pos_m[:k], whole.uav_pos_m[:k], atol=1e-12)
    np.testing.assert_allclose(part.uav_acc_m_s2[:k], whole.uav_acc_m_s2[:k], atol=1e-9)


def test_outdoor_pair_keeps_separation():
    cfg = load_config(CONFIGS / "outdoor.toml")
    lim = formation_limits(cfg)
    t = np.arange(0, 10.0 + 1e-9, 0.02)
    plan = plan_tensions(payload_trajectory(cfg).sample(t), lim, initial_directions(cfg))
    check_plan(plan, lim)
    sep = np.linalg.norm(plan.uav_pos_m[:, 0] - plan.uav_pos_m[:, 1], axis=1)
    assert sep.min() >= 15.0 - 1e-3


def test_infeasible_sample_names_time_constraint_and_margin():
    lim = limits(mp=5.0)  # three 20 N UAVs lift at most 3.1 kg
    with pytest.raises(PlanInfeasible) as err:
        plan_tensions(hover().sample(np.arange(3) * 0.01), lim, Q0)
    e = err.value
    assert e.t_s == 0.0
    assert "thrust" in e.constraint or "T_min" in e.constraint
    assert e.capacity_margin_n < 0
    assert "t = 0.000 s" in str(e) and "capacity margin" in str(e)


def test_a_solver_that_gives_up_is_not_called_an_infeasible_formation(tmp_path):
    """32 UAVs without a hold weight: Σ T² packs the tethers toward the vertical, hundreds
    of pairs β apart at once, and SLSQP stops at its subproblem's limit (status 3) at the
    plan's start, with every pair and with the near ones, where the nominal formation
    violates nothing (a margin of 28.5 N). The error says the solver stopped and names no
    constraint; an infeasible formation (above) stays PlanInfeasible."""
    from tetherlab.scenario import payload_samples
    from tetherlab.scenario.scale import symmetric_scenario

    cfg = load_config(symmetric_scenario(32, 10.0, tmp_path))
    unheld = dataclasses.replace(formation_limits(cfg), hold_weight=0.0)
    with pytest.raises(PlanSolverStopped) as err:
        plan_tensions(payload_samples(cfg, horizon_s=0.0), unheld, initial_directions(cfg))
    e = err.value
    assert e.t_s == 0.0 and e.capacity_margin_n > 0
    assert "SLSQP" in e.constraint and "status 3" in e.constraint
    assert "no constraint is violated" in e.constraint


def test_infeasible_later_in_the_trajectory():
    # A payload that accelerates harder and harder upward: fine at first, then too much.
    lim = limits(mp=1.5, beta_deg=40.0)
    traj = Sinusoid(
        np.array([0.0, 0.0, 2.0]),
        np.array([0.0, 0.0, 3.0]),
        np.array([0.0, 0.0, np.pi]),
        np.zeros(3),
    )  # z = -2 sin 3t: a_z = 18 sin 3t
    with pytest.raises(PlanInfeasible) as err:
        plan_tensions(traj.sample(np.arange(0, 1.0, 0.01)), lim, Q0)
    assert 0.0 < err.value.t_s < 0.6
    assert err.value.capacity_margin_n < 0.05


def test_worst_case_disturbance_bound_is_enforced():
    lim = limits(mp=1.0, d=2.0)
    plan = plan_tensions(hover().sample(np.arange(3) * 0.01), lim, Q0)
    assert plan.tension_n.max() <= 20.0 - (9.81 + 2.0) + 1e-6
    with pytest.raises(PlanInfeasible, match="eq. 12"):
        plan_tensions(hover().sample(np.arange(3) * 0.01), limits(mp=2.5, d=5.0), Q0)


@pytest.mark.parametrize("d, cosines", [(None, False), (1.5, False), (1.5, True)])
def test_analytic_gradients(d, cosines):
    lim = dataclasses.replace(limits(n=4, d=d), hold_weight=0.7)
    prob = _Sample(lim, pair_rows_as_cosines=cosines)
    rng = np.random.default_rng(0)
    x = (tether_directions(rng.uniform(0.2, 0.8, 4), rng.uniform(-3, 3, 4)) * 2.0).ravel()
    prob.set(np.array([0.3, -0.2, 5.0]), np.array([0.5, 0.1, -0.2]), x + 0.1, x - 0.2)
    h = 1e-7
    np.testing.assert_allclose(prob.grad(x), approx_fprime(x, prob.fun, h), atol=1e-5)
    num = np.array(
        [approx_fprime(x, lambda y, i=i: prob.ineq(y)[i], h) for i in range(prob.ineq(x).size)]
    )
    np.testing.assert_allclose(prob.ineq_grad(x), num, atol=1e-4)
    num_eq = np.array([approx_fprime(x, lambda y, i=i: prob.eq(y)[i], h) for i in range(3)])
    np.testing.assert_allclose(prob.eq_grad(x), num_eq, atol=1e-6)


def _symmetric_sample(n, hold_weight, tmp_path):
    """Sample 50 (2.5 s) of the generated N-UAV plan: its limits, wrench, acceleration, start."""
    from tetherlab.scenario import payload_samples
    from tetherlab.scenario.scale import symmetric_scenario

    cfg = load_config(symmetric_scenario(n, 5.0, tmp_path))
    samples = payload_samples(cfg, horizon_s=None)
    lim = dataclasses.replace(formation_limits(cfg), hold_weight=hold_weight)
    omega = lim.payload_mass_kg * (samples.acc_m_s2[50] - GRAVITY_VEC_M_S2)
    x = initial_tension_vectors(initial_directions(cfg), omega).ravel()
    return lim, omega, samples.acc_m_s2[50], x


def test_the_near_pairs_solve_is_the_full_one_where_the_ring_is_held(tmp_path):
    """Issue 32: where SLSQP's subproblem stops with every pair (N = 32 and more), the sample
    is solved with the pairs near β only, as cosines, and checked against all. A held ring of
    16 (which the full solve still takes) shows it the same optimum, from a quarter of the
    pairs."""
    lim, omega, acc, x = _symmetric_sample(16, 10.0, tmp_path)
    full, near = _Sample(lim), _Sample(lim, pair_rows_as_cosines=True)
    full.set(omega, acc, x.copy(), x.copy())
    near.set(omega, acc, x.copy(), x.copy())
    a, b = _slsqp(full, x), _slsqp_near_pairs(near, x)
    assert a.success and b.success
    assert near.i.shape[0] <= full.i.shape[0] // 3
    np.testing.assert_allclose(b.x, a.x, atol=1e-6)


def test_the_near_pairs_solve_takes_in_the_pairs_it_brought_near(tmp_path):
    """Without the hold, Σ T² draws 16 tethers together: pairs far apart at the start end
    at β. The check after each solve adds them, and the answer holds every pair."""
    lim, omega, acc, x = _symmetric_sample(16, 0.0, tmp_path)
    near = _Sample(lim, pair_rows_as_cosines=True)
    near.set(omega, acc, x.copy(), x.copy())
    start = near.pair_cosines(x) > np.cos(NEAR_PAIR_FACTOR * lim.min_tether_angle_rad)
    res = _slsqp_near_pairs(near, x)
    assert res.success and near.i.shape[0] > start.sum()  # pairs were added
    assert near.pair_cosines(res.x).max() <= near.cos_beta + 1e-6
    np.testing.assert_allclose(res.x.reshape(-1, 3).sum(axis=0), omega, atol=1e-6)


def test_hold_weight_keeps_a_pair_level():
    """Two UAVs: Σ T² alone tilts the pair until one carries the payload (a lower Σ T²);
    the hold term keeps the outdoor formation level, the tensions shared."""
    from tetherlab.scenario import plan_scenario

    cfg = load_config(Path(__file__).parents[1] / "configs" / "outdoor.toml")
    # the first 20 s of the plan: the free pair has tilted by then (43.7° off at 20 s)
    cfg = cfg.with_scenario(plan=cfg.scenario.plan.model_copy(update={"duration_s": 20.0}))
    held = plan_scenario(cfg)
    loose = cfg.scenario.formation.model_copy(update={"hold_weight": 0.0})
    free = plan_scenario(cfg.with_scenario(formation=loose))

    def inclination(p):
        return np.degrees(np.arccos(p.directions[..., 2]))

    assert np.abs(inclination(held) - 48.59).max() < 1.0  # pulled down to β, level
    assert np.abs(inclination(free) - 48.59).max() > 30.0
    assert held.tension_n.min() > 0.8 * held.tension_n.max()  # shared
    assert (free.tension_n**2).sum(axis=1).mean() < (held.tension_n**2).sum(axis=1).mean()


def test_the_plan_s_cubic_is_scipy_s_spline_between_and_beyond_the_samples():
    """A plan keeps q_i(t) as its values and slopes at the samples (model/spline.py); the
    cubics they give must be scipy's not-a-knot spline's, with its first two derivatives,
    between samples of uneven spacing and past both ends."""
    from scipy.interpolate import CubicSpline

    from tetherlab.model.spline import HermiteCubic

    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.005, 0.02, 60))
    y = rng.normal(size=(60, 4, 3))
    fit = CubicSpline(t, y, axis=0)
    cubic = HermiteCubic(t, y, fit(t, 1))
    at = np.concatenate([rng.uniform(t[0] - 0.01, t[-1] + 0.01, 500), t])
    for nu in (0, 1, 2):
        want = fit(at, nu)
        assert np.allclose(cubic(at, nu), want, rtol=1e-9, atol=1e-9 * np.abs(want).max()), nu
        assert np.allclose(cubic(at[3], nu), want[3], rtol=1e-9, atol=1e-9 * np.abs(want).max())
    with pytest.raises(ValueError, match="derivative order 3"):
        cubic(t[1], 3)
    # one time, all three at once (an agent's tick): the three calls' numbers, bit for bit,
    # so that a run's report does not depend on which way its reference was sampled
    for x in at[::5]:
        for nu, got in enumerate(cubic.at(x)):
            assert np.array_equal(got, cubic(x, nu)), (x, nu)
        # and one UAV's row of it, in Python floats (an agent's own reference)
        whole = cubic.at(x)
        for i in range(4):
            for nu, got in enumerate(cubic.row_at(x, i)):
                assert np.array_equal(np.array(got), whole[nu][i]), (x, i, nu)
