"""The inputs that once crashed or hung the CLI: each now gives one line on stderr and exit code
2 (or, for a 3-joint arm, works), before anything is allocated for it."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from uavarm import limits
from uavarm.cli import main

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = (ROOT / "uavarm" / "scenarios" / "default.toml").read_text()
PLAN_CSV = ROOT / "tests" / "data" / "default_plan.csv"
ULOG = ROOT / "tests" / "data" / "px4" / "pyulog_sample_2016_sitl_mission.ulg"
URDF_2LINK = (ROOT / "urdf" / "quadrotor_2link.urdf").read_text()


def scenario(tmp_path: Path, *changes: tuple[str, str]) -> str:
    """The default scenario with ``(old, new)`` text replacements, written to a file."""
    text = DEFAULT
    for old, new in changes:
        assert old in text, old
        text = text.replace(old, new, 1)
    path = tmp_path / "s.toml"
    path.write_text(text)
    return str(path)


def refused(capsys, argv, *match: str) -> str:
    """Run ``uavarm argv``: exit 2, one line on stderr naming ``match``, no traceback."""
    assert main(list(argv)) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("uavarm") and "error:" in lines[0]
    for m in match:
        assert m in lines[0], lines[0]
    return lines[0]


def test_a_target_of_1e9_seconds_is_refused(tmp_path, capsys):
    sc = scenario(tmp_path, ("duration = 10.0", "duration = 1e9"))
    refused(capsys, ["plan", sc, "--quiet", "--out", str(tmp_path / "o")], "duration",
            f"{limits.MAX_DURATION:g}")


def test_too_many_target_samples_are_refused(tmp_path, capsys):
    sc = scenario(tmp_path, ("duration = 10.0", "duration = 1000.0"), ("dt = 0.05", "dt = 0.01"),
                  ("physics_rate = 1000.0", "physics_rate = 100.0"),
                  ("base_rate = 200.0", "base_rate = 100.0"),
                  ("attitude_rate = 100.0", "attitude_rate = 100.0"))
    refused(capsys, ["plan", sc, "--quiet"], "samples", str(limits.MAX_TARGET_SAMPLES))


def test_a_physics_rate_of_1e9_is_refused(tmp_path, capsys):
    sc = scenario(tmp_path, ("physics_rate = 1000.0", "physics_rate = 1e9"))
    refused(capsys, ["track", sc, "--quiet", "--base-trajectory", str(PLAN_CSV), "--controller",
                     "baseline"], "physics_rate")


def test_physics_steps_over_the_limit_are_refused(tmp_path, capsys):
    sc = scenario(tmp_path, ("physics_rate = 1000.0", "physics_rate = 100000.0"),
                  ("duration = 10.0", "duration = 20.0"))
    refused(capsys, ["track", sc, "--quiet", "--base-trajectory", str(PLAN_CSV)],
            "physics steps", str(limits.MAX_PHYSICS_STEPS))


def test_an_obstacle_at_1e9_m_per_s_is_refused(tmp_path, capsys):
    sc = scenario(tmp_path, ("velocity = [-0.4, 0.0]", "velocity = [-1e9, 0.0]"))
    refused(capsys, ["plan", sc, "--quiet", "--out", str(tmp_path / "o")], "velocity",
            f"{limits.MAX_OBSTACLE_SPEED:g}")


def test_planner_sub_steps_over_the_limit_are_refused(tmp_path, capsys):
    sc = scenario(tmp_path, ("velocity = [-0.4, 0.0]", "velocity = [-50.0, 0.0]"),
                  ("duration = 10.0", "duration = 100.0"))
    refused(capsys, ["plan", sc, "--quiet"], "sub-steps", str(limits.MAX_PLANNER_SUBSTEPS))


def test_a_feasible_region_too_wide_for_the_planner_grid_is_refused(tmp_path, capsys):
    sc = scenario(tmp_path, ("points = [[0.0, 2.4], [1.2, 2.7], [2.4, 2.4]]",
                             "points = [[0.0, 2.4], [1.2, 2.7], [900.0, 2.4]]"),
                  ("duration = 10.0", "duration = 900.0"))
    refused(capsys, ["plan", sc, "--quiet"], "grid")


@pytest.mark.parametrize("where", ["flag", "scenario"])
def test_100000_bins_are_refused(tmp_path, capsys, where):
    argv = ["train", "--quiet", "--base", str(PLAN_CSV), "--out", str(tmp_path / "o")]
    if where == "flag":
        argv += ["--bins", "100000"]
    else:
        argv.insert(1, scenario(tmp_path, ("bins = 51", "bins = 100000")))
    if where == "flag":  # the flag reaches the memory budget's check
        refused(capsys, argv, "100000 bins", "memory budget")
    else:  # the scenario key has its range
        refused(capsys, argv, "[learning] bins = 100000 must be <= 1001")
    assert not (tmp_path / "o").exists()


def test_an_mpc_horizon_of_100000_is_refused(tmp_path, capsys):
    sc = scenario(tmp_path, ("horizon = 20", "horizon = 100000"))
    refused(capsys, ["track", sc, "--quiet", "--base-trajectory", str(PLAN_CSV), "--controller",
                     "mpc"], "horizon", str(limits.MAX_MPC_HORIZON))


def _chain(n: int, flat: bool = False) -> str:
    """The 2-link URDF with ``n`` fixed links hung below the EE, chained or all on the EE."""
    extra = "".join(f'<link name="x{k}"/><joint name="jx{k}" type="fixed"><parent link="'
                    f'{"ee" if flat or k == 0 else f"x{k - 1}"}"/><child link="x{k}"/></joint>'
                    for k in range(n))
    return URDF_2LINK.replace("</robot>", extra + "</robot>")


@pytest.mark.parametrize("n, flat", [(2000, False), (5000, False), (20000, False),
                                     (20000, True)])
def test_a_urdf_of_thousands_of_fixed_links_is_refused_in_seconds(tmp_path, capsys, n, flat):
    path = tmp_path / "big.urdf"
    path.write_text(_chain(n, flat))
    began = time.perf_counter()
    refused(capsys, ["info", str(path)], f"at most {limits.MAX_URDF_LINKS}")
    assert time.perf_counter() - began < 10.0


def test_a_pitch_limit_of_3_rad_is_refused_at_load(tmp_path, capsys):
    path = tmp_path / "pitch.urdf"
    text = URDF_2LINK.replace('pitch_limit="0.6"', 'pitch_limit="3.0"')
    assert text != URDF_2LINK
    path.write_text(text)
    refused(capsys, ["info", str(path)], "pitch.urdf", "pitch_limit")
    refused(capsys, ["plan", "--urdf", str(path), "--quiet", "--out", str(tmp_path / "o")],
            "pitch_limit")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("value", ["inf", "-inf", "nan"])
def test_a_log_heading_that_is_not_finite_is_refused(capsys, value):
    refused(capsys, ["track", "--quiet", "--base-trajectory", str(ULOG), f"--log-heading={value}",
                     "--controller", "baseline"], "--log-heading", "finite")


@pytest.mark.parametrize("flag", ["--log-start=1", "--log-heading=30"])
def test_log_options_without_a_log_are_refused(capsys, flag):
    refused(capsys, ["track", "--quiet", "--base-trajectory", str(PLAN_CSV), flag],
            flag.partition("=")[0])


def test_full_and_quick_together_are_refused(tmp_path, capsys):
    refused(capsys, ["report", "--full", "--quick", "--out", str(tmp_path / "r")], "--full")


def test_a_3_joint_arm_is_summarised(capsys):
    assert main(["info", "quadrotor_3link"]) == 0
    out = capsys.readouterr().out
    assert "annulus" in out and out.count("    ") >= 3


def test_a_3_joint_arm_is_compared(monkeypatch):
    """The comparison's job on the 3-joint variant gets as far as its controllers (the figures
    themselves are tested in test_compare.py)."""
    import uavarm.experiments as ex
    from uavarm.scenario import scenario_for_robot

    flown = []
    monkeypatch.setattr(ex, "compare_controllers",
                        lambda sc, base, **kw: flown.append(sc.robot) or [])
    sc = scenario_for_robot("quadrotor_3link")
    res = ex.compare_cell(ex.CompareCell(sc, str(ROOT / "urdf" / "quadrotor_3link.urdf"),
                                         sc.seed, 10, 1.0)).result
    assert res["error"] is None and [Path(f).stem for f in flown] == ["quadrotor_3link"]


def test_an_error_of_the_planners_package_is_one_line(monkeypatch, capsys):
    """An error type of ``planners`` that escapes the adapters is still one line, exit 2."""
    import uavarm.cli as cli
    from planners.errors import InvalidParameterError

    def boom(args):
        raise InvalidParameterError("VehicleLimits.mass must be > 0, got 0")

    monkeypatch.setattr(cli, "cmd_info", boom)
    refused(capsys, ["info", "quadrotor_2link"], "VehicleLimits.mass")


def test_a_bad_option_value_is_one_line_without_usage(capsys):
    line = refused(capsys, ["plan", "--seed", "-1"], "--seed")
    assert "usage" not in line


def test_the_console_script_has_no_traceback(tmp_path):
    """The real entry point in its own process: one line, exit 2."""
    sc = scenario(tmp_path, ("duration = 10.0", "duration = 1e9"))
    proc = subprocess.run([sys.executable, "-m", "uavarm.cli", "plan", sc, "--quiet"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("changes, match", [
    ((("size = [0.3, 1.2]", "size = [0.3, 1.2]\nradius = 0.2"),), "radius does not apply"),
    ((("radius = 0.25", "radius = 0.25\nsize = [1.0, 1.0]"),), "size does not apply"),
    ((("max_iterations = 4000", "max_iterations = 500"),), "below iterations"),
])
def test_keys_that_cannot_apply_are_refused(tmp_path, capsys, changes, match):
    refused(capsys, ["plan", scenario(tmp_path, *changes), "--quiet"], match)


# --------------------------------------------------------------------------- names and paths
def _tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` with its content (what must not change)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


@pytest.mark.parametrize("name", ["../mynotes", "a/../../b", "/tmp/abs", "..", ".", "a/b",
                                  "con", "NUL.txt", "", "x" * 101, "tab\there", "sp ace"])
@pytest.mark.parametrize("verb", ["plan", "report", "train"])
def test_a_scenario_name_that_is_a_path_is_refused(tmp_path, capsys, monkeypatch, name, verb):
    """Traversal, absolute, reserved or odd names are refused before any work, and no file
    outside the working folder (nor in it) changes."""
    work = tmp_path / "work"
    (work / "docs" / "mynotes").mkdir(parents=True)
    (work / "docs" / "mynotes" / "notes.txt").write_text("mine")
    (work / "docs" / "reports").mkdir()
    (tmp_path / "mynotes").mkdir()
    (tmp_path / "mynotes" / "keep.txt").write_text("mine too")
    sc = scenario(work, ('name = "default"', f"name = {name!r}".replace("'", '"')
                         if "\t" not in name else 'name = "tab\\there"'))
    before = _tree(tmp_path)
    monkeypatch.chdir(work)
    argv = [verb, sc, "--quiet"] + (["--quick"] if verb == "report" else [])
    refused(capsys, argv, "name")
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("name", ["ok_name", "v1.2-test", "...x"])
def test_safe_names_are_kept(tmp_path, name):
    from uavarm.scenario import load_scenario

    sc = load_scenario(scenario(tmp_path, ('name = "default"', f'name = "{name}"')))
    assert sc.name == name


def test_a_file_name_becomes_a_safe_default_name(tmp_path):
    from uavarm.scenario import load_scenario

    path = tmp_path / "my task (v2).toml"
    path.write_text(DEFAULT.replace('name = "default"\n', ""))
    assert load_scenario(path).name == "my_task__v2_"


def test_a_default_output_folder_reached_through_a_link_out_is_refused(tmp_path, capsys,
                                                                       monkeypatch):
    """``runs/<scenario>`` is a symbolic link to a folder elsewhere: the plan is not written
    there (the resolved path leaves ``runs/``), and the folder keeps its files."""
    elsewhere = tmp_path / "elsewhere"
    (elsewhere / "plan").mkdir(parents=True)
    (elsewhere / "plan" / "mine.txt").write_text("mine")
    work = tmp_path / "work"
    (work / "runs").mkdir(parents=True)
    (work / "runs" / "default").symlink_to(elsewhere, target_is_directory=True)
    monkeypatch.chdir(work)
    before = _tree(elsewhere)
    refused(capsys, ["plan", "--quiet"], "outside")
    assert _tree(elsewhere) == before


def test_an_output_folder_that_is_a_link_is_not_replaced(tmp_path, capsys):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "mine.txt").write_text("mine")
    link = tmp_path / "out"
    link.symlink_to(elsewhere, target_is_directory=True)
    refused(capsys, ["plan", "--quiet", "--out", str(link)], "symbolic link")
    assert link.is_symlink() and _tree(elsewhere) == {"mine.txt": b"mine"}


def test_staged_dir_refuses_a_link_and_keeps_outside_files(tmp_path):
    from uavarm.artifacts import OutputError, output_path, staged_dir

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "f").write_text("x")
    (tmp_path / "root").mkdir()
    (tmp_path / "root" / "l").symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(OutputError, match="symbolic link"):
        with staged_dir(tmp_path / "root" / "l"):
            pass
    with pytest.raises(OutputError, match="outside"):
        output_path(tmp_path / "root", "l", "plan")
    for bad in ("..", "../x", "/abs"):
        with pytest.raises(OutputError, match="folder name"):
            output_path(tmp_path / "root", bad)
    assert (elsewhere / "f").read_text() == "x"


# --------------------------------------------------------------------------- truthful figures
@pytest.mark.parametrize("change", [("wind_force = [0.0, 0.0]", "wind_force = [1e6, 0]"),
                                    ("initial_offset = [0.0, 0.0]",
                                     "initial_offset = [100, 0]")])
def test_a_run_stopped_at_once_says_so_first_and_scores_the_whole_target(tmp_path, capsys,
                                                                        change):
    import json

    sc = scenario(tmp_path, change)
    argv = ["track", sc, "--quiet", "--base-trajectory", str(PLAN_CSV), "--controller",
            "baseline"]
    assert main(argv) == 3  # ran, did not complete
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("STOPPED at t = ")
    assert main(argv + ["--json"]) == 3
    f = json.loads(capsys.readouterr().out)
    assert not f["completed"] and f["flown_fraction"] < 0.05 and f["target_s"] == 10.0
    assert 0.0 <= f["accuracy_pct"] <= 100.0 * f["flown_fraction"] + 1e-9


# --------------------------------------------------------------------------- hover
def test_a_vehicle_that_cannot_hover_is_refused_unless_allowed(tmp_path, capsys):
    out = tmp_path / "weak.urdf"
    refused(capsys, ["urdf", str(out), "--max-thrust-per-side", "1"], "cannot hover",
            "--allow-no-hover")
    assert not out.exists()
    assert main(["urdf", str(out), "--max-thrust-per-side", "1", "--allow-no-hover"]) == 0
    capsys.readouterr()
    refused(capsys, ["info", str(out)], "weak.urdf", "cannot hover")
    assert main(["info", str(out), "--allow-no-hover"]) == 0
    assert "hover needs" in capsys.readouterr().out
    refused(capsys, ["plan", "--urdf", str(out), "--quiet", "--out", str(tmp_path / "o")],
            "cannot hover")
    heavy = tmp_path / "heavy.urdf"
    heavy.write_text(URDF_2LINK.replace('<mass value="1.5"/>', '<mass value="1e6"/>', 1))
    assert heavy.read_text() != URDF_2LINK
    refused(capsys, ["info", str(heavy)], "cannot hover")


def test_the_scenario_key_allows_a_vehicle_that_cannot_hover(tmp_path):
    from uavarm.scenario import load_scenario

    path = tmp_path / "s.toml"
    path.write_text(DEFAULT.replace("[target]", "[uav]\nmax_thrust_per_side = 1.0\n\n[target]",
                                    1))
    with pytest.raises(Exception, match="cannot hover"):
        load_scenario(path).load_robot()
    path.write_text(DEFAULT.replace("[target]", "[uav]\nmax_thrust_per_side = 1.0\n"
                                    "allow_no_hover = true\n\n[target]", 1))
    assert load_scenario(path).load_robot().thrust.max_thrust_per_side == 1.0


# --------------------------------------------------------------------------- special files
@pytest.mark.parametrize("argv", [
    ["plan", "/dev/zero", "--quiet"],
    ["track", "--quiet", "--base-trajectory", "/dev/zero", "--controller", "baseline"],
    ["track", "--quiet", "--base-trajectory", "/dev/zero.ulg", "--controller", "baseline"],
])
def test_a_device_or_folder_given_as_a_file_is_refused_at_once(argv, capsys):
    began = time.perf_counter()
    refused(capsys, argv, "/dev/zero")
    assert time.perf_counter() - began < 30.0


def test_a_target_csv_that_is_a_device_is_refused(tmp_path, capsys):
    text = DEFAULT.replace('kind = "polyline"', 'kind = "csv"\nfile = "/dev/zero"')
    text = text.replace("points = [[0.0, 2.4], [1.2, 2.7], [2.4, 2.4]]\n", "")
    path = tmp_path / "s.toml"
    path.write_text(text)
    refused(capsys, ["plan", str(path), "--quiet"], "not a regular file")


def test_a_lock_on_a_urdf_where_a_joint_is_named_like_a_link_is_one_line(tmp_path, capsys):
    """Found by the CLI fuzz: Pinocchio cannot reduce such a model (two frames 'body')."""
    path = tmp_path / "clash.urdf"
    path.write_text(URDF_2LINK.replace('<joint name="base_x"', '<joint name="body"', 1))
    refused(capsys, ["info", str(path), "--lock", "elbow=0"], "clash.urdf", "'body'")


# --------------------------------------------------------------------------- studies and reruns
def test_a_finished_training_is_refused_before_any_planning(tmp_path, capsys, monkeypatch):
    import uavarm.planning as planning

    def no_planning(*a, **k):
        raise AssertionError("planned before the checkpoint check")

    monkeypatch.setattr(planning, "plan_scenario", no_planning)
    from uavarm.artifacts import write_manifest

    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "checkpoint.npz").write_bytes(b"a finished run's checkpoint")
    write_manifest(tmp_path / "o")  # a folder a training wrote
    refused(capsys, ["train", "--quiet", "--out", str(tmp_path / "o")], "checkpoint exists")


def test_a_sweep_whose_cell_fails_exits_1_and_says_so(tmp_path, capsys, monkeypatch):
    import uavarm.control.qlearning.sweep as sweep

    def cell_fails(*a, **k):
        raise RuntimeError("worker died")

    monkeypatch.setattr(sweep, "run_sweep", cell_fails)
    assert main(["sweep", "--quiet", "--base", str(PLAN_CSV), "--workers", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cell failed" in err[0] and "worker died" in err[0]


# --------------------------------------------------------------------------- vanishing masses
def test_an_arm_mass_scale_of_1e_300_is_refused(tmp_path, capsys):
    """Found by the CLI fuzz: the arm's mass matrix was singular (ZeroDivisionError)."""
    sc = scenario(tmp_path, ("arm_mass_scale = 1.0", "arm_mass_scale = 1e-300"))
    refused(capsys, ["track", sc, "--quiet", "--base-trajectory", str(PLAN_CSV)],
            "arm_mass_scale")
    for argv in (["track", "--arm-mass-scale=1e-300"], ["instability", "--heavy-scale=1e-300"]):
        refused(capsys, argv + ["--quiet"], argv[1].partition("=")[0])


