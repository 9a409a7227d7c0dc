"""World physics against physics: statics, a pendulum, energy, constraints, slack, ballistics."""

import numpy as np
import pytest

from tetherlab.model.formation import tether_directions
from tetherlab.model.tension import GRAVITY_M_S2
from tetherlab.world.physics import Physics, make_params, make_state
from tetherlab.world.scripted import TrackingController

G = GRAVITY_M_S2
SIM_UAV = dict(
    uav_mass_kg=1.0,
    thrust_max_n=20.0,
    inertia_kg_m2=[3.32e-3, 3.32e-3, 5e-3],
    arm_length_m=[0.106, 0.106],
)


def formation(n, incl_deg, mp=0.5, **kw):
    p = make_params(n, **SIM_UAV, tether_length_m=1.0, payload_mass_kg=mp, **kw)
    q = tether_directions(np.full(n, np.radians(incl_deg)), np.linspace(0, 2 * np.pi, n + 1)[:-1])
    rp = np.array([0.0, 0.0, 3.0])
    return p, make_state(p, rp + q, rp)


@pytest.mark.parametrize(("n", "incl"), [(3, 20.0), (3, 35.26), (4, 45.0), (6, 30.0)])
def test_static_hover_tensions(n, incl):
    p, s = formation(n, incl, ground=False)
    phys = Physics(p, s)
    cmd = phys.hover_command()
    for _ in range(1000):  # 1 s, open loop at the equilibrium's rotor speeds
        out = phys.step(cmd)
    expect = 0.5 * G / (n * np.cos(np.radians(incl)))
    np.testing.assert_allclose(out.tension_n, expect, rtol=0.005)
    assert np.abs(s.payload_pos_m - [0, 0, 3.0]).max() < 1e-3


def pendulum(amplitude_deg, length=1.0, baumgarte=True, integrator="rk4"):
    # "UAV" 1 is an anchor held still (fixed), the payload swings below it on the tether.
    p = make_params(
        1,
        **SIM_UAV,
        tether_length_m=length,
        payload_mass_kg=0.5,
        ground=False,
        fixed=1.0,
        baumgarte=baumgarte,
        integrator=integrator,
    )
    a = np.radians(amplitude_deg)
    anchor = np.array([0.0, 0.0, 2.0])
    s = make_state(
        p,
        anchor[None, :],
        anchor + length * np.array([np.sin(a), 0, -np.cos(a)]),
        engaged=np.array([True]),
        hover_payload=False,
    )
    return p, s


def test_pendulum_period():
    L = 1.0
    p, s = pendulum(5.0, L)
    phys = Physics(p, s)
    cmd = np.zeros((1, 4))
    xs = []
    for _ in range(10_000):  # 10 s
        phys.step(cmd)
        xs.append(s.payload_pos_m[0])
    xs = np.array(xs)
    t = (np.arange(xs.size) + 1) * p.dt_s
    k = np.flatnonzero((xs[:-1] > 0) & (xs[1:] <= 0))  # downward zero crossings
    tc = t[k] + xs[k] / (xs[k] - xs[k + 1]) * p.dt_s
    period = np.mean(np.diff(tc))
    assert period == pytest.approx(2 * np.pi * np.sqrt(L / G), rel=0.01)
    # and with the finite-amplitude correction (1 + θ0²/16) it is closer still
    assert period == pytest.approx(
        2 * np.pi * np.sqrt(L / G) * (1 + np.radians(5) ** 2 / 16), rel=1e-3
    )


def test_pendulum_energy_conserved():
    p, s = pendulum(5.0)
    phys = Physics(p, s)
    cmd = np.zeros((1, 4))
    z_low = 2.0 - 1.0

    def energy():
        v = s.payload_vel_m_s
        return 0.5 * 0.5 * v @ v + 0.5 * G * (s.payload_pos_m[2] - z_low)

    e0 = energy()
    es = []
    for _ in range(10_000):
        phys.step(cmd)
        es.append(energy())
    # 0.1 % of the swing's own energy (measured from the lowest point), not of m g z.
    assert np.max(np.abs(np.array(es) - e0)) < 1e-3 * e0


