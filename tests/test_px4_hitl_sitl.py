"""PX4 HITL against a real PX4 SITL standing in for each board (never shipped; CI has none:
set TETHERLAB_PX4 to a px4_sitl_default build directory, as for test_px4_sitl.py). Each PX4
SITL's simulator link and its MAVLink go through a relay (px4_serial_relay.py) onto one
pseudo-terminal per UAV, throttled to 921600 baud's bytes a second: `tetherlab run
--realtime --autopilot px4-hitl:/dev/pts/N@921600,...` flies them as it would boards on USB
serial links. What this shows and what only a real board can: docs/hitl.md."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
from procs import Proc, free_px4_base, scenario, tetherlab

from tetherlab.backends.px4 import PX4_OFFBOARD_PORT, px4_rootfs
from tetherlab.backends.px4.airframe import PX4_MODEL
from tetherlab.backends.px4.hil import port_for
from tetherlab.scenario import load_config

PX4 = os.environ.get("TETHERLAB_PX4")
RELAY = Path(__file__).parent / "px4_serial_relay.py"
pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(
        not PX4 or not (Path(PX4) / "bin" / "px4").is_file(),
        reason="set TETHERLAB_PX4 to a PX4 px4_sitl_default build directory",
    ),
]


def _free_udp_block(count: int) -> int:
    """A UDP port p with p .. p + count - 1 free now (the agents' routes)."""
    for _ in range(200):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            p = s.getsockname()[1]
        socks = []
        try:
            for k in range(count):
                u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(u)
                u.bind(("127.0.0.1", p + k))
            return p
        except OSError:
            continue
        finally:
            for u in socks:
                u.close()
    raise RuntimeError("no free UDP ports")


@contextmanager
def boards(tmp_path: Path, path: Path, n: int, params: dict | None = None, telem=False):
    """n PX4 SITL 'boards' behind relays: ({uav: device}, {uav: relay Proc}). Each set up
    as a board for HITL is (SYS_HITL = 1, the run's airframe), `params` over that."""
    base = free_px4_base(n)
    params = {"SYS_HITL": 1, **(params or {})}  # (a SITL build has no HIL_ACT_FUNC<k>)
    cfg = load_config(path, {f"px4.params.{k}": v for k, v in params.items()})
    relays, px4s, devices = {}, [], {}
    try:
        for u in range(1, n + 1):
            k = base + u - 1
            relays[u] = Proc(
                [sys.executable, str(RELAY), "--sim-port", str(port_for(u, base)),
                 "--mavlink-port", str(PX4_OFFBOARD_PORT + k), "--baud", "921600",
                 *(["--mavlink-pty"] if telem else [])]
            )  # fmt: skip
            ready = relays[u].json_line("READY ", timeout=30)
            devices[u] = ready["device"]
            if telem:
                devices[f"telem{u}"] = ready["mavlink_device"]
        for u in range(1, n + 1):
            cwd = tmp_path / f"board{u}"
            cwd.mkdir(parents=True)
            root = px4_rootfs(cfg, Path(PX4), u, cwd)
            env = {**os.environ, "PX4_SIM_MODEL": PX4_MODEL, "PX4_SIM_SPEED_FACTOR": "1"}
            argv = [str(Path(PX4) / "bin" / "px4"), "-i", str(base + u - 1), "-d"]
            log = open(cwd / "px4.log", "w")  # noqa: SIM115 - closed with the process
            px4s.append(
                subprocess.Popen(
                    [*argv, "-w", str(cwd), str(root)],
                    cwd=cwd,
                    env=env,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                )
            )
        yield devices, relays
    finally:
        for p in px4s:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()
        for r in relays.values():
            r.end()


def _hitl_run(tmp_path, path, devices, out, *extra):
    uavs = sorted(u for u in devices if isinstance(u, int))
    agent_base = _free_udp_block(len(uavs))
    spec = ",".join(f"{devices[u]}@921600" for u in uavs)
    return tetherlab(
        "run", path, "--realtime", "--autopilot", f"px4-hitl:{spec}",
        "--set", f"px4_hitl.agent_port_base={agent_base}", "--set", "px4_hitl.gcs_port=0",
        "--out", out, "--no-plots", *extra,
    )  # fmt: skip


@pytest.mark.parametrize("base,n", [("single.toml", 1), ("simulation.toml", 3)])
def test_px4_sitl_boards_behind_serial_links_fly_to_completion(tmp_path, base, n):
    path, _ = scenario(tmp_path, base=base)
    out = tmp_path / "run"
    extra = ("--duration", "30") if n > 1 else ()
    with boards(tmp_path, path, n) as (devices, _relays):
        with _hitl_run(tmp_path, path, devices, out, *extra) as run:
            assert run.p.wait(timeout=1800) == 0, "".join(run.stderr)[-3000:]
        err = "".join(run.stderr)
    for u in range(1, n + 1):  # the budget, printed at start
        assert f"UAV {u} link budget: 921600 baud: 92.2 kB/s each way (8N1)" in err
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "completed", info["reason"]
    report = json.loads((out / "report.json").read_text())
    for u in range(1, n + 1):
        phases = [
            e["phase"] for e in report["events"] if e["kind"] == "phase" and e["body"] == f"uav{u}"
        ]
        assert phases[-2:] == ["land", "done"] and "track" in phases
    world = json.loads((out / "world_summary.json").read_text())
    for u in map(str, range(1, n + 1)):
        link = world["px4_hitl"][u]
        assert link["closed"] is None and link["routed_to_board"] > 10  # the agent's MAVLink
        # within the link: both directions under 921600 baud's 92160 B/s
        assert 0 < link["to_board_bytes_s"] < 92160 and 0 < link["from_board_bytes_s"] < 92160
        rt = world["px4_round_trip_ms"][u]
        assert rt["of"] > 1000 and rt["p50"] < rt["p99"]
    if n == 1:  # measured, against the TCP backend's realtime run (docs/hitl.md)
        assert report["uavs"][0]["mean_error_m"] < 0.1
    else:
        assert report["payload"]["mean_error_m"] < 0.1


def test_a_board_that_stops_mid_run_is_named_and_the_run_keeps_its_data(tmp_path):
    path, _ = scenario(tmp_path)
    out = tmp_path / "run"
    with boards(tmp_path, path, 3) as (devices, relays):
        with _hitl_run(tmp_path, path, devices, out) as run:
            deadline = time.monotonic() + 900
            events = out / "events.jsonl"
            while not (events.is_file() and '"formation"' in events.read_text()):
                assert time.monotonic() < deadline and run.p.poll() is None
                time.sleep(0.5)
            relays[2].p.kill()  # UAV 2's board: gone
            assert run.p.wait(timeout=300) == 1
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed", info
    assert f"UAV 2's board on {devices[2]} stopped" in info["reason"], info["reason"]
    assert (out / "truth.csv").stat().st_size > 0 and (out / "agent2.csv").stat().st_size > 0
    world = json.loads((out / "world_summary.json").read_text())
    assert world["px4_hitl"]["2"]["closed"] and world["px4_hitl"]["1"]["closed"] is None


def test_a_board_whose_parameters_differ_is_refused_naming_them_or_written(tmp_path):
    path, _ = scenario(tmp_path, base="single.toml")
    out = tmp_path / "run"
    wrong = {"SYS_HITL": 0, "COM_RC_IN_MODE": 0}
    with boards(tmp_path, path, 1, wrong) as (devices, _relays):
        with _hitl_run(tmp_path, path, devices, out) as run:
            assert run.p.wait(timeout=600) == 1
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed"
    why = info["reason"]
    assert "PX4 parameters of system 1 are not what the run needs" in why, why
    assert "COM_RC_IN_MODE = 0, the run needs 4" in why
    assert "SYS_HITL = 0, the run needs 1 (set it, then reboot the board)" in why
    assert "pass --write-params" in why
    # --write-params writes what takes effect at once; SYS_HITL is still named
    out2 = tmp_path / "run2"
    with boards(tmp_path / "b", path, 1, wrong) as (devices, _relays):
        with _hitl_run(tmp_path, path, devices, out2, "--write-params") as run:
            assert run.p.wait(timeout=600) == 1
    why = json.loads((out2 / "run.json").read_text())["reason"]
    assert "COM_RC_IN_MODE" not in why and "SYS_HITL = 0, the run needs 1" in why, why


def test_the_agent_on_a_second_port_of_its_board_flies_it(tmp_path):
    """A companion computer on the board's TELEM2: the agent's MAVLink on a pty of its own
    (px4_hitl.agent_mavlink, pymavlink's serial connection), the world routing none of it."""
    path, _ = scenario(tmp_path, base="single.toml")
    out = tmp_path / "run"
    with boards(tmp_path, path, 1, telem=True) as (devices, _relays):
        own = json.dumps([f"{devices['telem1']},921600"])
        with _hitl_run(
            tmp_path, path, devices, out, "--set", f"px4_hitl.agent_mavlink={own}"
        ) as run:
            assert run.p.wait(timeout=1800) == 0, "".join(run.stderr)[-3000:]
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "completed", info["reason"]
    report = json.loads((out / "report.json").read_text())
    assert report["uavs"][0]["mean_error_m"] < 0.1
    link = json.loads((out / "world_summary.json").read_text())["px4_hitl"]["1"]
    assert link["routed_from_board"] == 0 and link["routed_to_board"] == 0  # none through it
