"""truth.csv's rows written by a process of their own (`python -m tetherlab.world.truth_file
PATH RATE_HZ WIDTH`), off the world's thread: formatting a row (61 values at N = 3 with
"%.10g") took about 30 µs of the world's loop, 6 % of a rehearsal's. The world sends each
row as its step (int64) and WIDTH float64 values, in the machine's byte order, on this
process's stdin (world/record.py); this appends it to PATH as text, the world's own format,
and ends at the end of its input, however the world ended (a kill -9 too): what reached the
pipe is written. It flushes twice a second and at the end."""

from __future__ import annotations

import os
import signal
import struct
import sys
import time

FLUSH_S = 0.5


def row_format(width: int) -> str:
    """A truth row as text: t_s, step and the values, each with ten significant digits."""
    return ",".join(["%.10g"] * (width + 2)) + "\n"


def write_rows(fd: int, out, rate_hz: int, width: int) -> int:
    """Rows read from `fd` until its end, to the text file `out`. Returns the bytes of a
    last row the input cut short (0: none)."""
    row = struct.Struct(f"=q{width}d")  # native: the world's tobytes(), on this machine
    fmt = row_format(width)
    pending = b""
    flushed = time.monotonic()
    while chunk := os.read(fd, 1 << 16):
        pending += chunk
        whole = len(pending) - len(pending) % row.size
        for step, *values in row.iter_unpack(pending[:whole]):
            out.write(fmt % (step / rate_hz, step, *values))
        pending = pending[whole:]
        now = time.monotonic()
        if now - flushed >= FLUSH_S:
            out.flush()
            flushed = now
    out.flush()
    return len(pending)


def main(argv: list[str]) -> int:
    # the world ends this process by ending its input: a Ctrl-C or a stop for the world
    # must not cut off the rows still on their way
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    path, rate_hz, width = argv[1], int(argv[2]), int(argv[3])
    with open(path, "a", newline="") as out:
        cut = write_rows(sys.stdin.buffer.fileno(), out, rate_hz, width)
    if cut:
        print(f"{path}: the last row was cut short ({cut} bytes): not written", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
