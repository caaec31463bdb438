"""Minimum-acceleration smoothing of a planned path by QP (OSQP)."""

import re
from dataclasses import dataclass

import numpy as np
import pytest

from planners.errors import SmoothingError, TrajectoryLimitError
from planners.obstacles import CircleObstacle
from planners.smoothing import SmoothingSettings, smooth_path, thrust_polygon
from planners.trajectory import BaseTrajectory, G, VehicleLimits, check_limits

VEHICLE = VehicleLimits(mass=2.0, max_thrust=30.0, pitch_limit=0.6, max_speed=2.0)


@dataclass(frozen=True)
class Strip:
    """A static horizontal strip zmin < z < zmax (all x)."""

    zmin: float = 0.0
    zmax: float = 4.0

    def margin(self, t, x, z):
        return min(z - self.zmin, self.zmax - z)


def test_sharp_corner_becomes_flyable():
    """A right-angle corner taken at about 1.3 m/s: the clamped spline through the waypoints
    breaks a limit, the smoothed trajectory keeps every limit and stays within the trust box."""
    t = np.array([0.0, 1.5, 2.3, 4.0])
    xz = np.array([[0.0, 2.0], [2.0, 2.0], [2.0, 3.0], [2.0, 3.5]])
    vehicle = VehicleLimits(mass=2.0, max_thrust=30.0, pitch_limit=0.4, max_speed=2.0)
    naive = BaseTrajectory.from_waypoints(t, xz, vehicle, check=False)
    with pytest.raises(TrajectoryLimitError, match="pitch"):
        check_limits(naive, vehicle)
    rep = smooth_path(t, xz, Strip(), (), 0.3, 1.0, vehicle)
    check_limits(rep.trajectory, vehicle)
    assert rep.max_pitch <= vehicle.pitch_limit
    lin = np.column_stack([np.interp(rep.trajectory.t, t, xz[:, 0]),
                           np.interp(rep.trajectory.t, t, xz[:, 1])])
    # the knots keep to the box; the spline between them may bulge by millimetres
    assert np.max(np.abs(rep.trajectory.xz - lin)) <= SmoothingSettings().trust + 0.01
    np.testing.assert_allclose(rep.trajectory.xz[0], xz[0], atol=1e-9)


def test_hover_stays_a_hover():
    t = np.array([0.0, 4.0])
    xz = np.array([[1.0, 2.0], [1.0, 2.0]])
    rep = smooth_path(t, xz, Strip(), (), 0.3, 1.0, VEHICLE)
    np.testing.assert_allclose(rep.trajectory.xz, np.tile(xz[0], (rep.trajectory.t.size, 1)),
                               atol=1e-5)
    assert rep.max_thrust == pytest.approx(VEHICLE.mass * G, rel=1e-4)


def test_obstacle_constraints_are_kept():
    """A path passing close above a disc: the smoothing may not cut into it."""
    t = np.array([0.0, 3.0, 6.0])
    xz = np.array([[0.0, 2.0], [1.5, 2.9], [3.0, 2.0]])
    obstacle = (CircleObstacle((1.5, 2.0), 0.4),)
    rep = smooth_path(t, xz, Strip(), obstacle, 0.45, 1.0, VEHICLE)
    d = obstacle[0].signed_distance(rep.trajectory.t, rep.trajectory.xz)
    assert d.min() > 0.45
    assert rep.min_clearance == pytest.approx(d.min() - 0.45)


def test_impossible_corridor_fails_clearly():
    """A thin strip and a demand to stop dead from 1.9 m/s: no flyable trajectory exists, and
    the one-line message names the limit that the corridor asks too much of, and when."""
    t = np.array([0.0, 1.0, 1.05])
    xz = np.array([[0.0, 2.0], [1.9, 2.0], [1.9, 2.0]])
    with pytest.raises(SmoothingError) as info:
        smooth_path(t, xz, Strip(1.98, 2.02), (), 0.3, 1.0, VEHICLE,
                    SmoothingSettings(trust=0.01))
    message = str(info.value)
    assert re.fullmatch(r"smoothing infeasible: the corridor asks for more (pitch|thrust|speed) "
                        r"than the vehicle has at t = \d\.\d\d s \(by [0-9.e+-]+ m/s(\^2)?\) "
                        r"\(after 6 QP attempts\)", message), message
    assert "\n" not in message


def test_heavy_vehicle_hovers_within_its_thrust():
    """A vehicle that needs 82 % of its thrust to hover (the heavy arm's 2.5 kg on 30 N): the
    thrust bound scales the part above hover, so a gentle path still smooths (the pitch cone
    clipped at T_max cos(pitch_max) held it below its own weight, an infeasible QP)."""
    heavy = VehicleLimits(mass=2.5, max_thrust=30.0, pitch_limit=0.6, max_speed=2.0)
    assert 0.9 * heavy.max_thrust * np.cos(0.9 * heavy.pitch_limit) < heavy.mass * G
    t = np.array([0.0, 4.0, 8.0])
    xz = np.array([[0.0, 2.0], [1.5, 2.3], [3.0, 2.0]])
    rep = smooth_path(t, xz, Strip(), (), 0.3, 1.0, heavy)
    check_limits(rep.trajectory, heavy)
    assert rep.attempts == 1
    assert rep.max_thrust == pytest.approx(heavy.mass * G, rel=0.05)


def test_thrust_polygon_is_inside_the_cone_and_disc_and_holds_the_hover():
    vehicle = VehicleLimits(mass=2.5, max_thrust=30.0, pitch_limit=0.6, max_speed=2.0)
    normals, bounds = thrust_polygon(vehicle, 0.9)
    # the polygon's vertices (chord ends) lie on the arc of radius g + 0.9 (T/m - g)
    radius = G + 0.9 * (vehicle.max_thrust / vehicle.mass - G)
    phi = np.linspace(-0.54, 0.54, normals.shape[0] + 1)
    ends = radius * np.column_stack([np.sin(phi), np.cos(phi)])
    assert np.all(normals @ ends.T <= bounds[:, None] + 1e-9)
    assert np.all(np.hypot(*ends.T) <= vehicle.max_thrust / vehicle.mass)
    assert np.all(normals @ np.array([0.0, G]) < bounds)  # hover is inside
    # and nothing of it tilts past the (scaled) pitch limit
    assert np.all(np.abs(np.arctan2(ends[:, 0], ends[:, 1])) <= 0.54 + 1e-12)


def test_jerk_term_lowers_the_pitch_acceleration_and_starts_level():
    """The sharp corner again: with the jerk term the smoothed trajectory asks for much less
    pitch acceleration (rotor moment) than with a negligible one, and it leaves the start level
    and still."""
    t = np.array([0.0, 1.5, 2.3, 4.0])
    xz = np.array([[0.0, 2.0], [2.0, 2.0], [2.0, 3.0], [2.0, 3.5]])
    peaks = {}
    for w in (1e-9, SmoothingSettings().jerk_weight):
        traj = smooth_path(t, xz, Strip(), (), 0.3, 1.0, VEHICLE,
                           SmoothingSettings(jerk_weight=w)).trajectory
        peaks[w] = float(np.max(np.abs(traj.pitchdd)))
    assert peaks[SmoothingSettings().jerk_weight] < 0.7 * peaks[1e-9], peaks
    assert abs(traj.pitch[0]) < 1e-9 and abs(traj.pitchd[0]) < 1e-9
