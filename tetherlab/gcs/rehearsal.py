"""`tetherlab run`: a whole rehearsal. Starts the world, N autopilots, the ground station and
N agents, each a separate OS process, waits for each one's READY, lets the ground station
sequence the mission, shows progress, and stops everything on the end of the run, on Ctrl-C
or on any failure, saying which process failed and why. Whatever happened, the run directory
keeps what was recorded, run.json says how it ended, and the report is built from it.

Run directory: config.json (the resolved configuration), scenario.toml (the file as given),
truth.csv, world_events.jsonl, world_summary.json (world), agent<I>.csv, uwb.csv,
events.jsonl, mission.json, vehicle<I>.tlog (ground station), logs/<process>.log, run.json,
and report.json, report.md, plots/ (tetherlab.gcs.report).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

from ..config import Config, ConfigError, check_mission_fits_plan, load_config
from .launcher import ProcessGroup, tetherlab_argv


def resolve(
    config_path,
    *,
    mode: str | None = None,
    seed: int | None = None,
    track_s: float | None = None,
    controller: str | None = None,
) -> Config:
    """The configuration with the command line's overrides applied."""
    cfg = load_config(config_path)
    sc = cfg.scenario
    update = {}
    if mode is not None:
        update["world"] = sc.world.model_copy(update={"mode": mode})
    if seed is not None:
        update["seed"] = seed
    if track_s is not None:
        if track_s <= sc.report.settle_s:
            raise ConfigError(
                f"--duration {track_s}: not longer than the report's settle time "
                f"(report.settle_s = {sc.report.settle_s} in {cfg.path})"
            )
        update["mission"] = sc.mission.model_copy(update={"track_s": track_s})
    if controller is not None:
        update["agent"] = sc.agent.model_copy(update={"controller": controller})
    cfg = cfg.with_scenario(**update) if update else cfg
    check_mission_fits_plan(cfg)
    return cfg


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
        text = (
            f"[{'#' * fill}{'.' * (self.width - fill)}] sim {t:7.1f} s / {end:.0f} s  "
            f"RTF {p.get('real_time_factor', 0.0):5.1f}x  {phases}"
        )
        if self.tty:
            self.stream.write("\r" + text)
            self.stream.flush()
        elif int(frac * 10) > self.last_decile:
            self.last_decile = int(frac * 10)
            print(text, file=self.stream, flush=True)

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def rehearse(cfg: Config, out: Path, progress: Progress | None = None) -> dict:
    """Run the rehearsal of `cfg` into `out`; returns run.json's content."""
    sc = cfg.scenario
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.resolved(), indent=1) + "\n")
    shutil.copyfile(cfg.path, out / "scenario.toml")
    mode = sc.world.mode
    run = f"{sc.bus.run}-{os.getpid()}"
    lockstep = mode == "lockstep"
    ms = sc.mission
    world_s = ms.track_at_s + ms.track_s + ms.land_timeout_s + 30.0

    def echo(name, line):
        if line.startswith("PROGRESS ") and progress is not None:
            try:
                progress.show(json.loads(line[9:]))
            except ValueError:
                pass

    group = ProcessGroup(out / "logs", echo=echo)
    stop = threading.Event()
    interrupted: list[str] = []

    def on_signal(signum, _frame):
        interrupted.append(signal.Signals(signum).name)
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    cfg_arg = str(cfg.path)
    status, reason = "failed", None
    wall0 = time.monotonic()
    children = {}
    try:
        children["world"] = group.start(
            "world",
            tetherlab_argv(
                "world",
                cfg_arg,
                "--lockstep" if lockstep else "--realtime",
                "--run",
                run,
                "--seed",
                sc.seed,
                "--duration",
                world_s,
                "--record",
                out,
            ),
        )
        group.wait_ready(children["world"])
        gate = ["--gate-agent"] if lockstep else []
        for i in range(1, cfg.n_uavs + 1):
            children[f"autopilot{i}"] = group.start(
                f"autopilot{i}",
                tetherlab_argv("autopilot", cfg_arg, "--id", i, "--run", run, *gate),
            )
        for i in range(1, cfg.n_uavs + 1):
            group.wait_ready(children[f"autopilot{i}"])
        children["gcs"] = group.start(
            "gcs",
            tetherlab_argv(
                "gcs", cfg_arg, "--run", run, "--out", out, "--mode", mode, "--track-s", ms.track_s
            ),
        )
        group.wait_ready(children["gcs"])
        for i in range(1, cfg.n_uavs + 1):
            children[f"agent{i}"] = group.start(
                f"agent{i}",
                tetherlab_argv(
                    "agent", cfg_arg, "--id", i, "--run", run, "--controller", sc.agent.controller
                ),
            )
        for i in range(1, cfg.n_uavs + 1):
            group.wait_ready(children[f"agent{i}"], timeout_s=180)
        agents = {f"agent{i}" for i in range(1, cfg.n_uavs + 1)}
        ended = group.first_exit(stop=stop, may_finish=agents)
        if ended is None or interrupted:  # a terminal's Ctrl-C reaches the children too
            reason = f"interrupted ({', '.join(interrupted)})"
        elif ended is children["gcs"] and ended.proc.returncode == 0:
            status, reason = "completed", None
        else:
            reason = group.describe_exit(ended)
    except RuntimeError as err:
        reason = str(err)
    finally:
        group.stop_all()
        for s, h in old.items():
            signal.signal(s, h)
        if progress is not None:
            progress.done()
    summaries = {name: group.summary(c, timeout_s=2.0) for name, c in children.items()}
    gcs = summaries.get("gcs") or {}
    if status == "completed" and gcs.get("stop_reason", "").startswith("agent"):
        status, reason = "failed", gcs["stop_reason"]
    world = summaries.get("world") or {}
    info = {
        "scenario": sc.name,
        "status": status,
        "reason": reason,
        "mode": mode,
        "seed": sc.seed,
        "controller": sc.agent.controller,
        "run": run,
        "sim_time_s": world.get("sim_time_s"),
        "world_wall_time_s": world.get("wall_time_s"),
        "wall_time_s": time.monotonic() - wall0,
        "real_time_factor": world.get("real_time_factor"),
        "mission": gcs.get("mission"),
        "exit_codes": {name: c.proc.returncode for name, c in children.items()},
        "summaries": summaries,
    }
    (out / "run.json").write_text(json.dumps(info, indent=1) + "\n")
    return info


def default_out(cfg: Config) -> Path:
    return Path("runs") / f"{cfg.scenario.name}-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
