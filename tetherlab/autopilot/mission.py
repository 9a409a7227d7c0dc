"""The MAVLink mission protocol of the built-in autopilot, as ArduCopter serves it: upload
(MISSION_COUNT, then MISSION_REQUEST_INT per item, MISSION_ACK), download (MISSION_REQUEST_LIST,
MISSION_COUNT, MISSION_ITEM_INT), clear, set current; and the stored mission turned into the
legs the vehicle flies in AUTO (vehicle.py).

As ArduPilot does, in the ArduPilot dialect item 0 is home (what a ground station uploads
there is replaced by the vehicle's home; a download returns the home) and flying starts at
item 1; in the PX4 dialect item 0 is the first to fly. Fence and rally lists are empty:
their downloads answer a count of 0 (so `fence list` is not silent), an upload of either is
refused as unsupported (the fence is FENCE_RADIUS / FENCE_ALT_MAX).

Supported items: NAV_WAYPOINT (param1 hold s, param2 acceptance radius m), NAV_TAKEOFF
(altitude), NAV_LAND (here, or at its latitude/longitude), NAV_RETURN_TO_LAUNCH; frames
GLOBAL / GLOBAL_INT (AMSL), GLOBAL_RELATIVE_ALT(_INT) (above home), and LOCAL_NED. Anything
else is refused at upload with MAV_MISSION_UNSUPPORTED(_FRAME), naming the item.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..mavlink import mavlink2 as ml

NAV_WAYPOINT = ml.MAV_CMD_NAV_WAYPOINT
NAV_RTL = ml.MAV_CMD_NAV_RETURN_TO_LAUNCH
NAV_LAND = ml.MAV_CMD_NAV_LAND
NAV_TAKEOFF = ml.MAV_CMD_NAV_TAKEOFF
SUPPORTED = (NAV_WAYPOINT, NAV_RTL, NAV_LAND, NAV_TAKEOFF)
GLOBAL_AMSL = (ml.MAV_FRAME_GLOBAL, ml.MAV_FRAME_GLOBAL_INT)
GLOBAL_REL = (ml.MAV_FRAME_GLOBAL_RELATIVE_ALT, ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
FRAMES = (*GLOBAL_AMSL, *GLOBAL_REL, ml.MAV_FRAME_LOCAL_NED, ml.MAV_FRAME_MISSION)
MAX_ITEMS = 700  # ArduCopter's on a board with little storage; enough for any rehearsal
# the mission types, and the ones only listed (empty)
MISSION, FENCE, RALLY = (
    ml.MAV_MISSION_TYPE_MISSION,
    ml.MAV_MISSION_TYPE_FENCE,
    ml.MAV_MISSION_TYPE_RALLY,
)
REQUEST_AGAIN_S = 0.5  # an upload's item not received: asked for again (sim time)
UPLOAD_GIVE_UP_S = 5.0


@dataclass
class Item:
    """One mission item as MISSION_ITEM_INT carries it: x, y integers, degrees * 1e7 in a
    global frame, metres * 1e4 in LOCAL_NED (MISSION_ITEM's floats are converted at the
    link, both ways)."""

    command: int
    frame: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float
    autocontinue: int = 1


def _scale(frame: int) -> float:
    """MISSION_ITEM_INT's x, y per MISSION_ITEM unit in `frame`."""
    return (
        1e7
        if frame in (*GLOBAL_AMSL, *GLOBAL_REL)
        else 1e4
        if frame == ml.MAV_FRAME_LOCAL_NED
        else 1.0
    )


@dataclass
class _Upload:
    peer: object
    count: int
    sender: tuple[int, int]  # the ground station's system and component
    started_t: float
    asked_t: float
    items: list[Item]


@dataclass
class Leg:
    """What the vehicle flies for item `seq`, in ENU metres."""

    seq: int
    kind: str  # "takeoff", "waypoint", "land", "rtl"
    pos_enu: np.ndarray | None  # the goal (takeoff: None; land: None = where it is)
    alt_rel_m: float | None = None  # takeoff: above home
    hold_s: float = 0.0
    radius_m: float | None = None  # None: WPNAV_RADIUS


def check_item(item: Item, seq: int) -> tuple[int, str] | None:
    """(MAV_MISSION_RESULT, why) if the item cannot be flown, else None. Its params may be
    NaN (clients send it for "unused"): a NaN hold or radius is none."""
    if item.command not in SUPPORTED:
        return ml.MAV_MISSION_UNSUPPORTED, f"Mission item {seq}: command {item.command}"
    if item.command != NAV_RTL and item.frame not in FRAMES:
        return ml.MAV_MISSION_UNSUPPORTED_FRAME, f"Mission item {seq}: frame {item.frame}"
    if not math.isfinite(item.z):
        return ml.MAV_MISSION_INVALID, f"Mission item {seq}: a non-finite altitude"
    return None


