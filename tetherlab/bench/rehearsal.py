"""The whole rehearsal of simulation.toml, every process separate: the real-time factor in
lockstep (world sim time over its wall time), and the agents' loop jitter in realtime (each
tick's wall interval against the median interval, p50 and p99 over every agent's ticks)."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..gcs.rehearsal import rehearse, resolve

DESCRIPTION = "simulation.toml rehearsal: lockstep real-time factor, realtime agent jitter (ms)"
CONFIG = Path(__file__).parents[2] / "configs" / "simulation.toml"
TRACK_S = 30.0


def run() -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("lockstep", "realtime"):
            cfg = resolve(CONFIG, mode=mode, track_s=TRACK_S)
            print(f"rehearsal in {mode}, {TRACK_S:.0f} s of tracking ...", file=sys.stderr)
            info = rehearse(cfg, Path(tmp) / mode)
            if info["status"] != "completed":
                raise RuntimeError(f"{mode} rehearsal failed: {info['reason']}")
            if mode == "lockstep":
                out["real_time_factor"] = info["real_time_factor"]
            else:
                agents = [
                    s for name, s in info["summaries"].items() if name.startswith("agent") and s
                ]
                out["agent_jitter_ms_p50"] = float(np.mean([s["jitter_ms_p50"] for s in agents]))
                out["agent_jitter_ms_p99"] = float(np.max([s["jitter_ms_p99"] for s in agents]))
                out["agent_tick_interval_ms"] = float(
                    np.mean([s["tick_interval_ms_median"] for s in agents])
                )
                out["realtime_deadline_misses"] = (info["summaries"].get("world") or {}).get(
                    "deadline_misses"
                )
            print(json.dumps({mode: info["real_time_factor"]}), file=sys.stderr)
    return out
