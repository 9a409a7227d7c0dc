"""docker/ run by a container engine (opt-in: TETHERLAB_CONTAINERS=podman, as root, with
Debian's podman and runc, debootstrap and a Debian mirror, `pip install podman-compose`,
and zenohd found as tests/test_deploy.py finds it). No image registry is reachable from
here, so the test makes its base image itself (a debootstrapped Debian with its Python 3.11,
pip and this machine's CA bundle), builds the repository's Dockerfile on it and zenohd's
binary into an image of its own, and starts the compose rehearsal's services as
containers: the run's report equals, figure for figure, `tetherlab run`'s on one host.
Images, containers, the network and the volume are the test's own (named after a free port)
and removed by it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import tetherlab_cmd
from procs import REPO, Proc, free_mavlink_base, free_port

from tetherlab.bus.router import zenohd_path

ENGINE = os.environ.get("TETHERLAB_CONTAINERS")
PODMAN_COMPOSE = shutil.which("podman-compose") or str(
    Path(sys.executable).parent / "podman-compose"
)

pytestmark = [
    pytest.mark.process,
    pytest.mark.skipif(
        ENGINE != "podman" or not shutil.which("podman") or not shutil.which("debootstrap"),
        reason="set TETHERLAB_CONTAINERS=podman (root, podman, runc, debootstrap; docs/deploy.md)",
    ),
]

# This machine's sandbox: a hard RLIMIT_NOFILE of 20,000, below the 1,048,576 podman sets
# by default (crun and runc refuse: "setrlimit: Operation not permitted"), and hybrid
# cgroups, which crun refuses ("cgroups in hybrid mode not supported"); runc runs them.
CONTAINERS_CONF = '[containers]\ndefault_ulimits = []\n\n[engine]\nruntime = "runc"\n'


def _run(argv, env, timeout, **kw):
    res = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=timeout, **kw)
    assert res.returncode == 0, f"{argv[:3]}: {res.stderr[-2000:]}"
    return res.stdout


def _base_image(env, tag: str, tmp_path: Path) -> None:
    """Debian bookworm (Python 3.11) with pip, as python:3.11-slim would give it."""
    root = tmp_path / "rootfs"
    _run(["debootstrap", "--variant=minbase", "bookworm", str(root)], env, 1200)
    tar = subprocess.Popen(["tar", "-C", str(root), "-c", "."], stdout=subprocess.PIPE)
    _run(["podman", "import", "-", f"{tag}-debian"], env, 600, stdin=tar.stdout)
    assert tar.wait() == 0
    shutil.rmtree(root, ignore_errors=True)
    setup = (
        "apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "
        "--no-install-recommends python3 python3-pip python3-venv python-is-python3 "
        "ca-certificates && rm -f /usr/lib/python3.11/EXTERNALLY-MANAGED"
    )
    name = f"{tag.rsplit('/', 1)[-1]}-setup"  # a container's name has no "/"
    _run(
        ["podman", "run", "--name", name, "--network", "host", f"{tag}-debian", "sh", "-c", setup],
        env,
        900,
    )
    # the machine's certificate authorities: its registries may be reached through a proxy
    _run(["podman", "cp", "/etc/ssl/certs/ca-certificates.crt", f"{name}:/etc/ssl/certs/"], env, 60)
    _run(["podman", "commit", "-q", name, f"{tag}-base"], env, 300)
    _run(["podman", "rm", name], env, 60)


def test_the_compose_rehearsal_flies_in_containers(tmp_path):
    zenohd = zenohd_path()
    if not zenohd:
        pytest.skip("zenohd not found ($TETHERLAB_ZENOHD or PATH)")
    if not Path(PODMAN_COMPOSE).exists():
        pytest.skip("podman-compose not installed (pip install podman-compose)")
    conf = tmp_path / "containers.conf"
    conf.write_text(CONTAINERS_CONF)
    port = free_port()
    tag, project = f"localhost/tetherlab-test-{port}", f"tltest{port}"
    env = {**os.environ, "CONTAINERS_CONF": str(conf)}
    images = [f"{tag}-debian", f"{tag}-base", tag, f"{tag}-zenohd"]
    compose = [PODMAN_COMPOSE, "-p", project, "-f", str(REPO / "docker" / "compose.yaml")]
    env_c = {**env, "TETHERLAB_IMAGE": tag, "ZENOH_IMAGE": f"{tag}-zenohd"}
    try:
        _base_image(env, tag, tmp_path)
        _run(
            ["podman", "build", "-q", "--network", "host", "--build-arg", f"BASE={tag}-base",
             "-f", "docker/Dockerfile", "-t", tag, "."],
            env, 1800, cwd=REPO,
        )  # fmt: skip
        zdir = tmp_path / "zenohd"
        zdir.mkdir()
        shutil.copy(zenohd, zdir / "zenohd")
        (zdir / "Containerfile").write_text(
            f"FROM {tag}-base\nCOPY zenohd /usr/local/bin/zenohd\n"
            'ENTRYPOINT ["/usr/local/bin/zenohd"]\n'
        )
        _run(["podman", "build", "-q", "-t", f"{tag}-zenohd", str(zdir)], env, 600)
        roles = ["zenohd", "world", "gcs", "agent1", "agent2", "agent3"]
        _run(compose + ["up", "-d", *roles], env_c, 600)
        # the ground station's container ends when every agent has landed and disarmed
        code = _run(["podman", "wait", f"{project}_gcs_1"], env, 900).strip()
        logs = subprocess.run(
            ["podman", "logs", f"{project}_gcs_1"], env=env, capture_output=True, text=True
        )
        assert code == "0", logs.stdout[-3000:] + logs.stderr[-3000:]
        for i in (1, 2, 3):
            assert _run(["podman", "wait", f"{project}_agent{i}_1"], env, 120).strip() == "0"
        _run(compose + ["run", "--rm", "--no-deps", "report"], env_c, 600)
        volume = _run(
            ["podman", "volume", "inspect", f"{project}_runs", "--format", "{{.Mountpoint}}"],
            env, 60,
        ).strip()  # fmt: skip
        split = json.loads((Path(volume) / "compose" / "report.json").read_text())
    finally:
        subprocess.run(compose + ["down", "-v"], env=env_c, capture_output=True, timeout=300)
        subprocess.run(["podman", "rmi", "-f", *images], env=env, capture_output=True)
    assert split["status"] == "completed"
    # the same scenario flown by `tetherlab run` on this host (lockstep: a function of the seed)
    out = tmp_path / "one"
    own = ["--set", f'bus.world_endpoint="tcp/127.0.0.1:{free_port()}"']
    own += ["--set", f"autopilot.tcp_base_port={free_mavlink_base()}"]
    single = Proc(
        tetherlab_cmd() + ["run", "configs/simulation.toml", "--out", str(out), "--no-plots", *own],
        cwd=REPO,
    )
    try:
        assert single.p.wait(timeout=900) == 0, "".join(single.stderr)[-3000:]
    finally:
        single.end()
    alone = json.loads((out / "report.json").read_text())
    for key in ("uavs", "payload", "window_s"):
        assert split[key] == alone[key], key
