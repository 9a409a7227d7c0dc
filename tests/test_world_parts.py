"""The world's parts apart from its frame loop, without a process: the fault injector
(world/fault_injector.py), the record it writes with --record (world/record.py) and its truth
row (world/truth.py)."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from tetherlab.bus.records import truth_columns
from tetherlab.world.fault_injector import FaultInjector
from tetherlab.world.record import WorldRecord

RATE_HZ = 1000


def _fault(kind, uav, at_s, duration_s=None, sensor=None):
    return SimpleNamespace(
        kind=kind, uav=uav, at_s=at_s, duration_s=duration_s, loss=0.0, delay_s=0.0, sensor=sensor
    )


def test_world_faults_start_and_end_at_their_frames_timed_from_tracking():
    rtk = SimpleNamespace(stream="rtk", faulted=set())
    uwb = SimpleNamespace(stream="uwb", faulted=set())
    broken, events = [], []
    faults = [
        _fault("link_down", 1, 0.0, 1.0),  # the agent's, not the world's: left alone
        _fault("sensor_outage", 2, 1.0, 0.5, sensor="rtk"),
        _fault("tether_break", 3, 2.0),
    ]
    inj = FaultInjector(
        faults,
        broken.append,
        [rtk, uwb],
        lambda step, body, **d: events.append((step, body, d["fault"], d["what"])),
    )
    assert [f.kind for f in inj.faults] == ["sensor_outage", "tether_break"]
    inj.apply(20_000, RATE_HZ)  # not armed: the mission has not come
    assert not inj.armed and events == []
    inj.arm(10.0)  # tracking starts at 10 s
    inj.arm(99.0)  # a second mission does not move them
    for step in range(10_000, 13_000, 20):  # 50 Hz frames
        inj.apply(step, RATE_HZ)
        if step == 11_200:
            assert rtk.faulted == {2} and uwb.faulted == set()
    assert rtk.faulted == set() and broken == [2]  # UAV 3's tether, 0-based
    assert events == [
        (11_000, "uav2", "sensor_outage", "start"),
        (11_500, "uav2", "sensor_outage", "end"),
        (12_000, "uav3", "tether_break", "start"),  # no end: a tether stays broken
    ]


@pytest.mark.process  # truth.csv's writer is a process of its own
def test_the_record_holds_truth_rows_events_and_the_summary(tmp_path):
    n = 2
    rec = WorldRecord(tmp_path / "rec", n, RATE_HZ)
    width = len(truth_columns(n)) - 2  # t_s and step come first
    rec.truth_row(5, np.arange(width, dtype=float) + 0.123456789012)
    rec.event(json.dumps({"t_s": 0.005, "step": 5, "kind": "liftoff", "body": "uav1"}))
    rec.flush({"sim_time_s": 0.005})
    assert json.loads((tmp_path / "rec/world_summary.json").read_text()) == {"sim_time_s": 0.005}
    rec.close({"sim_time_s": 0.006, "stop_reason": "signal SIGINT"})
    header, row = (tmp_path / "rec/truth.csv").read_text().splitlines()
    assert header.split(",") == truth_columns(n)
    values = [float(v) for v in row.split(",")]
    assert values[:3] == [0.005, 5.0, 0.123456789]  # ten significant digits
    assert len(values) == len(truth_columns(n))
    (event,) = (tmp_path / "rec/world_events.jsonl").read_text().splitlines()
    assert json.loads(event)["kind"] == "liftoff"
    end = json.loads((tmp_path / "rec/world_summary.json").read_text())
    assert end["stop_reason"] == "signal SIGINT"


def test_the_compiled_truth_row_is_the_message_s_values():
    # world/truth.py's row against messages.Truth.values() on the same numbers, bit for
    # bit, with the thrust the message is given (each rotor's maximum times its speed
    # squared, summed): the bus and truth.csv carry the same numbers either way
    from tetherlab.bus import messages as m
    from tetherlab.world import truth

    rng = np.random.default_rng(5)
    for n in (1, 3, 16):
        pos, vel, omega = (rng.normal(0, 3, (n, 3)) for _ in range(3))
        quat = rng.normal(0, 1, (n, 4))
        speed, tmax = rng.random((n, 4)), rng.uniform(5, 40, n)
        tension = rng.uniform(0, 30, n)
        pp, pv, wind = (rng.normal(0, 2, 3) for _ in range(3))
        out = np.empty(truth.row_length(n))
        truth.values_into(pos, vel, quat, omega, speed, tmax, tension, pp, pv, wind, out)
        thrust = (tmax[:, None] * speed**2).sum(axis=1)
        msg = m.Truth(7, pos, vel, quat, omega, tension, thrust, pp, pv, wind)
        assert np.array_equal(out, msg.values())
        assert m.Truth.encode_values(7, n, out) == msg.encode()


@pytest.mark.process
def test_truth_rows_written_by_their_own_process_are_the_world_s_text(tmp_path):
    """truth.csv's rows leave the world as binary and are written as text by
    world/truth_file.py: the text must be what "%.10g" of the same numbers gives in the
    world (the format before the writer was a process), for values of every magnitude,
    sign and the non-finite ones, and every row sent must be there once the record closes."""
    from tetherlab.world.truth_file import row_format

    n = 3
    width = len(truth_columns(n)) - 2
    rng = np.random.default_rng(4)
    rows = [rng.normal(0.0, 1.0, width) * 10.0 ** rng.integers(-12, 12, width) for _ in range(400)]
    rows[7][:3] = [np.inf, -np.inf, np.nan]
    rows[8][:2] = [0.0, -0.0]
    rec = WorldRecord(tmp_path / "rec", n, RATE_HZ)
    for k, values in enumerate(rows):
        rec.truth_row(5 * k, values)
    rec.close({"sim_time_s": 2.0})
    fmt = row_format(width)
    want = [fmt % (5 * k / RATE_HZ, 5 * k, *values.tolist()) for k, values in enumerate(rows)]
    lines = (tmp_path / "rec/truth.csv").read_text().splitlines(keepends=True)
    assert lines[0].rstrip("\n").split(",") == truth_columns(n)
    assert lines[1:] == want


@pytest.mark.process
def test_truth_rows_sent_before_the_world_dies_are_written(tmp_path):
    """A world killed mid-run (its end of the pipe closed without a word): what it sent is
    on disk once the writer sees the end, and a row it cut short is named, not written."""
    import os
    import struct
    import subprocess
    import sys

    path = tmp_path / "truth.csv"
    path.write_text("header\n")
    writer = subprocess.Popen(
        [sys.executable, "-P", "-m", "tetherlab.world.truth_file", str(path), "1000", "2"],
        stdin=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    fd = writer.stdin.fileno()
    for step in range(3):
        os.write(fd, struct.pack("=q2d", step, 0.5 * step, -step))
    os.write(fd, struct.pack("=q2d", 3, 1.0, 2.0)[:12])  # the kill falls mid-row
    os.close(fd)
    writer.stdin = None  # closed above, as a dying process's descriptors are
    _, err = writer.communicate(timeout=30)
    assert writer.returncode == 0
    assert path.read_text().splitlines() == ["header", "0,0,0,0", "0.001,1,0.5,-1", "0.002,2,1,-2"]
    assert "the last row was cut short (12 bytes)" in err.decode()
