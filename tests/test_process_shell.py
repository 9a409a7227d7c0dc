"""The shell the four process bodies share (runtime/shell.py), without a process: their place
on the bus, the first stop reason kept, the wake-ups of a stop, the dropped samples counted
into the summary, and the world's last word stopping a body."""

import subprocess
import sys
import time
from types import SimpleNamespace

import pytest

from tetherlab.agents.process import Agent
from tetherlab.autopilot.process import Autopilot
from tetherlab.gcs.station import GroundStation
from tetherlab.runtime.shell import ProcessShell
from tetherlab.scenario import load_config
from tetherlab.world.process import World

CONFIG = "configs/simulation.toml"


def test_every_process_body_stands_in_the_one_shell():
    for body in (World, Autopilot, Agent, GroundStation):
        assert issubclass(body, ProcessShell), body
        # none of them keeps its own stop or drop counting beside the shell's
        assert "stop" not in vars(body) and "drop" not in vars(body), body


def test_links_come_from_the_command_line_else_the_scenario():
    cfg = load_config(CONFIG)
    bus = cfg.scenario.bus
    plain = ProcessShell(cfg, "gcs")
    assert (plain.run_name, plain.endpoint, plain.router) == (
        bus.run,
        bus.world_endpoint,
        bus.router,
    )
    told = ProcessShell(cfg, "agent2", run="r7", endpoint="tcp/127.0.0.1:9", router="")
    assert (told.run_name, told.endpoint, told.router) == ("r7", "tcp/127.0.0.1:9", "")
    assert told.security is None  # an open bus: no certificate to show


def test_the_first_stop_reason_is_kept_and_every_wake_up_runs():
    shell = ProcessShell(load_config(CONFIG), "world")
    woken = []
    shell.on_stop(lambda: woken.append("a"))
    shell.on_stop(lambda: woken.append("b"))
    assert not shell.stopped and shell.stop_reason is None
    assert not shell.wait_stopped(0.0)
    shell.stop("the world ended (duration reached)")
    shell.stop("signal SIGINT")  # the launcher's stop after the world's end: not why
    assert shell.stopped and shell.wait_stopped(0.0)
    assert shell.stop_reason == "the world ended (duration reached)"
    assert woken == ["a", "b", "a", "b"]
    assert shell.shell_summary.as_dict()["stop_reason"] == "the world ended (duration reached)"


def test_dropped_samples_are_counted_by_stream_into_the_summary(capsys):
    shell = ProcessShell(load_config(CONFIG), "agent1", who="agent 1")
    for _ in range(3):
        shell.drop("tick", "DecodeError: too short")
    shell.drop("mission", "KeyError: 'track_s'")
    assert shell.dropped == {"tick": 3, "mission": 1}
    assert shell.shell_summary.as_dict() == {
        "stop_reason": None,
        "dropped_samples": {"tick": 3, "mission": 1},
    }
    err = capsys.readouterr().err
    assert "agent 1: dropped tick #3: DecodeError: too short" in err


class _Session:
    """What follow_world asks of a Zenoh session: one subscriber, kept to be called."""

    def __init__(self):
        self.subscribed: dict[str, object] = {}

    def declare_subscriber(self, key, handler):
        self.subscribed[key] = handler
        return SimpleNamespace(undeclare=lambda: None)


@pytest.mark.parametrize("why", ["duration reached", "x" * 500])
def test_the_worlds_last_word_stops_a_body_saying_why(why):
    shell = ProcessShell(load_config(CONFIG), "gcs", run="r3")
    session = _Session()
    shell.follow_world(session)
    ((key, handler),) = session.subscribed.items()
    assert key.endswith("/r3/world/0/ended")
    handler(SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: why.encode())))
    assert shell.stopped
    assert shell.stop_reason == f"the world ended ({why[:200]})"


def test_a_step_that_cannot_report_progress_says_it_is_busy_until_it_ends(monkeypatch):
    """busy_while (runtime/serve.py): a BUSY line at the start and one every `every_s` with
    the time so far, none after the block: what keeps a launcher's start-up timeout (counted
    from the last BUSY) from taking a minute-long first compile for a stuck process."""
    import time

    from tetherlab.runtime import serve

    lines = []
    monkeypatch.setattr(serve, "announce", lambda kind, info=None: lines.append((kind, info)))
    with serve.busy_while("compiling the physics", 1, 4, every_s=0.01):
        deadline = time.monotonic() + 30.0
        while len(lines) < 3 and time.monotonic() < deadline:
            time.sleep(0.001)  # the compile's stand-in: it waits for the beats it asserts
    import threading

    assert len(lines) >= 3
    # its beat thread has ended with the block: nothing can follow
    assert not any(t.name == "busy" and t.is_alive() for t in threading.enumerate())
    assert lines[0] == ("BUSY", {"what": "compiling the physics", "done": 1, "of": 4})
    for kind, info in lines[1:]:
        assert kind == "BUSY" and info["done"] == 1 and info["of"] == 4
        assert info["what"].startswith("compiling the physics (") and info["what"].endswith(" s)")


