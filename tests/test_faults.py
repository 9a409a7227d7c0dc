"""Faults injected on purpose ([[faults]], `run --fault`): how they are given and refused, what
each does to a sample, a sensor and the physics, and two whole rehearsals with every kind,
each checked on what the run recorded (truth, the agents' records, the vehicles' MAVLink)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from procs import REPO
from test_rehearsal import _config, _rehearse_together

from tetherlab.bus import messages as m
from tetherlab.bus.records import agent_columns_of, uav_column
from tetherlab.cli import with_faults
from tetherlab.gcs.report import read_table
from tetherlab.scenario import ConfigError, load_config, parse_faults, parse_overrides, set_args
from tetherlab.scenario.faults import fault_windows, kill_step, sample_arrival_step
from tetherlab.scenario.schema import FaultSection
from tetherlab.world.sensors import RtkSensor, Snapshot

G = 9.80665

# ---- given and refused ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("fault", "says"),
    [
        ('kind = "link_down"\nuav = 4\nat_s = 1\nduration_s = 2', "faults[0].uav' = 4"),
        ('kind = "link_down"\nuav = 1\nat_s = 1', "faults[0].duration_s': missing"),
        ('kind = "tether_break"\nuav = 1\nat_s = 1\nduration_s = 2', "is for good"),
        ('kind = "link_burst"\nuav = 1\nat_s = 1\nduration_s = 2', "needs a loss or a delay_s"),
        ('kind = "link_down"\nuav = 1\nat_s = 1\nduration_s = 2\nloss = 0.5', "a link_burst's"),
        (
            'kind = "sensor_outage"\nuav = 1\nat_s = 1\nduration_s = 2\nsensor = "rtk"',
            "faults[0].sensor' = 'rtk': the scenario's position sensors are ['optitrack']",
        ),
        ('kind = "sensor_outage"\nuav = 1\nat_s = 1\nduration_s = 2', "names its sensor"),
        ('kind = "agent_kill"\nuav = 1\nat_s = 500', "faults[0].at_s' = 500"),
        ('kind = "link_cut"\nuav = 1\nat_s = 1', "faults[0].kind' = 'link_cut'"),
    ],
)
def test_a_bad_fault_is_refused_naming_its_key(tmp_path, fault, says):
    path = tmp_path / "s.toml"
    path.write_text((REPO / "configs" / "simulation.toml").read_text() + f"\n[[faults]]\n{fault}\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert says in str(err.value) and str(path) in str(err.value)


def test_twice_killed_and_a_tether_without_tethers_are_refused(tmp_path):
    repo = REPO
    sim = tmp_path / "sim.toml"
    kill = '\n[[faults]]\nkind = "agent_kill"\nuav = 2\nat_s = 1\n'
    sim.write_text((repo / "configs" / "simulation.toml").read_text() + kill + kill)
    with pytest.raises(ConfigError, match=r"faults\[1\].uav' = 2: that agent is killed twice"):
        load_config(sim)
    single = tmp_path / "single.toml"
    single.write_text(
        (repo / "configs" / "single.toml").read_text()
        + '\n[[faults]]\nkind = "tether_break"\nuav = 1\nat_s = 1\n'
    )
    with pytest.raises(ConfigError, match="the scenario has no tethers"):
        load_config(single)


def test_command_line_faults_join_the_file_s_and_reach_every_process_unchanged(tmp_path):
    path = _config(
        tmp_path,
        "simulation.toml",
        extra='\n[[faults]]\nkind = "tether_break"\nuav = 3\nat_s = 12.5\n',
    )
    cfg = load_config(path)
    sets = with_faults(
        cfg,
        {},
        ["link_burst:uav=2,at_s=3,duration_s=5,loss=0.25,delay_s=0.3", "agent_kill:uav=1,at_s=4"],
    )
    faults = load_config(path, sets).scenario.faults
    assert [f.kind for f in faults] == ["tether_break", "link_burst", "agent_kill"]
    assert faults[1] == FaultSection(
        kind="link_burst", uav=2, at_s=3.0, duration_s=5.0, loss=0.25, delay_s=0.3
    )
    # what a child process is given (--set faults=[...], TOML) is the same list
    args = set_args(sets)
    child = parse_overrides([a for a in args if a != "--set"])
    assert load_config(path, child).scenario.faults == faults
    with pytest.raises(ConfigError, match="expected KIND:KEY=VALUE"):
        parse_faults(["link_down:uav2"])


# ---- what each fault does to a sample, a sensor, a tether ---------------------------------


def _windows(*faults, track_at=2.0):
    return fault_windows([FaultSection(**f) for f in faults], track_at)


def test_a_link_burst_loses_its_share_and_delays_the_rest_by_its_delay():
    rate, seed = 200, 7
    w = _windows(
        {
            "kind": "link_burst",
            "uav": 2,
            "at_s": 1.0,
            "duration_s": 50.0,
            "loss": 0.3,
            "delay_s": 0.104,
        },
        {"kind": "link_down", "uav": 1, "at_s": 1.0, "duration_s": 1.0},
    )
    steps = range(int(3.0 * rate), int(53.0 * rate))  # [3, 53) s: inside the burst
    fates = [sample_arrival_step(w, seed, 2, k, rate) for k in steps]
    lost = sum(f is None for f in fates)
    n = len(fates)
    assert abs(lost / n - 0.3) < 4 * math.sqrt(0.3 * 0.7 / n)  # binomial, 4 σ
    # 0.104 s at 200 Hz: 20.8 steps, so 21 (a sample is not there before its time)
    assert {f - k for f, k in zip(fates, steps, strict=True) if f is not None} == {21}
    # the fate is the sample's own: asked again (another tick), the same
    assert fates[:50] == [sample_arrival_step(w, seed, 2, k, rate) for k in steps[:50]]
    # outside the burst, and another UAV's link: untouched; a link down loses everything
    assert sample_arrival_step(w, seed, 2, int(2.9 * rate), rate) == int(2.9 * rate)
    assert sample_arrival_step(w, seed, 2, int(53.0 * rate), rate) == int(53.0 * rate)
    assert sample_arrival_step(w, seed, 3, 700, rate) == 700
    assert [sample_arrival_step(w, seed, 1, k, rate) for k in (600, 799, 800)] == [None, None, 800]


def test_a_kill_falls_on_the_first_step_at_or_after_its_time():
    w = _windows({"kind": "agent_kill", "uav": 2, "at_s": 1.2345}, track_at=10.0)
    assert kill_step(w, 2, 200) == math.ceil(11.2345 * 200)
    assert kill_step(w, 1, 200) is None


def test_an_rtk_outage_reports_no_fix_and_leaves_the_noise_after_it_as_it_was():
    cfg = load_config(REPO / "configs" / "outdoor.toml")
    (rtk,) = cfg.position_sensors
    a = RtkSensor(rtk, 200, 2, np.random.default_rng(5))
    b = RtkSensor(rtk, 200, 2, np.random.default_rng(5))
    pos, vel = np.array([[0.0, 0.0, 10.0], [15.0, 0.0, 10.0]]), np.zeros((2, 3))
    quat, omega = np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros((2, 3))

    def run(sensor, steps, out_from=None, out_to=None):
        got = []
        for k in steps:
            if k == out_from:
                sensor.faulted.add(1)
            if k == out_to:
                sensor.faulted.discard(1)
            sensor.sample(Snapshot(k, pos, vel, quat, omega, None, np.zeros(3)))
            got += [msg for s in sensor.pop_due(k + 1000) for msg in s.messages()]
        return got

    steps = range(0, 2000)
    faulted, clean = run(a, steps, 400, 1000), run(b, steps)
    assert len(faulted) == len(clean)
    for f, c in zip(faulted, clean, strict=True):
        out = f.uav == 1 and 400 <= f.step < 1000
        if out:
            assert f.fix_type == m.FIX_NONE and not f.pos_enu_m.any()
        else:  # the other UAV throughout, and UAV 1 after: the very same draws
            assert f.fix_type == c.fix_type and np.array_equal(f.pos_enu_m, c.pos_enu_m)
    assert a.faulted_samples == {1: sum(1 for f in faulted if f.uav == 1 and 400 <= f.step < 1000)}
    assert a.faulted_samples[1] == 30  # 3 s of a 10 Hz receiver


# ---- whole rehearsals -------------------------------------------------------------------


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    """Two lockstep rehearsals of the paper's simulation at once. A: UAV 1's link down for
    5 s, UAV 2's link in a burst (half lost, 0.3 s late) for 5 s, UAV 3's tether breaking;
    B (RTK positioning): UAV 1's RTK receiver out for 3 s, agent 3 killed."""
    tmp = tmp_path_factory.mktemp("faults")
    extra = "\n[report]\nsettle_s = 2.0\n\n[plan]\nduration_s = 25.0\n"
    path = _config(tmp, "simulation.toml", extra=extra)
    a = [
        "--fault", "link_down:uav=1,at_s=10,duration_s=5",
        "--fault", "link_burst:uav=2,at_s=10,duration_s=5,loss=0.5,delay_s=0.3",
        "--fault", "tether_break:uav=3,at_s=16",
    ]  # fmt: skip
    b = [
        "--set", 'sensors.position=["rtk"]',
        "--fault", 'sensor_outage:uav=1,at_s=8,duration_s=3,sensor="rtk"',
        "--fault", "agent_kill:uav=3,at_s=6",
    ]  # fmt: skip
    common = ["--duration", "22"]
    reports = _rehearse_together(
        path, [(tmp / "a", common + a), (tmp / "b", common + b)], exit_codes=(0, 1)
    )
    runs = {k: json.loads((tmp / k / "run.json").read_text()) for k in "ab"}
    return tmp, dict(zip("ab", reports, strict=True)), runs


