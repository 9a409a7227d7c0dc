"""docker/: the compose files are valid Compose v2 (checked by Compose's own binary, from
PyPI's compose-go, which needs no engine), and the compose rehearsal's service commands,
run as processes (no container engine here), fly the paper's simulation: every role
started on its own with nothing shared but the scenario file, the bus through a router and
the run directory, as on separate hosts."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

from conftest import tetherlab_cmd
from procs import REPO, Proc, free_port

COMPOSE = Path(sys.executable).parent / "docker-compose"
FILES = sorted((REPO / "docker").glob("compose*.yaml"))


def test_every_compose_file_is_valid_compose_v2():
    assert FILES, "no compose file in docker/"
    for f in FILES:
        res = subprocess.run(
            [str(COMPOSE), "-f", str(f), "config", "--quiet"], capture_output=True, text=True
        )
        assert res.returncode == 0, f"{f}: {res.stderr}"


def _services() -> dict:
    res = subprocess.run(
        [str(COMPOSE), "-f", str(REPO / "docker" / "compose.yaml"), "config", "--format", "json"],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(res.stdout)["services"]


def test_the_compose_rehearsal_s_roles_fly_as_separate_processes(tmp_path):
    """Each service's command as compose runs it, with what a host would change: the
    router's and the world's addresses (service names -> this host), the run directory,
    ports and run name of the test's own; the mission shortened. zenohd is not installed
    here: a Python session in router mode stands in for it (tests/zenoh_router.py)."""
    services = _services()
    assert set(services) == {"zenohd", "world", "gcs", "agent1", "agent2", "agent3", "report"}
    router = f"tcp/127.0.0.1:{free_port()}"
    run = f"deploy{free_port()}"
    runs = tmp_path / "runs"
    own = [
        *("--set", f"autopilot.tcp_base_port={free_port()}"),
        *("--set", "mission.track_s=20.0", "--set", "report.settle_s=5.0"),
    ]

    def argv(name: str) -> list[str]:
        out = []
        for a in services[name]["command"]:
            a = a.replace('"tcp/zenohd:7447"', f'"{router}"').replace(
                "tcp:world:", "tcp:127.0.0.1:"
            )
            a = a.replace("/runs/", f"{runs}/")
            out.append(run if a == "compose" else a)
        return tetherlab_cmd() + out + own

    assert "--gate-agents" in services["world"]["command"]
    procs = {"zenohd": Proc([sys.executable, str(REPO / "tests" / "zenoh_router.py"), router])}
    try:
        procs["zenohd"].wait_for("READY")
        # the order compose starts them in (depends_on); each waits for what it needs
        for name in ("world", "gcs", "agent1", "agent2", "agent3"):
            procs[name] = Proc(argv(name), cwd=REPO)
            procs[name].wait_for("READY ", timeout=180)
        assert procs["gcs"].p.wait(timeout=600) == 0, "".join(procs["gcs"].stderr)[-3000:]
        for i in (1, 2, 3):
            assert procs[f"agent{i}"].p.wait(timeout=60) == 0
        procs["world"].p.send_signal(signal.SIGINT)  # the world would run on to its end
        procs["world"].p.wait(timeout=60)
    finally:
        for p in procs.values():
            p.end()
    report = subprocess.run(argv("report")[: -len(own)], capture_output=True, text=True, cwd=REPO)
    assert report.returncode == 0, report.stderr
    split = json.loads((runs / "compose" / "report.json").read_text())
    assert all((runs / "compose" / f"vehicle{i}.tlog").stat().st_size > 10_000 for i in (1, 2, 3))
    phases = [e["phase"] for e in split["events"] if e["kind"] == "phase" and e["body"] == "uav3"]
    assert phases == ["mission", "track", "land", "done"]
    # lockstep is a function of the seed: the roles apart, through a router, fly the run
    # `tetherlab run` flies on one host with its peers, figure for figure
    one = tmp_path / "one"
    single = Proc(
        tetherlab_cmd()
        + ["run", "configs/simulation.toml", "--out", str(one), "--no-plots", *own]
        + ["--set", f'bus.world_endpoint="tcp/127.0.0.1:{free_port()}"'],
        cwd=REPO,
    )
    try:
        assert single.p.wait(timeout=600) == 0, "".join(single.stderr)[-3000:]
    finally:
        single.end()
    alone = json.loads((one / "report.json").read_text())
    for key in ("uavs", "payload", "window_s"):
        assert split[key] == alone[key], key
    assert split["uavs"][0]["samples"] > 100
