"""Whole rehearsals: `tetherlab run` starts the world, the autopilots, the ground station and
the agents as separate processes (real Zenoh, real MAVLink) and writes the report; checked
against the paper (section 5, Table 2), the planner and physics."""

from __future__ import annotations

import json
import os
import shutil
import signal
import time

import numpy as np
import pytest
from conftest import tetherlab_cmd
from procs import Proc, free_port, scenario, tetherlab

from tetherlab.bus.keys import world_key
from tetherlab.bus.session import open_session
from tetherlab.config import load_config
from tetherlab.scenario import plan_scenario

VOLATILE = ("wall_time_s", "real_time_factor")  # wall-clock figures: never equal twice


def _config(tmp_path, base, name="scenario.toml", extra=""):
    extra += f"\n[autopilot]\ntcp_base_port = {free_port()}\n"
    path, _ = scenario(tmp_path, extra, base=base, name=name)
    return path


def _rehearse(path, out, *args, timeout=600):
    with tetherlab("run", path, "--out", out, *args) as run:
        code = run.p.wait(timeout=timeout)
        assert code == 0, "".join(run.stderr)[-3000:]
        stdout = "".join(run.stdout)
    assert f"report: {out / 'report.md'}" in stdout
    return json.loads((out / "report.json").read_text())


@pytest.fixture(scope="module")
def simulation(tmp_path_factory):
    """The paper's 3-UAV simulation, twice with the same seed."""
    tmp = tmp_path_factory.mktemp("simulation")
    # A world start-up timeout shorter than the start-up itself (autopilots, ground station
    # and agents started one stage after another, the agents planning: seconds): the
    # launcher, not the world's clock, times a run's start-up. (It is also what the world
    # then has to step once every process is ready.) 40 s of tracking, a 60 s plan.
    extra = "\n[world]\nstartup_timeout_s = 1.5\n\n[plan]\nduration_s = 60.0\n"
    path = _config(tmp, "simulation.toml", extra=extra)
    return path, [_rehearse(path, tmp / f"run{k}", "--duration", "40") for k in (1, 2)], tmp


def test_the_world_waits_for_a_start_up_longer_than_its_own_timeout(simulation):
    """Issue 16's blocker: agents that plan for longer than world.startup_timeout_s (under
    load: over 60 s) made the world give up; a run's start-up is now timed by the launcher
    from the moment every process is ready, and waits for the planning's progress."""
    _, reports, tmp = simulation
    for k, report in zip((1, 2), reports, strict=True):
        assert report["status"] == "completed"
        log = (tmp / f"run{k}" / "logs" / "world.log").read_text().splitlines()
        (stepping,) = [json.loads(x[9:]) for x in log if x.startswith("STEPPING ")]
        assert stepping["waited_s"] > 1.5  # longer than the world alone would have waited
        agent = (tmp / f"run{k}" / "logs" / "agent1.log").read_text()
        assert '"what": "planning", "done": 6001, "of": 6001' in agent


def test_simulation_converges_within_the_paper_s_limits(simulation):
    path, (report, _), _ = simulation
    cfg = load_config(path)
    assert report["status"] == "completed" and report["mode"] == "lockstep"
    assert report["window_s"] == [20.0, 40.0]  # the last 20 s of 40 s tracking
    assert report["payload"]["mean_error_m"] < 0.1
    assert report["payload"]["uwb"]["samples"] > 800  # 50 Hz over 20 s
    plan = plan_scenario(cfg)
    for u in report["uavs"]:
        assert u["thrust_within_f_max"] and u["max_thrust_n"] <= cfg.uav.thrust_max_n
        # the true tension against the planner's (an independent computation)
        planned = float(plan.tension_n[:, u["id"] - 1].mean())
        assert abs(u["tension_n"]["mean"] - planned) < 0.05 * planned
        # the ESO's estimate m ||ξ̂|| of the tether force, after convergence
        assert u["tension_estimate"]["mean_abs_error_n"] < 0.1 * u["tension_n"]["mean"]
        assert u["tension_n"]["min"] > 0.5 * cfg.scenario.tethers.tension_min_n
    assert report["tether_slack_events_window"] == 0


def test_same_seed_in_lockstep_gives_the_same_report(simulation):
    _, (a, b), _ = simulation
    for k in VOLATILE:
        a.pop(k), b.pop(k)
    assert a == b


