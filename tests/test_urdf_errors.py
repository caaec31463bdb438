"""Bad URDFs: each gives one ModelError naming the file and the problem; fuzzing finds no escape."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uavarm.cli import main
from uavarm.errors import ModelError
from uavarm.model import AerialManipulator
from uavarm.urdf_gen import DEFAULT, to_urdf

GOOD = to_urdf(DEFAULT)
GOOD_BODY_ROOT = to_urdf(replace(DEFAULT, base_joints=False))
_ROTORS = "".join(
    f'  <link name="rotor{k}">\n    <inertial>\n      <mass value="0.05"/>\n'
    f'      <inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="2e-5"/>\n'
    f'    </inertial>\n    <visual><geometry><mesh filename="package://nowhere/rotor.dae"/>'
    f'</geometry></visual>\n  </link>\n'
    f'  <joint name="rotor{k}_joint" type="fixed">\n    <origin xyz="{x} {y} 0.02" rpy="0 0 0"/>\n'
    f'    <parent link="body"/>\n    <child link="rotor{k}"/>\n  </joint>\n'
    for k, (x, y) in enumerate(((0.2, 0.2), (0.2, -0.2), (-0.2, 0.2), (-0.2, -0.2))))
# a published model's idioms: rotor links and an IMU frame fixed to the body, mesh visuals that
# are not there, an EE frame with an explicit all-zero inertial
PUBLISHED_STYLE = GOOD_BODY_ROOT.replace(
    '  <link name="ee"/>\n',
    '  <link name="ee">\n    <inertial>\n      <mass value="0.0"/>\n      <inertia ixx="0" '
    'ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>\n    </inertial>\n  </link>\n'
    '  <link name="imu"/>\n  <joint name="imu_joint" type="fixed">\n    <parent link="body"/>'
    '\n    <child link="imu"/>\n  </joint>\n' + _ROTORS)


def _load(text: str, **kw) -> AerialManipulator:
    return AerialManipulator.from_xml(text, source="bad.urdf", **kw)


CASES = {
    "not xml": ("<robot name='x'><link", r"not valid XML"),
    "empty": ("   ", r"empty"),
    "no robot": ("<model name='x'/>", r"not <robot>"),
    "unknown joint type": (
        GOOD.replace('name="elbow" type="revolute"', 'name="elbow" type="hinge"'),
        r"joint 'elbow' has type 'hinge'"),
    "unknown parent": (GOOD.replace('<parent link="link1"/>', '<parent link="zzz"/>'),
                       r"parent link 'zzz'"),
    "missing base joint": (
        GOOD.replace('<joint name="base_z" type="prismatic">',
                     '<joint name="base_z" type="fixed">'),
        r"missing base joint"),
    "extra base joint": (
        GOOD.replace('<joint name="base_pitch" type="revolute">',
                     '<joint name="base_pitch" type="prismatic">'),
        r"extra base joint|missing base joint"),
    "prismatic in body-rooted": (
        GOOD_BODY_ROOT.replace('<joint name="elbow" type="revolute">',
                               '<joint name="elbow" type="prismatic">'),
        r"extra base joint 'elbow'"),
    "base pitch about x": (
        GOOD.replace('<child link="body"/>\n    <axis xyz="0 1 0"/>',
                     '<child link="body"/>\n    <axis xyz="1 0 0"/>'),
        r"base joints must be prismatic along world x"),
    "arm axis along x": (
        GOOD.replace('<child link="link2"/>\n    <axis xyz="0 1 0"/>',
                     '<child link="link2"/>\n    <axis xyz="1 0 0"/>'),
        r"arm joint 'elbow' rotates about"),
    "zero mass": (GOOD.replace('<mass value="0.2"/>', '<mass value="0"/>'),
                  r"link 'link2' has mass 0 but a non-zero inertia"),
    "negative mass": (GOOD.replace('<mass value="0.2"/>', '<mass value="-0.2"/>'),
                      r"link 'link2' has mass '-0.2'; it must be >= 0"),
    "negative inertia": (GOOD.replace('iyy="0.02"', 'iyy="-0.02"'),
                         r"link 'body' has an inertia that is not positive semi-definite"),
    "continuous arm joint": (
        GOOD.replace('<joint name="elbow" type="revolute">',
                     '<joint name="elbow" type="continuous">'),
        r"arm joint 'elbow' is continuous"),
    "revolute without limit": (
        re.sub(r'(<joint name="elbow".*?)<limit[^>]*/>', r"\1", GOOD, flags=re.S),
        r"joint 'elbow' is revolute but has no <limit>"),
    "zero effort": (GOOD.replace('effort="3"', 'effort="0"'), r"effort limit 0"),
    "bad number": (GOOD.replace('<mass value="0.3"/>', '<mass value="heavy"/>'),
                   r"is not a number"),
    "two roots": (GOOD.replace("</robot>", '<link name="stray"/></robot>'), r"one root link"),
    "massless arm link": (
        re.sub(r'(<link name="link2">).*?(</link>)', r"\1\2", GOOD, flags=re.S),
        r"arm joint 'elbow' moves no mass"),
    "bad uav element": (GOOD.replace('rotor_arm="0.2"', 'rotor_arm="-1"'), r"<uav> rotor_arm"),
}


@pytest.mark.parametrize("case", CASES)
def test_bad_urdf_raises_model_error_naming_file_and_problem(case):
    text, pattern = CASES[case]
    with pytest.raises(ModelError) as info:
        _load(text)
    msg = str(info.value)
    assert msg.startswith("bad.urdf: ")
    assert "\n" not in msg
    assert re.search(pattern, msg), msg


def test_missing_ee_frame_and_missing_file(tmp_path):
    with pytest.raises(ModelError, match="EE frame 'tool' does not exist"):
        _load(GOOD.replace('"ee"', '"tip"'), ee_frame="tool")
    with pytest.raises(ModelError, match="no such file"):
        AerialManipulator.from_urdf(tmp_path / "absent.urdf")
    with pytest.raises(ModelError, match="is a folder"):
        AerialManipulator.from_urdf(tmp_path)


def test_a_joint_named_like_the_ee_link_is_not_ambiguous():
    """Found by the fuzzer: Pinocchio's getFrameId raised on two frames named 'ee'."""
    r = _load(GOOD.replace('<joint name="ee_joint"', '<joint name="ee"'))
    assert r.ee_frame == "ee"
    assert r.model.frames[r.ee_frame_id].type == __import__("pinocchio").FrameType.BODY


