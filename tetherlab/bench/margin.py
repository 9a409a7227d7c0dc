"""Capacity margin: the zonotope facet method against brute-force hull enumeration."""

from __future__ import annotations

import sys
import time

import numpy as np

from ..model.formation import analyze_formation
from ..model.tension import GRAVITY_M_S2, tension_max
from ..model.wrench import capacity_margin_by_hull

DESCRIPTION = "capacity margin time for N = 3..16 (ms), facet method vs 2^N hull"
HULL_BUDGET_S = 3.0  # stop the hull once one evaluation takes longer than this


def _formation(n: int, rng) -> np.ndarray:
    incl = rng.uniform(np.radians(10), np.radians(60), n)
    az = rng.uniform(0, 2 * np.pi, n)
    return np.stack([np.sin(incl) * np.cos(az), np.sin(incl) * np.sin(az), np.cos(incl)], 1)


def _best_of(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(repeats):
            fn()
        best = min(best, (time.perf_counter() - t) / repeats)
    return best * 1e3


def run() -> dict:
    rng = np.random.default_rng(7)
    margin_ms, hull_ms = {}, {}
    hull_on = True
    for n in range(3, 17):  # warm-up: first calls pay for imports and caches
        analyze_formation(_formation(n, rng), 1.0, 20.0, 0.2 * n, 0.5)
    for n in range(3, 17):
        q = _formation(n, rng)
        mp = 0.2 * n
        margin_ms[str(n)] = round(
            _best_of(lambda q=q, mp=mp: analyze_formation(q, 1.0, 20.0, mp, 0.5), 200), 4
        )
        if hull_on:
            t_max = tension_max(q, 1.0, 20.0)
            w = np.array([0.0, 0.0, mp * GRAVITY_M_S2])
            ms = _best_of(
                lambda q=q, t_max=t_max, w=w: capacity_margin_by_hull(q, 0.5, t_max, w), 1
            )
            hull_ms[str(n)] = round(ms, 4)
            hull_on = ms < HULL_BUDGET_S * 1e3 / 4  # the next N costs at least twice as much
        print(
            f"N={n:2d} margin {margin_ms[str(n)]:.4f} ms  hull {hull_ms.get(str(n), '-')} ms",
            file=sys.stderr,
        )
    return {"margin_ms": margin_ms, "hull_ms": hull_ms}
