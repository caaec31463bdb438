"""Scenario files: the embedded default, typed sections, and one-line errors for bad input."""

from __future__ import annotations

import pytest

from uavarm.errors import ScenarioError
from uavarm.scenario import SCHEMA, embedded_scenarios, load_scenario, parse_scenario

MINIMAL = """
[target]
kind = "line"
points = [[0.0, 2.0], [1.0, 2.0]]
duration = 2.0
dt = 0.1
"""


def test_default_scenario_loads_and_builds():
    sc = load_scenario()
    assert sc.name == "default" and "default" in embedded_scenarios()
    assert sc.robot == "quadrotor_2link" and sc.seed == 0
    target = sc.build_target()
    assert target.n == 201 and target.dt == pytest.approx(0.05)
    obstacles = sc.build_obstacles()
    assert len(obstacles) == 3
    moving = [o for o in obstacles if tuple(o.v0) != (0.0, 0.0)]
    assert len(moving) == 1  # one crosses the UAV's way
    settings = sc.planner_settings()
    assert settings.algorithm == "RRTstar" and settings.ttc_min == 1.5 and settings.seed == 0
    # our learner: the paper's 15,000 episodes and discount, a learning rate of 1 on the
    # deterministic MDP, from Q = 0 (the paper's 0.1 is `--paper`)
    assert (sc.learning.episodes, sc.learning.learning_rate, sc.learning.discount,
            sc.learning.initial_q) == (15000, 1.0, 0.9, "zero")
    assert sc.mpc.horizon == 20 and sc.disturbance.arm_mass_scale == 1.0


def test_defaults_fill_missing_sections():
    sc = parse_scenario(MINIMAL, "m.toml")
    for section, keys in SCHEMA.items():
        if section in ("", "target", "obstacles"):
            continue
        values = getattr(sc, section)
        for key, spec in keys.items():
            assert getattr(values, key) == spec.default
    assert sc.obstacles == () and sc.name == "scenario"


@pytest.mark.parametrize("text, pattern", [
    ("name = 3\n" + MINIMAL, r"m.toml: name must be a string, got 3 \(int\)"),
    ("colour = 'red'\n" + MINIMAL, r"the top level has unknown key 'colour'; allowed: name"),
    (MINIMAL + "[planner]\ntime_limit = -1.0\n", r"\[planner\] time_limit = -1.0 must be > 0"),
    (MINIMAL + "[planner]\nalgorithm = 'PRM'\n",
     r"\[planner\] algorithm = 'PRM' is not allowed; choose one of RRTstar"),
    (MINIMAL + "[planner]\nttc_min = 'x'\n", r"ttc_min must be a number, got 'x' \(str\)"),
    (MINIMAL + "[planner]\nfoo = 1\n", r"\[planner\] has unknown key 'foo'; allowed: algorithm"),
    (MINIMAL + "[learning]\nlearning_rate = 1.5\n", r"learning_rate = 1.5 must be <= 1"),
    (MINIMAL + "[learning]\nepisodes = 0\n", r"episodes = 0 must be >= 1"),
    (MINIMAL + "[learning]\nepisodes = 2.5\n", r"episodes must be an integer"),
    (MINIMAL + "[wind]\nspeed = 3\n", r"unknown section \[wind\]"),
    (MINIMAL + "[mpc]\nmode = 'sqp'\n", r"\[mpc\] mode = 'sqp' is not allowed; choose one of "
                                        r"converged, rti"),
    (MINIMAL + "[[obstacles]]\nshape = 'circle'\ncenter = [1, 1]\n", r"needs radius"),
    (MINIMAL + "[[obstacles]]\nshape = 'star'\ncenter = [1, 1]\n", r"'star' is not allowed"),
    (MINIMAL + "[[obstacles]]\nshape = 'box'\ncenter = [1, 1]\nsize = [1, 0]\n", r"needs size"),
    (MINIMAL + "[[obstacles]]\ncenter = [1]\nradius = 1\n", r"center must be a pair"),
    ("[target]\nkind = 'arc'\ncenter = [0, 0]\n", r"\[target\] needs radius"),
    ("[target]\nkind = 'line'\npoints = [[0, 0], [1, 1], [2, 2]]\n", r"exactly two"),
    ("[target\n", r"not valid TOML"),
])
def test_bad_scenarios_name_the_key(text, pattern):
    with pytest.raises(ScenarioError, match=pattern) as info:
        parse_scenario(text, "m.toml")
    assert "\n" not in str(info.value)


