"""The report's figures, from a run directory's recorded data alone (files.py reads it).

Errors are eqs. 48-49: the mean d̄ and the standard deviation σ (n − 1) of ||r − r_d||, and
its maximum, over the steady-state window [track_at + settle_s, track_at + track_s] of sim
time. UAV I: the true position (truth.csv) at each of the agent's ticks against the r_id the
agent flew to (agent<I>.csv), and the same with the agent's measured position. Payload: the
true position (truth.csv) and the UWB one (uwb.csv) against r_pd(t − track_at). Thrust and
tension come from truth.csv; the ESO's tether-force estimate is m_i ||ξ̂_i|| (ξ of eq. 34 is
−T_i q_i / m_i plus the disturbance per unit mass), checked against the true tension and, as
a vector, against the tether's true pull −T_i q_i (q_i from the payload to UAV I, truth.csv's
positions): ξ̂ carries d_i / m_i too, which the world does not record, so what is left is
the disturbance and the estimate's own error together. The estimate's lag is the delay of
the true tension that it matches best (least RMS difference, 0-2 s)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ...bus import schemas
from ...bus.records import (
    TRUTH_TAIL,
    agent_columns_of,
    uav_column,
)
from ...bus.schemas import RunSummaries
from ...model.trajectory import Sinusoid
from ...scenario.faults import FaultWindow, fault_windows
from ...scenario.schema import FaultSection, SinusoidTrajectory
from ...view import scene
from ..verdict import judge
from .files import _RunFiles


def _interp(t, tt, values):
    return np.column_stack([np.interp(t, tt, values[:, k]) for k in range(values.shape[1])])


def _stats(err: np.ndarray) -> dict:
    if err.size == 0:
        return {"mean_error_m": None, "std_error_m": None, "max_error_m": None, "samples": 0}
    return {
        "mean_error_m": float(err.mean()),
        "std_error_m": float(err.std(ddof=1)) if err.size > 1 else 0.0,
        "max_error_m": float(err.max()),
        "samples": int(err.size),
    }


def _read_run(d: Path) -> tuple[dict, dict, dict, dict]:
    """config.json, mission.json (or the scenario's mission), run.json and the world's
    summary of a run directory; where the roles ran apart (no launcher), the summaries the
    ground station kept."""
    cfg = json.loads((d / "config.json").read_text())
    sc = cfg["scenario"]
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
    return cfg, mission, run, world


ESTIMATE_LAG_MAX_S = 2.0  # the delays the estimate is matched against: 0 to 20 ticks at 10 Hz
ESTIMATE_LAG_STEP_S = 0.01


def _true_pull(ta, tt, tension, pos, payload) -> np.ndarray:
    """The tether's true force on the UAV at times `ta`, N (ENU): −T q, q from the payload."""
    q = _interp(ta, tt, pos) - _interp(ta, tt, payload)
    q /= np.maximum(np.linalg.norm(q, axis=1), 1e-9)[:, None]
    return -np.interp(ta, tt, tension)[:, None] * q


def _force_error(ta, xi, tt, tension, pos, payload, mass) -> np.ndarray:
    return np.linalg.norm(mass * xi - _true_pull(ta, tt, tension, pos, payload), axis=1)


def _estimate_vs_truth(ta, xi, tt, tension, pos, payload, mass) -> dict:
    """The ESO's tether-force estimate against the truth over the window's ticks `ta`:
    (ξ̂ at the ticks, ENU m/s²; the truth's time, tension, UAV and payload positions)."""
    t_true = np.interp(ta, tt, tension)
    t_est = mass * np.linalg.norm(xi, axis=1)
    err = t_est - t_true
    rel = np.abs(err) / np.maximum(t_true, 1e-6)
    lags = np.arange(0.0, ESTIMATE_LAG_MAX_S + 1e-9, ESTIMATE_LAG_STEP_S)
    rms = [float(np.sqrt(np.mean((t_est - np.interp(ta - lag, tt, tension)) ** 2))) for lag in lags]
    best = int(np.argmin(rms))
    pull = _true_pull(ta, tt, tension, pos, payload)
    force_err = np.linalg.norm(mass * xi - pull, axis=1)
    cos = np.einsum("ij,ij->i", mass * xi, pull) / np.maximum(
        t_est * np.linalg.norm(pull, axis=1), 1e-12
    )
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return {
        "mean_error_n": float(err.mean()),  # signed: over (+) or under (−) the true tension
        "std_error_n": float(err.std(ddof=1)) if err.size > 1 else 0.0,
        "mean_abs_error_n": float(np.abs(err).mean()),
        # the mean error over the mean tension, not the mean of each tick's ratio: a line
        # that goes slack for a moment (true T = 0) would make that one tick's ratio endless
        "mean_rel_error": float(np.abs(err).mean() / max(float(t_true.mean()), 1e-6)),
        "p95_rel_error": float(np.percentile(rel, 95)),
        "lag_s": float(lags[best]),
        "rms_error_n": rms[0],
        "rms_error_at_lag_n": rms[best],
        "force_error_n": {"mean": float(force_err.mean()), "max": float(force_err.max())},
        "direction_error_deg": {"mean": float(angle.mean()), "max": float(angle.max())},
        "ticks": int(ta.size),
    }


def _uav_figures(i, files, truth, window, in_w, has_truth, mass, saturated):
    """UAV I's figures (eqs. 48-49 over the window, thrust, tension and its estimate), its
    series for the plots, and (tick times, true error) for the faults' effects."""
    w0, w1 = window
    tt = truth["t_s"]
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
    err_meas = np.linalg.norm(meas - des, axis=1)
    t_est = mass * np.linalg.norm(xi, axis=1)
    payload = np.column_stack([truth[c] for c in TRUTH_TAIL[:3]]) if has_truth else None
    known = has_truth and ta.size > 0 and tt.size > 0  # a truth to hold the ticks against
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
        "tension_estimate": (
            _estimate_vs_truth(ta[sel], xi[sel], tt, tension, pos, payload, mass)
            if known and sel.any()
            else None
        ),
    }
    uav_series = {
        "pos": pos,
        "thrust": thrust,
        "tension": tension,
        "t_track": ta,
        "des": des,
        "err_vec": true_at - des,
        "t_est": t_est,
        # the estimate's errors at the tracking ticks (NaN without truth)
        "t_est_error": t_est - np.interp(ta, tt, tension) if known else t_est * np.nan,
        "force_error": (
            _force_error(ta, xi, tt, tension, pos, payload, mass) if known else t_est * np.nan
        ),
    }
    return u, uav_series, (ta, err)


