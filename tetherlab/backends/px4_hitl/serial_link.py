"""The world's end of PX4 HITL: one serial link per UAV (a board's USB or telemetry port, or
anything that behaves as one: a pseudo-terminal), carrying both the simulator's messages and
the board's own MAVLink, as PX4 HITL's one USB link does.

The simulator's messages are PX4 SITL's (backends/px4/hil.py): HIL_SENSOR and HIL_GPS to the
board, HIL_ACTUATOR_CONTROLS back. Everything else the board sends is routed, as its raw
frames, to UAV I's agent on udp 127.0.0.1:agent_port_base + I - 1 (and to a ground station on
gcs_port), and what comes back on that socket is written to the board: the agent's MAVLink
reaches the board through the world (unless the agents are on ports of their own, [px4_hitl]
agent_mavlink: then only a station is routed). One receiver thread reads every serial link
and every route; the world's thread writes the simulator's messages; a lock per link keeps
frames whole.
Bytes each way are counted for the link budget's measured side.

The link's interface is the SITL link's (backends/px4/link.py Px4Link): `peers`, `restarted`,
`send`, `start`, `close`; the PX4 driver runs over either.
"""

from __future__ import annotations

import errno
import logging
import os
import selectors
import socket
import threading
import time
from dataclasses import dataclass, field

import serial

from ...mavlink import mavlink2 as ml
from ..px4.link import Capture, Px4Peer, on_px4_message, pack_for, parse

log = logging.getLogger("tetherlab.world.px4_hitl")
WRITE_TIMEOUT_S = 0.5  # a board that takes no bytes for this long is stopped (driver.py)


class BoardLinkError(RuntimeError):
    """A board's serial device cannot be opened."""


@dataclass
class BoardLink:
    """One UAV's serial link and its routes."""

    device: str
    baud: int
    port: serial.Serial
    route: socket.socket  # to and from the agent (and the ground station)
    agent_addr: tuple[str, int] | None  # None: the agent is on a port of its own
    gcs_addr: tuple[str, int] | None
    write_lock: threading.Lock = field(default_factory=threading.Lock)
    bytes_out: int = 0  # to the board
    bytes_in: int = 0  # from the board
    routed_out: int = 0  # messages of the board routed (to the agent, the station)
    routed_in: int = 0  # datagrams of the agent (or station) written to the board
    error: str | None = None  # why the link closed
    opened_wall: float = field(default_factory=time.monotonic)