def test_report_rebuilt_from_the_run_directory_equals_the_one_written(simulation):
    _, _, tmp = simulation
    out = tmp / "run1"
    written = (out / "report.json").read_text()
    (out / "report.json").unlink()
    with tetherlab("report", out) as rp:
        assert rp.p.wait(timeout=120) == 0, "".join(rp.stderr)
    assert (out / "report.json").read_text() == written
    for name in ("fig09_3d.png", "fig10_payload_error.png", "fig11_tension.png"):
        assert (out / "plots" / name).stat().st_size > 10_000
    md = (out / "report.md").read_text()
    assert "| 1 |" in md and "UWB" in md
    for i in (1, 2, 3):
        assert (out / f"vehicle{i}.tlog").stat().st_size > 10_000
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["scenario"]["name"] == "simulation" and cfg["uav"]["thrust_max_n"] == 20.0


def test_the_rebuilt_report_judges_a_recorded_run(simulation, tmp_path):
    """`tetherlab report` re-judges from the data: the same recorded run, held to a limit
    its centimetre errors exceed, is degraded and says which UAV and which key."""
    _, _, tmp = simulation
    run = tmp_path / "run"
    shutil.copytree(tmp / "run1", run)
    cfg = json.loads((run / "config.json").read_text())
    cfg["scenario"]["report"]["max_mean_error_m"] = 0.001
    (run / "config.json").write_text(json.dumps(cfg))
    with tetherlab("report", run) as rp:
        assert rp.p.wait(timeout=120) == 0, "".join(rp.stderr)
    report = json.loads((run / "report.json").read_text())
    assert report["status"] == "degraded"
    assert "UAV 1: mean tracking error 0.00" in report["reason"]
    assert "report.max_mean_error_m = 0.001 m" in report["reason"]
    assert "Status **degraded**" in (run / "report.md").read_text()


def test_indoor_proposed_controller_beats_pid_as_in_table_2(tmp_path):
    path = _config(tmp_path, "indoor.toml")
    eso = _rehearse(path, tmp_path / "eso", "--duration", "30")
    pid = _rehearse(path, tmp_path / "pid", "--duration", "30", "--controller", "pid")
    assert eso["controller"] == "eso" and pid["controller"] == "pid"
    for e, p in zip(eso["uavs"], pid["uavs"], strict=True):
        assert e["std_error_m"] < p["std_error_m"] and e["max_error_m"] < p["max_error_m"]
        # centimetres, as Table 2 (0.04-0.05 m means, 0.06-0.08 m maxima)
        assert 0.005 < e["mean_error_m"] < 0.1 and e["max_error_m"] < 0.3
    with tetherlab("compare", tmp_path / "eso", tmp_path / "pid") as cmp:
        assert cmp.p.wait(timeout=60) == 0
        table = "".join(cmp.stdout)
    assert table.count("(↓)") >= 4  # std and max of both UAVs at least


def test_outdoor_flies_from_take_off_to_landing(tmp_path):
    path = _config(tmp_path, "outdoor.toml")
    report = _rehearse(path, tmp_path / "run", "--duration", "30")
    assert report["status"] == "completed"
    for i in (1, 2):
        phases = [
            e["phase"] for e in report["events"] if e["kind"] == "phase" and e["body"] == f"uav{i}"
        ]
        assert phases == ["mission", "takeoff", "formation", "track", "land", "done"]
    assert {e["body"] for e in report["events"] if e["kind"] == "liftoff"} >= {"uav1", "uav2"}
    assert {e["body"] for e in report["events"] if e["kind"] == "touchdown"} >= {"uav1", "uav2"}
    for u in report["uavs"]:
        assert np.isfinite(u["mean_error_m"]) and u["samples"] == 101
    assert np.isfinite(report["payload"]["uwb"]["mean_error_m"])


def test_agents_never_subscribe_to_payload_or_truth(tmp_path):
    """Zenoh itself says which keys have a subscriber: publishers of truth, UWB and another
    UAV's sensor must find none while agent 1 runs; its own sensor stream must find one."""
    path = _config(tmp_path, "simulation.toml")
    cfg = load_config(path)
    run, endpoint = cfg.scenario.bus.run, cfg.scenario.bus.world_endpoint
    with open_session(endpoint, listen=True) as session:  # this test is the Zenoh hub
        pubs = {
            name: session.declare_publisher(world_key(run, *key))
            for name, key in {
                "own optitrack": ("optitrack", 1),
                "truth": ("truth",),
                "uwb": ("uwb",),
                "uav2 optitrack": ("optitrack", 2),
                "uav2 tick": ("tick", 2),
            }.items()
        }
        with tetherlab("autopilot", path, "--id", 1) as ap:
            ap.json_line("READY ")
            with tetherlab("agent", path, "--id", 1) as agent:
                agent.json_line("READY ")
                limit = time.monotonic() + 30
                while not pubs["own optitrack"].matching_status.matching:
                    assert time.monotonic() < limit, "the agent's subscription never showed"
                    time.sleep(0.05)
                for name in ("truth", "uwb", "uav2 optitrack", "uav2 tick"):
                    assert not pubs[name].matching_status.matching, name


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
    run = Proc(tetherlab_cmd() + ["run", str(path), "--out", str(out)])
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
        (pid,) = [p for p in _pids_of("autopilot", str(path)) if "2" in _argv(p)]
        os.kill(pid, signal.SIGKILL)
        assert run.p.wait(timeout=120) == 1
    finally:
        run.end()
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed"
    assert info["reason"].startswith("autopilot2 exited with code -9 (SIGKILL)")
    assert "autopilot2 exited" in "".join(run.stderr)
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
    for word in ("world", "autopilot", "agent", "gcs"):
        assert not _pids_of(word, str(path)), word