def test_bad_values_found_when_building(tmp_path):
    sc = parse_scenario(MINIMAL.replace("dt = 0.1", "dt = 0.3"), "m.toml")
    with pytest.raises(ScenarioError, match=r"m.toml: \[target\] .*whole number"):
        sc.build_target()
    csv_sc = parse_scenario("[target]\nkind = 'csv'\nfile = 'none.csv'\n", "m.toml", tmp_path)
    with pytest.raises(ScenarioError, match="none.csv: no such file"):
        csv_sc.build_target()


def test_scenario_files_and_relative_paths(tmp_path):
    (tmp_path / "t.csv").write_text("t,x,z\n0,0,2\n1,0.5,2\n2,1,2\n")
    f = tmp_path / "mine.toml"
    f.write_text("robot = 'quadrotor_2link_long'\n[target]\nkind = 'csv'\nfile = 't.csv'\n"
                 "dt = 0.5\n")
    sc = load_scenario(f)
    assert sc.name == "mine"
    assert sc.build_target().n == 5
    assert sc.load_robot().reach == pytest.approx(1.3)
    with pytest.raises(ScenarioError, match="neither a file nor an embedded scenario"):
        load_scenario("no-such-scenario")
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "absent.toml")


def test_every_mpc_key_reaches_the_mpc_settings_under_its_own_name():
    """[mpc] is mapped once: each key of the schema is a field of MpcSpec and of MpcSettings
    with the schema's default, and a scenario's value arrives in the MPC's settings."""
    import dataclasses

    from uavarm.control.mpc import MpcSettings
    from uavarm.loop import mpc_settings
    from uavarm.scenario import SCHEMA, MpcSpec, load_scenario

    keys = SCHEMA["mpc"]
    spec = {f.name: f.default for f in dataclasses.fields(MpcSpec)}
    settings = {f.name: f.default for f in dataclasses.fields(MpcSettings)}
    assert set(spec) == set(keys)
    for key, k in keys.items():
        assert spec[key] == k.default == settings[key], key
    sc = load_scenario()
    other = {"horizon": 7, "mode": "rti", "solver": "ipopt", "library": "per-variant"}
    sc = dataclasses.replace(sc, mpc=MpcSpec(**other))
    got = mpc_settings(sc, sc.build_target())
    assert {k: getattr(got, k) for k in other} == other


def test_every_number_of_the_schema_has_a_range():
    """No numeric key is unbounded above: 1e300 or 2**62 is refused in one line where it
    enters, not met as an overflow, a NaN or a hang later."""
    from uavarm.scenario import SCHEMA

    open_ended = [f"[{s}] {k}" for s, keys in SCHEMA.items() for k, key in keys.items()
                  if key.kind in ("int", "float") and key.maximum is None]
    assert open_ended == []


@pytest.mark.parametrize("section, key, value", [
    ("learning", "tracking_frequency", "1e300"), ("learning", "episodes", str(2**62)),
    ("learning", "rollout_substeps", "1000000000"), ("learning", "bins", "1000000"),
    ("learning", "memory_budget_gib", "1e12"), ("disturbance", "position_noise", "1e300"),
    ("disturbance", "gyro_noise", "1e300"),
])
def test_huge_numbers_are_refused_where_they_enter(tmp_path, section, key, value):
    from uavarm.errors import ScenarioError
    from uavarm.scenario import load_scenario

    path = tmp_path / "s.toml"
    path.write_text(f'name = "s"\n[target]\nkind = "line"\npoints = [[0.0, 2.4], [0.4, 2.5]]\n'
                    f'duration = 1.0\ndt = 0.05\n[{section}]\n{key} = {value}\n')
    with pytest.raises(ScenarioError, match=rf"\[{section}\] {key}|{key}.*must be <="):
        load_scenario(path)
