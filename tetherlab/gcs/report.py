"""The run report, from a run directory's recorded data alone (never from a live process).

Errors are eqs. 48-49: the mean d̄ and the standard deviation σ (n − 1) of ||r − r_d||, and
its maximum, over the steady-state window [track_at + settle_s, track_at + track_s] of sim
time. UAV I: the true position (truth.csv) at each of the agent's ticks against the r_id the
agent flew to (agent<I>.csv), and the same with the agent's measured position. Payload: the
true position (truth.csv) and the UWB one (uwb.csv) against r_pd(t − track_at). Thrust and
tension come from truth.csv; the ESO's tether-force estimate is m_i ||ξ̂_i|| (ξ of eq. 34 is
−T_i q_i / m_i plus the disturbance per unit mass).

Writes report.json, report.md and plots/ (Figs. 9-12, 14-15 / 17-18, 19-20 of the paper).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ..bus import schemas
from ..bus.messages import PHASES
from ..config import FaultSection, SinusoidTrajectory
from ..faults import FaultWindow, fault_windows
from ..model.trajectory import Sinusoid
from ..records import (
    AGENT_COLUMNS,
    TRUTH_TAIL,
    UWB_COLUMNS,
    agent_columns_of,
    truth_columns,
    uav_column,
)
from .verdict import autopilot_summaries, judge


def _stats(err: np.ndarray) -> dict:
    if err.size == 0:
        return {"mean_error_m": None, "std_error_m": None, "max_error_m": None, "samples": 0}
    return {
        "mean_error_m": float(err.mean()),
        "std_error_m": float(err.std(ddof=1)) if err.size > 1 else 0.0,
        "max_error_m": float(err.max()),
        "samples": int(err.size),
    }


NAMED_SKIPS = 50  # skipped records named in the report (every one is counted by file)
TORN = "torn last line (no line end: its writer stopped while writing it)"


class _RunFiles:
    """A run directory's tables and event logs, read line by line against their schemas
    (bus/schemas.py): a line that does not fit is skipped and named (file and line number),
    and so is a last line without its line end, whatever it holds (docs/gcs.md)."""

    def __init__(self, d: Path, n_uavs: int, physics_rate_hz: int):
        self.d, self.n, self.rate = d, n_uavs, physics_rate_hz
        self.counts: dict[str, int] = {}
        self.unfit: dict[str, int] = {}  # skipped for what they hold (not torn last lines)
        self.named: list[dict] = []
        self._tables: dict[str, dict[str, np.ndarray]] = {}

    def skip(self, name: str, line: int, why: str) -> None:
        self.counts[name] = self.counts.get(name, 0) + 1
        if why != TORN:
            self.unfit[name] = self.unfit.get(name, 0) + 1
        if len(self.named) < NAMED_SKIPS:
            self.named.append({"file": name, "line": line, "why": why})

    def _lines(self, name: str) -> list[tuple[int, bytes]]:
        lines = (self.d / name).read_bytes().split(b"\n")
        torn = lines.pop()  # what follows the last line end: nothing, or a torn line
        if torn:
            self.skip(name, len(lines) + 1, TORN)
        return list(enumerate(lines, 1))

    def table(self, name: str) -> dict[str, np.ndarray]:
        """A table's columns (records.py's), its numbers as floats; read once."""
        if name in self._tables:
            return self._tables[name]
        if name == "truth.csv":
            header, words, nan_ok = truth_columns(self.n), {}, False
        elif name == "uwb.csv":
            header, words, nan_ok = UWB_COLUMNS, {}, False
        else:  # agent<I>.csv: a vector the agent does not know yet is nan
            header, words, nan_ok = AGENT_COLUMNS, {"phase": PHASES}, True
        lines = self._lines(name)
        if not lines or lines[0][1].decode(errors="replace").rstrip("\r").split(",") != header:
            # read on against the columns it should have: a row that fits them is the run's
            self.skip(name, 1, f"not the table's header ({', '.join(header[:3])}, ...)")
        if not words:  # numbers only (truth, uwb: the long ones): checked as one array
            cols = self._numbers(name, header, lines[1:])
        else:
            rows = [
                r for no, raw in lines[1:] if (r := self._row(name, no, raw, header, words, nan_ok))
            ]
            cols = {
                col: np.array([r[j] for r in rows], dtype=object if col in words else float)
                for j, col in enumerate(header)
            }
        self._tables[name] = cols
        return cols

    def _row(self, name, no, raw, header, words=None, nan_ok=False) -> list | None:
        """One row checked by its schema (schemas.table_row), or None, skipped and named."""
        try:
            fields = raw.decode().removesuffix("\r").split(",")
            return schemas.table_row(header, fields, words=words, nan_ok=nan_ok)
        except UnicodeDecodeError:
            self.skip(name, no, "not UTF-8 text")
        except schemas.RecordError as err:
            self.skip(name, no, str(err))
        return None

    def _numbers(self, name, header, lines) -> dict[str, np.ndarray]:
        """A table of numbers: each row parsed at once, the whole checked as one array
        against schemas.table_row's rules (finite; t_s and step a time of the run); a row
        that does not parse or fit goes through table_row, which names why it is skipped."""
        rows, nos = [], []
        for no, raw in lines:
            fields = raw.split(b",")
            if len(fields) == len(header):
                try:
                    rows.append([float(x) for x in fields])
                    nos.append(no)
                    continue
                except ValueError:
                    pass
            self._row(name, no, raw, header)  # it raises the reason: skipped
        arr = np.array(rows, dtype=float).reshape(len(rows), len(header))
        ok = np.isfinite(arr).all(axis=1)
        for col, limit in (("t_s", schemas.MAX_SIM_TIME_S), ("step", schemas.MAX_STEP)):
            if col in header:
                x = arr[:, header.index(col)]
                ok &= (x >= 0.0) & (x <= limit)
        for k in np.flatnonzero(~ok):
            self._row(name, nos[k], lines[nos[k] - 2][1], header)
        arr = arr[ok]
        return {col: arr[:, j].copy() for j, col in enumerate(header)}

    def events(self, name: str, check) -> list[dict]:
        """An event log's events, each checked by `check` (a bus/schemas.py function)."""
        if not (self.d / name).is_file():
            return []
        out = []
        for no, raw in self._lines(name):
            try:
                obj = schemas.json_object(raw, schemas.EVENT_MAX_BYTES)
                out.append(check(obj, n_uavs=self.n, physics_rate_hz=self.rate))
            except schemas.RecordError as err:
                self.skip(name, no, str(err))
        return out

    def summary(self) -> dict:
        return {"counts": self.counts, "unfit": self.unfit, "records": self.named}


