"""pymavlink, imported once for MAVLink 2 (MAVLINK20 must be set before pymavlink loads),
with ArduPilot's dialect (common.xml and ardupilotmega.xml: what both firmwares speak) for
mavutil's connections too: mavutil's own default, "all", loads every dialect pymavlink has
in both versions at import (tens of ms of CPU in every process)."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

__all__ = ["mavlink2", "mavutil", "received", "wanted_frames"]

_READ_BYTES = 65536
_READS_AT_MOST = 64  # a sender faster than the reader: hand back what is there by then
_V1, _V2 = 0xFE, 0xFD  # start bytes
_V2_SIGNED = 0x01  # incompat_flags: a 13-byte signature follows the checksum


def wanted_frames(data: bytes, only: frozenset[int]) -> tuple[bytes, bytes]:
    """(the frames of `data` whose message id is in `only`, the bytes after the last whole
    frame): what a reader needs of a stream, without parsing the rest. The frames are cut by
    their headers' lengths (MAVLink 1 and 2, signed or not); bytes before a start byte are
    dropped, as a parser drops them."""
    keep = []
    i, n = 0, len(data)
    while i < n:
        b0 = data[i]
        if b0 != _V2 and b0 != _V1:
            j2, j1 = data.find(b"\xfd", i), data.find(b"\xfe", i)
            i = min(j for j in (j2, j1, n) if j >= 0)
            continue
        if b0 == _V2:
            if n - i < 10:
                break
            size = 12 + data[i + 1] + (13 if data[i + 2] & _V2_SIGNED else 0)
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        else:
            if n - i < 6:
                break
            size = 8 + data[i + 1]
            msgid = data[i + 5]
        if n - i < size:
            break
        if msgid in only:
            keep.append(data[i : i + size])
        i += size
    return b"".join(keep), data[i:]


def received(conn, only: frozenset[int] | None = None) -> list:
    """Every MAVLink message that has arrived on `conn` (a pymavlink connection whose socket
    does not block), in order, as `recv_match(blocking=False)` would give them one by one:
    the socket read in large pieces and each piece parsed at once. recv_match reads a
    message's bytes in two or three reads of what it needs next, and took 1.7 times the CPU
    of this for a frame's telemetry (five messages; docs/vehicle-loop.md).

    `only`: the message ids wanted; the others' frames are passed over unparsed (an agent
    acts on a few of the dozen streams an autopilot sends: decoding them all was a third of
    its CPU at a tick). A connection read with `only` must be read only so from its first
    read on: the part of a frame a read ended in waits on the connection for the next."""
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
        if only is not None:
            data, conn.tetherlab_rest = wanted_frames(
                getattr(conn, "tetherlab_rest", b"") + data, only
            )
        for msg in conn.mav.parse_buffer(data) or ():
            conn.post_message(msg)
            out.append(msg)
    return out
