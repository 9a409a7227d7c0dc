"""Watch it fly (issue 35): the live view on a run in flight, its replay, and the exports, each
against the real thing: a real lockstep rehearsal, Rerun's own client of its stream, the
mcap library and Rerun's readers, Rerun's web viewer in a real headless Chromium."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pytest
from procs import (
    Proc,
    free_mavlink_base,
    free_port,
    scenario,
    tetherlab_cmd,
    without_wall_clock,
)

N = 3
RERUN = Path(shutil.which("rerun") or Path(__file__).parents[1] / ".venv" / "bin" / "rerun")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """The paper's simulation (3 s of tracking, the window its last 2, in the start-up
    transient: a verdict threshold of 5 m, chosen for this test) twice at once with one
    seed: once with the live view and a Rerun client saving what the view streams, once
    without."""
    tmp = tmp_path_factory.mktemp("view")
    extra = (
        "\n[plan]\nduration_s = 12.0\n\n[report]\nsettle_s = 1.0\nmax_mean_error_m = 5.0\n"
        f"\n[autopilot]\ntcp_base_port = {free_mavlink_base()}\n"
    )
    path, _ = scenario(tmp, extra, base="simulation.toml")
    web, grpc = free_port(), free_port()
    plain = Proc(
        tetherlab_cmd()
        + ["run", str(path), "--out", str(tmp / "plain"), "--no-plots", "--duration", "3"]
    )
    viewed = Proc(
        tetherlab_cmd()
        + ["run", str(path), "--out", str(tmp / "viewed"), "--no-plots", "--duration", "3"]
        + ["--set", f"autopilot.tcp_base_port={free_mavlink_base()}"]
        + ["--set", f'bus.world_endpoint="tcp/127.0.0.1:{free_port()}"']
        + ["--view", "--view-web-port", str(web), "--view-grpc-port", str(grpc)]
    )
    client = None
    try:
        line = viewed.wait_for("live view: ", timeout=300)
        relay = line.rsplit("rerun --connect ", 1)[1].rstrip(")").strip()
        client = Proc([str(RERUN), "--connect", relay, "--save", str(tmp / "live.rrd")])
        for p in (plain, viewed):
            assert p.p.wait(timeout=600) == 0, "".join(p.stderr)[-3000:]
    finally:
        for p in (plain, viewed):
            p.end()
        if client is not None:
            client.end()
    reports = [json.loads((tmp / d / "report.json").read_text()) for d in ("plain", "viewed")]
    return tmp, reports, json.loads((tmp / "viewed" / "run.json").read_text())


def test_the_view_changes_nothing_a_lockstep_report_says(flown):
    _, (plain, viewed), _ = flown
    assert plain["status"] == viewed["status"] == "completed"
    assert without_wall_clock(plain) == without_wall_clock(viewed)


def test_a_client_of_the_view_s_stream_receives_every_uav_s_pose_while_it_flies(flown):
    """Rerun's own client (`rerun --connect ... --save`) of the view's stream: the UAVs'
    poses and arms, their tethers and the payload, a row a frame, as many as the view logged
    truth frames (its summary), each with N UAVs and N tethers."""
    from rerun.chunk import RrdReader

    tmp, _, run = flown
    view = run["summaries"]["view"]
    shown = view["truth_frames_shown"]
    # a few while it flew, never more than it heard nor than its rate allows in its wall
    # time: how many depends on how fast this machine ran the lockstep run, not on the run
    assert 2 <= shown <= view["truth_samples_heard"]
    assert shown <= view["rate_hz"] * view["wall_time_s"] + 2
    summary = str(RrdReader(tmp / "live.rrd").store().summary())
    rows = {}
    for line in summary.splitlines():
        path, _, rest = line.partition(" rows=")
        if rest and "static=False" in rest:
            rows[path.strip()] = rows.get(path.strip(), 0) + int(rest.split()[0])
    for path in ("/world/uavs", "/world/arms", "/world/tethers", "/world/payload"):
        assert rows.get(path) == shown, path
    assert rows.get("/plots/error/uav1", 0) > 0  # the agents' states were heard too


def test_export_mcap_reads_back_with_the_run_s_channels_counts_and_time(flown, run_cli):
    from mcap.reader import make_reader
    from rerun.chunk import McapReader

    tmp, _, _ = flown
    run_dir = tmp / "plain"
    res = run_cli("export", run_dir, "--format", "mcap", "--out", tmp / "run.mcap")
    assert res.returncode == 0, res.stderr
    truth = np.loadtxt(run_dir / "truth.csv", delimiter=",", skiprows=1)
    with open(tmp / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    stats = summary.statistics
    topics = {ch.topic: cid for cid, ch in summary.channels.items()}
    schema = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    for i in range(1, N + 1):
        assert stats.channel_message_counts[topics[f"/uav{i}/pose"]] == truth.shape[0]
        assert schema[f"/uav{i}/pose"] == "foxglove.PoseInFrame"
    assert (
        schema["/scene"] == "foxglove.SceneUpdate" and schema["/tf"] == "foxglove.FrameTransforms"
    )
    assert (
        stats.channel_message_counts[topics["/payload/uwb"]]
        == sum(1 for _ in open(run_dir / "uwb.csv")) - 1
    )
    # the log time is the run's sim time
    assert stats.message_start_time == 0
    assert stats.message_end_time == pytest.approx(truth[-1, 0] * 1e9, abs=1e6)
    # documented in the run directory's README, channel by channel
    readme = (run_dir / "README.md").read_text()
    assert "## run.mcap" in readme and "`/uavI/pose`" in readme and "`/scene`" in readme
    # Rerun reads it as MCAP with Foxglove's schemas too
    assert McapReader(tmp / "run.mcap").time_bounds() == (0, stats.message_end_time)


def test_export_rrd_replays_in_rerun(flown, run_cli):
    from rerun.chunk import RrdReader

    tmp, _, _ = flown
    res = run_cli("export", tmp / "plain", "--format", "rrd", "--out", tmp / "run.rrd")
    assert res.returncode == 0, res.stderr
    truth_rows = sum(1 for _ in open(tmp / "plain" / "truth.csv")) - 1
    summary = str(RrdReader(tmp / "run.rrd").store().summary())
    for path in ("/world/uavs", "/world/arms", "/world/tethers", "/world/payload"):
        assert f"{path} rows={truth_rows} " in summary, path


@pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium on PATH (Debian: apt-get install chromium)"
)
def test_the_replay_opens_in_a_real_browser_from_this_machine_only(flown, tmp_path):
    """`tetherlab view RUN_DIR` serves Rerun's web viewer from the wheel; headless Chromium
    (Debian's, driven by Playwright) loads it with every request beyond this machine
    refused: the page comes up, the viewer reaches the run's stream, and its canvas is not
    blank."""
    from playwright.sync_api import sync_playwright

    tmp, _, _ = flown
    web, grpc = free_port(), free_port()
    view = Proc(
        tetherlab_cmd()
        + ["view", str(tmp / "plain"), "--no-browser"]
        + ["--web-port", str(web), "--grpc-port", str(grpc)]
    )
    try:
        relay = view.wait_for("stream ", timeout=120)
        url = f"http://127.0.0.1:{web}/?url={quote(relay, safe='')}"
        local, refused = [], []
        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=CHROMIUM,
                args=[
                    "--no-sandbox",
                    "--use-angle=swiftshader",
                    "--enable-unsafe-swiftshader",
                    "--js-flags=--no-wasm-tier-up",
                ],
            )
            # small: a software rasteriser draws it sooner
            page = browser.new_page(viewport={"width": 800, "height": 450})

            def route(r):
                host = r.request.url.split("/")[2] if "://" in r.request.url else ""
                if host.startswith("127.0.0.1:") or host.startswith("localhost:"):
                    local.append(r.request.url)
                    r.continue_()
                else:
                    refused.append(r.request.url)
                    r.abort()

            page.route("**/*", route)
            page.goto(url)
            page.wait_for_selector("canvas", timeout=60_000)
            shot = tmp_path / "view.png"
            # the viewer draws once the stream's data are in: wait for a canvas that is
            # not one flat colour (a readiness signal, polled; not a fixed sleep)
            for _ in range(120):
                page.screenshot(path=str(shot))
                pixels = _pixels(shot)
                if pixels.std() > 10.0 and _distinct_colours(pixels) > 50:
                    break
                page.wait_for_timeout(300)
            browser.close()
        assert any(f":{web}/" in u for u in local)  # the page and its wasm from the view
        assert any(f":{grpc}/" in u for u in local)  # the viewer reached the run's stream
        assert pixels.std() > 10.0 and _distinct_colours(pixels) > 50
    finally:
        code = view.end()
    assert code == 0  # Ctrl-C (SIGINT) ends the replay's server, cleanly


def _pixels(png: Path) -> np.ndarray:
    import matplotlib.image

    return (matplotlib.image.imread(png)[..., :3] * 255).astype(np.uint8)


def _distinct_colours(pixels: np.ndarray) -> int:
    return int(np.unique(pixels.reshape(-1, 3)[::97], axis=0).shape[0])


def test_export_of_a_directory_that_is_not_a_run_says_so(tmp_path, run_cli):
    res = run_cli("export", tmp_path)
    assert res.returncode == 2 and "not a run directory (no config.json)" in res.stderr
