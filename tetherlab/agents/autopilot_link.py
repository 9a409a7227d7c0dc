"""The agent's MAVLink client of its autopilot: the connection, what the autopilot has said
(its HEARTBEAT, landed state, ACKs, texts, parameters, local origin), and what the agent
sends it (commands, targets, its own heartbeat, parameter requests). Waiting for an answer is
the agent's: how it waits depends on its time mode (agents/process.py).

A command's outcome is a CommandAck (mavlink/ack.py), not a bare MAV_RESULT."""

from __future__ import annotations

import struct
import time
from collections import deque
from collections.abc import Callable
from contextlib import contextmanager

import numpy as np

from ..mavlink import mavlink2 as ml
from ..mavlink import mavutil, received
from ..mavlink.ack import CommandAck
from ..model import frames
from ..runtime.serve import BusyReporter

# What `handle` acts on: every other message is passed over unparsed (mavlink.received)
AGENT_READS = frozenset(
    getattr(ml, f"MAVLINK_MSG_ID_{name}")
    for name in (
        "HEARTBEAT",
        "EXTENDED_SYS_STATE",
        "LOCAL_POSITION_NED",
        "STATUSTEXT",
        "COMMAND_ACK",
        "AUTOPILOT_VERSION",
        "PARAM_VALUE",
        "GPS_GLOBAL_ORIGIN",
    )
)


# MAV_PARAM_TYPE -> struct format of the integer types a bytewise encoding carries
_INT_FORMATS = {
    ml.MAV_PARAM_TYPE_UINT8: "<B",
    ml.MAV_PARAM_TYPE_INT8: "<b",
    ml.MAV_PARAM_TYPE_UINT16: "<H",
    ml.MAV_PARAM_TYPE_INT16: "<h",
    ml.MAV_PARAM_TYPE_UINT32: "<I",
    ml.MAV_PARAM_TYPE_INT32: "<i",
}


def param_from_wire(value: float, kind: int, bytewise: bool) -> float:
    """A PARAM_VALUE's number: under a bytewise encoding an integer's bytes are the float's
    first bytes (PX4); otherwise the float is the value."""
    fmt = _INT_FORMATS.get(kind)
    if not bytewise or fmt is None:
        return float(value)
    raw = struct.pack("<f", value)
    return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])


def param_to_wire(value: float, kind: int, bytewise: bool) -> float:
    """The float PARAM_SET carries for `value` of MAV_PARAM_TYPE `kind` (param_from_wire's
    inverse)."""
    fmt = _INT_FORMATS.get(kind)
    if not bytewise or fmt is None:
        return float(value)
    raw = struct.pack(fmt, int(round(value))).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


class LinkRefused(RuntimeError):
    """The autopilot's endpoint accepted no connection in time."""


def connect(url: str, system_id: int, timeout_s: float, stopped: Callable[[], bool]):
    """The autopilot's MAVLink endpoint, tried each second for `timeout_s` of wall time: an
    onboard computer may boot before its autopilot, and the roles on their own hosts or
    containers start in any order (compose's depends_on waits for a start, not for a
    listening port)."""
    start = time.monotonic()
    busy = BusyReporter(f"waiting for the autopilot at {url}", every_s=5.0)
    while True:
        try:
            return mavutil.mavlink_connection(
                url,
                source_system=system_id,
                source_component=ml.MAV_COMP_ID_ONBOARD_COMPUTER,
                retries=0,  # one attempt a call (pymavlink's own retries print and sleep)
            )
        except OSError as err:
            waited = time.monotonic() - start
            if waited > timeout_s or stopped():
                raise LinkRefused(
                    f"the autopilot at {url} accepted no connection within "
                    f"{timeout_s:.0f} s ([agent] connect_timeout_s): {err}"
                ) from None
            busy(int(waited), int(timeout_s))
            time.sleep(1.0)


