"""A run's verdict (tetherlab.gcs.verdict): `completed` only when the run's invariants hold."""

import pytest

from tetherlab.gcs.verdict import Status, judge

SCENARIO = {"report": {"settle_s": 20.0, "max_mean_error_m": 0.5}}


def _report(*errors):
    return {"uavs": [{"id": i + 1, "mean_error_m": e} for i, e in enumerate(errors)]}


def _run(world=None, **autopilots):
    return {"status": "completed", "reason": None, "summaries": {"world": world, **autopilots}}


def test_a_good_run_is_completed():
    v = judge(
        _run({"lockstep_timeouts": {"1": 0}, "dropped_commands": {}}), _report(0.01), SCENARIO
    )
    assert v.status is Status.COMPLETED and v.reason is None


def test_metres_of_tracking_error_are_not_completed():
    v = judge(_run(), _report(0.008, 2.23, 0.009), SCENARIO)
    assert v.status is Status.DEGRADED
    assert v.reasons == ["UAV 2: mean tracking error 2.230 m > report.max_mean_error_m = 0.5 m"]


def test_a_uav_that_never_tracked_fails_the_run():
    v = judge(_run(), _report(0.01, None), SCENARIO)
    assert v.status is Status.FAILED and "UAV 2 has no tracking sample" in v.reason


def test_stalls_drops_and_rejections_degrade_the_run():
    world = {"lockstep_timeouts": {"1": 0, "2": 40}, "dropped_commands": {"malformed": 3}}
    ap = {"bad_frames": 0, "rejected_signature": 2, "rejected_targets": 0}
    v = judge(_run(world, autopilot2=ap), _report(0.01, 0.01), SCENARIO)
    assert v.status is Status.DEGRADED
    assert v.reasons == [
        "lockstep timeouts (UAV: count) {'2': 40}",
        "the world dropped actuator commands {'malformed': 3}",
        "autopilot2 rejected MAVLink input {'rejected_signature': 2}",
    ]


def test_the_launcher_s_failure_stays_a_failure_with_its_reason():
    run = {"status": "failed", "reason": "agent2 exited with code 1", "summaries": {}}
    v = judge(run, _report(None, None), SCENARIO)
    assert v.status is Status.FAILED and v.reasons == ["agent2 exited with code 1"]


def test_a_report_made_again_judges_from_the_launcher_not_from_its_last_verdict():
    """`tetherlab run` writes its verdict into run.json's status; `tetherlab report` on that
    directory again reads the launcher's own outcome (`launcher`), so a degraded run stays
    degraded with its reasons once, and a launcher's failure stays a failure."""
    degraded = _run()
    degraded.update(status="degraded", reason="UAV 2: mean tracking error 2.230 m > ...")
    degraded["launcher"] = {"status": "completed", "reason": None}
    v = judge(degraded, _report(0.008, 2.23), SCENARIO)
    assert v.status is Status.DEGRADED
    assert v.reasons == ["UAV 2: mean tracking error 2.230 m > report.max_mean_error_m = 0.5 m"]
    failed = {**degraded, "launcher": {"status": "failed", "reason": "agent2 exited with code 1"}}
    v = judge(failed, _report(0.008, 2.23), SCENARIO)
    assert v.status is Status.FAILED and v.reasons[0] == "agent2 exited with code 1"
    world = {"dropped_samples": {"agent1 state": 2}}  # the world's drops count as others'
    v = judge(_run(world), _report(0.01), SCENARIO)
    assert v.reasons == ["world dropped malformed bus samples {'agent1 state': 2}"]


def test_a_hosted_autopilot_s_rejections_count_too():
    world = {"autopilots": {"2": {"bad_frames": 5, "rejected_signature": 0}}}
    v = judge(_run(world), _report(0.01, 0.01), SCENARIO)
    assert v.reasons == ["autopilot2 rejected MAVLink input {'bad_frames': 5}"]


def test_a_long_start_up_is_not_a_stall(monkeypatch):
    """Issue 11: 16 agents planning on two cores kept sim time at 0 for over a minute before
    the world stepped, and the stall check counted that wait: the run failed as stalled as
    soon as it stepped. The check counts from start(), once the world steps."""
    from tetherlab.gcs import rehearsal

    now = [0.0]
    monkeypatch.setattr(rehearsal.time, "monotonic", lambda: now[0])
    watch = rehearsal.StallWatch(60.0)
    for t in range(0, 90, 5):  # a start-up at sim time 0 for 90 s of wall time
        now[0] = float(t)
        watch.sample(0.0, [])
    watch.start()
    now[0] = 90.0
    watch.sample(0.0, [])
    watch.check()  # stepping has just begun: no stall
    for t in range(95, 160, 5):  # then sim time stands still for a minute: a stall
        now[0] = float(t)
        watch.sample(0.0, [])
    with pytest.raises(rehearsal.RunStalled, match="stalled: sim time advanced 0.00 s"):
        watch.check()


