"""Published aerial-manipulator URDFs (example-robot-data): they load, the 5-joint arm with its
wrist locked, and their arm dynamics equal an independent rigid-body computation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uavarm.cli import main
from uavarm.errors import ModelError
from uavarm.model import GRAVITY, N_BASE, AerialManipulator
from uavarm.urdf_tree import UrdfTree, joint_rotation, parse_urdf

DATA = Path(__file__).parent / "data" / "example_robot_data"
BORINOT = DATA / "borinot_flying_arm_2.urdf"
HEXTILT = DATA / "hextilt_flying_arm_5.urdf"
WRIST = {"flying_arm_5__j_link_3_link_4": 0.0, "flying_arm_5__j_link_4_link_5": 0.0}


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def oracle(tree: UrdfTree, body: str, angles: dict[str, float]):
    """Mass matrix and gravity torque of the arm joints named in ``angles`` (the body fixed at
    the world origin, level), from the URDF's own numbers: frames composed with numpy, each
    link's inertial mapped into the world, ``M = sum m Jv^T Jv + Jw^T R I R^T Jw`` and
    ``g = -sum m Jv^T g_vec``. No Pinocchio. Joints not named count as fixed at 0."""
    names = list(angles)
    poses = {body: (np.eye(3), np.zeros(3))}
    axes = {}  # joint name -> (origin, world axis)
    chain = {body: []}  # joints above each link, among ``names``
    stack = [body]
    while stack:
        link = stack.pop()
        R, p = poses[link]
        for j in tree.child_joints(link):
            Rj = R @ joint_rotation(j)
            pj = p + R @ j.xyz
            above = list(chain[link])
            if j.kind != "fixed":
                a = Rj @ j.axis
                Rj = Rj @ _axis_rotation(j.axis, angles.get(j.name, 0.0))
                if j.name in angles:
                    axes[j.name] = (pj, a)
                    above.append(j.name)
            poses[j.child], chain[j.child] = (Rj, pj), above
            stack.append(j.child)
    n = len(names)
    M, g = np.zeros((n, n)), np.zeros(n)
    gvec = np.array([0.0, 0.0, -GRAVITY])
    for link, inertial in tree.links.items():
        if inertial is None or link not in chain or not chain[link]:
            continue
        R, p = poses[link]
        c = p + R @ inertial.com
        Ri = R @ joint_rotation(type("O", (), {"rpy": inertial.rpy})())
        I_world = Ri @ inertial.inertia @ Ri.T
        Jv, Jw = np.zeros((3, n)), np.zeros((3, n))
        for name in chain[link]:
            o, a = axes[name]
            k = names.index(name)
            Jv[:, k] = np.cross(a, c - o)
            Jw[:, k] = a
        M += inertial.mass * Jv.T @ Jv + Jw.T @ I_world @ Jw
        g -= inertial.mass * Jv.T @ gvec
    return M, g


@pytest.mark.smoke
@pytest.mark.parametrize("path, lock", [(BORINOT, {}), (HEXTILT, WRIST)],
                         ids=["borinot_2", "hextilt_5_wrist_locked"])
def test_published_arm_dynamics_match_an_independent_computation(path, lock):
    r = AerialManipulator.from_urdf(path, lock=lock)
    assert r.nq == N_BASE + r.n_arm and r.nq == (5 if path == BORINOT else 6)
    assert r.axis_projection < 1e-4  # the files' rounded angles (1.5708 for pi/2)
    tree = parse_urdf(path.read_text(), str(path))
    rng = np.random.default_rng(3)
    for _ in range(10):
        q_arm = rng.uniform(r.arm_lower, r.arm_upper)
        M, g = oracle(tree, r.body_link,
                      {j.name: float(a) for j, a in zip(r.arm_joints, q_arm, strict=True)}
                      | lock)
        M, g = M[:r.n_arm, :r.n_arm], g[:r.n_arm]
        q = r.configuration((0.0, 0.0, 0.0), q_arm)
        # the projection onto ±y moves the model by about 1e-5 rad: tolerances to match
        np.testing.assert_allclose(r.mass_matrix(q)[N_BASE:, N_BASE:], M, rtol=0, atol=1e-6)
        np.testing.assert_allclose(r.gravity_forces(q)[N_BASE:], g, rtol=0, atol=1e-5)
        # the planar geometry read at load (vectorised kinematics, hover moment) is Pinocchio's
        np.testing.assert_allclose(r.ee_in_body_batch(q_arm), r.ee_in_body(q_arm), atol=1e-12)
        assert r.hover_pitch_moment(q_arm) == pytest.approx(r.gravity_forces(q)[2], abs=1e-12)


def test_hextilt_without_lock_names_the_wrist_and_how_to_lock_it():
    with pytest.raises(ModelError) as exc:
        AerialManipulator.from_urdf(HEXTILT)
    msg = str(exc.value)
    assert "flying_arm_5__j_link_3_link_4" in msg and "--lock" in msg and "\n" not in msg


def test_info_reports_locks_and_projection(capsys):
    import json
    assert main(["info", str(HEXTILT), "--lock", "flying_arm_5__j_link_3_link_4=0",
                 "--lock", "flying_arm_5__j_link_4_link_5=0", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["nq"] == 6
    assert [j["name"] for j in s["locked_joints"]] == sorted(WRIST)
    assert 0.0 < s["axis_projection_rad"] < 1e-3


@pytest.mark.parametrize("lock, match", [
    ({"nope": 0.0}, r"lock names joint 'nope', which is not a movable joint"),
    ({"flying_arm_5__j_link_3_link_4": 3.0}, r"outside the joint's limits"),
    ({"flying_arm_5__j_link_3_link_4": float("nan")}, r"finite number"),
])
def test_bad_locks_are_one_line_errors(lock, match):
    with pytest.raises(ModelError, match=match):
        AerialManipulator.from_urdf(HEXTILT, lock=lock | {"flying_arm_5__j_link_4_link_5": 0.0})


def test_cli_bad_lock_exits_2(capsys):
    assert main(["info", str(HEXTILT), "--lock", "flying_arm_5__j_link_3_link_4"]) == 2
    err = capsys.readouterr().err  # argparse's error, on one line
    assert err.count("\n") == 1 and "expected NAME=ANGLE" in err
    assert main(["info", str(HEXTILT), "--lock", "nope=0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "lock names joint 'nope'" in err


def test_scenario_lock_and_uav_keys(tmp_path):
    from uavarm.scenario import ScenarioError, parse_scenario

    text = (f'robot = "{HEXTILT}"\nlock = {{ flying_arm_5__j_link_3_link_4 = 0.0, '
            f'flying_arm_5__j_link_4_link_5 = 0.0 }}\n[uav]\nmax_thrust_per_side = 20.0\n'
            f'[target]\nkind = "line"\npoints = [[0.0, 1.0], [0.2, 1.0]]\n')
    sc = parse_scenario(text, "t.toml", tmp_path)
    r = sc.load_robot()
    assert r.nq == 6 and r.thrust.max_thrust_per_side == 20.0 and r.thrust.rotor_arm == 0.2
    with pytest.raises(ScenarioError, match=r"lock must be a table"):
        parse_scenario('lock = 3.0\n[target]\nkind = "line"\npoints = [[0, 1], [0.2, 1]]\n',
                       "t.toml", tmp_path)
    with pytest.raises(ScenarioError, match=r"must be an angle in radians"):
        parse_scenario(text.replace("link_4_link_5 = 0.0", 'link_4_link_5 = "x"'), "t.toml",
                       tmp_path)
