"""BaseTrajectory: pitch and thrust closed forms, limits, interpolation, CSV files."""

import math

import numpy as np
import pytest

from planners.errors import InvalidParameterError, TrajectoryFileError, TrajectoryLimitError
from planners.trajectory import BaseTrajectory, G, VehicleLimits, check_limits

VEHICLE = VehicleLimits(mass=2.0, max_thrust=30.0, pitch_limit=0.6, max_speed=3.0)


def test_constant_acceleration_gives_closed_form_pitch_and_thrust():
    ax, az, T = 1.2, 0.8, 2.0
    t = np.linspace(0.0, T, 5)
    xz = np.column_stack([0.5 * ax * t**2, 1.0 + 0.5 * az * t**2])
    traj = BaseTrajectory.from_waypoints(t, xz, VEHICLE, v_end=(ax * T, az * T))
    np.testing.assert_allclose(traj.xdd, ax, atol=1e-9)
    np.testing.assert_allclose(traj.zdd, az, atol=1e-9)
    np.testing.assert_allclose(traj.pitch, math.atan2(ax, az + G), atol=1e-9)
    np.testing.assert_allclose(traj.pitchd, 0.0, atol=1e-9)
    np.testing.assert_allclose(traj.thrust(VEHICLE.mass), VEHICLE.mass * math.hypot(ax, az + G))
    assert traj.pitch[0] > 0.0  # accelerating toward +x tilts the thrust toward +x


def test_hover_has_zero_pitch_and_weight_thrust():
    traj = BaseTrajectory.from_waypoints([0.0, 1.0, 3.0], [[1.0, 2.0]] * 3, VEHICLE)
    np.testing.assert_allclose(traj.pitch, 0.0, atol=1e-12)
    np.testing.assert_allclose(traj.thrust(VEHICLE.mass), VEHICLE.mass * G)
    np.testing.assert_allclose(traj.xz, [[1.0, 2.0]] * traj.t.size)


def test_pitch_rate_matches_finite_difference_of_pitch():
    knots = np.array([0.0, 1.0, 2.5, 4.0])
    traj = BaseTrajectory.from_waypoints(
        knots, [[0, 0], [1.0, 0.4], [2.0, 0.1], [3.0, 0.0]], VEHICLE, dt=0.001
    )
    fd = np.gradient(traj.pitch, traj.t)
    # the jerk of a cubic spline jumps at the knots, and so does the pitch rate
    away = np.min(np.abs(traj.t[:, None] - knots[None, :]), axis=1) > 0.005
    np.testing.assert_allclose(traj.pitchd[away], fd[away], atol=2e-3)


def test_waypoints_are_passed_with_zero_end_velocity():
    tw = [0.0, 1.0, 2.0, 3.5]
    xz = np.array([[0.0, 0.0], [1.0, 0.5], [1.5, 0.5], [2.0, 0.0]])
    traj = BaseTrajectory.from_waypoints(tw, xz, VEHICLE)
    s = traj.at(np.array(tw))
    np.testing.assert_allclose(np.column_stack([s.x, s.z]), xz, atol=1e-12)
    assert traj.xd[0] == pytest.approx(0.0) and traj.zd[-1] == pytest.approx(0.0)


def test_spline_is_c2_at_the_knots():
    knots = [0.0, 1.0, 2.5, 4.0]
    xz = [[0.0, 0.0], [1.0, 0.4], [2.0, 0.1], [3.0, 0.0]]
    traj = BaseTrajectory.from_waypoints(knots, xz, VEHICLE, dt=1e-4)
    for tk in knots[1:-1]:
        k = int(np.argmin(np.abs(traj.t - tk)))
        for name in ("x", "z", "xd", "zd", "xdd", "zdd"):
            v = getattr(traj, name)
            assert abs(v[k + 1] - v[k - 1]) < 1e-3, (name, tk)


def test_pitch_limit_raises_with_time_and_excess():
    with pytest.raises(TrajectoryLimitError, match="pitch limit") as info:
        BaseTrajectory.from_waypoints([0.0, 0.5], [[0.0, 0.0], [2.0, 0.0]], VEHICLE)
    err = info.value
    assert err.limit == "pitch" and err.value > VEHICLE.pitch_limit and err.time in (0.0, 0.5)


