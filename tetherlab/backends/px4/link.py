"""The world's end of PX4 SITL's simulator link: one TCP listener per UAV flown by PX4 (the
protocol's messages are in hil.py).

PX4 instance b + I - 1 connects to 4560 + b + I - 1 and retries until it can; it sends
HEARTBEAT, a COMMAND_LONG asking for HIL_STATE_QUATERNION, then one HIL_ACTUATOR_CONTROLS per
HIL_SENSOR once its modules run. A receiver thread parses what each PX4 sends and keeps, under
the world's condition, the newest actuator message of each UAV; the world sends on the
world's thread. A second connection on a UAV's port is a restarted PX4: it replaces the first
(driver.py resets that vehicle). PX4 does not reconnect on its own after its link
closes: one PX4 process per UAV per run.
"""

from __future__ import annotations

import logging
import math
import selectors
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ...mavlink import mavlink2 as ml
from . import hil as ph

log = logging.getLogger("tetherlab.world.px4")
CAPTURE_MESSAGES = 4000  # per UAV and direction: a sample of the exchange, not a recording
ROUND_TRIP_SENDS = 64  # HIL_SENSOR sends kept to match their answers against


# The round trips' histogram: geometric bins of 0.5 % from 1 µs to 10 s (3232 of them), so
# that the world's once-a-second summary costs the same in the first minute as in the tenth
# hour, and the memory is fixed; a percentile is its bin's geometric middle.
RT_LO_MS, RT_HI_MS, RT_BIN = 1e-3, 1e4, 1.005
RT_BINS = math.ceil(math.log(RT_HI_MS / RT_LO_MS) / math.log(RT_BIN))


class RoundTrips:
    """The wall time from a HIL_SENSOR sent to its HIL_ACTUATOR_CONTROLS: the answer that
    carries its time_usec (PX4 SITL, whose clock is the sensors'), or else (a board on its
    own clock, streaming its outputs) the first answer after the oldest sensor message not
    answered yet. Written by the sending and the receiving thread under the link's
    condition."""

    def __init__(self):
        self.sent: deque = deque(maxlen=ROUND_TRIP_SENDS)  # (time_usec, wall s), oldest first
        self.counts = np.zeros(RT_BINS, dtype=np.int64)
        self.n = 0
        self.max_ms = 0.0

    def on_sensor(self, time_usec: int, wall: float) -> None:
        self.sent.append((time_usec, wall))

    def add(self, ms: float) -> None:
        k = int(math.log(max(ms, RT_LO_MS) / RT_LO_MS) / math.log(RT_BIN))
        self.counts[min(k, RT_BINS - 1)] += 1
        self.n += 1
        self.max_ms = max(self.max_ms, ms)

    def on_answer(self, time_usec: int, wall: float) -> None:
        sent = self.sent
        if not sent:
            return
        for k, (t, w) in enumerate(sent):
            if t == time_usec:
                self.add((wall - w) * 1e3)
                for _ in range(k + 1):
                    sent.popleft()
                return
        if time_usec < sent[0][0]:
            return  # the answer to a sensor message already matched or dropped
        self.add((wall - sent[0][1]) * 1e3)  # no sensor of its time: the board's clock
        sent.clear()

    def summary(self) -> dict | None:
        if not self.n:
            return None
        cum = np.cumsum(self.counts)

        def at(q: float) -> float:
            k = int(np.searchsorted(cum, q * self.n))  # the first bin holding the q-th
            # its middle, but never above the largest sample (a percentile of one bin)
            return min(RT_LO_MS * RT_BIN ** (k + 0.5), self.max_ms)

        return {
            "p50": round(at(0.5), 3),
            "p99": round(at(0.99), 3),
            "max": round(self.max_ms, 3),
            "of": self.n,
        }


class Capture:
    """The exchange's first messages per UAV and direction, as hex lines (JSON): the sample
    a protocol test replays. Both threads write: whole lines under a lock."""

    def __init__(self, path):
        self.file = open(path, "w") if path is not None else None  # noqa: SIM115 - close()
        self.lock = threading.Lock()

    def record(self, p: Px4Peer, direction: str, data: bytes) -> None:
        if self.file is None or p.captured[direction] >= CAPTURE_MESSAGES:
            return
        with self.lock:
            p.captured[direction] += 1
            self.file.write(f'{{"uav": {p.uav}, "dir": "{direction}", "hex": "{data.hex()}"}}\n')

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
            self.file = None


@dataclass
class Px4Peer:
    """One UAV's PX4: its connection and what it has sent."""

    uav: int
    conn: socket.socket | None = None
    parser: object = None
    connections: int = 0  # 2 and up: PX4 restarted
    actuators: object = None  # newest HIL_ACTUATOR_CONTROLS
    actuator_wall: float = 0.0  # when it came (time.monotonic)
    actuator_count: int = 0
    heartbeat: object = None
    state_interval_us: float | None = None  # HIL_STATE_QUATERNION, if PX4 asked for it
    closed: bool = False  # its link closed (PX4 exited)
    captured: dict = field(default_factory=lambda: {"in": 0, "out": 0})
    round_trips: RoundTrips = field(default_factory=RoundTrips)
    # the simulator's MAVLink identity towards this PX4 (system 0, as PX4's own simulators),
    # with its own sequence numbers
    encoder: object = field(default_factory=lambda: ml.MAVLink(None, srcSystem=0, srcComponent=0))