def test_realtime_rehearsal_flies_on_the_wall_clock(tmp_path):
    extra = "\n[mission]\ntrack_at_s = 8.0\ntrack_s = 12.0\n\n[report]\nsettle_s = 4.0\n"
    path, _ = scenario(
        tmp_path, extra + f"\n[autopilot]\ntcp_base_port = {free_port()}\n", base="single.toml"
    )
    out = tmp_path / "run"
    t0 = time.monotonic()
    report = _rehearse(path, out, "--realtime")
    wall = time.monotonic() - t0
    assert report["mode"] == "realtime" and report["status"] == "completed"
    assert wall > 20.0  # 8 s to the start, 12 s of tracking, paced by the wall clock
    assert report["real_time_factor"] == pytest.approx(1.0, abs=0.2)
    (uav,) = report["uavs"]
    assert uav["mean_error_m"] < 0.1
    agent = json.loads((out / "run.json").read_text())["summaries"]["agent1"]
    assert agent["tick_interval_ms_median"] == pytest.approx(100.0, abs=5.0)


def test_two_rehearsals_share_the_machine_with_an_instance_option(tmp_path):
    """Issue 16: a second run on the default ports failed (port 7447, MAVLink 5760); with
    `--instance K` every port moves (Zenoh + K, MAVLink + 200 K) and both fly, each with the
    report of the same seed (lockstep: the same figures)."""
    path = _config(tmp_path, "single.toml", extra="\n[report]\nsettle_s = 3.0\n")
    runs = {
        k: Proc(
            tetherlab_cmd()
            + ["run", str(path), "--instance", str(k), "--duration", "8", "--out"]
            + [str(tmp_path / f"i{k}")]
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
    base = load_config(path).scenario
    for k, c in zip(runs, configs, strict=True):
        port = int(base.bus.world_endpoint.rsplit(":", 1)[1])
        assert c["scenario"]["bus"]["world_endpoint"].endswith(f":{port + k}")
        assert c["scenario"]["autopilot"]["tcp_base_port"] == base.autopilot.tcp_base_port + 200 * k
    for r in reports:
        for key in VOLATILE:
            r.pop(key)
    assert reports[0]["status"] == "completed" and reports[0] == reports[1]


def test_a_hung_agent_is_a_stalled_run_not_a_completed_one(tmp_path):
    """Issue 12: an agent stopped with SIGSTOP held sim time still (lockstep waits time out
    one after another), and the run later ended `completed`. Sim time advancing less than
    1 % of the wall time over world.stall_timeout_s fails the run, saying so."""
    path = _config(tmp_path, "single.toml", extra="\n[world]\nstall_timeout_s = 10.0\n")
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
    assert "world.stall_timeout_s = 10" in info["reason"]


def test_a_world_killed_with_sigkill_keeps_its_last_second(tmp_path):
    """Issue 12: kill -9 of the world lost its events file and its summary (buffered); the
    world flushes them every second."""
    path = _config(tmp_path, "single.toml")
    out = tmp_path / "run"
    run = _run_until_tracking(path, out)
    try:
        (pid,) = _pids_of("world", str(path))
        os.kill(pid, signal.SIGKILL)
        assert run.p.wait(timeout=120) == 1
    finally:
        run.end()
    events = [json.loads(x) for x in (out / "world_events.jsonl").read_text().splitlines()]
    assert any(e["kind"] == "liftoff" and e["body"] == "uav1" for e in events)
    summary = json.loads((out / "world_summary.json").read_text())
    assert summary["sim_time_s"] > 10.0  # tracking had begun (track_at_s = 15 s)
    rows = (out / "truth.csv").read_text().splitlines()
    assert float(rows[-1].split(",")[0]) >= summary["sim_time_s"] - 0.01  # a truth period
