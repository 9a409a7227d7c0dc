"""The autopilot's MAVLink service against real clients: parameters, stream rates, failsafes,
signing, garbage, and MAVProxy routing with its .tlog."""

import os
import shutil
import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mav import Companion, ml
from procs import Proc, free_port
from test_autopilot_flight import FAST, sitl_config, start_sitl

from tetherlab.autopilot.params import TABLE
from tetherlab.mavlink import mavutil, received


def param_value(c, name, timeout=10):
    return c.wait(lambda p: p.param_id == name, ["PARAM_VALUE"], timeout)


def test_params_stream_rates_and_garbage(tmp_path):
    path, port = sitl_config(tmp_path)
    with start_sitl(path) as sitl:
        sitl.json_line("READY ")
        c = Companion(f"tcp:127.0.0.1:{port}")
        # the whole table, then one read, one good set, one refused set
        c.m.mav.param_request_list_send(1, 1)
        seen = set()
        limit = time.monotonic() + 30
        while len(seen) < len(TABLE) and time.monotonic() < limit:
            p = c.recv(["PARAM_VALUE"], 5)
            if p is not None:
                seen.add(p.param_id)
                assert p.param_count == len(TABLE)
        assert seen == set(TABLE)
        c.m.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 2.5, ml.MAV_PARAM_TYPE_REAL32)
        assert param_value(c, "GUID_TIMEOUT").param_value == pytest.approx(2.5)
        c.m.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 1e6, ml.MAV_PARAM_TYPE_REAL32)
        assert param_value(c, "GUID_TIMEOUT").param_value == pytest.approx(2.5)  # kept
        assert any("Param refused" in t for t in c.texts) or c.wait(
            lambda s: "Param refused" in s.text, ["STATUSTEXT"], 5
        )
        c.m.mav.param_request_read_send(1, 1, b"LAND_SPEED", -1)
        assert param_value(c, "LAND_SPEED").param_value == pytest.approx(50.0)
        # SET_MESSAGE_INTERVAL: ATTITUDE at 50 Hz of sim time, measured by time_boot_ms
        assert (
            c.command(ml.MAV_CMD_SET_MESSAGE_INTERVAL, ml.MAVLINK_MSG_ID_ATTITUDE, 20000)
            == ml.MAV_RESULT_ACCEPTED
        )
        c.wait(lambda a: True, ["ATTITUDE"], 5)
        stamps = []
        while len(stamps) < 150:
            a = c.recv(["ATTITUDE"], 5)
            assert a is not None
            stamps.append(a.time_boot_ms)
        rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000)
        assert rate == pytest.approx(50, rel=0.1)
        # AUTOPILOT_VERSION on request
        assert c.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
        ver = c.wait(lambda v: True, ["AUTOPILOT_VERSION"], 10)
        assert ver.capabilities & ml.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        # unknown command: UNSUPPORTED, not silence
        assert c.command(ml.MAV_CMD_DO_FLIGHTTERMINATION, 1) == ml.MAV_RESULT_UNSUPPORTED
        # garbage: random bytes, truncated frames, bad CRCs, on a second connection
        rng = np.random.default_rng(0)
        good = ml.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(
            ml.MAVLink(None, srcSystem=250, srcComponent=1)
        )
        with socket.create_connection(("127.0.0.1", port)) as s:
            for k in range(3000):
                kind = k % 3
                if kind == 0:
                    data = rng.integers(0, 256, int(rng.integers(1, 300))).astype(np.uint8)
                    data = data.tobytes()
                elif kind == 1:
                    data = good[: int(rng.integers(1, len(good)))]
                else:
                    b = bytearray(good)
                    b[-1] ^= 0xFF  # bad CRC
                    data = bytes(b)
                s.sendall(data)
        # still serving: a command round trip, and the errors counted in SYS_STATUS
        assert c.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
        st = c.wait(lambda s: s.errors_comm > 100, ["SYS_STATUS"], 20)
        assert st is not None
        c.close()


