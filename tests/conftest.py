import compileall
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).parents[1]


def pytest_configure(config):
    """The suite's own plan cache (tetherlab/scenario/plan_cache.py), not the user's: made by the
    first pytest process and shared by its workers (they inherit the environment), which
    plan the shipped scenarios again and again; removed when that process ends.

    And the package compiled to bytecode once, as an installed package is: with
    PYTHONDONTWRITEBYTECODE set (as on the machines this suite runs on) every one of the suite's
    hundreds of processes compiled tetherlab's sources again, 0.1-0.3 s of CPU each."""
    if os.environ.get("_TETHERLAB_SUITE_CACHE") is None:
        compileall.compile_dir(REPO / "tetherlab", quiet=1)
        own = tempfile.mkdtemp(prefix="tetherlab-suite-cache-")
        os.environ["TETHERLAB_CACHE_DIR"] = os.environ["_TETHERLAB_SUITE_CACHE"] = own
        config._tetherlab_cache = own


def pytest_unconfigure(config):
    own = getattr(config, "_tetherlab_cache", None)
    if own is not None:
        shutil.rmtree(own, ignore_errors=True)


def tetherlab_cmd() -> list[str]:
    """The installed console script if there is one (what users run), else the module."""
    script = Path(sys.executable).parent / "tetherlab"
    return [str(script)] if script.exists() else [sys.executable, "-m", "tetherlab"]


@pytest.fixture
def run_cli():
    def run(*args, cwd=None, timeout=300):
        return subprocess.run(
            tetherlab_cmd() + [str(a) for a in args],
            capture_output=True,
            text=True,
            cwd=cwd,
            timeout=timeout,
        )

    return run


@pytest.fixture
def repo() -> Path:
    return REPO


# Three layers (pyproject.toml's markers): `unit` starts no process and opens no socket,
# `process` starts real processes or opens real sockets / Zenoh sessions on loopback,
# `sitl` needs a user-built ArduPilot or PX4 SITL (its files say so with pytestmark).
# A test with no layer of its own is `process` when its code, the test module's helpers it
# calls, or its fixtures name something that starts a process or opens a socket, else `unit`;
# a `unit` test that starts a process or opens a socket anyway fails (_unit_guard).
LAYERS = ("unit", "process", "sitl")
PROCESS_FIXTURES = {"run_cli"}
# names (attributes, or imported in a test's body) that mean a process or a socket wherever
# they come from: tetherlab.runtime.launcher's ProcessGroup starts its children
PROCESS_ATTRS = {"Popen", "open_session", "mavlink_connection", "create_connection", "ProcessGroup"}


def _process_things() -> list:
    import socket

    import procs
    import zenoh

    return [
        subprocess, socket, zenoh, tetherlab_cmd, procs.Proc, procs.tetherlab,
        procs.free_port, procs.free_instance_base, procs.free_px4_base, procs.free_mavlink_base,
        procs.scenario,
    ]  # fmt: skip


def _codes(code):
    yield code
    for const in code.co_consts:
        if hasattr(const, "co_names"):
            yield from _codes(const)


def _ours(obj) -> bool:
    """A function or class written in this directory (a helper whose body is read too)."""
    code = getattr(obj, "__code__", None)
    if code is not None:
        return Path(code.co_filename).parent == REPO / "tests"
    mod = sys.modules.get(getattr(obj, "__module__", None) or "")
    return (
        isinstance(obj, type)
        and Path(getattr(mod, "__file__", None) or "/").parent == REPO / "tests"
    )


def _starts_processes(fn, things, seen) -> bool:
    if isinstance(fn, type):
        return any(_starts_processes(v, things, seen) for v in vars(fn).values() if callable(v))
    fn = getattr(fn, "__wrapped__", fn)
    code = getattr(fn, "__code__", None)
    if code is None or code in seen:
        return False
    seen.add(code)
    glob = getattr(fn, "__globals__", {})
    for c in _codes(code):
        for name in c.co_names:
            if name in PROCESS_ATTRS:
                return True
            if name not in glob:
                continue
            obj = glob[name]
            if any(obj is t for t in things):
                return True
            if _ours(obj) and _starts_processes(obj, things, seen):
                return True
    return False


def pytest_collection_modifyitems(config, items):
    things = _process_things()
    for item in items:
        layers = {m.name for m in item.iter_markers() if m.name in LAYERS}
        if len(layers) > 1:
            raise pytest.UsageError(f"{item.nodeid}: more than one layer {sorted(layers)}")
        if layers:
            continue
        info = getattr(item, "_fixtureinfo", None)
        names = set(getattr(item, "fixturenames", ()))
        seen: set = set()
        process = bool(names & PROCESS_FIXTURES) or _starts_processes(
            getattr(item, "function", None), things, seen
        )
        if not process and info is not None:
            for name in names - {"_unit_guard"}:
                for fd in info.name2fixturedefs.get(name, ()):
                    if _ours(fd.func) and _starts_processes(fd.func, things, seen):
                        process = True
        item.add_marker("process" if process else "unit")


@pytest.fixture(autouse=True)
def _unit_guard(request, monkeypatch):
    """A `unit` test fails if it starts a process or opens a socket (files are fine)."""
    if request.node.get_closest_marker("unit") is None:
        yield
        return
    import socket

    import zenoh

    what = request.node.nodeid

    def refuse(name):
        def refused(*args, **kwargs):
            raise AssertionError(f"unit test {what} calls {name}: mark it process")

        return refused

    monkeypatch.setattr(subprocess.Popen, "__init__", refuse("subprocess.Popen"))
    for name in ("fork", "forkpty", "posix_spawn", "posix_spawnp", "system", "execv", "execve"):
        if hasattr(os, name):
            monkeypatch.setattr(os, name, refuse(f"os.{name}"))
    for name in ("bind", "connect", "connect_ex", "listen", "sendto"):
        monkeypatch.setattr(socket.socket, name, refuse(f"socket.{name}"))
    monkeypatch.setattr(zenoh, "open", refuse("zenoh.open"))
    yield
