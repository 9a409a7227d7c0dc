"""Configuration: the shipped scenarios load; bad input names file, key and value."""

from pathlib import Path

import numpy as np
import pytest

from tetherlab.model.tension import GRAVITY_VEC_M_S2
from tetherlab.scenario import ConfigError, initial_directions, load_config, payload_samples

CONFIGS = Path(__file__).parents[1] / "configs"
GOOD = (CONFIGS / "simulation.toml").read_text()


def with_line(text: str, section: str, line: str) -> str:
    """`line` in `[section]`: inserted under its header when the scenario has one (TOML
    allows a table once), else a new table at the end. A key already there is replaced."""
    header = f"\n[{section}]\n"
    if header not in text:
        return text + header + line + "\n"
    head, tail = text.split(header, 1)
    key = line.split("=")[0].strip()
    body, rest = (tail.split("\n[", 1) + [""])[:2]
    kept = [b for b in body.split("\n") if b.split("=")[0].strip() != key]
    return head + header + line + "\n" + "\n".join(kept) + ("\n[" + rest if rest else "")


def write(tmp_path, text, name="scenario.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def error_of(path) -> str:
    with pytest.raises(ConfigError) as err:
        load_config(path)
    return str(err.value)


@pytest.mark.parametrize("name", ["simulation.toml", "outdoor.toml"])
def test_shipped_scenarios_load(name):
    cfg = load_config(CONFIGS / name)
    assert cfg.n_uavs == len(cfg.scenario.tethers.length_m)


def test_simulation_is_the_papers():
    cfg = load_config(CONFIGS / "simulation.toml")
    assert (cfg.uav.mass_kg, cfg.uav.thrust_max_n, cfg.payload.mass_kg) == (1.0, 20.0, 0.5)
    assert cfg.uav.inertia_kg_m2 == [3.32e-3, 3.32e-3, 5.0e-3]
    assert (
        cfg.uav.arm_length_m == pytest.approx([0.15 / 2**0.5] * 2)
        and cfg.scenario.tethers.length_m == [1.0] * 3
    )


def test_outdoor_observer_gains_are_section_4s_rule():
    """γ11 = 2 ξ̄^(1/3), γ21 = 1.5 √2 ξ̄^(2/3), γ31 = 1.1 ξ̄ and the exponents 2/3, 1/3 (the
    paper's section 4, after Levant), for the ξ̄ = 5 m/s³ that outdoor.toml states."""
    from tetherlab.agents.observer import EsoGains

    e = load_config(CONFIGS / "outdoor.toml").scenario.agent.eso
    xi_bar = 5.0
    assert (e.g11, e.g21, e.g31) == pytest.approx(
        (2 * xi_bar ** (1 / 3), 1.5 * 2**0.5 * xi_bar ** (2 / 3), 1.1 * xi_bar)
    )
    g = EsoGains(e.g11, e.g21, e.g31, e.g12, e.g22, e.g32, e.a11, e.a12, e.t_u_s)
    assert (g.a11, g.a21) == pytest.approx((2 / 3, 1 / 3))


def test_profiles_ship_with_sources():
    from tetherlab.scenario import PROFILE_DIR, load_uav_profile

    for name, mass in (("qdrone", 1.121), ("m210", 4.91), ("sim", 1.0)):
        prof = load_uav_profile(PROFILE_DIR / "uav" / f"{name}.toml")
        assert prof.mass_kg == mass and prof.source


def test_unknown_key(tmp_path):
    p = write(tmp_path, GOOD.replace("[tethers]", "[tethers]\nstiffness = 3"))
    msg = error_of(p)
    assert str(p) in msg and "unknown key 'tethers.stiffness'" in msg


def test_missing_key(tmp_path):
    p = write(tmp_path, GOOD.replace("count = 3\n", ""))
    assert "missing key 'uav.count'" in error_of(p)


def test_wrong_type(tmp_path):
    p = write(tmp_path, GOOD.replace("tension_min_n = 0.5", 'tension_min_n = "0.5"'))
    msg = error_of(p)
    assert "key 'tethers.tension_min_n' = '0.5'" in msg and "number" in msg


def test_negative_length(tmp_path):
    p = write(tmp_path, GOOD.replace("length_m = [1.0, 1.0, 1.0]", "length_m = [1.0, -1.0, 1.0]"))
    assert "key 'tethers.length_m[1]' = -1.0" in error_of(p)


def test_mismatched_lengths(tmp_path):
    p = write(tmp_path, GOOD.replace("length_m = [1.0, 1.0, 1.0]", "length_m = [1.0, 1.0]"))
    msg = error_of(p)
    assert "tethers.length_m" in msg and "2 entries" in msg and "uav.count is 3" in msg


def test_inclination_at_90(tmp_path):
    text = GOOD.replace("inclination_deg = [35.26438968275465,", "inclination_deg = [90.0,")
    assert "key 'formation.inclination_deg[0]' = 90.0" in error_of(write(tmp_path, text))


def test_negative_mass_in_profile_file(tmp_path):
    prof = write(
        tmp_path,
        'name = "x"\nmass_kg = -1.0\nthrust_max_n = 20.0\n'
        "inertia_kg_m2 = [0.01, 0.01, 0.02]\narm_length_m = [0.1, 0.1]\n",
        "x.toml",
    )
    p = write(tmp_path, GOOD.replace('profile = "sim"\ncount', 'profile = "x.toml"\ncount'))
    msg = error_of(p)
    assert str(prof) in msg and "key 'mass_kg' = -1.0" in msg


def test_thrust_below_hover(tmp_path):
    prof = write(
        tmp_path,
        'name = "x"\nmass_kg = 2.0\nthrust_max_n = 15.0\n'
        "inertia_kg_m2 = [0.01, 0.01, 0.02]\narm_length_m = [0.1, 0.1]\n",
        "x.toml",
    )
    p = write(tmp_path, GOOD.replace('profile = "sim"\ncount', 'profile = "x.toml"\ncount'))
    msg = error_of(p)
    assert str(prof) in msg and "'thrust_max_n' = 15.0" in msg and "hover" in msg


def test_unknown_profile_name(tmp_path):
    p = write(tmp_path, GOOD.replace('profile = "sim"\ncount', 'profile = "qdrome"\ncount'))
    msg = error_of(p)
    assert "key 'uav.profile' = 'qdrome'" in msg and "qdrone" in msg


def test_bad_toml_and_missing_file(tmp_path):
    assert "not valid TOML" in error_of(write(tmp_path, "name = \n"))
    assert "no such file" in error_of(tmp_path / "nope.toml")


def test_files_that_are_not_scenarios_are_named(tmp_path):
    (tmp_path / "adir").mkdir()
    assert "a directory, not a TOML file" in error_of(tmp_path / "adir")
    assert "cannot be read: Not a directory" in error_of(write(tmp_path, GOOD) / "x.toml")
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b'name = "caf\xe9"\n')
    assert "not UTF-8 text (byte 11)" in error_of(bad)
    deep = write(tmp_path, "a = " + "[" * 3000 + "]" * 3000 + "\n", "deep.toml")
    assert "nested too deeply" in error_of(deep)