def test_guided_timeout_brakes_then_lands(tmp_path):
    path, port = sitl_config(tmp_path)
    with start_sitl(path, speedup=FAST) as sitl:
        sitl.json_line("READY ")
        c = Companion(f"tcp:127.0.0.1:{port}")
        for name, value in (("GUID_TIMEOUT", 1.0), ("FS_GUID_LAND_S", 2.0)):
            c.m.mav.param_set_send(1, 1, name.encode(), value, ml.MAV_PARAM_TYPE_REAL32)
            assert param_value(c, name).param_value == pytest.approx(value)
        assert c.command(ml.MAV_CMD_DO_SET_MODE, 1, 4) == 0
        assert c.arm() == 0
        assert c.command(ml.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == 0
        assert c.wait(
            lambda e: e.landed_state == ml.MAV_LANDED_STATE_IN_AIR, ["EXTENDED_SYS_STATE"], 60
        )
        # stream velocity targets (north 0.5 m/s) for a while, then stop
        mask = 0b111 | (0b111 << 6) | (1 << 10) | (1 << 11)
        for _ in range(20):
            c.m.mav.set_position_target_local_ned_send(
                0, 1, 1, ml.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0
            )
            c.recv(["LOCAL_POSITION_NED"], 2)
        brake = c.wait(lambda s: "Guided timeout" in s.text, ["STATUSTEXT"], 60)
        assert brake is not None, c.texts
        land = c.wait(lambda s: "landing" in s.text.lower(), ["STATUSTEXT"], 60)
        assert land is not None, c.texts
        assert c.wait(lambda h: h.custom_mode == 9, ["HEARTBEAT"], 10)  # LAND
        assert c.wait(
            lambda h: not h.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED, ["HEARTBEAT"], 90
        ), c.texts
        # and an out-of-envelope or non-finite target is refused and said so
        c.position_target(float("nan"), 0, -1)
        assert c.wait(lambda s: "rejected" in s.text, ["STATUSTEXT"], 10)
        c.close()


def test_signing_rejects_unsigned(tmp_path):
    key = bytes(range(32))
    path, port = sitl_config(tmp_path)
    path.write_text(path.read_text() + f'signing_key_hex = "{key.hex()}"\n')
    with start_sitl(path) as sitl:
        sitl.json_line("READY ")
        # The refused commands ask for LOITER (5), the signed one for GUIDED (4). One thread
        # handles every client's frames in arrival order, so once a HEARTBEAT asked for
        # after them has come back, both refused frames have been handled: no waiting for
        # an ACK that must not come.
        plain = Companion(f"tcp:127.0.0.1:{port}")  # hears the (signed) heartbeats
        plain.m.mav.command_long_send(1, 1, ml.MAV_CMD_DO_SET_MODE, 0, 1, 5, 0, 0, 0, 0, 0)
        signed = Companion(f"tcp:127.0.0.1:{port}")
        signed.m.setup_signing(key, sign_outgoing=True)
        assert signed.command(ml.MAV_CMD_DO_SET_MODE, 1, 4) == ml.MAV_RESULT_ACCEPTED
        wrong = Companion(f"tcp:127.0.0.1:{port}")
        wrong.m.setup_signing(bytes(32), sign_outgoing=True)
        wrong.m.mav.command_long_send(1, 1, ml.MAV_CMD_DO_SET_MODE, 0, 1, 5, 0, 0, 0, 0, 0)
        # the signed client's request, after the wrong one's frames on the wire
        signed.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_HEARTBEAT)
        hb = signed.wait(lambda h: True, ["HEARTBEAT"], 5)
        assert hb.custom_mode == 4  # neither LOITER applied
        # nor answered: no ACK reached the unsigned or the wrongly signed client
        for c in (plain, wrong):
            assert c.m.recv_match(type="COMMAND_ACK", blocking=False) is None
        for c in (plain, signed, wrong):
            c.close()


def _signed_command(key, component, timestamp, mode):
    """One signed DO_SET_MODE frame, as bytes (a capture an intruder could replay)."""
    enc = ml.MAVLink(None, srcSystem=245, srcComponent=component)
    enc.signing.secret_key, enc.signing.sign_outgoing = key, True
    enc.signing.timestamp = timestamp
    return enc.command_long_encode(1, 1, ml.MAV_CMD_DO_SET_MODE, 0, 1, mode, 0, 0, 0, 0, 0).pack(
        enc
    )


