"""Wrench set and capacity margin against brute force (eq. 14's hull) and LP membership."""

from itertools import product

import numpy as np
import pytest
from scipy.optimize import linprog

from tetherlab.model.formation import analyze_formation, tether_directions
from tetherlab.model.tension import tension_max
from tetherlab.model.wrench import (
    capacity_margin,
    capacity_margin_by_hull,
    max_accel_along,
    wrench_set,
)


def random_formation(rng, n, d):
    if d == 2:
        th = rng.uniform(-1.3, 1.3, n)
        return np.stack([np.sin(th), np.cos(th)], axis=1)
    incl = rng.uniform(0.05, 1.3, n)
    az = rng.uniform(-np.pi, np.pi, n)
    return tether_directions(incl, az)


def in_set_by_lp(q, t_min, t_max, point) -> bool:
    """Is point = q^T T for some T in the box? An independent feasibility LP."""
    res = linprog(
        np.zeros(q.shape[0]),
        A_eq=q.T,
        b_eq=point,
        bounds=list(zip(t_min, t_max, strict=True)),
        method="highs",
    )
    return res.status == 0


@pytest.mark.parametrize(("n", "d"), [(n, d) for d in (2, 3) for n in range(2, 8) if n >= d])
def test_margin_matches_brute_force_hull(n, d):
    rng = np.random.default_rng(100 * n + d)
    for _ in range(8):
        q = random_formation(rng, n, d)
        t_min = rng.uniform(0.0, 1.0, n)
        t_max = t_min + rng.uniform(0.5, 12.0, n)
        z = wrench_set(q, t_min, t_max)
        for _ in range(5):
            p = q.T @ rng.uniform(t_min - 3, t_max + 3)
            assert capacity_margin(z, p) == pytest.approx(
                capacity_margin_by_hull(q, t_min, t_max, p), abs=1e-7
            )


@pytest.mark.parametrize("d", [2, 3])
def test_margin_sign_agrees_with_membership(d):
    rng = np.random.default_rng(11 + d)
    checked = {True: 0, False: 0}
    for _ in range(40):
        n = int(rng.integers(d, 8))
        q = random_formation(rng, n, d)
        t_min = rng.uniform(0.0, 1.0, n)
        t_max = t_min + rng.uniform(0.5, 10.0, n)
        z = wrench_set(q, t_min, t_max)
        for _ in range(10):
            p = q.T @ rng.uniform(t_min - 4, t_max + 4)
            m = capacity_margin(z, p)
            if abs(m) < 1e-6:
                continue
            inside = in_set_by_lp(q, t_min, t_max, p)
            assert (m > 0) == inside
            checked[inside] += 1
    assert checked[True] > 20 and checked[False] > 20


def test_facet_counts():
    rng = np.random.default_rng(2)
    for n in range(3, 9):
        q = random_formation(rng, n, 3)
        assert wrench_set(q, 0.0, 10.0).n_facets == 2 * n * (n - 1) // 2
        q2 = random_formation(rng, n, 2)
        assert wrench_set(q2, 0.0, 10.0).n_facets == 2 * n


def test_coplanar_generators_merge_into_one_facet():
    # Three tethers in the x-z plane plus one out of it: the three in-plane pairs share a
    # normal, so that facet pair is counted once: 2 * (C(4,2) - 2) = 8 facets.
    q = np.array([[0.5, 0, 0.866], [-0.5, 0, 0.866], [0, 0, 1.0], [0, 0.6, 0.8]])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    z = wrench_set(q, 0.0, 5.0)
    assert z.n_facets == 8
    p = q.T @ np.array([2.0, 1.0, 3.0, 2.5])
    assert capacity_margin(z, p) == pytest.approx(capacity_margin_by_hull(q, 0, 5, p), abs=1e-9)


def test_square_case_matches_paper_eq17():
    # For N = d the paper's pseudo-inverse form (eqs. 16-18) is exact: compare with it.
    rng = np.random.default_rng(8)
    for _ in range(10):
        q = random_formation(rng, 3, 3)
        t_min = rng.uniform(0, 1, 3)
        dt = rng.uniform(1, 10, 3)
        W = q.T
        A_alpha = np.kron(np.eye(3), np.array([[1.0], [-1.0]]))
        b_alpha = np.tile([1.0, 0.0], 3)
        pinv = np.linalg.pinv(W @ np.diag(dt))
        A_w = A_alpha @ pinv
        b_w = A_alpha @ pinv @ W @ t_min + b_alpha
        p = W @ (t_min + rng.uniform(0, 1, 3) * dt)
        eq18 = np.min((b_w - A_w @ p) / np.linalg.norm(A_w, axis=1))
        assert capacity_margin(wrench_set(q, t_min, t_min + dt), p) == pytest.approx(eq18, abs=1e-9)