@pytest.mark.parametrize(
    ("key", "value", "needle"),
    [
        ("world.ground.height_m", float("nan"), "finite number"),
        (
            "trajectory.offset_m",
            [0.0, float("inf"), 0.0],
            "offset_m[1]' = inf: Input should be a finite",
        ),
        (
            "wind.steady_m_s",
            [float("-inf"), 0.0, 0.0],
            "steady_m_s[0]' = -inf: Input should be a finite",
        ),
        ("world.lockstep_timeout_s", float("inf"), "finite number"),
        ("seed", -1, "greater than or equal to 0"),
        ("bus.world_endpoint", "127.0.0.1:7447", "expected PROTO/HOST:PORT"),
        ("bus.world_endpoint", "tcp/127.0.0.1:70000", "PORT 0..65535"),
        ("bus.router", "tcp/localhost", "expected PROTO/HOST:PORT"),
        ("autopilot.bind", "0.0.0.0:5760", "an IP address or a host name"),
    ],
)
def test_values_that_fail_a_run_later_are_refused_at_load(key, value, needle):
    """nan and inf (TOML has both) in any float, a negative seed, an endpoint or address
    Zenoh or a socket would refuse seconds into a run: refused here, naming key and value."""
    with pytest.raises(ConfigError) as err:
        load_config(CONFIGS / "simulation.toml", {key: value})
    assert f"key '{key}" in str(err.value) and needle in str(err.value)


