"""Planner throughput on the paper's figure-eight (configs/simulation.toml's formation)."""

from __future__ import annotations

import sys
import time

import numpy as np

from ..model.formation import tether_directions
from ..model.planner import FormationLimits, plan_tensions
from ..model.trajectory import Sinusoid

DESCRIPTION = "tension distribution samples per second, N = 3, paper's figure-eight"


def run() -> dict:
    n = 3
    lim = FormationLimits(
        uav_mass_kg=np.full(n, 1.0),
        thrust_max_n=np.full(n, 20.0),
        tension_min_n=np.full(n, 0.5),
        tether_length_m=np.full(n, 1.0),
        payload_mass_kg=0.5,
        min_tether_angle_rad=np.radians(60.0),
    )
    traj = Sinusoid(
        np.array([3.0, 4.2, 0.0]),
        np.array([0.1 * np.pi, 0.05 * np.pi, 0.0]),
        np.array([0.0, np.pi / 2, 0.0]),
        np.array([0.0, 0.0, -0.5]),
    )
    t = np.arange(0, 120.0 + 1e-9, 0.01)  # 120 s at 100 Hz
    q0 = tether_directions(np.full(n, np.arccos(np.sqrt(2 / 3))), np.radians([90, 210, 330]))
    start = time.perf_counter()
    plan = plan_tensions(traj.sample(t), lim, q0)
    elapsed = time.perf_counter() - start
    print(
        f"{t.size} samples in {elapsed:.2f} s, {plan.iterations.mean():.2f} SLSQP "
        "iterations a sample",
        file=sys.stderr,
    )
    return {
        "samples_per_s": round(t.size / elapsed, 1),
        "samples": int(t.size),
        "elapsed_s": round(elapsed, 3),
    }