def _interp(t, tt, values):
    return np.column_stack([np.interp(t, tt, values[:, k]) for k in range(values.shape[1])])


def compute_report(run_dir: Path) -> tuple[dict, dict]:
    """(report.json's content, the series the plots need)."""
    d = Path(run_dir)
    cfg = json.loads((d / "config.json").read_text())
    sc = cfg["scenario"]
    n = sc["uav"]["count"]
    mission = (
        json.loads((d / "mission.json").read_text())
        if (d / "mission.json").is_file()
        else {"track_at_s": sc["mission"]["track_at_s"], "track_s": sc["mission"]["track_s"]}
    )
    run = json.loads((d / "run.json").read_text()) if (d / "run.json").is_file() else {}
    world = (
        json.loads((d / "world_summary.json").read_text())
        if (d / "world_summary.json").is_file()
        else {}
    )
    if not run.get("summaries") and (d / "summaries.json").is_file():
        # the roles ran apart (no launcher): the summaries the ground station kept
        kept = json.loads((d / "summaries.json").read_text())
        run = {**run, "summaries": {**kept, **({"world": world} if world else {})}}
    saturated = world.get("rotor_saturated_s", {})
    t0 = float(mission["track_at_s"])
    w0, w1 = t0 + sc["report"]["settle_s"], t0 + float(mission["track_s"])
    files = _RunFiles(d, n, sc["world"]["physics_rate_hz"])
    has_truth = (d / "truth.csv").is_file()
    truth = files.table("truth.csv") if has_truth else _measured_as_truth(files, n)
    tt = truth["t_s"]
    in_w = (tt >= w0 - 1e-9) & (tt <= w1 + 1e-9)
    mass, f_max = cfg["uav"]["mass_kg"], cfg["uav"]["thrust_max_n"]
    series: dict = {"t": tt, "window": (w0, w1), "track_at": t0, "f_max": f_max, "uavs": []}
    uavs = []
    errors_at: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # UAV: (tick t, true error)
    for i in range(1, n + 1):
        pos = np.column_stack([truth[uav_column(i, f"{a}_m")] for a in "xyz"])
        thrust, tension = truth[uav_column(i, "thrust_n")], truth[uav_column(i, "tension_n")]
        ag = files.table(f"agent{i}.csv")
        track = (ag["phase"] == "track") if ag["t_s"].size else np.zeros(0, bool)
        ta = ag["t_s"][track]
        sel = (ta >= w0 - 1e-9) & (ta <= w1 + 1e-9)
        des = np.column_stack([ag[c] for c in agent_columns_of("pos_des_m")])[track]
        meas = np.column_stack([ag[c] for c in agent_columns_of("pos_meas_m")])[track]
        xi = np.column_stack([ag[c] for c in agent_columns_of("xi_est_m_s2")])[track]
        true_at = _interp(ta, tt, pos) if ta.size else np.zeros((0, 3))
        err = np.linalg.norm(true_at - des, axis=1)
        errors_at[i] = (ta, err)
        err_meas = np.linalg.norm(meas - des, axis=1)
        t_true = np.interp(ta, tt, tension) if ta.size else np.zeros(0)
        t_est = mass * np.linalg.norm(xi, axis=1)
        rel = np.abs(t_est - t_true)[sel] / np.maximum(t_true[sel], 1e-6)
        u = {
            "id": i,
            **{k: v for k, v in _stats(err[sel]).items()},
            "measured": _stats(err_meas[sel]),
            "max_thrust_n": float(thrust.max()) if has_truth and thrust.size else None,
            "mean_thrust_n": float(thrust[in_w].mean()) if has_truth and in_w.any() else None,
            # the thrust asked for beyond what the rotors give: sim time with a rotor at its
            # full command (the truth's thrust is clipped at f_max and cannot show it)
            "rotor_saturated_s": saturated.get(str(i)),
            "tension_n": {
                "mean": float(tension[in_w].mean()) if has_truth and in_w.any() else None,
                "min": float(tension[in_w].min()) if has_truth and in_w.any() else None,
                "max": float(tension[in_w].max()) if has_truth and in_w.any() else None,
            },
            "tension_estimate": {
                "mean_abs_error_n": float(np.abs(t_est - t_true)[sel].mean())
                if has_truth and sel.any()
                else None,
                "mean_rel_error": float(rel.mean()) if has_truth and rel.size else None,
                "p95_rel_error": float(np.percentile(rel, 95)) if has_truth and rel.size else None,
            },
        }
        uavs.append(u)
        series["uavs"].append(
            {
                "pos": pos,
                "thrust": thrust,
                "tension": tension,
                "t_track": ta,
                "des": des,
                "err_vec": true_at - des,
                "t_est": t_est,
            }
        )
    # the mission ends at the agents' last state (sim time); the world may run on a little
    # until the launcher stops it, and that tail is not part of the run's figures
    end_s = max(
        float(files.table(f"agent{i}.csv")["t_s"].max(initial=0.0)) for i in range(1, n + 1)
    )
    station = files.events("events.jsonl", schemas.recorded_event)
    # a vehicle's events count up to the mission's end, or, whose agent was lost, up to its
    # disarm on its own failsafes (what the ground station waited for)
    vehicle_end = dict.fromkeys((f"uav{i}" for i in range(1, n + 1)), end_s)
    for e in station:
        lost = vehicle_end.get(e.get("body")) == float("inf")
        if e.get("kind") == "agent_lost":
            vehicle_end[e["body"]] = float("inf")
        elif lost and e.get("kind") == "vehicle" and e.get("what") == "disarmed":
            vehicle_end[e["body"]] = max(e.get("vehicle_time_s", end_s), end_s)
    vehicle_end = {b: (end_s if t == float("inf") else t) for b, t in vehicle_end.items()}
    events = [
        e
        for e in files.events("world_events.jsonl", schemas.world_event)
        if e.get("t_s", 0.0) <= vehicle_end.get(e.get("body"), end_s)
    ] + [
        # a vehicle's event at its own clock (time_boot_ms: sim time, for the built-in
        # autopilot and ArduPilot SITL), not when the station heard it: a lockstep run's
        # report is the same every time
        {**e, "t_s": e["vehicle_time_s"]} if "vehicle_time_s" in e else e
        for e in station
        if (e.get("kind") == "phase" and e.get("phase") != "start")  # "start" may be unheard
        or e.get("kind") == "agent_lost"
        or (
            e.get("kind") == "vehicle"
            and e.get("vehicle_time_s", 0.0) <= vehicle_end.get(e.get("body"), end_s)
        )
    ]
    events.sort(key=lambda e: (e.get("t_s", 0.0), e.get("kind", ""), e.get("body", "")))
    slack = [e for e in events if e.get("kind") == "tether_slack"]
    slack_window = [e for e in slack if w0 <= e["t_s"] <= w1]
    snatches = [e for e in events if e.get("kind") == "tether_taut" and "impulse_n_s" in e]
    worst = max(snatches, key=lambda e: e["impulse_n_s"], default=None)
    series["snatch"] = [
        (e["t_s"], int(e["body"][3:]) - 1, e["peak_tension_n"])
        for e in snatches
        if e["body"].startswith("uav")
    ]
    report = {
        "scenario": sc["name"],
        "seed": sc["seed"],
        "mode": sc["world"]["mode"],
        "controller": sc["agent"]["controller"],
        "status": run.get("status"),
        "reason": run.get("reason"),
        "sim_time_s": end_s,
        "wall_time_s": run.get("world_wall_time_s"),
        "real_time_factor": run.get("real_time_factor"),
        "track_at_s": t0,
        "window_s": [w0, w1],
        # no world (autopilots elsewhere): UAV errors are from the agents' own measurements
        "truth": "world" if has_truth else "none: agents' measured positions",
        "uavs": uavs,
        "payload": None,
        "tether_slack_events": len(slack),
        "tether_slack_events_window": len(slack_window),
        # every slack -> taut engagement's impulse, and the largest (tethers.stiffness_n_m)
        "snatch": {
            "events": len(snatches),
            "max_impulse_n_s": worst["impulse_n_s"] if worst else None,
            "max_peak_tension_n": worst["peak_tension_n"] if worst else None,
            "at_t_s": worst["t_s"] if worst else None,
            "body": worst["body"] if worst else None,
            "stiffness_n_m": (sc.get("tethers") or {}).get("stiffness_n_m"),
        },
        "events": events,
    }
    if (d / "uwb.csv").is_file():  # read before the verdict, which counts what was skipped
        files.table("uwb.csv")
    report["skipped_records"] = files.summary()
    verdict = judge(run, report, sc)
    report["status"], report["reason"] = verdict.status.value, verdict.reason
    report["health"] = run_health(run)
    # what the network costs: how late each process received the world's stamped clock,
    # tick or status (wall clock, so a figure of this run alone, as wall_time_s is)
    report["receive_lag_ms"] = {
        name: s["receive_lag_ms"]
        for name, s in sorted((run.get("summaries") or {}).items())
        if s and (s.get("receive_lag_ms") or {}).get("samples")
    }
    if sc.get("trajectory") is not None and has_truth:
        traj = Sinusoid.from_config(SinusoidTrajectory.model_validate(sc["trajectory"]))
        p_true = np.column_stack([truth[c] for c in TRUTH_TAIL[:3]])  # payload x, y, z
        p_des = traj.sample(np.maximum(tt - t0, 0.0)).pos_m
        e_true = p_true - p_des
        uwb = files.table("uwb.csv")
        tu = uwb["t_s"]
        p_uwb = np.column_stack([uwb[f"{a}_m"] for a in "xyz"]) if tu.size else np.zeros((0, 3))
        e_uwb = p_uwb - traj.sample(np.maximum(tu - t0, 0.0)).pos_m if tu.size else p_uwb
        sel_u = (tu >= w0 - 1e-9) & (tu <= w1 + 1e-9)
        report["payload"] = {
            **_stats(np.linalg.norm(e_true[in_w], axis=1)),
            "uwb": _stats(np.linalg.norm(e_uwb[sel_u], axis=1)),
        }
        series.update(p_true=p_true, p_des=p_des, e_true=e_true, t_uwb=tu, e_uwb=e_uwb)
    windows = fault_windows([FaultSection.model_validate(f) for f in sc.get("faults", [])], t0)
    p_err = (tt, np.linalg.norm(series["e_true"], axis=1)) if "e_true" in series else None
    report["faults"] = [
        _fault_effect(
            w,
            t0 + float(mission["track_s"]),
            errors_at,
            p_err,
            events,
            run,
            (tt, series["uavs"][w.uav - 1]["pos"]) if w.uav <= n else None,
        )
        for w in windows
    ]
    series["faults"] = [(f["start_s"], f["end_s"]) for f in report["faults"]]
    # the lines left out above, each named (all read by now)
    report["skipped_records"] = files.summary()
    return report, series


