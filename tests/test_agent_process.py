"""The agent as a process, in both dialects of the built-in autopilot: `tetherlab run` on the
one-QDrone scenario (world, autopilot, ground station, agent: separate processes, real Zenoh,
real MAVLink), flying the scenario's UAV circle with the ESO controller from the ground."""

import json
import types

import numpy as np
import pytest
from procs import free_mavlink_base, free_port, scenario, tetherlab

from tetherlab import backends
from tetherlab.backends import TimeMode
from tetherlab.mavlink.dialects import ARDUPILOT
from tetherlab.scenario import load_config


@pytest.mark.parametrize("dialect", ["ardupilot", "px4"])
def test_agent_takes_off_tracks_its_circle_and_lands(tmp_path, dialect):
    extra = (
        f'\n[autopilot]\ndialect = "{dialect}"\ntcp_base_port = {free_mavlink_base()}\n'
        "\n[mission]\ntrack_at_s = 8.0\ntrack_s = 20.0\n\n[report]\nsettle_s = 10.0\n"
    )
    path, _ = scenario(tmp_path, extra, base="single.toml")
    out = tmp_path / "run"
    with tetherlab("run", path, "--out", out, "--no-plots") as run:
        assert run.p.wait(timeout=400) == 0, "".join(run.stderr)[-3000:]
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "completed"
    ready = json.loads(
        next(
            line[6:]
            for line in (out / "logs" / "agent1.log").read_text().splitlines()
            if line.startswith("READY ")
        )
    )
    assert ready["dialect"] == dialect
    run_name = info["run"]
    # its own streams and the mission, nothing else: no payload (uwb), no truth, no other UAV
    assert sorted(ready["subscriptions"]) == sorted(
        [
            f"tetherlab/{run_name}/gcs/0/mission",
            f"tetherlab/{run_name}/world/0/ended",
            f"tetherlab/{run_name}/world/1/tick",  # its position samples come with it
        ]
    )
    report = json.loads((out / "report.json").read_text())
    (uav,) = report["uavs"]
    assert uav["samples"] == 101  # 10 s of window at 10 Hz, both ends
    # the 0.5 m circle at 0.3 rad/s, tracked through the autopilot at 10 Hz from OptiTrack
    assert uav["mean_error_m"] < 0.05 and uav["max_error_m"] < 0.15
    phases = [e["phase"] for e in report["events"] if e["kind"] == "phase"]
    assert phases == ["mission", "takeoff", "formation", "track", "land", "done"]
    assert any(e["kind"] == "touchdown" for e in report["events"])
    assert (out / "vehicle1.tlog").stat().st_size > 1000
    # the ground station's 10 Hz ATTITUDE: on the frames at multiples of 0.1 s of sim time,
    # one every 100 ms (a sum of 0.1 s steps, rounded up, once fired a frame late)
    boot_ms = _tlog_times(out / "vehicle1.tlog", "ATTITUDE")
    assert len(boot_ms) > 200
    assert {b - a for a, b in zip(boot_ms, boot_ms[1:], strict=False)} == {100}
    assert all(t % 100 == 0 for t in boot_ms)


def _tlog_times(tlog, kind: str) -> list[int]:
    """time_boot_ms of every `kind` message in a .tlog."""
    from tetherlab.mavlink import mavutil

    reader = mavutil.mavlink_connection(str(tlog))
    times = []
    while (msg := reader.recv_match(type=kind)) is not None:
        times.append(msg.time_boot_ms)
    reader.close()
    return times


def test_run_flies_autopilots_already_running_elsewhere(tmp_path):
    """--autopilot mavlink:URL: the vehicle is someone else's (here a built-in SITL started
    by hand, in realtime, on its own run name); the run starts no world and no autopilot,
    and its agent flies by the vehicle's LOCAL_POSITION_NED on wall-clock time."""
    port = free_port()
    extra = (
        f"\n[autopilot]\ntcp_base_port = {port}\n"
        "\n[mission]\ntrack_at_s = 4.0\ntrack_s = 4.0\n\n[report]\nsettle_s = 1.0\n"
    )
    path, _ = scenario(tmp_path, extra, base="single.toml")
    out = tmp_path / "run"
    # the vehicle's own world on a bus of its own: nothing of the run's reaches it, and the
    # run must make its own Zenoh rendezvous (its ground station listens)
    elsewhere = f'bus.world_endpoint="tcp/127.0.0.1:{free_port()}"'
    with tetherlab("sitl", path, "--run", f"elsewhere{port}", "--set", elsewhere) as sitl:
        sitl.wait_for("READY ")
        with tetherlab(
            "run", path, "--autopilot", f"mavlink:tcp:127.0.0.1:{port}", "--out", out, "--no-plots"
        ) as run:
            assert run.p.wait(timeout=300) == 0, "".join(run.stderr)[-3000:]
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "completed" and info["autopilot"] == "mavlink"
    assert set(info["exit_codes"]) == {"gcs", "agent1"}  # no world, no autopilot of its own
    assert not (out / "truth.csv").exists()
    ready = json.loads(
        next(
            line[6:]
            for line in (out / "logs" / "agent1.log").read_text().splitlines()
            if line.startswith("READY ")
        )
    )
    assert ready["position_source"] == "mavlink"
    assert ready["subscriptions"] == [f"tetherlab/{info['run']}/gcs/0/mission"]
    report = json.loads((out / "report.json").read_text())
    assert report["truth"].startswith("none")
    (uav,) = report["uavs"]
    # measured by the vehicle's own estimate: the circle within a few cm, no thrust known
    assert uav["samples"] >= 30 and uav["mean_error_m"] < 0.08
    assert uav["max_thrust_n"] is None and report["payload"] is None
    phases = [e["phase"] for e in report["events"] if e["kind"] == "phase"]
    assert phases == ["mission", "takeoff", "formation", "track", "land", "done"]
    # its own clock's 10 Hz (the jitter of a wall-clock agent read 0: its ticks went unstamped)
    agent = info["summaries"]["agent1"]
    assert agent["tick_interval_ms_median"] == pytest.approx(100.0, abs=5.0)
    assert agent["jitter_ms_p99"] > 0.0
    # the vehicle said what it is (AUTOPILOT_VERSION): no wait on ArduCopter parameters
    assert agent["params"] == {"checked": 0, "skipped": "tetherlab's built-in autopilot"}


