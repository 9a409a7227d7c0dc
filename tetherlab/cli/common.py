"""What every command group shares: the usage error, the scenario as the command line gives it,
a process body in the foreground."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from ..runtime.serve import announce
from ..scenario import ConfigError, load_config, parse_overrides


class UsageError(Exception):
    """Bad command-line input; str() names the option and the value."""


def _floats(option: str, text: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise UsageError(f"{option} {text!r}: expected comma-separated numbers") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise UsageError(f"{option} {text!r}: expected finite comma-separated numbers")
    return vals


def _json_num(v: float):
    return None if not math.isfinite(v) else v


def _with_overrides(cfg, args):
    """Command-line overrides of the scenario, applied to a validated copy."""
    return cfg.with_every_uav_holding() if getattr(args, "script", None) == "hold" else cfg


def _where(err: Exception) -> str:
    """Where in tetherlab an unexpected error was raised (the innermost of its frames): one
    line that a bug report can start from, instead of a traceback."""
    import traceback

    package = Path(__file__).resolve().parent
    ours = []
    for f in traceback.extract_tb(err.__traceback__):
        path = Path(f.filename).resolve()
        if path.is_relative_to(package):
            ours.append((path.relative_to(package.parent), f))
    if not ours:
        return ""
    path, f = ours[-1]
    return f" (at {path}:{f.lineno}, {f.name})"


def _serve(name: str, make) -> int:
    """Build a process body and serve it (tetherlab.runtime.serve); its summary as a SUMMARY line,
    or why it stopped (exit 1). Bad input still ends with exit 2 in main()."""
    from ..runtime.serve import serve

    body = None
    try:
        body = make()
        summary = serve(body)
    except (ConfigError, UsageError):
        raise
    except Exception as err:  # noqa: BLE001 - say why the process stopped, no traceback
        print(
            f"tetherlab {name}: stopped: {type(err).__name__}: {err}{_where(err)}", file=sys.stderr
        )
        # what it did until then (a world stopped by a board that stopped answering): its
        # figures belong in the run's record all the same
        last = getattr(body, "last_summary", None)
        if last is not None:
            announce("SUMMARY", last)
        return 1
    announce("SUMMARY", summary)
    return 0


def _load(args):
    """The scenario of args.config with its --set overrides."""
    return load_config(args.config, parse_overrides(getattr(args, "set", None)))


def _uav_config(args):
    cfg = _load(args)
    if not 1 <= args.id <= cfg.n_uavs:
        raise UsageError(f"--id {args.id}: the scenario has UAVs 1..{cfg.n_uavs}")
    return cfg


def _links(args) -> dict:
    return {"run": args.run, "endpoint": args.endpoint, "router": args.router}


def _backend(kind: str):
    from .. import backends

    try:
        return backends.get(kind)
    except ConfigError as err:
        raise UsageError(f"--backend {kind}: {err}") from None


def _uav_list(text: str | None, n: int, flag: str) -> list[int]:
    """UAV ids from "1,3" or "all"; an error names the flag and the value that is wrong."""
    if not text:
        return []
    if text == "all":
        return list(range(1, n + 1))
    try:
        uavs = [int(x) for x in text.split(",")]
    except ValueError:
        raise UsageError(f"{flag} {text!r}: expected UAV ids like 1,2,3 or 'all'") from None
    bad = [u for u in uavs if not 1 <= u <= n]
    if bad:
        raise UsageError(f"{flag} {text!r}: UAV(s) {bad} not in the scenario's 1..{n}")
    return uavs


def _add_set(p) -> None:
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a scenario key (TOML value), e.g. --set world.control_rate_hz=400",
    )


def _add_instance(p) -> None:
    p.add_argument(
        "--instance",
        type=int,
        metavar="K",
        help="run K of several on one machine (0..7, like sim_vehicle.py -I): Zenoh endpoint "
        "port + K, MAVLink and ArduPilot SITL ports moved by 200 K (20 UAV slots of 10)",
    )
