"""Whole rehearsals: `tetherlab run` starts the world, the autopilots, the ground station and
the agents as separate processes (real Zenoh, real MAVLink) and writes the report; checked
against the paper (section 5, Table 2), the planner and physics."""

from __future__ import annotations

import json
import shutil
import time

import numpy as np
import pytest
from procs import (
    WALL_CLOCK,
    Proc,
    free_mavlink_base,
    free_port,
    scenario,
    tetherlab,
    tetherlab_cmd,
)

from tetherlab.bus.access import roles_for
from tetherlab.bus.certs import make_certs
from tetherlab.bus.keys import world_key
from tetherlab.bus.session import open_session
from tetherlab.scenario import load_config, plan_scenario

VOLATILE = WALL_CLOCK


def _config(tmp_path, base, name="scenario.toml", extra=""):
    extra += f"\n[autopilot]\ntcp_base_port = {free_mavlink_base()}\n"
    path, _ = scenario(tmp_path, extra, base=base, name=name)
    return path


def _rehearse(path, out, *args, timeout=600):
    (report,) = _rehearse_together(path, [(out, args)], timeout=timeout)
    return report


def _rehearse_together(path, runs, timeout=600, exit_codes=(0,)):
    """Runs [(out, args)] of one scenario at once, each on ports of its own (MAVLink, the
    world's Zenoh endpoint): a lockstep run is a function of its seed
    whatever the load, and two of them waiting on their own round trips share two cores
    better than one after the other. Their reports, in order. `exit_codes`: what `run` may
    exit with (1: a run that is not `completed`, a degraded one)."""
    procs = []
    try:
        for k, (out, args) in enumerate(runs):
            own = (
                ["--set", f"autopilot.tcp_base_port={free_mavlink_base()}"]
                + ["--set", f'bus.world_endpoint="tcp/127.0.0.1:{free_port()}"']
                if k
                else []
            )  # (the args' own --set of either comes later, and wins)
            # no figures: `tetherlab report` makes them in the test that looks at them
            cmd = ["run", path, "--out", out, "--no-plots", *own, *args]
            procs.append(Proc(tetherlab_cmd() + [str(a) for a in cmd]))
        for run, (out, _) in zip(procs, runs, strict=True):
            code = run.p.wait(timeout=timeout)
            assert code in exit_codes, "".join(run.stderr)[-3000:]
            assert f"report: {out / 'report.md'}" in "".join(run.stdout)
    finally:
        for run in procs:
            run.end()
    return [json.loads((out / "report.json").read_text()) for out, _ in runs]


@pytest.fixture(scope="module")
def simulation(tmp_path_factory):
    """The paper's 3-UAV simulation, twice with the same seed: the second time on a secured
    bus (mutual TLS, the access policy by role: tests/test_bus_security.py), which must
    change nothing a report says."""
    tmp = tmp_path_factory.mktemp("simulation")
    make_certs(tmp / "certs", roles_for(3))
    secured = [
        "--set",
        f'bus.certs_dir="{tmp / "certs"}"',
        "--set",
        f'bus.world_endpoint="tls/127.0.0.1:{free_port()}"',
    ]
    # A world start-up timeout shorter than the start-up itself (autopilots, ground station
    # and agents started one stage after another, the agents planning: seconds): the
    # launcher, not the world's clock, times a run's start-up. (It is also what the world
    # then has to step once every process is ready.) 30 s of tracking, a 45 s plan.
    # (1 s: shorter than the start-up even when the agents' plans come from the suite's
    # plan cache, 1.4 s at the fastest seen; and time enough for the world's first step
    # once every process is ready)
    extra = "\n[world]\nstartup_timeout_s = 1.0\n\n[plan]\nduration_s = 45.0\n"
    path = _config(tmp, "simulation.toml", extra=extra)
    reports = _rehearse_together(
        path, [(tmp / "run1", ["--duration", "30"]), (tmp / "run2", ["--duration", "30", *secured])]
    )
    return path, reports, tmp


