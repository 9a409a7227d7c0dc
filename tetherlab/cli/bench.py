"""`bench`: the benchmarks (tetherlab/bench/)."""

from __future__ import annotations

import json
import sys

from .common import (
    UsageError,
)


def _bench_names() -> list[str]:
    from ..bench import NAMES

    return NAMES


def cmd_bench(args) -> int:
    from .. import bench

    if args.name is None:
        for name, desc in bench.describe():
            print(f"{name:10s} {desc}")
        return 0
    if args.name not in bench.NAMES:
        raise UsageError(f"bench {args.name!r}: unknown; known: {', '.join(bench.NAMES)}")
    try:
        figures = bench.run(args.name)
    except (RuntimeError, OSError) as err:  # a process of the bench that failed: say which
        print(f"tetherlab bench {args.name}: failed: {err}", file=sys.stderr)
        return 1
    print(json.dumps(figures))
    return 0


def add_commands(sub) -> None:
    b = sub.add_parser("bench", help="list benchmarks, or run one")
    b.add_argument(
        "name", nargs="?", help="one of: " + ", ".join(_bench_names()) + " (none: list them)"
    )
    b.set_defaults(func=cmd_bench)
