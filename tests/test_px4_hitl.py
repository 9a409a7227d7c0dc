"""PX4 in HITL over a serial link, without a board: the link budget's arithmetic, the round
trip's measure, the refusals, and a real `tetherlab world --realtime` whose PX4 HITL driver
opens a pseudo-terminal (pyserial, raw tty) on which the recorded PX4 exchange is replayed
at the board's pace: the pre-roll, the sensors at 250 Hz of wall time, the board's other
MAVLink routed to the agent's UDP port and back, and a board that stops, named."""

from __future__ import annotations

import json
import os
import select
import socket
import time
import tty

import numpy as np
import pytest
from procs import scenario, tetherlab

os.environ.setdefault("MAVLINK20", "1")
from tetherlab.backends.px4.link import RoundTrips  # noqa: E402
from tetherlab.backends.px4_hitl.budget import (  # noqa: E402
    FROM_BOARD,
    TO_BOARD,
    frame_bytes,
    hitl_budget,
)
from tetherlab.mavlink import mavlink2 as ml  # noqa: E402
from tetherlab.scenario import load_config  # noqa: E402

RECORDED = os.path.join(os.path.dirname(__file__), "data", "px4_sitl_exchange.jsonl")


def _recorded_board() -> tuple[list, list]:
    """PX4's side of the recorded exchange: what it says first, and its actuator answers."""
    parser = ml.MAVLink(None)
    parser.robust_parsing = True
    msgs = []
    with open(RECORDED) as f:
        next(f)
        for line in f:
            d = json.loads(line)
            if d["dir"] == "in":
                msgs += [
                    x
                    for x in parser.parse_buffer(bytes.fromhex(d["hex"])) or []
                    if x.get_type() != "BAD_DATA"
                ]
    hello = [x for x in msgs if x.get_type() in ("HEARTBEAT", "COMMAND_LONG")]
    answers = [x for x in msgs if x.get_type() == "HIL_ACTUATOR_CONTROLS"]
    return hello, answers