def test_a_singular_arm_mass_matrix_is_a_model_error(default_robot):
    import numpy as np

    from uavarm.disturbance import scale_arm_mass
    from uavarm.errors import ModelError

    robot = scale_arm_mass(default_robot, 1e-300)
    q = np.zeros(robot.nq)
    q[1] = 1.0
    with pytest.raises(ModelError, match="singular"):
        robot.arm_forward_dynamics(q, np.zeros(robot.nv), np.zeros(3), np.zeros(2))


# --------------------------------------------------------------------------- sizes of values
@pytest.mark.parametrize("text, pattern", [
    ('name = "x"\na = ' + "[" * 50_000 + "]" * 50_000, "nested deeper than 16 levels"),
    ('name = "x"\na = ' + "[" * 3_000 + "]" * 3_000, "nested deeper than 16 levels"),
    ('name = "x"\n[target]\npoints = ' + "[" * 40 + "]" * 40, "nested deeper than 16 levels"),
    ('name = "x"\nseed = ' + "9" * 5_000, "an integer of more than 4300 digits"),
    ('name = "x"\nseed = ' + "9" * 4_000, "seed = <a number of 4000 digits> must be <="),
])
def test_toml_too_deep_or_too_long_is_one_line(tmp_path, capsys, text, pattern):
    path = tmp_path / "s.toml"
    path.write_text(text)
    refused(capsys, ["plan", str(path), "--quiet"], pattern)
    family = tmp_path / "f.toml"
    family.write_text(text.replace('name = "x"\n', ""))
    if "nested" in pattern:
        refused(capsys, ["compare", "--family", str(family), "--quiet"], pattern)


