"""Well-formed but unexpected input must not crash a process or hide a real message
(issue 12, items 3-6): each fault reproduced as a client or a separate Zenoh session would
send it, against the real processes."""

import json
import os
import socket
import time

import numpy as np
import pytest
from procs import REPO, free_port, scenario, stop_station_once_recorded, tetherlab

from tetherlab.autopilot.process import Autopilot
from tetherlab.bus import messages as m
from tetherlab.bus.keys import PREFIX, world_key
from tetherlab.bus.session import declare_publisher, open_session
from tetherlab.scenario import load_config


def test_a_clock_without_a_rate_is_refused_by_the_decoder():
    with pytest.raises(m.DecodeError, match="physics_rate_hz = 0"):
        m.Clock.decode(m.Clock(3, 15, 0).encode())
    assert m.Clock.decode(m.Clock(3, 15, 1000).encode()).time_s == 0.015


class _Sink:
    def __init__(self):
        self.sent = []

    def __call__(self, cmd):
        self.sent.append(m.ActuatorCommand.decode(cmd.encode()))


def test_a_malformed_clock_in_a_batch_does_not_drop_the_real_one(tmp_path):
    """Only the newest Clock of a batch is answered; a malformed sample after the real
    Clock was taken for the newest, and the real one was skipped (a lockstep timeout)."""
    path, _ = scenario(tmp_path, base="single.toml")
    ap = Autopilot(load_config(path), 1)  # its sockets are opened by run(), not here
    ap.send_command = sink = _Sink()
    key = f"{PREFIX}/{ap.run_name}/world/1/clock"
    good = m.Clock(0, 0, 1000, ap.cfg.world_id).encode()
    ap._process([("world", key, good), ("world", key, b"\x01\x01garbage")])
    assert [c.frame for c in sink.sent] == [0]  # the real Clock was answered
    assert ap.dropped == {"clock": 1} and ap.counters["skipped_clocks"] == 0
    zero_rate = m.Clock(1, 5, 0, ap.cfg.world_id).encode()
    ap._process([("world", key, zero_rate)])  # would divide by zero in the control step
    assert ap.dropped == {"clock": 2} and len(sink.sent) == 1


def test_the_ground_station_survives_arrays_nulls_and_deep_json(tmp_path):
    path, endpoint = scenario(tmp_path, base="single.toml")
    run = load_config(path).scenario.bus.run
    out = tmp_path / "gcs"
    with open_session(endpoint, listen=True) as session:  # this test is the hub
        status = declare_publisher(session, world_key(run, "status"))
        events = declare_publisher(session, world_key(run, "events"))
        with tetherlab("gcs", path, "--out", out, "--no-tlog") as gcs:
            gcs.json_line("READY ")
            limit = time.monotonic() + 30
            while not status.matching_status.matching:  # the station's subscription is up
                assert time.monotonic() < limit
                time.sleep(0.05)
            for bad in (b"[]", b"null", b"[" * 3000 + b"]" * 3000, b"\xff\xfe"):
                status.put(bad)
                events.put(bad)
            # a world's event, as it sends one (1 kHz physics: step 1000)
            events.put(json.dumps({"t_s": 1.0, "step": 1000, "kind": "touchdown", "body": "uav1"}))
            summary = stop_station_once_recorded(gcs, out / "events.jsonl", "touchdown")
    assert summary["dropped_samples"] == {"status": 4, "events": 4}
    lines = (out / "events.jsonl").read_text().splitlines()
    assert all(isinstance(json.loads(x), dict) for x in lines)


def _fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def test_mavlink_clients_that_come_and_go_leak_no_descriptor(tmp_path):
    port = free_port()
    path, _ = scenario(tmp_path, f"\n[autopilot]\ntcp_base_port = {port}\n", base="single.toml")
    with tetherlab("autopilot", path, "--id", 1) as ap:
        ap.json_line("READY ")

        def cycle():
            with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
                assert s.recv(1)  # accepted: the autopilot greets a client with a HEARTBEAT

        cycle()  # the first client's threads and buffers exist from here on
        before = _fds(ap.p.pid)
        for _ in range(200):
            cycle()
        limit = time.monotonic() + 30
        while _fds(ap.p.pid) > before + 2:  # the last readers see their EOF
            assert time.monotonic() < limit, (before, _fds(ap.p.pid))
            time.sleep(0.05)


