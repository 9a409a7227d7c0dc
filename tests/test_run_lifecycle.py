"""A run's life as processes: one that dies, Ctrl-C, a hung agent, a killed world, two runs
on one machine, realtime (`tetherlab run` with real processes, real Zenoh and MAVLink)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import tetherlab_cmd
from procs import Proc, free_mavlink_base, free_port_block, scenario
from test_rehearsal import VOLATILE, _config, _rehearse

from tetherlab.scenario import load_config


def _pids_of(word: str, marker: str) -> list[int]:
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                cmd = open(f"/proc/{d}/cmdline", "rb").read().split(b"\0")
            except OSError:
                continue
            if word.encode() in cmd and any(marker.encode() in c for c in cmd):
                pids.append(int(d))
    return pids


def _run_until_tracking(path, out) -> Proc:
    """`tetherlab run` in the background, returned once its progress says "track" (off a
    terminal it prints a progress line per 10 %, naming the agents' phases)."""
    run = Proc(tetherlab_cmd() + ["run", str(path), "--out", str(out), "--no-plots"])
    limit = time.monotonic() + 300
    while "track" not in "".join(run.stderr):
        if time.monotonic() > limit or run.p.poll() is not None:
            run.end()
            raise AssertionError("".join(run.stderr)[-3000:])
        time.sleep(0.2)
    return run


def test_a_process_that_dies_mid_run_is_named_and_the_data_kept(tmp_path):
    path = _config(tmp_path, "indoor.toml")
    out = tmp_path / "run"
    run = _run_until_tracking(path, out)
    try:
        (pid,) = [p for p in _pids_of("agent", str(path)) if "2" in _argv(p)]
        os.kill(pid, signal.SIGKILL)
        assert run.p.wait(timeout=120) == 1
    finally:
        run.end()
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed"
    assert info["reason"].startswith("agent2 exited with code -9 (SIGKILL)")
    assert "agent2 exited" in "".join(run.stderr)
    truth = (out / "truth.csv").read_text().splitlines()
    assert len(truth) > 1000  # recorded up to the failure, and kept
    assert (out / "agent1.csv").stat().st_size > 1000
    # every other process was stopped
    assert not _pids_of("world", str(path)) and not _pids_of("agent", str(path))


def _argv(pid: int) -> list[str]:
    return open(f"/proc/{pid}/cmdline", "rb").read().decode().split("\0")


def test_ctrl_c_stops_every_process_and_keeps_the_run(tmp_path):
    path = _config(tmp_path, "indoor.toml")
    out = tmp_path / "run"
    run = _run_until_tracking(path, out)
    try:
        run.p.send_signal(signal.SIGINT)
        assert run.p.wait(timeout=120) == 1
    finally:
        run.end()
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and info["reason"] == "interrupted (SIGINT)"
    assert all(code is not None for code in info["exit_codes"].values())
    assert info["summaries"]["world"]["stop_reason"] == "signal SIGINT"
    assert len((out / "truth.csv").read_text().splitlines()) > 100
    for word in ("world", "agent", "gcs"):
        assert not _pids_of(word, str(path)), word


def test_realtime_rehearsal_flies_on_the_wall_clock(tmp_path):
    extra = "\n[mission]\ntrack_at_s = 4.0\ntrack_s = 4.0\n\n[report]\nsettle_s = 2.0\n"
    path, _ = scenario(
        tmp_path,
        extra + f"\n[autopilot]\ntcp_base_port = {free_mavlink_base()}\n",
        base="single.toml",
    )
    out = tmp_path / "run"
    t0 = time.monotonic()
    report = _rehearse(path, out, "--realtime")
    wall = time.monotonic() - t0
    assert report["mode"] == "realtime" and report["status"] == "completed"
    assert wall > 8.0  # 4 s to the start, 4 s of tracking, paced by the wall clock
    assert report["real_time_factor"] == pytest.approx(1.0, abs=0.2)
    (uav,) = report["uavs"]
    assert uav["mean_error_m"] < 0.1
    summaries = json.loads((out / "run.json").read_text())["summaries"]
    assert summaries["agent1"]["tick_interval_ms_median"] == pytest.approx(100.0, abs=5.0)
    # the world asked for SCHED_FIFO ([world] realtime_priority = 49) and says what it got:
    # what a process of this machine's is granted
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))"
    granted = subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0
    scheduling = summaries["world"]["scheduling"]
    # and the agent for its flight, below the world (the one agent at [agent]
    # realtime_priority = 1)
    agent = summaries["agent1"]["scheduling"]
    if granted:
        assert scheduling == "SCHED_FIFO 49" and agent == "SCHED_FIFO 1"
    else:
        assert scheduling.startswith("normal (SCHED_FIFO 49 refused: "), scheduling
        assert agent.startswith("normal (SCHED_FIFO 1 refused: "), agent
    text = (out / "report.md").read_text()
    assert f"The world ran at {scheduling}." in text and f"The agents ran at {agent}." in text