def manoeuvre(baumgarte: bool, integrator: str, seconds: float):
    p, s = formation(3, 35.26, ground=False, baumgarte=baumgarte, integrator=integrator)
    phys = Physics(p, s)
    ctl = TrackingController(p)
    start = s.uav_pos_m.copy()
    tension = np.full(3, 0.5 * G / (3 * np.cos(np.radians(35.26))))
    worst = 0.0
    errs = []
    for k in range(int(seconds * 1000)):
        t = k * p.dt_s
        if k % 2 == 0:  # 500 Hz control
            # 1 - cos from rest: no step in the reference's velocity, a gentle one in acceleration
            a, w = np.array([1.5, 1.0, 0.3]), np.array([0.5, 0.25, 0.5])
            off = a * (1 - np.cos(w * t))
            vel = np.broadcast_to(a * w * np.sin(w * t), (3, 3))
            acc = np.broadcast_to(a * w * w * np.cos(w * t), (3, 3))
            cmd = ctl.command(s, tension, start + off, vel, acc)
        out = phys.step(cmd)
        tension = out.tension_n
        err = np.abs(np.linalg.norm(s.uav_pos_m - s.payload_pos_m, axis=1) - 1.0).max()
        worst = max(worst, err)
        errs.append(err)
        assert s.engaged.all()  # taut throughout: this is about drift, not slack
    return worst, np.array(errs)


@pytest.fixture(scope="module")
def drift_runs():
    return {b: manoeuvre(b, "rk4", 30.0) for b in (True, False)}


def test_constraint_drift_bounded_with_baumgarte(drift_runs):
    worst, errs = drift_runs[True]
    assert worst < 1e-4
    assert errs[-1000:].mean() < 3 * errs[1000:2000].mean() + 1e-14  # no growth


def test_constraint_drifts_without_baumgarte(drift_runs):
    # RK4 at 1 kHz on Udwadia-Kalaba (exact at the acceleration level) drifts very slowly, but
    # it drifts: without Baumgarte the error grows secularly over the 30 s; with it, it stays
    # at the rounding floor.
    off, errs = drift_runs[False]
    assert errs[-1000:].mean() > 10 * errs[1000:2000].mean()
    assert off > 20 * drift_runs[True][0]


def lift_rig():
    p = make_params(3, **SIM_UAV, tether_length_m=1.0, payload_mass_kg=0.5, ground=True)
    q = tether_directions(np.full(3, np.radians(30.0)), np.radians([0.0, 120.0, 240.0]))
    rp = np.array([0.0, 0.0, 0.0])  # payload resting on the ground
    s = make_state(
        p, rp + q * np.array([1, 1, 1.0]), rp, hover_payload=False, engaged=np.ones(3, bool)
    )
    return p, s, q


def test_slack_on_descent_then_retaut_and_lift_off():
    p, s, q = lift_rig()
    phys = Physics(p, s)
    ctl = TrackingController(p)
    start = s.uav_pos_m.copy()
    tension = np.zeros(3)
    events = []
    lifted = False
    tensions_low = []
    for k in range(8000):
        t = k * p.dt_s
        # descend 0.4 m over 2 s, hold, then climb to 1.5 m above the start
        dz = -0.4 * min(t / 2, 1.0) if t < 3.0 else -0.4 + 1.9 * min((t - 3.0) / 3.0, 1.0)
        ref = start + np.array([0, 0, dz])
        if k % 2 == 0:
            cmd = ctl.command(s, tension, ref)
        out = phys.step(cmd)
        tension = out.tension_n
        for i in np.flatnonzero(out.slackened):
            events.append((t, "slack", i))
        for i in np.flatnonzero(out.tautened):
            events.append((t, "taut", i))
        if 1.5 < t < 3.0:
            tensions_low.append(out.tension_n.copy())
        if t > 3.0 and s.payload_pos_m[2] > 0.3:
            lifted = True
    assert {e[2] for e in events if e[1] == "slack" and e[0] < 2.0} == {0, 1, 2}
    assert np.all(np.array(tensions_low) == 0.0)  # exactly zero while slack
    assert {e[2] for e in events if e[1] == "taut" and e[0] > 3.0} == {0, 1, 2}
    assert lifted and s.engaged.all()
    # hanging under the formation again, at the static tension
    np.testing.assert_allclose(tension, 0.5 * G / (3 * np.cos(np.radians(30.0))), rtol=0.02)


