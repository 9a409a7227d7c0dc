"""`tetherlab sitl` as a supervisor (issue 16's second blocker): a child that dies is named
and the launcher exits non-zero; a signal to its process group ends every process."""

import os
import signal
import sys
import threading
import time

import pytest
from procs import free_mavlink_base, scenario, tetherlab
from test_run_lifecycle import _pids_of


def _config(tmp_path):
    extra = f"\n[autopilot]\ntcp_base_port = {free_mavlink_base()}\n"
    path, _ = scenario(tmp_path, extra, base="single.toml")
    return path


def test_a_world_that_dies_is_named_and_sitl_exits_non_zero(tmp_path):
    path = _config(tmp_path)
    with tetherlab("sitl", path) as sitl:
        sitl.json_line("READY ")
        (world,) = _pids_of("world", str(path))
        os.kill(world, signal.SIGKILL)
        assert sitl.p.wait(timeout=60) == 1
        assert "world exited with code -9 (SIGKILL)" in "".join(sitl.stderr)


def test_sigterm_to_the_process_group_ends_sitl_and_every_child(tmp_path):
    path = _config(tmp_path)
    with tetherlab("sitl", path, new_session=True) as sitl:  # a group of its own
        sitl.json_line("READY ")
        assert len(_pids_of("world", str(path))) == 1  # hosting the autopilots
        os.killpg(sitl.p.pid, signal.SIGTERM)  # as `kill -TERM -PGID` would
        assert sitl.p.wait(timeout=60) == 0
    assert not _pids_of("world", str(path))


def test_children_die_with_a_killed_launcher(tmp_path):
    """SIGKILL of `tetherlab sitl` (no handler can run): its children get SIGTERM from the
    kernel (PR_SET_PDEATHSIG) and end."""
    path = _config(tmp_path)
    with tetherlab("sitl", path) as sitl:
        sitl.json_line("READY ")
        world = _pids_of("world", str(path))
        assert world
        sitl.p.kill()
        sitl.p.wait(timeout=30)
    limit = time.monotonic() + 60
    while _pids_of("world", str(path)):
        assert time.monotonic() < limit, "children outlived their launcher"
        time.sleep(0.1)


def test_a_ready_line_survives_a_noisy_third_party_print(tmp_path):
    """pymavlink prints connection errors on stdout without a newline from its own threads
    ("[Errno 111] Connection refusedREADY {...}" broke the ground station's start). Protocol
    lines travel on the launcher's control pipe, where nothing else writes."""
    from tetherlab.runtime.launcher import ProcessGroup

    noisy = (
        "import sys, threading\n"
        "from tetherlab.runtime.serve import announce\n"
        "def noise():\n"
        "    for _ in range(20000):\n"
        "        sys.stdout.write('[Errno 111] Connection refused')\n"
        "t = threading.Thread(target=noise); t.start()\n"
        "for k in range(50):\n"
        "    announce('BUSY', {'what': 'noise', 'done': k, 'of': 50})\n"
        "announce('READY', {'uav': 7, 'text': 'x' * 5000})\n"
        "t.join()\n"
        "announce('SUMMARY', {'ok': True})\n"
    )
    group = ProcessGroup(tmp_path / "logs")
    child = group.start("noisy", [sys.executable, "-c", noisy])
    try:
        assert group.wait_ready(child, idle_s=60) == {"uav": 7, "text": "x" * 5000}
        assert child.proc.wait(timeout=60) == 0
        assert group.summary(child) == {"ok": True}
    finally:
        group.stop_all()
    log = (tmp_path / "logs" / "noisy.log").read_text()
    assert "Connection refused" in log  # the noise is kept, in the log


def test_a_second_signal_kills_what_the_first_could_not_stop(tmp_path):
    """stop_all waits for clean ends (SIGINT) up to its timeout; the launcher's `hurry`
    (set by a second Ctrl-C) kills what is left at once."""
    from tetherlab.runtime.launcher import ProcessGroup

    stubborn = (
        "import signal, time\n"
        "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
        "print('up', flush=True)\n"
        "time.sleep(600)\n"
    )
    group = ProcessGroup(tmp_path / "logs")
    child = group.start("stubborn", [sys.executable, "-c", stubborn], control=False)
    group.wait_ready(child, idle_s=60, marker="up")
    stopper = threading.Thread(target=group.stop_all, kwargs={"timeout_s": 600})
    stopper.start()
    group.hurry.set()
    stopper.join(timeout=60)
    assert not stopper.is_alive() and child.proc.returncode == -signal.SIGKILL


def test_a_child_that_says_what_it_is_closing_gets_its_grace_from_its_last_line(tmp_path):
    """Issue 32: a fresh clone's first run under two CPU hogs had its world killed at the
    stop (10 s after SIGINT) while it was still closing. The grace now runs from a child's
    last protocol line: one that says each stage of its end (three stages, each longer than
    the grace, nearer its end than the grace) ends on its own; one silent and stuck is
    killed after the grace and named."""
    from tetherlab.runtime.launcher import ProcessGroup

    closing = (
        "import signal, threading, time\n"
        "from tetherlab.runtime.serve import announce\n"
        "stop = threading.Event()\n"
        "signal.signal(signal.SIGINT, lambda *a: stop.set())\n"
        "announce('READY', {})\n"
        "stop.wait(600)\n"
        "for stage in ('drivers', 'session', 'record'):\n"
        "    announce('BUSY', {'what': 'stopping: ' + stage})\n"
        "    time.sleep(0.6)\n"
        "announce('SUMMARY', {'ok': True})\n"
    )
    stuck = (
        "import signal, time\n"
        "from tetherlab.runtime.serve import announce\n"
        "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
        "announce('READY', {})\n"
        "time.sleep(600)\n"
    )
    group = ProcessGroup(tmp_path / "logs")
    a = group.start("closing", [sys.executable, "-c", closing])
    b = group.start("stuck", [sys.executable, "-c", stuck])
    group.wait_ready(a, idle_s=60)
    group.wait_ready(b, idle_s=60)
    group.stop_all(timeout_s=1.0)  # each stage 0.6 s: 1.8 s in all, over the grace
    assert a.proc.returncode == 0 and group.summary(a) == {"ok": True}
    assert b.proc.returncode == -signal.SIGKILL
    assert group.killed_at_stop == ["stuck"]


def test_a_child_that_fails_before_it_is_ready_is_named_with_its_reason(tmp_path):
    """A child's control pipe ends as it exits, and its log (where its reason is) is read a
    moment later: the launcher waits for the log's end before it says why, every time (an
    agent that could not reach its autopilot failed a run as "exited with code 1 before it
    was ready", its reason lost)."""
    from tetherlab.runtime.launcher import LaunchError, ProcessGroup

    failing = "import sys\nsys.stderr.write('stopped: the reason, in full\\n')\nsys.exit(1)\n"
    for k in range(8):  # the race went the wrong way at the first try more often than not
        group = ProcessGroup(tmp_path / f"logs{k}")
        try:
            child = group.start("failing", [sys.executable, "-c", failing])
            with pytest.raises(LaunchError) as err:
                group.wait_ready(child, idle_s=60)
        finally:
            group.stop_all()
        assert str(err.value) == (
            "failing exited with code 1 before it was ready: stopped: the reason, in full"
        )
