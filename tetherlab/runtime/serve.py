"""Running one tetherlab process body (world, autopilot, agent, gcs) in the foreground, and
the control channel it reports on.

Each body has run(ready) -> summary and stop(reason). Here it announces `READY {json}` once
it is up (launchers and tests wait for that line, never for time), and SIGINT / SIGTERM stop
it cleanly, so that it still writes what it recorded and returns its summary.

The control channel. Protocol lines (READY, SUMMARY, PROGRESS, BUSY, STEPPING) go to the file
descriptor named by TETHERLAB_CONTROL_FD when a launcher passes one, so that nothing else
the process or a library prints (pymavlink writes connection errors to stdout without a
newline) can break a line the launcher parses; run by hand, they go to stdout. BUSY lines say
that a long start-up step is making progress (a launcher's start-up timeout restarts on each).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

from .signals import on_signals

CONTROL_FD_ENV = "TETHERLAB_CONTROL_FD"
_lock = threading.Lock()
_stream = None


def _control():
    global _stream
    if _stream is None:
        fd = os.environ.get(CONTROL_FD_ENV)
        _stream = os.fdopen(int(fd), "w", buffering=1, closefd=False) if fd else sys.stdout
    return _stream


def announce(kind: str, info=None) -> None:
    """One protocol line, whole, on the control channel, and (PROGRESS aside) in the
    process's log: its stdout when a launcher gave it a control channel. A launcher that is
    gone (killed) leaves the log alone: the process goes on to its end."""
    global _stream
    line = kind if info is None else f"{kind} {json.dumps(info)}"
    with _lock:
        out = _control()
        try:
            out.write(line + "\n")
            out.flush()
        except (BrokenPipeError, ValueError):  # the launcher's end is closed
            if out is sys.stdout:
                return
            _stream, out = sys.stdout, None  # from now on the log alone
        if out is not sys.stdout and kind != "PROGRESS":
            try:
                sys.stdout.write(line + "\n")
                sys.stdout.flush()
            except (OSError, ValueError):  # a full disk: the control channel has it
                pass


class BusyReporter:
    """A progress callback for a long start-up step: a BUSY line at most every `every_s`."""

    def __init__(self, what: str, every_s: float = 1.0):
        self.what, self.every_s = what, every_s
        self.last = 0.0

    def __call__(self, done: int, total: int) -> None:
        now = time.monotonic()
        if now - self.last >= self.every_s or done == total:
            self.last = now
            announce("BUSY", {"what": self.what, "done": done, "of": total})


@contextmanager
def busy_while(what: str, done: int | None = None, of: int | None = None, every_s: float = 5.0):
    """A BUSY line now and every `every_s` while the block runs, saying how long it has been:
    for a step that cannot report progress of its own (a numba compile, tens of seconds on
    a first run under load), so that a launcher's start-up timeout, counted from the last
    BUSY, does not take a slow machine for a stuck process."""
    t0 = time.monotonic()
    count = {} if done is None else {"done": done, "of": of}
    announce("BUSY", {"what": what, **count})
    finished = threading.Event()

    def beat() -> None:
        while not finished.wait(every_s):
            elapsed = round(time.monotonic() - t0)
            announce("BUSY", {"what": f"{what} ({elapsed} s)", **count})

    thread = threading.Thread(target=beat, name="busy", daemon=True)
    thread.start()
    try:
        yield
    finally:
        finished.set()
        thread.join()


def _compile_lock_path(group: str) -> Path:
    """Per user, per installed tree (each tree has its own numba cache) and per group of
    kernels, in the temporary directory (always writable, unlike a site-packages'
    __pycache__)."""
    tree = hashlib.sha256(str(Path(__file__).resolve().parents[1]).encode()).hexdigest()[:12]
    return Path(tempfile.gettempdir()) / f"tetherlab-compile-{os.getuid()}-{tree}-{group}.lock"


@contextmanager
def _group_lock(group: str, what: str, wait: bool):
    """The compile lock of `group` (flock: a process that dies holding it releases it):
    yields True once held, or False at once when another holds it and `wait` is False;
    waiting says so on BUSY lines, as a compile does."""
    with open(_compile_lock_path(group), "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if not wait:
                yield False
                return
            with busy_while(f"waiting for another process compiling {what}"):
                fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield True
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@contextmanager
def compile_turn(group: str, what: str):
    """One process at a time compiles a group of numba's kernels: one that starts while
    another compiles them waits for it (on BUSY lines, as a compile does) and then loads what
    the other wrote to the cache, instead of compiling the same kernels beside it. On a fresh
    install several worlds starting at once (a sweep's jobs, the test suite's workers) each
    paid tens of seconds of CPU for the same compile."""
    with _group_lock(group, what, wait=True):
        yield


def compile_in_turns(groups: list[tuple[str, str, Callable[[], None]]]) -> None:
    """Each (group, what it is, its compile) in the group's own turn: first every group no
    other process is compiling now, then the others as their turns come (by then the other
    process has written them to the cache, and their compile is a load). Two processes that
    start together on a fresh install compile different groups side by side, instead of one
    waiting for all of the other's."""
    later = []
    for group, what, compile_ in groups:
        with _group_lock(group, what, wait=False) as held:
            if held:
                compile_()
            else:
                later.append((group, what, compile_))
    for group, what, compile_ in later:
        with compile_turn(group, what):
            compile_()


def serve(process) -> dict:
    """Run a process body; SIGINT or SIGTERM stops it (its first reason is kept). The
    handlers act off the signal's frame (signals.py) and stay until the process ends: the
    children of a killed launcher get a burst of signals, and one that came after the
    default handlers were back ended a process before its last words (its SUMMARY)."""
    on_signals(lambda signum: process.stop(f"signal {signal.Signals(signum).name}"))
    return process.run(lambda info: announce("READY", info))