def test_the_agents_scheduling_is_said_once_a_kind_their_levels_a_range():
    from tetherlab.gcs.report.compute import scheduling_kinds

    refused = "normal (SCHED_FIFO {} refused: Operation not permitted)"
    got = [f"SCHED_FIFO {k}" for k in (16, 3, 9)] + [refused.format(k) for k in (2, 12)]
    assert scheduling_kinds([*got, "normal", None, "SCHED_FIFO 7"]) == sorted(
        ["SCHED_FIFO 3-16", refused.format("2-12"), "normal"]
    )
    assert scheduling_kinds(["SCHED_FIFO 5"] * 3) == ["SCHED_FIFO 5"]
    assert scheduling_kinds([]) == []


def test_the_report_says_how_well_the_loop_held():
    """A realtime run with skipped clocks, deadline misses and late ticks says so in its
    report (issue 16: such a run once reported none of it), from every process's summary."""
    from tetherlab.gcs.report import health_line, run_health

    run = {
        "mode": "realtime",
        "summaries": {
            "world": {
                "lockstep_timeouts": {"1": 0, "2": 3},
                "deadline_misses": 58,
                "stalls": 1,
                "scheduling": "normal (SCHED_FIFO 10 refused: Operation not permitted)",
                "autopilots": {"1": {"skipped_clocks": 803}, "2": {"skipped_clocks": 848}},
            },
            "autopilot3": {"skipped_clocks": 0},
            "agent1": {
                "uav": 1,
                "jitter_ms_p99": 11.2,
                "missed_ticks": 2,
                "scheduling": "SCHED_FIFO 2",
            },
            "agent2": {
                "uav": 2,
                "jitter_ms_p99": 13.0,
                "missed_ticks": 0,
                "scheduling": "SCHED_FIFO 1",
            },
            "gcs": {},
        },
    }
    h = run_health(run)
    assert h == {
        "lockstep_timeouts": 3,
        "deadline_misses": 58,
        "stalls": 1,
        "skipped_clocks": {"1": 803, "2": 848, "3": 0},
        "agent_jitter_ms_p99": 13.0,
        "missed_ticks": {"1": 2, "2": 0},
        "world_scheduling": "normal (SCHED_FIFO 10 refused: Operation not permitted)",
        "agent_scheduling": ["SCHED_FIFO 1-2"],  # a level each (runtime/sched.py)
        "px4_round_trip_ms": {},  # no PX4 flew
        "hitl_late_frames": None,  # no board in the loop
    }
    line = health_line(h)
    assert "The world ran at normal (SCHED_FIFO 10 refused: Operation not permitted)." in line
    assert "The agents ran at SCHED_FIFO 1-2." in line
    assert "3 lockstep timeouts, 58 deadline misses, 1 stalls" in line
    assert "1651 (UAV 1: 803, UAV 2: 848, UAV 3: 0)" in line and "p99 13.00 ms" in line
    assert "not recorded" in health_line(None)
    # in lockstep the ticks' wall intervals are the machine's speed, not the loop's; the
    # world asks for its scheduling in both modes ([world] lockstep_nice)
    lockstep = run_health({**run, "mode": "lockstep"})
    assert lockstep["agent_jitter_ms_p99"] is None and lockstep["agent_scheduling"] is None
    assert lockstep["world_scheduling"] == h["world_scheduling"]


def test_a_hitl_run_s_health_gives_the_boards_round_trips_and_late_frames():
    from tetherlab.gcs.report import health_line, run_health

    rt = {"p50": 0.68, "p99": 2.51, "max": 13.7, "of": 30545}
    world = {
        "px4_round_trip_ms": {"1": rt, "2": None},  # UAV 2's board never answered
        "px4_hitl": {
            "1": {"device": "/dev/ttyACM0", "late_frames": 0},
            "2": {"device": "/dev/ttyACM1", "late_frames": 7},
        },
    }
    h = run_health({"mode": "realtime", "summaries": {"world": world}})
    assert h["px4_round_trip_ms"] == {"1": {"p50": 0.68, "p99": 2.51}}
    assert h["hitl_late_frames"] == {"1": 0, "2": 7}
    line = health_line(h)
    assert "HIL_SENSOR to HIL_ACTUATOR_CONTROLS p50 / p99: UAV 1 0.68 / 2.51 ms." in line
    assert "Frames flown on late board outputs: 7 (UAV 1: 0, UAV 2: 7)." in line


