"""pymavlink, imported once for MAVLink 2 (MAVLINK20 must be set before pymavlink loads)."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

__all__ = ["mavlink2", "mavutil", "received"]

_READ_BYTES = 65536
_READS_AT_MOST = 64  # a sender faster than the reader: hand back what is there by then


def received(conn) -> list:
    """Every MAVLink message that has arrived on `conn` (a pymavlink connection whose socket
    does not block), in order, as `recv_match(blocking=False)` would give them one by one:
    the socket read in large pieces and each piece parsed at once. recv_match reads a
    message's bytes in two or three reads of what it needs next, and took 1.7 times the CPU
    of this for a frame's telemetry (five messages; docs/vehicle-loop.md)."""
    # what an earlier recv_match left in the parser (the rest of a datagram: recv_match
    # hands out one message a read)
    out: list = conn.mav.parse_buffer(b"") or []
    for msg in out:
        conn.post_message(msg)
    for _ in range(_READS_AT_MOST):
        try:
            data = conn.recv(_READ_BYTES)
        except OSError:
            if out:  # what came before the error first; the error again at the next read
                return out
            raise
        if not data:
            break
        if conn.first_byte:
            conn.auto_mavlink_version(data)
        for msg in conn.mav.parse_buffer(data) or ():
            conn.post_message(msg)
            out.append(msg)
    return out
