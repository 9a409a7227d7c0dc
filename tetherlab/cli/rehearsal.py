"""`run`, `report`, `compare`, `sitl`: a whole rehearsal, its report, two runs side by side,
the world with every autopilot and no agents."""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
from pathlib import Path

from ..runtime.serve import announce
from ..runtime.signals import on_signals
from ..scenario import load_config, parse_faults, parse_overrides, set_args
from .common import (
    UsageError,
    _add_instance,
    _add_set,
)


def cmd_run(args) -> int:
    from ..backends import parse_autopilot
    from ..gcs.rehearsal import Progress, default_out, rehearse, resolve
    from ..gcs.report import build_report

    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration {args.duration}: must be positive")
    _needs_view(args)
    sets = _instance_sets(args, parse_overrides(args.set))
    if args.fault:
        sets = with_faults(load_config(args.config, sets), sets, args.fault)
    autopilot = parse_autopilot(
        args.autopilot, load_config(args.config, sets).n_uavs, args.write_params
    )
    cfg = resolve(
        args.config,
        mode=args.mode,
        seed=args.seed,
        track_s=args.duration,
        controller=args.controller,
        sets=sets,
        autopilot=autopilot,
    )
    out = Path(args.out) if args.out else default_out(cfg)
    claim_run_dir(out, args.force)
    # A signal once the processes are stopped (a second Ctrl-C, a service manager's stop)
    # ends the command at once; the launcher has its own while the run goes on (it takes
    # one that came before), and puts these back at its end, before run.json says how the
    # run went: one then waits for that
    ran: list[dict] = []
    waiting: list[int] = []

    def on_signal(signum, _frame) -> None:
        if ran:
            _stop_reporting(out, ran[0], signum)
        waiting.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    try:
        view = (args.view_web_port, args.view_grpc_port) if args.view else None
        info = rehearse(cfg, out, Progress(), autopilot, pending=waiting, view=view)
    except OSError as err:  # the run directory cannot be written (a full disk): nothing ran
        print(f"tetherlab run: {out}: {err}", file=sys.stderr)
        return 1
    ran.append(info)
    if waiting:
        _stop_reporting(out, info, waiting[0])
    interrupted = bool(info.get("interrupted"))
    # after a signal the plots (a minute on a loaded machine) are left to `tetherlab report`
    plots = not args.no_plots and not interrupted
    no_report = None
    # how the launcher saw it end, kept apart from the verdict that replaces `status`: a
    # report made again later (`tetherlab report`) judges from this, not from its own verdict
    info["launcher"] = {"status": info["status"], "reason": info.get("reason")}
    try:
        report = build_report(out, plots=plots)
        # the verdict, from the recorded run's invariants as well (tetherlab.gcs.verdict)
        info["status"], info["reason"] = report["status"], report["reason"]
    except Exception as err:  # noqa: BLE001 - the run's data stays; say why no report
        report, no_report = None, f"{type(err).__name__}: {err}"
        if info["status"] == "completed":
            info["status"], info["reason"] = "failed", f"no report: {no_report}"
    _write_run_json(out, info)
    if interrupted and not args.no_plots:
        print(
            f"tetherlab run: plots skipped (interrupted): `tetherlab report {out}` makes them",
            file=sys.stderr,
        )
    if info["status"] != "completed":  # the cause first; a missing report follows from it
        print(f"tetherlab run: {info['status']}: {info['reason']}", file=sys.stderr)
    if no_report:
        print(f"tetherlab run: no report from {out}: {no_report}", file=sys.stderr)
    if report is not None:
        print(_report_lines(report))
        print(f"report: {out / 'report.md'}")
    return 0 if info["status"] == "completed" else 1


def _write_run_json(out: Path, info: dict) -> None:
    from ..runtime.files import write_atomic

    try:
        write_atomic(out / "run.json", json.dumps(info, indent=1) + "\n")
    except OSError as err:  # a full disk: the launcher's run.json stays
        print(f"tetherlab run: run.json not updated: {err}", file=sys.stderr)


def _stop_reporting(out: Path, info: dict, signum: int) -> None:
    """A signal while the report is made: run.json says so, and the command ends now."""
    name = signal.Signals(signum).name
    if info["status"] == "completed":  # its invariants were not judged
        info = {
            **info,
            "status": "failed",
            "reason": f"interrupted ({name}) while the report was made: no verdict; "
            f"`tetherlab report {out}` judges the run",
        }
    _write_run_json(out, info)
    print(
        f"\ntetherlab run: {name}: stopped; `tetherlab report {out}` makes the report",
        file=sys.stderr,
        flush=True,
    )
    os._exit(128 + signum)