class _Payload:
    def __init__(self, b):
        self.b = b

    def to_bytes(self):
        return self.b


def _hand_over(agent, *samples):
    """Samples as the world hands them over with a tick (m.Tick), the oldest first."""
    agent.ticks.samples += samples


def test_a_tick_reads_the_newest_sample_published_before_it(tmp_path):
    """A tick brings the samples published since the last one (m.Tick); the agent reads
    the newest usable one. The world publishes a sample measured at step k at k + the
    profile's latency (OptiTrack: 5 ms, 5 steps at 1 kHz), so the tick at step 100 sees
    what was published before it. (A sample a faulty link delays beyond its tick waits for
    the tick of its arrival: test_faults.py's link burst.)"""
    from tetherlab.agents.process import Agent
    from tetherlab.bus import messages as m

    path, _ = scenario(tmp_path, base="single.toml")
    agent = Agent(load_config(path), 1)
    assert agent.source == "optitrack" and agent.position_latency_steps == 5

    def pose(step):
        return m.Pose(1, step, np.array([step, 0.0, 0.0]), np.array([1.0, 0, 0, 0])).encode()

    _hand_over(agent, pose(87), pose(95))  # published at 92 and 100
    agent._read_position(100)  # at the tick of step 100
    assert agent.pos[0] == 95 and agent.ticks.samples == []
    agent._read_position(200)  # a tick that brought nothing keeps the one in hand
    assert (agent.pos[0], agent.pos_stamp) == (95, 95)
    # garbage, then an older sample than the one in hand (a stale duplicate): neither is read
    _hand_over(agent, pose(90), b"\x01\x03garbage")
    agent._read_position(300)
    assert agent.pos_stamp == 95 and agent.dropped == {"optitrack": 1}
    _hand_over(agent, pose(196), pose(295))
    agent._read_position(300)
    assert agent.pos_stamp == 295 and agent.position_later == []


def test_an_agent_started_before_its_autopilot_waits_for_it(tmp_path):
    """An onboard computer boots before its autopilot, and containers (compose's depends_on
    waits for a start, not a port) start in any order: the agent tries the autopilot's
    MAVLink endpoint each second for [agent] connect_timeout_s, saying so, and connects
    once it listens; past the timeout it stops, naming the URL and the key."""
    import signal
    import socket

    port = free_port()
    path, _ = scenario(tmp_path, "", base="single.toml")
    url = f'agent.mavlink_url="tcp:127.0.0.1:{port}"'
    common = ("agent", path, "--run", f"boot{port}", "--id", "1", "--set", url)
    with tetherlab(*common, "--set", "agent.connect_timeout_s=120") as agent:
        agent.wait_for_text("waiting for the autopilot at tcp:127.0.0.1:")
        with socket.create_server(("127.0.0.1", port)) as server:
            server.settimeout(30.0)
            conn, _ = server.accept()  # the agent's retry reached the autopilot's port
            # connected, waiting for a HEARTBEAT that does not come: a stop ends the wait
            # (it used to run out its 60 s first)
            agent.p.send_signal(signal.SIGINT)
            assert agent.p.wait(timeout=20) == 1
            conn.close()
        assert "stopped: AgentFailed: signal SIGINT" in "".join(agent.stderr)
    with tetherlab(*common, "--set", "agent.connect_timeout_s=2") as agent:
        assert agent.p.wait(timeout=60) != 0
    said = "".join(agent.stderr)  # read whole once the context has ended it
    assert f"the autopilot at tcp:127.0.0.1:{port} accepted no connection within 2 s" in said
    assert "connect_timeout_s" in said


