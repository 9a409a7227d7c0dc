"""The Zenoh router of a run whose roles are apart: zenohd (Zenoh's own router: the supported
multi-host setup) where it is installed, else a Python session in router mode, which routes
as zenohd does (the tests and `tetherlab bench multihost` take whichever is there).

zenohd is found as $TETHERLAB_ZENOHD, else `zenohd` on PATH (`cargo install zenohd`, or
Zenoh's container image). Either router says on its stdout when it listens (`router_marker`):
the Python one prints READY, zenohd logs "Zenoh can be reached at" (at RUST_LOG=info).

usage: python -m tetherlab.bus.router ENDPOINT   -- prints READY once listening, runs until
SIGINT/TERM
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import threading

from ..runtime.signals import on_signals


def zenohd_path() -> str | None:
    return os.environ.get("TETHERLAB_ZENOHD") or shutil.which("zenohd")


def router_argv(endpoint: str) -> list[str]:
    """The command that runs a router listening on `endpoint` (no multicast scouting: the
    run's processes are told where it is)."""
    zenohd = zenohd_path()
    if zenohd:
        return [zenohd, "--listen", endpoint, "--no-multicast-scouting"]
    return [sys.executable, "-m", "tetherlab.bus.router", endpoint]


def router_env() -> dict[str, str]:
    """What a router's process needs in its environment: zenohd logs its listening line at
    info level."""
    return {"RUST_LOG": "info"} if zenohd_path() else {}


def router_kind() -> str:
    return "zenohd" if zenohd_path() else "python (zenoh router mode)"


def router_marker() -> str:
    """What the router's stdout says once it listens."""
    return "Zenoh can be reached at" if zenohd_path() else "READY"


def main(endpoint: str) -> None:
    import zenoh

    done = threading.Event()
    on_signals(lambda _signum: done.set())
    conf = {
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}},
    }
    with zenoh.open(zenoh.Config.from_json5(json.dumps(conf))):
        print("READY", flush=True)
        done.wait()


if __name__ == "__main__":
    main(sys.argv[1])