def test_payload_thrown_up_flies_ballistic_until_taut():
    p, s = formation(3, 30.0, ground=False)
    phys = Physics(p, s)
    ctl = TrackingController(p)
    hold = s.uav_pos_m.copy()
    v0 = np.array([0.3, -0.2, 4.0])  # far faster than the UAVs, who hold still
    s.payload_vel_m_s[:] = v0
    r0 = s.payload_pos_m.copy()
    tension = np.zeros(3)
    slack_seen = False
    for k in range(1, 3000):
        cmd = ctl.command(s, tension, hold)
        out = phys.step(cmd)
        tension = out.tension_n
        t = k * p.dt_s
        if not s.engaged.any():
            slack_seen = True
            expect = r0 + v0 * t + 0.5 * np.array([0, 0, -G]) * t * t
            np.testing.assert_allclose(s.payload_pos_m, expect, atol=1e-6)
            assert np.all(out.tension_n == 0.0)
        if slack_seen and out.tautened.any():
            break
    else:
        pytest.fail("the tethers never re-tautened")
    assert slack_seen and t > 0.5  # up about 0.8 m and back down to length: a long free arc
    # the inelastic jerk: after it, no tether is separating
    d = s.uav_pos_m - s.payload_pos_m
    qv = d / np.linalg.norm(d, axis=1, keepdims=True)
    rel = np.einsum("ni,ni->n", qv, s.uav_vel_m_s - s.payload_vel_m_s)
    assert np.all(rel[s.engaged] <= 1e-9)


def test_landed_uav_settles_level_on_ground():
    from tetherlab.model.frames import quat_from_euler

    p = make_params(1, **SIM_UAV, tether_length_m=1.0, payload_mass_kg=0.5, ground=True)
    s = make_state(
        p,
        [[0.0, 0.0, 0.1]],
        [3.0, 0.0, 0.0],
        hover_payload=False,
        uav_quat=quat_from_euler(0.2, -0.15, 0.5)[None, :],
        engaged=np.zeros(1, bool),
    )
    phys = Physics(p, s)
    for _ in range(3000):
        phys.step(np.zeros((1, 4)))
    w, x, y, z = s.uav_quat[0]
    assert 2 * np.hypot(x * w + y * z, y * w - x * z) < 1e-3  # tilt angle ~ 0
    assert s.uav_pos_m[0, 2] == pytest.approx(0.1 - G / (2 * np.pi * 30) ** 2, abs=1e-4)


def hanging(force=None, wind=None, drag_area=0.0, seconds=20.0):
    """A payload on a fixed anchor, pushed by a steady force or wind until it settles."""
    p = make_params(
        1,
        **SIM_UAV,
        tether_length_m=1.0,
        payload_mass_kg=0.5,
        ground=False,
        fixed=1.0,
        payload_drag_area_m2=drag_area,
    )
    anchor = np.array([0.0, 0.0, 2.0])
    s = make_state(
        p, anchor[None, :], anchor - [0, 0, 1.0], engaged=np.array([True]), hover_payload=False
    )
    phys = Physics(p, s)
    f = np.zeros((2, 3))
    if force is not None:
        f[1] = force
    for k in range(int(seconds * 1000)):
        # velocity damping on the payload lets it settle; the last tenth runs undamped
        g = f.copy()
        if k < seconds * 900:
            g[1] -= 0.5 * s.payload_vel_m_s
        phys.step(np.zeros((1, 4)), wind, g)
    d = s.payload_pos_m - anchor
    return np.degrees(np.arctan2(d[0], -d[2]))


def test_external_force_tilts_the_pendulum():
    # static balance: tan φ = F / (m g)
    angle = hanging(force=[1.0, 0.0, 0.0])
    assert angle == pytest.approx(np.degrees(np.arctan(1.0 / (0.5 * G))), abs=0.05)