def test_an_agent_counts_the_bad_samples_it_drops(tmp_path):
    from test_agent_process import _hand_over, _Payload

    from tetherlab.agents.process import Agent

    path, _ = scenario(tmp_path, base="single.toml")
    agent = Agent(load_config(path), 1)  # no socket before run()
    assert agent.ticks.take((0, b"")) is None  # a bad tick (inbox items: arrival ns, bytes)
    sent = m.Clock(1, 10, 1000, agent.cfg.world_id, sent_unix_ns=5_000_000)
    assert agent.ticks.take((7_500_000, m.Tick(sent).encode())).step == 10
    assert agent.ticks.receive_lag.summary()["p50"] == 2.5  # ms, from the world's stamp
    # a tick of a world of another scenario on the same run name and endpoint
    other = m.Tick(m.Clock(2, 20, 1000, agent.cfg.world_id ^ 1))
    assert agent.ticks.take((0, other.encode())) is None
    # measured at step 3, published at 3 + the profile's 5 ms latency: before the tick at 10
    good = m.Pose(1, 3, np.array([1.0, 2.0, 3.0]), np.array([1.0, 0, 0, 0])).encode()
    # the newest sample is garbage: dropped, counted, and the one before it is read
    _hand_over(agent, good, b"\x01\x03garbage")
    agent._read_position(10)
    assert agent.pos.tolist() == [1.0, 2.0, 3.0]
    agent.pos = None
    _hand_over(agent, b"\x01\x03garbage")
    agent._read_position(20)
    agent._on_mission(_Payload(b"[" * 3000 + b"]" * 3000))
    assert agent.dropped == {"optitrack": 2, "tick": 2, "mission": 1}
    assert agent.pos is None and agent.mission is None


def test_a_send_never_waits_for_a_client_that_does_not_read():
    """The vehicle's thread writes to each TCP client without blocking: what the kernel
    does not take waits in order, and a client that leaves more than the cap unread is
    dropped, its socket shut (its reader sees the end)."""
    from tetherlab.autopilot.link import TcpOut

    a, b = socket.socketpair()
    with a, b:
        a.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        b.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        a.setblocking(False)
        out = TcpOut(a, max_pending=64 * 1024)
        chunks = [k.to_bytes(4, "big") * 250 for k in range(10_000)]  # 1 kB each, numbered
        taken = 0
        with pytest.raises(OSError, match="bytes unread: dropped"):
            for c in chunks:
                out(c)  # never blocks: the kernel's share goes now, the rest waits
                taken += 1
        assert 64 <= taken < 10_000
        b.settimeout(10)
        got = bytearray()
        while data := b.recv(65536):
            got += data
        # what reached the client is the stream's beginning, in order, without a gap
        assert len(got) > 0 and bytes(got) == b"".join(chunks)[: len(got)]


def test_a_mavlink_client_that_never_reads_is_dropped_and_others_are_served(tmp_path):
    """A client that asks for the parameter table 6,000 times (about 7 MB of PARAM_VALUE)
    and reads none of it: the autopilot drops it once over 1 MiB waits unsent, and a
    second client is answered throughout; the summary counts the drop."""
    from mav import Companion

    from tetherlab.mavlink import mavlink2 as ml

    enc = ml.MAVLink(None, srcSystem=245, srcComponent=190)
    request = enc.param_request_list_encode(1, 1).pack(enc)
    port = free_port()
    path, _ = scenario(tmp_path, f"\n[autopilot]\ntcp_base_port = {port}\n", base="single.toml")
    with tetherlab("autopilot", path, "--id", 1) as ap:
        ap.json_line("READY ")
        stuck = socket.socket()
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stuck.connect(("127.0.0.1", port))
        good = Companion(f"tcp:127.0.0.1:{port}")
        with stuck:
            stuck.sendall(request * 6000)
            limit = time.monotonic() + 120
            while not any("dropped: client left" in line for line in ap.stderr):
                assert time.monotonic() < limit, "".join(ap.stderr)[-2000:]
                good.m.mav.param_request_read_send(1, 1, b"LAND_SPEED", -1)
                assert good.wait(lambda p: p.param_id == "LAND_SPEED", ["PARAM_VALUE"], 30)
        good.m.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)
        assert good.wait(lambda p: p.param_id == "GUID_TIMEOUT", ["PARAM_VALUE"], 30)
        assert ap.end() == 0
        summary = ap.json_line("SUMMARY ")
    assert summary["dropped_clients"] == 1 and summary["bad_frames"] == 0