def test_ee_frame_fallbacks():
    no_ee = GOOD.replace('"ee"', '"tip"')
    assert _load(no_ee).ee_frame == "tip"  # the last link of the arm chain
    assert _load(no_ee, ee_frame="tip").ee_frame == "tip"
    with pytest.raises(ModelError, match="after joint 'elbow' has zero length"):
        _load(no_ee, ee_frame="link2")  # link2's frame sits on the elbow axis


def test_thrust_parameters_from_urdf_or_defaults():
    r = _load(GOOD.replace('max_thrust_per_side="15"', 'max_thrust_per_side="20"'))
    assert r.thrust.max_thrust_per_side == 20.0 and r.thrust.rotor_arm == 0.2
    bare = re.sub(r"<uav [^>]*/>", "", GOOD)
    d = _load(bare).thrust
    assert (d.rotor_arm, d.max_thrust_per_side, d.pitch_limit) == (0.2, 15.0, 0.6)


def test_cli_prints_one_line_and_exits_2(tmp_path, capsys):
    bad = tmp_path / "broken.urdf"
    bad.write_text(CASES["zero mass"][0])
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(bad) in err and "mass" in err


def test_cli_error_has_no_traceback(tmp_path):
    bad = tmp_path / "broken.urdf"
    bad.write_text("<robot")
    res = subprocess.run([sys.executable, "-m", "uavarm.cli", "info", str(bad)],
                         capture_output=True, text=True)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    assert res.stderr.strip().count("\n") == 0 and "not valid XML" in res.stderr


def test_published_idioms_load():
    """Rotor links and a sensor frame fixed to the body fold into it; missing meshes are
    ignored; an all-zero inertial is a massless frame."""
    r = _load(PUBLISHED_STYLE)
    plain = _load(GOOD_BODY_ROOT)
    assert r.ee_frame == "ee" and r.n_arm == 2 and r.axis_projection == 0.0
    assert r.body_mass == pytest.approx(plain.body_mass + 0.2, abs=1e-12)
    assert r.arm_mass == pytest.approx(plain.arm_mass, abs=1e-12)
    np.testing.assert_allclose(r.link_lengths, plain.link_lengths, atol=1e-12)


@pytest.mark.parametrize("tilt, ok", [(5e-4, True), (2e-3, False)])
def test_axis_tolerance_projects_and_reports(tilt, ok):
    """An elbow axis tilted by less than 1e-3 rad off y is taken as y, and the model says by
    how much; more is refused with a line that says how to lock the joint."""
    text = GOOD.replace('<child link="link2"/>\n    <axis xyz="0 1 0"/>',
                        f'<child link="link2"/>\n    <axis xyz="{math.sin(tilt)} '
                        f'{math.cos(tilt)} 0"/>')
    if ok:
        r = _load(text)
        assert r.axis_projection == pytest.approx(tilt, rel=1e-6)
        ref = _load(GOOD)
        q = r.configuration((0.1, 1.0, 0.1), (0.3, -0.4))
        np.testing.assert_allclose(r.ee_position(q), ref.ee_position(q), atol=1e-12)
        np.testing.assert_allclose(r.mass_matrix(q), ref.mass_matrix(q), atol=1e-9)
    else:
        with pytest.raises(ModelError, match=r"arm joint 'elbow' rotates about .*--lock elbow=0"):
            _load(text)