def test_steady_wind_drag_tilts_the_pendulum():
    cda, v, rho = 0.02, 8.0, 1.225
    angle = hanging(wind=np.array([v, 0.0, 0.0]), drag_area=cda)
    drag = 0.5 * rho * cda * v * v
    assert angle == pytest.approx(np.degrees(np.arctan(drag / (0.5 * G))), abs=0.05)


def test_rotor_lag_and_torque_signs():
    from tetherlab.world import kernels as ph

    p = make_params(1, **SIM_UAV, tether_length_m=1.0, payload_mass_kg=0.5, ground=False)
    hover_t = G / 4
    for axis in range(3):
        s = make_state(p, [[0.0, 0.0, 5.0]], [10.0, 0.0, 0.0], engaged=np.zeros(1, bool))
        phys = Physics(p, s)
        torque = np.zeros((1, 3))
        torque[0, axis] = 0.01
        cmd = np.zeros((1, 4))
        wrench = np.array([[4 * hover_t, *torque[0]]])
        ph.mix_into(wrench, np.zeros(1, np.int64), 1, p.mix_inv, p.rotor_thrust_max_n, cmd)
        for _ in range(30):
            phys.step(cmd)
        w = s.uav_omega_rad_s[0]
        assert w[axis] > 0 and np.all(np.abs(np.delete(w, axis)) < 1e-3 * abs(w[axis]))
    # ArduPilot quad-X: motor 1 is front-right and spins CCW, so alone it rolls the UAV left
    # (-x), pitches it nose up (-y) and yaws it clockwise seen from above (-z).
    B = ph.mixer(0.106, 0.106, 0.016)
    assert B[1, 0] < 0 and B[2, 0] < 0 and B[3, 0] < 0
    # First-order lag: after one time constant the rotor is 63 % of the way.
    s = make_state(
        p, [[0.0, 0.0, 5.0]], [10.0, 0.0, 0.0], engaged=np.zeros(1, bool), hover_payload=False
    )
    s.rotor_speed[:] = 0.0
    phys = Physics(p, s)
    for _ in range(20):  # 20 ms = the profile's default time constant
        phys.step(np.ones((1, 4)))
    assert s.rotor_speed[0, 0] == pytest.approx(1 - np.exp(-1), abs=0.01)


@pytest.mark.parametrize("seed", [0, 2, 5])
def test_random_rotor_commands_crash_and_come_to_rest_without_blowing_up(seed):
    """Issue 16's lost world: commands that arrive late or wrong (an autopilot that skips
    clocks) flew UAVs into the ground at ~8 m/s; the levelling torque's rate damping, scaled
    by the impact's hundreds of weights, was beyond RK4's stability and the rates overflowed
    (ZeroDivisionError in the kernel). Random rotor speeds, then motors off: every body must
    stay finite and come to rest on the ground, the payload at its static penetration g/ω²."""
    from tetherlab.scenario import load_config
    from tetherlab.world.physics import initial_state, params_from_config

    cfg = load_config("configs/simulation.toml")
    p = params_from_config(cfg)
    phys = Physics(p, initial_state(cfg, p))
    rng = np.random.default_rng(seed)
    cmd = phys.hover_command()
    for k in range(2000):  # 2 s at 1 kHz: tumbling, slack and taut tethers, hard landings
        if k % 5 == 0:
            cmd = [rng.uniform(0, 1, cmd.shape), np.zeros_like(cmd), np.ones_like(cmd), cmd][
                rng.integers(4)
            ]
        phys.step(cmd)
        assert np.all(np.isfinite(phys.state.y)), k
    for _ in range(4000):  # motors off: everything falls and settles
        phys.step(np.zeros_like(cmd))
    s = phys.state
    assert np.all(np.isfinite(s.y))
    ground = cfg.scenario.world.ground
    w = 2 * np.pi * ground.contact_frequency_hz
    assert s.payload_pos_m[2] == pytest.approx(ground.height_m - G / w**2, abs=2e-5)
    assert np.abs(s.payload_vel_m_s).max() < 1e-3 and np.abs(s.uav_vel_m_s).max() < 1e-2