AFTERMATH_S = 20.0  # how long after a fault its UAV's events are listed with it


def _fault_effect(
    w: FaultWindow, track_end_s: float, errors_at, p_err, events, run, truth_pos=None
) -> dict:
    """A fault of the run: its interval, the errors before / during / after it (the UAV's
    true tracking error at its agent's ticks, the payload's), what the UAV's vehicle, agent
    and the world recorded from its start on, and the counts the processes kept of it."""
    end = min(w.end_s if w.end_s is not None else track_end_s, track_end_s)
    span = max(end - w.start_s, 0.0)

    def stats(series, a, b):
        if series is None:
            return None
        t, e = series
        sel = (t >= a - 1e-9) & (t < b - 1e-9)
        return {k: v for k, v in _stats(e[sel]).items() if k in ("mean_error_m", "max_error_m")}

    uav_err = errors_at.get(w.uav)
    body = f"uav{w.uav}"
    followed = [
        e
        for e in events
        if e.get("body") == body
        and e.get("kind") in ("vehicle", "agent_lost", "fault", "phase", "touchdown")
        and w.start_s - 1e-9 <= e.get("t_s", 0.0) <= end + AFTERMATH_S
    ]
    summaries = run.get("summaries") or {}
    agent = summaries.get(f"agent{w.uav}") or {}
    world = summaries.get("world") or {}
    recorded: dict = {}
    if w.kind in ("link_down", "link_burst"):
        recorded = {
            "link_fault_samples": agent.get("link_fault_samples"),
            "position_losses": agent.get("position_losses"),
        }
    elif w.kind == "sensor_outage":
        given = world.get("fault_samples") or {}
        recorded = {"samples_not_given": given.get(f"{w.sensor}/{body}")}
    elif w.kind == "agent_kill":
        # no agent, no desired position: how far the vehicle went on from where it was
        moved = None
        if truth_pos is not None:
            t, pos = truth_pos
            sel = (t >= w.start_s) & (t <= end + AFTERMATH_S)
            if sel.any():
                moved = float(np.linalg.norm(pos[sel] - pos[sel][0], axis=1).max())
        recorded = {
            "exit_code": (run.get("exit_codes") or {}).get(f"agent{w.uav}"),
            "moved_after_m": moved,
        }
    return {
        "fault": w.kind,
        "uav": w.uav,
        "what": w.describe(),
        "start_s": w.start_s,
        "end_s": w.end_s,
        "uav_error": {
            "before": stats(uav_err, max(w.start_s - span, 0.0), w.start_s),
            "during": stats(uav_err, w.start_s, end),
            "after": stats(uav_err, end, end + span) if w.end_s is not None else None,
        },
        # the other UAVs' reaction: their errors over the same intervals
        "other_uav_errors": {
            str(u): {
                "before": stats(series, max(w.start_s - span, 0.0), w.start_s),
                "during": stats(series, w.start_s, end),
            }
            for u, series in errors_at.items()
            if u != w.uav
        },
        "payload_error": {
            "before": stats(p_err, max(w.start_s - span, 0.0), w.start_s),
            "during": stats(p_err, w.start_s, end),
        },
        "followed": [_event_text(e) for e in followed],
        "recorded": recorded,
    }