def test_a_realtime_run_that_fell_behind_is_degraded_with_its_figures():
    """Issue 32: a normal user's realtime run on a busy machine (RTF 0.77, 7,192 deadline
    misses, 45 stalls) ended `completed`. Each way of falling behind degrades it, naming the
    figure; a run that kept the clock (a few late frames, RTF 0.999) stays completed."""
    sc = {**SCENARIO, "world": {"mode": "realtime", "speedup": 1.0}}
    kept = {"real_time_factor": 0.999, "speedup": 1.0, "frames": 45_000, "deadline_misses": 40}
    agent = {"uav": 1, "ticks": 900, "missed_ticks": 2}
    run = {**_run(kept, agent1=agent), "mode": "realtime"}
    assert judge(run, _report(0.01), sc).status is Status.COMPLETED
    behind = {**kept, "real_time_factor": 0.77, "stalls": 45, "deadline_misses": 7192}
    run = {**_run(behind, agent1={"uav": 1, "ticks": 900, "missed_ticks": 60}), "mode": "realtime"}
    v = judge(run, _report(0.01), sc)
    assert v.status is Status.DEGRADED
    assert v.reasons == [
        "realtime fell behind: real-time factor 0.770 for a pace of 1 "
        "(world.realtime_rtf_tolerance = 0.02)",
        "realtime fell behind: 45 stall(s) of the world's loop",
        "realtime fell behind: 7192 of 45000 frames late by over a control period "
        "(15.98 % > world.realtime_max_late_share = 0.01)",
        "realtime fell behind: agent1 passed over 60 of 960 tracking ticks "
        "(> world.realtime_max_late_share = 0.01)",
    ]
    # at 3x, an RTF of 2.5 is behind; in lockstep there is no clock to keep
    fast = {**kept, "speedup": 3.0, "real_time_factor": 2.5}
    assert "pace of 3" in judge({**_run(fast), "mode": "realtime"}, _report(0.01), sc).reason
    lockstep = {**_run(behind), "mode": "lockstep"}
    assert judge(lockstep, _report(0.01), {**sc, "world": {"mode": "lockstep"}}).reasons == []


def test_a_summary_that_does_not_fit_its_schema_makes_the_run_degraded_naming_it():
    """Each process's summary is read by its schema (bus/schemas.py): a count that is no
    count, an agent summary without its UAV, is named, not taken for a figure or a crash."""
    run = _run({"lockstep_timeouts": {"1": "many"}}, agent2={"ticks": 3})
    v = judge(run, _report(0.01), SCENARIO)
    assert v.status is Status.DEGRADED
    assert "world: key 'lockstep_timeouts.1'" in v.reason and "agent2: key 'uav'" in v.reason
    hosted = {"autopilots": {"2": {"bad_frames": 3, "uptime_s": 9.0}}}  # other keys are kept
    v = judge(_run(hosted), _report(0.01, 0.01), SCENARIO)
    assert v.reasons == ["autopilot2 rejected MAVLink input {'bad_frames': 3}"]


def test_a_process_killed_at_the_end_or_a_missing_world_summary_degrades_the_run():
    """Issue 32: a fresh clone's first run under two CPU hogs ended `completed` with its
    world killed at the stop (exit -9) and no world summary: no real-time factor, no loop
    health. Either now degrades the run, naming it."""
    run = _run(None)
    run["exit_codes"] = {"world": -9, "gcs": 0}
    run["killed_at_stop"] = ["world"]
    v = judge(run, _report(0.01), SCENARIO)
    assert v.status is Status.DEGRADED
    assert v.reasons == [
        "world did not stop after the run's end and was killed (SIGKILL): what its summary "
        "would say is missing"
    ]
    run = _run(None)
    run["exit_codes"] = {"world": 0, "gcs": 0}
    v = judge(run, _report(0.01), SCENARIO)
    assert v.reasons == ["the world's summary is missing: no real-time factor, no loop health"]
    # no world among the processes (vehicles flown elsewhere): nothing is missing
    run = _run(None)
    run["exit_codes"] = {"gcs": 0, "agent1": 0}
    assert judge(run, _report(0.01), SCENARIO).status is Status.COMPLETED
