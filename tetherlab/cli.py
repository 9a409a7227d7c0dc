"""The `tetherlab` command: one subcommand per tool, each a thin wrapper over a library call."""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import sys
from pathlib import Path

import numpy as np

from . import __version__
from .config import (
    ConfigError,
    load_config,
    name_problem,
    parse_faults,
    parse_overrides,
    set_args,
)
from .model.tension import GRAVITY_M_S2
from .runtime.serve import announce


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


# ---- margin -------------------------------------------------------------------------------


def cmd_margin(args) -> int:
    from .model.formation import analyze_formation, planar_tether_directions, tether_directions

    incl = _floats("--incl", args.incl)
    n = len(incl)
    if args.uav_mass <= 0:
        raise UsageError(f"--uav-mass {args.uav_mass}: must be positive")
    if args.payload_mass <= 0:
        raise UsageError(f"--payload-mass {args.payload_mass}: must be positive")
    if args.tension_min < 0:
        raise UsageError(f"--tension-min {args.tension_min}: must not be negative")
    if args.disturbance is not None and args.disturbance < 0:
        raise UsageError(f"--disturbance {args.disturbance}: must not be negative")
    hover = args.uav_mass * GRAVITY_M_S2
    if args.thrust_max <= hover:
        raise UsageError(
            f"--thrust-max {args.thrust_max}: below the hover thrust m g = {hover:.3f} N"
        )
    accel = np.zeros(3) if args.accel is None else np.array(_floats("--accel", args.accel))
    if accel.shape != (3,):
        raise UsageError(f"--accel {args.accel!r}: expected AX,AY,AZ")
    if args.planar:
        if args.azim is not None:
            raise UsageError("--azim is not used with --planar (inclinations are signed)")
        if accel[1] != 0.0:
            raise UsageError(f"--accel {args.accel!r}: the planar task space has no y")
        if any(abs(v) >= 90 for v in incl):
            raise UsageError(f"--incl {args.incl!r}: each must be within (-90, 90) degrees")
        q = planar_tether_directions(np.radians(incl))
        azim = None
    else:
        if any(v < 0 or v >= 90 for v in incl):
            raise UsageError(f"--incl {args.incl!r}: each must be in [0, 90) degrees")
        azim = (
            [360.0 * i / n for i in range(n)] if args.azim is None else _floats("--azim", args.azim)
        )
        if len(azim) != n:
            raise UsageError(f"--azim {args.azim!r}: {len(azim)} values for {n} inclinations")
        q = tether_directions(np.radians(incl), np.radians(azim))
    fa = analyze_formation(
        q,
        args.uav_mass,
        args.thrust_max,
        args.payload_mass,
        args.tension_min,
        accel_m_s2=accel,
        disturbance_bound_m_s2=args.disturbance,
        planar=args.planar,
    )
    result = {
        "n": n,
        "task_space": "planar-xz" if args.planar else "3d",
        "inclination_deg": incl,
        "azimuth_deg": azim,
        "t_min": fa.tension_min_n.tolist(),
        "t_max": [_json_num(v) for v in fa.tension_max_n.tolist()],
        "tension_model": "eq12-worst-case" if args.disturbance is not None else "eq7",
        "wrench_point": fa.wrench_point_n.tolist(),
        "capacity_margin": _json_num(fa.capacity_margin_n),
        "max_payload_accel": fa.max_payload_accel_m_s2,
        "facets": fa.n_facets,
        "feasible": fa.feasible,
        "reason": fa.reason,
    }
    # infeasible is an answer, but not a formation to fly: exit 1 and say why
    why = fa.reason or f"capacity margin {fa.capacity_margin_n:.4f} N < 0"
    if args.json:
        print(json.dumps(result))
        return 0 if fa.feasible else 1
    model = "eq. 12 (worst-case disturbance)" if args.disturbance is not None else "eq. 7"
    print(f"{n} tether(s), {'planar x-z' if args.planar else '3-D'} task space, T_max by {model}")
    print("  i   incl deg   azim deg   T_min N   T_max N")
    for i in range(n):
        az = "-" if azim is None else f"{azim[i]:.2f}"
        print(
            f"{i + 1:3d} {incl[i]:10.2f} {az:>10} {fa.tension_min_n[i]:9.3f} "
            f"{fa.tension_max_n[i]:9.3f}"
        )
    print(f"wrench point m_p (r̈_p - g): {np.round(fa.wrench_point_n, 4).tolist()} N")
    if fa.reason:
        print(f"wrench set: {fa.reason}")
    else:
        print(f"wrench set: {fa.n_facets} facets")
    print(
        f"capacity margin γ: {fa.capacity_margin_n:.4f} N "
        f"({'feasible' if fa.feasible else 'NOT feasible'})"
    )
    print(f"max payload acceleration in every direction: {fa.max_payload_accel_m_s2:.4f} m/s²")
    if not fa.feasible:
        print(f"tetherlab margin: not feasible: {why}", file=sys.stderr)
        return 1
    return 0