def test_two_rehearsals_share_the_machine_with_an_instance_option(tmp_path):
    """Issue 16: a second run on the default ports failed (port 7447, MAVLink 5760); with
    `--instance K` every port moves (Zenoh + K, MAVLink + 200 K) and both fly, each with the
    report of the same seed (lockstep: the same figures)."""
    path = _config(tmp_path, "single.toml", extra="\n[report]\nsettle_s = 3.0\n")
    # ports of this test's own for instances 0..2, every one of them checked free (the
    # instances' moved ones too: a test beside this one may hold any other)
    own = {
        "bus.world_endpoint": f'"tcp/127.0.0.1:{free_port_block(3)}"',
        "autopilot.tcp_base_port": str(free_mavlink_base(slots=60)),
    }
    sets = [a for k, v in own.items() for a in ("--set", f"{k}={v}")]
    runs = {
        k: Proc(
            tetherlab_cmd()
            + ["run", str(path), "--instance", str(k), "--duration", "8", "--no-plots", "--out"]
            + [str(tmp_path / f"i{k}"), *sets]
        )
        for k in (1, 2)
    }
    try:
        for run in runs.values():
            assert run.p.wait(timeout=300) == 0, "".join(run.stderr)[-3000:]
    finally:
        for run in runs.values():
            run.end()
    reports = [json.loads((tmp_path / f"i{k}" / "report.json").read_text()) for k in runs]
    configs = [json.loads((tmp_path / f"i{k}" / "config.json").read_text()) for k in runs]
    base = load_config(path, {k: json.loads(v) for k, v in own.items()}).scenario
    for k, c in zip(runs, configs, strict=True):
        port = int(base.bus.world_endpoint.rsplit(":", 1)[1])
        assert c["scenario"]["bus"]["world_endpoint"].endswith(f":{port + k}")
        assert c["scenario"]["autopilot"]["tcp_base_port"] == base.autopilot.tcp_base_port + 200 * k
    for r in reports:
        for key in VOLATILE:
            r.pop(key)
    assert reports[0]["status"] == "completed" and reports[0] == reports[1]
    # two lockstep worlds on the machine at once, each at [world] lockstep_nice (-10) if
    # granted: a world no agent holds back any more steps flat out, and at a realtime
    # priority it starved the other run's processes; it says what it got
    probe = "import os; os.setpriority(os.PRIO_PROCESS, 0, -10)"
    granted = subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0
    for k in runs:
        world = json.loads((tmp_path / f"i{k}" / "world_summary.json").read_text())
        if granted:
            assert world["scheduling"] == "nice -10"
        else:
            assert world["scheduling"].startswith("normal (nice -10 refused: ")


def test_a_hung_agent_is_a_stalled_run_not_a_completed_one(tmp_path):
    """Issue 12: an agent stopped with SIGSTOP held sim time still (lockstep waits time out
    one after another), and the run later ended `completed`. Sim time advancing less than
    1 % of the wall time over world.stall_timeout_s fails the run, saying so."""
    path = _config(tmp_path, "single.toml", extra="\n[world]\nstall_timeout_s = 3.0\n")
    out = tmp_path / "run"
    run = _run_until_tracking(path, out)
    (pid,) = _pids_of("agent", str(path))
    try:
        os.kill(pid, signal.SIGSTOP)
        assert run.p.wait(timeout=180) == 1
    finally:
        if _pids_of("agent", str(path)):
            os.kill(pid, signal.SIGCONT)
        run.end()
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and info["reason"].startswith("stalled: sim time advanced")
    assert "world.stall_timeout_s = 3" in info["reason"]


def _flushed_sim_time(out) -> float:
    try:
        return json.loads((out / "world_summary.json").read_text())["sim_time_s"]
    except (OSError, ValueError, KeyError):  # not written yet, or caught mid-write
        return 0.0


def test_a_world_killed_with_sigkill_keeps_its_last_second(tmp_path):
    """Issue 12: kill -9 of the world lost its events file and its summary (buffered); the
    world flushes them every second of wall time (at a lockstep speed of 8x that is 8 s of
    sim time, so the kill waits for a flushed summary past 10 s, as a reader of the run
    directory would see it mid-run)."""
    path = _config(tmp_path, "single.toml")
    out = tmp_path / "run"
    run = _run_until_tracking(path, out)
    limit = time.monotonic() + 120
    try:
        while _flushed_sim_time(out) <= 10.0:
            assert time.monotonic() < limit and run.p.poll() is None, "".join(run.stderr)[-3000:]
            time.sleep(0.05)
        (pid,) = _pids_of("world", str(path))
        os.kill(pid, signal.SIGKILL)
        assert run.p.wait(timeout=120) == 1
    finally:
        run.end()
    events = [json.loads(x) for x in (out / "world_events.jsonl").read_text().splitlines()]
    assert any(e["kind"] == "liftoff" and e["body"] == "uav1" for e in events)
    summary = json.loads((out / "world_summary.json").read_text())
    assert summary["sim_time_s"] > 10.0  # what was on disk before the kill is still there
    rows = (out / "truth.csv").read_text().splitlines()
    assert float(rows[-1].split(",")[0]) >= summary["sim_time_s"] - 0.01  # a truth period


def test_a_tetherlab_folder_in_the_working_directory_is_not_what_the_run_starts(tmp_path):
    """The launcher starts its children with `python -m tetherlab`, which puts the working
    directory first on the import path: run from a folder holding another checkout's
    tetherlab/, the children were that one. They are the installed tetherlab (-P)."""
    decoy = tmp_path / "tetherlab"
    decoy.mkdir()
    (decoy / "__init__.py").write_text('raise SystemExit("the tetherlab/ of the folder")\n')
    path = _config(tmp_path, "single.toml")
    cmd = tetherlab_cmd() + ["run", str(path), "--out", str(tmp_path / "run"), "--no-plots"]
    cmd += ["--duration", "2", "--set", "report.settle_s=1"]
    run = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert json.loads((tmp_path / "run" / "run.json").read_text())["status"] == "completed"
