"""The world as an OS process on real Zenoh: streams, rates, lockstep, determinism, bad input."""

import csv
import json
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from procs import REPO, scenario, tetherlab

from tetherlab.bus import messages as m
from tetherlab.bus.keys import actuator_key, world_key
from tetherlab.bus.session import open_session
from tetherlab.scenario import load_config
from tetherlab.world.physics import initial_state, params_from_config

SCRIPT_23 = "\n[world.scripted]\nuavs = [2, 3]\n"
RTK = '\n[sensors]\nposition = ["rtk"]\n'  # simulation.toml flies motion capture


class Responder:
    """Plays UAV 1's autopilot: answers every Clock with a fixed rotor command (the initial
    static hover), optionally preceded by bad messages."""

    def __init__(self, session, run, cfg_path, garbage=(), answer=True, rotor=None):
        # garbage: functions of the frame, each giving bytes to put before the answer (or None)
        cfg = load_config(cfg_path)
        p = params_from_config(cfg)
        self.hover = initial_state(cfg, p).rotor_speed[0].copy() if rotor is None else rotor
        self.pub = session.declare_publisher(actuator_key(run, 1))
        self.garbage = list(garbage)
        self.answer = answer
        self.frames = 0
        self.sub = session.declare_subscriber(world_key(run, "clock"), self.on_clock)

    def on_clock(self, sample):
        clock = m.Clock.decode(sample.payload.to_bytes())
        for g in self.garbage:
            data = g(clock.frame)
            if data is not None:
                self.pub.put(data)
        if self.answer or clock.frame == 0:
            self.pub.put(m.ActuatorCommand(1, clock.frame, m.ACT_ROTOR, self.hover).encode())
        self.frames = max(self.frames, clock.frame)


class Recorder:
    """Collects decoded messages of some streams (in this, another OS process)."""

    def __init__(self, session, run, streams):
        self.lock = threading.Lock()
        self.got = {s: [] for s in streams}
        self.subs = []
        for stream, uav, cls in streams:
            self.subs.append(
                session.declare_subscriber(
                    world_key(run, stream, uav), lambda s, k=(stream, uav, cls): self._on(k, s)
                )
            )

    def _on(self, k, sample):
        msg = k[2].decode(sample.payload.to_bytes())
        with self.lock:
            self.got[k].append(msg)


def run_world(
    tmp_path,
    extra="",
    duration=3.0,
    seed=None,
    garbage=(),
    name="scenario.toml",
    streams=(),
    record=None,
    answer=True,
    rotor=None,
):
    path, endpoint = scenario(tmp_path, extra + SCRIPT_23, name=name)
    cfg = load_config(path)
    run = cfg.scenario.bus.run
    args = ["world", path, "--duration", duration]
    if seed is not None:
        args += ["--seed", seed]
    if record:
        args += ["--record", record]
    with open_session(endpoint, listen=False) as session:
        rec = Recorder(session, run, streams)
        resp = Responder(session, run, path, garbage, answer, rotor)
        with tetherlab(*args) as proc:
            ready = proc.json_line("READY ")
            summary = proc.json_line("SUMMARY ")
            assert proc.p.wait(timeout=30) == 0
    return ready, summary, rec, resp


