"""Network namespaces that put roles on separate "hosts" (root on Linux: `ip netns`, a
bridge, one veth pair per namespace), for tests and `tetherlab bench multihost`: all made
and removed by their user, with addresses only those namespaces see."""

from __future__ import annotations

import os
import random
import shutil
import subprocess
from contextlib import contextmanager

_PROBED: list = []


def available() -> str | None:
    """Why namespaces cannot be made here, or None: root, iproute2, and a namespace with a
    bridge and a veth pair made and removed once (a kernel or a container may refuse)."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no `ip` (iproute2)"
    if not _PROBED:
        try:
            with hosts(["probe"]):
                pass
            _PROBED.append(None)
        except RuntimeError as err:
            _PROBED.append(f"cannot make network namespaces here: {err}")
    return _PROBED[0]


def _ip(*args: str) -> None:
    res = subprocess.run(["ip", *args], capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {res.stderr.strip()}")


@contextmanager
def hosts(names: list[str]):
    """{name: (namespace, address)}: one namespace per name, each with eth0 on a bridge in a
    hub namespace of its own, in a /24 of 10.x.y.0 picked for this test."""
    tag = f"tl{os.getpid()}-{random.randrange(10**6)}"
    net = f"10.{random.randrange(100, 250)}.{random.randrange(256)}"
    made: list[str] = []
    try:
        hub = f"{tag}-hub"
        _ip("netns", "add", hub)
        made.append(hub)
        _ip("-n", hub, "link", "add", "br0", "type", "bridge")
        _ip("-n", hub, "link", "set", "br0", "up")
        out = {}
        for k, name in enumerate(names, 1):
            ns = f"{tag}-{name}"
            _ip("netns", "add", ns)
            made.append(ns)
            _ip(
                "-n",
                hub,
                "link",
                "add",
                f"v{k}",
                "type",
                "veth",
                "peer",
                "name",
                "eth0",
                "netns",
                ns,
            )
            _ip("-n", hub, "link", "set", f"v{k}", "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{net}.{k}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            out[name] = (ns, f"{net}.{k}")
        yield out
    finally:
        for ns in reversed(made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _add_netem(ns: str, dev: str, spec: str) -> str | None:
    """tc netem on ns's dev; what tc said when it refused, or None."""
    argv = ["ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "netem"]
    res = subprocess.run([*argv, *spec.split()], capture_output=True, text=True)
    return None if res.returncode == 0 else res.stderr.strip()


def netem_missing() -> str | None:
    """Why tc netem cannot shape a link here (a kernel without sch_netem), or None."""
    why = available()
    if why:
        return why
    ns = f"tlq{os.getpid()}-{random.randrange(10**6)}"
    try:
        _ip("netns", "add", ns)
        _ip("-n", ns, "link", "set", "lo", "up")
        err = _add_netem(ns, "lo", "delay 1ms")
        return None if err is None else f"tc netem: {err} (no sch_netem)"
    finally:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def netem(ns: str, spec: str) -> None:
    """Shape ns's eth0 with tc netem, e.g. "delay 5ms 2ms distribution normal"."""
    err = _add_netem(ns, "eth0", spec)
    if err is not None:
        raise RuntimeError(f"tc netem {spec} in {ns}: {err}")


def on(ns: str, argv: list[str]) -> list[str]:
    """argv run inside namespace ns (ip execs it: the process is argv's own)."""
    return ["ip", "netns", "exec", ns, *argv]
