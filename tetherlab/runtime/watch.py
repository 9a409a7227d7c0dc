"""The launcher's witness: a small process that outlives `tetherlab run` when it is killed
(SIGKILL: no handler of the launcher's runs) and says so in run.json.

It holds the read end of a pipe whose write end only the launcher has; the pipe's end
(EOF) is the launcher's end, whatever way it went. If run.json then still says "running",
the launcher never wrote how the run ended: the watcher writes `killed`. Its children were
told by the kernel (PR_SET_PDEATHSIG: SIGTERM) and stop on their own, writing what they
recorded and their logs themselves; the watcher waits for them a while (their summaries
name the end) before it writes.

`python -m tetherlab.runtime.watch RUN_JSON LAUNCHER_PID` with the pipe as stdin, on which the
launcher writes the pid of each child it starts, a line each. Imports nothing heavy.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

CHILDREN_S = 30.0  # how long it waits for the launcher's children to stop


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def killed_record(info: dict, launcher_pid: int, still: list[int]) -> dict:
    """run.json's content for a run whose launcher was killed."""
    reason = (
        f"the launcher (pid {launcher_pid}) was killed before it said how the run ended; "
        "its processes were stopped with SIGTERM and wrote what they recorded (logs/)"
    )
    if still:
        reason += f"; still running {CHILDREN_S:.0f} s later: pids {still}"
    return {**info, "status": "killed", "reason": reason}


def main(argv: list[str]) -> int:
    run_json, launcher = Path(argv[0]), int(argv[1])
    # a terminal's Ctrl-C reaches the whole process group: the launcher handles it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    children = [int(line) for line in sys.stdin.buffer if line.strip().isdigit()]  # to EOF
    try:
        info = json.loads(run_json.read_text())
    except (OSError, ValueError):
        return 0
    if not isinstance(info, dict) or info.get("status") != "running":
        return 0  # the launcher said how it ended
    limit = time.monotonic() + CHILDREN_S
    while time.monotonic() < limit and any(_alive(p) for p in children):
        time.sleep(0.2)
    from .files import write_atomic

    record = killed_record(info, launcher, [p for p in children if _alive(p)])
    (run_json.parent / ".reserve").unlink(missing_ok=True)  # the launcher's room for this
    try:
        write_atomic(run_json, json.dumps(record, indent=1) + "\n")
    except OSError as err:  # a full disk: run.json stays "running"
        print(f"tetherlab: {run_json} not marked killed: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