def test_run_says_soon_when_a_vehicle_elsewhere_does_not_answer(tmp_path):
    """`tetherlab run` starts each agent once its autopilot is ready (or, with mavlink:URL,
    running elsewhere): a refused connection fails the run in 10 s, naming the URL, not
    after an onboard computer's boot allowance of 120 s."""
    port = free_port()
    path, _ = scenario(tmp_path, "", base="single.toml")
    out = tmp_path / "run"
    url = f"tcp:127.0.0.1:{port}"
    with tetherlab("run", path, "--autopilot", f"mavlink:{url}", "--out", out) as run:
        assert run.p.wait(timeout=120) != 0
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed"
    assert f"the autopilot at {url} accepted no connection within 10 s" in info["reason"]


def test_in_lockstep_a_tick_s_mavlink_goes_out_after_the_state_that_counts_it(tmp_path):
    """_state_first: the target packed during a tick is written only once the state that
    counts it (mav_sent) is published, in one write; outside it, writes go at once."""
    from pymavlink.dialects.v20 import ardupilotmega as ml

    from tetherlab.agents.autopilot_link import AutopilotLink
    from tetherlab.agents.process import Agent
    from tetherlab.bus import messages as m

    path, _ = scenario(tmp_path, base="single.toml")
    agent = Agent(load_config(path), 1)
    assert not agent.wall_clock
    order = []

    class Conn:  # the connection pymavlink's packer writes to
        def write(self, buf):
            order.append(("mav", bytes(buf)))

    conn = Conn()
    conn.mav = ml.MAVLink(conn, srcSystem=1, srcComponent=191)
    agent.autopilot = AutopilotLink(
        conn, 1, local_position=False, geo_origin=(0.0, 0.0, 0.0), on_position=None
    )
    agent.pub_state = types.SimpleNamespace(put=lambda data: order.append(("state", data)))
    agent.dialect = ARDUPILOT

    with agent._state_first():
        agent._target(0b110000111111, acc=(0.1, 0.2, 0.3))
        agent._companion_heartbeat()
        assert order == [] and agent.mav_sent == 2  # counted, not written
        agent._publish_state(100)
        assert [k for k, _ in order] == ["state", "mav"]
        assert m.AgentStatus.decode(order[0][1]).mav_sent == 2
        parsed = ml.MAVLink(None).parse_buffer(order[1][1])
        assert [p.get_type() for p in parsed] == [
            "SET_POSITION_TARGET_LOCAL_NED",
            "HEARTBEAT",
        ]
        agent._target(0b110000111111)  # held until the block ends, then written
        assert len(order) == 2
    assert len(order) == 3 and order[2][0] == "mav"
    agent._target(0b110000111111)  # outside: at once
    assert len(order) == 4
    # a SITL's bridge waits for the release alone: its agent writes first, as before
    agent.time_mode = TimeMode.LOCKSTEP_SIM_TIME
    with agent._state_first():
        agent._target(0b110000111111)
        assert len(order) == 5
    sitl = Agent(load_config(path), 1, sim_time_waits=True)
    assert not sitl.autopilot_counts_mavlink
    for kind, mode in (("builtin", TimeMode.LOCKSTEP_GATED), ("px4", TimeMode.LOCKSTEP_SIM_TIME)):
        assert Agent(load_config(path), 1, backend=backends.get(kind)).time_mode is mode
    # PX4's offboard link: the backend names it, from [px4] instance_base
    px4 = Agent(load_config(path, {"px4.instance_base": 3}), 1, backend=backends.get("px4"))
    assert px4.mavlink_url == "udpin:127.0.0.1:14543"


def test_the_tracking_reference_is_sampled_before_the_ticks(tmp_path):
    """`_reference_table`, made when the mission comes: the reference of every tick the
    tracking takes, keyed by its step, bit for bit what `sample` gives at that tick's τ, and
    none of the ticks before it. A tick it missed would be sampled in the tick (the report
    the same, the tick slower), so it must reach the last tracked tick: τ up to track_s."""
    from tetherlab.agents.process import Agent

    path, _ = scenario(tmp_path, base="single.toml")
    agent = Agent(load_config(path), 1)
    track_at, track_s = 8.0, 20.0
    agent.step = 3 * agent.tick_steps  # the mission's tick, well before the tracking's
    table = agent._reference_table(track_at, track_s)
    ticks = []
    step = agent.step
    while step / agent.rate - track_at <= track_s + 1e-9:  # as `_track` ends
        if step / agent.rate + 1e-9 >= track_at:  # as the formation's ticks end
            ticks.append(step)
        step += agent.tick_steps
    assert ticks[0] / agent.rate == pytest.approx(track_at)
    assert ticks[-1] / agent.rate - track_at == pytest.approx(track_s)
    assert set(ticks) <= set(table) and len(table) <= len(ticks) + 1
    assert min(table) == ticks[0]
    for s in ticks:
        for got, want in zip(table[s], agent.ref.sample(s / agent.rate - track_at), strict=True):
            assert np.array_equal(got, want)
    # realtime (no world waiting for the tick: no burst of work at the mission) and the wall
    # clock (no step grid): each tick samples for itself
    for mode in (TimeMode.REALTIME, TimeMode.WALL_CLOCK):
        agent.time_mode = mode
        assert agent._reference_table(track_at, track_s) == {}