def test_a_payload_too_heavy_is_refused_before_any_process_starts(run_cli, tmp_path):
    (tmp_path / "heavy.toml").write_text('name = "heavy"\nmass_kg = 5.0\n')
    p = write(
        tmp_path, GOOD.replace('[payload]\nprofile = "sim"', '[payload]\nprofile = "heavy.toml"')
    )
    res = run_cli("run", p, "--out", tmp_path / "run")
    assert res.returncode == 2, res.stderr
    assert "cannot hold its payload at the plan's start" in res.stderr
    # 5 kg at the start's acceleration on the paper's three directions (3 x 3: the tensions
    # are W^-1 w exactly), 1 kg UAVs of 20 N: the worst UAV's thrust, by hand.
    cfg = load_config(CONFIGS / "simulation.toml")
    q, a0 = initial_directions(cfg), payload_samples(cfg).acc_m_s2[0]
    tension = np.linalg.solve(q.T, 5.0 * (a0 - GRAVITY_VEC_M_S2))
    thrust = np.linalg.norm(tension[:, None] * q + 1.0 * (a0 - GRAVITY_VEC_M_S2), axis=1)
    worst = int(np.argmax(thrust))
    assert f"UAV {worst + 1} needs {thrust[worst]:.3f} N of thrust, f_max is 20.000 N" in res.stderr
    assert not (tmp_path / "run").exists()


def test_cli_reports_config_error_without_traceback(tmp_path, run_cli):
    p = write(tmp_path, GOOD.replace("[tethers]", "[tethers]\nstiffness = 3"))
    res = run_cli("plan", p, "--out", tmp_path / "out")
    assert res.returncode == 2
    assert "unknown key 'tethers.stiffness'" in res.stderr and "Traceback" not in res.stderr


def test_control_rate_must_divide_physics_rate(tmp_path):
    p = write(tmp_path, with_line(GOOD, "world", "control_rate_hz = 300"))
    assert "key 'world.control_rate_hz' = 300: must divide" in error_of(p)


def test_scripted_uav_ids_checked(tmp_path):
    p = write(tmp_path, GOOD + "\n[world.scripted]\nuavs = [1, 4]\n")
    assert "key 'world.scripted.uavs' = [1, 4]" in error_of(p)


def test_force_body_checked(tmp_path):
    p = write(
        tmp_path,
        GOOD + '\n[[forces]]\nbody = "uav9"\nstart_s = 1.0\nduration_s = 1.0\n'
        "force_n = [1.0, 0.0, 0.0]\n",
    )
    assert "key 'forces[0].body' = 'uav9'" in error_of(p)


def test_sensor_kind_checked(tmp_path):
    p = write(tmp_path, with_line(GOOD, "sensors", 'imu = "rtk"'))
    assert "key 'sensors.imu' = 'rtk': a rtk sensor, expected imu" in error_of(p)


def test_sensor_profile_bad_value(tmp_path):
    text = 'name = "s"\nkind = "uwb"\nrate_hz = 0\nnoise_m = [0.1, 0.3]\n'
    (tmp_path / "s.toml").write_text(text)
    p = write(tmp_path, with_line(GOOD, "sensors", 'payload = ["s.toml"]'))
    msg = error_of(p)
    assert "s.toml" in msg and "key 'rate_hz' = 0" in msg


def test_mission_window_and_rates_checked(tmp_path):
    p = write(tmp_path, with_line(GOOD, "report", "settle_s = 80.0"))
    assert "key 'report.settle_s' = 80.0: leaves no steady-state window" in error_of(p)
    p = write(tmp_path, with_line(GOOD, "agent", "rate_hz = 30"))
    assert "key 'agent.rate_hz' = 30: must divide world.physics_rate_hz 1000" in error_of(p)
    p = write(tmp_path, with_line(GOOD, "sensors", "imu_rate_hz = 2000"))
    assert "key 'sensors.imu_rate_hz' = 2000: above world.physics_rate_hz 1000" in error_of(p)


def test_imu_rate_override_applies():
    from tetherlab.scenario import load_config

    assert load_config(CONFIGS / "simulation.toml").imu.rate_hz == 200


