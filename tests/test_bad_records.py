"""Records that do not fit their schema (issue 31, item 2): a forged world event, status or
agent summary on the bus is dropped and counted by the ground station, never recorded; and
`tetherlab report` reads a run directory whose files hold such a record (or a torn last
line, from a killed run) by skipping it and naming file and line, never with a traceback.
And what the station records of an agent does not depend on when its first put came."""

import csv
import io
import json
import time

import numpy as np
import pytest
from procs import REPO, scenario, stop_station_once_recorded, tetherlab

from tetherlab.bus import messages as m
from tetherlab.bus.keys import agent_summary_key, world_key
from tetherlab.bus.records import AGENT_COLUMNS, truth_columns
from tetherlab.bus.session import declare_publisher, open_session
from tetherlab.gcs.station import GroundStation
from tetherlab.scenario import load_config

SINGLE = REPO / "configs" / "single.toml"
# the forged event: a string where the schema has a time
FORGED = {"kind": "phase", "t_s": "x"}
TOUCHDOWN = {"t_s": 1.0, "step": 1000, "kind": "touchdown", "body": "uav1"}  # 1 kHz physics


def _station(tmp_path) -> GroundStation:
    gs = GroundStation(load_config(SINGLE), tmp_path, tlog=False)
    gs.events_file = io.StringIO()  # what run() opens
    return gs


@pytest.mark.parametrize(
    ("event", "why"),
    [
        (FORGED, "kind = 'phase': not an event the world sends"),
        ({**TOUCHDOWN, "t_s": "x"}, "key 't_s' = 'x'"),
        ({**TOUCHDOWN, "t_s": float("nan")}, "key 't_s' = nan"),
        ({**TOUCHDOWN, "t_s": -1.0}, "key 't_s' = -1.0"),
        ({**TOUCHDOWN, "t_s": 1e300}, "key 't_s' = 1e+300"),
        ({**TOUCHDOWN, "step": 1001}, "t_s = 1.0 is not step 1001"),
        ({**TOUCHDOWN, "step": True}, "key 'step' = True"),
        ({**TOUCHDOWN, "step": -3}, "key 'step' = -3"),
        ({**TOUCHDOWN, "body": "uav2"}, "key 'body' = 'uav2': the scenario has UAVs 1..1"),
        ({**TOUCHDOWN, "body": "x" * 100}, "key 'body'"),
        ({**TOUCHDOWN, "body": "x" * 10_000}, "10059 bytes: more than the 4096"),
        ({**TOUCHDOWN, "extra": 1}, "unknown key 'extra'"),
        ({**TOUCHDOWN, "kind": "tether_taut", "impulse_n_s": "big"}, "key 'impulse_n_s'"),
        ({**TOUCHDOWN, "kind": "fault", "fault": "meteor", "what": "start"}, "key 'fault'"),
        ({k: v for k, v in TOUCHDOWN.items() if k != "step"}, "missing key 'step'"),
    ],
)
def test_the_station_drops_and_counts_an_event_that_does_not_fit(tmp_path, event, why):
    gs = _station(tmp_path)
    gs._handle("events", json.dumps(event).encode())
    assert gs.events == [] and gs.events_file.getvalue() == ""
    assert gs.dropped == {"events": 1}
    from tetherlab.bus import schemas

    with pytest.raises(schemas.RecordError, match=why.replace("(", r"\(").replace("+", r"\+")):
        schemas.world_event(json.dumps(event).encode(), n_uavs=1, physics_rate_hz=1000)


def test_the_station_records_every_event_the_world_sends(tmp_path):
    gs = _station(tmp_path)
    sent = [
        {"t_s": 0.5, "step": 500, "kind": "tether_slack", "body": "uav1"},
        {**TOUCHDOWN, "kind": "tether_taut", "impulse_n_s": 0.25, "peak_tension_n": 12.5},
        {**TOUCHDOWN, "body": "payload"},
        {**TOUCHDOWN, "kind": "liftoff"},
        {**TOUCHDOWN, "kind": "fault", "fault": "tether_break", "what": "start"},
        {**TOUCHDOWN, "kind": "autopilot_restart", "what": "ArduPilot SITL restarted"},
    ]
    for ev in sent:
        gs._handle("events", json.dumps(ev).encode())
    assert gs.dropped == {} and gs.events == sent
    assert [json.loads(x) for x in gs.events_file.getvalue().splitlines()] == sent