def test_signing_refuses_a_replay_on_a_new_connection_and_a_stale_timestamp(tmp_path):
    """Signing state belongs to the vehicle, not to a connection: a signed frame captured on
    one connection and replayed on another is refused (its stream's timestamp does not go
    forward), and so is a correctly signed frame of a new stream stamped in 2015 (MAVLink
    allows a new stream one minute). Both ask for LOITER (5): the mode stays GUIDED (4)."""
    from tetherlab.autopilot.link import Signing

    key = bytes(range(32))
    path, port = sitl_config(tmp_path)
    path.write_text(path.read_text() + f'signing_key_hex = "{key.hex()}"\n')
    with start_sitl(path) as sitl:
        sitl.json_line("READY ")
        signed = Companion(f"tcp:127.0.0.1:{port}")
        signed.m.setup_signing(key, sign_outgoing=True)
        first = Companion(f"tcp:127.0.0.1:{port}")
        first.m.setup_signing(key, sign_outgoing=False)  # hears signed replies
        loiter = _signed_command(key, 191, Signing(key).now(), 5)
        first.m.write(loiter)
        ack = first.wait(lambda a: a.command == ml.MAV_CMD_DO_SET_MODE, ["COMMAND_ACK"], 10)
        assert ack.result == ml.MAV_RESULT_ACCEPTED  # the genuine frame, once
        assert signed.command(ml.MAV_CMD_DO_SET_MODE, 1, 4) == ml.MAV_RESULT_ACCEPTED
        first.close()
        again = Companion(f"tcp:127.0.0.1:{port}")
        again.m.write(loiter)  # the capture, on a new connection
        again.m.write(_signed_command(key, 192, 1000, 5))  # 2015, a new stream
        # a HEARTBEAT asked for after both frames were handled, or refused, on their link
        again.m.setup_signing(key, sign_outgoing=True)
        again.command(ml.MAV_CMD_REQUEST_MESSAGE, ml.MAVLINK_MSG_ID_HEARTBEAT)
        hb = again.wait(lambda h: h.get_srcSystem() == 1, ["HEARTBEAT"], 5)
        assert hb.custom_mode == 4
        for c in (signed, again):
            c.close()