@pytest.mark.parametrize(("rate_hz", "holds"), [(20, False), (50, False), (190, True)])
def test_a_physics_rate_too_low_for_the_ground_contact_is_refused(rate_hz, holds):
    """Issue 13: physics_rate_hz was accepted down to 10 Hz. A landed UAV on the 30 Hz
    ground contact (ω = 188.5 1/s) is thrown up below RK4's stability (ω dt ≈ 2.8) and
    sits at its static sag m g / k from ω dt ≤ 1: the loader refuses rates below that,
    naming the contact."""
    from pathlib import Path

    from tetherlab.scenario import ConfigError, load_config

    p = make_params(
        1, **SIM_UAV, tether_length_m=1.0, payload_mass_kg=0.5, ground=True, dt_s=1.0 / rate_hz
    )
    s = make_state(
        p, [[0.0, 0.0, 0.1]], [3.0, 0.0, 0.0], hover_payload=False, engaged=np.zeros(1, bool)
    )
    phys = Physics(p, s)
    with np.errstate(all="ignore"):
        for _ in range(3 * rate_hz):
            phys.step(np.zeros((1, 4)))
    sag_z = 0.1 - G / (2 * np.pi * 30) ** 2
    assert (abs(s.uav_pos_m[0, 2] - sag_z) < 1e-5) == holds
    single = Path(__file__).parents[1] / "configs" / "single.toml"
    rates = {
        "world.physics_rate_hz": rate_hz,
        "world.control_rate_hz": rate_hz,
        "world.truth_rate_hz": min(rate_hz, 100),
        "sensors.imu_rate_hz": rate_hz,
    }
    if holds:
        load_config(single, rates)
    else:
        with pytest.raises(ConfigError, match=rf"physics_rate_hz' = {rate_hz}: below 189 Hz"):
            load_config(single, rates)


def test_a_snatch_impulse_balances_the_payload_s_momentum():
    """Issue 13: a slack tether going taut is an inelastic impulse J along it, which was
    never recorded. A payload falls 0.1 m below a fixed anchor until its tether is at full
    length: over that step m_p Δv = -m_p g dt ẑ + J q (nothing else acts on a slack
    payload), the recorded impulse is that J, and the payload no longer moves along q."""
    p = make_params(1, **SIM_UAV, tether_length_m=1.0, payload_mass_kg=0.5, ground=False, fixed=1.0)
    anchor = np.array([0.0, 0.0, 2.0])
    s = make_state(
        p, anchor[None, :], anchor - [0, 0, 0.9], engaged=np.array([False]), hover_payload=False
    )
    phys = Physics(p, s)
    for _ in range(1000):
        v0 = s.payload_vel_m_s.copy()
        out = phys.step(np.zeros((1, 4)))
        if out.tautened[0]:
            break
    else:
        raise AssertionError("the tether never went taut")
    j = out.impulse_n_s[0]
    q = (anchor - s.payload_pos_m) / np.linalg.norm(anchor - s.payload_pos_m)
    momentum = 0.5 * (s.payload_vel_m_s - v0) + 0.5 * G * p.dt_s * np.array([0.0, 0.0, 1.0])
    assert j == pytest.approx(float(momentum @ q), rel=1e-9)
    assert j == pytest.approx(0.5 * np.sqrt(2 * G * 0.1), rel=0.02)  # m_p v after 0.1 m
    assert abs(s.payload_vel_m_s @ q) < 1e-9  # inelastic: no speed left along the tether
    later = phys.step(np.zeros((1, 4)))
    assert later.impulse_n_s[0] == 0.0  # one impulse per engagement


def _enumerated_lcp(K, q):
    """Every taut set tried: the μ ≥ 0 with w = K μ + q ≥ 0 and μ·w = 0 (unique for K > 0)."""
    import itertools

    n = len(q)
    found = []
    for r in range(n + 1):
        for S in itertools.combinations(range(n), r):
            mu = np.zeros(n)
            if S:
                S = list(S)
                mu[S] = np.linalg.solve(K[np.ix_(S, S)], -q[S])
            w = K @ mu + q
            if np.all(mu >= -1e-9) and np.all(w >= -1e-9):
                found.append(mu)
    return found