def _positive(x: float) -> float | None:
    return x if math.isfinite(x) and x > 0 else None


def item_goal_enu(item: Item, to_enu, home_enu: np.ndarray) -> np.ndarray | None:
    """The item's position in ENU, or None when it gives none (latitude and longitude 0: the
    vehicle's own position, as ArduPilot reads it). `to_enu(lat, lon, alt_amsl)`."""
    f = item.frame
    if f == ml.MAV_FRAME_LOCAL_NED:  # north, east (m * 1e4), down
        return np.array([item.y / 1e4, item.x / 1e4, -item.z])
    if f == ml.MAV_FRAME_MISSION or (item.x == 0 and item.y == 0):
        return None
    lat, lon = item.x * 1e-7, item.y * 1e-7
    if f in GLOBAL_REL:
        pos = to_enu(lat, lon, 0.0)
        return np.array([pos[0], pos[1], home_enu[2] + item.z])
    return np.asarray(to_enu(lat, lon, item.z), float)


def legs_of(items: list[Item], first: int, to_enu, home_enu: np.ndarray) -> list[Leg]:
    """The legs from item `first` on. A NAV_WAYPOINT or NAV_LAND at no position keeps the
    horizontal position it is reached from (the previous goal's)."""
    legs, last = [], home_enu.copy()
    for seq in range(first, len(items)):
        it = items[seq]
        goal = None if it.command == NAV_RTL else item_goal_enu(it, to_enu, home_enu)
        if it.command == NAV_TAKEOFF:
            if it.frame in GLOBAL_AMSL:  # above sea level: up is the same anywhere
                alt = float(to_enu(0.0, 0.0, it.z)[2]) - home_enu[2]
            else:
                alt = it.z
            legs.append(Leg(seq, "takeoff", None, alt_rel_m=float(alt)))
            last = np.array([last[0], last[1], home_enu[2] + float(alt)])
        elif it.command == NAV_WAYPOINT:
            goal = last.copy() if goal is None else goal
            hold, radius = _positive(it.params[0]) or 0.0, _positive(it.params[1])
            legs.append(Leg(seq, "waypoint", goal, hold_s=hold, radius_m=radius))
            last = goal
        elif it.command == NAV_LAND:
            legs.append(Leg(seq, "land", goal))
        else:
            legs.append(Leg(seq, "rtl", None))
    return legs


