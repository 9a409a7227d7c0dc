import compileall
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).parents[1]


def pytest_configure(config):
    """The suite's own plan cache (tetherlab/plan_cache.py), not the user's: made by the
    first pytest process and shared by its workers (they inherit the environment), which
    plan the shipped scenarios again and again; removed when that process ends.

    And the package compiled to bytecode once, as an installed package is: with
    PYTHONDONTWRITEBYTECODE set (as on the machines this suite runs on) every one of the suite's
    hundreds of processes compiled tetherlab's sources again, 0.1-0.3 s of CPU each."""
    if os.environ.get("_TETHERLAB_SUITE_CACHE") is None:
        compileall.compile_dir(REPO / "tetherlab", quiet=1)
        _compile_kernels_once()
        own = tempfile.mkdtemp(prefix="tetherlab-suite-cache-")
        os.environ["TETHERLAB_CACHE_DIR"] = os.environ["_TETHERLAB_SUITE_CACHE"] = own
        config._tetherlab_cache = own


# numba's kernels, compiled into their cache beside the sources: the world's (physics,
# sensors, frames) and the built-in autopilot's estimator, one process each, at once
KERNELS = [
    "from tetherlab.config import load_config; from tetherlab.world.process import World; "
    "World(load_config('configs/simulation.toml'))",
    "from tetherlab.autopilot.estimator import compile_kernels; compile_kernels()",
]


def _compile_kernels_once() -> None:
    """numba's kernels compiled once, before the workers start. On a fresh clone every
    process of the first minute (both workers' tests, each world and autopilot they start)
    compiled all of them at once: 38 s of CPU for the world's, 27 s for the estimator's, each
    time (measured), against 2 s to load them once cached. Two processes, one per core; on a
    warm cache they only load."""
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for code in KERNELS
    ]
    for proc, code in zip(procs, KERNELS, strict=True):
        _, err = proc.communicate()
        if proc.returncode != 0:
            raise pytest.UsageError(f"compiling the kernels ({code}) failed: {err[-2000:]}")


def pytest_unconfigure(config):
    own = getattr(config, "_tetherlab_cache", None)
    if own is not None:
        shutil.rmtree(own, ignore_errors=True)


def tetherlab_cmd() -> list[str]:
    """The installed console script if there is one (what users run), else the module."""
    script = Path(sys.executable).parent / "tetherlab"
    return [str(script)] if script.exists() else [sys.executable, "-m", "tetherlab"]


@pytest.fixture
def run_cli():
    def run(*args, cwd=None, timeout=300):
        return subprocess.run(
            tetherlab_cmd() + [str(a) for a in args],
            capture_output=True,
            text=True,
            cwd=cwd,
            timeout=timeout,
        )

    return run


@pytest.fixture
def repo() -> Path:
    return REPO