class AutopilotLink:
    """One autopilot, system `system_id`, over a pymavlink connection `conn`.

    `local_position`: LOCAL_POSITION_NED is read (a vehicle with no world: its own position
    is the autopilot's), handed to `on_position(pos_enu, vel_enu, time_boot_ms)` in the
    world's frame once the local origin is known. `geo_origin`: (lat, lon, alt) of the
    world's origin, for GPS_GLOBAL_ORIGIN."""

    def __init__(self, conn, system_id: int, *, local_position: bool, geo_origin, on_position):
        self.conn = conn
        self.id = system_id
        self.local_position = local_position
        self.reads = AGENT_READS - (
            set() if local_position else {ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED}
        )
        self.geo_origin = geo_origin
        self.on_position = on_position
        self.hb = None  # the autopilot's last HEARTBEAT
        self.hb_count = 0
        self.landed_state: int | None = None
        self.last_text = ""
        self.acks: dict[int, int] = {}  # command -> its last final COMMAND_ACK result
        self.flight_custom_version: bytes | None = None  # AUTOPILOT_VERSION's build id
        self.param_values: dict[str, float] = {}  # what PARAM_VALUE said, by name
        self.param_types: dict[str, int] = {}  # ... and each one's MAV_PARAM_TYPE
        self.param_bytewise = False  # the firmware's encoding (dialects.Dialect): PX4's
        self.local_origin_enu: np.ndarray | None = None  # the autopilot's local frame, ENU
        self.pending: deque = deque()  # read, not yet handled (`next_message`)
        self.sent = 0  # messages packed (the gate counts them: mav_sent)
        self.held: list[bytes] | None = None  # written after the agent's state: `holding`
        conn.mav.set_send_callback(self._count_sent)
        # every message pymavlink packs is written through _write (MAVLink.send writes to
        # its file, this connection)
        self.raw_write, conn.write = conn.write, self._write

    # ---- what the autopilot says ---------------------------------------------------------

    def handle(self, msg) -> None:
        if msg.get_srcSystem() != self.id:
            return
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.hb = msg
            self.hb_count += 1
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif t == "LOCAL_POSITION_NED" and self.local_position:
            # the autopilot's local frame, moved to the world's once its origin is known
            origin = self.local_origin_enu if self.local_origin_enu is not None else 0.0
            self.on_position(
                frames.ned_to_enu([msg.x, msg.y, msg.z]) + origin,
                frames.ned_to_enu([msg.vx, msg.vy, msg.vz]),
                msg.time_boot_ms,
            )
        elif t == "STATUSTEXT":
            self.last_text = msg.text
        elif t == "COMMAND_ACK" and msg.result != ml.MAV_RESULT_IN_PROGRESS:
            self.acks[msg.command] = msg.result
        elif t == "AUTOPILOT_VERSION":
            self.flight_custom_version = bytes(msg.flight_custom_version)
        elif t == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            name = name.rstrip("\x00")
            self.param_types[name] = msg.param_type
            self.param_values[name] = param_from_wire(
                msg.param_value, msg.param_type, self.param_bytewise
            )
        elif t == "GPS_GLOBAL_ORIGIN":
            self.local_origin_enu = frames.geodetic_to_enu(
                self.geo_origin, msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3
            )

    def pump(self) -> None:
        """Handle everything that has arrived."""
        while self.pending:
            self.handle(self.pending.popleft())
        for msg in received(self.conn, self.reads):
            self.handle(msg)

    def next_message(self):
        """One message at a time (None: none has come), for a wait that looks at its
        condition after each: what the agent does next must not depend on how many had come
        by then."""
        if not self.pending:
            self.pending.extend(received(self.conn, self.reads))
        return self.pending.popleft() if self.pending else None

    def select(self, timeout_s: float) -> None:
        self.conn.select(timeout_s)

    @property
    def armed(self) -> bool:
        return bool(self.hb and self.hb.base_mode & ml.MAV_MODE_FLAG_SAFETY_ARMED)

    def result(self, cmd: int) -> CommandAck:
        return CommandAck(cmd, self.acks.get(cmd))

    # ---- what the agent sends --------------------------------------------------------------

    def _count_sent(self, _msg) -> None:
        self.sent += 1

    def _write(self, buf: bytes) -> None:
        if self.held is not None:
            self.held.append(buf)  # pymavlink packs each message into a buffer of its own
        else:
            self.raw_write(buf)

    @contextmanager
    def holding(self):
        """Hold what is sent until `release` (the agent's state goes first: _state_first)."""
        self.held = []
        try:
            yield
        finally:
            self.release(hold_on=False)

    def release(self, hold_on: bool) -> None:
        """What was held, in one write; go on holding or not."""
        held, self.held = self.held, [] if hold_on else None
        if held:
            self.raw_write(b"".join(held))

    def send_command(self, cmd: int, *p: float) -> None:
        """COMMAND_LONG (its earlier ACK forgotten: `result` tells this one's)."""
        p = list(p) + [0.0] * (7 - len(p))
        self.acks.pop(cmd, None)
        self.conn.mav.command_long_send(self.id, 1, cmd, 0, *p)

    def send_heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(
            ml.MAV_TYPE_ONBOARD_CONTROLLER, ml.MAV_AUTOPILOT_INVALID, 0, 0, ml.MAV_STATE_ACTIVE
        )

    def send_target(self, time_boot_ms: int, mask: int, pos_enu, acc_enu) -> None:
        """SET_POSITION_TARGET_LOCAL_NED in the autopilot's local frame (from its
        GPS_GLOBAL_ORIGIN; the world's origin until that is known)."""
        origin = self.local_origin_enu if self.local_origin_enu is not None else np.zeros(3)
        p = frames.enu_to_ned(np.asarray(pos_enu, float) - origin)
        a = frames.enu_to_ned(acc_enu)
        self.conn.mav.set_position_target_local_ned_send(
            time_boot_ms, self.id, 1, ml.MAV_FRAME_LOCAL_NED, mask, *p, 0, 0, 0, *a, 0, 0
        )

    def request_param(self, name: str) -> None:
        self.conn.mav.param_request_read_send(self.id, 1, name.encode(), -1)

    def set_param(self, name: str, value: float) -> None:
        kind = self.param_types.get(name, ml.MAV_PARAM_TYPE_REAL32)
        wire = param_to_wire(value, kind, self.param_bytewise)
        self.conn.mav.param_set_send(self.id, 1, name.encode(), wire, kind)

    def close(self) -> None:
        self.conn.close()