def test_thrust_limit_raises():
    with pytest.raises(TrajectoryLimitError, match="thrust") as info:
        BaseTrajectory.from_waypoints([0.0, 1.0], [[0.0, 0.0], [0.0, 1.5]], VEHICLE)
    assert info.value.limit == "thrust"


def test_retiming_finds_smallest_uniform_stretch():
    tw, xz = np.array([0.0, 0.5]), np.array([[0.0, 0.0], [2.0, 0.0]])
    traj = BaseTrajectory.from_waypoints(tw, xz, VEHICLE, retime=True)
    check_limits(traj, VEHICLE)
    assert abs(traj.pitch).max() == pytest.approx(VEHICLE.pitch_limit, rel=1e-4)  # tight
    # a shorter stretch than the one found violates the limit
    with pytest.raises(TrajectoryLimitError):
        BaseTrajectory.from_waypoints(tw * 0.999 * traj.t1 / 0.5, xz, VEHICLE)


def test_retiming_for_speed():
    slow = VehicleLimits(mass=2.0, max_thrust=30.0, pitch_limit=0.6, max_speed=0.5)
    traj = BaseTrajectory.from_waypoints([0.0, 4.0], [[0.0, 0.0], [2.0, 0.0]], slow, retime=True)
    assert traj.speed().max() == pytest.approx(0.5, rel=1e-4)


def test_validation_errors():
    with pytest.raises(InvalidParameterError, match="increase"):
        BaseTrajectory.from_waypoints([0.0, 0.0], [[0, 0], [1, 1]], VEHICLE)
    z = np.zeros(3)
    with pytest.raises(InvalidParameterError, match="t must increase"):
        BaseTrajectory(np.array([0.0, 2.0, 1.0]), z, z, z, z, z, z, z, z)
    with pytest.raises(InvalidParameterError, match="not finite"):
        BaseTrajectory(np.arange(3.0), np.array([0, np.nan, 0]), z, z, z, z, z, z, z)
    with pytest.raises(InvalidParameterError, match="samples"):
        BaseTrajectory(np.arange(3.0), np.zeros(2), z, z, z, z, z, z, z)
    with pytest.raises(InvalidParameterError, match="hover"):
        VehicleLimits(mass=2.0, max_thrust=10.0, pitch_limit=0.6, max_speed=1.0)
    with pytest.raises(InvalidParameterError, match="pitch_limit"):
        VehicleLimits(mass=2.0, max_thrust=30.0, pitch_limit=2.0, max_speed=1.0)


def test_at_interpolates_and_clamps():
    traj = BaseTrajectory.from_waypoints([0.0, 2.0], [[0.0, 1.0], [1.0, 1.0]], VEHICLE, dt=0.5)
    fine = BaseTrajectory.from_waypoints([0.0, 2.0], [[0.0, 1.0], [1.0, 1.0]], VEHICLE, dt=1e-3)
    q = np.array([0.3, 1.1, 1.77])
    np.testing.assert_allclose(traj.at(q).x, fine.at(q).x, atol=1e-12)  # cubic: Hermite exact
    assert traj.at(-1.0).x == 0.0 and traj.at(5.0).x == 1.0 and traj.at(5.0).t == 2.0
    assert isinstance(traj.at(0.5).x, float)
    with pytest.raises(InvalidParameterError, match="outside"):
        traj.at(2.5, clamp=False)


def test_csv_round_trip(tmp_path):
    traj = BaseTrajectory.from_waypoints([0.0, 1.0, 3.0], [[0, 0], [1, 0.2], [2, 0]], VEHICLE)
    path = traj.to_csv(tmp_path / "base.csv")
    back = BaseTrajectory.from_csv(path)
    for name in ("t", "x", "z", "pitch", "xd", "zd", "pitchd", "xdd", "zdd"):
        np.testing.assert_array_equal(getattr(back, name), getattr(traj, name))
    assert path.read_text().splitlines()[0].startswith("t,x,z,pitch")
    assert [p.name for p in tmp_path.iterdir()] == ["base.csv"]  # no temporary file left


