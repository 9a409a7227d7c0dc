"""`tetherlab run`: a whole rehearsal. Starts the world, N autopilots, the ground station and
N agents, each a separate OS process, waits for each one's READY, lets the ground station
sequence the mission, shows progress, and stops everything on the end of the run, on Ctrl-C
or on any failure, saying which process failed and why. Whatever happened, the run directory
keeps what was recorded, run.json says how it ended, and the report is built from it.

Run directory: config.json (the resolved configuration), scenario.toml (the file as given),
truth.csv, world_events.jsonl, world_summary.json (world), agent<I>.csv, uwb.csv,
events.jsonl, mission.json, vehicle<I>.tlog (ground station), logs/<process>.log, run.json,
and report.json, report.md, plots/ (tetherlab.gcs.report). With ArduPilot SITL:
ardupilot<I>/ (SITL's working directory: eeprom.bin, its dataflash logs, defaults.parm) and
ardupilot_json.jsonl (the first frames of each UAV's JSON-backend exchange).

Autopilots (`--autopilot`, one backend each in tetherlab/backends/, docs/backends.md):
"builtin" (tetherlab's, stepped in the world's process); "ardupilot:PATH" (one ArduCopter
SITL per UAV, physics through the world's JSON bridge); "px4:BUILD" (one PX4 SITL per UAV,
through the world's simulator link); "mavlink:URL,..." (autopilots already running
elsewhere, one URL per UAV: real vehicles or SITL started by hand; the world does not
simulate them and the agents take their position from MAVLink); or a plugin's. `rehearse`
calls the backend's hooks and never asks which kind it has.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import time
from datetime import datetime
from pathlib import Path

from ..autopilot.params import scenario_params
from ..backends import Backend
from ..backends.builtin import Builtin
from ..runtime.files import Reserve, disk_full_note, write_atomic
from ..runtime.launcher import ProcessGroup, tetherlab_argv
from ..runtime.signals import on_signals
from ..scenario import (
    Config,
    ConfigError,
    check_mission_fits_plan,
    formation_moves,
    load_config,
    plan_scenario,
    set_args,
)
from .station import ALL_LANDED


def resolve(
    config_path,
    *,
    mode: str | None = None,
    seed: int | None = None,
    track_s: float | None = None,
    controller: str | None = None,
    sets: dict | None = None,
    autopilot: Backend | None = None,
) -> Config:
    """The configuration with the command line's overrides applied. Every override is a
    dotted key (config.parse_overrides), so each process of the run can be given them."""
    # the mode first: a backend's overrides may depend on it (a board cannot be lockstepped)
    base = load_config(config_path, {**(sets or {}), **({"world.mode": mode} if mode else {})})
    sc = base.scenario
    over = dict(base.overrides)
    if seed is not None:
        over["seed"] = seed
    if track_s is not None:
        if track_s <= sc.report.settle_s:
            raise ConfigError(
                f"--duration {track_s}: not longer than the report's settle time "
                f"(report.settle_s = {sc.report.settle_s} in {base.path})"
            )
        over["mission.track_s"] = track_s
    if controller is not None:
        over["agent.controller"] = controller
    ap = autopilot or Builtin()
    over.update(ap.overrides(base))
    cfg = load_config(config_path, over)
    ap.check(cfg)
    check_mission_fits_plan(cfg)
    scenario_params(cfg)  # before any process starts
    _check_formation_lifts(cfg)
    return cfg


def _check_formation_lifts(cfg: Config) -> None:
    """The plan's first sample, here (milliseconds): a payload the formation cannot hold is
    a configuration error before any process starts, not an agent's failure after all have.
    Later samples are the agents' to plan; an infeasible one names its time."""
    sc = cfg.scenario
    if sc.uav_trajectories is not None or sc.trajectory is None:
        return
    # scipy's optimiser: only where a plan is made
    from ..model.planner import PlanInfeasible, PlanSolverStopped

    try:
        plan = plan_scenario(cfg, horizon_s=0.0)
    except PlanSolverStopped as err:
        raise ConfigError(
            f"{cfg.path}: the plan's start is not solved ({err}): SLSQP holds every pair of "
            f"the {cfg.n_uavs} tethers apart by β; a formation drawn together with many pairs "
            "at β at once exceeds its subproblem's iteration limit. [formation] hold_weight "
            "keeps the formation's shape (docs/model.md)"
        ) from None
    except PlanInfeasible as err:
        raise ConfigError(
            f"{cfg.path}: the formation cannot hold its payload at the plan's start ({err}); "
            "a lighter payload, more thrust (the UAV profile's thrust_max_n) or other "
            "tether directions ([formation])"
        ) from None
    moved = formation_moves(cfg, plan)
    if moved:  # a warning: the plan is feasible, but not the formation the file asked for
        print(
            f"warning: {cfg.path}: the planner moved the nominal formation at the plan's "
            "start ([formation] hold_weight pulls it back):\n  " + "\n  ".join(moved),
            file=sys.stderr,
        )