# ---- plan / analyze ----


def _needs_payload(cfg, what: str):
    if cfg.payload is None:
        raise ConfigError(
            f"{cfg.path}: key 'payload.profile' = 'none': no payload, nothing to {what}"
        )
    return cfg


def cmd_plan(args) -> int:
    from .model.planner import PlanInfeasible
    from .plan_files import write_plan
    from .scenario import plan_scenario

    cfg = _needs_payload(_load(args), "plan")
    try:
        plan = plan_scenario(cfg)
    except PlanInfeasible as err:
        print(f"tetherlab plan: {args.config}: infeasible at {err}", file=sys.stderr)
        return 1
    files = write_plan(plan, Path(args.out), cfg.scenario.name)
    print(
        f"{plan.t_s.size} samples, tensions {plan.tension_n.min():.3f}..."
        f"{plan.tension_n.max():.3f} N, largest thrust {plan.thrust_n.max():.3f} N"
    )
    for f in files:
        print(f"wrote {f}")
    return 0


def cmd_certs(args) -> int:
    """A CA and a certificate per role for a secured bus ([bus] certs_dir)."""
    from .bus.access import ROUTER, roles_for
    from .bus.certs import CertsError, default_ca_key, make_certs

    out = Path(args.dir)
    if out.exists() and not out.is_dir():
        raise UsageError(f"tetherlab certs: {out} is not a directory")
    if args.uavs < 1:
        raise UsageError(f"--uavs {args.uavs}: a run flies at least one UAV")
    # a directory made for more UAVs keeps their keys: certificates no run of N needs
    beyond = sorted(
        f.name
        for f in (out.glob("*") if out.is_dir() else [])
        if f.suffix in (".pem", ".key")
        and any(
            f.stem.startswith(k)
            and f.stem[len(k) :].isdigit()
            and int(f.stem[len(k) :]) > args.uavs
            for k in ("agent", "autopilot")
        )
    )
    if beyond:
        raise UsageError(
            f"tetherlab certs: {out} holds certificates of UAVs beyond --uavs {args.uavs} "
            f"({', '.join(beyond[:4])}{', ...' if len(beyond) > 4 else ''}): remove them, "
            "or use a directory of its own for this UAV count"
        )
    hosts = args.host or ["127.0.0.1", "localhost"]
    ca_key = Path(args.ca_key) if args.ca_key else default_ca_key(out)
    try:
        written = make_certs(out, roles_for(args.uavs) + [ROUTER], hosts, ca_key=ca_key)
    except CertsError as err:
        raise UsageError(str(err)) from None
    reused = "" if ca_key in written else " (signed by the CA already there)"
    print(
        f"{out}: {len(written)} files for roles world, gcs, observer, agent1..{args.uavs}, "
        f"autopilot1..{args.uavs}, {ROUTER}{reused}, valid for {', '.join(hosts)}. "
        f"The CA's key is {ca_key}, outside {out}: keep it (and each role's .key) private, "
        "off the run's hosts. Use: [bus] certs_dir and tls/HOST:PORT endpoints"
    )
    return 0


