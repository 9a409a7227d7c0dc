"""Running one tetherlab process body (world, autopilot, agent) in the foreground.

Each body has run(ready) -> summary and stop(reason). Here it prints `READY {json}` once it is
up (launchers and tests wait for that line, never for time), and SIGINT / SIGTERM stop it
cleanly, so that it still writes what it recorded and returns its summary.
"""

from __future__ import annotations

import json
import signal


def serve(process) -> dict:
    def handle(signum, _frame):
        process.stop(f"signal {signal.Signals(signum).name}")

    old = {s: signal.signal(s, handle) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return process.run(lambda info: print("READY " + json.dumps(info), flush=True))
    finally:
        for s, h in old.items():
            signal.signal(s, h)