def test_csv_with_only_poses_derives_rates(tmp_path):
    t = np.linspace(0.0, 2.0, 201)
    rows = "\n".join(f"{a},{0.5 * a},{1.0},{0.0}" for a in t)
    path = tmp_path / "poses.csv"
    path.write_text("t,x,z,pitch\n" + rows + "\n")
    traj = BaseTrajectory.from_csv(path)
    np.testing.assert_allclose(traj.xd, 0.5)
    np.testing.assert_allclose(traj.zdd, 0.0, atol=1e-9)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty file"),
        ("t,x,z\n0,0,0\n1,1,1\n", "lacks column"),
        ("t,x,z,pitch\n0,0,0,0\n1,abc,0,0\n", r"line 3, column 'x': 'abc' is not a number"),
        ("t,x,z,pitch\n0,0,0,0\n1,0,0\n", "line 3: 3 fields"),
        ("t,x,z,pitch\n0,0,0,0\n0,1,0,0\n", "line 3, column 't'.*does not increase"),
        ("t,x,z,pitch\n0,0,0,0\n1,nan,0,0\n", "not finite"),
        ("t,x,z,pitch\n0,0,0,0\n", "at least 2 data rows"),
    ],
)
def test_bad_csv_gives_one_line_error_naming_the_file(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(TrajectoryFileError, match=match) as info:
        BaseTrajectory.from_csv(path)
    msg = str(info.value)
    assert msg.startswith(str(path)) and "\n" not in msg


def test_missing_csv_file(tmp_path):
    with pytest.raises(TrajectoryFileError, match="cannot read"):
        BaseTrajectory.from_csv(tmp_path / "nope.csv")


def _peak_pitchdd(tw, xz, dt):
    traj = BaseTrajectory.from_waypoints(tw, xz, VEHICLE, dt=dt, check=False)
    return float(np.max(np.abs(traj.pitchdd)))


def test_pitch_acceleration_has_no_impulses_at_the_knots():
    """The rotors' moment follows the pitch acceleration. Through six or more waypoints the
    spline's snap is continuous: sampling ten times finer leaves the peak where it was. Through
    fewer (the clamped cubic) the jerk jumps at the knots and the peak grows with the sampling
    rate, the sign of an impulse."""
    tw = np.linspace(0.0, 5.0, 11)
    xz = np.column_stack([0.3 * tw, 0.2 * np.sin(1.3 * tw)])
    coarse, fine = _peak_pitchdd(tw, xz, 1e-2), _peak_pitchdd(tw, xz, 1e-3)
    assert fine < 1.2 * coarse, (coarse, fine)
    few = [0.0, 1.0, 2.5, 4.0], [[0.0, 0.0], [1.0, 0.4], [2.0, 0.1], [3.0, 0.0]]
    assert _peak_pitchdd(*few, 1e-3) > 5.0 * _peak_pitchdd(*few, 1e-2)


def test_ends_are_level_and_unaccelerated():
    tw = np.linspace(0.0, 5.0, 11)
    xz = np.column_stack([0.3 * tw, 0.2 * np.sin(1.3 * tw)])
    traj = BaseTrajectory.from_waypoints(tw, xz, VEHICLE, check=False)
    for k in (0, -1):
        for name in ("xd", "zd", "xdd", "zdd", "pitch", "pitchd"):
            assert abs(getattr(traj, name)[k]) < 1e-9, (k, name)


def test_a_large_csv_is_read_within_four_times_its_size_of_memory(tmp_path):
    """The file is streamed into one array per column (a 300 MB file once took 22x its size)."""
    import tracemalloc

    n = 200_000
    t = np.arange(n) * 0.005
    data = np.column_stack([t, np.sin(t), 2.0 + np.cos(t), 0.01 * np.sin(3 * t)])
    path = tmp_path / "big.csv"
    np.savetxt(path, data, delimiter=",", header="t,x,z,pitch", comments="", fmt="%.12g")
    size = path.stat().st_size
    tracemalloc.start()
    try:
        traj = BaseTrajectory.from_csv(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert traj.t.size == n and traj.x[1] == pytest.approx(np.sin(0.005))
    assert peak < 4 * size, (peak / size, size)
