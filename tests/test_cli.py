"""The command line, run as users run it: the installed `tetherlab` script."""

import csv
import json

import numpy as np
import pytest

SHORT = {"duration_s = 120.0": "duration_s = 3.0"}


def short_config(repo, tmp_path, name="simulation.toml"):
    text = (repo / "configs" / name).read_text()
    for a, b in SHORT.items():
        text = text.replace(a, b)
    p = tmp_path / name
    p.write_text(text)
    return p


def margin_json(run_cli, *args, code=0):
    res = run_cli("margin", *args, "--json")
    assert res.returncode == code, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_margin_json_golden(run_cli):
    out = margin_json(
        run_cli,
        "--incl",
        "60,60,60",
        "--azim",
        "0,120,-120",
        "--uav-mass",
        1,
        "--thrust-max",
        20,
        "--payload-mass",
        2,
    )
    assert out["t_max"] == pytest.approx([13.20088] * 3, abs=1e-4)
    assert out["facets"] == 6 and out["feasible"] is True
    # max_payload_accel is γ / m_p (eq. 21)
    assert out["max_payload_accel"] == pytest.approx(out["capacity_margin"] / 2)


def test_margin_planar_and_acceleration(run_cli):
    rest = ("--uav-mass", 1, "--thrust-max", 20, "--payload-mass", 1, "--planar")
    still = margin_json(run_cli, "--incl", "60,0,-60", *rest)
    assert still["capacity_margin"] == pytest.approx(9.81 * np.sin(np.radians(60)), abs=1e-9)
    assert still["t_max"] == pytest.approx([13.20088, 10.19, 13.20088], abs=1e-4)
    moving = margin_json(run_cli, "--incl", "60,0,-60", "--accel", "2,0,0", *rest)
    assert moving["capacity_margin"] < still["capacity_margin"]


def test_margin_disturbance_uses_eq12(run_cli):
    out = margin_json(
        run_cli,
        "--incl",
        "30,30,30",
        "--uav-mass",
        1,
        "--thrust-max",
        20,
        "--payload-mass",
        0.5,
        "--disturbance",
        2,
    )
    assert out["t_max"] == pytest.approx([20 - (9.81 + 2)] * 3)
    assert out["tension_model"] == "eq12-worst-case"


def test_margin_single_tether_is_degenerate(run_cli):
    args = ("--incl", "0", "--uav-mass", 1, "--thrust-max", 20, "--payload-mass", 0.5)
    out = margin_json(run_cli, *args, code=1)  # an answer, but not a formation to fly
    assert out["capacity_margin"] == 0 and not out["feasible"] and "span" in out["reason"]
    res = run_cli("margin", *args)
    assert res.returncode == 1 and "not feasible:" in res.stderr and "span" in res.stderr


def test_version(run_cli):
    from tetherlab import __version__

    res = run_cli("--version")
    assert res.returncode == 0 and res.stdout.strip() == f"tetherlab {__version__}"


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--incl", "60,90"], "--incl '60,90'"),
        (["--incl", "60,x"], "comma-separated numbers"),
        (["--incl", "30,30", "--azim", "0"], "1 values for 2 inclinations"),
        (["--incl", "30", "--thrust-max", "5"], "hover thrust"),
    ],
)
def test_margin_bad_input(run_cli, args, needle):
    base = {"--uav-mass": "1", "--thrust-max": "20", "--payload-mass": "1"}
    for k in range(0, len(args), 2):
        base[args[k]] = args[k + 1]
    res = run_cli("margin", *[x for kv in base.items() for x in kv])
    assert res.returncode == 2 and needle in res.stderr and "Traceback" not in res.stderr


