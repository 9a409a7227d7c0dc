"""MAVLink endpoints of the autopilot: a TCP server (any number of clients, like several
SERIALn ports in one) and UDP peers, each with its own parser. Bytes are handed to the
process's inbox; parsing happens there, so garbage is counted in one place.

Signing: with a key, every outgoing message is signed and every incoming one must be signed
with that key; unsigned or wrongly signed messages are rejected (counted, not handled).
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import math
import queue
import select
import socket
import struct
import sys
import threading
import time

from ..mavlink import mavlink2

_RECV = 65536
# Bytes a TCP client may leave unread beyond what the kernel buffers for it (minutes of
# telemetry, a full parameter download many times over) before it is dropped: the vehicle's
# thread never waits for a client.
MAX_PENDING = 1 << 20
BACKLOG = 64  # clients connecting at once (a swarm of ground tools, a connect storm)


class TcpOut:
    """Sends to one TCP client without blocking: what the kernel does not take now waits
    here, in order, and goes out with the next send; a client that lets more than
    MAX_PENDING wait is not reading, and is dropped (OSError, its socket shut)."""

    def __init__(self, conn: socket.socket, max_pending: int = MAX_PENDING):
        self.conn, self.max_pending = conn, max_pending
        self.pending = bytearray()

    def __call__(self, data: bytes) -> None:
        self.pending += data
        try:
            sent = self.conn.send(self.pending)  # the socket is non-blocking
        except BlockingIOError:
            sent = 0
        del self.pending[:sent]
        if len(self.pending) > self.max_pending:
            try:
                self.conn.shutdown(socket.SHUT_RDWR)  # its reader sees the end at once
            except OSError:
                pass
            raise OSError(f"client left {len(self.pending)} bytes unread: dropped")


class Signing:
    """MAVLink 2 signing state of the whole link, kept across connections: a stream (link
    id, system, component) never goes back in time, even on a new connection or from
    another address, and a new stream must be within a minute of now (the MAVLink
    rule; pymavlink's own check lets a fresh parser start at 0 and records a frame's
    timestamp before its signature is known good: a forged frame could lock a stream out)."""

    EPOCH_S = 1420070400  # 1 January 2015, MAVLink signing's epoch
    ONE_MINUTE = 60 * 100_000  # timestamps count 10 µs

    def __init__(self, key: bytes, wall_s=time.time, monotonic_s=time.monotonic):
        self.key = key
        self.streams: dict[tuple[int, int, int], int] = {}
        # the vehicle's own clock: the wall clock read once, then advanced by a monotonic
        # one (as an autopilot keeps its signing time from its own timer, not the host's),
        # so a step of the host's clock during a run cannot make a live stream look stale
        self._monotonic_s = monotonic_s
        self._base = (wall_s() - self.EPOCH_S, monotonic_s())

    def now(self) -> int:
        wall, mono = self._base
        return int((wall + self._monotonic_s() - mono) * 100_000)

    def check(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        sig = hashlib.sha256(self.key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(sig, bytes(msgbuf[-6:])):
            return False  # before anything is recorded
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (msgbuf[-13], src_system, src_component)
        last = self.streams.get(stream)
        if last is None and timestamp + self.ONE_MINUTE < self.now():
            return False
        if last is not None and timestamp <= last:
            return False  # a replay, or a clock gone back
        self.streams[stream] = timestamp
        return True


class Peer:
    """One client: where to send, its own parser (framing state is per stream) and its own
    telemetry streams (set by the autopilot: name -> interval, s of sim time)."""

    def __init__(self, name: str, send, signing: Signing | None):
        self.name = name
        self._send = send
        self.alive = True
        self.intervals: dict[str, float] | None = None
        self.next_due: dict[str, float] = {}
        self.first_due = -math.inf  # the earliest of next_due's streams that are on
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        if signing:
            self.parser.signing.secret_key = signing.key
            self.parser.signing.allow_unsigned_callback = lambda _mav, _msgid: False
            self.parser.check_signature = signing.check  # the link's state, not the parser's

    def send(self, data: bytes) -> str | None:
        """Send; why the client is gone, if this send found it gone (else None)."""
        if not self.alive:
            return None
        try:
            self._send(data)
        except OSError as err:
            self.alive = False
            return str(err) or type(err).__name__
        return None


class Link:
    def __init__(
        self,
        sysid: int,
        compid: int,
        tcp_host: str,
        tcp_port: int | None,
        udp_out: list[tuple[str, int]],
        inbox: queue.Queue,
        signing_key: bytes | None = None,
    ):
        self.sysid, self.compid = sysid, compid
        self.tcp_addr = (tcp_host, tcp_port) if tcp_port else None
        self.udp_out = udp_out
        self.inbox = inbox
        self.signing = Signing(signing_key) if signing_key else None
        self.enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if signing_key:
            self.enc.signing.secret_key = signing_key
            self.enc.signing.sign_outgoing = True
            self.enc.signing.link_id = 0
            self.enc.signing.timestamp = self.signing.now()
        self.peers: list[Peer] = []
        self.peers_added = 0  # counts every peer added: a reader of clients() sees new ones
        self.lock = threading.Lock()
        self._socks: list[socket.socket] = []
        self._closing = False
        self.dropped_clients = 0  # TCP clients a send found gone or not reading
        self.ignored_datagrams = 0  # UDP from an address that is not the peer's
        self.unsendable = 0  # messages whose values do not fit their fields
        # a frame's telemetry to each TCP client in one write (`batch`): bytes per client,
        # kept by the thread that opened the batch
        self._batch: dict[Peer, list[bytes]] | None = None
        self._batch_thread: int | None = None

    # ---- lifecycle ----------------------------------------------------------------------

    def start(self) -> None:
        if self.tcp_addr:
            srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            srv.bind(self.tcp_addr)
            srv.listen(BACKLOG)
            self._socks.append(srv)
            threading.Thread(target=self._accept, args=(srv,), daemon=True).start()
        for host, port in self.udp_out:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1" if host in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
            self._socks.append(s)
            addr = (socket.gethostbyname(host), port)
            peer = Peer(f"udp:{host}:{port}", lambda d, s=s, a=addr: s.sendto(d, a), self.signing)
            with self.lock:
                self.peers.append(peer)
                self.peers_added += 1
            threading.Thread(target=self._udp_reader, args=(s, peer, addr), daemon=True).start()

    def close(self) -> None:
        self._closing = True
        with self.lock:
            socks = list(self._socks)
        for s in socks:
            try:
                s.close()
            except OSError:
                pass
        with self.lock:
            for p in self.peers:
                p.alive = False

    def _accept(self, srv: socket.socket) -> None:
        while not self._closing:
            try:
                conn, addr = srv.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.setblocking(False)  # sends never wait (TcpOut); the reader polls
            with self.lock:
                self._socks.append(conn)
            peer = Peer(f"tcp:{addr[0]}:{addr[1]}", TcpOut(conn), self.signing)
            with self.lock:
                self.peers.append(peer)
                self.peers_added += 1
            self.inbox.put(("peer_open", peer, b""))
            threading.Thread(target=self._tcp_reader, args=(conn, peer), daemon=True).start()

    def _tcp_reader(self, conn: socket.socket, peer: Peer) -> None:
        poll = select.poll()
        poll.register(conn, select.POLLIN)
        while not self._closing and peer.alive:
            if not poll.poll(500):  # ms: a quiet client; look at alive and closing again
                continue
            try:
                data = conn.recv(_RECV)
            except BlockingIOError:
                continue
            except OSError as err:
                if not self._closing:  # (a link closing under its reader: expected, not news)
                    print(f"MAVLink client {peer.name} gone: {err}", file=sys.stderr)
                break
            if not data:
                print(f"MAVLink client {peer.name} closed the connection", file=sys.stderr)
                break
            self.inbox.put(("mav", peer, data))
        peer.alive = False
        # the client is gone: its socket goes too (one descriptor leaked per client before)
        with self.lock:
            if conn in self._socks:
                self._socks.remove(conn)
        try:
            conn.close()
        except OSError:
            pass
        self.inbox.put(("peer_closed", peer, b""))

    def _udp_reader(self, s: socket.socket, peer: Peer, addr: tuple[str, int]) -> None:
        """Only the peer we send to is heard on its socket (as a GCS at that address
        answers from it): another sender's datagrams would share its parser's framing."""
        while not self._closing:
            try:
                data, source = s.recvfrom(_RECV)
            except OSError:
                return
            if source[:2] == addr:
                self.inbox.put(("mav", peer, data))
            else:
                self.ignored_datagrams += 1

    # ---- sending ------------------------------------------------------------------------

    def send(self, msg, only: Peer | list[Peer] | None = None) -> None:
        """To every client, or only to one or a list of them. A message whose fields do not
        fit their MAVLink types (an estimate gone far beyond any flight, from hostile
        sensor input) is not sent, and counted: the vehicle goes on."""
        try:
            data = msg.pack(self.enc)
        except (struct.error, OverflowError, ValueError) as err:
            self.unsendable += 1
            if self.unsendable == 1:  # once: it repeats every frame while it lasts
                print(f"MAVLink {msg.get_type()} not sent: {err}", file=sys.stderr)
            return
        if only is None:
            with self.lock:
                targets = list(self.peers)
        else:
            targets = only if isinstance(only, list) else [only]
        batch = self._batch if self._batch_thread == threading.get_ident() else None
        for p in targets:
            if batch is not None and not p.name.startswith("udp"):
                batch.setdefault(p, []).append(data)
                continue
            self._send_to(p, data)
        with self.lock:
            self.peers = [p for p in self.peers if p.alive or p.name.startswith("udp")]

    def _send_to(self, p: Peer, data: bytes) -> None:
        gone = p.send(data)
        if gone and not p.name.startswith("udp"):
            self.dropped_clients += 1
            print(f"MAVLink client {p.name} dropped: {gone}", file=sys.stderr)

    @contextlib.contextmanager
    def batch(self):
        """What this thread sends meanwhile goes to each TCP client in one write at the
        end, in order: a frame's telemetry is one system call and one wake-up of each
        client, not one per message (at a 1 Hz boundary a dozen messages are due at once).
        A UDP client still gets a datagram a message."""
        self._batch, self._batch_thread = {}, threading.get_ident()
        try:
            yield
        finally:
            batch, self._batch, self._batch_thread = self._batch, None, None
            for p, chunks in batch.items():
                self._send_to(p, b"".join(chunks))
            with self.lock:
                self.peers = [p for p in self.peers if p.alive or p.name.startswith("udp")]

    def clients(self) -> list[Peer]:
        with self.lock:
            return [p for p in self.peers if p.alive]

    @property
    def n_clients(self) -> int:
        with self.lock:
            return sum(p.alive for p in self.peers)
