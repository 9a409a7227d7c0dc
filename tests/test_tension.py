"""Available tension (eqs. 7-12) against values derived by hand and against each other."""

import numpy as np
import pytest

from tetherlab.model.formation import tether_directions
from tetherlab.model.tension import (
    GRAVITY_M_S2,
    tension_max,
    tension_max_worst_case,
    thrust_for_tension,
)

G = GRAVITY_M_S2


def q_at(incl_deg, azim_deg=0.0):
    return tether_directions(np.radians([incl_deg]), np.radians([azim_deg]))


def test_sixty_degree_tether_by_hand():
    # UAV balance: f² = (T sin60)² + (m g + T cos60)²  ->  T² + 9.81 T + 96.2361 - 400 = 0,
    # T = (-9.81 + sqrt(9.81² + 4 * 303.7639)) / 2 = (-9.81 + 36.21160) / 2 = 13.2008.
    assert tension_max(q_at(60), 1.0, 20.0)[0] == pytest.approx(13.2008, abs=1e-3)


def test_vertical_tether_gives_f_max_minus_weight():
    assert tension_max(q_at(0), 1.0, 20.0)[0] == pytest.approx(20.0 - 9.81, abs=1e-12)


def test_eq8_quasi_static_form_agrees_with_eq7():
    rng = np.random.default_rng(3)
    q = tether_directions(rng.uniform(0, 1.4, 50), rng.uniform(-np.pi, np.pi, 50))
    m, f = 1.3, 25.0
    g = np.array([0.0, 0.0, -G])
    eq8 = m * (q @ g) + np.sqrt(f**2 + m**2 * G**2 * (q[:, 2] ** 2 - 1.0))
    np.testing.assert_allclose(tension_max(q, m, f), eq8, rtol=1e-12)


def test_accelerating_uav_vertical_tether():
    # Climbing at 2 m/s² costs m (g + 2) of thrust before the tether gets any.
    t = tension_max(q_at(0), 1.0, 20.0, uav_accel_m_s2=np.array([0, 0, 2.0]))
    assert t[0] == pytest.approx(20.0 - (9.81 + 2.0), abs=1e-12)


def test_known_updraft_disturbance_helps_vertical_tether():
    # An updraft of 2 m/s² per unit mass (eq. 9's d_i / m_i) carries part of the weight.
    t = tension_max(q_at(0), 1.0, 20.0, disturbance_accel_m_s2=np.array([0, 0, 2.0]))
    assert t[0] == pytest.approx(20.0 - (9.81 - 2.0), abs=1e-12)


def test_full_thrust_at_t_max():
    # At T_max the UAV is exactly at f_max (eq. 5): an independent recomputation of eq. 7.
    rng = np.random.default_rng(4)
    q = tether_directions(rng.uniform(0, 1.3, 40), rng.uniform(-np.pi, np.pi, 40))
    acc = rng.normal(scale=1.5, size=(40, 3))
    t = tension_max(q, 1.0, 20.0, uav_accel_m_s2=acc)
    f = thrust_for_tension(q * t[:, None], 1.0, uav_accel_m_s2=acc)
    np.testing.assert_allclose(f, 20.0, rtol=1e-10)


def test_worst_case_bound_holds_for_every_disturbance_direction():
    rng = np.random.default_rng(5)
    d_bound = 3.0
    bound = tension_max_worst_case(1, 1.0, 20.0, d_bound)[0]
    assert bound == pytest.approx(20.0 - (9.81 + 3.0))
    for _ in range(200):
        q = q_at(rng.uniform(0, 80), rng.uniform(-180, 180))
        d = rng.normal(size=3)
        d *= d_bound / np.linalg.norm(d)
        assert tension_max(q, 1.0, 20.0, disturbance_accel_m_s2=d)[0] >= bound - 1e-9
    # ...and it is attained: vertical tether, disturbance straight down (eq. 12's extremum).
    t = tension_max(q_at(0), 1.0, 20.0, disturbance_accel_m_s2=np.array([0, 0, -d_bound]))
    assert t[0] == pytest.approx(bound, abs=1e-12)


def test_direction_the_uav_cannot_hold_is_nan():
    # Horizontal tether while climbing at 5 m/s²: 12 N cannot cancel m ||g - r̈|| = 14.81 N.
    t = tension_max(q_at(89.999), 1.0, 12.0, uav_accel_m_s2=np.array([0, 0, 5.0]))
    assert np.isnan(t[0])


def test_eq12_is_a_bound_below_the_exact_worst_case():
    """Issue 13: eq. 12 as the paper states it does not reduce to eq. 8 at d̃ = 0 (10.19 N
    against 13.20 N at 60°, 1 kg, 20 N). The exact worst case over the disturbance ball is
    eq. 8 at d̃ = 0, never above eq. 9 for any disturbance of the ball (checked against 2,000
    random ones, on the sphere and inside), within a hair of the best of them, never below
    eq. 12, and equal to it where the paper's extremum is reached (a vertical tether,
    the disturbance straight down)."""
    from tetherlab.model.tension import tension_max_exact_worst_case

    q60 = q_at(60.0)
    eq8 = tension_max(q60, 1.0, 20.0)[0]
    assert eq8 == pytest.approx(13.20, abs=0.005)
    assert tension_max_exact_worst_case(q60, 1.0, 20.0, 0.0)[0] == pytest.approx(eq8, abs=1e-9)
    assert tension_max_worst_case(1, 1.0, 20.0, 0.0)[0] == pytest.approx(10.19)
    rng = np.random.default_rng(12)
    for _ in range(20):
        q = q_at(rng.uniform(0, 75), rng.uniform(-180, 180))
        d_bound = rng.uniform(0.5, 4.0)
        exact = tension_max_exact_worst_case(q, 1.0, 20.0, d_bound)[0]
        d = rng.normal(size=(2000, 3))
        d *= d_bound / np.linalg.norm(d, axis=1)[:, None]
        d[1000:] *= rng.uniform(0, 1, (1000, 1))  # some inside the ball
        t = np.array([tension_max(q, 1.0, 20.0, disturbance_accel_m_s2=x)[0] for x in d])
        assert np.all(t >= exact - 1e-9)
        assert exact == pytest.approx(t.min(), abs=0.05)
        assert exact >= tension_max_worst_case(1, 1.0, 20.0, d_bound)[0] - 1e-9
    down = tension_max_exact_worst_case(q_at(0.0), 1.0, 20.0, 3.0)[0]
    assert down == pytest.approx(20.0 - (9.81 + 3.0), abs=1e-9)