def test_eq17_is_wrong_for_redundant_tethers():
    # N > d: the pseudo-inverse polytope is not the wrench set (why we do not use eq. 17).
    q = tether_directions(np.radians([30, 30, 30, 30]), np.radians([0, 90, 180, 270]))
    t_min, t_max = np.zeros(4), np.full(4, 10.0)
    W = q.T
    pinv = np.linalg.pinv(W @ np.diag(t_max))
    A_w = np.kron(np.eye(4), np.array([[1.0], [-1.0]])) @ pinv
    b_w = np.tile([1.0, 0.0], 4)
    # A feasible wrench (all tethers at 10 N except one at 0) that eq. 17 calls infeasible:
    p = W @ np.array([10.0, 10.0, 10.0, 0.0])
    assert in_set_by_lp(q, t_min, t_max, p)
    assert np.any(A_w @ p > b_w + 1e-6)


def test_fewer_tethers_than_dimensions():
    q = tether_directions(np.radians([30, 30]), np.radians([0, 180]))
    z = wrench_set(q, 0.0, 10.0)
    assert z.degenerate_reason and "2 tether(s) cannot span a 3-D" in z.degenerate_reason
    assert capacity_margin(z, np.array([0, 0, 5.0])) == 0.0
    fa = analyze_formation(q, 1.0, 20.0, 0.5)
    assert fa.capacity_margin_n == 0.0 and not fa.feasible and fa.reason


def test_single_vertical_tether_planar_is_degenerate():
    fa = analyze_formation(np.array([[0.0, 0.0, 1.0]]), 1.0, 20.0, 0.5, planar=True)
    assert fa.capacity_margin_n == 0.0 and "cannot span a 2-D" in fa.reason


def test_empty_tension_space_is_reported():
    # T_min above what the UAVs can pull: no wrench set at all.
    q = tether_directions(np.radians([60, 60, 60]), np.radians([0, 120, -120]))
    fa = analyze_formation(q, 1.0, 20.0, 0.5, tension_min_n=15.0)
    assert not fa.feasible and fa.capacity_margin_n == -np.inf
    assert "tether 1" in fa.reason and "T_max" in fa.reason


def test_margin_is_largest_ball_radius():
    # eq. 21: every acceleration of magnitude γ / m_p is available, and not more.
    q = tether_directions(np.radians([40, 50, 35, 45]), np.radians([0, 100, 190, 280]))
    fa = analyze_formation(q, 1.0, 20.0, 0.8, tension_min_n=0.3)
    rng = np.random.default_rng(1)
    z, p, mp = fa.zonotope, fa.wrench_point_n, 0.8
    for _ in range(100):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        assert max_accel_along(z, p, u, mp) >= fa.max_payload_accel_m_s2 - 1e-9
        assert in_set_by_lp(
            q, fa.tension_min_n, fa.tension_max_n, p + 0.999 * fa.capacity_margin_n * u
        )
    k = int(np.argmin(z.facet_slack(p)))  # toward the nearest facet it is exactly γ / m_p
    assert max_accel_along(z, p, z.normals[k], mp) == pytest.approx(
        fa.max_payload_accel_m_s2, rel=1e-9
    )


def test_max_accel_along_by_bisection():
    q = tether_directions(np.radians([60, 60, 60]), np.radians([0, 120, -120]))
    t_max = tension_max(q, 1.0, 20.0)
    z = wrench_set(q, 0.0, t_max)
    p = np.array([0.0, 0.0, 0.5 * 9.81])
    for u in ([1.0, 0, 0], [0, 0, 1.0], [0.3, -0.5, 0.8]):
        u = np.asarray(u) / np.linalg.norm(u)
        lo, hi = 0.0, 100.0
        for _ in range(60):
            mid = (lo + hi) / 2
            lo, hi = (
                (mid, hi) if in_set_by_lp(q, np.zeros(3), t_max, p + 0.5 * mid * u) else (lo, mid)
            )
        assert max_accel_along(z, p, u, 0.5) == pytest.approx(lo, abs=1e-6)


def test_polytope_vertices_are_box_images():
    # Every facet polygon vertex must be the image of a corner of the tension box.
    from tetherlab.model.wrench import facet_polygons

    q = tether_directions(np.radians([30, 45, 50, 20]), np.radians([0, 80, 200, 300]))
    t_min, t_max = np.full(4, 0.5), np.array([8.0, 9.0, 10.0, 7.0])
    corners = np.array(
        [q.T @ (t_min + np.array(a) * (t_max - t_min)) for a in product((0, 1), repeat=4)]
    )
    for poly in facet_polygons(wrench_set(q, t_min, t_max)):
        for v in poly:
            assert np.min(np.linalg.norm(corners - v, axis=1)) < 1e-9