def with_faults(cfg, sets: dict, items: list[str]) -> dict:
    """The overrides with `--fault` items added to the scenario's own [[faults]]."""
    own = [f.model_dump(exclude_defaults=True) for f in cfg.scenario.faults]
    return {**sets, "faults": own + parse_faults(items)}


def _instance_sets(args, sets: dict) -> dict:
    """The command line's overrides with those of `--instance K` (config.instance_overrides)."""
    from ..scenario import instance_overrides

    if not getattr(args, "instance", None):
        return sets
    return {**sets, **instance_overrides(load_config(args.config, sets), args.instance)}


def _is_run_dir(d: Path) -> bool:
    """A directory `tetherlab run` wrote: its run.json, written at the start, says which
    scenario and how the run stands. (A config.json alone is anyone's.)"""
    try:
        info = json.loads((d / "run.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(info, dict) and {"scenario", "status"} <= info.keys()


def claim_run_dir(out: Path, force: bool = False) -> None:
    """A run goes into a new or empty directory. One that holds a run already is replaced
    only with `force` (a run's files mixed with another's would be read as one run); one that
    holds anything else is never written into."""
    if not out.exists():
        return
    if not out.is_dir():
        raise UsageError(f"--out {out}: a file, not a directory")
    if not any(out.iterdir()):
        return
    if not _is_run_dir(out):
        raise UsageError(f"--out {out}: not empty and not a run directory; give a new one")
    if not force:
        raise UsageError(f"--out {out}: holds a run already; --force replaces it")
    shutil.rmtree(out)


def _report_lines(r: dict) -> str:
    from ..gcs.report import health_line

    def m(x, unit="m", digits=4):  # a run that ended before the window has no figures
        return "n/a" if x is None else f"{x:.{digits}f} {unit}"

    w0, w1 = r["window_s"]
    lines = [f"{r['scenario']} ({r['mode']}, seed {r['seed']}): window [{w0:.1f}, {w1:.1f}] s"]
    for u in r["uavs"]:
        lines.append(
            f"  UAV {u['id']}: mean {m(u['mean_error_m'])}, std {m(u['std_error_m'])}, "
            f"max {m(u['max_error_m'])}, max thrust {m(u['max_thrust_n'], 'N', 2)}"
        )
    p = r.get("payload")
    if p:
        lines.append(
            f"  payload: mean {m(p['mean_error_m'])}, std {m(p['std_error_m'])}, "
            f"max {m(p['max_error_m'])} (UWB mean {m(p['uwb']['mean_error_m'])})"
        )
    lines.append(f"  {health_line(r.get('health'))}")
    return "\n".join(lines)


def cmd_report(args) -> int:
    from ..gcs.report import build_report

    out = Path(args.dir)
    if not (out / "config.json").is_file():
        raise UsageError(f"{out}: not a run directory (no config.json)")
    print(_report_lines(build_report(out)))
    print(f"report: {out / 'report.md'}")
    return 0


def cmd_compare(args) -> int:
    from ..gcs.report import compare_table, load_report

    a, b = Path(args.a), Path(args.b)
    sweeps = [(d / "sweep.json").is_file() for d in (a, b)]
    if any(sweeps):
        return _compare_sweeps(args, a, b, sweeps)
    for d in (a, b):
        if not (d / "config.json").is_file():
            raise UsageError(f"{d}: not a run directory (no config.json) nor a sweep's")
    ra, rb = load_report(a), load_report(b)
    if ra["scenario"] != rb["scenario"] or len(ra["uavs"]) != len(rb["uavs"]):
        msg = (
            f"{a} is {ra['scenario']} with {len(ra['uavs'])} UAV(s), {b} is {rb['scenario']} "
            f"with {len(rb['uavs'])}"
        )
        if not args.force:
            raise UsageError(f"not the same scenario: {msg}; --force compares them anyway")
        print(f"tetherlab compare: warning: {msg}", file=sys.stderr)
    print(compare_table(ra, rb, *_run_names(a, b), args.format, args.unit))
    return 0


def _compare_sweeps(args, a: Path, b: Path, sweeps: list[bool]) -> int:
    from ..sweep.compare import SweepCompareError, compare_sweeps, compare_text

    if not all(sweeps):
        run, sweep = (a, b) if sweeps[1] else (b, a)
        raise UsageError(f"{sweep} is a sweep and {run} is not: compare two runs or two sweeps")
    if args.format == "csv" or args.unit != "m":
        raise UsageError("two sweeps compare as text, markdown or json, in mm (--unit, csv: runs)")
    data = []
    for d in (a, b):
        try:
            data.append(json.loads((d / "sweep.json").read_text()))
        except ValueError as err:
            raise UsageError(f"{d / 'sweep.json'}: not JSON ({err})") from None
    configs = [Path(x["sweep"]["config"]).name for x in data]
    if configs[0] != configs[1]:
        msg = f"{a} swept {configs[0]}, {b} swept {configs[1]}"
        if not args.force:
            raise UsageError(f"not the same scenario: {msg}; --force compares them anyway")
        print(f"tetherlab compare: warning: {msg}", file=sys.stderr)
    try:
        comp = compare_sweeps(*data)
    except SweepCompareError as err:
        raise UsageError(f"{a} and {b}: {err}") from None
    print(compare_text(comp, *_run_names(a, b), args.format), end="")
    return 0


def _run_names(a: Path, b: Path) -> tuple[str, str]:
    """Two runs' names for a table: their directories' names, with as many parents as
    tell them apart (a sweep's runs are all seed-<s>)."""
    pa, pb = a.resolve().parts, b.resolve().parts
    for k in range(1, max(len(pa), len(pb)) + 1):
        na, nb = "/".join(pa[-k:]), "/".join(pb[-k:])
        if na != nb:
            return na, nb
    return "A", "B"  # the same directory twice


def cmd_sitl(args) -> int:
    from ..autopilot.params import scenario_params
    from ..runtime.launcher import ProcessGroup, tetherlab_argv

    _needs_view(args)
    over = _instance_sets(args, parse_overrides(args.set))
    if args.out:  # like sim_vehicle.py --out: UAV I's telemetry to each, port + 10 (I - 1)
        bad = [o for o in args.out if not o.startswith("udp:") or ":" not in o[4:]]
        if bad:
            raise UsageError(f"--out {bad[0]!r}: expected udp:HOST:PORT")
        over["autopilot.udp_out"] = [o[4:] for o in args.out]
    cfg = load_config(args.config, over)
    scenario_params(cfg)  # before any process starts
    run = args.run or cfg.scenario.bus.run
    if args.speedup <= 0:
        raise UsageError(
            f"--speedup {args.speedup}: must be positive (sim seconds per wall second)"
        )
    if args.duration <= 0:
        raise UsageError(f"--duration {args.duration}: must be positive")
    sets = set_args(over)  # the children's too
    group = ProcessGroup(Path(args.logs) if args.logs else None)
    on_signals(lambda _signum: group.stopping.set())
    if args.dialect:
        sets += ["--set", f"autopilot.dialect={json.dumps(args.dialect)}"]
    # the world steps every UAV's built-in autopilot in its own process (autopilot/host.py)
    world_argv = ["world", args.config, *sets, "--realtime", "--run", run]
    world_argv += ["--duration", args.duration, "--speedup", args.speedup]
    world_argv += ["--driver", "hosted:all"]
    try:
        world = group.start("world", tetherlab_argv(*world_argv))
        uavs = group.wait_ready(world)["autopilots"]
        for info in uavs:
            outs = "".join(f", out {u}" for u in info.get("udp_out") or [])
            print(
                f"UAV {info['uav']}: MAVLink {info['mavlink']}{outs} (system id "
                f"{info['sysid']}, {info['dialect']})",
                flush=True,
            )
        if args.view:
            from ..view.launch import start_view

            ports = (args.view_web_port, args.view_grpc_port)
            start_view(group, [args.config, *sets], cfg.scenario.bus.world_endpoint, run, ports)
        announce("READY", {"run": run, "uavs": uavs})
        ended = group.first_exit()
        if ended is None:  # Ctrl-C or SIGTERM: the way to end it
            return 0
        if ended is world and ended.proc.returncode == 0:
            print(f"tetherlab sitl: the world ran its {args.duration} s", file=sys.stderr)
            return 0
        # any other exit leaves vehicles without physics or without a controller: say so
        print(f"tetherlab sitl: {group.describe_exit(ended)}", file=sys.stderr)
        return 1
    except RuntimeError as err:
        print(f"tetherlab sitl: {err}", file=sys.stderr)
        return 0 if group.stopping.is_set() else 1
    finally:
        group.stop_all()


def _add_view(p) -> None:
    p.add_argument(
        "--view",
        action="store_true",
        help="follow the run in Rerun's web viewer, served on this machine (docs/view.md)",
    )
    p.add_argument("--view-web-port", type=int, default=9090, metavar="PORT")
    p.add_argument("--view-grpc-port", type=int, default=9876, metavar="PORT")


def _needs_view(args) -> None:
    if args.view:
        import importlib.util

        if importlib.util.find_spec("rerun") is None:
            raise UsageError("--view: rerun is not installed (pip install -e '.[view]')")


def add_commands(sub) -> None:
    r = sub.add_parser("run", help="rehearse a scenario: every process, the mission, the report")
    r.add_argument("config")
    _add_set(r)
    r.add_argument("--out", metavar="DIR", help="run directory (default: runs/<name>-<time>)")
    r.add_argument(
        "--force",
        action="store_true",
        help="replace the run in --out (only a directory a run wrote)",
    )
    rmode = r.add_mutually_exclusive_group()
    rmode.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep")
    rmode.add_argument("--realtime", dest="mode", action="store_const", const="realtime")
    r.add_argument("--seed", type=int)
    r.add_argument(
        "--duration", type=float, metavar="S", help="tracking time (default: [mission] track_s)"
    )
    r.add_argument("--controller", choices=["eso", "pid"])
    r.add_argument(
        "--autopilot",
        metavar="KIND",
        help="builtin (default); ardupilot:PATH (an arducopter SITL binary, one per UAV); "
        "px4:BUILD (a px4_sitl_default build, one PX4 SITL per UAV); "
        "px4-hitl:DEVICE[@BAUD],... (PX4 boards in HITL on serial links, one per UAV; "
        "--realtime only: docs/hitl.md); "
        "mavlink:URL,... (autopilots already running, one per UAV; no world)",
    )
    r.add_argument(
        "--write-params",
        action="store_true",
        help="mavlink: set the GUIDED parameters an ArduCopter needs to track "
        "(tetherlab/profiles/ardupilot/guided.parm) instead of refusing to fly it; "
        "px4-hitl: set the board parameters that differ from the run's board<I>.params "
        "(those PX4 takes at boot are only named)",
    )
    r.add_argument(
        "--no-plots",
        action="store_true",
        help="write the report without its figures (a sweep of seeds; `report DIR` makes "
        "them later)",
    )
    r.add_argument(
        "--fault",
        action="append",
        metavar="KIND:KEY=VALUE,...",
        help="inject a fault as a [[faults]] entry does (docs/faults.md), e.g. "
        "--fault link_down:uav=2,at_s=5,duration_s=3",
    )
    _add_instance(r)
    _add_view(r)
    r.set_defaults(func=cmd_run)

    rp = sub.add_parser("report", help="rebuild a run's report from its recorded data")
    rp.add_argument("dir", help="a run directory (tetherlab run --out): report.md, plots/")
    rp.set_defaults(func=cmd_report)

    c = sub.add_parser(
        "compare", help="Table 2 of two runs, or of two sweeps, side by side (↓: A is better)"
    )
    c.add_argument("a", metavar="DIR_A", help="a run directory (tetherlab run --out) or a sweep's")
    c.add_argument("b", metavar="DIR_B", help="the run (or sweep) to compare it with")
    c.add_argument("--format", choices=["text", "markdown", "csv", "json"], default="text")
    c.add_argument("--unit", choices=["m", "cm"], default="m", help="cm: Table 2's unit")
    c.add_argument("--force", action="store_true", help="compare runs of different scenarios")
    c.set_defaults(func=cmd_compare)

    si = sub.add_parser("sitl", help="world + every UAV's autopilot in realtime, no agents")
    si.add_argument("config")
    _add_set(si)
    si.add_argument("--run")
    si.add_argument("--dialect", choices=["ardupilot", "px4"])
    si.add_argument("--speedup", type=float, default=1.0)
    si.add_argument("--duration", type=float, default=3600.0, metavar="S")
    si.add_argument("--logs", metavar="DIR", help="write each process's output here")
    _add_view(si)
    si.add_argument(
        "--out",
        action="append",
        metavar="udp:HOST:PORT",
        help="also send each UAV's MAVLink to HOST:PORT + 10 (I - 1) (repeatable)",
    )
    _add_instance(si)
    si.set_defaults(func=cmd_sitl)
