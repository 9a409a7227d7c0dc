"""Well-formed but unexpected input must not crash a process or hide a real message
(issue 12, items 3-6): each fault reproduced as a client or a separate Zenoh session would
send it, against the real processes."""

import json
import os
import socket
import time
import types

import numpy as np
import pytest
from procs import free_port, scenario, tetherlab

from tetherlab.autopilot.process import Autopilot
from tetherlab.bus import messages as m
from tetherlab.bus.keys import PREFIX, world_key
from tetherlab.bus.session import declare_publisher, open_session
from tetherlab.config import load_config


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
    good = m.Clock(0, 0, 1000).encode()
    ap._process([("world", key, good), ("world", key, b"\x01\x01garbage")])
    assert [c.frame for c in sink.sent] == [0]  # the real Clock was answered
    assert ap.counters["dropped_samples"] == 1 and ap.counters["skipped_clocks"] == 0
    zero_rate = m.Clock(1, 5, 0).encode()
    ap._process([("world", key, zero_rate)])  # would divide by zero in the control step
    assert ap.counters["dropped_samples"] == 2 and len(sink.sent) == 1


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
            events.put(json.dumps({"t_s": 1.0, "kind": "touchdown", "body": "uav1"}))
            limit = time.monotonic() + 30
            while "touchdown" not in (out / "events.jsonl").read_text():
                assert gcs.p.poll() is None, "".join(gcs.stderr)[-2000:]
                assert time.monotonic() < limit
                time.sleep(0.05)
            gcs.p.send_signal(2)
            assert gcs.p.wait(timeout=30) == 0, "".join(gcs.stderr)[-2000:]
            summary = gcs.json_line("SUMMARY ")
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
    from tetherlab.agents.process import Agent

    class Payload:
        def __init__(self, b):
            self.b = b

        def to_bytes(self):
            return self.b

    class Ring:  # the position stream's ring buffer on the bus (try_recv: newest samples)
        def __init__(self, *payloads):
            self.samples = [types.SimpleNamespace(payload=Payload(p)) for p in payloads]

        def try_recv(self):
            return self.samples.pop(0) if self.samples else None

    path, _ = scenario(tmp_path, base="single.toml")
    agent = Agent(load_config(path), 1)  # no socket before run()
    assert agent._take(b"") is None  # a bad tick
    # measured at step 3, published at 3 + the profile's 5 ms latency: before the tick at 10
    good = m.Pose(1, 3, np.array([1.0, 2.0, 3.0]), np.array([1.0, 0, 0, 0])).encode()
    # the newest sample is garbage: dropped, counted, and the one before it is read
    agent.position_ring = Ring(good, b"\x01\x03garbage")
    tick = agent._take(m.Clock(1, 10, 1000).encode())
    assert tick.step == 10 and agent.pos.tolist() == [1.0, 2.0, 3.0]
    agent.pos, agent.position_ring = None, Ring(b"\x01\x03garbage")
    assert agent._take(m.Clock(2, 20, 1000).encode()).step == 20
    agent._on_mission(Payload(b"[" * 3000 + b"]" * 3000))
    assert agent.dropped == {"optitrack": 2, "tick": 1, "mission": 1}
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