def test_tracking_longer_than_the_payload_plan_is_refused(run_cli, tmp_path):
    p = write(tmp_path, with_line(GOOD, "plan", "duration_s = 60.0"))
    res = run_cli("run", p, "--out", tmp_path / "run")
    assert res.returncode == 2 and "key 'mission.track_s' = 80.0: longer than" in res.stderr
    res = run_cli("run", CONFIGS / "simulation.toml", "--duration", "10", "--out", tmp_path / "r")
    assert res.returncode == 2 and "--duration 10.0: not longer than" in res.stderr
    assert not (tmp_path / "run").exists() and not (tmp_path / "r").exists()


def test_set_overrides_are_validated_like_the_files_keys(tmp_path):
    from tetherlab.scenario import parse_overrides

    sets = parse_overrides(["world.control_rate_hz=400", 'initial.kind="ground"', "seed=7"])
    assert sets == {"world.control_rate_hz": 400, "initial.kind": "ground", "seed": 7}
    cfg = load_config(CONFIGS / "simulation.toml", {**sets, "world.physics_rate_hz": 1200})
    sc = cfg.scenario
    assert (sc.world.control_rate_hz, sc.initial.kind, sc.seed) == (400, "ground", 7)
    assert cfg.resolved()["overrides"]["world.physics_rate_hz"] == 1200
    with pytest.raises(ConfigError, match="must divide"):
        load_config(CONFIGS / "simulation.toml", {"world.control_rate_hz": 300})
    with pytest.raises(ConfigError, match="unknown key 'world.nope'"):
        load_config(CONFIGS / "simulation.toml", {"world.nope": 1})
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        parse_overrides(["world.mode"])
    assert parse_overrides(["bus.run=abc"]) == {"bus.run": "abc"}  # a bare word is a string


@pytest.mark.parametrize("name", ["simulation.toml", "indoor.toml", "outdoor.toml"])
def test_ardupilot_param_file_matches_the_profiles(name):
    """The hover throttle ArduCopter starts from is the UAV's share of the weight over its
    thrust: the world's thrust is linear in throttle (MOT_THST_EXPO 0)."""
    from tetherlab.backends.ardupilot.sitl import ardupilot_params

    cfg = load_config(CONFIGS / name)
    params = ardupilot_params(cfg)
    share_kg = cfg.uav.mass_kg + cfg.payload.mass_kg / cfg.n_uavs
    assert params["MOT_THST_HOVER"] == pytest.approx(
        share_kg * 9.81 / cfg.uav.thrust_max_n, abs=1e-3
    )
    assert params["MOT_THST_EXPO"] == 0 and params["FRAME_CLASS"] == 1 and params["FRAME_TYPE"] == 1
    assert params["INITIAL_MODE"] == 4 and params["FLTMODE_CH"] == 0  # GUIDED, no mode switch


def test_autopilot_choice_names_what_is_wrong(tmp_path):
    from tetherlab.backends import parse_autopilot
    from tetherlab.gcs.rehearsal import resolve

    assert parse_autopilot(None, 3).kind == "builtin"
    with pytest.raises(ConfigError, match="not an executable file"):
        parse_autopilot(f"ardupilot:{tmp_path / 'arducopter'}", 3)
    with pytest.raises(ConfigError, match="2 URL"):
        parse_autopilot("mavlink:udpin:0.0.0.0:14550,udpin:0.0.0.0:14560", 3)
    with pytest.raises(ConfigError, match="expected builtin"):
        parse_autopilot("px4", 3)
    exe = tmp_path / "arducopter"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    ap = parse_autopilot(f"ardupilot:{exe}", 3)
    cfg = resolve(CONFIGS / "simulation.toml", autopilot=ap)
    sc = cfg.scenario
    # ArduCopter cannot start airborne, and flies frames at its loop rate or above
    assert sc.initial.kind == "ground" and sc.world.control_rate_hz >= 400
    assert sc.mission.track_at_s == pytest.approx(sc.ardupilot.arming_allowance_s)