def test_streams_arrive_at_their_rates_in_another_process(tmp_path):
    streams = [
        ("imu", 1, m.Imu),
        ("rtk", 2, m.GnssFix),
        ("uwb", 0, m.PayloadPosition),
        ("truth", 0, m.Truth),
        ("clock", 0, m.Clock),
    ]
    ready, summary, rec, _ = run_world(tmp_path, extra=RTK, duration=4.0, streams=streams)
    assert ready["bus_uavs"] == [1]
    assert summary["stop_reason"] == "duration reached" and summary["sim_time_s"] == 4.0
    rate = ready["physics_rate_hz"]
    cfg = load_config(tmp_path / "scenario.toml")
    expect = {
        "imu": cfg.imu.rate_hz,
        "rtk": cfg.position_sensors[0].rate_hz,
        "uwb": cfg.payload_sensors[0].rate_hz,
        "truth": cfg.scenario.world.truth_rate_hz,
        "clock": cfg.scenario.world.control_rate_hz,
    }
    for (stream, _, _), msgs in rec.got.items():
        steps = np.array([x.step for x in msgs])
        if stream == "clock":  # frame 0 is re-announced until the partner answers
            steps = steps[np.flatnonzero(steps > 0)[0] - 1 :]
        assert len(steps) > 10, stream
        assert np.all(np.diff(steps) > 0), f"{stream}: out of order or repeated"
        measured = (len(steps) - 1) / ((steps[-1] - steps[0]) / rate)
        assert measured == pytest.approx(expect[stream], rel=0.1), stream
    # the lockstep partner answered every frame: no timeouts
    assert summary["lockstep_timeouts"] == {"1": 0}
    # the world held the formation: hovering payload near its start
    last = rec.got[("truth", 0, m.Truth)][-1]
    assert np.linalg.norm(last.payload_pos_m - [3.0, 4.8, 0.0]) < 0.3


def test_lockstep_is_deterministic_and_seeded(tmp_path):
    streams = [("rtk", 1, m.GnssFix)]
    runs = {}

    def one(label, seed):
        d = tmp_path / label
        d.mkdir()
        _, summary, rec, _ = run_world(
            d, extra=RTK, duration=2.0, seed=seed, streams=streams, record=d / "rec"
        )
        assert summary["seed"] == seed
        return (
            (d / "rec" / "truth.csv").read_text(),
            [x.pos_enu_m.tolist() for x in rec.got[("rtk", 1, m.GnssFix)]],
        )

    # at once, each world on its own endpoint: lockstep makes each a function of its seed
    # whatever the load (and three start-ups overlap)
    with ThreadPoolExecutor(3) as pool:
        futures = {
            label: pool.submit(one, label, seed) for label, seed in (("a", 5), ("b", 5), ("c", 6))
        }
        runs = {label: f.result() for label, f in futures.items()}
    assert runs["a"][0] == runs["b"][0]  # identical truth, byte for byte
    assert runs["a"][1] == runs["b"][1]  # identical sensor noise
    assert runs["a"][1] != runs["c"][1]  # another seed: other noise
    rows = list(csv.reader(runs["a"][0].splitlines()))
    assert rows[0][:3] == ["t_s", "step", "uav1_x_m"] and len(rows) == 2 * 100 + 2


def test_bad_actuator_messages_are_dropped_counted_and_survived(tmp_path):
    good = m.ActuatorCommand(1, 0, m.ACT_ROTOR, np.full(4, 0.5)).encode()
    garbage = [
        lambda f: b"\x00\x01\x02",  # truncated
        lambda f: bytes([9]) + good[1:],  # wrong schema version
        lambda f: m.ActuatorCommand(
            1, f, m.ACT_ROTOR, np.array([0.5, np.nan, 0.5, 0.5])
        ).encode(),  # non-finite
        lambda f: m.ActuatorCommand(2, f, m.ACT_ROTOR, np.full(4, 0.5)).encode(),  # wrong UAV
        lambda f: m.ActuatorCommand(1, f, m.ACT_ROTOR, np.full(4, 7.0)).encode(),  # range
    ]
    _, summary, _, resp = run_world(tmp_path, duration=1.0, garbage=garbage)
    frames = summary["frames"]
    d = summary["dropped_commands"]
    # every frame's garbage was dropped (the startup barrier may have seen a few more)
    assert d["malformed"] >= 3 * frames and d["wrong_uav"] >= frames
    assert d["out_of_range"] >= frames
    assert summary["stop_reason"] == "duration reached"
    assert summary["lockstep_timeouts"] == {"1": 0}  # the good command still counted


