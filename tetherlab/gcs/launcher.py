"""Start tetherlab processes, wait for each one's READY line, supervise, stop them all.

Every child is a separate OS process; the launcher stays their parent (ArduPilot SITL exits
when its parent dies). Stopping sends SIGINT, waits, then kills.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path


def tetherlab_argv(*args) -> list[str]:
    return [sys.executable, "-m", "tetherlab", *[str(a) for a in args]]


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    lines: queue.Queue = field(default_factory=queue.Queue)
    stderr_tail: list[str] = field(default_factory=list)
    stdout_tail: list[str] = field(default_factory=list)
    info: dict | None = None


class ProcessGroup:
    def __init__(self, log_dir: Path | None = None, echo=None):
        self.children: list[Child] = []
        self.log_dir = log_dir
        self.echo = echo  # callable(name, line) for child stdout, or None
        if log_dir:
            log_dir.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, argv: list[str], cwd: Path | None = None) -> Child:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        try:
            proc = subprocess.Popen(
                argv,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                stdin=subprocess.DEVNULL,
                text=True,
                errors="replace",
                env=env,
                cwd=cwd,
                start_new_session=False,
            )
        except OSError as err:
            raise RuntimeError(f"{name}: cannot start {argv[0]}: {err}") from None
        child = Child(name, proc)
        log = open(self.log_dir / f"{name}.log", "w") if self.log_dir else None  # noqa: SIM115
        threading.Thread(target=self._pump_out, args=(child, log), daemon=True).start()
        threading.Thread(target=self._pump_err, args=(child, log), daemon=True).start()
        self.children.append(child)
        return child

    def _pump_out(self, child: Child, log) -> None:
        for line in child.proc.stdout:
            child.lines.put(line)
            child.stdout_tail = (child.stdout_tail + [line])[-40:]
            if log:
                log.write(line)
                log.flush()
            if self.echo and not line.startswith(("READY ", "SUMMARY ")):
                self.echo(child.name, line.rstrip())
        child.lines.put(None)

    def _pump_err(self, child: Child, log) -> None:
        for line in child.proc.stderr:
            child.stderr_tail = (child.stderr_tail + [line])[-40:]
            if log:
                log.write(line)
                log.flush()

    def wait_ready(self, child: Child, timeout_s: float = 120.0, marker: str | None = None) -> dict:
        """The child's READY line's info; or, for a program of someone else's that prints no
        READY line (ArduPilot SITL), {} once it prints a line containing `marker`."""
        limit = time.monotonic() + timeout_s
        while True:
            try:
                line = child.lines.get(timeout=max(limit - time.monotonic(), 0.01))
            except queue.Empty:
                raise RuntimeError(
                    f"{child.name}: not ready within {timeout_s:.0f} s{self._why(child)}"
                ) from None
            if line is None:
                code = child.proc.wait()
                raise RuntimeError(
                    f"{child.name} exited with code {code} before it was ready{self._why(child)}"
                )
            if marker is not None and marker in line:
                child.info = {}
                return child.info
            if marker is None and line.startswith("READY "):
                child.info = json.loads(line[6:])
                return child.info

    @staticmethod
    def _why(child: Child) -> str:
        tail = "".join((child.stderr_tail or child.stdout_tail)[-8:]).strip()
        return f": {tail}" if tail else ""

    def summary(self, child: Child, timeout_s: float = 30.0) -> dict | None:
        """The child's SUMMARY line (after it exits or is stopped)."""
        limit = time.monotonic() + timeout_s
        while time.monotonic() < limit:
            try:
                line = child.lines.get(timeout=max(limit - time.monotonic(), 0.01))
            except queue.Empty:
                return None
            if line is None:
                return None
            if line.startswith("SUMMARY "):
                return json.loads(line[8:])
        return None

    def first_exit(self, poll_s: float = 0.2, stop: threading.Event | None = None, may_finish=()):
        """Block until a child exits (returns it) or `stop` is set (returns None). Children
        named in `may_finish` that exit with code 0 are done, not returned."""
        while stop is None or not stop.is_set():
            for c in self.children:
                code = c.proc.poll()
                if code is not None and not (code == 0 and c.name in may_finish):
                    return c
            time.sleep(poll_s)
        return None

    def describe_exit(self, child: Child) -> str:
        code = child.proc.returncode
        how = (
            f" ({signal.Signals(-code).name})"
            if code < 0 and -code in signal.valid_signals()
            else ""
        )
        return f"{child.name} exited with code {code}{how}{self._why(child)}"

    def stop_all(self, timeout_s: float = 10.0) -> None:
        for c in reversed(self.children):
            if c.proc.poll() is None:
                c.proc.send_signal(signal.SIGINT)
        limit = time.monotonic() + timeout_s
        for c in reversed(self.children):
            try:
                c.proc.wait(timeout=max(limit - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()