class RunStalled(RuntimeError):
    """Sim time stood still for world.stall_timeout_s of wall time: a process hangs."""


class StallWatch:
    """A run whose sim time stands (nearly) still against the wall clock is stalled: a
    process hung (SIGSTOP, a deadlock) and every lockstep wait times out in turn. From the
    ground station's progress lines: less than 1 % of the wall time over `timeout_s`, counted
    from `start()` (once the world steps: a start-up of 16 agents planning on two cores
    takes minutes of sim time 0 and is not a stall; the start-up has its own timeouts)."""

    def __init__(self, timeout_s: float):
        self.timeout_s = timeout_s
        self.history: list[tuple[float, float]] = []  # (wall, sim)
        self.phases: list = []

    def start(self) -> None:
        self.history.clear()

    def sample(self, sim_s: float, phases) -> None:
        now = time.monotonic()
        self.history.append((now, float(sim_s)))
        self.phases = list(phases)
        while len(self.history) > 2 and self.history[1][0] < now - self.timeout_s:
            self.history.pop(0)

    def check(self) -> None:
        if len(self.history) < 2:
            return
        (w0, s0), (w1, s1) = self.history[0], self.history[-1]
        if time.monotonic() - w0 >= self.timeout_s and s1 - s0 < 0.01 * (w1 - w0):
            raise RunStalled(
                f"stalled: sim time advanced {s1 - s0:.2f} s in {w1 - w0:.0f} s of wall time "
                f"(world.stall_timeout_s = {self.timeout_s:g}; agents' phases "
                f"{', '.join(map(str, self.phases))}): a process hangs"
            )


class Progress:
    """A one-line progress bar on stderr (a line per 10 % when stderr is not a terminal)."""

    def __init__(self, stream=sys.stderr, width: int = 30):
        self.stream, self.width = stream, width
        self.tty = stream.isatty()
        self.last_decile = -1

    def show(self, p: dict) -> None:
        t, end = p.get("sim_time_s", 0.0), max(p.get("end_s", 1.0), 1e-9)
        frac = min(max(t / end, 0.0), 1.0)
        fill = int(frac * self.width)
        phases = ",".join(sorted(set(p.get("phases", []))))
        rtf = p.get("real_time_factor") or 0.0
        pace = f"RTF {rtf:5.1f}x" if rtf > 0 else "wall clock"  # no world: the vehicles' time
        text = (
            f"[{'#' * fill}{'.' * (self.width - fill)}] sim {t:7.1f} s / {end:.0f} s  "
            f"{pace}  {phases}"
        )
        if self.tty:  # erased to the line's end: a shorter phase leaves no letters behind
            self.stream.write("\r" + text + "\x1b[K")
            self.stream.flush()
        elif int(frac * 10) > self.last_decile:
            self.last_decile = int(frac * 10)
            print(text, file=self.stream, flush=True)

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


CONNECT_SOON = ["--set", "agent.connect_timeout_s=10.0"]