def _run_events(files, n: int, end_s: float) -> list[dict]:
    """The run's events in sim time: the world's, and those the station recorded (phases,
    an agent lost, the vehicles' own), each vehicle's up to the mission's end or, whose agent
    was lost, up to its disarm on its own failsafes."""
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
    return events


def compute_report(run_dir: Path) -> tuple[dict, dict]:
    """(report.json's content, the series the plots need)."""
    d = Path(run_dir)
    cfg, mission, run, world = _read_run(d)
    sc = cfg["scenario"]
    n = sc["uav"]["count"]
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
        u, uav_series, errors_at[i] = _uav_figures(
            i, files, truth, (w0, w1), in_w, has_truth, mass, saturated
        )
        uavs.append(u)
        series["uavs"].append(uav_series)
    # the mission ends at the agents' last state (sim time); the world may run on a little
    # until the launcher stops it, and that tail is not part of the run's figures
    end_s = max(
        float(files.table(f"agent{i}.csv")["t_s"].max(initial=0.0)) for i in range(1, n + 1)
    )
    events = _run_events(files, n, end_s)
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
        if sc.get("tethers") is not None:  # the formation's shape (plots: formation_3d.png)
            pos = np.stack([u["pos"] for u in series["uavs"]], 1)
            quat = np.stack(
                [np.column_stack([truth[f"uav{i}_q{a}"] for a in "wxyz"]) for i in range(1, n + 1)],
                1,
            )
            tension = np.stack([u["tension"] for u in series["uavs"]], 1)
            parted = scene.parted_at(events, n)
            series["ties"] = scene.tie_points(pos, quat, sc["tethers"]["attachment_m"])
            series["tether_state"] = scene.tether_states(tt, tension, parted)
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


def _uav_order(item) -> int:
    """A summary's (UAV as text, value) by the UAV's number (10 after 9)."""
    return int(item[0]) if item[0].isdigit() else 0


def scheduling_kinds(got: list[str | None]) -> list[str]:
    """What the agents' flights got, one entry per kind: their SCHED_FIFO levels (an agent
    has its own, runtime/sched.py) as one range, "SCHED_FIFO 1-16", granted or refused."""
    levels: dict[str, list[int]] = {}
    for g in filter(None, got):
        match = _FIFO_LEVEL.search(g)
        kind = g if match is None else g[: match.start(1)] + "\0" + g[match.end(1) :]
        levels.setdefault(kind, []).extend([] if match is None else [int(match[1])])
    out = []
    for kind, lv in levels.items():
        if not lv:
            out.append(kind)
        else:
            span = str(lv[0]) if min(lv) == max(lv) else f"{min(lv)}-{max(lv)}"
            out.append(kind.replace("\0", span))
    return sorted(out)


_FIFO_LEVEL = re.compile(r"SCHED_FIFO (\d+)")


def run_health(run: dict) -> dict:
    """How well the loop held, from every process's summary in run.json (read by its schema,
    as the verdict reads them): the figures are worth what these are (a realtime run whose
    autopilots skipped clocks or whose agents' ticks came late says so here, even when its
    errors look good)."""
    s = RunSummaries(run.get("summaries"))
    world = s.world
    realtime = run.get("mode") == "realtime"
    # the agents' tick jitter is the wall clock's: a loop figure only where the loop paces
    # to it (realtime); in lockstep it is how fast the machine was, and changes run to run
    jitter = [a.jitter_ms_p99 for a in s.agents.values() if a.jitter_ms_p99 is not None]
    return {
        "lockstep_timeouts": sum(world.lockstep_timeouts.values()) if world else 0,
        "deadline_misses": world.deadline_misses if world else None,
        "stalls": world.stalls if world else None,
        "skipped_clocks": {str(u): a.skipped_clocks for u, a in sorted(s.autopilots.items())},
        "agent_jitter_ms_p99": max(jitter) if realtime and jitter else None,
        "missed_ticks": {str(u): a.missed_ticks or 0 for u, a in sorted(s.agents.items())},
        "world_scheduling": world.scheduling if world else None,
        # what each agent's flight got ([agent] realtime_priority), one entry per kind
        "agent_scheduling": scheduling_kinds([a.scheduling for a in s.agents.values()])
        if realtime
        else None,
        # PX4 (SITL or HITL boards): HIL_SENSOR to HIL_ACTUATOR_CONTROLS, wall ms, by UAV
        "px4_round_trip_ms": {
            u: {"p50": rt.p50, "p99": rt.p99}
            for u, rt in sorted((world.px4_round_trip_ms or {}).items(), key=_uav_order)
            if rt is not None
        }
        if world
        else {},
        # HITL: frames flown on board outputs older than px4_hitl.late_after_s, by UAV
        "hitl_late_frames": {
            u: link.late_frames for u, link in sorted(world.px4_hitl.items(), key=_uav_order)
        }
        if world and world.px4_hitl
        else None,
    }