def test_the_world_waits_for_a_start_up_longer_than_its_own_timeout(simulation):
    """Issue 16's blocker: agents that plan for longer than world.startup_timeout_s (under
    load: over 60 s) made the world give up; a run's start-up is now timed by the launcher
    from the moment every process is ready, and waits for the planning's progress."""
    _, reports, tmp = simulation
    for k, report in zip((1, 2), reports, strict=True):
        assert report["status"] == "completed"
        log = (tmp / f"run{k}" / "logs" / "world.log").read_text().splitlines()
        (stepping,) = [json.loads(x[9:]) for x in log if x.startswith("STEPPING ")]
        assert stepping["waited_s"] > 1.0  # longer than the world alone would have waited
        agent = (tmp / f"run{k}" / "logs" / "agent1.log").read_text()
        # the agent plans what its mission tracks (30 s) and 1 s more, not the 45 s plan
        assert '"what": "planning", "done": 3101, "of": 3101' in agent


def test_simulation_converges_within_the_paper_s_limits(simulation):
    path, (report, _), _ = simulation
    cfg = load_config(path)
    assert report["status"] == "completed" and report["mode"] == "lockstep"
    assert report["window_s"] == [20.0, 30.0]  # the last 10 s of 30 s tracking
    assert report["payload"]["mean_error_m"] < 0.1
    assert report["payload"]["uwb"]["samples"] > 400  # 50 Hz over 10 s
    plan = plan_scenario(cfg, horizon_s=30.0)  # the tracked part
    for u in report["uavs"]:
        assert u["max_thrust_n"] <= cfg.uav.thrust_max_n
        # the paper's simulation asks for more than f_max only outside steady tracking: its
        # start's transient and landing (0.12-0.16 s of a rotor at full command, the same
        # with 2 s of tracking as with 30 s)
        assert 0.0 <= u["rotor_saturated_s"] < 0.5
        # the true tension against the planner's (an independent computation)
        planned = float(plan.tension_n[:, u["id"] - 1].mean())
        assert abs(u["tension_n"]["mean"] - planned) < 0.05 * planned
        # the ESO's estimate m ||ξ̂|| of the tether force, after convergence
        assert u["tension_estimate"]["mean_abs_error_n"] < 0.1 * u["tension_n"]["mean"]
        assert u["tension_n"]["min"] > 0.5 * cfg.scenario.tethers.tension_min_n
    assert report["tether_slack_events_window"] == 0


def test_same_seed_in_lockstep_gives_the_same_report(simulation):
    _, (a, b), tmp = simulation
    for k in VOLATILE:
        a.pop(k), b.pop(k)
    assert a == b
    # the schedule counts from the step at which the last agent began to wait (here 0: the
    # agents hold sim time still), not from the world's status of that wall-clock second;
    # start_s is for agents that tick while they wait (ArduPilot), 0.5 s after it
    missions = [json.loads((tmp / f"run{k}" / "mission.json").read_text()) for k in (1, 2)]
    assert missions[0] == missions[1]
    assert missions[0]["track_at_s"] == 0.0 and missions[0]["start_s"] == 0.5


def test_report_rebuilt_from_the_run_directory_equals_the_one_written(simulation):
    _, _, tmp = simulation
    out = tmp / "run1"
    # run with --no-plots: the report says so, and `tetherlab report` makes them
    assert not (out / "plots").exists()
    assert "Plots: not made (`tetherlab run --no-plots`)" in (out / "report.md").read_text()
    written = (out / "report.json").read_text()
    (out / "report.json").unlink()
    with tetherlab("report", out) as rp:
        assert rp.p.wait(timeout=120) == 0, "".join(rp.stderr)
    assert (out / "report.json").read_text() == written
    for name in ("fig09_3d.png", "fig10_payload_error.png", "fig11_tension.png"):
        assert (out / "plots" / name).stat().st_size > 10_000
    # the formation's shape at four instants, for a report read offline (issue 35)
    assert (out / "plots" / "formation_3d.png").stat().st_size > 10_000
    md = (out / "report.md").read_text()
    assert "[formation_3d.png](plots/formation_3d.png)" in md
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