def test_overrides_reach_child_processes_unchanged():
    """tetherlab run hands its overrides to every process as --set KEY=JSON: JSON scalars
    and lists are TOML values, so each child validates the same configuration."""
    from tetherlab.scenario import parse_overrides, set_args

    sets = {"initial.kind": "ground", "world.physics_rate_hz": 1200, "mission.track_at_s": 75.0}
    cfg = load_config(CONFIGS / "simulation.toml", sets)
    args = set_args(cfg.overrides)
    assert args[::2] == ["--set"] * 3
    assert parse_overrides(args[1::2]) == sets
    assert parse_overrides(["a.b=[1, 2.5]", "a.c=true"]) == {"a.b": [1, 2.5], "a.c": True}
    # a table (`--set 'ardupilot.params={SIM_SPEEDUP=2}'`) reached the children as a string
    table = {"ardupilot.params": {"PSC_JERK_Z": 40.0, "ATC_INPUT_TC": 0.1}}
    cfg = load_config(CONFIGS / "simulation.toml", table)
    child = load_config(CONFIGS / "simulation.toml", parse_overrides(set_args(cfg.overrides)[1::2]))
    assert child.scenario.ardupilot.params == table["ardupilot.params"]


def test_sitl_frames_at_the_world_s_control_rate():
    """SITL's SIM_RATE_HZ is set from [ardupilot] control_rate_hz (800 Hz: two frames per
    400 Hz ArduCopter loop), and one that disagrees is refused by name."""
    from tetherlab.backends.ardupilot.sitl import ardupilot_params

    cfg = load_config(CONFIGS / "simulation.toml")
    ap = cfg.scenario.ardupilot
    assert ardupilot_params(cfg)["SIM_RATE_HZ"] == ap.control_rate_hz == 800
    assert ap.physics_rate_hz % ap.control_rate_hz == 0
    bad = load_config(CONFIGS / "simulation.toml", {"ardupilot.params.SIM_RATE_HZ": 1200})
    with pytest.raises(ConfigError, match="SIM_RATE_HZ = 1200 but ardupilot.control_rate_hz = 800"):
        ardupilot_params(bad)


def test_set_reaches_the_payload_s_mass():
    """Issue 16: `--set payload.mass_kg=...` was an unknown key; the mass is now the
    scenario's to change over its profile's (the plan's hover tension follows: 1 kg on three
    tethers at 35.26° is m g / (3 cos 35.26°) = 4.005 N per tether)."""
    from tetherlab.scenario import plan_scenario

    cfg = load_config(CONFIGS / "simulation.toml", {"payload.mass_kg": 1.0})
    assert cfg.payload.mass_kg == 1.0 and cfg.resolved()["payload"]["mass_kg"] == 1.0
    plan = plan_scenario(cfg, horizon_s=0.0)
    assert plan.tension_n[0] == pytest.approx(
        np.full(3, 1.0 * 9.81 / (3 * np.sqrt(2 / 3))), rel=1e-3
    )
    with pytest.raises(ConfigError, match="payload.profile is 'none'"):
        load_config(CONFIGS / "single.toml", {"payload.mass_kg": 1.0})


def test_every_problem_of_a_scenario_is_named_at_once():
    """Issue 16: a 4-UAV scenario made of the 3-UAV one took four runs, one error each. The
    checks now report together: three arrays one entry short, a control rate that does not
    divide the physics rate, a settle time longer than the tracking."""
    with pytest.raises(ConfigError) as err:
        load_config(
            CONFIGS / "simulation.toml",
            {"uav.count": 4, "world.control_rate_hz": 300, "report.settle_s": 90.0},
        )
    lines = str(err.value).splitlines()
    for needle in (
        "'tethers.length_m'",
        "'formation.inclination_deg'",
        "'formation.azimuth_deg'",
        "'world.control_rate_hz' = 300",
        "'report.settle_s' = 90.0",
    ):
        assert sum(needle in line for line in lines) == 1, (needle, lines)
    assert all("uav.count is 4" in line for line in lines[:3])


def test_the_configuration_reference_is_the_schema_s():
    """docs/config.md is generated from config.py's models and their comments (issue 16:
    every key, unit, default, range): it must be what the generator writes today."""
    from tetherlab.scenario.reference import reference

    text = reference()
    assert (CONFIGS.parent / "docs" / "config.md").read_text() == text, (
        "run: python -m tetherlab.scenario.reference > docs/config.md"
    )
    for key in ("| `mass_kg` |", "| `certs_dir` |", "## `[[forces]]`", "## `[agent.eso]`"):
        assert key in text
    assert "| `seed` | int | 0 | ≥ 0 |" in text
    row = "| `amplitude_m` | list of float | **required** | 3 values, each ≥ -100000, ≤ 100000 |"
    assert row in text