def test_the_fuzzer_s_frames_are_mavlink_of_every_kind():
    """The fuzz harness (tetherlab bench fuzz) sends real MAVLink 2: its well-framed half
    parses back, message by message, to the type it was built as."""
    from tetherlab.bench.fuzz import random_message
    from tetherlab.mavlink import mavlink2 as ml

    rng = np.random.default_rng(1)
    enc = ml.MAVLink(None, srcSystem=245, srcComponent=190)
    classes = sorted(ml.mavlink_map.values(), key=lambda c: c.id)
    parser = ml.MAVLink(None)
    parser.robust_parsing = True
    kinds = set()
    for _ in range(3000):
        frame = random_message(rng, ml, enc, classes)
        msgs = parser.parse_buffer(frame) or []
        kinds.update(x.get_msgId() for x in msgs if x.get_type() != "BAD_DATA")
    assert len(kinds) > 0.8 * len(classes)  # nearly every message the dialect has


@pytest.mark.process  # tetherlab.bench.fuzz starts a world and an autopilot
def test_a_short_fuzz_slice_finds_no_crash_hang_or_leak():
    """CI's slice of `tetherlab bench fuzz` (which sends 100,000 of each): a realtime world
    and a `tetherlab autopilot` take hostile MAVLink and hostile bus samples (their clock,
    IMU, motion capture and actuator keys) and keep answering a clean client, with no
    descriptor left open; what they dropped they counted. (Before: a Clock far in the future
    overflowed the telemetry's time_boot_ms, a 1e300 position made the estimate nan, and
    both stopped the autopilot.)"""
    from tetherlab.bench.fuzz import fuzz

    out = fuzz(3000, 3000, seed=7)
    assert out["mavlink_frames"] == 3000 and out["bus_samples"] == 3000
    assert out["crashes"] == 0 and out["hangs"] == 0 and out["fd_growth"] <= 0
    assert out["bad_frames"] > 0 and out["dropped_samples"] > 0  # seen, and counted
    assert sum(out["dropped_commands"].values()) > 0  # the world's share
    # the autopilot kept answering clocks (a flood, or a busy machine, makes it skip stale
    # ones for the newest, by design: on two loaded cores 1.6 skipped per frame computed)
    assert out["autopilot_frames"] >= 50 and 0.0 <= out["skipped_clock_fraction"] < 1.0


def test_samples_no_sensor_could_report_are_refused_by_the_decoder():
    """Finite but impossible values (found by the fuzz harness): beyond an IMU's full scale
    or 100 km from the origin, a non-unit quaternion, a negative accuracy, a clock beyond
    MAVLink's 49.7-day time_boot_ms. Each would have overflowed an estimator or a
    telemetry field."""
    z3, q = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    bad = [
        (m.Imu(1, 5, np.array([0.0, 0.0, 200.0]), z3, z3), "accel_flu_m_s2: beyond ±156.9"),
        (m.Imu(1, 5, z3, np.array([40.0, 0, 0]), z3), "gyro_flu_rad_s: beyond"),
        (m.Pose(1, 5, np.array([1e300, 0, 0]), q), "pos_enu_m: beyond ±100000"),
        (m.Pose(1, 5, z3, 2 * q), "not a unit quaternion"),
        (m.GnssFix(1, 5, m.FIX_3D, 12, z3, z3, -1.0, 0.5), "h_acc_m = -1.0: not an accuracy"),
        (m.Clock(1, 2**52, 1000), "beyond MAVLink's time_boot_ms"),
    ]
    for msg, needle in bad:
        with pytest.raises(m.DecodeError, match=needle.replace("(", r"\(")):
            type(msg).decode(msg.encode())
    assert m.Pose.decode(m.Pose(1, 5, np.array([3.0, 4.8, 0.0]), q).encode()).step == 5