def test_a_forged_frame_changes_no_signing_state():
    """The signature is checked before a stream's timestamp is recorded: a frame with the
    largest timestamp and a wrong key cannot lock the real sender's stream out."""
    from tetherlab.autopilot.link import Signing

    key = bytes(range(32))
    wall = 1.765e9  # a fixed clock: the check is against the vehicle's, not the test's, time
    guard = Signing(key, wall_s=lambda: wall, monotonic_s=lambda: 0.0)
    now = guard.now()

    def check(frame):  # as the parser calls it: the header's system and component
        return guard.check(bytearray(frame), frame[5], frame[6])

    forged = _signed_command(bytes(32), 190, 2**48 - 1, 5)
    assert not check(forged) and guard.streams == {}
    genuine = _signed_command(key, 190, now, 4)
    assert check(genuine)
    assert not check(genuine)  # the same frame again: a replay
    assert check(_signed_command(key, 190, now + 1, 4))
    assert not check(_signed_command(key, 191, now - guard.ONE_MINUTE - 100, 4))  # stale
    assert check(_signed_command(key, 192, now - guard.ONE_MINUTE // 2, 4))  # within a minute


def test_stream_rates_are_each_client_s_own_and_checked(tmp_path):
    """SET_MESSAGE_INTERVAL changes the asking client's streams only (a TCP client is a
    serial port of its own, as in ArduPilot): one switching HEARTBEAT off leaves every
    other client's; nan or a negative interval other than -1 is refused."""
    path, port = sitl_config(tmp_path)
    with start_sitl(path) as sitl:
        sitl.json_line("READY ")
        quiet = Companion(f"tcp:127.0.0.1:{port}")
        other = Companion(f"tcp:127.0.0.1:{port}")
        hb = ml.MAVLINK_MSG_ID_HEARTBEAT
        cmd = ml.MAV_CMD_SET_MESSAGE_INTERVAL
        assert quiet.command(cmd, hb, float("nan")) == ml.MAV_RESULT_DENIED
        assert quiet.command(cmd, hb, -5) == ml.MAV_RESULT_DENIED
        assert quiet.command(cmd, hb, -1) == ml.MAV_RESULT_ACCEPTED
        # three of the other's 1 Hz heartbeats (two seconds of sim time at least)...
        seen = [other.wait(lambda h: h.get_srcSystem() == 1, ["HEARTBEAT"], 10) for _ in range(3)]
        assert all(seen)
        # ...while the quiet one's ATTITUDE stream ran on, with no HEARTBEAT in it
        heard = []
        while (m := quiet.m.recv_match(blocking=False)) is not None:
            heard.append(m.get_type())
        assert "ATTITUDE" in heard and "HEARTBEAT" not in heard
        for c in (quiet, other):
            c.close()


MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which(
    "mavproxy.py"
)


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy comes with the [test] extra")
def test_mavproxy_routes_and_logs(tmp_path):
    path, port = sitl_config(tmp_path)
    out_port = free_port()
    log = tmp_path / "mavproxy"
    log.mkdir()
    with start_sitl(path) as sitl:
        sitl.json_line("READY ")
        proxy = Proc(
            [
                sys.executable,
                MAVPROXY,
                f"--master=tcp:127.0.0.1:{port}",
                f"--out=udpout:127.0.0.1:{out_port}",
                "--daemon",
                "--non-interactive",
                "--logfile=run.tlog",
            ],
            cwd=str(log),
        )
        try:
            # readiness: the routed heartbeat reaching the second client
            c = Companion(f"udpin:127.0.0.1:{out_port}", timeout=90)
            assert c.hb.get_srcSystem() == 1
            assert c.command(ml.MAV_CMD_DO_SET_MODE, 1, 5) == ml.MAV_RESULT_ACCEPTED  # LOITER
            assert c.wait(lambda h: h.custom_mode == 5, ["HEARTBEAT"], 20)
            # MAVProxy writes its .tlog from a queue, in its own time (slowly on a busy
            # machine): wait until what the test checks is in the file, then stop it
            want = {"HEARTBEAT", "COMMAND_ACK", "ATTITUDE", "GLOBAL_POSITION_INT"}
            limit = time.monotonic() + 90
            while not want <= (types := _tlog_types(log / "run.tlog")):
                assert time.monotonic() < limit, types
                assert c.wait(lambda h: True, ["HEARTBEAT"], 20)
            c.close()
        finally:
            proxy.end()
    types = _tlog_types(log / "run.tlog")
    assert {"HEARTBEAT", "COMMAND_ACK", "ATTITUDE", "GLOBAL_POSITION_INT"} <= types


def _tlog_types(tlog) -> set[str]:
    """The message types in a .tlog (empty while it does not exist yet)."""
    if not tlog.exists():
        return set()
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    reader = mavutil.mavlink_connection(str(tlog))
    types = set()
    while (msg := reader.recv_match()) is not None:
        types.add(msg.get_type())
    reader.close()
    return types


def test_a_batch_reaches_a_tcp_client_in_one_write_and_udp_a_datagram_a_message():
    """Link.batch (a frame's telemetry): every message, in order, to a TCP client as one
    write; to a UDP client still one datagram a message (as a serial-style client expects)."""
    import queue

    from tetherlab.autopilot.link import Link

    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    udp.settimeout(5.0)
    inbox = queue.Queue()
    link = Link(1, 1, "127.0.0.1", free_port(), [("127.0.0.1", udp.getsockname()[1])], inbox)
    link.start()
    try:
        tcp = socket.create_connection(link.tcp_addr, timeout=5.0)
        assert inbox.get(timeout=5.0)[0] == "peer_open"
        msgs = [ml.MAVLink_attitude_message(k, 0.1 * k, 0, 0, 0, 0, 0) for k in range(12)]
        with link.batch():
            for msg in msgs:
                link.send(msg)
            time.sleep(0.1)  # an absence: nothing reaches the TCP client before the end
            tcp.setblocking(False)
            with pytest.raises(BlockingIOError):
                tcp.recv(4096)
            tcp.setblocking(True)
        parser = ml.MAVLink(None)
        got = []
        while len(got) < len(msgs):
            got += parser.parse_buffer(tcp.recv(65536)) or []
        assert [m.time_boot_ms for m in got] == list(range(12))
        datagrams = [udp.recv(65536) for _ in msgs]
        decoded = [ml.MAVLink(None).parse_buffer(d) for d in datagrams]
        assert [len(d) for d in decoded] == [1] * 12  # one message each
        assert [d[0].time_boot_ms for d in decoded] == list(range(12))
        tcp.close()
    finally:
        link.close()
        udp.close()


def test_received_gives_every_message_that_arrived_in_order_over_tcp_and_udp():
    """mavlink.received (the agents' pump, the ground station's recorder) against the
    messages one by one: a frame's telemetry in one TCP write, a message split over two
    writes (handed out once whole), and what recv_match leaves in the parser of a UDP
    datagram that carries three messages."""
    enc = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    enc.robust_parsing = True
    msgs = [
        ml.MAVLink_attitude_message(k, 0.1 * k, 0.2, 0.3, 0.01, 0.02, 0.03) for k in range(1, 6)
    ]
    wire = [m.pack(enc) for m in msgs]

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{srv.getsockname()[1]}", retries=0)
    peer, _ = srv.accept()
    try:
        assert received(conn) == []
        peer.sendall(b"".join(wire[:4]) + wire[4][:7])
        got = _received_by(conn, 4)
        assert [m.time_boot_ms for m in got] == [1, 2, 3, 4]
        peer.sendall(wire[4][7:])
        assert [m.time_boot_ms for m in _received_by(conn, 1)] == [5]
    finally:
        peer.close()
        conn.close()
        srv.close()

    port = free_port()
    udp = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        out.sendto(b"".join(wire[:3]), ("127.0.0.1", port))
        first = udp.recv_match(blocking=True, timeout=5)
        assert first.time_boot_ms == 1  # one a read: the other two stay in the parser
        assert [m.time_boot_ms for m in received(udp)] == [2, 3]
        out.sendto(wire[3], ("127.0.0.1", port))
        assert [m.time_boot_ms for m in _received_by(udp, 1)] == [4]
    finally:
        out.close()
        udp.close()


def test_received_passes_over_what_the_reader_does_not_want_and_keeps_the_rest():
    """`received(conn, only)` (the agents read 7 of the dozen streams): against pymavlink's
    own parser of the whole stream, filtered afterwards. The stream holds MAVLink 2 frames,
    signed ones (13 more bytes), MAVLink 1 frames and stray bytes, and reaches the reader over
    TCP cut at every few bytes (a frame's part waits for the next read)."""
    v2 = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    signed = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.link_id, signed.signing.sign_outgoing = 1, True
    v1 = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    rng = np.random.default_rng(5)
    wire, want = b"", []
    for k in range(120):
        kind = rng.integers(4)
        msg = (
            ml.MAVLink_heartbeat_message(2, 3, 0, k, 4, 3)
            if kind == 0
            else ml.MAVLink_command_ack_message(k % 500, 0)
            if kind == 1
            else ml.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03)
            if kind == 2
            else ml.MAVLink_statustext_message(6, f"text {k}".encode())
        )
        enc = (v2, signed, v1)[int(rng.integers(3))] if kind != 3 else v2
        wire += msg.pack(enc)
        if rng.random() < 0.1:
            wire += b"\x00\x11\x22"  # stray bytes between frames
        if msg.get_type() != "ATTITUDE":
            want.append((msg.get_type(), k))
    only = frozenset(
        [ml.MAVLINK_MSG_ID_HEARTBEAT, ml.MAVLINK_MSG_ID_COMMAND_ACK, ml.MAVLINK_MSG_ID_STATUSTEXT]
    )

    def key(m):
        t = m.get_type()
        return t, (
            m.custom_mode if t == "HEARTBEAT" else m.command if t == "COMMAND_ACK" else m.text
        )

    whole = ml.MAVLink(None)
    whole.robust_parsing = True
    everything = [m for m in whole.parse_buffer(wire) if m.get_type() != "BAD_DATA"]
    assert len(everything) == 120
    expected = [key(m) for m in everything if m.get_type() != "ATTITUDE"]

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{srv.getsockname()[1]}", retries=0)
    conn.mav.robust_parsing = True
    peer, _ = srv.accept()
    got = []
    try:
        for i in range(0, len(wire), 37):  # a read ends inside a frame most times
            peer.sendall(wire[i : i + 37])
            conn.select(1.0)
            got += received(conn, only)
        got += _received_by(conn, len(expected) - len(got), only=only)
    finally:
        peer.close()
        conn.close()
        srv.close()
    assert [key(m) for m in got if m.get_type() != "BAD_DATA"] == expected
    assert len(expected) == len(want)


def _received_by(conn, n: int, timeout_s: float = 5.0, only=None) -> list:
    """`received` until n messages have come (the sender's bytes are on their way)."""
    got: list = []
    limit = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < limit:
        got += received(conn, only)
        if len(got) < n:
            conn.select(0.05)
    return got