def test_a_scenario_argument_thousands_of_characters_long_is_one_line(capsys):
    refused(capsys, ["plan", "x" * 5_000, "--quiet"], "5000 characters long")


@pytest.mark.parametrize("verb", [["compare", "--quick"], ["report", "--quick"]])
def test_a_robot_that_does_not_load_is_exit_2_in_compare_and_report(tmp_path, capsys, verb):
    """As in every other verb (these two said exit 1 after failing each cell or stage)."""
    bad = tmp_path / "bad.urdf"
    bad.write_text('<robot name="x"><link name="a"/></robot>')
    for urdf in ("/etc/passwd", str(bad)):
        refused(capsys, [*verb, "--urdf", urdf, "--quiet", "--out", str(tmp_path / "o")],
                urdf)
        assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("flags", [["--episodes", "5"], ["--bins", "11"],
                                   ["--episodes", "5", "--bins", "11"]])
def test_table_options_for_another_controller_are_refused_not_ignored(capsys, flags):
    refused(capsys, ["track", "--controller", "mpc", "--base-trajectory", str(PLAN_CSV),
                     "--quiet", *flags], "apply to --controller rl")


def test_track_takes_bins_for_the_table(capsys):
    import json

    argv = ["track", "--controller", "rl", "--base-trajectory", str(PLAN_CSV), "--episodes",
            "300", "--bins", "11", "--quiet", "--json"]
    assert main(argv) == 0
    f = json.loads(capsys.readouterr().out)
    assert f["training"]["bins"] == 11
    refused(capsys, argv[:-2] + ["--bins", "1", "--quiet"], "--bins")