class SerialLink:
    def __init__(
        self,
        devices: dict[int, tuple[str, int]],
        cond: threading.Condition,
        drop,
        *,
        agent_port_base: int | None,
        gcs_port: int,
    ):
        self.cond, self.drop = cond, drop
        self.peers = {u: Px4Peer(u) for u in devices}
        self.restarted: set[int] = set()  # a board does not reconnect: a stop fails the run
        self.capture = Capture(None)
        self.sel = selectors.DefaultSelector()
        self.links: dict[int, BoardLink] = {}
        try:
            for u, (device, baud) in devices.items():
                self.links[u] = self._open(u, device, baud, agent_port_base, gcs_port)
        except BaseException:
            self.close()
            raise
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="px4-hitl-link", daemon=True)

    def _open(self, u, device, baud, agent_port_base, gcs_port) -> BoardLink:
        try:
            port = serial.Serial(device, baud, timeout=0, write_timeout=WRITE_TIMEOUT_S)
        except (serial.SerialException, OSError, ValueError) as err:
            hint = (
                " (a user not in the dialout group may not open it: docs/hitl.md)"
                if getattr(err, "errno", None) == errno.EACCES
                else ""
            )
            raise BoardLinkError(
                f"UAV {u}: cannot open the board's serial device {device} at {baud} baud "
                f"({err}){hint}"
            ) from err
        route = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        route.bind(("127.0.0.1", 0))
        route.setblocking(False)
        link = BoardLink(
            device,
            baud,
            port,
            route,
            ("127.0.0.1", agent_port_base + u - 1) if agent_port_base is not None else None,
            ("127.0.0.1", gcs_port) if gcs_port else None,
        )
        p = self.peers[u]
        p.conn = port
        p.parser = ml.MAVLink(None)
        p.parser.robust_parsing = True
        p.connections = 1
        self.sel.register(port.fileno(), selectors.EVENT_READ, ("board", u))
        self.sel.register(route, selectors.EVENT_READ, ("route", u))
        return link

    def start(self, capture_path=None) -> None:
        self.capture = Capture(capture_path)
        self._thread.start()

    def close(self) -> None:
        stop = getattr(self, "_stop", None)
        if stop is not None:
            stop.set()
            if self._thread.is_alive():
                self._thread.join(timeout=2.0)
        for link in self.links.values():
            link.route.close()
            try:
                link.port.close()
            except (serial.SerialException, OSError):
                pass
        self.sel.close()
        self.capture.close()

    # ---- the world's side ---------------------------------------------------------------

    def send(self, uav: int, msg) -> bool:
        """One simulator message to UAV I's board (False: its link is closed)."""
        p = self.peers[uav]
        if p.closed:
            return False
        data = pack_for(p, msg, self.cond)
        if not self._write(uav, data):
            return False
        self.capture.record(p, "out", data)
        return True

    def _write(self, u: int, data: bytes) -> bool:
        link = self.links[u]
        try:
            with link.write_lock:
                link.port.write(data)
                link.bytes_out += len(data)
        except (serial.SerialException, OSError) as err:
            # SerialTimeoutException too: a board that takes nothing for WRITE_TIMEOUT_S
            self._closed(u, f"writing to it failed: {err}")
            return False
        return True

    def _closed(self, u: int, why: str) -> None:
        link, p = self.links[u], self.peers[u]
        with self.cond:
            if not p.closed:
                p.closed = True
                link.error = why
                self.cond.notify_all()
                log.warning("UAV %d: the board's link on %s closed (%s)", u, link.device, why)
        try:
            self.sel.unregister(link.port.fileno())
        except (KeyError, ValueError, OSError):
            pass

    # ---- the receiver thread ------------------------------------------------------------

    def _serve(self) -> None:
        while not self._stop.is_set():
            for key, _ in self.sel.select(timeout=0.1):
                kind, u = key.data
                if kind == "board":
                    self._read_board(u)
                else:
                    self._read_route(u)

    def _read_board(self, u: int) -> None:
        link, p = self.links[u], self.peers[u]
        try:
            data = os.read(link.port.fileno(), 65536)
        except BlockingIOError:
            return
        except OSError as err:  # a pty whose other end closed: EIO
            self._closed(u, f"reading from it failed: {err.strerror}")
            return
        if not data:
            self._closed(u, "it reached end of file")
            return
        link.bytes_in += len(data)
        self.capture.record(p, "in", data)
        for msg in parse(p, data, self.drop):
            if on_px4_message(p, msg, self.cond, self.drop):
                continue
            raw = bytes(msg.get_msgbuf())
            routes = [a for a in (link.agent_addr, link.gcs_addr) if a is not None]
            link.routed_out += bool(routes)
            for addr in routes:
                try:
                    link.route.sendto(raw, addr)
                except OSError:
                    pass  # nobody listening there yet: MAVLink over UDP is lossy anyway

    def _read_route(self, u: int) -> None:
        link = self.links[u]
        try:
            data, _ = link.route.recvfrom(65536)
        except (BlockingIOError, ConnectionRefusedError):
            return
        except OSError:
            return
        if data and not self.peers[u].closed and self._write(u, data):
            link.routed_in += 1

    # ---- figures ------------------------------------------------------------------------

    def figures(self, u: int) -> dict:
        """What crossed UAV I's link: bytes a second each way since it opened, the routed
        messages, why it closed."""
        link = self.links[u]
        s = max(time.monotonic() - link.opened_wall, 1e-9)
        return {
            "device": link.device,
            "baud": link.baud,
            "to_board_bytes_s": round(link.bytes_out / s, 1),
            "from_board_bytes_s": round(link.bytes_in / s, 1),
            "routed_from_board": link.routed_out,
            "routed_to_board": link.routed_in,
            "closed": link.error,
        }
