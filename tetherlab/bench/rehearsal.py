"""Whole rehearsals as `tetherlab run` starts them (the world with the built-in autopilots
stepped in its process, each agent and the ground station in its own): the real-time factor
in lockstep (world sim time over its wall time) of simulation.toml and of generated
scenarios with 8, 16 and 32 UAVs (tetherlab/scenario/scale.py), and the agents' loop jitter
in realtime (each tick's wall interval against the median interval, p50 and p99 over every agent's
ticks), the world's deadline misses and the realtime run's verdict, at N = 3 and 16. Each
real-time factor counts the world's stepping from its first step to the run's end
(docs/gcs.md). Runs on ports
and a run name of its own, so it can share the machine with a user's run. Targets on a
2-core machine: RTF 25 / 10 / 5 at N = 3 / 8 / 16 (N = 32: it runs), jitter p99 under 5 ms
with no deadline miss (docs/bench.md; where they stand: docs/vehicle-loop.md). Around them,
the world alone at N = 3 (µs a frame, `bench physics`' figure) before the first rehearsal
and after the last: how fast the machine was while the figures were taken (a shared machine's
speed moves, and the real-time factors with it)."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from ..gcs.rehearsal import rehearse, resolve
from ..runtime.ports import own_run_ports
from ..scenario.scale import symmetric_scenario
from . import BenchFailed
from .physics import world_frame_us

MACHINE_CHECK_S = 10.0  # sim time of the world alone before and after

DESCRIPTION = (
    "rehearsals: lockstep real-time factor at N = 3 (simulation.toml), 8, 16, 32; realtime agent "
    "jitter (ms) and deadline misses at N = 3 and 16"
)
SIMULATION = Path(__file__).parents[2] / "configs" / "simulation.toml"
TRACK_S = 30.0  # simulation.toml
SCALE_TRACK_S = 10.0  # the generated N = 8, 16, 32 scenarios (their start-up grows with N)


def _rehearse(path: Path, n: int, out: Path, mode: str, track_s: float) -> dict:
    cfg = resolve(path, mode=mode, track_s=track_s, sets=own_run_ports(n, "bench"))
    print(f"{cfg.scenario.name} in {mode}, {track_s:.0f} s of tracking ...", file=sys.stderr)
    info = rehearse(cfg, out)
    if info["status"] != "completed":
        raise BenchFailed(f"{cfg.scenario.name} {mode} rehearsal failed: {info['reason']}")
    print(f"  real-time factor {info['real_time_factor']:.2f}", file=sys.stderr)
    return info


def _machine_check(when: str) -> float:
    us = world_frame_us(3, MACHINE_CHECK_S)
    print(f"world alone, N = 3, {when}: {us:.0f} µs a frame", file=sys.stderr)
    return round(us, 1)


def run() -> dict:
    out = {"world_frame_us_n3_before": _machine_check("before")}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        simulation = SIMULATION
        if not simulation.is_file():  # installed without the repository's configs/
            simulation = symmetric_scenario(3, TRACK_S, tmp / "n3")
        info = _rehearse(simulation, 3, tmp / "lockstep", "lockstep", TRACK_S)
        out["real_time_factor"] = info["real_time_factor"]
        for n in (8, 16, 32):
            path = symmetric_scenario(n, SCALE_TRACK_S, tmp / f"n{n}")
            try:
                info = _rehearse(path, n, tmp / f"lockstep-n{n}", "lockstep", SCALE_TRACK_S)
                out[f"real_time_factor_n{n}"] = info["real_time_factor"]
            except RuntimeError as err:  # a figure that could not be had says why
                print(f"  {err}", file=sys.stderr)
                out[f"real_time_factor_n{n}"] = None
                out[f"failed_n{n}"] = str(err)
        out |= _realtime(simulation, 3, tmp / "realtime", TRACK_S, "")
        path = symmetric_scenario(16, SCALE_TRACK_S, tmp / "n16")
        try:
            out |= _realtime(path, 16, tmp / "realtime-n16", SCALE_TRACK_S, "_n16")
        except RuntimeError as err:  # as the lockstep N = 8, 16, 32: said, not fatal
            print(f"  {err}", file=sys.stderr)
            out["realtime_status_n16"], out["realtime_reason_n16"] = "failed", str(err)
    out["world_frame_us_n3_after"] = _machine_check("after")
    return out


def _realtime(path: Path, n: int, run_dir: Path, track_s: float, suffix: str) -> dict:
    """A realtime rehearsal's loop figures, keys ending in `suffix`: the agents' jitter (p50
    their mean, p99 the worst agent's and the median agent's), the world's deadline misses
    and the run's verdict (one that fell behind the clock is degraded)."""
    from ..gcs.report import build_report

    info = _rehearse(path, n, run_dir, "realtime", track_s)
    agents = [s for name, s in info["summaries"].items() if name.startswith("agent") and s]
    p99 = [s["jitter_ms_p99"] for s in agents]
    judged = build_report(run_dir, plots=False)
    return {
        f"agent_jitter_ms_p50{suffix}": float(np.mean([s["jitter_ms_p50"] for s in agents])),
        f"agent_jitter_ms_p99{suffix}": float(np.max(p99)),
        f"agent_jitter_ms_p99_median{suffix}": float(np.median(p99)),
        f"deadline_misses{suffix}": (info["summaries"].get("world") or {}).get("deadline_misses"),
        f"realtime_status{suffix}": judged["status"],
        f"realtime_reason{suffix}": judged["reason"],
    }
