"""The world's end of ArduPilot SITL's JSON physics backend: one UDP socket per UAV flown by
an ArduCopter SITL (the protocol itself is in json_frames.py).

SITL instance -I{b+I-1} sends a servo packet to 9002 + 10 (b + I - 1) (b = [ardupilot]
instance_base) and blocks until it has a reply; it then advances its clock to the reply's
timestamp and sends the next frame. The world answers every new frame after it has stepped
one control frame, so SITL's clock is the world's clock and every instance (and every
built-in autopilot) moves through the same frames: lockstep across instances, which
ArduPilot's own multi-vehicle SITL does not give.

A repeated frame count is a resend (SITL lost or could not parse the reply): the last reply
is sent again, the world does not step. A lower count is a restarted SITL: the world resets
that vehicle (driver.py handles `restarted`).

A receiver thread fills `fresh` under the world's condition; the world loop waits on it,
`take`s the packets, steps, and `reply`s.
"""

from __future__ import annotations

import json
import logging
import selectors
import socket
import threading
import time

from . import json_frames as aj

log = logging.getLogger("tetherlab.world.json")
CAPTURE_FRAMES = 2000  # per UAV: a capture is a sample of the exchange, not a recording


class JsonBridge:
    def __init__(
        self,
        uavs: list[int],
        cond: threading.Condition,
        drop,
        *,
        host="127.0.0.1",
        instance_base: int = 0,
    ):
        self.uavs = list(uavs)
        self.cond = cond  # the world's: one wait covers every UAV's answer
        self.drop = drop  # drop(reason, detail): a refused packet, counted by the world
        self.resends: dict[int, int] = {}  # uav -> servo packets sent again
        self.restarts: dict[int, int] = {}  # uav -> SITL restarts (vehicle reset)
        self.trackers = {u: aj.FrameTracker() for u in self.uavs}
        self.fresh: dict[int, aj.ServoPacket] = {}  # new frames not answered yet
        self.restarted: set[int] = set()
        self.peer: dict[int, tuple] = {}
        self.last_reply: dict[int, bytes] = {}
        self.frame_rate_hz: dict[int, int] = {}
        self.socks: dict[int, socket.socket] = {}
        self.capture = None
        self.captured = dict.fromkeys(self.uavs, 0)
        for u in self.uavs:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            port = aj.port_for(u, instance_base)
            try:
                s.bind((host, port))
            except OSError as err:
                self.close()
                raise OSError(
                    f"UAV {u}: cannot listen for ArduPilot SITL on udp {host}:{port} "
                    f"({err.strerror}): is another world or simulator using it?"
                ) from err
            s.setblocking(False)
            self.socks[u] = s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="json-bridge", daemon=True)

    def start(self, capture_path=None) -> None:
        if capture_path is not None:
            self.capture = open(capture_path, "w")  # noqa: SIM115 - closed in close()
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for s in self.socks.values():
            s.close()
        if self.capture:
            self.capture.close()
            self.capture = None

    # ---- the receiver thread --------------------------------------------------------------

    def _serve(self) -> None:
        sel = selectors.DefaultSelector()
        for u, s in self.socks.items():
            sel.register(s, selectors.EVENT_READ, u)
        try:
            while not self._stop.is_set():
                for key, _ in sel.select(timeout=0.1):
                    u, s = key.data, key.fileobj
                    while True:
                        try:
                            data, addr = s.recvfrom(512)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:
                            return
                        self._on_packet(u, data, addr)
        finally:
            sel.close()

    def _record(self, u: int, direction: str, data: bytes) -> None:
        if self.capture and self.captured[u] < CAPTURE_FRAMES:
            if direction == "in":
                self.captured[u] += 1
            self.capture.write(
                json.dumps({"uav": u, "dir": direction, "wall_s": time.time(), "hex": data.hex()})
                + "\n"
            )

    def _on_packet(self, u: int, data: bytes, addr) -> None:
        with self.cond:
            self._record(u, "in", data)
            try:
                pkt = aj.parse_servo_packet(data)
            except ValueError as err:
                self.drop("json_malformed", f"UAV {u}: a packet from {addr}: {err}")
                return
            self.peer[u] = addr
            self.frame_rate_hz[u] = pkt.frame_rate_hz
            kind = self.trackers[u].classify(pkt.frame_count)
            if kind == aj.FrameTracker.RESEND:
                self.resends[u] = self.resends.get(u, 0) + 1
                if u in self.fresh:
                    return  # the world owes this frame its first answer, and will send it
                if u in self.last_reply:
                    self._send(u, self.last_reply[u])
                    return
            elif kind == aj.FrameTracker.RESTART:
                self.restarts[u] = self.restarts.get(u, 0) + 1
                self.restarted.add(u)
                self.last_reply.pop(u, None)
                log.warning("UAV %d: ArduPilot SITL restarted (frame count went back)", u)
            self.fresh[u] = pkt
            self.cond.notify_all()

    def _send(self, u: int, data: bytes) -> None:
        self._record(u, "out", data)
        try:
            self.socks[u].sendto(data, self.peer[u])
        except OSError as err:  # a SITL that went away; its next packet re-opens the path
            log.warning("UAV %d: reply not sent: %s", u, err)

    # ---- the world loop's side (callers hold no lock) ---------------------------------------

    def missing(self) -> list[int]:
        """UAVs without a new frame to answer (call with the condition held)."""
        return [u for u in self.uavs if u not in self.fresh]

    def take(self, u: int) -> tuple[aj.ServoPacket | None, bool]:
        """UAV u's new frame (None if it has none: a lockstep timeout) and whether its SITL
        restarted since the last take."""
        with self.cond:
            restarted = u in self.restarted
            self.restarted.discard(u)
            return self.fresh.pop(u, None), restarted

    def reply(self, u: int, data: bytes) -> None:
        with self.cond:
            self.last_reply[u] = data
            if u in self.peer:
                self._send(u, data)
