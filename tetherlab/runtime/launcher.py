"""Start tetherlab processes, wait for each one's READY line, supervise, stop them all.

Every child is a separate OS process; the launcher stays their parent (ArduPilot SITL exits
when its parent dies) and they die with it (PR_SET_PDEATHSIG). A tetherlab child reports on
its own control pipe (serve.py: READY, BUSY, PROGRESS, SUMMARY), so that nothing it or
a library prints on stdout can corrupt the protocol. A child writes its stdout and stderr
into its log file itself (the file is its stdout), so that what it says as it stops is kept
even when the launcher was killed first; the launcher follows the file for a child's last
words and, for a program of someone else's (ArduPilot SITL), its ready marker.

Start-up waits follow the work: a child that is not ready yet fails only after `idle_s` with
no sign of progress (a BUSY line, or any output of an external program), however long the
whole start-up takes; and while one child is awaited, any other that exits is named at once.
Stopping sends SIGINT, waits, then kills.
"""

from __future__ import annotations

import ctypes
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .serve import CONTROL_FD_ENV

PR_SET_PDEATHSIG = 1
# a starting child with no sign of progress for this long is stuck ([world] startup_idle_s)
IDLE_S = 120.0
FOLLOW_S = 0.05  # how often a child's log is read for new lines
LAST_WORDS_S = 1.0  # at most, per pump, for an exited child's last words to be read
STOP_MOST_S = 120.0  # the longest a stopping child is waited for, lines or not
PROTOCOL = {"READY", "BUSY", "STEPPING", "SUMMARY"}  # tetherlab.runtime.serve's lines in a log


def tetherlab_argv(*args) -> list[str]:
    # -P: the installed tetherlab, not a tetherlab/ folder in the working directory (another
    # checkout there was imported instead)
    return [sys.executable, "-P", "-m", "tetherlab", *[str(a) for a in args]]


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the launcher dies (even by SIGKILL)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):  # not Linux: children may outlive a killed launcher
        pass


class LaunchError(RuntimeError):
    """A child that could not start, said it failed, died or made no progress during its
    start-up: str() names it and says why (its log's last lines where it printed any)."""


class Interrupted(RuntimeError):
    """A wait of the group ended by its `stopping` event (a signal to the launcher)."""


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    control: bool  # a tetherlab process with a control pipe (else: lines are its stdout)
    lines: queue.Queue = field(default_factory=queue.Queue)
    tail: list[str] = field(default_factory=list)  # its output's last lines
    info: dict | None = None
    last_busy: str | None = None
    started: bool = False  # an external program past its ready marker
    last_line_s: float = field(default_factory=time.monotonic)  # its last protocol line
    pumps: list[threading.Thread] = field(default_factory=list)  # its log and control pipe