def test_the_station_drops_a_status_or_summary_that_does_not_fit(tmp_path):
    gs = _station(tmp_path)
    good = {"sim_time_s": 2.0, "real_time_factor": 9.5, "sent_unix_ns": time.time_ns()}
    for bad in (
        {**good, "sim_time_s": "x"},
        {**good, "real_time_factor": -1.0},
        {**good, "sent_unix_ns": 1.5},
        {"real_time_factor": 1.0, "sent_unix_ns": 1},
    ):
        gs._handle("status", json.dumps(bad).encode())
    assert gs.last_status == {} and gs.dropped == {"status": 4}
    gs._handle("status", json.dumps({**good, "steps": 2000}).encode())
    assert gs.last_status["sim_time_s"] == 2.0 and gs.receive_lag.summary()["samples"] == 1
    for bad in ({"uav": 1, "ticks": "x"}, {"uav": 1, "dropped_samples": {"tick": -1}}, {"uav": 2}):
        gs._handle("agent_summary", json.dumps(bad).encode())
    assert gs.agent_summaries == {} and gs.dropped["agent summary"] == 3
    gs._handle("agent_summary", json.dumps({"uav": 1, "ticks": 5}).encode())
    assert gs.agent_summaries == {"agent1": {"uav": 1, "ticks": 5}}


def test_an_agent_s_own_summary_fits_its_schema():
    from tetherlab.agents.process import Agent
    from tetherlab.bus import schemas

    agent = Agent(load_config(SINGLE), 1)
    summary = json.loads(json.dumps(agent.summary()))  # as the bus carries it
    assert schemas.agent_summary(json.dumps(summary).encode(), n_uavs=1) == summary


def test_a_forged_event_through_zenoh_is_dropped_by_the_ground_station(tmp_path):
    """The issue's reproduction: the forged event on tetherlab/<run>/world/0/events, sent by
    another Zenoh session to a real ground station process; it used to be recorded (and
    `tetherlab report` then failed on it for good)."""
    path, endpoint = scenario(tmp_path, base="single.toml")
    run = load_config(path).scenario.bus.run
    out = tmp_path / "gcs"
    with open_session(endpoint, listen=True) as session:  # this test is the hub
        events = declare_publisher(session, world_key(run, "events"))
        status = declare_publisher(session, world_key(run, "status"))
        summary = declare_publisher(session, agent_summary_key(run, 1))
        with tetherlab("gcs", path, "--out", out, "--no-tlog") as gcs:
            gcs.json_line("READY ")
            limit = time.monotonic() + 30
            while not (events.matching_status.matching and summary.matching_status.matching):
                assert time.monotonic() < limit
                time.sleep(0.05)
            events.put(json.dumps(FORGED))
            status.put(json.dumps({"sim_time_s": "x", "real_time_factor": 1.0}))
            summary.put(json.dumps({"uav": 1, "ticks": "x"}))
            events.put(json.dumps(TOUCHDOWN))  # after them: they have been handled by then
            end = stop_station_once_recorded(gcs, out / "events.jsonl", "touchdown")
    assert end["dropped_samples"] == {"events": 1, "status": 1, "agent summary": 1}
    stderr = "".join(gcs.stderr)
    assert "kind = 'phase': not an event the world sends" in stderr
    recorded = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    assert TOUCHDOWN in recorded and not any(e.get("t_s") == "x" for e in recorded)
    kept = json.loads((out / "summaries.json").read_text())
    assert "agent1" not in kept


# ---- the report ---------------------------------------------------------------------------