def _fault(report, kind):
    (f,) = [f for f in report["faults"] if f["fault"] == kind]
    return f


def _vehicle(tmp, run, uav, text):
    """The vehicle time (s) of each STATUSTEXT of UAV `uav` containing `text`."""
    events = [json.loads(x) for x in (tmp / run / "events.jsonl").read_text().splitlines()]
    return [
        e["vehicle_time_s"]
        for e in events
        if e["kind"] == "vehicle" and e["body"] == f"uav{uav}" and text in e.get("text", "")
    ]


def test_a_link_down_stops_the_agent_s_targets_and_the_autopilot_brakes_then_resumes(faulty):
    tmp, reports, runs = faulty
    agent = runs["a"]["summaries"]["agent1"]
    # every sample of the 5 s is lost; a second without one and the agent sends no targets
    # (from the tick at 11.1 s) until the link is back and a sample comes (15.0 s + latency)
    assert agent["link_fault_samples"]["lost"] == agent["link_fault_samples"]["samples"] > 500
    ((lost_from, lost_to),) = agent["position_losses"]
    assert lost_from == pytest.approx(11.1) and 15.0 < lost_to <= 15.2
    # the autopilot's GUIDED timeout (GUID_TIMEOUT 3 s) from the last target, at 11.0 s
    assert _vehicle(tmp, "a", 1, "Guided timeout") == [pytest.approx(14.0, abs=0.011)]
    assert _vehicle(tmp, "a", 1, "Guided failsafe") == []  # back before FS_GUID_LAND_S
    f = _fault(reports["a"], "link_down")
    err = f["uav_error"]
    # braked and held (pulled along by its tether) while the figure-eight went on: off by
    # more than twice as much as before (0.32 m against 0.12 m mean, measured); closer again
    # once the link is back
    assert err["during"]["mean_error_m"] > 1.5 * err["before"]["mean_error_m"]
    assert err["after"]["mean_error_m"] < err["during"]["mean_error_m"]
    assert any("Guided timeout" in x for x in f["followed"])