def test_the_tethers_systems_are_solved_as_lapack_solves_them():
    """kernels.solve_in_place (a written-out Cholesky) against numpy's LAPACK solve, on
    symmetric positive definite systems of one to 64 rows, Delassus-like (a rank-3 part from
    the payload plus each body's own inverse mass) and badly scaled ones."""
    from tetherlab.world.kernels import solve_in_place

    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 4, 7, 16, 64):
        d = rng.normal(size=(n, 3))
        for diag in (rng.uniform(0.5, 2.0, n), rng.uniform(1e-4, 1e4, n)):
            a = 4.0 * d @ d.T / 0.5 + np.diag(diag)
            b = rng.normal(size=n)
            x = b.copy()
            solve_in_place(a.copy(), x)
            np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(a @ x, b, rtol=1e-9, atol=1e-9)


def test_the_taut_set_is_the_exact_complementarity_solution():
    """Issue 13: the unilateral tethers' tensions against enumeration of every taut set, on
    random states of 2-6 tethers (random geometry, masses and free accelerations, K = A M⁻¹
    Aᵀ assembled here in numpy as eq. 30 gives it). The greedy rule that it replaced (drop
    the most pushing tether, never re-add one) gets 11 of these 3,000 states wrong (the
    issue found 1 in 20,000 of the world's own); every state has one solution, and it is
    found."""
    from tetherlab.world.kernels import solve_unilateral

    rng = np.random.default_rng(13)
    greedy_wrong = 0
    for _ in range(3000):
        n = int(rng.integers(2, 7))
        m_uav, m_p = rng.uniform(0.5, 5.0, n), rng.uniform(0.2, 2.0)
        r = rng.normal(size=(n, 3))
        r[:, 2] = np.abs(r[:, 2]) + 0.2  # UAVs above the payload
        r /= np.linalg.norm(r, axis=1)[:, None] / rng.uniform(0.5, 10.0, n)[:, None]
        # constraint c_i = |r_i - r_p|^2 - L^2: A's row i is 2 (r_i - r_p) on UAV i, minus it
        # on the payload
        A = np.zeros((n, 3 * n + 3))
        for i in range(n):
            A[i, 3 * i : 3 * i + 3] = 2 * r[i]
            A[i, 3 * n :] = -2 * r[i]
        minv = np.concatenate([np.repeat(1 / m_uav, 3), np.full(3, 1 / m_p)])
        K = (A * minv) @ A.T
        q = rng.normal(scale=20.0, size=n)  # b - A a_free: free motion stretching or not
        expected = _enumerated_lcp(K, q)
        assert len(expected) == 1
        taut = np.ones(n, dtype=bool)
        mu = solve_unilateral(K, q, taut)
        assert mu == pytest.approx(expected[0], abs=1e-8 * (1 + np.abs(expected[0]).max()))
        differ = taut ^ (expected[0] > 1e-9)  # only where a tension is 0 either way
        assert np.all(np.abs(mu[differ]) < 1e-9)
        # the rule it replaced, for the record of why
        act = np.ones(n, dtype=bool)
        for _ in range(n + 1):
            S = np.flatnonzero(act)
            if not len(S):
                break
            sol = np.linalg.solve(K[np.ix_(S, S)], -q[S])
            if sol.min() >= 0:
                break
            act[S[np.argmin(sol)]] = False
        g = np.zeros(n)
        if act.any():
            g[act] = np.linalg.solve(K[np.ix_(act, act)], -q[act])
        greedy_wrong += not np.allclose(g, expected[0], atol=1e-8)
    assert greedy_wrong > 0  # the random states include ones the old rule got wrong