def test_a_rotor_at_its_full_command_is_counted_for_its_uav_alone(tmp_path):
    # UAV 1 one rotor at full from the first frame (the others at the hover's speed), UAVs
    # 2 and 3 scripted at hover: every frame of UAV 1's flight counts, none of theirs
    hover = initial_state(*_cfg_params()).rotor_speed[0]
    rotor = np.array([1.0, *hover[1:]])
    _, summary, _, _ = run_world(tmp_path, duration=0.5, rotor=rotor)
    sat = summary["rotor_saturated_s"]
    assert sat["1"] == pytest.approx(summary["frames"] / 200.0)  # 200 Hz control frames
    assert sat["2"] == sat["3"] == 0.0


def _cfg_params():
    cfg = load_config(REPO / "configs" / "simulation.toml")
    return cfg, params_from_config(cfg)


def test_a_non_finite_state_stops_the_world_a_huge_finite_one_does_not():
    from tetherlab.world.process import World

    world = World(_cfg_params()[0])
    y = world.physics.state.y
    y[:] = 1e308  # finite, but its sum overflows: not a reason to stop
    with np.errstate(over="ignore"):
        world._check_finite(7)
        y[3] = np.nan
        with pytest.raises(FloatingPointError, match="non-finite at step 8"):
            world._check_finite(8)


def test_lockstep_timeout_is_counted_and_last_command_held(tmp_path):
    extra = "\n[world]\nlockstep_timeout_s = 0.01\n"
    # UAV 1's partner answers frame 0 only, then falls silent.
    _, summary, _, _ = run_world(tmp_path, extra=extra, duration=0.2, answer=False)
    assert summary["lockstep_timeouts"]["1"] == summary["frames"] - 1
    assert summary["stop_reason"] == "duration reached"


def test_realtime_is_paced(tmp_path):
    path, _ = scenario(tmp_path, "\n[world.scripted]\nuavs = [1, 2, 3]\n")
    with tetherlab("world", path, "--realtime", "--duration", 1.0) as proc:
        proc.wait_for("READY ")
        s = proc.json_line("SUMMARY ")
    assert s["mode"] == "realtime" and s["real_time_factor"] < 1.05


def test_a_realtime_world_that_falls_behind_says_when_and_by_how_much(tmp_path):
    """A 100 kHz control loop (10 µs frames, less than the clock's announcement alone
    takes): every frame starts late. The summary counts every late frame; the events name the first
    LATE_FRAME_EVENTS of them with their lateness, each more than a control period, and the
    ground station's schema takes them."""
    from tetherlab.bus import schemas
    from tetherlab.world.process import LATE_FRAME_EVENTS

    extra = (
        "\n[world]\nphysics_rate_hz = 100000\ncontrol_rate_hz = 100000\n"
        "\n[world.scripted]\nuavs = [1, 2, 3]\n"
    )
    path, _ = scenario(tmp_path, extra)
    rec = tmp_path / "rec"
    with tetherlab("world", path, "--realtime", "--duration", 0.05, "--record", rec) as proc:
        proc.wait_for("READY ")
        s = proc.json_line("SUMMARY ")
    assert s["deadline_misses"] > LATE_FRAME_EVENTS
    lines = (rec / "world_events.jsonl").read_text().splitlines()
    late = [
        schemas.world_event(line.encode(), n_uavs=3, physics_rate_hz=100_000)
        for line in lines
        if '"late_frame"' in line
    ]
    assert len(late) == LATE_FRAME_EVENTS
    assert all(e["body"] == "world" and e["late_ms"] > 1000 / 100_000 for e in late)
    steps = [e["step"] for e in late]
    assert steps == sorted(set(steps))  # each a frame of its own, in order


def test_world_stops_cleanly_on_sigint_and_keeps_its_recording(tmp_path):
    path, _ = scenario(tmp_path, "\n[world.scripted]\nuavs = [1, 2, 3]\n")
    rec = tmp_path / "rec"
    with tetherlab("world", path, "--realtime", "--duration", 600, "--record", rec) as proc:
        proc.wait_for("READY ")
        code = proc.end()
        summary = json.loads("".join(proc.stdout).split("SUMMARY ", 1)[1])
    assert code == 0 and summary["stop_reason"] == "signal SIGINT"
    saved = json.loads((rec / "world_summary.json").read_text())
    assert saved["stop_reason"] == "signal SIGINT" and (rec / "truth.csv").exists()


