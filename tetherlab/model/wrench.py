"""Available wrench set of the payload and its capacity margin (paper eqs. 13-21).

The set of eq. 13, {W T : T_min <= T <= T_max}, is a zonotope: the Minkowski sum of the N
segments [T_min,i, T_max,i] q_i. Its facets come from the (d-1)-subsets of generators: in 3-D
each pair (q_i, q_j) gives the normal q_i x q_j, in the plane each q_i gives its perpendicular.
That is 2 C(N, d-1) candidate facets, each evaluated in O(N): O(N^d) overall, exact for every N.

Why not eq. 17: A_alpha (W ΔT)^+ describes the set only when W ΔT is square and invertible
(N = d). For N > d the pseudo-inverse maps onto the N-cube's shadow, not its image, and the
inequalities it gives are neither the facets nor valid for every point of the set.

Capacity margin (eq. 18): with the ball's centre fixed at the wrench point p, the largest
radius is min_k (h_k - n_k . p) over the unit facet normals n_k with offsets h_k. Inside the
set that is the distance to the nearest facet; outside it is negative, minus the distance to
the plane of the most violated facet (a lower bound on the Euclidean distance to the set),
which is what eq. 18's LP returns there too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Generators shorter than this (N), or facet normals from nearly parallel pairs, are dropped.
_TINY = 1e-9


@dataclass(frozen=True)
class Zonotope:
    """{c + sum_i s_i g_i : -1 <= s_i <= 1} with its facets n_k . x <= h_k (n_k unit)."""

    center: np.ndarray  # (d,)
    generators: np.ndarray  # (N, d), half segments ΔT_i q_i / 2
    normals: np.ndarray  # (F, d) unit outward normals
    offsets: np.ndarray  # (F,)
    degenerate_reason: str | None = None

    @property
    def dim(self) -> int:
        return self.center.shape[0]

    @property
    def n_facets(self) -> int:
        return 0 if self.degenerate_reason else self.normals.shape[0]

    def contains(self, point: np.ndarray, tol: float = 1e-9) -> bool:
        if self.degenerate_reason:
            return False
        return bool(np.all(self.normals @ point <= self.offsets + tol))

    def facet_slack(self, point: np.ndarray) -> np.ndarray:
        """h_k - n_k . p for every facet: positive inside."""
        return self.offsets - self.normals @ np.asarray(point, dtype=float)


def _unique_directions(normals: np.ndarray) -> np.ndarray:
    """Drop normals parallel (either sign) to an earlier one: coplanar generator triples
    repeat a facet. O(F²) on the Gram matrix, cheap for the F = C(N, 2) of practical N."""
    gram = np.abs(normals @ normals.T)
    repeated = np.triu(gram > 1.0 - 1e-12, k=1).any(axis=0)
    return normals[~repeated]


def wrench_set(directions: np.ndarray, t_min_n: np.ndarray, t_max_n: np.ndarray) -> Zonotope:
    """The available wrench set (eq. 13) of tethers with unit `directions` (N, d), d = 2 or 3.

    Raises ValueError if a tether's tension interval is empty (T_max < T_min, or NaN): the
    tension space of eq. 4 is then empty and there is no wrench set.
    """
    q = np.atleast_2d(np.asarray(directions, dtype=float))
    n, d = q.shape
    if d not in (2, 3):
        raise ValueError(f"task space must be 2-D or 3-D, got {d}-D directions")
    t_min = np.broadcast_to(np.asarray(t_min_n, dtype=float), (n,))
    t_max = np.broadcast_to(np.asarray(t_max_n, dtype=float), (n,))
    bad = np.flatnonzero(~(t_max >= t_min))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"tether {i + 1}: empty tension interval, T_max = {t_max[i]:.4g} N < "
            f"T_min = {t_min[i]:.4g} N (its UAV cannot hold it)"
        )
    center = q.T @ ((t_min + t_max) / 2.0)
    gens = q * ((t_max - t_min) / 2.0)[:, None]
    lengths = np.sqrt((gens * gens).sum(axis=1))
    live = gens[lengths > _TINY]

    if d == 2:
        raw = np.stack([-live[:, 1], live[:, 0]], axis=1)
    else:
        i, j = np.triu_indices(live.shape[0], k=1)
        a, b = live[i], live[j]
        raw = np.stack(
            [
                a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
            ],
            axis=1,
        )
    norm = np.sqrt((raw * raw).sum(axis=1))
    scale = lengths.max() ** (d - 1) if live.size else 0.0
    keep = norm > 1e-10 * scale
    normals = _unique_directions(raw[keep] / norm[keep, None]) if keep.any() else raw[:0]
    dots = np.abs(normals @ live.T)  # |n . g_k|
    # Full-dimensional iff some facet normal sees some generator (else all lie in a plane,
    # or on a line, and there are no proper facets).
    if normals.shape[0] == 0 or dots.max() <= 1e-9 * lengths.max():
        rank = 0 if live.size == 0 else (1 if normals.shape[0] == 0 else d - 1)
        why = (
            f"{n} tether(s) cannot span a {d}-D task space"
            if n < d
            else f"the tethers' tension ranges span only {rank} of {d} dimensions"
        )
        return Zonotope(center, gens, np.zeros((0, d)), np.zeros(0), degenerate_reason=why)
    support = dots.sum(axis=1)
    nc = normals @ center
    all_normals = np.concatenate([normals, -normals])
    offsets = np.concatenate([nc + support, -nc + support])
    return Zonotope(center, gens, all_normals, offsets)


def capacity_margin(zono: Zonotope, wrench_point: np.ndarray) -> float:
    """Signed capacity margin γ (eq. 18) of the point w = m_p (r̈_p - g): see module doc.

    A degenerate set (N < d, or tethers not spanning the task space) has margin 0.
    """
    if zono.degenerate_reason:
        return 0.0
    return float(np.min(zono.facet_slack(wrench_point)))


def max_accel_along(
    zono: Zonotope, wrench_point: np.ndarray, direction: np.ndarray, payload_mass_kg: float
) -> float:
    """Largest extra payload acceleration s (m/s²) along unit `direction` with
    w + m_p s u still in the set: a ray cast from w to the boundary. 0 if w is outside."""
    if zono.degenerate_reason:
        return 0.0
    u = np.asarray(direction, dtype=float)
    u = u / np.linalg.norm(u)
    slack = zono.facet_slack(wrench_point)
    if np.min(slack) < 0.0:
        return 0.0
    rate = zono.normals @ u
    ahead = rate > 1e-12
    return float(np.min(slack[ahead] / rate[ahead]) / payload_mass_kg)


def facet_polygons(zono: Zonotope) -> list[np.ndarray]:
    """Vertices of each facet in order, for drawing: 3-D facets are zonogons, 2-D ones edges."""
    polys = []
    g = zono.generators[np.linalg.norm(zono.generators, axis=1) > _TINY]
    for n in zono.normals:
        proj = g @ n
        on = np.abs(proj) <= 1e-9 * max(1.0, np.abs(proj).max())
        base = zono.center + (np.sign(proj)[~on, None] * g[~on]).sum(axis=0)
        face_gens = g[on]
        if zono.dim == 2:
            seg = face_gens.sum(axis=0)
            polys.append(np.array([base - seg, base + seg]))
            continue
        # A zonogon: walk its generators sorted by angle in the facet plane.
        e1 = face_gens[0] / np.linalg.norm(face_gens[0])
        e2 = np.cross(n, e1)
        fg = np.where(
            ((face_gens @ e2) < 0)[:, None]
            | ((np.abs(face_gens @ e2) < 1e-12) & ((face_gens @ e1) < 0))[:, None],
            -face_gens,
            face_gens,
        )
        order = np.argsort(np.arctan2(fg @ e2, fg @ e1))
        fg = fg[order]
        start = base - fg.sum(axis=0)
        edges = np.concatenate([2 * fg, -2 * fg])
        pts = start + np.concatenate([[np.zeros(3)], np.cumsum(edges, axis=0)[:-1]])
        polys.append(pts)
    return polys


def capacity_margin_by_hull(directions: np.ndarray, t_min_n, t_max_n, wrench_point) -> float:
    """Reference method, exponential in N: the convex hull of the 2^N images of the tension
    box's vertices (eq. 14), then eq. 18 on the hull's facets. For tests and benchmarks."""
    from itertools import product

    from scipy.spatial import ConvexHull

    q = np.atleast_2d(np.asarray(directions, dtype=float))
    n = q.shape[0]
    t_min = np.broadcast_to(np.asarray(t_min_n, float), (n,))
    t_max = np.broadcast_to(np.asarray(t_max_n, float), (n,))
    alpha = np.array(list(product((0.0, 1.0), repeat=n)))  # (2^N, N)
    verts = (t_min + alpha * (t_max - t_min)) @ q  # (2^N, d)
    hull = ConvexHull(verts)
    normals, offsets = hull.equations[:, :-1], hull.equations[:, -1]  # n.x + off <= 0
    return float(np.min(-(normals @ np.asarray(wrench_point, float) + offsets)))
