"""The world's ArduPilot JSON bridge, driven as ArduCopter SITL drives it: a real world
process, two SITL instances' UDP endpoints, and the servo packets a real ArduCopter SITL
sent (tests/data/ardupilot_json_capture.jsonl, recorded by `tetherlab run --autopilot
ardupilot:...`). Replies are checked with SIM_JSON.cpp's own parsing rules, re-implemented
here: SITL reads the text between the last two line ends, finds each key with strstr and its
numbers with sscanf."""

import json
import re
import select
import socket
import struct
from pathlib import Path

import numpy as np
import pytest
from procs import free_instance_base, scenario, tetherlab

from tetherlab.backends.ardupilot import json_frames as aj

CAPTURE = Path(__file__).parent / "data" / "ardupilot_json_capture.jsonl"
FRAME_HZ = 1200
# SIM_JSON.h keytable: (section, key, kind, required)
KEYTABLE = [
    ("", "timestamp", "double", True),
    ("imu", "gyro", "vec3", True),
    ("imu", "accel_body", "vec3", True),
    ("", "position", "vec3", True),
    ("", "attitude", "vec3", False),
    ("", "quaternion", "quat", False),
    ("", "velocity", "vec3", True),
]
_NUM = r"\s*([-+0-9.eEinfa]+)\s*"


def sitl_parse(received: bytes) -> dict | None:
    """What SIM_JSON::recv_fdm makes of the bytes received so far (None: nothing parsed)."""
    buf = received.replace(b"\n", b"\0")
    p2 = buf.rfind(b"\0")
    if p2 <= 0:
        return None
    p1 = buf.rfind(b"\0", 0, p2)
    if p1 < 0:
        return None
    text = buf[p1 + 1 : p2].decode()
    out = {}
    for section, key, kind, required in KEYTABLE:
        p = text.find(section)  # strstr(json, "") is json itself
        q = -1 if p < 0 else text.find(key, p + len(section) + 1)
        if q < 0:
            if required:
                return None
            continue
        rest = text[q + len(key) + 2 :]
        if kind == "double":
            out[key] = float(re.match(r"[-+0-9.eE]+", rest).group())
        else:
            n = 4 if kind == "quat" else 3
            m = re.match(r"\[" + ",".join([_NUM] * n) + r"\]", rest)
            assert m, f"sscanf would fail on {key}: {rest[:40]!r}"
            out[key] = [float(x) for x in m.groups()]
    if "quaternion" not in out and "attitude" not in out:
        return None
    return out


def recorded_packets() -> dict[int, list[bytes]]:
    rows = [json.loads(line) for line in CAPTURE.read_text().splitlines()[1:]]
    return {
        u: [bytes.fromhex(r["hex"]) for r in rows if r["uav"] == u and r["dir"] == "in"]
        for u in (1, 2)
    }


def test_the_recording_is_a_real_sitl_stream():
    """As recorded: SITL counted every frame once (it counts a frame only when it parsed the
    reply), at the 1200 Hz it starts with, 16 channels, motors at idle PWM before arming."""
    for packets in recorded_packets().values():
        heads = [aj.parse_servo_packet(p) for p in packets]
        assert [h.frame_count for h in heads] == list(range(len(packets)))
        assert {h.frame_rate_hz for h in heads} == {FRAME_HZ}
        assert all(len(h.pwm) == 16 and h.pwm[:4] == (1000,) * 4 for h in heads)
    rows = [json.loads(line) for line in CAPTURE.read_text().splitlines()[1:]]
    first_reply = next(bytes.fromhex(r["hex"]) for r in rows if r["dir"] == "out")
    assert sitl_parse(first_reply) is not None


