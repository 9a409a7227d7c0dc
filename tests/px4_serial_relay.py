"""A PX4 SITL made to look like a HITL board on a serial link, for the HITL tests:

    python tests/px4_serial_relay.py --sim-port 4563 --mavlink-port 14543 --baud 921600

opens a pseudo-terminal pair and prints `READY {"device": "/dev/pts/N"}` (the pty's slave:
what `--autopilot px4-hitl:` opens). PX4 SITL connects its simulator link to tcp --sim-port
(the relay listens, as the world does) and sends its onboard MAVLink to udp --mavlink-port
(the relay listens, as an agent does). Both go down the one serial line to the world, as a
board's USB carries its HIL messages and its MAVLink together; what the world writes is
split back: the simulator's messages (HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION) to PX4's
TCP link, the rest (the agent's, routed by the world) to PX4's MAVLink port. With
--mavlink-pty, PX4's MAVLink goes to a second pty of its own instead (a board's TELEM2 with a
companion computer on it), named `mavlink_device` on the READY line.

Each direction is throttled to the baud rate's bytes a second (8N1: baud / 10), as a UART
carries them. The simulator's bytes are never dropped; a MAVLink datagram of PX4's that finds
more than a quarter second of bytes queued before it is dropped (a board's MAVLink module
limits its streams to its link's rate: PX4 SITL's onboard link is set for 4 MB/s). Killing
this process is a board that stops: the world reads EIO on the pty.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import socket
import sys
import time
import tty

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as ml  # noqa: E402

SIMULATOR_MESSAGES = {
    ml.MAVLINK_MSG_ID_HIL_SENSOR,
    ml.MAVLINK_MSG_ID_HIL_GPS,
    ml.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
}
BURST_BYTES = 256  # what a direction may send at once ahead of its byte rate
QUEUE_S = 0.25  # PX4's datagrams dropped past this much queued


class Throttle:
    """A byte queue drained at `rate` bytes a second (a token bucket of BURST_BYTES)."""

    def __init__(self, rate: float):
        self.rate = rate
        self.queue = bytearray()
        self.tokens = float(BURST_BYTES)
        self.t = time.monotonic()
        self.dropped = 0

    def take(self) -> bytes:
        now = time.monotonic()
        self.tokens = min(BURST_BYTES, self.tokens + (now - self.t) * self.rate)
        self.t = now
        n = min(len(self.queue), int(self.tokens))
        out = bytes(self.queue[:n])
        del self.queue[:n]
        self.tokens -= n
        return out

    def wait_s(self) -> float | None:
        """Until the next byte may go (None: nothing queued)."""
        if not self.queue:
            return None
        return max(0.0, (1.0 - self.tokens) / self.rate)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sim-port", type=int, required=True)
    ap.add_argument("--mavlink-port", type=int, required=True)
    ap.add_argument("--baud", type=int, default=921600)
    ap.add_argument("--mavlink-pty", action="store_true", help="PX4's MAVLink on a pty of its own")
    args = ap.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    rate = args.baud / 10.0
    master, slave = os.openpty()
    tty.setraw(master)
    listener = socket.create_server(("127.0.0.1", args.sim_port))
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", args.mavlink_port))
    ready = {"device": os.ttyname(slave)}
    telem = None  # the second port's master, with --mavlink-pty
    if args.mavlink_pty:
        telem, telem_slave = os.openpty()
        tty.setraw(telem)
        ready["mavlink_device"] = os.ttyname(telem_slave)
    print("READY " + json.dumps(ready), flush=True)
    to_world, to_board = Throttle(rate), Throttle(rate)
    to_companion = Throttle(rate)  # PX4's MAVLink on the second port
    companion = ml.MAVLink(None)
    companion.robust_parsing = True
    parser = ml.MAVLink(None)
    parser.robust_parsing = True
    sim: socket.socket | None = None
    px4_mavlink = None  # PX4's onboard link's address, from its first datagram
    while True:
        waits = [t.wait_s() for t in (to_world, to_board, to_companion)]
        waits = [w for w in waits if w is not None]
        r, _, _ = select.select(
            [listener, udp, master] + [x for x in (sim, telem) if x is not None],
            [],
            [],
            min(waits, default=0.5),
        )
        if listener in r:
            if sim is not None:
                sim.close()
            sim, _ = listener.accept()
            sim.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if sim is not None and sim in r:
            data = sim.recv(65536)
            if not data:
                sim.close()
                sim = None
            else:
                to_world.queue += data
        if udp in r:
            data, px4_mavlink = udp.recvfrom(65536)
            line = to_companion if telem is not None else to_world
            if len(line.queue) > QUEUE_S * rate:
                line.dropped += 1
            else:
                line.queue += data
        if telem is not None and telem in r:
            for msg in companion.parse_buffer(os.read(telem, 65536)) or []:
                if msg.get_type() != "BAD_DATA" and px4_mavlink is not None:
                    udp.sendto(bytes(msg.get_msgbuf()), px4_mavlink)
        if master in r:
            try:
                to_board.queue += os.read(master, 65536)
            except OSError:  # the world closed its end
                return 0
        out = to_world.take()
        if out:
            os.write(master, out)
        out = to_companion.take()
        if out and telem is not None:
            os.write(telem, out)
        out = to_board.take()
        if out:
            for msg in parser.parse_buffer(out) or []:
                if msg.get_type() == "BAD_DATA":
                    continue
                raw = bytes(msg.get_msgbuf())
                if msg.get_msgId() in SIMULATOR_MESSAGES:
                    if sim is not None:
                        sim.sendall(raw)
                elif px4_mavlink is not None:
                    udp.sendto(raw, px4_mavlink)


if __name__ == "__main__":
    sys.exit(main())