def test_through_a_zenoh_router(tmp_path):
    import sys

    from procs import Proc, free_port

    router = f"tcp/127.0.0.1:{free_port()}"
    path, _ = scenario(tmp_path, SCRIPT_23, bus_extra=f'router = "{router}"\n')
    cfg = load_config(path)
    run = cfg.scenario.bus.run
    rproc = Proc([sys.executable, "-m", "tetherlab.bus.router", router])
    try:
        rproc.wait_for("READY")
        with open_session("unused", listen=False, router=router) as session:
            rec = Recorder(session, run, [("uwb", 0, m.PayloadPosition)])
            Responder(session, run, path)
            with tetherlab("world", path, "--duration", 1.0) as proc:
                proc.wait_for("READY ")
                summary = proc.json_line("SUMMARY ")
        assert summary["stop_reason"] == "duration reached"
        assert len(rec.got[("uwb", 0, m.PayloadPosition)]) >= 40  # 50 Hz for 1 s, latency
    finally:
        rproc.end()


def test_a_forged_command_for_a_future_frame_is_dropped(tmp_path):
    """Issue 12: one ActuatorCommand with the largest frame number (motors off) stood in for
    UAV 1 for the rest of the run, which ended `completed`. No autopilot can answer a frame
    not yet announced: the world drops it, counts it, and flies on the real commands."""
    forged = m.ActuatorCommand(1, 2**40, m.ACT_ROTOR, np.zeros(4)).encode()
    sent = []

    def once(frame):  # at frame 5, once
        if frame == 5 and not sent:
            sent.append(frame)
            return forged
        return None

    rec = tmp_path / "rec"
    _, summary, _, _ = run_world(tmp_path, duration=1.0, garbage=[once], record=rec)
    assert sent and summary["dropped_commands"].get("future_frame") == 1
    assert summary["lockstep_timeouts"] == {"1": 0}
    with open(rec / "truth.csv") as f:
        rows = list(csv.DictReader(f))
    z = [float(r["uav1_z_m"]) for r in rows]
    assert abs(z[-1] - z[0]) < 0.01  # held in hover by its real autopilot, not motors off


def test_processes_that_wait_on_a_world_stop_with_it(tmp_path):
    """Issue 16: a world that ended left its autopilots, agents and ground station waiting
    for good. Its last word (world/0/ended: why it stopped) stops each, saying so."""
    from procs import free_port

    port = free_port()
    path, _ = scenario(tmp_path, f"\n[autopilot]\ntcp_base_port = {port}\n", base="single.toml")
    with tetherlab("world", path, "--realtime", "--duration", 600) as world:
        world.wait_for("READY ")
        with (
            tetherlab("autopilot", path, "--id", 1) as ap,
            tetherlab("gcs", path, "--out", tmp_path / "gcs") as gcs,
        ):
            ap.wait_for("READY ")
            gcs.wait_for("READY ")
            with tetherlab("agent", path, "--id", 1) as agent:
                agent.wait_for("READY ")
                assert world.end() == 0  # SIGINT: it stops, and says why
                assert agent.p.wait(timeout=60) == 1
                assert "the world ended (signal SIGINT)" in "".join(agent.stderr)
            assert ap.p.wait(timeout=60) == 0
            assert ap.json_line("SUMMARY ")["stop_reason"] == "the world ended (signal SIGINT)"
            assert gcs.p.wait(timeout=60) == 0
            # the world's word, or the agent's failure it caused, whichever came first
            assert gcs.json_line("SUMMARY ")["stop_reason"] in (
                "the world ended (signal SIGINT)",
                "agent(s) [1] failed",
            )