class Sitl:
    """One SITL instance's socket: sends from an ephemeral port, as SITL does."""

    def __init__(self, uav: int, instance_base: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.addr = ("127.0.0.1", aj.port_for(uav, instance_base))
        self.received = b""

    def send(self, packet: bytes) -> None:
        self.sock.sendto(packet, self.addr)

    def reply(self, timeout: float = 30.0) -> dict:
        self.sock.settimeout(timeout)
        data, _ = self.sock.recvfrom(4096)
        self.received += data
        assert data.startswith(b"\n") and data.endswith(b"\n") and data.count(b"\n") == 2
        assert b" " not in data
        parsed = sitl_parse(self.received)
        assert parsed is not None, data
        parsed["raw"] = data
        return parsed

    def quiet(self, wait_s: float) -> bool:
        return not select.select([self.sock], [], [], wait_s)[0]


@pytest.fixture
def bridged_world(tmp_path):
    base = free_instance_base(2)
    cfg, _ = scenario(
        tmp_path,
        f"""
[ardupilot]
instance_base = {base}
[initial]
kind = "ground"
[world]
physics_rate_hz = 1200
control_rate_hz = 1200
lockstep_timeout_s = 30.0
[world.scripted]
uavs = [3]
""",
    )
    with tetherlab(
        "world",
        cfg,
        "--lockstep",
        "--driver",
        "ardupilot:1,2",
        "--duration",
        60,
        "--record",
        tmp_path,
    ) as world:
        info = world.json_line("READY ")
        yield world, info, tmp_path, base


def test_two_instances_step_in_lockstep_with_resends_and_a_restart(bridged_world):
    world, info, out, base = bridged_world
    ports = {u: 9002 + 10 * (base + u - 1) for u in (1, 2)}
    assert info["ardupilot_uavs"] == {str(u): f"udp:127.0.0.1:{p}" for u, p in ports.items()}
    assert info["drivers"] == {"ardupilot": [1, 2], "scripted": [3]}
    rec = recorded_packets()
    a, b = Sitl(1, base), Sitl(2, base)
    stamps = {1: [], 2: []}
    for k in range(60):
        a.send(rec[1][k])
        if k in (0, 10):
            # lockstep: no frame for instance 1 before instance 2 has asked for it too
            assert a.quiet(0.3)
        b.send(rec[2][k])
        ra, rb = a.reply(), b.reply()
        stamps[1].append(ra["timestamp"])
        stamps[2].append(rb["timestamp"])
        if k == 30:
            # a resend (SITL lost the reply): the same reply again, no step
            a.send(rec[1][k])
            again = a.reply()
            assert again["raw"] == ra["raw"]
    frames = np.array(stamps[1]) * FRAME_HZ
    np.testing.assert_allclose(frames, np.arange(1, 61), atol=1e-6)  # one frame per packet
    assert stamps[1] == stamps[2]  # the one world clock
    # On the ground at rest: specific force ≈ -g along body z (FRD), level, and the NED
    # position of UAV 1 from the shared home (the ground below the world origin)
    np.testing.assert_allclose(ra["accel_body"], [0.0, 0.0, -9.80665], atol=0.05)
    assert abs(ra["quaternion"][0] ** 2 + ra["quaternion"][3] ** 2 - 1.0) < 1e-9
    assert -0.2 < ra["position"][2] < 0.0  # landing gear height above the ground, NED
    # A restart: instance 1 starts counting again from 0 while the world goes on
    a.send(rec[1][0])
    b.send(rec[2][60])
    after = a.reply()
    assert after["timestamp"] == pytest.approx(61 / FRAME_HZ)
    assert b.reply()["timestamp"] == after["timestamp"]
    world.end()
    summary = json.loads((out / "world_summary.json").read_text())
    assert summary["json_resends"] == {"1": 1}
    assert summary["json_restarts"] == {"1": 1}
    assert summary["lockstep_timeouts"] == {"1": 0, "2": 0}
    events = [json.loads(x) for x in (out / "world_events.jsonl").read_text().splitlines()]
    assert any(e["kind"] == "autopilot_restart" and e["body"] == "uav1" for e in events)


def test_a_bad_packet_is_dropped_and_counted(bridged_world):
    world, _, out, base = bridged_world
    a, b = Sitl(1, base), Sitl(2, base)
    a.send(struct.pack("<HHI", 1234, 400, 0) + bytes(32))  # not a servo packet
    rec = recorded_packets()
    a.send(rec[1][0])
    b.send(rec[2][0])
    assert a.reply()["timestamp"] == pytest.approx(1 / FRAME_HZ)
    assert world.end() == 0, "".join(world.stderr)
    summary = json.loads((out / "world_summary.json").read_text())
    assert summary["dropped_commands"] == {"json_malformed": 1}
