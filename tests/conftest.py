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
        own = tempfile.mkdtemp(prefix="tetherlab-suite-cache-")
        os.environ["TETHERLAB_CACHE_DIR"] = os.environ["_TETHERLAB_SUITE_CACHE"] = own
        config._tetherlab_cache = own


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