def _run_dir(d):
    """A recorded run of single.toml (one UAV, no payload): 20 s of tracking from 0, the
    UAV a centimetre off its target; every file as the processes write it."""
    d.mkdir()
    cfg = load_config(SINGLE)
    (d / "config.json").write_text(json.dumps(cfg.resolved()))
    (d / "mission.json").write_text(
        json.dumps({"track_at_s": 0.0, "track_s": 20.0, "land_timeout_s": 60.0})
    )
    cols = truth_columns(1)
    rows = []
    for k in range(201):
        row = dict.fromkeys(cols, 0.0) | {"t_s": k / 10, "step": k * 100, "uav1_qw": 1.0}
        rows.append(",".join(f"{row[c]:.10g}" for c in cols))
    (d / "truth.csv").write_text(",".join(cols) + "\n" + "\n".join(rows) + "\n")
    agent = [",".join(AGENT_COLUMNS)]
    for k in range(201):
        vec = ["0"] * 18
        vec[5] = "0.01"  # pos_des_m z: 1 cm above the UAV
        agent.append(",".join([f"{k / 10:.10g}", str(k * 100), "track", *vec]))
    (d / "agent1.csv").write_text("\r\n".join(agent) + "\r\n")
    station = [
        {
            "t_s": 0.0,
            "kind": "gcs",
            "body": "gcs",
            "what": "mission",
            "track_at_s": 0.0,
            "track_s": 20.0,
            "land_timeout_s": 60.0,
            "start_s": 0.5,
        },
        {"t_s": 0.0, "step": 0, "kind": "phase", "body": "uav1", "phase": "track"},
        {
            "t_s": 3.0,
            "kind": "vehicle",
            "body": "uav1",
            "vehicle_time_s": 3.0,
            "what": "mode",
            "mode": "GUIDED",
        },
        {
            "t_s": 3.0,
            "kind": "vehicle",
            "body": "uav1",
            "what": "text",
            "severity": 6,
            "text": "EKF3 IMU0 is using GPS",
        },
        {"t_s": 20.0, "kind": "gcs", "body": "gcs", "what": "run over", "reason": None},
    ]
    (d / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in station))
    (d / "world_events.jsonl").write_text(json.dumps({**TOUCHDOWN, "t_s": 1.0}) + "\n")
    return d


def _report(run_cli, d):
    res = run_cli("report", d)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    return res, json.loads((d / "report.json").read_text()), (d / "report.md").read_text()


def test_a_clean_run_directory_has_no_skipped_records(run_cli, tmp_path):
    res, report, md = _report(run_cli, _run_dir(tmp_path / "run"))
    assert report["skipped_records"] == {"counts": {}, "unfit": {}, "records": []}
    assert "skipped" not in res.stderr and "Skipped records" not in md
    assert report["uavs"][0]["mean_error_m"] == pytest.approx(0.01)


def _insert(path, line_no, text):
    lines = path.read_text().splitlines(keepends=True)
    lines.insert(line_no - 1, text)
    path.write_text("".join(lines))