def cmd_ardupilot_params(args) -> int:
    """The ArduCopter defaults of the scenario's UAVs (backends/ardupilot/sitl.sitl_argv
    writes the same for `run`): for SITLs started elsewhere, in containers or on other
    hosts."""
    from .backends.ardupilot.params import defaults_text
    from .backends.ardupilot.sitl import ardupilot_params

    cfg = _load(args)
    text = defaults_text(ardupilot_params(cfg))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


def cmd_check(args) -> int:
    """Everything `run` checks before it starts a process, and the plan the agents will fly
    (the tracked part of it), with no process started: 0 good, 1 infeasible, 2 refused."""
    from .agents.reference import reference_for
    from .gcs.rehearsal import resolve
    from .model.planner import PlanInfeasible

    cfg = resolve(args.config, track_s=args.duration, sets=parse_overrides(args.set))
    sc = cfg.scenario
    ms = sc.mission
    print(
        f"{cfg.path}: {sc.name}, {cfg.n_uavs} UAV(s) of {cfg.uav.mass_kg} kg, "
        f"{sc.world.mode}, tracking {ms.track_s:g} s from {ms.track_at_s:g} s"
    )
    if sc.uav_trajectories is not None or sc.trajectory is None:
        print("no payload plan: each UAV flies the trajectory the scenario gives")
        return 0
    try:
        plan = reference_for(cfg, 1).plan  # what every agent plans, to its last sample
    except PlanInfeasible as err:
        print(f"tetherlab check: {cfg.path}: the plan is infeasible at {err}", file=sys.stderr)
        return 1
    print(
        f"plan: {plan.t_s.size} samples, tensions {plan.tension_n.min():.3f}..."
        f"{plan.tension_n.max():.3f} N, largest thrust {plan.thrust_n.max():.3f} N of "
        f"{cfg.uav.thrust_max_n:g} N"
    )
    return 0


def cmd_analyze(args) -> int:
    from .analysis.report import run_analysis

    cfg = _needs_payload(_load(args), "analyze")
    out = Path(args.out)
    summary = run_analysis(cfg, out)
    print(f"wrote {out / 'summary.md'} and {len(list(out.glob('*.png')))} figures")
    plan = summary["plan"]
    if plan["feasible"]:
        print(
            f"plan: feasible, smallest capacity margin {plan['min_capacity_margin_n']:.3f} N "
            f"at t = {plan['min_capacity_margin_t_s']:.1f} s"
        )
        return 0
    print(f"plan: INFEASIBLE: {plan['error']}", file=sys.stderr)
    return 1


# ---- world -------------------------------------------------------------------------------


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
    from .runtime.serve import serve

    try:
        summary = serve(make())
    except (ConfigError, UsageError):
        raise
    except Exception as err:  # noqa: BLE001 - say why the process stopped, no traceback
        print(
            f"tetherlab {name}: stopped: {type(err).__name__}: {err}{_where(err)}", file=sys.stderr
        )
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


def cmd_world(args) -> int:
    from .world.process import World

    cfg = _with_overrides(_load(args), args)
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration {args.duration}: must be positive")
    record = Path(args.record) if args.record else None
    w = cfg.scenario.world
    specs, gate_agents = list(args.driver or []), args.gate_agents
    if args.backend:  # the backend's driver flies every UAV, gated on the run's agents
        driver = _backend(args.backend).driver()
        if driver is None:
            raise UsageError(f"--backend {args.backend}: its vehicles are not simulated")
        specs, gate_agents = [*specs, f"{driver.kind}:all"], True
    drivers = _drivers(specs, cfg.n_uavs, list(w.scripted.uavs) if w.scripted else [])
    return _serve(
        "world",
        lambda: World(
            cfg,
            mode=args.mode,
            seed=args.seed,
            duration_s=args.duration,
            record_dir=record,
            speedup=args.speedup,
            drivers=drivers,
            gate_agents=gate_agents,
            supervised=args.supervised,
            **_links(args),
        ),
    )