def test_steps_held_in_one_call_are_the_single_steps_and_stop_at_a_change():
    """The world steps between its outputs in one compiled call (Physics.step with steps=k):
    bit for bit the k single steps, and it returns right after a step in which a tether
    went slack or taut, with that step's flags."""
    p, s = formation(3, 30.0, ground=False)
    s.payload_vel_m_s[:] = [0.3, -0.2, 4.0]  # thrown up: slack, then taut again
    one, held = Physics(p, s.copy()), Physics(p, s.copy())
    cmd = one.hover_command()
    wind = np.array([1.0, -0.5, 0.2])
    changes_seen = 0
    while one.step_count < 2000:
        out = held.step(cmd, wind, steps=7)
        flags = (out.slackened.copy(), out.tautened.copy(), out.tension_n.copy())
        for _ in range(held.steps_done):
            single = one.step(cmd, wind)
        assert one.step_count == held.step_count
        np.testing.assert_array_equal(held.state.y, one.state.y)
        np.testing.assert_array_equal(flags[0], single.slackened)
        np.testing.assert_array_equal(flags[1], single.tautened)
        np.testing.assert_array_equal(flags[2], single.tension_n)
        assert single.changes == out.changes
        if out.changes:
            changes_seen += 1
        else:
            assert held.steps_done == 7  # no early return without a change
    assert changes_seen >= 2  # went slack, and taut again


def test_the_derivative_at_the_end_of_held_steps_is_evaluate_s_there():
    """Physics.step(..., evaluate_end=True), which the world asks for when an IMU samples
    where the steps end: its `evaluated` is what `evaluate` gives at the state the steps
    ended in, bit for bit, through slack and taut tethers; none after a call that a change
    ended early (the IMU is not due there) or that was not asked."""
    # the payload's drag and a push on UAV 2: every input of the derivative counts
    p, s = formation(3, 30.0, ground=False, payload_drag_area_m2=0.05)
    s.payload_vel_m_s[:] = [0.3, -0.2, 4.0]  # thrown up: slack, then taut again
    held, ref = Physics(p, s.copy()), Physics(p, s.copy())
    cmd = held.hover_command()
    wind = np.array([1.0, -0.5, 0.2])
    force = np.zeros((4, 3))
    force[1] = [0.4, 0.0, -0.3]
    compared = early = 0
    while held.step_count < 2000:
        held.step(cmd, wind, force, steps=7, evaluate_end=True)
        ref.state.y[:], ref.state.engaged[:] = held.state.y, held.state.engaged
        if held.steps_done < 7:
            assert held.evaluated is None
            early += 1
            continue
        want = ref.evaluate(cmd, wind, force)
        got = held.evaluated
        for name in ("tension_n", "accel_m_s2", "contact_n"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
        compared += 1
    held.step(cmd, wind, force, steps=3)
    assert held.evaluated is None
    assert early >= 2 and compared > 200


def test_rotor_drag_carries_a_hovering_uav_downwind_at_its_rate():
    """Rotor drag (`rotor_drag_per_s` k: blade flapping and induced drag, linear in the air
    velocity in the rotor plane): a level UAV at hover thrust in a steady wind w, body drag
    off, obeys v' = k (w - v): v(t) = w (1 - e^(-k t)), its terminal velocity the wind's.
    Along the rotor axis there is none: a vertical wind leaves it where it is."""
    k, w = 0.15, np.array([3.0, -1.0, 0.0])
    p = make_params(
        1, **SIM_UAV, tether_length_m=1e9, payload_mass_kg=0.5, rotor_drag_per_s=k, ground=False
    )
    s = make_state(p, [[0.0, 0.0, 10.0]], [0.0, 0.0, 0.0], engaged=np.array([False]))
    phys = Physics(p, s)
    cmd = phys.hover_command()
    wind = np.array([w, np.zeros(3)])
    for t_end in (2.0, 6.0):
        while phys.step_count * p.dt_s < t_end - 1e-9:
            phys.step(cmd, wind)
        expected = w * (1 - np.exp(-k * t_end))
        np.testing.assert_allclose(s.uav_vel_m_s[0], expected, atol=2e-4)
    assert abs(s.uav_vel_m_s[0, 2]) < 1e-9  # hover thrust holds the height
    up = make_params(
        1, **SIM_UAV, tether_length_m=1e9, payload_mass_kg=0.5, rotor_drag_per_s=k, ground=False
    )
    s_up = make_state(up, [[0.0, 0.0, 10.0]], [0.0, 0.0, 0.0], engaged=np.array([False]))
    still = Physics(up, s_up)
    for _ in range(2000):
        still.step(still.hover_command(), np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 0.0]]))
    assert np.abs(s_up.uav_vel_m_s[0]).max() < 1e-9
