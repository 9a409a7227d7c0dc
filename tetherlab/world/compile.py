"""Compile the world's numba kernels into numba's cache, then exit:

    python -m tetherlab.world.compile

A world compiles them at its first start on a machine (tens of seconds, saying so on its
BUSY lines) and loads them from the cache after that. This does it ahead: for an image
(docker/Dockerfile), or before several worlds start at once on a fresh clone (a sweep's
jobs), which would otherwise wait for each other's compile. The kernels' types are the same
for every scenario; the lumped-mass tether line has kernels of its own, so both kinds of tether are
built, and the built-in autopilot's are built too (the world hosts it; a `tetherlab
autopilot` process runs the same). Nothing is opened: no bus, no port. Each group of kernels
in its own turn (runtime/serve.py compile_in_turns): two of these started together compile
different groups side by side."""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path


def compile_world_kernels(log=None) -> float:
    """Every kernel a world of hosted built-in autopilots steps, rigid and lumped-mass
    tethers; the seconds it took (a fraction of one once they are cached)."""
    from ..scenario import load_config
    from ..scenario.scale import symmetric_scenario
    from .process import World

    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        path = symmetric_scenario(3, 10.0, Path(tmp))
        line = {"tethers.segments": 4, "tethers.mass_per_length_kg_m": 0.005}  # 5 g/m
        for overrides in ({}, line):
            # its constructor compiles (World._warm_up)
            World(load_config(path, overrides), drivers={"hosted": [1, 2, 3]})
            if log:
                log(f"compiled: {overrides or 'rigid tethers'}")
    return time.monotonic() - t0


def main() -> int:
    took = compile_world_kernels(lambda line: print(line, file=sys.stderr))
    print(f"the world's kernels are in numba's cache ({took:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