def test_the_planner_says_when_it_moves_the_nominal_formation(tmp_path, run_cli):
    """Issue 16: four tethers at 34.85° became about 55° / 30° / 55° / 30° with unequal
    tensions, silently. The move is named per UAV before any process starts (check, run);
    the shipped simulation's formation is its own optimum and is not moved."""
    from tetherlab.scenario import formation_moves, plan_scenario, set_args

    path = tmp_path / "four.toml"
    length = load_config(CONFIGS / "simulation.toml").scenario.tethers.length_m[0]
    four = {
        "uav.count": 4,
        "tethers.length_m": [length] * 4,
        "formation.inclination_deg": [34.85] * 4,
        "formation.azimuth_deg": [0.0, 90.0, 180.0, 270.0],
    }
    path.write_text((CONFIGS / "simulation.toml").read_text())
    cfg = load_config(path, four)
    plan = plan_scenario(cfg, horizon_s=0.0)
    moved = formation_moves(cfg, plan)
    # UAVs 2 and 4 go to about 55° (UAVs 1 and 3 move 4.9°, inside the 5° let pass)
    assert [x.split(":")[0] for x in moved] == ["UAV 2", "UAV 4"]
    assert "UAV 2: inclination 34.9° -> 5" in moved[0]
    # what it moved to still carries the payload: Σ T_i q_i = m_p (a - g) (eq. 1)
    pull = (plan.tension_n[0][:, None] * plan.directions[0]).sum(axis=0)
    need = cfg.payload.mass_kg * (plan.payload.acc_m_s2[0] - np.array([0.0, 0.0, -9.81]))
    assert pull == pytest.approx(need, abs=1e-3)
    res = run_cli("check", path, *set_args(four), "--duration", "25")
    assert "the planner moved the nominal formation" in res.stderr
    assert "UAV 4: inclination 34.9° -> 5" in res.stderr
    sim = load_config(CONFIGS / "simulation.toml")
    assert formation_moves(sim, plan_scenario(sim, horizon_s=0.0)) == []


def test_an_instance_of_a_run_without_px4_is_not_refused_for_px4_s_ports(tmp_path):
    """`tetherlab run configs/simulation.toml --instance 4` was refused ("px4.instance_base
    = 12: Input should be less than or equal to 9") with the built-in autopilot; PX4's own
    limit (its offboard ports move for instances 0..9 only) is its backend's to check."""
    from tetherlab.backends.px4 import Px4
    from tetherlab.scenario import instance_overrides

    cfg = load_config(CONFIGS / "simulation.toml")
    over = instance_overrides(cfg, 4)
    moved = load_config(CONFIGS / "simulation.toml", over)
    assert moved.scenario.px4.instance_base == 12
    assert moved.scenario.bus.world_endpoint.endswith(":7451")
    with pytest.raises(ConfigError, match="PX4 instances 12..14, but PX4 moves its offboard"):
        Px4(tmp_path / "px4").overrides(moved)


def test_the_agents_position_source_is_named_where_it_is_wrong():
    """[agent] position_source: "auto" takes motion capture, else RTK, else GPS; a stream
    the scenario does not carry, or "auto" with no position sensor, is refused naming the
    key (an agent and the world, which hands that stream over with the ticks, share it)."""
    path = CONFIGS / "simulation.toml"
    assert load_config(path).agent_position_source == "optitrack"
    assert load_config(path, {"sensors.position": ["gps", "rtk"]}).agent_position_source == "rtk"
    assert load_config(path, {"agent.position_source": "mavlink"}).agent_position_source == (
        "mavlink"
    )
    for sets, needle in (
        ({"agent.position_source": "gps"}, "the scenario's sensors carry ['optitrack']"),
        ({"sensors.position": []}, "sensors.position is empty"),
    ):
        with pytest.raises(ConfigError) as err:
            _ = load_config(path, sets).agent_position_source
        assert "key 'agent.position_source'" in str(err.value) and needle in str(err.value)