class Px4Link:
    def __init__(self, uavs: list[int], cond: threading.Condition, drop, *, instance_base: int = 0):
        self.cond = cond  # the world's: one wait covers every UAV's answer
        self.drop = drop  # drop(reason, detail): a refused message, counted by the world
        self.peers = {u: Px4Peer(u) for u in uavs}
        self.restarted: set[int] = set()
        self.capture = Capture(None)
        self.sel = selectors.DefaultSelector()
        self.listeners: dict[int, socket.socket] = {}
        for u in uavs:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            port = ph.port_for(u, instance_base)
            try:
                s.bind(("127.0.0.1", port))
            except OSError as err:
                s.close()
                self.close()
                raise OSError(
                    f"UAV {u}: cannot listen for PX4 SITL on tcp 127.0.0.1:{port} "
                    f"({err.strerror}): is another world or simulator using it?"
                ) from err
            s.listen(2)
            s.setblocking(False)
            self.listeners[u] = s
            self.sel.register(s, selectors.EVENT_READ, ("listen", u))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="px4-link", daemon=True)

    def start(self, capture_path=None) -> None:
        self.capture = Capture(capture_path)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for s in self.listeners.values():
            s.close()
        for p in self.peers.values():
            if p.conn is not None:
                p.conn.close()
        self.capture.close()

    # ---- the world's side ---------------------------------------------------------------

    def send(self, uav: int, msg) -> bool:
        """One message to UAV I's PX4 (False: not connected). Blocking: a few hundred
        bytes into a local TCP socket, answered before the next frame."""
        p = self.peers[uav]
        conn = p.conn
        if conn is None:
            return False
        data = pack_for(p, msg, self.cond)
        try:
            conn.sendall(data)
        except OSError as err:
            log.warning("UAV %d: could not send %s to PX4 (%s)", uav, msg.get_type(), err)
            return False
        self.capture.record(p, "out", data)
        return True

    # ---- the receiver thread ------------------------------------------------------------

    def _serve(self) -> None:
        while not self._stop.is_set():
            for key, _ in self.sel.select(timeout=0.1):
                kind, u = key.data
                if kind == "listen":
                    self._accept(u)
                else:
                    self._read(u, key.fileobj)

    def _accept(self, u: int) -> None:
        try:
            conn, _ = self.listeners[u].accept()
        except BlockingIOError:
            return
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(True)
        p = self.peers[u]
        with self.cond:
            if p.conn is not None:  # a new PX4 on this UAV's port: the old one is gone
                self._unregister(p)
            p.conn = conn
            p.parser = ml.MAVLink(None)
            p.parser.robust_parsing = True
            p.connections += 1
            p.actuators, p.heartbeat, p.closed = None, None, False
            if p.connections > 1:
                self.restarted.add(u)
            self.cond.notify_all()
        conn.setblocking(False)
        self.sel.register(conn, selectors.EVENT_READ, ("conn", u))
        log.info("UAV %d: PX4 connected (connection %d)", u, p.connections)

    def _unregister(self, p: Px4Peer) -> None:
        try:
            self.sel.unregister(p.conn)
        except (KeyError, ValueError):
            pass
        p.conn.close()
        p.conn = None

    def _read(self, u: int, conn) -> None:
        p = self.peers[u]
        try:
            data = conn.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            with self.cond:
                if p.conn is conn:
                    self._unregister(p)
                    p.closed = True
                    self.cond.notify_all()
            log.warning("UAV %d: PX4's simulator link closed", u)
            return
        self.capture.record(p, "in", data)
        for msg in parse(p, data, self.drop):
            on_px4_message(p, msg, self.cond, self.drop)


# ---- what both transports do with PX4's messages (this TCP link, a HITL board's serial) ----


def pack_for(p: Px4Peer, msg, cond: threading.Condition) -> bytes:
    """`msg` framed with the simulator's identity and sequence towards UAV I's PX4; a
    HIL_SENSOR's send time kept for its round trip."""
    enc = p.encoder
    data = msg.pack(enc)
    enc.seq = (enc.seq + 1) % 256
    if msg.get_msgId() == ml.MAVLINK_MSG_ID_HIL_SENSOR:
        with cond:
            p.round_trips.on_sensor(msg.time_usec, time.monotonic())
    return data


def parse(p: Px4Peer, data: bytes, drop) -> list:
    """The messages in what PX4 sent (garbage counted by `drop`, never raised)."""
    try:
        return p.parser.parse_buffer(data) or []
    except Exception as err:  # noqa: BLE001 - garbage must never stop the world
        drop("px4_bad_frame", f"UAV {p.uav}: {err}")
        return []


def on_px4_message(p: Px4Peer, msg, cond: threading.Condition, drop) -> bool:
    """One message from PX4 handled for the simulator; True when it was the simulator's (a
    HITL link routes the others to the UAV's agent)."""
    t = msg.get_type()
    if t == "HIL_ACTUATOR_CONTROLS":
        now = time.monotonic()
        with cond:
            p.actuators = msg
            p.actuator_wall = now
            p.actuator_count += 1
            p.round_trips.on_answer(msg.time_usec, now)
            cond.notify_all()
        return True
    if t == "HEARTBEAT":
        p.heartbeat = msg
    elif t == "COMMAND_LONG" and msg.command == ml.MAV_CMD_SET_MESSAGE_INTERVAL:
        if int(msg.param1) == ml.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            p.state_interval_us = float(msg.param2) if msg.param2 > 0 else None
            return True
    elif t == "BAD_DATA":
        drop("px4_bad_frame", f"UAV {p.uav}: {getattr(msg, 'reason', '')}")
        return True
    return False