def test_plan_writes_documented_csv(run_cli, repo, tmp_path):
    cfg = short_config(repo, tmp_path)
    out = tmp_path / "plan"
    res = run_cli("plan", cfg, "--out", out)
    assert res.returncode == 0, res.stderr
    doc = (out / "README.md").read_text()
    with open(out / "uav1.csv") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    for col in header:
        assert f"`{col}`" in doc  # every column is documented
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (301, len(header))
    col = {c: i for i, c in enumerate(header)}
    payload = np.loadtxt(out / "payload.csv", delimiter=",", skiprows=1)
    # r_id = r_pd + L q_i with L = 1 m
    r = payload[:, 1:4] + data[:, [col["qx"], col["qy"], col["qz"]]]
    np.testing.assert_allclose(data[:, [col["x_m"], col["y_m"], col["z_m"]]], r, atol=2e-9)
    summary = json.loads((out / "plan.json").read_text())
    assert summary["min_tether_angle_deg"] >= 60.0 - 1e-4


def test_plan_infeasible_exits_nonzero(run_cli, repo, tmp_path):
    cfg = short_config(repo, tmp_path)
    (tmp_path / "heavy.toml").write_text('name = "heavy"\nmass_kg = 4.0\n')
    cfg.write_text(
        cfg.read_text().replace('[payload]\nprofile = "sim"', '[payload]\nprofile = "heavy.toml"')
    )
    res = run_cli("plan", cfg, "--out", tmp_path / "plan")
    assert res.returncode == 1
    assert "t = 0.000 s" in res.stderr and "capacity margin" in res.stderr


def test_analyze_writes_figures_and_summary(run_cli, repo, tmp_path):
    cfg = short_config(repo, tmp_path)
    out = tmp_path / "analysis"
    res = run_cli("analyze", cfg, "--out", out)
    assert res.returncode == 0, res.stderr
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == [
        "case1_planar.png",
        "case2_3d.png",
        "case3_wrench_sets.png",
        "case4_acceleration.png",
        "fig7_margin_vs_inclination.png",
        "fig8_best_inclination.png",
        "plan_margin.png",
    ]
    for p in out.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    md = (out / "summary.md").read_text()
    for p in pngs:
        assert f"({p})" in md
    s = json.loads((out / "summary.json").read_text())
    # The paper's non-monotonic margin against mass, in the written summary.
    m = np.array(s["best_inclination"]["margin_n"])
    k = int(np.argmax(m))
    assert 0 < k < m.size - 1 and m[0] < m[k] > m[-1]
    assert s["plan"]["feasible"] and s["plan"]["min_capacity_margin_n"] > 0


def test_bench_lists_benchmarks(run_cli):
    res = run_cli("bench")
    assert res.returncode == 0
    assert {line.split()[0] for line in res.stdout.splitlines()} == {
        "margin",
        "plan",
        "physics",
        "mavlink",
        "rehearsal",
        "fuzz",
        "multihost",
    }
    res = run_cli("bench", "nope")
    assert res.returncode == 2 and "unknown" in res.stderr


@pytest.mark.parametrize(
    "args", [["run"], ["sitl"], ["autopilot", "--id", "1"], ["world", "--driver", "hosted:1"]]
)
def test_a_refused_autopilot_parameter_stops_every_command_that_flies_it(
    run_cli, repo, tmp_path, args
):
    """[autopilot.params] is checked against the autopilot's table (ANGLE_MAX in [1000,
    8000] cdeg) where an autopilot is built or a run starts: exit 2 naming the file, the key
    and the value, and nothing started (no run directory)."""
    cfg = tmp_path / "single.toml"
    text = (repo / "configs" / "single.toml").read_text()
    cfg.write_text(text + "\n[autopilot.params]\nANGLE_MAX = 9000.0\n")
    res = run_cli(*args[:1], cfg, *args[1:], cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert f"{cfg}: key 'autopilot.params.ANGLE_MAX' = 9000.0" in res.stderr
    assert "outside [1000, 8000]" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "runs").exists()


def test_a_run_directory_is_replaced_only_with_force(tmp_path):
    """`run --out DIR` onto a run already there refuses (their files would be read as one
    run); --force replaces it; a directory of other files is never written into."""
    from tetherlab.cli import UsageError, claim_run_dir

    claim_run_dir(tmp_path / "new")  # a new directory: fine
    (tmp_path / "empty").mkdir()
    claim_run_dir(tmp_path / "empty")
    old = tmp_path / "old"
    old.mkdir()
    (old / "run.json").write_text('{"scenario": "simulation", "status": "completed"}')
    with pytest.raises(UsageError, match="holds a run already; --force replaces it"):
        claim_run_dir(old)
    assert (old / "run.json").is_file()
    claim_run_dir(old, force=True)
    assert not old.exists()
    other = tmp_path / "other"
    other.mkdir()
    (other / "thesis.tex").write_text("")
    (other / "config.json").write_text("{}")  # a project's own config.json is not a run
    with pytest.raises(UsageError, match="not empty and not a run directory"):
        claim_run_dir(other, force=True)
    assert (other / "thesis.tex").is_file()