def _event_text(e: dict) -> str:
    kind, t = e.get("kind"), e.get("t_s", 0.0)
    if kind == "vehicle":
        what = e.get("what")
        detail = e.get("mode") if what == "mode" else e.get("text") if what == "text" else ""
        return f"{t:.2f} s vehicle {what} {detail}".rstrip()
    if kind == "phase":
        return f"{t:.2f} s agent phase {e.get('phase')}"
    if kind == "fault":
        return f"{t:.2f} s fault {e.get('fault')} {e.get('what')}"
    if kind == "agent_lost":
        return f"{t:.2f} s agent lost" + (" (killed by the scenario)" if e.get("expected") else "")
    return f"{t:.2f} s {kind}"


def read_table(run_dir: Path, name: str) -> dict[str, np.ndarray]:
    """One recorded table of a run (truth.csv, agent<I>.csv, uwb.csv) as the report reads
    it: columns by name, each row checked by its schema (a row that does not fit is left
    out)."""
    sc = json.loads((Path(run_dir) / "config.json").read_text())["scenario"]
    return _RunFiles(Path(run_dir), sc["uav"]["count"], sc["world"]["physics_rate_hz"]).table(name)


def _measured_as_truth(files: _RunFiles, n: int) -> dict:
    """Without a world there is no truth: the agents' measured positions on agent 1's ticks
    stand in for the UAVs' (thrust, tension and the payload are unknown: NaN)."""
    ags = [files.table(f"agent{i}.csv") for i in range(1, n + 1)]
    t = ags[0]["t_s"]
    out = {"t_s": t}
    for i, ag in enumerate(ags, start=1):
        for a, col in zip("xyz", agent_columns_of("pos_meas_m"), strict=True):
            out[uav_column(i, f"{a}_m")] = (
                np.interp(t, ag["t_s"], ag[col]) if ag["t_s"].size else t * np.nan
            )
        out[uav_column(i, "thrust_n")] = np.full(t.shape, np.nan)
        out[uav_column(i, "tension_n")] = np.full(t.shape, np.nan)
    return out


