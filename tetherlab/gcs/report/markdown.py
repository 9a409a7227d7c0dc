"""report.md: the report's figures as a user reads them, with the loop's health."""

from __future__ import annotations

from .plots import PLOTS


def per_uav(d: dict) -> str:
    """A count per UAV: the total, and each UAV's when there are any."""
    total = sum(d.values())
    return f"{total} ({', '.join(f'UAV {u}: {k}' for u, k in d.items())})" if total else "0"


def health_line(h: dict | None) -> str:
    if not h:
        return "Loop health: not recorded (no process summaries in run.json)."

    def count(v):
        return "—" if v is None else str(v)

    return (
        f"Loop health: {h['lockstep_timeouts']} lockstep timeouts, "
        f"{count(h['deadline_misses'])} deadline misses, {count(h['stalls'])} stalls; "
        f"clocks skipped by the autopilots {per_uav(h['skipped_clocks'])}; ticks the agents "
        f"passed over {per_uav(h['missed_ticks'])}; agent tick jitter p99 "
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
        + _px4_line(h)
    )


def _px4_line(h: dict) -> str:
    """PX4's round trips (SITL or HITL) and a HITL run's late frames, where there are."""
    out = ""
    rts = h.get("px4_round_trip_ms") or {}
    if rts:
        out += (
            " PX4 round trip HIL_SENSOR to HIL_ACTUATOR_CONTROLS p50 / p99: "
            + ", ".join(f"UAV {u} {v['p50']:.2f} / {v['p99']:.2f} ms" for u, v in rts.items())
            + "."
        )
    if h.get("hitl_late_frames") is not None:
        out += f" Frames flown on late board outputs: {per_uav(h['hitl_late_frames'])}."
    return out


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


def _estimates_markdown(uavs: list[dict]) -> list[str]:
    """The ESO's tether-force estimate m ξ̂ against the truth, over the window."""
    rows = [(u["id"], u["tension_estimate"]) for u in uavs if u.get("tension_estimate")]
    if not rows:
        return []
    lines = [
        "",
        "ESO estimate against truth over the window: tension T̂ = m ||ξ̂|| against the true "
        "T (error T̂ − T), and the force m ξ̂ against the tether's true pull −T q "
        "(ξ̂ also carries the disturbance d / m, which the world does not record). Lag: the "
        "delay of the true tension T̂ matches best (where the two RMS figures are close, "
        "the error is not a delay and the lag says little).",
        "",
        "| UAV | T̂ − T mean (N) | std (N) | mean abs (%) | lag (s) | RMS at 0 / at lag (N) "
        "| ‖m ξ̂ + T q‖ mean (N) | direction error mean / max (°) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, e in rows:
        lines.append(
            f"| {i} | {_fmt(e['mean_error_n'], 3)} | {_fmt(e['std_error_n'], 3)} | "
            f"{_fmt(100 * e['mean_rel_error'], 1)} | {_fmt(e['lag_s'], 2)} | "
            f"{_fmt(e['rms_error_n'], 3)} / {_fmt(e['rms_error_at_lag_n'], 3)} | "
            f"{_fmt(e['force_error_n']['mean'], 3)} | "
            f"{_fmt(e['direction_error_deg']['mean'], 1)} / "
            f"{_fmt(e['direction_error_deg']['max'], 1)} |"
        )
    return lines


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
        rel = (u["tension_estimate"] or {}).get("mean_rel_error")
        lines.append(
            f"| {u['id']} | {_fmt(u['mean_error_m'])} | {_fmt(u['std_error_m'])} | "
            f"{_fmt(u['max_error_m'])} | {_fmt(u['max_thrust_n'], 2)} | "
            f"{_fmt(u['rotor_saturated_s'], 2)} | "
            f"{_fmt(u['tension_n']['mean'], 3)} | {_fmt(None if rel is None else 100 * rel, 1)} |"
        )
    lines += _estimates_markdown(r["uavs"])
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
            "Plots: "
            + ", ".join(
                f"[{p}](plots/{p})"
                for p in PLOTS
                if p != "formation_3d.png" or r.get("payload") is not None  # free UAVs: none
            )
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