class MissionService:
    """The mission lists and the transfer protocol of one autopilot. `send(msg, peer)`
    answers a client; `say(text)` is a STATUSTEXT."""

    def __init__(self, item0_is_home: bool, send, say):
        self.home_slot = item0_is_home  # ArduPilot's dialect (dialects.Dialect)
        self.send, self.say = send, say
        self.items: list[Item] = []
        self.current = 1 if self.home_slot else 0
        self.upload: _Upload | None = None
        self.changed = False  # a new mission since the vehicle last looked

    @property
    def first(self) -> int:
        return 1 if self.home_slot else 0

    def home_item(self, home_global) -> Item:
        lat, lon, alt_mm = home_global
        return Item(
            NAV_WAYPOINT, ml.MAV_FRAME_GLOBAL_INT, (0.0, 0.0, 0.0, 0.0), lat, lon, alt_mm / 1e3
        )

    # ---- messages ----------------------------------------------------------------------

    def handle(self, peer, msg, t: float, home_global, sender) -> bool:
        """A mission message: handled (True), or not one (False)."""
        kind = msg.get_type()
        mtype = getattr(msg, "mission_type", MISSION)
        if kind == "MISSION_REQUEST_LIST":
            count = len(self.items) if mtype == MISSION else 0
            self.send(ml.MAVLink_mission_count_message(*sender, count, mtype), peer)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if self.upload is None or self.upload.peer is not peer:
                self._send_item(
                    peer, msg.seq, mtype, kind == "MISSION_REQUEST", home_global, sender
                )
        elif kind == "MISSION_COUNT":
            self._start_upload(peer, msg.count, mtype, t, sender)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(peer, msg, kind == "MISSION_ITEM", t, sender)
        elif kind == "MISSION_CLEAR_ALL":
            if mtype == MISSION:
                self.items, self.current, self.changed = [], self.first, True
            self._ack(peer, ml.MAV_MISSION_ACCEPTED, mtype, sender)
        elif kind == "MISSION_SET_CURRENT":
            self.set_current(msg.seq)
        elif kind == "MISSION_ACK":
            pass  # the end of a download
        else:
            return False
        return True

    def set_current(self, seq: int) -> str | None:
        if not self.first <= seq < max(len(self.items), self.first + 1):
            return f"Mission: no item {seq}"
        self.current, self.changed = seq, True
        return None

    def _ack(self, peer, result: int, mtype: int, sender) -> None:
        self.send(ml.MAVLink_mission_ack_message(*sender, result, mtype), peer)

    def _send_item(self, peer, seq, mtype, legacy, home_global, sender) -> None:
        if mtype != MISSION or not 0 <= seq < len(self.items):
            self._ack(peer, ml.MAV_MISSION_INVALID_SEQUENCE, mtype, sender)
            return
        it = self.home_item(home_global) if (self.home_slot and seq == 0) else self.items[seq]
        head = (*sender, seq)
        tail = (int(seq == self.current), it.autocontinue, *it.params)
        if legacy:  # MISSION_ITEM: floats in the float frames' units
            scale = _scale(it.frame)
            frame = {
                ml.MAV_FRAME_GLOBAL_INT: ml.MAV_FRAME_GLOBAL,
                ml.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: ml.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            }.get(it.frame, it.frame)
            xy = (it.x / scale, it.y / scale)
            msg = ml.MAVLink_mission_item_message(*head, frame, it.command, *tail, *xy, it.z, mtype)
        else:
            msg = ml.MAVLink_mission_item_int_message(
                *head, it.frame, it.command, *tail, it.x, it.y, it.z, mtype
            )
        self.send(msg, peer)

    def _start_upload(self, peer, count, mtype, t, sender) -> None:
        if mtype != MISSION:
            self.say("Mission: fence and rally uploads are not supported")
            self._ack(peer, ml.MAV_MISSION_UNSUPPORTED, mtype, sender)
            return
        if count > MAX_ITEMS:
            self._ack(peer, ml.MAV_MISSION_NO_SPACE, mtype, sender)
            return
        if count == 0:
            self.items, self.current, self.changed = [], self.first, True
            self._ack(peer, ml.MAV_MISSION_ACCEPTED, mtype, sender)
            return
        self.upload = _Upload(peer, count, sender, t, t, [])
        self._request(0)

    def _request(self, seq: int) -> None:
        u = self.upload
        self.send(ml.MAVLink_mission_request_int_message(*u.sender, seq, MISSION), u.peer)

    def _on_item(self, peer, msg, legacy, t, sender) -> None:
        u = self.upload
        if u is None or u.peer is not peer:
            self._ack(peer, ml.MAV_MISSION_DENIED, MISSION, sender)
            return
        seq = len(u.items)
        if msg.seq != seq:
            self._request(seq)  # a resent or early item: ask for the one expected
            return
        scale = _scale(msg.frame) if legacy else 1.0
        x, y = (int(round(msg.x * scale)), int(round(msg.y * scale))) if legacy else (msg.x, msg.y)
        params = (msg.param1, msg.param2, msg.param3, msg.param4)
        item = Item(msg.command, msg.frame, params, x, y, float(msg.z), msg.autocontinue)
        if not (self.home_slot and seq == 0):  # home: replaced by the vehicle's
            bad = check_item(item, seq)
            if bad:
                self.upload = None
                self.say(bad[1])
                self._ack(peer, bad[0], MISSION, sender)
                return
        u.items.append(item)
        u.asked_t = t
        if len(u.items) < u.count:
            self._request(len(u.items))
            return
        self.items, self.upload = u.items, None
        self.current, self.changed = self.first, True
        self._ack(peer, ml.MAV_MISSION_ACCEPTED, MISSION, sender)
        self.say(f"Mission: {len(self.items) - self.first} items")

    def tick(self, t: float) -> None:
        """Each frame: an upload's missing item asked for again, a stalled one given up."""
        u = self.upload
        if u is None:
            return
        if t - u.started_t > UPLOAD_GIVE_UP_S and t - u.asked_t > UPLOAD_GIVE_UP_S / 2:
            self.upload = None
            self._ack(u.peer, ml.MAV_MISSION_OPERATION_CANCELLED, MISSION, u.sender)
        elif t - u.asked_t > REQUEST_AGAIN_S:
            u.asked_t = t
            self._request(len(u.items))