def run_health(run: dict) -> dict:
    """How well the loop held, from every process's summary in run.json: the figures are
    worth what these are (a realtime run whose autopilots skipped clocks or whose agents'
    ticks came late says so here, even when its errors look good)."""
    s = run.get("summaries") or {}
    world = s.get("world") or {}
    autopilots = {u: a for u, a in autopilot_summaries(s).items() if a}
    agents = {n[len("agent") :]: v for n, v in s.items() if n.startswith("agent") and v}
    # the agents' tick jitter is the wall clock's: a loop figure only where the loop paces
    # to it (realtime); in lockstep it is how fast the machine was, and changes run to run
    jitter = []
    if run.get("mode") == "realtime":
        jitter = [a["jitter_ms_p99"] for a in agents.values() if a.get("jitter_ms_p99") is not None]
    return {
        "lockstep_timeouts": sum((world.get("lockstep_timeouts") or {}).values()),
        "deadline_misses": world.get("deadline_misses"),
        "stalls": world.get("stalls"),
        "skipped_clocks": {u: a.get("skipped_clocks", 0) for u, a in sorted(autopilots.items())},
        "agent_jitter_ms_p99": max(jitter) if jitter else None,
        "missed_ticks": {u: a.get("missed_ticks", 0) for u, a in sorted(agents.items())},
        "world_scheduling": world.get("scheduling"),
        # what each agent's flight got ([agent] realtime_priority), one entry per kind
        "agent_scheduling": sorted({a["scheduling"] for a in agents.values() if "scheduling" in a})
        if run.get("mode") == "realtime"
        else None,
    }


def health_line(h: dict | None) -> str:
    if not h:
        return "Loop health: not recorded (no process summaries in run.json)."

    def count(v):
        return "—" if v is None else str(v)

    def per(d: dict) -> str:
        total = sum(d.values())
        return f"{total} ({', '.join(f'UAV {u}: {k}' for u, k in d.items())})" if total else "0"

    return (
        f"Loop health: {h['lockstep_timeouts']} lockstep timeouts, "
        f"{count(h['deadline_misses'])} deadline misses, {count(h['stalls'])} stalls; "
        f"clocks skipped by the autopilots {per(h['skipped_clocks'])}; ticks the agents "
        f"passed over {per(h['missed_ticks'])}; agent tick jitter p99 "
        + (
            "n/a (a realtime figure)."
            if h["agent_jitter_ms_p99"] is None
            else f"{h['agent_jitter_ms_p99']:.2f} ms."
        )
        + (f" The world ran at {h['world_scheduling']}." if h.get("world_scheduling") else "")
        + (
            f" The agents ran at {' / '.join(h['agent_scheduling'])}."
            if h.get("agent_scheduling")
            else ""
        )
    )


def _lag_line(lags: dict | None) -> str:
    if not lags:
        return "Receive lag: not recorded."
    parts = [
        f"{name} {v['p50']:.2f} / {v['p99']:.2f} / {v['max']:.2f} ({v['of']})"
        for name, v in lags.items()
    ]
    return (
        "Receive lag of the world's messages (wall clock, p50 / p99 / max ms): "
        + "; ".join(parts)
        + "."
    )


def _fmt(v, digits=4) -> str:
    return "—" if v is None else f"{v:.{digits}f}"


