"""Bus messages: binary round trips, and every kind of bad input rejected at the boundary."""

import struct

import numpy as np
import pytest

from tetherlab.bus import messages as m
from tetherlab.bus.keys import actuator_key, key, world_key

SAMPLES = [
    m.Clock(7, 14, 1000),
    m.Imu(
        2, 99, np.array([0.1, -0.2, 9.8]), np.array([0.01, 0.0, -0.03]), np.array([0.2, 0.0, -0.4])
    ),
    m.Pose(1, 5, np.array([1.0, 2.0, 3.0]), np.array([1.0, 0.0, 0.0, 0.0])),
    m.GnssFix(
        3,
        100,
        m.FIX_RTK_FIXED,
        23,
        np.array([1.0, 2.0, 3.0]),
        np.array([0.0, 0.1, 0.0]),
        0.01,
        0.02,
    ),
    m.PayloadPosition(20, np.array([0.5, 0.5, -0.5])),
    m.ActuatorCommand(1, 3, m.ACT_WRENCH, np.array([12.0, 0.01, -0.02, 0.0])),
]


def equal(a, b):
    for f in m.field_names(type(a)):
        x, y = getattr(a, f), getattr(b, f)
        if not np.array_equal(np.asarray(x), np.asarray(y)):
            return False
    return True


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda x: type(x).__name__)
def test_round_trip(msg):
    data = msg.encode()
    assert data[0] == m.SCHEMA_VERSION and data[1] == msg.TYPE_ID
    assert equal(type(msg).decode(data), msg)
    # compact: header + packed fields, no names
    assert len(data) == 2 + type(msg)._struct.size


@pytest.mark.parametrize("kind", [m.Imu, m.Pose, m.GnssFix, m.PayloadPosition], ids=str)
def test_a_sensor_sample_s_rows_encode_as_their_messages_do(kind):
    """A sensor's sample for every UAV at once (its fields as columns, row j for UAV j + 1:
    world/sensors.py Samples) encodes each row to the bytes of the row's message, and a
    decoder reads back that message: the bus cannot tell the two apart."""
    rng = np.random.default_rng(3)
    n = 1 if kind is m.PayloadPosition else 4
    columns = {}
    for name, code, k in kind.LAYOUT:
        if name in ("uav", "step"):
            continue
        if code == "d":
            columns[name] = rng.normal(size=(n, k)) if k > 1 else rng.uniform(0.0, 5.0, n)
        else:
            columns[name] = rng.integers(3, 7, n)
    if kind is m.Pose:
        columns["quat"] /= np.linalg.norm(columns["quat"], axis=1)[:, None]
    rows = [0] if n == 1 else [0, 2, 3]  # a dropped row (UAV 2) is not encoded
    step = 2**40 + 7
    for j, data in zip(rows, kind.encode_rows(step, columns, rows), strict=True):
        head = [j + 1, step] if kind.PER_UAV else [step]
        fields = [
            columns[name][j] if vec else columns[name][j].item() for name, vec in kind.COLUMNS
        ]
        msg = kind(*head, *fields)
        assert data == msg.encode()
        assert equal(kind.decode(data), msg)
    assert kind.encode_rows(step, columns, []) == []


def test_truth_round_trip():
    rng = np.random.default_rng(0)
    n = 4
    t = m.Truth(
        123,
        rng.normal(size=(n, 3)),
        rng.normal(size=(n, 3)),
        rng.normal(size=(n, 4)),
        rng.normal(size=(n, 3)),
        rng.random(n),
        rng.random(n),
        rng.normal(size=3),
        rng.normal(size=3),
        rng.normal(size=3),
    )
    assert equal(m.Truth.decode(t.encode()), t)


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda d: d[:-1], "bytes"),
        (lambda d: d[:1], "header"),
        (lambda d: bytes([9]) + d[1:], "schema version 9"),
        (lambda d: d[:1] + bytes([2]) + d[2:], "message type 2"),
        (lambda d: d + b"\x00", "bytes"),
    ],
)
def test_bad_actuator_bytes(mutate, needle):
    good = m.ActuatorCommand(1, 3, m.ACT_ROTOR, np.full(4, 0.5)).encode()
    with pytest.raises(m.DecodeError, match=needle):
        m.ActuatorCommand.decode(mutate(good))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_rejected(bad):
    data = m.ActuatorCommand(1, 3, m.ACT_ROTOR, np.array([0.5, bad, 0.5, 0.5])).encode()
    with pytest.raises(m.DecodeError, match="non-finite"):
        m.ActuatorCommand.decode(data)


def test_unknown_actuator_kind_rejected():
    body = struct.pack("<BQB4d", 1, 3, 7, 0.1, 0.1, 0.1, 0.1)
    with pytest.raises(m.DecodeError, match="kind 7"):
        m.ActuatorCommand.decode(bytes([m.SCHEMA_VERSION, m.ActuatorCommand.TYPE_ID]) + body)


def test_random_garbage_never_raises_anything_else():
    rng = np.random.default_rng(1)
    for _ in range(2000):
        data = rng.integers(0, 256, rng.integers(0, 60)).astype(np.uint8).tobytes()
        for cls in (m.ActuatorCommand, m.Truth, m.Clock):
            try:
                cls.decode(data)
            except m.DecodeError:
                pass


def test_a_gate_takes_exactly_the_states_the_decoder_takes():
    """A lockstep gate reads only (uav, release_step, mav_sent) of each agent state
    (AgentStatus.gate_of, no message made). It must refuse what `decode` refuses, with the
    same reason, and read the same fields from what it takes: a state with a NaN field, an
    unknown phase or the wrong length must not open a gate the decoder would keep shut."""
    rng = np.random.default_rng(5)
    unknown = np.full(3, np.nan)  # before the first fix: NaN is allowed, not ±inf
    good = m.AgentStatus(2, 3, 1000, 1100, 42, np.array([1.0, 2.0, 3.0]), unknown, *[
        rng.normal(size=3) for _ in range(4)
    ]).encode()  # fmt: skip
    doubles = range(2 + struct.calcsize("<BBQQQ"), len(good), 8)  # after the five integers
    cases = [good, good[:-1], good + b"\x00", bytes([9]) + good[1:]]
    cases.append(good[:2] + bytes([len(m.PHASES)]) + good[3:])  # phase out of range
    for at in doubles:
        for bad in (np.nan, np.inf, -np.inf, 1e300):
            cases.append(good[:at] + struct.pack("<d", bad) + good[at + 8 :])
    for _ in range(300):  # bytes flipped anywhere
        b = bytearray(good)
        b[rng.integers(len(b))] ^= 1 << rng.integers(8)
        cases.append(bytes(b))
    taken = refused = 0
    for data in cases:
        try:
            msg = m.AgentStatus.decode(data)
        except m.DecodeError as err:
            with pytest.raises(m.DecodeError) as gate_err:
                m.AgentStatus.gate_of(data)
            assert str(gate_err.value) == str(err)
            refused += 1
        else:
            assert m.AgentStatus.gate_of(data) == (msg.uav, msg.release_step, msg.mav_sent)
            taken += 1
    assert taken > 50 and refused > 50  # both sides exercised


def test_keys():
    assert world_key("r1", "imu", 2) == "tetherlab/r1/world/2/imu"
    assert actuator_key("r1", 3) == "tetherlab/r1/autopilot/3/actuators"
    with pytest.raises(ValueError):
        key("r1", "world", 0, "nonsense")
