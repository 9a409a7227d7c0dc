"""What the world records with `--record DIR`: truth.csv (the true state, a row per output
step, records.truth_columns' order; its text made by a process of its own, truth_file.py),
world_events.jsonl (its events as it sends them) and world_summary.json (its summary so
far, written whole each second and at the end). A kill -9 loses at most the last second;
a stop of any kind leaves all three."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

from ..bus.records import truth_columns
from ..runtime.files import write_atomic

_STEP = struct.Struct("=q")  # a row's step before its values; native, as tobytes() is


class WorldRecord:
    def __init__(self, record_dir: Path, n_uavs: int, rate_hz: int):
        self.dir = record_dir
        record_dir.mkdir(parents=True, exist_ok=True)
        header = truth_columns(n_uavs)
        path = record_dir / "truth.csv"
        path.write_text(",".join(header) + "\n")
        # the rows' text is made by a process of their own (truth_file.py), in its own
        # session: a Ctrl-C or a stop for the world's group does not cut it off
        self._writer = subprocess.Popen(
            [sys.executable, "-P", "-m", "tetherlab.world.truth_file", str(path)]
            + [str(rate_hz), str(len(header) - 2)],
            stdin=subprocess.PIPE,
            start_new_session=True,
        )
        self.truth = self._writer.stdin  # buffered: a write to the pipe a few rows
        self.events = open(record_dir / "world_events.jsonl", "w")  # noqa: SIM115 - close()

    def truth_row(self, step: int, values) -> None:
        """`values`: messages.Truth.values() of the step (float64)."""
        try:
            self.truth.write(_STEP.pack(step))
            self.truth.write(values.tobytes())
        except BrokenPipeError:
            raise self._writer_gone() from None

    def _writer_gone(self) -> RuntimeError:
        code = self._writer.wait()
        return RuntimeError(
            f"{self.dir / 'truth.csv'}: its writer exited with code {code}: rows are missing"
        )

    def event(self, line: str) -> None:
        self.events.write(line + "\n")

    def flush(self, summary: dict) -> None:
        try:
            self.truth.flush()
        except BrokenPipeError:
            raise self._writer_gone() from None
        self.events.flush()
        self._summary(summary)

    def close(self, summary: dict) -> None:
        """Every row written (the writer ends at the end of its input), then the summary."""
        try:
            self.truth.close()
        except BrokenPipeError:
            pass  # the writer is gone: its exit code says why
        self.events.close()
        self._summary(summary)
        if self._writer.wait() != 0:
            raise self._writer_gone()

    def _summary(self, summary: dict) -> None:
        write_atomic(self.dir / "world_summary.json", json.dumps(summary, indent=1) + "\n")
