"""World physics: the step time for N = 3 and N = 8, for N = 3 with tethers as lumped-mass
lines of 4 and 10 segments, the world process's real-time factor alone (scripted hover,
sensors and Zenoh publishing on, no autopilot to wait for), and the world's frame alone with
a hosted built-in autopilot for every UAV (N = 3, 8, 16; no agent: the autopilots sit on the
ground, estimating and controlling every frame, with no MAVLink client)."""

from __future__ import annotations

import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..model.formation import tether_directions
from ..world.physics import Physics, make_params, make_state

DESCRIPTION = (
    "physics step time (µs) for N = 3 and 8, N = 3 with 4- and 10-segment lines, "
    "world real-time factor for N = 3, the world's frame with hosted autopilots (µs, N = 3, 8, 16)"
)
# the lines: 1 m, 5 g/m (a 2-3 mm braided line), the default stiffness
LINE = {"tether_mass_per_length_kg_m": 0.005, "tether_diameter_m": 0.003}


def _step_us(n: int, steps: int = 20_000, segments: int = 1) -> float:
    p = make_params(
        n,
        1.0,
        20.0,
        [3.32e-3, 3.32e-3, 5e-3],
        [0.106, 0.106],
        1.0,
        0.5,
        ground=True,
        ground_height_m=-5.0,
        tether_segments=segments,
        **(LINE if segments > 1 else {}),
    )
    q = tether_directions(np.full(n, np.radians(35.0)), np.linspace(0, 2 * np.pi, n + 1)[:-1])
    rp = np.array([0.0, 0.0, 2.0])
    phys = Physics(p, make_state(p, rp + q, rp))
    cmd = phys.hover_command()
    wind = np.array([1.0, 0.5, 0.0])
    phys.step(cmd, wind)  # compile / load the cached kernels
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(steps):
            phys.step(cmd, wind)
        best = min(best, (time.perf_counter() - t) / steps)
    return best * 1e6


def _world_rtf(seconds: float = 20.0) -> float:
    from ..scenario import load_config
    from ..scenario.scale import symmetric_scenario
    from ..world.process import World

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with tempfile.TemporaryDirectory() as tmp:
        cfg_path = Path(__file__).parents[2] / "configs" / "simulation.toml"
        if not cfg_path.is_file():  # installed without the repository's configs/
            cfg_path = symmetric_scenario(3, seconds, Path(tmp))
        cfg = load_config(cfg_path).with_every_uav_holding()
    world = World(cfg, duration_s=seconds, endpoint=f"tcp/127.0.0.1:{port}", run="bench")
    return world.run()["real_time_factor"]


def world_frame_us(n: int, seconds: float = 20.0) -> float:
    """µs of wall time a frame, the world alone with hosted autopilots, on ports of its own."""
    from ..runtime.ports import own_run_ports
    from ..scenario import load_config
    from ..scenario.scale import symmetric_scenario
    from ..world.process import World

    with tempfile.TemporaryDirectory() as tmp:
        cfg_path = Path(__file__).parents[2] / "configs" / "simulation.toml"
        if n != 3 or not cfg_path.is_file():
            cfg_path = symmetric_scenario(n, seconds, Path(tmp))
        cfg = load_config(cfg_path, own_run_ports(n, "bench-world"))
    sc = cfg.scenario
    world = World(
        cfg,
        duration_s=seconds,
        endpoint=sc.bus.world_endpoint,
        run=sc.bus.run,
        drivers={"hosted": list(range(1, n + 1))},
    )
    out = world.run()
    return out["wall_time_s"] / max(out["frames"], 1) * 1e6


def run() -> dict:
    n3 = _step_us(3)
    print(f"step N=3: {n3:.2f} µs", file=sys.stderr)
    n8 = _step_us(8)
    print(f"step N=8: {n8:.2f} µs", file=sys.stderr)
    lines = {k: _step_us(3, 5_000, segments=k) for k in (4, 10)}
    for k, us in lines.items():
        print(f"step N=3, {k}-segment lines: {us:.2f} µs", file=sys.stderr)
    rtf = _world_rtf()
    print(f"world RTF N=3: {rtf:.1f}", file=sys.stderr)
    frame = {n: world_frame_us(n) for n in (3, 8, 16)}
    for n, us in frame.items():
        print(f"world frame, hosted autopilots, N={n}: {us:.0f} µs", file=sys.stderr)
    return {
        "step_us_n3": round(n3, 2),
        "step_us_n8": round(n8, 2),
        **{f"step_us_n3_line{k}": round(us, 2) for k, us in lines.items()},
        "rtf_world_n3": round(rtf, 2),
        **{f"world_frame_us_n{n}": round(us, 1) for n, us in frame.items()},
    }