def test_an_autopilot_takes_only_clocks_its_world_could_send(tmp_path):
    """A forged frame number far ahead would hold back every real clock (frames only go
    forward); a forged rate would rescale time: refused, counted, and the real clock after
    them still answered."""
    path, _ = scenario(tmp_path, base="single.toml")
    ap = Autopilot(load_config(path), 1)  # 1 kHz physics, 500 Hz frames: 2 steps a frame
    key = world_key(ap.run_name, "clock", 1)
    assert ap.frame_steps == 2
    w = ap.cfg.world_id
    with pytest.raises(m.DecodeError, match="frames are 2 steps"):
        ap._clock_of(m.Clock(2**40, 4, 1000, w).encode())
    with pytest.raises(m.DecodeError, match="physics_rate_hz = 500, not 1000"):
        ap._clock_of(m.Clock(2, 4, 500, w).encode())
    # issue 16: a single.toml autopilot joined a leftover simulation.toml world of the same
    # run name; the world's scenario digest on every Clock tells them apart, by name
    other = load_config(REPO / "configs" / "simulation.toml").world_id
    assert other != w
    with pytest.raises(m.DecodeError, match=r"another world .* 'single', 1 UAV\(s\)"):
        ap._clock_of(m.Clock(2, 4, 1000, other).encode())
    sent = []
    ap.send_command = sent.append
    ap._process([("world", key, m.Clock(2**40, 4, 1000, w).encode())])
    ap._process([("world", key, m.Clock(2, 4, 1000, other).encode())])
    ap._process([("world", key, m.Clock(2, 4, 1000, w).encode())])
    assert ap.frame == 2 and len(sent) == 1 and sum(ap.dropped.values()) == 2


def test_a_udp_peer_is_heard_only_from_its_own_address():
    """`udp_out` sends to one ground station; only datagrams from that address are taken
    (a stranger's would share its parser's framing state): counted, and dropped."""
    import queue as queue_

    from tetherlab.autopilot.link import Link
    from tetherlab.mavlink import mavlink2 as ml

    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
    ):
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(10)
        inbox: queue_.Queue = queue_.Queue()
        link = Link(1, 1, "127.0.0.1", None, [("127.0.0.1", gcs.getsockname()[1])], inbox)
        link.start()
        try:
            (peer,) = link.clients()
            link.send(ml.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3))  # hello, ground
            _, vehicle = gcs.recvfrom(1024)
            stranger.sendto(b"\xfd\x00" * 10, vehicle)
            gcs.sendto(b"from the ground station", vehicle)
            kind, who, data = inbox.get(timeout=10)  # only the ground station's
            assert (kind, who, data) == ("mav", peer, b"from the ground station")
            assert link.ignored_datagrams == 1 and inbox.empty()
        finally:
            link.close()


def test_a_message_that_does_not_fit_its_fields_is_counted_not_fatal():
    """Found by the 100,000-frame fuzz: hostile IMU samples within full scale drove an
    estimate far beyond any flight, and GLOBAL_POSITION_INT's int32 latitude no longer held
    it; the pack error stopped the autopilot. Such a message is not sent, and counted."""
    import queue as queue_

    from tetherlab.autopilot.link import Link
    from tetherlab.mavlink import mavlink2 as ml

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(10)
        link = Link(1, 1, "127.0.0.1", None, [("127.0.0.1", gcs.getsockname()[1])], queue_.Queue())
        link.start()
        try:
            far = ml.MAVLink_global_position_int_message(0, 2**40, 0, 0, 0, 0, 0, 0, 0)
            link.send(far)
            link.send(far)
            assert link.unsendable == 2
            link.send(ml.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3))  # the next one goes on
            data, _ = gcs.recvfrom(1024)  # the first datagram the ground station gets
            (msg,) = ml.MAVLink(None).parse_buffer(data)
            assert msg.get_type() == "HEARTBEAT" and link.unsendable == 2
        finally:
            link.close()


def test_a_flood_of_bad_samples_is_counted_whole_and_logged_in_part(capsys):
    """Every dropped sample is counted; the log has the first ten of a stream, then every
    thousandth with its count (a world of another scenario, whose every clock an autopilot
    refuses, would otherwise write 200 lines a second)."""
    from tetherlab.bus.session import log_drop

    for n in range(1, 3001):
        log_drop("autopilot 1", "clock", "Clock frame 7 at step 35: frames are 2 steps", n)
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 13 and "#10:" in lines[9] and "every 1000th" in lines[9]
    assert lines[-1].startswith("autopilot 1: dropped clock #3000: Clock frame 7")
