"""How `tetherlab run` ends when it is told to, or cannot go on (issue 31): a SIGKILL of the
launcher, a second Ctrl-C, a full disk. Real processes, real Zenoh and MAVLink."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import time

import pytest
from conftest import tetherlab_cmd
from procs import Proc
from test_rehearsal import _config
from test_run_lifecycle import _pids_of, _run_until_tracking


def _wait_for(what, timeout_s: float, why: str):
    limit = time.monotonic() + timeout_s
    while not (got := what()):
        assert time.monotonic() < limit, why
        time.sleep(0.1)
    return got


def _status(out) -> str | None:
    try:
        return json.loads((out / "run.json").read_text()).get("status")
    except (OSError, ValueError):
        return None


def test_a_killed_launcher_leaves_a_run_that_says_killed_and_every_last_word(tmp_path):
    """SIGKILL of `tetherlab run`: run.json stayed "running" and the children's last log
    lines were lost with the launcher that pumped them. Now its watcher writes `killed`, and
    each child writes its log itself: the world's log has its SUMMARY, the agent's its end."""
    path = _config(tmp_path, "single.toml")
    out = tmp_path / "run"
    run = _run_until_tracking(path, out)
    try:
        run.p.send_signal(signal.SIGKILL)
        run.p.wait(timeout=30)
        _wait_for(lambda: _status(out) == "killed", 90, f"run.json: {_status(out)}")
    finally:
        run.end()
    info = json.loads((out / "run.json").read_text())
    assert info["scenario"] == "single" and "was killed" in info["reason"]
    assert "still running" not in info["reason"]  # every child stopped with it
    for name in ("world", "gcs"):  # what each said after the launcher was gone
        log = (out / "logs" / f"{name}.log").read_text().splitlines()
        (summary,) = [json.loads(x[8:]) for x in log if x.startswith("SUMMARY ")]
        if name == "world":
            assert summary["stop_reason"] == "signal SIGTERM"
    agent = (out / "logs" / "agent1.log").read_text().splitlines()
    # why it stopped: its own SIGTERM, the world's last word, or its vehicle's link reset
    # by the world that stopped first
    assert agent[-1].startswith("tetherlab agent: stopped: ")
    for word in ("world", "agent", "gcs"):
        assert not _pids_of(word, str(path)), word


def test_after_ctrl_c_the_plots_are_left_for_later(tmp_path):
    """After a Ctrl-C the launcher drew every plot (two minutes on a loaded machine): a
    service manager's stop timeout would kill it mid-write. Now it writes the report's
    figures (quick) and leaves the plots to `tetherlab report`."""
    path = _config(tmp_path, "indoor.toml")
    out = tmp_path / "run"
    run = Proc(tetherlab_cmd() + ["run", str(path), "--out", str(out)])  # plots asked for
    try:
        _wait_for(lambda: "track" in "".join(run.stderr), 300, "".join(run.stderr)[-2000:])
        run.p.send_signal(signal.SIGINT)
        assert run.p.wait(timeout=120) == 1
    finally:
        run.end()
    err = "".join(run.stderr)
    assert "Traceback" not in err
    assert f"plots skipped (interrupted): `tetherlab report {out}` makes them" in err
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and info["reason"] == "interrupted (SIGINT)"
    assert json.loads((out / "report.json").read_text())["status"] == "failed"
    assert not (out / "plots").exists() or not list((out / "plots").glob("*.png"))


def test_a_signal_while_the_report_is_made_ends_at_once_without_a_traceback(tmp_path):
    """A Ctrl-C while `tetherlab run` drew its plots printed matplotlib's KeyboardInterrupt
    traceback. Now the command ends at once (exit 130), and run.json says that the run was
    not judged, rather than the launcher's `completed`."""
    path = _config(tmp_path, "single.toml")
    out = tmp_path / "run"
    short = ["--duration", "2", "--set", "report.settle_s=1"]  # the shortest whole run
    run = Proc(tetherlab_cmd() + ["run", str(path), "--out", str(out), *short])

    def launcher_done() -> bool:  # run.json's second writing: the report comes next
        try:
            return "exit_codes" in json.loads((out / "run.json").read_text())
        except (OSError, ValueError):
            return False

    try:
        _wait_for(launcher_done, 300, "".join(run.stderr)[-2000:])
        run.p.send_signal(signal.SIGINT)
        code = run.p.wait(timeout=60)
    finally:
        run.end()
    err = "".join(run.stderr)
    assert code == 130, err[-2000:]  # (0: the report was done before the signal came)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert f"SIGINT: stopped; `tetherlab report {out}` makes the report" in err
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed"
    assert info["reason"].startswith("interrupted (SIGINT) while the report was made")


