"""Benchmarks: each module has DESCRIPTION and run(), which prints progress and returns the
figures; `tetherlab bench NAME` prints them as one JSON object on its last line."""

from __future__ import annotations

import importlib


class BenchFailed(RuntimeError):
    """A benchmark whose run, or a process of it, failed: str() says which and why."""


NAMES = ["margin", "plan", "physics", "mavlink", "rehearsal", "fuzz", "multihost"]


def describe() -> list[tuple[str, str]]:
    return [(n, importlib.import_module(f"{__name__}.{n}").DESCRIPTION) for n in NAMES]


def run(name: str) -> dict:
    if name not in NAMES:
        raise KeyError(name)
    return importlib.import_module(f"{__name__}.{name}").run()