def test_a_link_burst_loses_half_and_what_gets_through_is_its_delay_old(faulty):
    tmp, _, runs = faulty
    link = runs["a"]["summaries"]["agent2"]["link_fault_samples"]
    n = link["samples"]
    assert n > 500 and abs(link["lost"] / n - 0.5) < 4 * math.sqrt(0.25 / n)
    assert link["delayed"] == n - link["lost"]
    # From the records alone: the position agent 2 read at each tick of the burst is the
    # true one of 0.3 s (and the motion-capture latency) earlier, not of the latency alone.
    cfg = load_config(tmp / "scenario.toml")
    (opti,) = cfg.position_sensors
    truth, ag = read_table(tmp / "a", "truth.csv"), read_table(tmp / "a", "agent2.csv")
    sel = (ag["t_s"] >= 10.5) & (ag["t_s"] < 15.0) & (ag["phase"] == "track")
    meas = np.column_stack([ag[c] for c in agent_columns_of("pos_meas_m")])[sel]
    true = np.column_stack([truth[uav_column(2, f"{a}_m")] for a in "xyz"])

    def residual(age_s):
        at = ag["t_s"][sel] - age_s
        ref = np.column_stack([np.interp(at, truth["t_s"], true[:, k]) for k in range(3)])
        return np.median(np.linalg.norm(meas - ref, axis=1))

    lat = opti.latency_s
    # a sample measured up to a sample period (1/120 s) and a loss or two before: within
    # 0.3 + latency + ~0.03 s of the tick
    best = min(np.arange(0.0, 0.5, 0.005), key=residual)
    assert 0.3 + lat <= best <= 0.3 + lat + 0.04, best
    assert residual(lat) > 5 * residual(best)