def _backend(kind: str):
    from . import backends

    try:
        return backends.get(kind)
    except ConfigError as err:
        raise UsageError(f"--backend {kind}: {err}") from None


def _drivers(specs: list[str], n: int, scripted: list[int]) -> dict[str, list[int]]:
    """`--driver KIND:UAVS` (repeated) as {kind: UAVs}; an error names the flag's value."""
    from .world.drivers import assign, choosable

    out: dict[str, list[int]] = {}
    kinds = choosable()
    for spec in specs:
        kind, _, uavs = spec.partition(":")
        if kind not in kinds or not uavs:
            raise UsageError(
                f"--driver {spec!r}: expected KIND:UAVS, KIND one of {', '.join(kinds)} "
                "and UAVS like 1,2,3 or 'all'"
            )
        out.setdefault(kind, []).extend(_uav_list(uavs, n, f"--driver {kind}:"))
    try:
        assign(n, scripted, out)
    except ValueError as err:
        raise UsageError(str(err)) from None
    return out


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


# ---- autopilot / agent / sitl --------------------------------------------------------------


def cmd_autopilot(args) -> int:
    from .autopilot.process import Autopilot

    cfg = _uav_config(args)
    return _serve(
        "autopilot",
        lambda: Autopilot(
            cfg,
            args.id,
            dialect=args.dialect,
            tcp_port=args.port,
            gate_agent=args.gate_agent,
            **_links(args),
        ),
    )


def cmd_agent(args) -> int:
    from .agents.process import Agent

    cfg = _uav_config(args)
    return _serve(
        "agent",
        lambda: Agent(
            cfg,
            args.id,
            mavlink_url=args.mavlink,
            controller=args.controller,
            backend=_backend(args.backend or "builtin"),
            sim_time_waits=args.sim_time_waits,
            params_file=Path(args.params) if args.params else None,
            write_params=args.write_params,
            **_links(args),
        ),
    )


def cmd_gcs(args) -> int:
    from .gcs.station import GroundStation

    cfg = _load(args)
    if args.track_s is not None and args.track_s <= 0:
        raise UsageError(f"--track-s {args.track_s}: must be positive")
    return _serve(
        "gcs",
        lambda: GroundStation(
            cfg,
            Path(args.out),
            mode=args.mode,
            track_s=args.track_s,
            tlog=not args.no_tlog,
            tlog_urls=args.tlog_url,
            listen=args.listen,
            **_links(args),
        ),
    )


def cmd_run(args) -> int:
    from .backends import parse_autopilot
    from .gcs.rehearsal import Progress, default_out, rehearse, resolve
    from .gcs.report import build_report

    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration {args.duration}: must be positive")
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
        info = rehearse(cfg, out, Progress(), autopilot, pending=waiting)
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
    from .runtime.files import write_atomic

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
    from .config import instance_overrides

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
    from .gcs.report import health_line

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
    from .gcs.report import build_report

    out = Path(args.dir)
    if not (out / "config.json").is_file():
        raise UsageError(f"{out}: not a run directory (no config.json)")
    print(_report_lines(build_report(out)))
    print(f"report: {out / 'report.md'}")
    return 0


def cmd_compare(args) -> int:
    from .gcs.report import compare_table, load_report

    a, b = Path(args.a), Path(args.b)
    for d in (a, b):
        if not (d / "config.json").is_file():
            raise UsageError(f"{d}: not a run directory (no config.json)")
    ra, rb = load_report(a), load_report(b)
    if ra["scenario"] != rb["scenario"] or len(ra["uavs"]) != len(rb["uavs"]):
        msg = (
            f"{a} is {ra['scenario']} with {len(ra['uavs'])} UAV(s), {b} is {rb['scenario']} "
            f"with {len(rb['uavs'])}"
        )
        if not args.force:
            raise UsageError(f"not the same scenario: {msg}; --force compares them anyway")
        print(f"tetherlab compare: warning: {msg}", file=sys.stderr)
    print(compare_table(ra, rb, a.name, b.name, args.format, args.unit))
    return 0