def test_branching_arm_is_refused_unless_the_branch_is_locked():
    finger = ('  <link name="finger">\n    <inertial>\n      <mass value="0.01"/>\n      '
              '<inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/>\n    '
              '</inertial>\n  </link>\n  <joint name="finger_joint" type="revolute">\n    '
              '<origin xyz="0 0 0.2" rpy="0 0 0"/>\n    <parent link="link2"/>\n    '
              '<child link="finger"/>\n    <axis xyz="1 0 0"/>\n    <limit lower="-0.5" '
              'upper="0.5" effort="1" velocity="1"/>\n  </joint>\n</robot>')
    text = GOOD.replace("</robot>", finger)
    with pytest.raises(ModelError, match=r"joint 'finger_joint' .*the arm branches.*"
                                         r"--lock finger_joint=0"):
        _load(text, ee_frame="ee")
    r = _load(text, ee_frame="ee", lock={"finger_joint": 0.0})
    assert r.n_arm == 2 and r.locked == (("finger_joint", 0.0),)


def test_urdf_with_too_many_links_is_refused_quickly():
    links = "".join(f'<link name="l{k}"/><joint name="j{k}" type="fixed"><parent link="'
                    f'{"body" if k == 0 else f"l{k - 1}"}"/><child link="l{k}"/></joint>'
                    for k in range(5000))
    with pytest.raises(ModelError, match=r"at most 1000"):
        _load(GOOD.replace("</robot>", links + "</robot>"))


# --------------------------------------------------------------------------- fuzzing
_ATTR = re.compile(r'(\w+)="([^"]*)"')
_ELEMENT = re.compile(r"<(link|joint|inertial|mass|inertia|origin|axis|limit|parent|child)\b[^>]*"
                      r"(/>|>)")
_VALUES = st.one_of(
    st.sampled_from(["0", "-1", "1e308", "nan", "inf", "", "abc", "0 1", "1 0 0", "0 -1 0",
                     "0 0 1", "world", "body", "link1", "ee", "fixed", "prismatic", "revolute",
                     "continuous", "floating", "planar", "1 2 3 4", "1.5708 1.5708 0",
                     "1.5708 0 0", "0 0.0005 0", "0 0.01 0", "0.0", "package://x/y.dae"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=6))


@st.composite
def mutated_urdf(draw):
    text = draw(st.sampled_from([GOOD, GOOD_BODY_ROOT, PUBLISHED_STYLE]))
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["attr", "attr", "drop", "dup", "cut", "swap"]))
        if len(_ATTR.findall(text)) < 2 or not _ELEMENT.search(text):
            break  # cut too short to mutate further
        if kind == "attr":
            attrs = list(_ATTR.finditer(text))
            m = attrs[draw(st.integers(0, len(attrs) - 1))]
            text = text[:m.start(2)] + draw(_VALUES).replace('"', "") + text[m.end(2):]
        elif kind == "drop":
            els = list(_ELEMENT.finditer(text))
            m = els[draw(st.integers(0, len(els) - 1))]
            if m.group(2) == "/>":
                text = text[:m.start()] + text[m.end():]
            else:
                close = text.find(f"</{m.group(1)}>", m.end())
                if close > 0:
                    text = text[:m.start()] + text[close + len(m.group(1)) + 3:]
        elif kind == "dup":
            els = list(_ELEMENT.finditer(text))
            m = els[draw(st.integers(0, len(els) - 1))]
            if m.group(2) == "/>":
                text = text[:m.end()] + m.group(0) + text[m.end():]
        elif kind == "cut":
            i = draw(st.integers(0, len(text)))
            text = text[:i]
        else:
            attrs = list(_ATTR.finditer(text))
            a, b = sorted(draw(st.lists(st.integers(0, len(attrs) - 1), min_size=2, max_size=2)))
            ma, mb = attrs[a], attrs[b]
            if ma.end() <= mb.start():
                text = (text[:ma.start(2)] + mb.group(2) + text[ma.end(2):mb.start(2)]
                        + ma.group(2) + text[mb.end(2):])
    return text


@settings(max_examples=400, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(mutated_urdf())
def test_fuzzed_urdfs_load_or_raise_model_error(text):
    try:
        r = _load(text)
    except ModelError as exc:
        msg = str(exc)
        assert msg.startswith("bad.urdf: ") and "\n" not in msg
        return
    # what loads is a consistent model
    assert r.nq == r.nv == 3 + r.n_arm
    assert r.total_mass > 0 and r.arm_mass > 0
    assert all(j.lower < j.upper and j.effort > 0 for j in r.arm_joints)