class ProcessGroup:
    def __init__(self, log_dir: Path | None = None, echo=None, witness: Path | None = None):
        """`witness`: a run.json that a watcher process (tetherlab.runtime.watch) marks
        `killed` if this launcher dies before it says how the run ended."""
        self.children: list[Child] = []
        self.log_dir = log_dir
        self.echo = echo  # callable(name, kind, info) for a child's PROGRESS lines, or None
        # set from a signal handler: every wait of the group ends (Interrupted from a wait
        # for readiness, None from first_exit), so the launcher goes on to stop_all
        self.stopping = threading.Event()
        # a second signal: stop_all kills at once instead of waiting for clean ends
        self.hurry = threading.Event()
        self.idle_s = IDLE_S  # a starting child's longest silence
        self.killed_at_stop: list[str] = []  # children stop_all had to kill
        self.idle_key: str | None = None  # the setting it comes from, for the error
        if log_dir:
            log_dir.mkdir(parents=True, exist_ok=True)
        self._witness = None
        if witness is not None:
            self._witness = subprocess.Popen(
                [
                    sys.executable,
                    "-P",
                    "-m",
                    "tetherlab.runtime.watch",
                    str(witness),
                    str(os.getpid()),
                ],
                stdin=subprocess.PIPE,
                stdout=subprocess.DEVNULL,
                start_new_session=True,  # a kill of the launcher's process group spares it
            )

    def close(self) -> None:
        """The launcher has said how the run ended: the watcher goes (it reads EOF)."""
        if self._witness is not None:
            self._witness.stdin.close()
            self._witness.wait()
            self._witness = None

    def start(
        self,
        name: str,
        argv: list[str],
        cwd: Path | None = None,
        control: bool = True,
        env: dict[str, str] | None = None,
    ) -> Child:
        """Start a child, with `env` added to this environment; `control`: a tetherlab
        process that reports on a control pipe."""
        env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        env.pop(CONTROL_FD_ENV, None)
        fds: tuple[int, ...] = ()
        if control:
            read_fd, write_fd = os.pipe()
            env[CONTROL_FD_ENV] = str(write_fd)
            fds = (write_fd,)
        if self.log_dir:
            path = self.log_dir / f"{name}.log"
            path.write_bytes(b"")
        else:  # no log asked for: a file all the same, for its last words, gone at once
            fd, tmp = tempfile.mkstemp(prefix=f"tetherlab-{name}-", suffix=".log")
            os.close(fd)
            path = Path(tmp)
        out = open(path, "ab")  # noqa: SIM115 - the child's from here
        follow = open(path, "rb")  # noqa: SIM115 - closed by its pump
        if not self.log_dir:
            path.unlink()
        try:
            proc = subprocess.Popen(
                argv,
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=env,
                cwd=cwd,
                pass_fds=fds,
                preexec_fn=_die_with_parent,
            )
        except OSError as err:
            follow.close()
            raise LaunchError(f"{name}: cannot start {argv[0]}: {err}") from None
        finally:
            out.close()
            for fd in fds:
                os.close(fd)
        child = Child(name, proc, control)
        if self._witness is not None:
            self._witness.stdin.write(f"{proc.pid}\n".encode())
            self._witness.stdin.flush()
        pumps = [(self._follow_log, (child, follow))]
        if control:
            stream = os.fdopen(read_fd, "r", errors="replace")
            pumps.append((self._pump_control, (child, stream)))
        for target, args in pumps:
            child.pumps.append(threading.Thread(target=target, args=args, daemon=True))
            child.pumps[-1].start()
        self.children.append(child)
        return child

    def _pump_control(self, child: Child, stream) -> None:
        """The child's protocol lines (it also writes them into its log, PROGRESS aside)."""
        with stream:
            for line in stream:
                child.last_line_s = time.monotonic()
                kind = line.split(" ", 1)[0].strip()
                if kind == "PROGRESS":
                    if self.echo:
                        try:
                            self.echo(child.name, kind, json.loads(line[len(kind) + 1 :]))
                        except ValueError:
                            pass
                    continue
                child.lines.put(line)
        child.lines.put(None)

    def _follow_log(self, child: Child, log) -> None:
        """The child's log as it grows: its last lines, and a program of someone else's
        lines (its ready marker). Ends when the child has exited and all it wrote is read."""
        rest = b""
        with log:
            while True:
                exited = child.proc.poll() is not None
                chunk = log.read()
                if chunk:
                    *lines, rest = (rest + chunk).split(b"\n")
                    self._took(child, [x.decode(errors="replace") + "\n" for x in lines])
                elif exited:
                    break
                else:
                    time.sleep(FOLLOW_S)
        if rest:
            self._took(child, [rest.decode(errors="replace")])
        if not child.control:
            child.lines.put(None)

    @staticmethod
    def _took(child: Child, lines: list[str]) -> None:
        if not child.control:
            for line in lines:
                child.lines.put(line)
        else:  # its protocol lines (in its log too) say nothing of why it stopped
            lines = [x for x in lines if x.split(" ", 1)[0].strip() not in PROTOCOL]
        if lines:
            child.tail = (child.tail + lines)[-40:]

    def wait_ready(
        self,
        child: Child,
        idle_s: float | None = None,
        marker: str | None = None,
        kind: str = "READY",
        restart_on_progress: bool = True,
    ) -> dict:
        """The info of the child's `kind` line (READY); or, for a program of someone else's
        that prints none (ArduPilot SITL), {} once it prints a line containing `marker`.
        Fails when the child has shown no progress for `idle_s` (with restart_on_progress
        False: within `idle_s` at all), or when it or any other child exits first (naming
        that one). `idle_s`: the group's `idle_s` unless given."""
        given, idle_s = idle_s, self.idle_s if idle_s is None else idle_s
        limit = time.monotonic() + idle_s
        while True:
            if self.stopping.is_set():
                raise Interrupted(f"interrupted while waiting for {child.name} to start")
            self._check_others(child)
            left = limit - time.monotonic()
            if left <= 0:
                busy = f" (last: {child.last_busy})" if child.last_busy else ""
                what = "no progress for" if restart_on_progress else "not within"
                key = f" ({self.idle_key} = {idle_s:g})" if self.idle_key and given is None else ""
                raise LaunchError(
                    f"{child.name}: no {kind} line, {what} {idle_s:g} s{key}{busy}"
                    f"{self._why(child)}"
                )
            try:
                line = child.lines.get(timeout=min(left, 0.2))
            except queue.Empty:
                continue
            if line is None:
                code = child.proc.wait()
                raise LaunchError(
                    f"{child.name} exited with code {code}{self._signal(code)} before it was "
                    f"ready{self._why(child)}"
                )
            if restart_on_progress:
                limit = time.monotonic() + idle_s  # a line is a sign of progress
            if marker is not None:
                if marker in line:
                    self.mark_started(child)
                    child.info = {}
                    return child.info
            elif line.startswith(kind + " ") or line.strip() == kind:
                rest = line[len(kind) :].strip()
                info = json.loads(rest) if rest else {}
                if kind == "READY":
                    child.info = info
                return info
            elif line.startswith("BUSY "):
                child.last_busy = line[5:].strip()

    @staticmethod
    def mark_started(child: Child) -> None:
        """From now on the child's last words, if it dies, are what it says from here: what
        it said while starting is in its log (ArduPilot SITL's boot lines say nothing of
        why it stopped)."""
        child.tail = []
        child.started = True

    def _check_others(self, awaited: Child) -> None:
        for c in self.children:
            if c is not awaited and c.proc.poll() is not None:
                raise LaunchError(
                    f"{self.describe_exit(c)} (while waiting for {awaited.name} to start)"
                )

    @staticmethod
    def _signal(code: int) -> str:
        if code < 0 and -code in signal.valid_signals():
            return f" ({signal.Signals(-code).name})"
        return ""

    def _why(self, child: Child) -> str:
        if child.proc.poll() is not None:
            # exited: its last words (its reason) are read, bounded (a grandchild may hold
            # the control pipe); the log's follower takes a FOLLOW_S or two after the exit,
            # which the control pipe's end may beat
            for pump in child.pumps:
                pump.join(timeout=LAST_WORDS_S)
        tail = "".join(child.tail[-8:]).strip()
        if tail:
            return f": {tail}"
        if child.started:
            log = f" (its boot output: {self.log_dir / child.name}.log)" if self.log_dir else ""
            return f": it printed nothing after it started{log}"
        return ""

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
                try:
                    return json.loads(line[8:])
                except ValueError:
                    return None
        return None

    def first_exit(self, poll_s: float = 0.2, may_finish=(), check=None, killed=()):
        """Block until a child exits (returns it) or the group is stopping (returns None).
        Children named in `may_finish` that exit with code 0 are done, not returned, and so
        are those named in `killed` that die of SIGKILL (a fault the run injects).
        `check()`, called every poll, may end the wait by raising (a stalled run)."""
        stop = self.stopping
        while not stop.is_set():
            if check is not None:
                check()
            for c in self.children:
                code = c.proc.poll()
                done = code == 0 and c.name in may_finish
                done |= code == -signal.SIGKILL and c.name in killed
                if code is not None and not done:
                    return c
            stop.wait(poll_s)
        return None

    def describe_exit(self, child: Child) -> str:
        code = child.proc.returncode
        return f"{child.name} exited with code {code}{self._signal(code)}{self._why(child)}"

    def stop_all(self, timeout_s: float = 10.0, most_s: float = STOP_MOST_S) -> None:
        """SIGINT to every child; each gets `timeout_s` from the later of the signal and its
        last protocol line (a process that says what it is closing is not stuck: on a loaded
        machine a clean end takes longer), `most_s` at most, then SIGKILL. Who was killed:
        `self.killed_at_stop`."""
        for c in reversed(self.children):
            if c.proc.poll() is None:
                try:
                    c.proc.send_signal(signal.SIGINT)
                    c.proc.send_signal(signal.SIGCONT)  # a stopped (hung) child acts on it
                except ProcessLookupError:
                    pass
        t0 = time.monotonic()
        for c in reversed(self.children):
            while c.proc.poll() is None and not self.hurry.is_set():
                now = time.monotonic()
                if now - max(t0, c.last_line_s) > timeout_s or now - t0 > most_s:
                    break
                self.hurry.wait(0.05)
            if c.proc.poll() is None:
                c.proc.kill()
                c.proc.wait()
                self.killed_at_stop.append(c.name)
        # a child's last output (a long line without a newline reaches the log only at its
        # end) is in its log when stop_all returns; bounded: a grandchild may hold the pipes
        limit = time.monotonic() + 2.0
        for c in self.children:
            for pump in c.pumps:
                pump.join(timeout=max(limit - time.monotonic(), 0.0))