def test_a_broken_tether_carries_nothing_and_its_uav_carries_itself(faulty):
    tmp, reports, _ = faulty
    truth = read_table(tmp / "a", "truth.csv")
    t = truth["t_s"]
    tension3 = truth[uav_column(3, "tension_n")]
    assert (tension3[t >= 16.0 + 1e-9] == 0).all() and tension3[(t > 14) & (t < 16)].mean() > 1
    cfg = load_config(tmp / "scenario.toml")
    steady = (t >= 18.0) & (t <= 22.0)
    # UAV 3 flies alone: its thrust is its weight (and its manoeuvres, a few per cent)
    thrust3 = truth[uav_column(3, "thrust_n")][steady]
    assert thrust3.mean() == pytest.approx(cfg.uav.mass_kg * G, rel=0.05)
    # the payload hangs from the other two: their tensions' vertical parts hold its weight
    p = np.column_stack([truth[f"payload_{a}_m"] for a in "xyz"])[steady]
    lift = np.zeros(steady.sum())
    for i in (1, 2):
        r = np.column_stack([truth[uav_column(i, f"{a}_m")] for a in "xyz"])[steady]
        q = (r - p) / np.linalg.norm(r - p, axis=1)[:, None]
        lift += truth[uav_column(i, "tension_n")][steady] * q[:, 2]
    assert lift.mean() == pytest.approx(cfg.payload.mass_kg * G, rel=0.05)
    f = _fault(reports["a"], "tether_break")
    assert f["end_s"] is None and f["followed"][0] == "16.00 s fault tether_break start"


def test_an_rtk_outage_lands_the_vehicle_on_its_ekf_failsafe(faulty):
    tmp, reports, runs = faulty
    # EK_LOSS_S (1 s) after the receiver lost its fix at 8 s
    assert _vehicle(tmp, "b", 1, "EKF failsafe") == [pytest.approx(9.0, abs=0.011)]
    f = _fault(reports["b"], "sensor_outage")
    assert f["recorded"]["samples_not_given"] == 30  # 3 s at 10 Hz
    assert any("vehicle mode LAND" in x for x in f["followed"])
    assert any("vehicle disarmed" in x for x in f["followed"])
    assert f["uav_error"]["during"]["max_error_m"] > f["uav_error"]["before"]["max_error_m"]
    # its agent flew on to the end and found its vehicle down: done, not failed
    assert runs["b"]["summaries"]["agent1"]["phase"] == "done"


def test_a_killed_agent_leaves_its_vehicle_to_brake_hold_and_land(faulty):
    tmp, reports, runs = faulty
    run = runs["b"]
    assert run["exit_codes"]["agent3"] == -9  # SIGKILL, as the scenario said
    assert run["summaries"]["agent3"] is None  # no last word
    assert run["summaries"]["gcs"]["lost_agents"] == [3]
    assert run["summaries"]["gcs"]["stop_reason"] == "every agent landed and disarmed"
    assert run["status"] != "failed", run["reason"]
    # no target after the tick at 6.0 s (the kill, before anything was sent for it): the
    # GUIDED timeout 3 s after the last one (5.9 s), the landing FS_GUID_LAND_S (10 s) later
    assert _vehicle(tmp, "b", 3, "Guided timeout") == [pytest.approx(8.9, abs=0.011)]
    assert _vehicle(tmp, "b", 3, "Guided failsafe") == [pytest.approx(18.9, abs=0.011)]
    assert _vehicle(tmp, "b", 3, "Disarming") != []
    # lockstep did not wait for the dead agent: no frame timed out
    assert not any(run["summaries"]["world"]["lockstep_timeouts"].values())
    f = _fault(reports["b"], "agent_kill")
    assert f["recorded"]["exit_code"] == -9 and f["recorded"]["moved_after_m"] > 0
    assert "agent lost (killed by the scenario)" in f["followed"][0]
    # the report follows the killed agent's vehicle to its disarm, past the mission's end
    assert f["followed"][-1].endswith("vehicle disarmed")
    md = (tmp / "b" / "report.md").read_text()
    assert "## Injected faults" in md and "UAV 3: agent killed (SIGKILL) at 6 s" in md
