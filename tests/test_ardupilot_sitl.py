"""Against a real ArduCopter SITL binary (never shipped; CI has none): set
TETHERLAB_ARDUCOPTER to the path of one built from ArduPilot's source
(./waf configure --board sitl && ./waf copter: build/sitl/bin/arducopter). Skipped otherwise.

`tetherlab run configs/simulation.toml --autopilot ardupilot:PATH` flies the three UAVs and
the payload from the ground; the errors are of the order of the built-in autopilot's
(centimetres: a few times what was measured, docs/gcs.md)."""

import json
import os
import signal
import time
from pathlib import Path

import pytest
from mav import mavutil  # mav sets MAVLINK20 before pymavlink loads (else: v1 for all tests)
from procs import scenario, tetherlab

ARDUCOPTER = os.environ.get("TETHERLAB_ARDUCOPTER")
pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(
        not ARDUCOPTER or not Path(ARDUCOPTER).is_file(),
        reason="set TETHERLAB_ARDUCOPTER to an arducopter SITL binary",
    ),
]


def simulation_with_arducopter(tmp_path: Path, out: Path, *args: str):
    """The shipped simulation on a bus and SITL instances of its own (instance_base moves
    every SITL port), so that it shares the machine with a user's run."""
    base = 20 + 3 * (os.getpid() % 40)
    path, _ = scenario(tmp_path, f"\n[ardupilot]\ninstance_base = {base}\n")
    return tetherlab("run", path, "--autopilot", f"ardupilot:{ARDUCOPTER}", "--out", out, *args)


def test_simulation_flown_by_arducopter(tmp_path):
    out = tmp_path / "run"
    with simulation_with_arducopter(tmp_path, out) as run:
        assert run.p.wait(timeout=1800) == 0, "".join(run.stderr)[-3000:]
    report = json.loads((out / "report.json").read_text())
    phases = [e["phase"] for e in report["events"] if e["kind"] == "phase" and e["body"] == "uav1"]
    assert phases == ["mission", "takeoff", "formation", "track", "land", "done"]
    # measured: 12-13 mm (UAVs) and 12 mm (payload), against the built-in autopilot's 9 / 8
    for u in report["uavs"]:
        assert u["mean_error_m"] < 0.05 and u["rotor_saturated_s"] is not None
    assert report["payload"]["mean_error_m"] < 0.05
    world = json.loads((out / "world_summary.json").read_text())
    assert world["json_restarts"] == {} and world["ardupilot_uavs"] == [1, 2, 3]
    assert all((out / f"vehicle{i}.tlog").stat().st_size > 10_000 for i in (1, 2, 3))
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "completed"
    for i in (1, 2, 3):
        # every parameter of the profile's file was found, under the name this build knows,
        # with its value; the .tlog holds what the ground station counted (flushed, closed)
        params = info["summaries"][f"agent{i}"]["params"]
        wanted = (out / f"ardupilot{i}" / "defaults.parm").read_text()
        assert params["checked"] == len(set(_param_names(wanted))) and params["written"] == []
        assert info["summaries"]["gcs"]["tlog_messages"][f"vehicle{i}"] > 1000
    # SITL framed at the world's 800 Hz (SIM_RATE_HZ) and ArduCopter's loop held its 400 Hz
    # (its dataflash log's performance records, after boot); the frames count to the stop,
    # stepped_s (sim_time_s ends at the run's end, a few frames before)
    assert world["frames"] / world["stepped_s"] == pytest.approx(800, rel=1e-3)
    assert world["sim_time_s"] <= world["stepped_s"]
    log = mavutil.mavlink_connection(str(next((out / "ardupilot1" / "logs").glob("*.BIN"))))
    rates = []
    while (pm := log.recv_match(type="PM")) is not None:
        rates.append(pm.LR)
    assert len(rates) > 5 and min(rates[1:]) >= 399


def _param_names(parm_text: str) -> list[str]:
    """The names a defaults.parm holds, each old name counted as its parameter's."""
    from tetherlab.backends.ardupilot.params import canonical

    rows = [ln.split()[0] for ln in parm_text.splitlines() if ln.strip() and ln[0] != "#"]
    return [canonical(n) for n in rows]


def test_a_sitl_that_dies_is_named_and_the_run_keeps_its_data(tmp_path):
    out = tmp_path / "run"
    with simulation_with_arducopter(tmp_path, out) as run:
        # kill instance 2 once the UAVs are up: the ground station records each phase
        deadline = time.monotonic() + 900
        events = out / "events.jsonl"
        while not (events.is_file() and '"formation"' in events.read_text()):
            assert time.monotonic() < deadline and run.p.poll() is None
            time.sleep(0.5)
        pid = next(
            int(p.name)
            for p in Path("/proc").iterdir()
            if p.name.isdigit()
            and b"--sysid\x002\x00" in (p / "cmdline").read_bytes()
            and str(out).encode() in (p / "cmdline").read_bytes()
        )
        os.kill(pid, signal.SIGKILL)
        assert run.p.wait(timeout=300) == 1
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and info["reason"].startswith("ardupilot2 exited")
    assert "SIGKILL" in info["reason"] and "Waiting for connection" not in info["reason"]
    assert (out / "truth.csv").stat().st_size > 0 and (out / "agent2.csv").stat().st_size > 0


def test_a_lockstep_run_with_arducopter_is_the_same_every_time(tmp_path):
    """Same seed, same report, with ArduPilot too: SITL answers on sim time, and what the
    agents do with its answers and with the mission lands on the same steps every run (its
    parameters given a fixed time, the mission's start_s; docs/agents.md). Before, runs of one
    commit ended in one of five reports."""
    reports = []
    for k in (1, 2):
        out = tmp_path / f"run{k}"
        with simulation_with_arducopter(tmp_path, out, "--duration", "21", "--no-plots") as run:
            assert run.p.wait(timeout=1800) == 0, "".join(run.stderr)[-3000:]
        report = json.loads((out / "report.json").read_text())
        reports.append(
            (
                [u["mean_error_m"] for u in report["uavs"]],
                report["payload"],
                # the agents' phases and the world's events (the station's view of each
                # vehicle's MAVLink is ordered by when its links delivered)
                [e for e in report["events"] if e["kind"] != "vehicle"],
            )
        )
        info = json.loads((out / "run.json").read_text())
        assert all(info["summaries"][f"agent{i}"]["mission_late_s"] is None for i in (1, 2, 3))
    assert reports[0] == reports[1]
