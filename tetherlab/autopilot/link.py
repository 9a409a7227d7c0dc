"""MAVLink endpoints of the autopilot: a TCP server (any number of clients, like several
SERIALn ports in one) and UDP peers, each with its own parser. Bytes are handed to the
process's inbox; parsing happens there, so garbage is counted in one place.

Signing: with a key, every outgoing message is signed and every incoming one must be signed
with that key; unsigned or wrongly signed messages are rejected (counted, not handled).
"""

from __future__ import annotations

import queue
import socket
import threading
import time

from ..mavlink import mavlink2

_RECV = 65536


class Peer:
    """One client: where to send, and its own parser (framing state is per stream)."""

    def __init__(self, name: str, send, signing_key: bytes | None):
        self.name = name
        self._send = send
        self.alive = True
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        if signing_key:
            self.parser.signing.secret_key = signing_key
            self.parser.signing.allow_unsigned_callback = lambda _mav, _msgid: False

    def send(self, data: bytes) -> None:
        if not self.alive:
            return
        try:
            self._send(data)
        except OSError:
            self.alive = False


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
        self.signing_key = signing_key
        self.enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if signing_key:
            self.enc.signing.secret_key = signing_key
            self.enc.signing.sign_outgoing = True
            self.enc.signing.link_id = 0
            self.enc.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.peers: list[Peer] = []
        self.lock = threading.Lock()
        self._socks: list[socket.socket] = []
        self._closing = False

    # ---- lifecycle ----------------------------------------------------------------------

    def start(self) -> None:
        if self.tcp_addr:
            srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            srv.bind(self.tcp_addr)
            srv.listen(8)
            self._socks.append(srv)
            threading.Thread(target=self._accept, args=(srv,), daemon=True).start()
        for host, port in self.udp_out:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1" if host in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
            self._socks.append(s)
            peer = Peer(
                f"udp:{host}:{port}",
                lambda d, s=s, a=(host, port): s.sendto(d, a),
                self.signing_key,
            )
            with self.lock:
                self.peers.append(peer)
            threading.Thread(target=self._udp_reader, args=(s, peer), daemon=True).start()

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
            conn.settimeout(2.0)
            with self.lock:
                self._socks.append(conn)
            peer = Peer(f"tcp:{addr[0]}:{addr[1]}", conn.sendall, self.signing_key)
            with self.lock:
                self.peers.append(peer)
            self.inbox.put(("peer_open", peer, b""))
            threading.Thread(target=self._tcp_reader, args=(conn, peer), daemon=True).start()

    def _tcp_reader(self, conn: socket.socket, peer: Peer) -> None:
        # The 2 s timeout bounds a send to a client that stopped reading; a quiet client
        # only times the reader out, which just reads again.
        while not self._closing and peer.alive:
            try:
                data = conn.recv(_RECV)
            except TimeoutError:
                continue
            except OSError:
                break
            if not data:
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

    def _udp_reader(self, s: socket.socket, peer: Peer) -> None:
        while not self._closing:
            try:
                data, _ = s.recvfrom(_RECV)
            except OSError:
                return
            self.inbox.put(("mav", peer, data))

    # ---- sending ------------------------------------------------------------------------

    def send(self, msg, only: Peer | None = None) -> None:
        data = msg.pack(self.enc)
        with self.lock:
            targets = [only] if only is not None else list(self.peers)
        for p in targets:
            p.send(data)
        with self.lock:
            self.peers = [p for p in self.peers if p.alive or p.name.startswith("udp")]

    @property
    def n_clients(self) -> int:
        with self.lock:
            return sum(p.alive for p in self.peers)