def _tmpfs_namespace() -> str | None:
    """Why a private tmpfs cannot be mounted here (a user and mount namespace), or None."""
    if shutil.which("unshare") is None:
        return "no unshare(1)"
    probe = subprocess.run(
        ["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=1m tmpfs /mnt"],
        capture_output=True,
        text=True,
    )
    return None if probe.returncode == 0 else f"no private tmpfs: {probe.stderr.strip()}"


@pytest.mark.skipif(_tmpfs_namespace() is not None, reason=str(_tmpfs_namespace()))
def test_a_full_disk_is_named_and_leaves_no_torn_json(tmp_path):
    """A run on a small disk (1 MB here, 2 MB in the issue): the reason named the world's
    "Bad file descriptor" (ENOSPC was only in agents' logs), the launcher's log pumps died
    with tracebacks, and report.json and summaries.json were left at 0 bytes. Now the
    reason names the full disk, and every JSON file is whole or absent. The disk is a tmpfs
    in a mount namespace of the test's own (no root needed); what was written is copied out
    before the namespace goes."""
    path = _config(tmp_path, "single.toml")
    mnt, kept = tmp_path / "disk", tmp_path / "kept"
    mnt.mkdir()
    script = (
        f'mount -t tmpfs -o size=1m tmpfs "{mnt}" || exit 99; '
        f'"$@" > "{tmp_path}/stdout" 2> "{tmp_path}/stderr"; code=$?; '
        f'cp -r "{mnt}/run" "{kept}"; exit $code'
    )
    cmd = ["unshare", "-rm", "sh", "-c", script, "sh"]
    cmd += tetherlab_cmd() + ["run", str(path), "--out", str(mnt / "run"), "--no-plots"]
    code = subprocess.run(cmd, timeout=600).returncode
    err = (tmp_path / "stderr").read_text()
    assert code == 1, err[-3000:]
    assert "Traceback" not in err, err[-3000:]
    info = json.loads((kept / "run.json").read_text())
    assert info["status"] == "failed"
    assert info["reason"].startswith(f"no space left on the disk of {mnt / 'run'}"), info
    for f in kept.rglob("*.json"):
        json.loads(f.read_text())  # whole, or not there at all
    assert not list(kept.rglob(".*.tmp"))  # no half-written file beside them


def test_a_start_up_s_silence_is_timed_by_a_setting_the_failure_names(tmp_path):
    """The launcher's 60 s limit on a starting process's silence was hard-coded (8 of 20
    starts under load failed at the world's first compile, "no progress for 60 s"), and
    no setting covered it. [world] startup_idle_s sets it, counted from the last sign of
    progress, and a start-up that exceeds it names the setting."""
    path = _config(tmp_path, "single.toml")
    out = tmp_path / "run"
    cmd = tetherlab_cmd() + ["run", str(path), "--out", str(out), "--no-plots"]
    # the world's imports alone are a silence longer than this
    cmd += ["--set", "world.startup_idle_s=0.05"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 1, run.stderr[-2000:]
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed"
    assert info["reason"].startswith(
        "world: no READY line, no progress for 0.05 s (world.startup_idle_s = 0.05)"
    ), info["reason"]
