"""The agent as a process: world + built-in autopilot (`tetherlab sitl`) + `tetherlab agent`,
real Zenoh and real MAVLink, flying the scenario's UAV trajectory with the ESO controller."""

import pytest
from procs import tetherlab
from test_autopilot_flight import sitl_config, start_sitl

from tetherlab.config import load_config


@pytest.mark.parametrize("dialect", ["ardupilot", "px4"])
def test_agent_tracks_its_trajectory_and_lands(tmp_path, dialect):
    path, _ = sitl_config(tmp_path, dialect)
    path.write_text(path.read_text() + "\n[agent]\ntrack_s = 20.0\n")
    cfg = load_config(path)
    run = cfg.scenario.bus.run
    with start_sitl(path, speedup=2.0) as sitl:
        sitl.json_line("READY ")
        with tetherlab("agent", path, "--id", 1) as agent:
            ready = agent.json_line("READY ")
            summary = agent.json_line("SUMMARY ", timeout=300)
            assert agent.p.wait(timeout=30) == 0
    assert ready["dialect"] == dialect
    # it listens to the clock and its own position sensor, and nothing else: no payload
    # (uwb), no truth, no other UAV
    assert sorted(ready["subscriptions"]) == sorted(
        [f"tetherlab/{run}/world/0/clock", f"tetherlab/{run}/world/1/optitrack"]
    )
    assert summary["stop_reason"] == "landed" and abs(summary["ticks"] - 200) <= 1  # 20 s, 10 Hz
    # the second half of the 0.5 m circle, tracked through the autopilot at 10 Hz
    assert summary["mean_error_m"] < 0.15 and summary["max_error_m"] < 0.4