def test_a_run_that_recorded_nothing_yet_is_reported_failed_not_a_traceback(simulation, tmp_path):
    """A report made while the run starts (its tables only headers: the compose file's
    report service run by an engine that did not wait for the station) says why it failed."""
    _, _, tmp = simulation
    run = tmp_path / "run"
    run.mkdir()
    for name in ("config.json", "mission.json"):
        shutil.copy(tmp / "run1" / name, run / name)
    for table in ("truth.csv", "agent1.csv", "agent2.csv", "agent3.csv", "uwb.csv"):
        lines = (tmp / "run1" / table).read_text().splitlines()
        (run / table).write_text(lines[0] + "\n")
    with tetherlab("report", run) as rp:
        assert rp.p.wait(timeout=120) == 0, "".join(rp.stderr)
    report = json.loads((run / "report.json").read_text())
    assert report["status"] == "failed"
    assert report["reason"] == "UAV 1 has no tracking sample in the report's window"


def test_outdoor_flies_from_take_off_to_landing(tmp_path):
    # the formation holds from 8 s: tracking from 20 s (not the scenario's 40), 15 s of it
    extra = "\n[mission]\ntrack_at_s = 20.0\n\n[report]\nsettle_s = 5.0\n"
    path = _config(tmp_path, "outdoor.toml", extra=extra)
    report = _rehearse(path, tmp_path / "run", "--duration", "15")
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
    UAV's sensor and tick must find none while agent 1 runs; its own tick, which brings its
    position samples, must find one."""
    path = _config(tmp_path, "simulation.toml")
    cfg = load_config(path)
    run, endpoint = cfg.scenario.bus.run, cfg.scenario.bus.world_endpoint
    with open_session(endpoint, listen=True) as session:  # this test is the Zenoh hub
        pubs = {
            name: session.declare_publisher(world_key(run, *key))
            for name, key in {
                "own tick": ("tick", 1),
                "truth": ("truth",),
                "uwb": ("uwb",),
                "uav2 optitrack": ("optitrack", 2),
                "uav2 tick": ("tick", 2),
            }.items()
        }
        with tetherlab("autopilot", path, "--id", 1) as ap:
            ap.json_line("READY ")
            with tetherlab("agent", path, "--id", 1) as agent:
                ready = agent.json_line("READY ")
                # its own tick, which the autopilot's world/1/* matches too: the agent says
                assert world_key(run, "tick", 1) in ready["subscriptions"]
                assert world_key(run, "optitrack", 1) not in ready["subscriptions"]
                limit = time.monotonic() + 30
                while not pubs["own tick"].matching_status.matching:
                    assert time.monotonic() < limit, "the agent's subscription never showed"
                    time.sleep(0.05)
                for name in ("truth", "uwb", "uav2 optitrack", "uav2 tick"):
                    assert not pubs[name].matching_status.matching, name


def test_an_agent_s_record_starts_unknown_not_at_zero(simulation):
    """Issue 16: agentI.csv began with rows of zeros (a position at the origin, a zero
    command) before the agent knew anything; those fields are NaN until known, and every
    tracking row is finite."""
    _, _, tmp = simulation
    rows = np.genfromtxt(
        tmp / "run1" / "agent1.csv", delimiter=",", names=True, dtype=None, encoding="utf-8"
    )
    # the ground station records from when its subscription's route exists: the first row
    # it sees may be the agent's "start" or, on a busy machine, already its "mission" state
    assert rows[0]["phase"] in ("start", "mission")
    before = rows[np.isin(rows["phase"], ("start", "mission"))]
    for c in ("pos_des_m_x", "xi_est_m_s2_z", "accel_cmd_m_s2_y"):
        assert np.all(np.isnan(before[c])), c
    track = rows[rows["phase"] == "track"]
    assert len(track) > 100
    for c in rows.dtype.names[3:]:
        assert np.all(np.isfinite(track[c])), c


def test_the_report_names_the_largest_snatch_load(simulation):
    """Issue 13: every slack -> taut engagement's impulse is recorded, and the report gives
    the largest with the peak a line of tethers.stiffness_n_m would carry: J sqrt(k / μ),
    μ = m_uav m_p / (m_uav + m_p) (the paper's start: tethers slack and re-engage)."""
    path, reports, _ = simulation
    cfg = load_config(path)
    s = reports[0]["snatch"]
    taut = [e for e in reports[0]["events"] if e["kind"] == "tether_taut"]
    assert s["events"] == len(taut) > 0
    assert s["max_impulse_n_s"] == max(e["impulse_n_s"] for e in taut) > 0
    mu = cfg.uav.mass_kg * cfg.payload.mass_kg / (cfg.uav.mass_kg + cfg.payload.mass_kg)
    k = cfg.scenario.tethers.stiffness_n_m
    assert s["max_peak_tension_n"] == pytest.approx(
        s["max_impulse_n_s"] * np.sqrt(k / mu), rel=1e-3
    )


def test_the_report_says_how_late_each_process_heard_the_world(simulation):
    """Issue 15: each process's receive lag of the world's stamped messages (the world's
    wall clock at publication against the receiver's at arrival): every agent heard every
    tick of its flight (a tick per 0.1 s of the 30 s it tracked), the ground station the
    world's status (once a second of wall time); on one host the lag is never negative, and
    the report's line names every process."""
    _, _, tmp = simulation
    for k in (1, 2):  # from the files: another test drops the wall-clock figures it was given
        lags = json.loads((tmp / f"run{k}" / "report.json").read_text())["receive_lag_ms"]
        run = json.loads((tmp / f"run{k}" / "run.json").read_text())
        stepping_s = run["summaries"]["world"]["wall_time_s"]
        assert set(lags) == {"agent1", "agent2", "agent3", "gcs"}
        for name, lag in lags.items():
            assert 0.0 <= lag["p50"] <= lag["p99"] <= lag["max"], name
            assert lag["of"] == ("world tick" if name.startswith("agent") else "world status")
        # agents: a tick per 0.1 s of sim time; the status: every 1.0-1.5 s of the world's
        # wall time (mid-way between ticks, a frame's time or so late), as many as this
        # machine's speed made
        assert all(lags[f"agent{i}"]["samples"] >= 300 for i in (1, 2, 3))
        assert (stepping_s - 0.5) // 1.5 <= lags["gcs"]["samples"] <= stepping_s // 1.0 + 1
    md = (tmp / "run1" / "report.md").read_text()
    assert "Receive lag of the world's messages" in md and "agent3 " in md


def test_the_world_stops_stepping_when_the_run_is_over(simulation):
    """Issue 32: the world stepped on, ungated, from the ground station's "run over" to the
    launcher's SIGINT (96.8 s of sim for a run over at 88.0 s), and the real-time factor
    counted it. Now it stops on the station's word, and its figures end at the agents' last
    tick, which the station names: that sim time over the wall time the world ticked it at."""
    _, _, tmp = simulation
    for k in (1, 2):
        d = tmp / f"run{k}"
        run = json.loads((d / "run.json").read_text())
        world = run["summaries"]["world"]
        events = [json.loads(x) for x in (d / "events.jsonl").read_text().splitlines()]
        (over,) = [e for e in events if e.get("what") == "run over"]
        assert world["stop_reason"] == f"run over ({over['reason']})"
        assert world["sim_time_s"] == over["t_s"] == run["sim_time_s"]
        # stepped past it: the station's catch-up (its vehicles' telemetry past the agents'
        # last tick) and the hop of its word to the world, well under a second of sim time
        assert over["t_s"] <= world["stepped_s"] < over["t_s"] + 1.0
        rtf = world["sim_time_s"] / world["wall_time_s"]
        assert run["real_time_factor"] == pytest.approx(rtf)
        assert world["wall_time_s"] < run["wall_time_s"]