def test_check_validates_and_plans_without_starting_anything(run_cli, repo, tmp_path):
    res = run_cli("check", repo / "configs" / "simulation.toml", "--duration", "30", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    # what an agent plans: 30 s and 1 s more at 100 Hz; the paper's hover tension
    # m_p g / (3 cos 35.26°) = 2.002 N
    assert "plan: 3101 samples, tensions 2.002" in res.stdout and "of 20 N" in res.stdout
    res = run_cli("check", repo / "configs" / "simulation.toml", "--set", "seed=-1")
    assert res.returncode == 2 and "key 'seed' = -1" in res.stderr
    assert not (tmp_path / "runs").exists()


def _run_dir(path, scenario, errors, payload=None):
    """A run directory with only what `compare` reads: config.json and report.json."""
    path.mkdir()
    (path / "config.json").write_text("{}")
    uavs = [
        {"id": i + 1, "mean_error_m": e, "std_error_m": e / 2, "max_error_m": 2 * e}
        for i, e in enumerate(errors)
    ]
    report = {"scenario": scenario, "uavs": uavs, "payload": payload}
    (path / "report.json").write_text(json.dumps(report))
    return path


def test_compare_names_units_formats_and_refuses_other_scenarios(run_cli, tmp_path):
    a = _run_dir(tmp_path / "eso", "indoor", [0.04, 0.05])
    b = _run_dir(tmp_path / "pid", "indoor", [0.06, 0.04])
    res = run_cli("compare", a, b, "--unit", "cm")
    assert res.returncode == 0, res.stderr
    assert "mean error (cm)" in res.stdout and "4.00 (↓)" in res.stdout  # 4 cm < 6 cm
    res = run_cli("compare", a, b, "--format", "csv")
    lines = res.stdout.splitlines()
    assert lines[0] == "uav,run,mean_error_(m),std_error_(m),max_error_(m)"
    assert lines[1] == "1,eso,0.04,0.02,0.08" and len(lines) == 5
    doc = json.loads(run_cli("compare", a, b, "--format", "json").stdout)
    assert doc["rows"][1]["pid"]["max_error_m"] == pytest.approx(0.08)
    assert run_cli("compare", a, b, "--format", "markdown").stdout.startswith("| UAV | run |")
    c = _run_dir(tmp_path / "sim", "simulation", [0.01, 0.01, 0.01])
    res = run_cli("compare", a, c)
    assert res.returncode == 2 and "not the same scenario" in res.stderr
    res = run_cli("compare", a, c, "--force")  # every UAV of either run, — where missing
    assert res.returncode == 0 and "warning" in res.stderr
    assert [x.split()[0] for x in res.stdout.splitlines()[1::2]] == ["1", "2", "3"]
    res = run_cli("compare", a, tmp_path / "nope")
    assert res.returncode == 2 and "not a run directory" in res.stderr
    assert "Traceback" not in res.stderr


def test_the_progress_line_leaves_no_letters_of_a_longer_one():
    """`tracktion`: on a terminal the line is rewritten in place, so each write erases to
    its end (ANSI EL) before a shorter phase list can leave the tail of a longer one."""
    import io

    from tetherlab.gcs.rehearsal import Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    bar = Progress(stream=out)
    bar.show({"sim_time_s": 1.0, "end_s": 10.0, "phases": ["formation", "track"]})
    bar.show({"sim_time_s": 2.0, "end_s": 10.0, "phases": ["track"]})
    writes = out.getvalue().split("\r")[1:]
    assert len(writes) == 2 and all(w.endswith("\x1b[K") for w in writes)
    assert writes[1].rstrip("\x1b[K").endswith("track")