def cmd_sitl(args) -> int:
    from .autopilot.params import scenario_params
    from .runtime.launcher import ProcessGroup, tetherlab_argv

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
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: group.stopping.set())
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


# ---- bench --------------------------------------------------------------------------------


def _bench_names() -> list[str]:
    from .bench import NAMES

    return NAMES


def cmd_bench(args) -> int:
    from . import bench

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


# ---- entry --------------------------------------------------------------------------------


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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tetherlab", description=__doc__)
    p.add_argument("--version", action="version", version=f"tetherlab {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    m = sub.add_parser("margin", help="available tensions, wrench set and capacity margin")
    m.add_argument(
        "--incl",
        required=True,
        metavar="DEG,...",
        help="tether inclinations from the vertical (signed toward +x if --planar)",
    )
    m.add_argument("--azim", metavar="DEG,...", help="azimuths from +x (default: evenly spaced)")
    m.add_argument("--uav-mass", type=float, required=True, metavar="KG")
    m.add_argument("--thrust-max", type=float, required=True, metavar="N")
    m.add_argument("--payload-mass", type=float, required=True, metavar="KG")
    m.add_argument("--tension-min", type=float, default=0.0, metavar="N")
    m.add_argument(
        "--accel", metavar="AX,AY,AZ", help="common acceleration of UAVs and payload, m/s², z up"
    )
    m.add_argument(
        "--disturbance",
        type=float,
        metavar="M_S2",
        help="bound d̃ on ||d_i / m_i||: use eq. 12's worst case for T_max",
    )
    m.add_argument("--planar", action="store_true", help="vertical x-z task space")
    m.add_argument("--json", action="store_true", help="print one JSON object")
    m.set_defaults(func=cmd_margin)

    pl = sub.add_parser("plan", help="tension distribution and UAV trajectories as CSV")
    pl.add_argument("config")
    _add_set(pl)
    pl.add_argument("--out", required=True, metavar="DIR")
    pl.set_defaults(func=cmd_plan)

    ck = sub.add_parser(
        "check", help="validate a scenario and plan what it tracks, starting no process"
    )
    ck.add_argument("config")
    _add_set(ck)
    ck.add_argument("--duration", type=float, metavar="S", help="tracking time, as run's")
    ck.set_defaults(func=cmd_check)

    apm = sub.add_parser(
        "ardupilot-params",
        help="the defaults file every UAV's ArduCopter SITL takes (--defaults), as `run` "
        "writes it (the system id goes as --sysid I)",
    )
    apm.add_argument("config")
    _add_set(apm)
    apm.add_argument("--out", metavar="FILE", help="write it here (default: stdout)")
    apm.set_defaults(func=cmd_ardupilot_params)

    ce = sub.add_parser(
        "certs", help="certificates for a secured bus: a CA and one per role ([bus] certs_dir)"
    )
    ce.add_argument("dir", help="where to write them (an existing CA there is reused)")
    ce.add_argument(
        "--uavs",
        type=int,
        required=True,
        metavar="N",
        help="agents and autopilots 1..N: the scenario's UAV count (a certificate for a UAV "
        "the run does not fly is refused by the run, so make exactly these)",
    )
    ce.add_argument(
        "--ca-key",
        metavar="PATH",
        help="the CA's private key, made there or reused from there; never inside DIR "
        "(default: DIR.ca.key beside DIR)",
    )
    ce.add_argument(
        "--host",
        action="append",
        metavar="HOST",
        help="a name or address the certificates are valid for, repeatable "
        "(default 127.0.0.1 and localhost; give every host a process listens on)",
    )
    ce.set_defaults(func=cmd_certs)

    an = sub.add_parser("analyze", help="the paper's configuration cases and the plan: figures")
    an.add_argument("config")
    _add_set(an)
    an.add_argument("--out", required=True, metavar="DIR")
    an.set_defaults(func=cmd_analyze)

    w = sub.add_parser("world", help="run the world process: physics, sensors, Zenoh bus")
    w.add_argument("config")
    _add_set(w)
    w.add_argument("--run", help="run name in the Zenoh key space (default: [bus] run)")
    w.add_argument("--duration", type=float, metavar="S", help="sim time (default: plan's)")
    mode = w.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep")
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime")
    w.add_argument("--seed", type=int)
    w.add_argument("--record", metavar="DIR", help="write truth.csv, events, summary here")
    w.add_argument("--endpoint", help="Zenoh endpoint to listen on (default: [bus])")
    w.add_argument("--router", help="connect to this zenohd endpoint instead (client mode)")
    w.add_argument(
        "--script",
        choices=["hold"],
        help="fly every UAV by the world's scripted source (no autopilots)",
    )
    w.add_argument("--speedup", type=float, help="realtime: sim seconds per wall second")
    w.add_argument(
        "--driver",
        action="append",
        metavar="KIND:UAVS",
        help="how UAVS (1,2,3 or all) are flown; repeatable. hosted: tetherlab's autopilots "
        "inside this process (each its own MAVLink endpoint); ardupilot: ArduPilot SITL "
        "through its JSON physics backend on udp 9002 + 10 (b + I - 1), b = [ardupilot] "
        "instance_base; bus (every UAV not named): `tetherlab autopilot` processes over Zenoh",
    )
    w.add_argument(
        "--backend",
        metavar="KIND",
        help="fly every UAV with backend KIND's driver, gated on the run's agents (what "
        "`tetherlab run --autopilot KIND` starts the world with): builtin, ardupilot, px4, "
        "or a registered plugin's",
    )
    w.add_argument(
        "--gate-agents",
        action="store_true",
        help="the run has an agent per UAV: in lockstep step no hosted autopilot and answer no "
        "SITL frame past what the UAV's agent has released; in realtime start stepping once "
        "the agent of every UAV flown by an autopilot is up",
    )
    w.add_argument(
        "--supervised",
        action="store_true",
        help="started by a launcher that times the start-up: wait for every autopilot's "
        "first answer with no limit of its own (world.startup_timeout_s)",
    )
    w.set_defaults(func=cmd_world)

    a = sub.add_parser("autopilot", help="the built-in SITL autopilot of one UAV (MAVLink)")
    a.add_argument("config")
    _add_set(a)
    a.add_argument("--id", type=int, required=True, help="UAV id, 1..N")
    a.add_argument("--run")
    a.add_argument("--endpoint", help="the world's Zenoh endpoint (default: [bus])")
    a.add_argument("--router", help="connect through this zenohd endpoint")
    a.add_argument("--dialect", choices=["ardupilot", "px4"])
    a.add_argument("--port", type=int, help="TCP port (default 5760 + 10 (id - 1))")
    a.add_argument(
        "--gate-agent",
        action="store_true",
        help="lockstep with the agent: answer no clock past the agent's released step",
    )
    a.set_defaults(func=cmd_autopilot)

    ag = sub.add_parser("agent", help="UAV I's onboard computer: ESO + eq. 37 over MAVLink")
    ag.add_argument("config")
    _add_set(ag)
    ag.add_argument("--id", type=int, required=True, help="UAV id, 1..N")
    ag.add_argument("--run")
    ag.add_argument("--endpoint", help="the world's Zenoh endpoint (default: [bus])")
    ag.add_argument("--router")
    ag.add_argument("--mavlink", metavar="URL", help="the autopilot (pymavlink string)")
    ag.add_argument("--controller", choices=["eso", "pid"], help="default: [agent] controller")
    ag.add_argument(
        "--backend",
        metavar="KIND",
        help="what flies this UAV (default builtin): the agent looks up how its time runs "
        "against the autopilot and, where the backend fixes it, the autopilot's address",
    )
    ag.add_argument(
        "--sim-time-waits",
        action="store_true",
        help="the autopilot is not gated on this agent (a SITL started by hand): let sim "
        "time run while waiting for it, as --backend ardupilot and px4 do",
    )
    ag.add_argument(
        "--params",
        metavar="FILE",
        help="ArduCopter parameters the flight needs (NAME VALUE lines): checked after "
        "connecting, refusing to fly if one is missing or differs (not an ArduCopter: skipped)",
    )
    ag.add_argument(
        "--write-params",
        action="store_true",
        help="with --params: set the parameters that differ instead of refusing",
    )
    ag.set_defaults(func=cmd_agent)

    g = sub.add_parser(
        "gcs", help="the ground station: mission, recording (tetherlab run starts it)"
    )
    g.add_argument("config")
    _add_set(g)
    g.add_argument("--out", required=True, metavar="DIR")
    g.add_argument("--run")
    g.add_argument("--endpoint", help="the world's Zenoh endpoint (default: [bus])")
    g.add_argument("--router")
    g.add_argument("--mode", choices=["lockstep", "realtime"])
    g.add_argument("--track-s", type=float, metavar="S", help="default: [mission] track_s")
    g.add_argument("--no-tlog", action="store_true", help="do not record MAVLink .tlog files")
    g.add_argument(
        "--listen",
        action="store_true",
        help="listen on the world's endpoint: the run's Zenoh rendezvous when no world runs",
    )
    g.add_argument(
        "--tlog-url",
        action="append",
        metavar="URL",
        help="record vehicle I from this MAVLink URL (one per UAV, in order; ArduPilot SITL: "
        "its SERIAL1, tcp 5762 + 10 k; PX4 SITL: its ground-station link, "
        "udpout:127.0.0.1:18570+k) instead of the autopilot's port",
    )
    g.set_defaults(func=cmd_gcs)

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
        "mavlink:URL,... (autopilots already running, one per UAV; no world)",
    )
    r.add_argument(
        "--write-params",
        action="store_true",
        help="mavlink: set the GUIDED parameters an ArduCopter needs to track "
        "(tetherlab/profiles/ardupilot/guided.parm) instead of refusing to fly it",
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
    r.set_defaults(func=cmd_run)

    rp = sub.add_parser("report", help="rebuild a run's report from its recorded data")
    rp.add_argument("dir", help="a run directory (tetherlab run --out): report.md, plots/")
    rp.set_defaults(func=cmd_report)

    c = sub.add_parser("compare", help="Table 2 of two runs side by side (↓: A is better)")
    c.add_argument("a", metavar="DIR_A", help="a run directory (tetherlab run --out)")
    c.add_argument("b", metavar="DIR_B", help="the run to compare it with")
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
    si.add_argument(
        "--out",
        action="append",
        metavar="udp:HOST:PORT",
        help="also send each UAV's MAVLink to HOST:PORT + 10 (I - 1) (repeatable)",
    )
    _add_instance(si)
    si.set_defaults(func=cmd_sitl)

    b = sub.add_parser("bench", help="list benchmarks, or run one")
    b.add_argument(
        "name", nargs="?", help="one of: " + ", ".join(_bench_names()) + " (none: list them)"
    )
    b.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        # a run name is a Zenoh key's chunk, as [bus] run is; room for what a launcher
        # appends to a scenario's (-<pid>, -i<K>)
        why = getattr(args, "run", None) and name_problem(args.run, max_length=80)
        if why:
            raise UsageError(f"--run {args.run!r}: {why}")
        return args.func(args)
    except (ConfigError, UsageError) as err:
        print(f"tetherlab {args.command}: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
