"""The embedded scenarios made for the shipped variants the default task is hard or impossible
for."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from planners.trajectory import check_limits
from planners.ttc import min_ttc
from uavarm.errors import FeasibilityError
from uavarm.experiments import track_scenario
from uavarm.planning import plan_scenario
from uavarm.scenario import build_region, embedded_scenarios, load_scenario

VARIANT_SCENARIOS = {"heavy_arm": "quadrotor_2link_heavy", "long_arm": "quadrotor_2link_long"}
# the computed-torque baseline's EE RMSE on each [m], measured 2.2 mm and 13 mm; about 2x
RMSE_BOUND_M = {"heavy_arm": 0.005, "long_arm": 0.03}


def test_the_heavy_arm_has_no_feasible_region_on_the_default_task():
    """2.5 kg on 30 N leaves 1.1 N m of pitch moment at hover; 60 % of it holds the arm's
    1.0 kg within 6.7 cm of the vertical, a workspace the default 0.1 m erosion erases."""
    default = load_scenario()
    robot = replace(default, robot="quadrotor_2link_heavy").load_robot()
    assert robot.total_mass == pytest.approx(2.5)
    assert robot.hover_moment_budget() == pytest.approx(0.2 * (30.0 - 2.5 * 9.81), rel=1e-3)
    with pytest.raises(FeasibilityError, match="empty region at every t: erosion 0.1 m leaves "
                                               "nothing"):
        plan_scenario(replace(default, robot="quadrotor_2link_heavy"))


def test_the_long_arm_region_is_all_but_closed_by_the_default_bird():
    """At t = 6 s the bird's clearance covers all of the long arm's region but a strip at its
    top (under 1 % of it); under long_arm's higher ridge over a third of the region is free."""
    fractions = {}
    for name in ("default", "long_arm"):
        sc = replace(load_scenario(name), robot="quadrotor_2link_long")
        region, obstacles = build_region(sc), sc.build_obstacles()
        x0, z0, x1, z1 = region.polygon(6.0).bounds
        gx, gz = np.meshgrid(np.linspace(x0, x1, 200), np.linspace(z0, z1, 200))
        pts = np.column_stack([gx.ravel(), gz.ravel()])
        inside = region.margins(np.full(len(pts), 6.0), pts) > 0.0
        clear = np.min([o.signed_distance(6.0, pts) for o in obstacles], axis=0) > \
            sc.planner.uav_radius
        fractions[name] = (inside & clear).sum() / inside.sum()
    assert fractions["default"] < 0.01 and fractions["long_arm"] > 0.3, fractions


@pytest.mark.parametrize("name", sorted(VARIANT_SCENARIOS))
def test_the_variant_scenario_plans_and_the_arm_tracks(name):
    sc = load_scenario(name)
    assert name in embedded_scenarios() and sc.robot == VARIANT_SCENARIOS[name]
    sp = plan_scenario(sc)
    traj, settings = sp.trajectory, sc.planner_settings()
    check_limits(traj, sp.vehicle)
    fine = np.linspace(traj.t0, traj.t1, 2001)
    s = traj.at(fine)
    xz = np.column_stack([s.x, s.z])
    assert np.all(sp.region.margins(fine, xz) > 0.0)
    for obs in sp.obstacles:
        assert np.all(obs.signed_distance(fine, xz) > settings.uav_radius)
    tau = min_ttc(xz, np.column_stack([s.xd, s.zd]), settings.uav_radius, sp.obstacles, fine)
    assert np.min(tau[fine > fine[0] + settings.ttc_min]) >= settings.ttc_min
    figures = track_scenario(sc, traj, controller="baseline").figures()
    assert figures["events"] == [] and figures["flown_fraction"] == pytest.approx(1.0)
    assert figures["rmse_m"] < RMSE_BOUND_M[name], figures["rmse_m"]
