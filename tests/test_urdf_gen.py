"""Shipped variants are what urdf_gen writes; generated variants carry their parameters."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from uavarm.cli import main
from uavarm.errors import ModelError
from uavarm.model import AerialManipulator
from uavarm.robots import find_urdf, urdf_dir, variant_names
from uavarm.urdf_gen import DEFAULT, VARIANTS, VariantParameters, to_urdf, variants_table


def test_shipped_files_and_readme_match_the_generator():
    assert variant_names() == sorted(VARIANTS)
    for name, params in VARIANTS.items():
        assert find_urdf(name).read_text() == to_urdf(params), f"urdf/{name}.urdf is stale"
    assert variants_table() in (urdf_dir() / "README.md").read_text()


def test_default_variant_has_the_design_parameters(default_robot):
    r = default_robot
    assert [j.name for j in r.arm_joints] == ["shoulder", "elbow"] and r.ee_frame == "ee"
    assert r.explicit_base and r.nq == r.nv == 5
    assert r.body_mass == pytest.approx(1.5) and r.arm_mass == pytest.approx(0.5)
    assert r.model.inertias[r.base_joint_id].inertia[1, 1] == pytest.approx(0.02)
    assert r.link_lengths.tolist() == pytest.approx([0.5, 0.4])
    assert r.mount.tolist() == pytest.approx([0.0, 0.1])
    assert r.arm_lower.tolist() == [-1.4, -2.6] and r.arm_upper.tolist() == [1.4, 2.6]
    assert r.arm_effort_limit.tolist() == [6.0, 3.0]
    assert (r.thrust.rotor_arm, r.thrust.max_thrust_per_side, r.thrust.pitch_limit) == (
        0.2, 15.0, 0.6)
    # the arm points straight up at q = 0
    assert r.ee_in_body([0.0, 0.0]).tolist() == pytest.approx([0.0, 1.0])


@pytest.mark.parametrize("scale", [0.5, 2.0, 3.0])
def test_mass_scale_scales_the_arm_only(scale):
    r = AerialManipulator.from_xml(to_urdf(replace(DEFAULT, mass_scale=scale)))
    assert r.arm_mass == pytest.approx(0.5 * scale, abs=1e-12)
    assert r.body_mass == pytest.approx(1.5)
    i_link1 = r.model.inertias[r.arm_joint_ids[0]].inertia[1, 1]
    assert i_link1 == pytest.approx(scale * 0.3 * 0.5**2 / 12, abs=1e-15)


def test_bad_parameters_are_refused():
    with pytest.raises(ModelError, match="link_masses has 1 entries"):
        VariantParameters(link_masses=(0.3,))
    with pytest.raises(ModelError, match="link_lengths must be positive"):
        VariantParameters(link_lengths=(0.5, -0.4))
    with pytest.raises(ModelError, match="lower < upper"):
        VariantParameters(joint_lower=(1.5, -2.6))


def test_cli_writes_a_variant_that_loads_with_its_parameters(tmp_path, capsys):
    out = tmp_path / "mine.urdf"
    argv = ["urdf", str(out), "--link-lengths", "0.6", "0.5", "--link-masses", "0.35", "0.25",
            "--mount-offset", "0.12", "--mass-scale", "1.5", "--max-thrust-per-side", "18"]
    assert main(argv) == 0
    r = AerialManipulator.from_urdf(out)
    assert r.link_lengths.tolist() == pytest.approx([0.6, 0.5])
    assert r.arm_mass == pytest.approx(1.5 * 0.6)
    assert r.mount.tolist() == pytest.approx([0.0, 0.12])
    assert r.thrust.max_thrust_per_side == 18.0 and r.name == "mine"
    capsys.readouterr()
    # nothing is overwritten without --force, and the error is one line with exit code 2
    before = out.read_text()
    assert main(["urdf", str(out), "--mass-scale", "3"]) == 2
    assert "exists" in capsys.readouterr().err and out.read_text() == before
    assert main(["urdf", str(out), "--mass-scale", "3", "--force"]) == 0
    assert AerialManipulator.from_urdf(out).arm_mass == pytest.approx(3 * 0.5)  # from --from


def test_cli_urdf_below_and_bad_values(tmp_path, capsys):
    out = tmp_path / "hang.urdf"
    assert main(["urdf", str(out), "--below", "--no-base-joints", "--axis-minus-y"]) == 0
    r = AerialManipulator.from_urdf(out)
    assert not r.explicit_base and r.mount[1] < 0 and r.ee_in_body([0.0, 0.0])[1] < 0
    capsys.readouterr()
    assert main(["urdf", str(tmp_path / "x.urdf"), "--link-lengths", "0.5", "0.4",
                 "--link-masses", "0.3"]) == 2
    assert "link_masses has 1 entries, link_lengths has 2" in capsys.readouterr().err
    assert main(["urdf", str(tmp_path / "nodir" / "x.urdf")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert not (tmp_path / "x.urdf").exists()


def test_cli_urdf_other_number_of_links(tmp_path):
    """Per-joint values the user did not give follow the number of links given."""
    out = tmp_path / "arm3.urdf"
    assert main(["urdf", str(out), "--link-lengths", "0.4", "0.3", "0.25",
                 "--link-masses", "0.25", "0.2", "0.1"]) == 0
    r = AerialManipulator.from_urdf(out)
    assert r.n_arm == 3 and r.nq == 6
    assert r.link_lengths == pytest.approx([0.4, 0.3, 0.25])
    assert r.arm_effort_limit.tolist() == [6.0, 3.0, 3.0]  # the elbow's, repeated
    assert r.reach_annulus()[1] == pytest.approx(0.95)
    assert main(["urdf", str(tmp_path / "one.urdf"), "--link-lengths", "0.5"]) == 0
    assert AerialManipulator.from_urdf(tmp_path / "one.urdf").n_arm == 1


def test_cli_info_json(capsys):
    assert main(["info", "quadrotor_2link_heavy", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["nq"] == 5 and s["ee_frame"] == "ee"
    assert [j["name"] for j in s["arm_joints"]] == ["shoulder", "elbow"]
    assert s["mass_kg"]["arm"] == pytest.approx(1.0)
    assert s["reach_m"] == pytest.approx(0.9)
    assert s["thrust"]["max_thrust_per_side_N"] == 15.0


def test_cli_info_unknown_variant(capsys):
    assert main(["info", "quadrotor_9link"]) == 2
    err = capsys.readouterr().err
    assert "not a shipped variant" in err and "quadrotor_2link" in err