def rehearse(
    cfg: Config,
    out: Path,
    progress: Progress | None = None,
    autopilot: Backend | None = None,
    pending: list[int] | None = None,
    view: tuple[int, int] | None = None,
) -> dict:
    """Run the rehearsal of `cfg` into `out`; returns run.json's content. `pending`: signals
    the caller's handlers took before this one's were in place (it empties the list).
    `view`: (web port, gRPC port) of a live view that follows the run (view/observer.py)."""
    pending = pending if pending is not None else []
    ap = autopilot or Builtin()
    sc = cfg.scenario
    n = cfg.n_uavs
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "config.json", json.dumps(cfg.resolved(), indent=1) + "\n")
    shutil.copyfile(cfg.path, out / "scenario.toml")
    # replaced when the run ends; if the launcher is killed (SIGKILL) its watcher (the
    # group's witness) makes it `killed`
    write_atomic(
        out / "run.json",
        json.dumps({"scenario": sc.name, "status": "running", "reason": None}, indent=1) + "\n",
    )
    reserve = Reserve(out)  # on a full disk, the room for run.json's last word
    mode = sc.world.mode
    run = f"{sc.bus.run}-{os.getpid()}"
    lockstep = mode == "lockstep"
    ms = sc.mission
    world_s = ms.track_at_s + ms.track_s + ms.land_timeout_s + 30.0

    stall = StallWatch(sc.world.stall_timeout_s)

    def echo(name, kind, info):
        stall.sample(info.get("sim_time_s", 0.0), info.get("phases", []))
        if progress is not None:
            progress.show(info)

    group = ProcessGroup(out / "logs", echo=echo, witness=out / "run.json")
    group.idle_s, group.idle_key = sc.world.startup_idle_s, "world.startup_idle_s"
    interrupted: list[str] = []

    def on_signal(signum, _frame):
        if interrupted:  # a second one: no more waiting for clean ends
            group.hurry.set()
        interrupted.append(signal.Signals(signum).name)
        group.stopping.set()

    restore_signals = on_signals(lambda signum: on_signal(signum, None))
    while pending:  # what came before these handlers were in place
        on_signal(pending.pop(0), None)
    cfg_args = [str(cfg.path), *set_args(cfg.overrides)]
    links = ["--run", run]
    status, reason = "failed", None
    wall0 = time.monotonic()
    children = {}
    try:
        if ap.simulated:  # autopilots elsewhere fly vehicles the world does not
            world = ["world", *cfg_args, *links, "--duration", world_s, "--record", out]
            world += ["--supervised", *ap.world_args()]  # start-up timed here
            children["world"] = group.start("world", tetherlab_argv(*world))
            group.wait_ready(children["world"])
        if view is not None:  # an observer: it follows the run from the world's first step
            from ..view.launch import start_view

            children["view"] = start_view(group, cfg_args, sc.bus.world_endpoint, run, view)
        children.update(ap.start(group, cfg, cfg_args, links, out, lockstep))
        gcs = ["gcs", *cfg_args, *links, "--out", out, *ap.gcs_args()]
        children["gcs"] = group.start("gcs", tetherlab_argv(*gcs))
        group.wait_ready(children["gcs"])
        # every autopilot is ready (or already running elsewhere) before its agent starts: a
        # refused connection is a wrong URL or a dead vehicle, said within seconds, not a
        # boot to wait for (unless the scenario sets its own [agent] connect_timeout_s)
        connect = [] if "connect_timeout_s" in sc.agent.model_fields_set else CONNECT_SOON
        for i in range(1, n + 1):
            agent = ["agent", *cfg_args, *connect, "--id", i, *links, *ap.agent_args(i, out)]
            children[f"agent{i}"] = group.start(f"agent{i}", tetherlab_argv(*agent))
        for i in range(1, n + 1):
            group.wait_ready(children[f"agent{i}"])
        if "world" in children:
            # every process is up: now the world must start stepping soon
            group.wait_ready(
                children["world"],
                sc.world.startup_timeout_s,
                kind="STEPPING",
                restart_on_progress=False,
            )
            ap.stepping(group, children)
        agents = {f"agent{i}" for i in range(1, n + 1)}
        killed = {f"agent{f.uav}" for f in sc.faults if f.kind == "agent_kill"}
        stall.start()
        ended = group.first_exit(may_finish=agents, check=stall.check, killed=killed)
        if ended is None or interrupted:  # a terminal's Ctrl-C reaches the children too
            reason = f"interrupted ({', '.join(interrupted)})"
        elif ended is children["gcs"] and ended.proc.returncode == 0:
            status, reason = "completed", None
        else:
            reason = group.describe_exit(ended)
    except (RuntimeError, OSError) as err:  # OSError: a child or its log cannot be made
        reason = f"interrupted ({', '.join(interrupted)})" if interrupted else str(err)
    finally:
        group.stop_all()
        restore_signals()
        if progress is not None:
            progress.done()
    summaries = {name: group.summary(c, timeout_s=2.0) for name, c in children.items()}
    gcs = summaries.get("gcs") or {}
    # the ground station exits 0 whenever it stops on its own: a failed agent, or a world
    # that ended before every agent landed, is a failed run all the same
    if status == "completed" and gcs.get("stop_reason") not in (None, ALL_LANDED):
        status, reason = "failed", gcs["stop_reason"]
    if status != "completed":  # a full disk is the cause of what failed after it
        said = "".join(line for c in children.values() for line in c.tail)
        full = disk_full_note(out, said)
        if full:
            reason = f"{full}: {reason}"
    world = summaries.get("world") or {}
    info = {
        "scenario": sc.name,
        "status": status,
        "reason": reason,
        "mode": mode,
        "seed": sc.seed,
        "controller": sc.agent.controller,
        "autopilot": ap.describe(),
        "run": run,
        "sim_time_s": world.get("sim_time_s"),
        "world_wall_time_s": world.get("wall_time_s"),
        "wall_time_s": time.monotonic() - wall0,
        "real_time_factor": world.get("real_time_factor"),
        "mission": gcs.get("mission"),
        "exit_codes": {name: c.proc.returncode for name, c in children.items()},
        "killed_at_stop": group.killed_at_stop,  # did not end within their grace: SIGKILL
        "summaries": summaries,
        "interrupted": interrupted,  # the signals that ended it (a report is then quick)
    }
    try:
        write_atomic(out / "run.json", json.dumps(info, indent=1) + "\n", reserve)
    except OSError as err:  # a full disk: the run's reason says so; run.json stays as it was
        print(f"tetherlab run: run.json not written: {err}", file=sys.stderr)
    group.close()
    reserve.release()
    return info


def default_out(cfg: Config) -> Path:
    return Path("runs") / f"{cfg.scenario.name}-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
