"""Against a real PX4 SITL build (never shipped; CI has none): set TETHERLAB_PX4 to a
px4_sitl_default build directory built from PX4's source (make px4_sitl_default:
build/px4_sitl_default, with bin/px4 and etc/). Skipped otherwise.

`tetherlab run configs/simulation.toml --autopilot px4:PATH` flies the three UAVs and the
payload from the ground through take-off, formation, tracking and landing, every PX4 on the
world clock; the errors are of the order of the built-in autopilot's (docs/gcs.md)."""

import json
import os
import signal
import time
from pathlib import Path

import pytest
from procs import scenario, tetherlab

PX4 = os.environ.get("TETHERLAB_PX4")
pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(
        not PX4 or not (Path(PX4) / "bin" / "px4").is_file(),
        reason="set TETHERLAB_PX4 to a PX4 px4_sitl_default build directory",
    ),
]


def test_simulation_flown_by_px4(tmp_path):
    # PX4 instances of its own (their simulator and MAVLink ports move with the instance;
    # PX4 has ten: 3..9 are not a default run's 0..2)
    base = 3 + os.getpid() % 5
    path, _ = scenario(tmp_path, f"\n[px4]\ninstance_base = {base}\n")
    out = tmp_path / "run"
    with tetherlab(
        "run", path, "--autopilot", f"px4:{PX4}", "--duration", "30", "--out", out, "--no-plots"
    ) as run:
        assert run.p.wait(timeout=1800) == 0, "".join(run.stderr)[-3000:]
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "completed", info["reason"]
    report = json.loads((out / "report.json").read_text())
    for u in (1, 2, 3):
        phases = [
            e["phase"] for e in report["events"] if e["kind"] == "phase" and e["body"] == f"uav{u}"
        ]
        assert phases == ["mission", "takeoff", "formation", "track", "land", "done"]
    # measured: 9-11 mm (UAVs) and 9 mm (payload), against the built-in autopilot's 9 / 8
    for u in report["uavs"]:
        assert u["mean_error_m"] < 0.05
    assert report["payload"]["mean_error_m"] < 0.05
    world = json.loads((out / "world_summary.json").read_text())
    assert world["px4_uavs"] == [1, 2, 3] and world["lockstep_timeouts"] == {"1": 0, "2": 0, "3": 0}
    assert set(world["px4_connections"].values()) == {1}  # no PX4 restarted
    # PX4 framed at its 250 Hz, each answering every frame of the flight (the frames count
    # to the stop, stepped_s; sim_time_s ends at the run's end, a few frames before)
    assert world["frames"] / world["stepped_s"] == pytest.approx(250, rel=1e-3)
    assert world["sim_time_s"] <= world["stepped_s"]
    assert min(world["px4_actuator_messages"].values()) >= world["frames"] - 1
    for i in (1, 2, 3):  # PX4's own log, in the run directory, and its ground-station link's
        assert any((out / f"px4{i}" / "log").rglob("*.ulg"))
        assert info["summaries"]["gcs"]["tlog_messages"][f"vehicle{i}"] > 1000
        assert (out / f"vehicle{i}.tlog").stat().st_size > 10_000


def test_a_px4_that_dies_is_named_and_the_run_keeps_its_data(tmp_path):
    base = 3 + os.getpid() % 5
    path, _ = scenario(tmp_path, f"\n[px4]\ninstance_base = {base}\n")
    out = tmp_path / "run"
    with tetherlab("run", path, "--autopilot", f"px4:{PX4}", "--out", out, "--no-plots") as run:
        # kill UAV 2's PX4 once the UAVs are up: the ground station records each phase
        deadline = time.monotonic() + 900
        events = out / "events.jsonl"
        while not (events.is_file() and '"formation"' in events.read_text()):
            assert time.monotonic() < deadline and run.p.poll() is None
            time.sleep(0.5)
        workdir = str(out / "px42").encode()
        pid = next(
            int(p.name)
            for p in Path("/proc").iterdir()
            if p.name.isdigit() and b"-w\x00" + workdir + b"\x00" in (p / "cmdline").read_bytes()
        )
        os.kill(pid, signal.SIGKILL)
        assert run.p.wait(timeout=300) == 1
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and info["reason"].startswith("px4_2 exited"), info
    assert "SIGKILL" in info["reason"]
    assert (out / "truth.csv").stat().st_size > 0 and (out / "agent2.csv").stat().st_size > 0
    assert any((out / "px42" / "log").rglob("*.ulg"))  # PX4's log of it, kept
