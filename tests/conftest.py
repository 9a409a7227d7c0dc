import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).parents[1]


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