def _packed_length(msg_class) -> int:
    """A frame's length as pymavlink packs a message whose every byte is non-zero (MAVLink 2
    trims only trailing zeros): the independent measure of frame_bytes."""
    lengths = dict(zip(msg_class.ordered_fieldnames, msg_class.array_lengths, strict=True))
    values = []
    for name, kind in zip(msg_class.fieldnames, msg_class.fieldtypes, strict=True):
        n = lengths[name]
        # every byte of an integer non-zero (a uint16 of 1 ends in a zero byte)
        size = next((int(b) // 8 for b in ("8", "16", "32", "64") if kind.endswith(b + "_t")), 1)
        one = 1.5 if kind in ("float", "double") else int.from_bytes(b"\x01" * size, "little")
        values.append(b"x" * n if kind == "char" else [one] * n if n else one)
    return len(msg_class(*values).pack(ml.MAVLink(None, srcSystem=1, srcComponent=1)))


def test_a_frame_s_length_is_what_pymavlink_packs_untrimmed():
    for cls in (
        ml.MAVLink_hil_sensor_message,
        ml.MAVLink_hil_gps_message,
        ml.MAVLink_hil_actuator_controls_message,
        ml.MAVLink_set_position_target_local_ned_message,
    ):
        assert frame_bytes(cls) == _packed_length(cls), cls.__name__


def test_the_link_budget_at_921600_baud():
    """921600 baud, 8N1: 92160 B/s each way. HIL_SENSOR is a 65-byte payload (77-byte
    frame): 250 Hz take 19250 B/s; the board's 200 Hz of HIL_ACTUATOR_CONTROLS (81 + 12
    bytes) 18600 B/s. At 1000 Hz the sensors alone need 77000 B/s, 84 % of the link: over
    the 80 % allowed, refused naming the sensor rate first."""
    kw = dict(
        baud=921600,
        usable_share=0.8,
        gnss_rate_hz=10,
        actuator_rate_hz=200,
        agent_rate_hz=10,
        board_stream_bytes_s=20000,
    )
    b = hitl_budget(sensor_rate_hz=250, **kw)
    assert b.capacity_bytes_s == 92160
    to = 250 * 77 + 10 * 51 + 10 * 65 + 1 * 21  # the agent's HEARTBEAT at 1 Hz
    assert b.need_bytes_s(TO_BOARD) == to
    assert b.need_bytes_s(FROM_BOARD) == 200 * 93 + 20000
    assert b.refusal() is None and b.over() == []
    assert any("HIL_SENSOR 250 Hz x 77 B = 19.2 kB/s" in line for line in b.lines())
    big = hitl_budget(sensor_rate_hz=1000, **kw)
    assert big.over() == [TO_BOARD]
    why = big.refusal()
    assert why.startswith("to the board the streams need 78.2 kB/s, 85% of 92.2 kB/s")
    assert why.index("px4_hitl.sensor_rate_hz") < why.index("agent.rate_hz")
    assert "raise the baud rate" in why


def test_round_trips_match_a_sensor_s_time_or_else_the_oldest_unanswered():
    rt = RoundTrips()
    rt.on_sensor(4000, 10.000)
    rt.on_sensor(8000, 10.004)
    rt.on_answer(4000, 10.003)  # SITL: the answer carries the sensor's time: 3 ms
    rt.on_answer(8000, 10.0045)  # 0.5 ms
    assert rt.n == 2
    rt.on_answer(8000, 10.006)  # a second answer to the same: nothing left to match
    assert rt.n == 2
    rt.on_sensor(12000, 10.008)
    rt.on_sensor(16000, 10.012)
    rt.on_answer(123456789, 10.013)  # a board's own clock: from the oldest unanswered, 5 ms
    s = rt.summary()
    assert s["of"] == 3 and s["max"] == pytest.approx(5.0)
    assert s["p50"] == pytest.approx(3.0, rel=0.005)  # the middle of 0.5, 3 and 5


def test_the_round_trips_percentiles_are_numpy_s_within_their_bins():
    rng = np.random.default_rng(7)
    ms = rng.lognormal(mean=0.0, sigma=1.0, size=20000)  # 1 ms typical, a long tail
    rt = RoundTrips()
    for x in ms:
        rt.add(float(x))
    s = rt.summary()
    p50, p99 = np.percentile(ms, [50, 99])
    assert s["p50"] == pytest.approx(p50, rel=0.005) and s["p99"] == pytest.approx(p99, rel=0.005)
    assert s["max"] == pytest.approx(ms.max(), abs=1e-3) and s["of"] == ms.size
    one = RoundTrips()  # every sample the same: no percentile above the largest
    for _ in range(100):
        one.add(3.0)  # its bin's middle is 3.0034
    s = one.summary()
    assert s["p50"] <= s["max"] and s["p99"] <= s["max"] == 3.0
    assert s["p50"] == pytest.approx(3.0, rel=0.005)


def test_lockstep_and_a_budget_that_does_not_fit_are_refused(run_cli, tmp_path):
    path, _ = scenario(tmp_path, base="single.toml")
    lock = run_cli("run", path, "--autopilot", "px4-hitl:/dev/null", "--out", tmp_path / "a")
    assert lock.returncode != 0
    assert "cannot be stepped in lockstep; run with --realtime" in lock.stderr
    fast = run_cli(
        "run",
        path,
        "--realtime",
        "--autopilot",
        "px4-hitl:/dev/null@921600",
        "--set",
        "px4_hitl.sensor_rate_hz=1000",
        "--out",
        tmp_path / "b",
    )
    assert fast.returncode != 0
    assert "UAV 1's link (/dev/null@921600): to the board the streams need" in fast.stderr
    assert "lower px4_hitl.sensor_rate_hz (HIL_SENSOR 77.0 kB/s)" in fast.stderr
    two = run_cli("run", path, "--realtime", "--autopilot", "px4-hitl:/dev/null,/dev/null")
    assert "2 device(s) for the scenario's 1 UAV(s)" in two.stderr
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()  # nothing started


def test_a_world_driver_in_lockstep_is_refused(tmp_path):
    from tetherlab.world.process import World

    path, _ = scenario(tmp_path, '\n[px4_hitl]\ndevices = ["/dev/null"]\n', base="single.toml")
    with pytest.raises(ValueError, match="cannot be stepped in lockstep"):
        World(load_config(path), mode="lockstep", drivers={"px4_hitl": [1]})


def _free_udp_port() -> int:
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        try:  # below it the agent's route is bound by the world: this one must be free too
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", port))
            return port
        except OSError:
            continue


class _ReplayedBoard:
    """A PX4 board's end of the serial link (the pty's master): the recorded HEARTBEAT and
    COMMAND_LONG first, then one recorded HIL_ACTUATOR_CONTROLS per HIL_SENSOR, stamped with
    its time (as the recorded PX4 did)."""

    def __init__(self, fd: int):
        self.fd = fd
        self.hello, self.answers = _recorded_board()
        self.enc = ml.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = ml.MAVLink(None)
        self.parser.robust_parsing = True
        self.k = 0
        self.raw = b""  # every byte the world wrote, in order
        self.pending: list = []  # HIL_SENSOR read past what `sensors` was asked for

    def read(self, timeout: float) -> list:
        r, _, _ = select.select([self.fd], [], [], timeout)
        if not r:
            return []
        data = os.read(self.fd, 65536)
        self.raw += data
        return [x for x in self.parser.parse_buffer(data) or [] if x.get_type() != "BAD_DATA"]

    def sensors(self, n: int, timeout: float = 10.0) -> list:
        """The world's next n HIL_SENSOR (read past them: kept for the next call)."""
        out = self.pending
        limit = time.monotonic() + timeout
        while len(out) < n:
            assert time.monotonic() < limit, f"{len(out)} of {n} HIL_SENSOR"
            out += [x for x in self.read(0.1) if x.get_type() == "HIL_SENSOR"]
        self.pending = out[n:]
        return out[:n]

    def write(self, data: bytes) -> None:
        os.write(self.fd, data)

    def say_hello(self) -> bytes:
        data = b"".join(x.pack(self.enc) for x in self.hello)
        self.write(data)
        return data

    def answer(self, time_usec: int) -> None:
        a = self.answers[self.k % len(self.answers)]
        self.k += 1
        msg = ml.MAVLink_hil_actuator_controls_message(time_usec, a.controls, a.mode, a.flags)
        self.write(msg.pack(self.enc))


def test_the_hitl_driver_over_a_pty_against_the_recorded_board(tmp_path):
    master, slave = os.openpty()
    tty.setraw(master)
    dev = os.ttyname(slave)
    agent_port = _free_udp_port()
    extra = (
        '\n[sensors]\nposition = ["optitrack", "rtk"]\nimu_rate_hz = 250\n'
        "\n[world]\nphysics_rate_hz = 1000\ncontrol_rate_hz = 250\n"
        f'\n[px4_hitl]\ndevices = ["{dev}@921600"]\nagent_port_base = {agent_port}\n'
        "gcs_port = 0\nboard_timeout_s = 0.5\n"
    )
    path, _ = scenario(tmp_path, extra, base="single.toml")
    rec = tmp_path / "rec"
    rec.mkdir()
    agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    agent.bind(("127.0.0.1", agent_port))
    agent.settimeout(5.0)
    try:
        with tetherlab(
            "world", path, "--realtime", "--driver", "px4_hitl:all", "--duration", "60",
            "--record", rec,
        ) as world:  # fmt: skip
            ready = world.json_line("READY ")
            assert ready["px4_hitl_boards"]["1"]["device"] == dev
            assert ready["px4_hitl_boards"]["1"]["agent"] == f"udp:127.0.0.1:{agent_port}"
            board = _ReplayedBoard(master)
            # the pre-roll: sensors 4 ms apart before the board's first answer, paced by
            # the wall clock
            t0 = time.monotonic()
            pre = board.sensors(25)
            assert time.monotonic() - t0 > 0.05
            assert [x.time_usec for x in pre] == list(range(4000, 4000 * 26, 4000))
            # the board's own MAVLink (not the simulator's) reaches the agent's port, frame
            # for frame; the HIL_STATE_QUATERNION request is the simulator's: not routed
            hello = board.say_hello()
            hb = next(x for x in board.hello if x.get_type() == "HEARTBEAT")
            got, addr = agent.recvfrom(65536)
            assert got == bytes(hb.pack(ml.MAVLink(None, srcSystem=1, srcComponent=1)))
            assert got in hello
            # ... and what the agent sends back reaches the board unchanged
            cmd = ml.MAVLink_command_long_message(1, 1, ml.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                  1, 0, 0, 0, 0, 0, 0)  # fmt: skip
            data = cmd.pack(ml.MAVLink(None, srcSystem=255, srcComponent=190))
            agent.sendto(data, addr)
            limit = time.monotonic() + 5.0
            while data not in board.raw:
                assert time.monotonic() < limit, "the agent's COMMAND_LONG never reached the board"
                board.read(0.1)
            # the board answers each sensor as it comes: the world steps in realtime, one
            # HIL_SENSOR a frame at 250 Hz of wall time
            board.answer(pre[-1].time_usec)
            times, walls = [], []
            while len(times) < 500:
                for x in board.read(0.5):
                    if x.get_type() == "HIL_SENSOR":
                        board.answer(x.time_usec)
                        times.append(x.time_usec)
                        walls.append(time.monotonic())
            steady = times[-400:]
            assert all(b - a == 4000 for a, b in zip(steady, steady[1:], strict=False))
            rate = (len(steady) - 1) / (walls[-1] - walls[-400])
            assert rate == pytest.approx(250, rel=0.15)
            # the board stops answering (its link stays open): the world stops, naming it
            t_stop = time.monotonic()
            while world.p.poll() is None:
                assert time.monotonic() - t_stop < 15, "the world went on without the board"
                board.read(0.05)
            assert world.p.returncode != 0
            err = "".join(world.stderr)
            assert f"UAV 1's board on {dev} stopped answering" in err
            assert "px4_hitl.board_timeout_s = 0.5" in err
            # its figures until then, for the run's record, though it stopped on an error
            said = world.json_line("SUMMARY ", timeout=10)
            assert said["stop_reason"].startswith("error: BoardStopped: UAV 1's board")
            assert said["px4_hitl"]["1"]["late_frames"] > 0
    finally:
        agent.close()
        os.close(master)
        os.close(slave)
    summary = json.loads((rec / "world_summary.json").read_text())
    link = summary["px4_hitl"]["1"]
    assert link["device"] == dev and link["routed_from_board"] >= 1 and link["routed_to_board"] == 1
    # every frame after the board went quiet flew on old outputs: late
    assert link["late_frames"] >= 0.5 * 250 * 0.8
    rt = summary["px4_round_trip_ms"]["1"]
    assert rt["of"] >= 400 and 0 < rt["p50"] <= rt["p99"] < 1000
    assert (rec / "truth.csv").stat().st_size > 0


def test_the_agents_reach_their_boards_through_the_world_or_on_a_port_of_their_own(tmp_path):
    from tetherlab.backends.px4_hitl import Px4Hitl
    from tetherlab.scenario import ConfigError

    path, _ = scenario(tmp_path, "\n[px4_hitl]\nagent_port_base = 15540\n")
    cfg = load_config(path)
    assert Px4Hitl.mavlink_url(cfg, 2) == "udpin:127.0.0.1:15541"  # routed by the world
    own = ["/dev/ttyUSB0,921600", "/dev/ttyUSB1,921600", "/dev/ttyUSB2,921600"]
    cfg = load_config(path, {"px4_hitl.agent_mavlink": own, "px4_hitl.devices": ["/dev/null"] * 3})
    assert Px4Hitl.mavlink_url(cfg, 3) == "/dev/ttyUSB2,921600"  # TELEM2's companion
    Px4Hitl(["/dev/null"] * 3).check(cfg)
    # without the agents' setpoints the board's link carries less
    from tetherlab.backends.px4_hitl import link_budgets

    routed = link_budgets(load_config(path, {"px4_hitl.devices": ["/dev/null"] * 3}))[1]
    assert link_budgets(cfg)[1].need_bytes_s("to the board") < routed.need_bytes_s("to the board")
    two = load_config(path, {"px4_hitl.agent_mavlink": own[:2], "px4_hitl.devices": ["x"] * 3})
    with pytest.raises(ConfigError, match=r"agent_mavlink: 2 URL\(s\) for the scenario's 3"):
        Px4Hitl(["x"] * 3).check(two)


def test_a_board_whose_link_closed_is_named_before_boards_that_went_quiet_since():
    """The relay test's race: writing to a board whose link is closing can hold the world's
    thread up to the write timeout, and another board, without sensors meanwhile, goes
    quiet. The run named the quiet one; the cause is the closed link, whichever UAV it is."""
    from types import SimpleNamespace as NS

    from tetherlab.backends.px4_hitl.driver import BoardStopped, Px4Hitl

    stale = time.monotonic() - 5.0
    board = NS(
        uavs=[1, 2],
        devices={1: ("/dev/ttyACM0", 921600), 2: ("/dev/ttyACM1", 921600)},
        offset_us={1: 0, 2: 0},
        hitl=NS(board_timeout_s=1.0),
        link=NS(
            peers={
                1: NS(closed=False, actuator_wall=stale),
                2: NS(closed=True, actuator_wall=stale),
            },
            links={2: NS(error="writing to it failed: [Errno 5] Input/output error")},
        ),
    )
    with pytest.raises(BoardStopped, match=r"UAV 2's board on /dev/ttyACM1 stopped: its link"):
        Px4Hitl._check_boards(board)
    board.link.peers[2].closed = False  # no link closed: the quiet board, by its timeout
    with pytest.raises(BoardStopped, match=r"UAV 1's board on /dev/ttyACM0 stopped answering"):
        Px4Hitl._check_boards(board)
