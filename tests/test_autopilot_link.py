"""The agent's MAVLink client of its autopilot (agents/autopilot_link.py), without a process:
what it learns from the messages of its own autopilot alone, and a command's outcome typed
(mavlink/ack.py), "no ACK" apart from every MAV_RESULT."""

from pymavlink.dialects.v20 import ardupilotmega as ml

from tetherlab.agents.autopilot_link import AutopilotLink
from tetherlab.mavlink.ack import CommandAck


class Conn:
    """The connection pymavlink's packer writes to; what the autopilot sends is handed in."""

    def __init__(self):
        self.written: list[bytes] = []
        self.mav = ml.MAVLink(self, srcSystem=2, srcComponent=191)

    def write(self, buf):
        self.written.append(bytes(buf))


def from_autopilot(system: int, component: int = 1):
    return ml.MAVLink(None, srcSystem=system, srcComponent=component)


def parsed(mav, msg):
    """`msg` as the agent's parser gives it: packed by `mav`, then parsed back."""
    return ml.MAVLink(None).parse_buffer(msg.pack(mav))[0]


def test_a_command_ack_names_command_and_outcome():
    arm = ml.MAV_CMD_COMPONENT_ARM_DISARM
    denied = CommandAck(arm, ml.MAV_RESULT_DENIED)
    assert not denied.accepted and denied.answered
    assert str(denied) == "MAV_CMD_COMPONENT_ARM_DISARM: MAV_RESULT_DENIED"
    silent = CommandAck(arm, None)
    assert not silent.accepted and not silent.answered
    assert str(silent) == "MAV_CMD_COMPONENT_ARM_DISARM: no ACK"
    assert CommandAck(arm, ml.MAV_RESULT_ACCEPTED).accepted


def test_the_link_hears_its_own_autopilot_only_and_final_acks_only():
    conn = Conn()
    link = AutopilotLink(
        conn, 2, local_position=False, geo_origin=(0.0, 0.0, 0.0), on_position=None
    )
    own, other = from_autopilot(2), from_autopilot(3)
    armed = ml.MAV_MODE_FLAG_SAFETY_ARMED
    hb = ml.MAVLink_heartbeat_message(ml.MAV_TYPE_QUADROTOR, 3, armed, 4, 4, 3)
    link.handle(parsed(other, hb))
    assert link.hb is None and not link.armed  # another vehicle's HEARTBEAT
    link.handle(parsed(own, hb))
    assert link.armed and link.hb_count == 1
    link.handle(parsed(from_autopilot(2, component=191), hb))  # not the autopilot's
    assert link.hb_count == 1
    arm = ml.MAV_CMD_COMPONENT_ARM_DISARM
    link.send_command(arm, 1)
    assert link.result(arm) == CommandAck(arm, None)
    ack = ml.MAVLink_command_ack_message
    link.handle(parsed(own, ack(arm, ml.MAV_RESULT_IN_PROGRESS)))
    assert not link.result(arm).answered  # in progress is no answer yet
    link.handle(parsed(own, ack(arm, ml.MAV_RESULT_TEMPORARILY_REJECTED)))
    assert link.result(arm) == CommandAck(arm, ml.MAV_RESULT_TEMPORARILY_REJECTED)
    link.send_command(arm, 1)  # asked again: the earlier answer is not this one's
    assert not link.result(arm).answered
    sent = ml.MAVLink(None).parse_buffer(b"".join(conn.written))
    assert [m.get_type() for m in sent] == ["COMMAND_LONG", "COMMAND_LONG"]
    assert link.sent == 2 and sent[0].target_system == 2 and sent[0].param1 == 1


def test_held_messages_go_out_in_one_write_when_released():
    conn = Conn()
    link = AutopilotLink(
        conn, 2, local_position=False, geo_origin=(0.0, 0.0, 0.0), on_position=None
    )
    with link.holding():
        link.send_heartbeat()
        link.send_target(100, 0b110111111000, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0))
        assert conn.written == [] and link.sent == 2
    assert len(conn.written) == 1
    hb, target = ml.MAVLink(None).parse_buffer(conn.written[0])
    assert hb.get_type() == "HEARTBEAT"
    # ENU (1, 2, 3) in the local NED frame (origin unknown: the world's): (2, 1, -3)
    assert (target.x, target.y, target.z) == (2.0, 1.0, -3.0)


def test_px4_s_integer_parameters_travel_as_their_bytes():
    """MAVLink's PARAM_ENCODE_BYTEWISE (PX4): an INT32 of 4 is the float whose bytes are
    04 00 00 00; ArduPilot's C cast sends 4.0. Read back and set under the type PX4 gave."""
    import struct

    conn = Conn()
    link = AutopilotLink(
        conn, 1, local_position=False, geo_origin=(0.0, 0.0, 0.0), on_position=None
    )
    link.param_bytewise = True
    wire = struct.unpack("<f", struct.pack("<i", 4))[0]
    pv = ml.MAVLink_param_value_message(b"COM_RC_IN_MODE", wire, ml.MAV_PARAM_TYPE_INT32, 900, 5)
    link.handle(parsed(from_autopilot(1), pv))
    assert link.param_values["COM_RC_IN_MODE"] == 4.0
    neg = struct.unpack("<f", struct.pack("<i", -1))[0]
    link.handle(parsed(from_autopilot(1), ml.MAVLink_param_value_message(
        b"NAV_DLL_ACT", neg, ml.MAV_PARAM_TYPE_INT32, 900, 6)))  # fmt: skip
    assert link.param_values["NAV_DLL_ACT"] == -1.0
    link.handle(parsed(from_autopilot(1), ml.MAVLink_param_value_message(
        b"MPC_THR_HOVER", 0.42, ml.MAV_PARAM_TYPE_REAL32, 900, 7)))  # fmt: skip
    assert abs(link.param_values["MPC_THR_HOVER"] - 0.42) < 1e-6
    link.set_param("COM_RC_IN_MODE", 1.0)
    (ps,) = ml.MAVLink(None).parse_buffer(b"".join(conn.written))
    assert ps.param_type == ml.MAV_PARAM_TYPE_INT32
    assert struct.pack("<f", ps.param_value) == struct.pack("<i", 1)
    # the C cast (ArduPilot): the float is the value
    link.param_bytewise = False
    link.handle(parsed(from_autopilot(1), ml.MAVLink_param_value_message(
        b"GUID_OPTIONS", 48.0, ml.MAV_PARAM_TYPE_INT32, 900, 8)))  # fmt: skip
    assert link.param_values["GUID_OPTIONS"] == 48.0