def test_report_skips_and_names_records_that_do_not_fit(run_cli, tmp_path):
    """The issue's poisoned events.jsonl (report.py's sort then compared 'x' with a float,
    on every try), and the same kind of record in every file the report reads."""
    d = _run_dir(tmp_path / "run")
    _insert(d / "events.jsonl", 3, json.dumps(FORGED) + "\n")
    _insert(d / "events.jsonl", 4, '{"t_s": 1.0, "kind": "vehicle", "body": [1]}\n')
    taut = {**TOUCHDOWN, "kind": "tether_taut", "impulse_n_s": "big"}
    _insert(d / "world_events.jsonl", 2, json.dumps(taut) + "\n")
    _insert(d / "world_events.jsonl", 3, "[" * 5000 + "\n")
    _insert(d / "agent1.csv", 10, "0.8,800,track," + ",".join(["x"] * 18) + "\r\n")
    _insert(d / "agent1.csv", 12, "0.9,900,hover," + ",".join(["0"] * 18) + "\r\n")
    _insert(d / "truth.csv", 5, "0.35,350\n")  # a row cut short, mid-file
    row = (d / "truth.csv").read_text().splitlines()[7].split(",")
    _insert(d / "truth.csv", 9, ",".join([*row[:-1], "inf"]) + "\n")  # parses, not finite
    res, report, md = _report(run_cli, d)
    skipped = {(r["file"], r["line"]) for r in report["skipped_records"]["records"]}
    assert skipped == {
        ("events.jsonl", 3),
        ("events.jsonl", 4),
        ("world_events.jsonl", 2),
        ("world_events.jsonl", 3),
        ("agent1.csv", 10),
        ("agent1.csv", 12),
        ("truth.csv", 5),
        ("truth.csv", 9),
    }
    counts = {"events.jsonl": 2, "world_events.jsonl": 2, "agent1.csv": 2, "truth.csv": 2}
    assert report["skipped_records"]["counts"] == counts
    assert report["skipped_records"]["unfit"] == counts  # none of them torn
    # data the report could not use: not a completed run
    assert report["status"] == "degraded"
    assert "recorded lines that do not fit their schema, left out {" in report["reason"]
    why = {(r["file"], r["line"]): r["why"] for r in report["skipped_records"]["records"]}
    assert "kind = 'phase'" not in why["events.jsonl", 3]  # the station's own kind...
    assert "key 't_s' = 'x'" in why["events.jsonl", 3]  # ...with a string for its time
    assert "key 'phase' = 'hover'" in why["agent1.csv", 12]
    assert "2 fields, the header has" in why["truth.csv", 5]
    assert "= 'inf': not finite" in why["truth.csv", 9]
    for name, line in skipped:
        assert f"{d / name}:{line}: skipped" in res.stderr
        assert f"{name} line {line}" in md
    assert "## Skipped records" in md
    # the rest of the run is read as before
    assert report["uavs"][0]["mean_error_m"] == pytest.approx(0.01)
    assert [e["kind"] for e in report["events"]][:1] == ["phase"]


def test_a_torn_last_line_is_skipped_and_said_so(run_cli, tmp_path):
    """A killed process leaves its last line unfinished: the reader skips a last line with
    no line end, whatever it holds (cut in a number, it would still parse), and says so."""
    d = _run_dir(tmp_path / "run")
    with open(d / "truth.csv", "a") as f:
        f.write("20.1,20100,0,0,1")  # cut short
    with open(d / "agent1.csv", "a") as f:
        f.write("20.1,20100,track," + ",".join(["0"] * 17) + ",0.")  # every field, cut short
    with open(d / "events.jsonl", "a") as f:
        f.write('{"t_s": 20.0, "kind": "gcs", "bo')
    res, report, md = _report(run_cli, d)
    records = report["skipped_records"]["records"]
    assert {(r["file"], r["line"]) for r in records} == {
        ("truth.csv", 203),
        ("agent1.csv", 203),
        ("events.jsonl", 6),
    }
    assert all("torn last line" in r["why"] for r in records)
    assert report["skipped_records"]["unfit"] == {}  # a kill's trace, not bad data
    assert report["sim_time_s"] == 20.0  # not the torn 20.1


def _state(phase: str, step: int) -> bytes:
    nan = np.full(3, np.nan)
    pos = nan if phase == "start" else np.array([0.3, 0.0, 0.1])
    return m.AgentStatus(1, m.PHASE[phase], step, step, 0, pos, *[nan] * 5).encode()


def test_an_agent_s_record_is_the_same_whether_or_not_its_ready_state_was_heard(tmp_path):
    """The state an agent puts as its session opens (step 0, "start") reaches the station
    in some runs and not in others: its record (agent1.csv, its phase events) must not
    depend on it. Its next state, the wait for the mission at step 0, is repeated until
    heard, and the record starts there."""
    later = [_state("mission", 0), _state("mission", 0), _state("takeoff", 100)]
    records = []
    for k, states in enumerate(([_state("start", 0), *later], later)):
        gs = _station(tmp_path)
        gs.agent_csv = {1: csv.writer(rows := io.StringIO())}
        for s in states:
            gs._handle("agent", s)
        records.append((rows.getvalue(), gs.events_file.getvalue()))
        assert [r.split(",")[:3] for r in rows.getvalue().splitlines()] == [
            ["0.0", "0", "mission"],
            ["0.1", "100", "takeoff"],
        ], k
    assert records[0] == records[1]
    assert '"phase": "start"' not in records[0][1] and '"phase": "mission"' in records[0][1]