def test_a_second_compile_waits_for_the_first_and_says_so(tmp_path, monkeypatch):
    """compile_turn: while one holds the turn, another waits (a BUSY line naming what it
    waits for), and goes on once the first is done."""
    import threading

    from tetherlab.runtime import serve

    monkeypatch.setattr(serve, "_compile_lock_path", lambda group: tmp_path / f"{group}.lock")
    said: list = []
    monkeypatch.setattr(serve, "announce", lambda kind, info=None: said.append((kind, info)))
    order: list[str] = []

    def second():
        with serve.compile_turn("kernels", "the kernels"):
            order.append("second")

    with serve.compile_turn("kernels", "the kernels"):
        waiter = threading.Thread(target=second)
        waiter.start()
        limit = time.monotonic() + 30
        while not said:  # its BUSY line: it is waiting
            assert time.monotonic() < limit and waiter.is_alive()
            time.sleep(0.01)
        assert said[0] == ("BUSY", {"what": "waiting for another process compiling the kernels"})
        order.append("first")
    waiter.join(timeout=30)
    assert order == ["first", "second"]


def test_two_starts_compile_different_groups_side_by_side(tmp_path, monkeypatch):
    """compile_in_turns: while another process holds the physics' turn, a second start
    compiles what nobody else is compiling (the autopilot) first, then waits for the
    physics' turn and takes it once the first is done (a load from the cache by then)."""
    import threading

    from tetherlab.runtime import serve

    monkeypatch.setattr(serve, "_compile_lock_path", lambda group: tmp_path / f"{group}.lock")
    said: list = []
    monkeypatch.setattr(serve, "announce", lambda kind, info=None: said.append((kind, info)))
    order: list[str] = []

    def second():
        serve.compile_in_turns(
            [
                ("physics", "the physics", lambda: order.append("physics")),
                ("autopilot", "the autopilot", lambda: order.append("autopilot")),
            ]
        )

    with serve.compile_turn("physics", "the physics"):  # the first start's turn
        waiter = threading.Thread(target=second)
        waiter.start()
        limit = time.monotonic() + 30
        while not said:  # the autopilot compiled, now it waits for the physics
            assert time.monotonic() < limit and waiter.is_alive()
            time.sleep(0.01)
        assert order == ["autopilot"]
        assert said[0] == ("BUSY", {"what": "waiting for another process compiling the physics"})
    waiter.join(timeout=30)
    assert order == ["autopilot", "physics"]


# A body stopped by a burst of signals, as a killed launcher's children get them: the first
# one's stop holds a lock (as Event.set holds its condition's) when the next signal comes, and
# one more comes after the body has ended, before its summary is out.
_BURST = """
import os, signal, threading, time
from tetherlab.runtime.serve import serve

class Body:
    def __init__(self):
        self.lock, self.reasons, self.done = threading.Lock(), [], threading.Event()

    def stop(self, reason):
        with self.lock:
            self.reasons.append(reason)
            if len(self.reasons) == 1:
                os.kill(os.getpid(), signal.SIGTERM)  # the burst's next, the lock held
                time.sleep(0.05)
        self.done.set()

    def run(self, ready):
        os.kill(os.getpid(), signal.SIGTERM)
        self.done.wait(10)
        return {"reasons": self.reasons}

summary = serve(Body())
os.kill(os.getpid(), signal.SIGTERM)  # the burst's last, after the body ended
limit = time.monotonic() + 10
while len(summary["reasons"]) < 3 and time.monotonic() < limit:
    time.sleep(0.01)
print("SUMMARY", sorted(set(summary["reasons"])), len(summary["reasons"]), flush=True)
"""


@pytest.mark.process
def test_a_burst_of_signals_neither_hangs_a_body_nor_cuts_its_summary():
    done = subprocess.run(
        [sys.executable, "-c", _BURST], capture_output=True, text=True, timeout=30
    )
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    # every signal reached stop, off the signal's frame: the two of the burst and the last
    assert done.stdout.strip() == "SUMMARY ['signal SIGTERM'] 3"


def test_signal_handlers_put_back_leave_no_thread_behind():
    """on_signals' relay acts on every signal that came, off the signal's frame; `restore`
    puts the old handlers back and ends its thread (a rehearsal installs them per call: the
    bench's five rehearsals left five idle threads before)."""
    import os
    import signal
    import threading

    from tetherlab.runtime.signals import on_signals

    def relays() -> int:
        return sum(t.name == "signals" and t.is_alive() for t in threading.enumerate())

    before, old = relays(), signal.getsignal(signal.SIGUSR1)
    came, acted = [], threading.Event()
    restore = on_signals(lambda s: (came.append(s), acted.set()), signals=(signal.SIGUSR1,))
    assert relays() == before + 1
    os.kill(os.getpid(), signal.SIGUSR1)
    assert acted.wait(10)
    restore()
    assert came == [signal.SIGUSR1]
    assert signal.getsignal(signal.SIGUSR1) is old
    assert relays() == before