def report_markdown(r: dict, plots: bool = True) -> str:
    lines = [
        f"# {r['scenario']}: tracking report",
        "",
        f"Status **{r['status']}**" + (f" ({r['reason']})" if r.get("reason") else "") + ".",
        f"Mode {r['mode']}, seed {r['seed']}, controller {r['controller']}; "
        f"{r['sim_time_s']:.1f} s of sim time"
        + (
            f" in {r['wall_time_s']:.1f} s ({r['real_time_factor']:.2f}× real time)."
            if r.get("wall_time_s") and r.get("real_time_factor")
            else "."
        ),
        f"Tracking from {r['track_at_s']:.1f} s; steady-state window "
        f"{r['window_s'][0]:.1f}–{r['window_s'][1]:.1f} s (eqs. 48–49, n − 1).",
        health_line(r.get("health")),
        _lag_line(r.get("receive_lag_ms")),
        "",
        "| UAV | mean error (m) | std (m) | max error (m) | max thrust (N) | thrust saturated (s) "
        "| mean tension (N) | ESO tension error (mean, %) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for u in r["uavs"]:
        rel = u["tension_estimate"]["mean_rel_error"]
        lines.append(
            f"| {u['id']} | {_fmt(u['mean_error_m'])} | {_fmt(u['std_error_m'])} | "
            f"{_fmt(u['max_error_m'])} | {_fmt(u['max_thrust_n'], 2)} | "
            f"{_fmt(u['rotor_saturated_s'], 2)} | "
            f"{_fmt(u['tension_n']['mean'], 3)} | {_fmt(None if rel is None else 100 * rel, 1)} |"
        )
    p = r.get("payload")
    if p:
        lines += [
            "",
            "| payload | mean error (m) | std (m) | max error (m) |",
            "|---|---|---|---|",
            f"| true | {_fmt(p['mean_error_m'])} | {_fmt(p['std_error_m'])} | "
            f"{_fmt(p['max_error_m'])} |",
            f"| UWB | {_fmt(p['uwb']['mean_error_m'])} | {_fmt(p['uwb']['std_error_m'])} | "
            f"{_fmt(p['uwb']['max_error_m'])} |",
        ]
    lines += _faults_markdown(r.get("faults") or [])
    lines += _skipped_markdown(r.get("skipped_records"))
    lines += [
        "",
        f"Tether slack events: {r['tether_slack_events']} "
        f"({r['tether_slack_events_window']} in the window). " + _snatch_text(r.get("snatch")),
        "",
        (
            "UAV errors use the true position at each agent tick against the agent's r_id; "
            "`report.json` also has them with the agent's measured position."
            if r.get("truth", "world") == "world"
            else "No world in this run: UAV errors use the agents' measured positions; "
            "thrust, tension and the payload are unknown."
        ),
        "",
        "Time bases: the CSVs' `t_s` is sim time (s). In `vehicle<I>.tlog` each record's "
        "timestamp is the wall clock when the ground station received it (a lockstep run is "
        "faster than real time), and the messages' own `time_boot_ms` is sim time in ms "
        "(t_s = time_boot_ms / 1000): align by `time_boot_ms`, as ArduPilot SITL logs do.",
        "",
        (
            "Plots: " + ", ".join(f"[{p}](plots/{p})" for p in PLOTS)
            if plots
            else "Plots: not made (`tetherlab run --no-plots`); `tetherlab report DIR` makes them."
        ),
        "",
    ]
    return "\n".join(lines)


def _faults_markdown(faults: list[dict]) -> list[str]:
    if not faults:
        return []

    def pair(s):
        if not s or s.get("mean_error_m") is None:
            return "-"
        return f"{s['mean_error_m']:.3f} / {s['max_error_m']:.3f}"

    lines = [
        "",
        "## Injected faults",
        "",
        "The scenario's [[faults]] (docs/faults.md): the UAV's true tracking error (mean / max, "
        "m) over the fault's interval, the same length before it, and after it ends; the other "
        "UAVs' and the payload's; and what followed on the UAV (its vehicle's mode changes and "
        "texts, its agent) within 20 s of the fault's end. The report's window above includes "
        "them.",
        "",
        "| fault | UAV before | during | after | other UAVs during | payload before | during "
        "| what followed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for f in faults:
        ue, pe = f["uav_error"], f["payload_error"]
        others = ", ".join(
            f"{u}: {pair(o['during'])}" for u, o in f.get("other_uav_errors", {}).items()
        )
        followed = "; ".join(f["followed"][:8]) or "-"
        lines.append(
            f"| {f['what']} | {pair(ue['before'])} | {pair(ue['during'])} | "
            f"{pair(ue['after'])} | {others or '-'} | {pair(pe['before'])} | "
            f"{pair(pe['during'])} | {followed} |"
        )
    return lines


def _skipped_markdown(skipped: dict | None) -> list[str]:
    if not skipped or not skipped["counts"]:
        return []
    total = sum(skipped["counts"].values())
    lines = [
        "",
        "## Skipped records",
        "",
        f"{total} line(s) of the run's files do not fit their schema, or are a torn last line "
        "(docs/gcs.md): left out of every figure above.",
        "",
    ]
    lines += [f"- {r['file']} line {r['line']}: {r['why']}" for r in skipped["records"]]
    if total > len(skipped["records"]):
        counts = ", ".join(f"{k}: {v}" for k, v in skipped["counts"].items())
        lines.append(f"- and {total - len(skipped['records'])} more ({counts})")
    return lines


def _snatch_text(s) -> str:
    if not s or not s["events"]:
        return "No snatch load (no slack tether re-engaged)."
    return (
        f"Snatch loads: {s['events']} re-engagement(s), the largest {s['max_impulse_n_s']:.4g} "
        f"N s ({s['body']} at {s['at_t_s']:.3f} s): a peak of about "
        f"{s['max_peak_tension_n']:.4g} N on a line of {s['stiffness_n_m']:g} N/m "
        "(tethers.stiffness_n_m)."
    )


PLOTS = [
    "fig09_3d.png",
    "fig10_payload_error.png",
    "fig11_tension.png",
    "fig12_thrust.png",
    "fig14_tracks_xy.png",
    "fig19_uav_errors.png",
]


def _plots(series: dict, out: Path) -> None:
    """The paper's figures of a run. The errors (figs. 10, 19) have a second column on the
    steady-state window in mm: millimetres under a metre-sized transient are invisible on one
    scale. Every panel has its axes labelled, the window shaded, a title; legends sit outside
    the data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    t, uavs = series["t"], series["uavs"]
    w0, w1 = series["window"]
    t0 = series["track_at"]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]

    def colour(j):
        return colours[j % len(colours)]

    def shade(ax):
        ax.axvspan(w0, w1, color="0.92", zorder=0, label="_window")
        for a, b in series.get("faults", []):  # injected faults: red, to the end if for good
            ax.axvspan(a, b if b is not None else t[-1], color="tab:red", alpha=0.12, zorder=0)

    def save(fig, name, legend_axes=None):
        if legend_axes is not None and legend_axes.get_legend_handles_labels()[0]:
            fig.legend(
                *legend_axes.get_legend_handles_labels(),
                loc="lower center",
                ncol=6,
                fontsize=7,
                frameon=False,
            )
            fig.tight_layout(rect=(0, 0.06, 1, 1))
        else:
            fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for k, u in enumerate(uavs):
        ax.plot(*u["pos"].T, lw=0.8, color=colour(k), label=f"UAV {k + 1}")
    if "p_true" in series:
        ax.plot(*series["p_true"].T, "k", lw=1.0, label="payload")
        tracking = (t >= t0) & (t <= w1)  # r_pd is defined while tracking
        ax.plot(*series["p_des"][tracking].T, "r--", lw=0.8, label="payload desired")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("UAVs and payload (Fig. 9)")
    ax.legend(fontsize=7, loc="upper left")
    save(fig, "fig09_3d.png")

    def errors(axes: str, name: str, title: str, draw) -> None:
        """Per axis a row: the tracking (its start to the window's end) in m, and the
        steady-state window alone in mm. draw(ax, k, scale, span)."""
        fig, axs = plt.subplots(
            len(axes),
            2,
            figsize=(9, 2.1 * len(axes)),
            sharex="col",
            gridspec_kw={"width_ratios": [3, 2]},
        )
        for k, a in enumerate(axes):
            left, right = axs[k]
            draw(left, k, 1.0, (t0, w1))
            draw(right, k, 1e3, (w0, w1))
            left.set_ylabel(f"e_{a} (m)")
            right.set_ylabel(f"e_{a} (mm)")
            shade(left)
            left.set_xlim(t0, w1)
            right.set_xlim(w0, w1)
        axs[0][0].set_title("tracking", fontsize=9)
        axs[0][1].set_title("steady-state window", fontsize=9)
        for ax in axs[-1]:
            ax.set_xlabel("t (s)")
        fig.suptitle(title)
        save(fig, name, axs[0][0])

    def within(tt, span):
        return (tt >= span[0]) & (tt <= span[1])

    def payload_error(ax, k, scale, span):
        if "e_true" not in series:
            return
        tu = series["t_uwb"]
        # under the true curve, light (its 0.1 m noise would hide a mm-scale error: not in
        # the window's panel)
        if tu.size and scale == 1.0:
            m = within(tu, span)
            ax.plot(
                tu[m],
                scale * series["e_uwb"][m, k],
                ".",
                ms=1.5,
                color="0.6",
                alpha=0.5,
                zorder=1,
                label="UWB",
            )
        m = within(t, span)
        ax.plot(
            t[m], scale * series["e_true"][m, k], lw=0.9, color=colour(0), zorder=2, label="true"
        )
        if scale != 1.0:  # the window's own scale: the true error, not the UWB noise
            e = scale * series["e_true"][within(t, (w0, w1)), k]
            if e.size:
                pad = 0.15 * max(float(np.ptp(e)), 1e-3)
                ax.set_ylim(float(e.min()) - pad, float(e.max()) + pad)

    errors("xyz", "fig10_payload_error.png", "Payload tracking error (Fig. 10)", payload_error)

    def uav_error(ax, k, scale, span):
        for j, u in enumerate(uavs):
            m = within(u["t_track"], span)
            ax.plot(
                u["t_track"][m],
                scale * u["err_vec"][m, k],
                lw=0.8,
                color=colour(j),
                label=f"UAV {j + 1}",
            )

    errors("xyz", "fig19_uav_errors.png", "UAV tracking errors (Fig. 19)", uav_error)

    fig, axs = plt.subplots(len(uavs), 1, figsize=(7, 1.5 + 1.6 * len(uavs)), sharex=True)
    axs = np.atleast_1d(axs)
    for k, ax in enumerate(axs):
        s = uavs[k]
        ax.plot(t, s["tension"], lw=0.8, color=colour(0), label="tension (truth)")
        ax.plot(s["t_track"], s["t_est"], lw=0.8, color=colour(1), label="m ||ξ̂|| (ESO)")
        ax.set_ylabel(f"UAV {k + 1} (N)")
        shade(ax)
        # snatches: where the rigid tether took an impulse, with the peak a real line of
        # tethers.stiffness_n_m would carry (off this scale: written, not drawn to it)
        mine = [(ts, peak) for ts, uav, peak in series.get("snatch", []) if uav == k]
        for ts, _ in mine:
            ax.axvline(ts, color="r", lw=0.5, alpha=0.5, zorder=1)
        if mine:  # the largest of the panel's, written beside its line
            ts, peak = max(mine, key=lambda x: x[1])
            ax.annotate(
                f" snatch peak {peak:.0f} N",
                (ts, 0.97),
                fontsize=7,
                color="r",
                xycoords=("data", "axes fraction"),
                ha="left",
                va="top",
            )
    axs[-1].set_xlabel("t (s)")
    fig.suptitle("Tether tension and its estimate (Fig. 11; red: snatch peaks)")
    save(fig, "fig11_tension.png", axs[0])

    fig, ax = plt.subplots(figsize=(7, 3.8))
    for k, u in enumerate(uavs):
        ax.plot(t, u["thrust"], lw=0.8, color=colour(k), label=f"UAV {k + 1}")
    ax.axhline(series["f_max"], color="r", ls="--", lw=0.8, label="f_max")
    shade(ax)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("thrust (N)")
    ax.set_title("UAV thrust against f_max (Fig. 12)")
    save(fig, "fig12_thrust.png", ax)

    fig, axs = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for k, a in enumerate("xy"):
        for j, u in enumerate(uavs):
            axs[k].plot(t, u["pos"][:, k], lw=0.8, color=colour(j), label=f"UAV {j + 1}")
            axs[k].plot(
                u["t_track"],
                u["des"][:, k],
                "--",
                lw=0.7,
                color=colour(j),
                label=f"UAV {j + 1} desired",
            )
        axs[k].set_ylabel(f"{a} (m)")
        shade(axs[k])
    axs[-1].set_xlabel("t (s)")
    fig.suptitle("UAV tracks, actual and desired (Figs. 14-15, 17-18)")
    save(fig, "fig14_tracks_xy.png", axs[0])


def build_report(run_dir: Path, plots: bool = True) -> dict:
    run_dir = Path(run_dir)
    report, series = compute_report(run_dir)
    skipped = report["skipped_records"]
    for r in skipped["records"]:
        print(
            f"tetherlab report: {run_dir / r['file']}:{r['line']}: skipped: {r['why']}",
            file=sys.stderr,
        )
    unnamed = sum(skipped["counts"].values()) - len(skipped["records"])
    if unnamed:
        print(
            f"tetherlab report: {unnamed} more records skipped: {skipped['counts']}",
            file=sys.stderr,
        )
    (run_dir / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    (run_dir / "report.md").write_text(report_markdown(report, plots))
    if plots:
        _plots(series, run_dir / "plots")
    return report


def load_report(run_dir: Path) -> dict:
    p = Path(run_dir) / "report.json"
    if not p.is_file():
        return build_report(run_dir, plots=False)
    return json.loads(p.read_text())


COMPARE_KEYS = ("mean_error_m", "std_error_m", "max_error_m")


def compare_rows(a: dict, b: dict) -> list[tuple[str, dict | None, dict | None]]:
    """Table 2's rows for two reports: every UAV of either run (None where a run has no such
    UAV) and the payload where both have one."""
    ua = {u["id"]: u for u in a["uavs"]}
    ub = {u["id"]: u for u in b["uavs"]}
    rows = [(str(i), ua.get(i), ub.get(i)) for i in sorted(ua.keys() | ub.keys())]
    if a.get("payload") and b.get("payload"):
        rows.append(("payload", a["payload"], b["payload"]))
    return rows


def compare_table(
    a: dict, b: dict, name_a: str = "A", name_b: str = "B", fmt: str = "text", unit: str = "m"
) -> str:
    """Table 2 of the paper for two runs, in m or cm (Table 2's unit): ↓ marks where A is
    better (smaller) than B. fmt: text, markdown, csv or json."""
    scale = {"m": 1.0, "cm": 100.0}[unit]
    rows = compare_rows(a, b)

    def val(u, k):
        return None if u is None or u.get(k) is None else u[k] * scale

    if fmt == "json":
        return json.dumps(
            {
                "unit": unit,
                "runs": [name_a, name_b],
                "rows": [
                    {
                        "uav": label,
                        name_a: {k: val(u, k) for k in COMPARE_KEYS},
                        name_b: {k: val(v, k) for k in COMPARE_KEYS},
                    }
                    for label, u, v in rows
                ],
            },
            indent=1,
        )
    heads = [f"{k.split('_')[0]} error ({unit})" for k in COMPARE_KEYS]
    digits = 4 if unit == "m" else 2
    if fmt == "csv":
        lines = [",".join(["uav", "run", *[h.replace(" ", "_") for h in heads]])]
        for label, u, v in rows:
            for name, x in ((name_a, u), (name_b, v)):
                lines.append(
                    ",".join(
                        [
                            label,
                            name,
                            *[
                                "" if val(x, k) is None else f"{val(x, k):.6g}"
                                for k in COMPARE_KEYS
                            ],
                        ]
                    )
                )
        return "\n".join(lines)

    def cell(x, y, k):
        if val(x, k) is None:
            return "—"
        better = y is not None and val(y, k) is not None and val(x, k) < val(y, k)
        return f"{val(x, k):.{digits}f}" + (" (↓)" if better else "")

    if fmt == "markdown":
        lines = ["| UAV | run | " + " | ".join(heads) + " |", "|" + "---|" * (2 + len(heads))]
        for label, u, v in rows:
            lines.append(
                f"| {label} | {name_a} | " + " | ".join(cell(u, v, k) for k in COMPARE_KEYS) + " |"
            )
            lines.append(
                f"|  | {name_b} | " + " | ".join(cell(v, None, k) for k in COMPARE_KEYS) + " |"
            )
        return "\n".join(lines)
    lines = [f"{'UAV':<8} {'run':<24} " + " ".join(f"{h:>16}" for h in heads)]
    for label, u, v in rows:
        lines.append(
            f"{label:<8} {name_a[:24]:<24} "
            + " ".join(f"{cell(u, v, k):>16}" for k in COMPARE_KEYS)
        )
        lines.append(
            f"{'':<8} {name_b[:24]:<24} "
            + " ".join(f"{cell(v, None, k):>16}" for k in COMPARE_KEYS)
        )
    return "\n".join(lines)
