"""The slave model: Table I, DK (23), the loader and its errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from wholearm.exceptions import InvalidFrame, ModelError, ParameterError
from wholearm.robot import load_robot, urdf_dir

L = (0.175, 0.130, 0.147)


def dk23(q):
    """The paper's slave direct kinematics (23)."""
    q1, q2, q3 = q
    x = L[0] * math.sin(q1) + L[1] * math.sin(q1 + q2) + L[2] * math.sin(q1 + q2 + q3)
    y = -L[0] * math.cos(q1) - L[1] * math.cos(q1 + q2) - L[2] * math.cos(q1 + q2 + q3)
    return np.array([x, y])


def test_dk_equals_23_on_random_configurations(planar, rng):
    for _ in range(200):
        q = rng.uniform(-2.618, 2.618, 3)
        assert np.max(np.abs(planar.tip_position(q) - dk23(q))) < 1e-12


def test_initial_position_and_link_ends(planar):
    assert np.allclose(planar.tip_position(np.zeros(3)), [0.0, -0.452], atol=1e-15)
    pts = planar.link_points(np.zeros(3))
    assert np.allclose(pts[:, 1], [0.0, -0.175, -0.305, -0.452])
    assert planar.link_frames == ("link1_end", "link2_end", "link3_end")
    assert abs(planar.reach - 0.452) < 1e-12


def test_table_one(planar):
    m = planar.model
    masses = [m.inertias[j].mass for j in (1, 2, 3)]
    assert np.allclose(masses, [0.7, 0.6, 0.12])
    izz = [m.inertias[j].inertia[2, 2] for j in (1, 2, 3)]
    assert np.allclose(izz, [16.84e-3, 8.4e-3, 0.25e-3])
    lc = [-m.inertias[j].lever[1] for j in (1, 2, 3)]
    assert np.allclose(lc, [0.144, 0.108, 0.060])
    assert np.allclose(planar.damping, [0.1, 0.1, 0.1])
    assert np.allclose(planar.effort_limit, [4.0, 3.5, 3.0])
    assert np.allclose(planar.upper, 2.618) and np.allclose(planar.lower, -2.618)
    assert np.allclose(m.armature, 1e-3)
    assert np.allclose(m.gravity.linear, [0, -9.81, 0])


def test_collision_geometry_is_the_aluminium_bars(planar):
    for g, length in zip(planar.collision_model.geometryObjects, L, strict=True):
        half = g.geometry.halfSide * 2
        assert np.allclose(sorted(half), sorted([0.025, length, 0.009525]))


def test_jacobian_matches_finite_differences(planar, rng):
    q = rng.uniform(-2, 2, 3)
    J = planar.kinematics(q, np.zeros(3)).J
    h = 1e-7
    fd = np.column_stack([(dk23(q + h * e) - dk23(q - h * e)) / (2 * h) for e in np.eye(3)])
    assert np.max(np.abs(J - fd)) < 1e-8


def test_parameters_gravity_and_armature():
    r = load_robot("planar3r", gravity=(0, 0, -9.81), armature=[0.0, 1e-3, 2e-3])
    assert np.allclose(r.model.armature, [0.0, 1e-3, 2e-3])
    # Gravity normal to the plane: no gravity torque in the plane.
    assert np.allclose(pin.computeGeneralizedGravity(r.model, r.data, np.ones(3)), 0.0)
    with pytest.raises(ParameterError):
        load_robot("planar3r", armature=-1.0)
    with pytest.raises(ParameterError):
        load_robot("planar3r", gravity=(0, float("nan"), 0))


def test_erd_panda_is_a_spatial_arm(panda):
    assert panda.n == 7 and panda.m == 3
    assert panda.tip_frame == "panda_hand_tcp"
    assert len(panda.link_frames) == 7


def test_urdf_path_and_packaged_dir():
    assert (urdf_dir() / "planar3r.urdf").is_file()
    r = load_robot(str(urdf_dir() / "planar3r.urdf"))
    assert r.n == 3


def test_unknown_robot_lists_choices():
    with pytest.raises(ModelError, match="planar3r"):
        load_robot("nosuchrobot")
    with pytest.raises(ModelError, match="example-robot-data"):
        load_robot("erd:nosuchrobot")


def test_malformed_urdf(tmp_path: Path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot>")
    with pytest.raises(ModelError, match="cannot load URDF"):
        load_robot(str(bad))
    with pytest.raises(ModelError, match="not found"):
        load_robot(str(tmp_path / "missing.urdf"))


def test_unknown_frame_names_valid_frames():
    with pytest.raises(InvalidFrame) as err:
        load_robot("planar3r", tip_frame="hand")
    assert "link3_end" in str(err.value) and "hand" in str(err.value)


@pytest.mark.parametrize("kwargs, parameter, text", [
    ({"task_axes": ("a",)}, "task_axes", "task_axes must be distinct values among 0, 1, 2"),
    ({"task_axes": (0.5,)}, "task_axes", "task_axes must be distinct values among 0, 1, 2"),
    ({"task_axes": 5}, "task_axes", "task_axes must be distinct values among 0, 1, 2"),
    ({"armature": "x"}, "armature", "armature must be a finite scalar or 3 values, got 'x'"),
    ({"gravity": "x"}, "gravity", "gravity must be 3 finite values, got 'x'"),
    ({"tip_frame": 5}, "tip_frame", "tip_frame must be a frame name (a string), got 5"),
    ({"link_frames": [1]}, "link_frames", "link_frames must be frame names (strings), got [1]"),
])
def test_parameters_of_the_wrong_type_raise_parameter_error(kwargs, parameter, text):
    with pytest.raises(ParameterError) as err:
        load_robot("planar3r", **kwargs)
    assert text in str(err.value)
    assert err.value.parameter == parameter


def test_a_single_link_frame_name_is_one_frame():
    assert load_robot("planar3r", link_frames="link2_end").link_frames == ("link2_end",)
    with pytest.raises(InvalidFrame, match="unknown frame 'hand'"):
        load_robot("planar3r", link_frames="hand")  # the name, not its letters


LINK2_MASS = '<mass value="0.6"/>'
LINK2_INERTIA = '<inertia ixx="8.4e-3" ixy="0" ixz="0" iyy="0.084e-3" iyz="0" izz="8.4e-3"/>'
LINK3_MASS = '<mass value="0.12"/>'
LINK3_INERTIA = '<inertia ixx="0.25e-3" ixy="0" ixz="0" iyy="0.0025e-3" iyz="0" izz="0.25e-3"/>'
JOINT2_LIMIT = 'lower="-2.618" upper="2.618" effort="3.5"'
NO_INERTIA = '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>'


def planar_urdf(tmp_path: Path, *edits: tuple[str, str]) -> str:
    """The packaged planar arm's URDF with each ``(old, new)`` replaced once."""
    text = (urdf_dir() / "planar3r.urdf").read_text()
    for old, new in edits:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("edits, needles", [
    ([(LINK2_MASS, '<mass value="-0.6"/>')],
     ["the link 'link2' (joint 'joint2') has mass -0.6 kg", "must be finite and >= 0"]),
    ([(LINK2_INERTIA, LINK2_INERTIA.replace('ixx="8.4e-3"', 'ixx="-8.4e-3"'))],
     ["the link 'link2' (joint 'joint2') has a rotational inertia that is not positive "
      "semi-definite", "-0.0084"]),
    ([(JOINT2_LIMIT, 'lower="2.618" upper="-2.618" effort="3.5"')],
     ["joint 'joint2' has its lower limit 2.618 above its upper limit -2.618"]),
    ([(LINK3_MASS, '<mass value="0"/>'), (LINK3_INERTIA, NO_INERTIA)],
     ["mass matrix (armature included) is singular", "joint 'joint3' moves no mass",
      "or the joint an armature"]),
])
def test_impossible_physical_values_are_refused_naming_the_link_or_joint(tmp_path, edits,
                                                                        needles):
    with pytest.raises(ModelError) as err:
        load_robot(planar_urdf(tmp_path, *edits))
    for n in needles:
        assert n in str(err.value), (n, str(err.value))
    assert str(err.value).startswith("robot 'arm': ")


@pytest.mark.parametrize("inertial, needle", [
    ('<mass value="-0.3"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/>',
     "the link 'link1_end' has mass -0.3 kg; a mass must be finite and >= 0"),
    ('<mass value="0.05"/><inertia ixx="-1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/>',
     "the link 'link1_end' has a rotational inertia that is not positive semi-definite"),
])
def test_a_bad_link_on_a_fixed_joint_is_refused(tmp_path, inertial, needle):
    """Pinocchio merges a link on a fixed joint into its parent's body: link 1 (0.7 kg)
    with a -0.3 kg end link would load as one 0.4 kg body. The file's own links are read."""
    path = planar_urdf(tmp_path, ('<link name="link1_end"/>',
                                  f'<link name="link1_end"><inertial><origin xyz="0 0 0"/>'
                                  f'{inertial}</inertial></link>'))
    import pinocchio as pin

    merged = pin.buildModelFromUrdf(path)
    assert float(merged.inertias[1].mass) >= 0  # the sum alone would pass
    with pytest.raises(ModelError) as err:
        load_robot(path)
    assert str(err.value) == f"robot 'arm': {needle}" or str(err.value).startswith(
        f"robot 'arm': {needle}")


def test_a_massless_link_is_refused_only_where_the_dynamics_would_be_singular(tmp_path):
    # An intermediate massless link: joint 2 still moves link 3's mass.
    r = load_robot(planar_urdf(tmp_path, (LINK2_MASS, '<mass value="0"/>'),
                               (LINK2_INERTIA, NO_INERTIA)))
    assert r.model.inertias[2].mass == 0.0
    # A massless last link: joint 3 moves nothing, unless it has an armature.
    last = planar_urdf(tmp_path, (LINK3_MASS, '<mass value="0"/>'), (LINK3_INERTIA, NO_INERTIA))
    with pytest.raises(ModelError, match="joint 'joint3' moves no mass"):
        load_robot(last)
    assert np.allclose(load_robot(last, armature=1e-3).model.armature, 1e-3)


def test_the_packaged_and_example_robots_pass_the_physical_checks():
    for spec in ("planar3r", "erd:panda", "erd:ur5",
                 *(str(p) for p in sorted(urdf_dir().glob("*.urdf")))):
        assert load_robot(spec).n >= 3, spec


def broken_urdf(tmp_path: Path) -> Path:
    """The planar arm's URDF cut inside an attribute of joint 3's origin, on line 82."""
    lines = (urdf_dir() / "planar3r.urdf").read_text().splitlines()
    assert lines[81].strip() == '<origin xyz="0 -0.130 0" rpy="0 0 0"/>'
    path = tmp_path / "broken.urdf"
    path.write_text("\n".join([*lines[:81], '    <origin xyz="0 -0.130 0" rpy="0 0']))
    return path


@pytest.mark.parametrize("text, reason", [
    (None, "XML_ERROR_PARSING_ATTRIBUTE at line 82, element origin"),
    ("", "XML_ERROR_EMPTY_DOCUMENT"),
    ("<notrobot/>", "Could not find the 'robot' element in the xml file"),
])
def test_the_urdf_parsers_reason_is_in_the_error_and_nothing_else_is_printed(
        tmp_path, capfd, text, reason):
    path = broken_urdf(tmp_path)
    if text is not None:
        path.write_text(text)
    with pytest.raises(ModelError) as err:
        load_robot(str(path))
    assert str(err.value) == f"cannot load URDF '{path}': {reason}"
    assert capfd.readouterr().err == ""  # urdfdom's lines (fd 2) were taken, fd 2 restored
    import os

    os.write(2, b"fd 2 is back\n")
    assert capfd.readouterr().err == "fd 2 is back\n"


@pytest.mark.parametrize("kwargs, parameter", [
    ({"armature": -1.0}, "armature"),
    ({"armature": [0.0, 1e-3]}, "armature"),
    ({"armature": "x"}, "armature"),
    ({"gravity": [0.0, float("nan"), 0.0]}, "gravity"),
    ({"task_axes": (0, 0)}, "task_axes"),
])
def test_load_robot_errors_name_their_parameter(kwargs, parameter):
    """The scenario layer maps ParameterError.parameter to the key (robot.armature, ...):
    every parameter error of load_robot names its parameter, not only its message."""
    with pytest.raises(ParameterError) as info:
        load_robot("planar3r", **kwargs)
    assert info.value.parameter == parameter


def _first_joint(tmp_path: Path, old: str, new: str) -> str:
    """The planar arm's URDF with ``old`` replaced by ``new`` in joint1 only."""
    text = (urdf_dir() / "planar3r.urdf").read_text()
    i = text.index('<joint name="joint1"')
    j = text.index("</joint>", i)
    assert text[i:j].count(old) == 1
    path = tmp_path / "arm.urdf"
    path.write_text(text[:i] + text[i:j].replace(old, new) + text[j:])
    return str(path)


@pytest.mark.parametrize("old, new, needle", [
    ('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>',
     "the joint 'joint1' has a zero axis"),
    ('damping="0.1"', 'damping="-50"', "the joint 'joint1' has a negative damping (-50)"),
])
def test_a_joint_that_moves_nothing_or_feeds_energy_is_refused(tmp_path, old, new, needle):
    """Pinocchio loads a zero axis as a joint about no axis (the armature keeps the mass
    matrix regular, so the physics check passes) and a negative damping as it is."""
    path = _first_joint(tmp_path, old, new)
    pin.buildModelFromUrdf(path)  # Pinocchio alone accepts it
    with pytest.raises(ModelError) as err:
        load_robot(path)
    assert str(err.value).startswith(f"robot 'arm': {needle}"), str(err.value)


@pytest.mark.parametrize("mangle", [
    lambda t: t + "\n<junk/>\n",  # after </robot>
    lambda t: t.replace("<robot", "<!-- caf\xe9 -->\n<robot", 1),  # Latin-1, undeclared
])
def test_a_urdf_that_only_a_lenient_parser_reads_is_refused(tmp_path, mangle):
    path = tmp_path / "arm.urdf"
    path.write_bytes(mangle((urdf_dir() / "planar3r.urdf").read_text()).encode("latin-1"))
    pin.buildModelFromUrdf(str(path))  # Pinocchio's parser takes it
    with pytest.raises(ModelError, match=r"^robot 'arm': .*arm.urdf is not well-formed XML"):
        load_robot(str(path))


@pytest.mark.parametrize("call", [
    lambda r: r.kinematics(np.zeros(2), np.zeros(2)),
    lambda r: r.tip_position(np.zeros(5)),
    lambda r: r.link_points(np.zeros(1)),
    lambda r: r.tip_position([0.0, float("nan"), 0.0]),
    lambda r: r.kinematics(np.zeros(3), np.array(["a", "b", "c"])),
])
def test_the_kinematics_refuse_a_wrong_posture_with_a_parameter_error(planar, call):
    """These raised Pinocchio's multi-line C++ ValueError (or returned NaN positions)."""
    with pytest.raises(ParameterError) as err:
        call(planar)
    assert err.value.parameter in ("q", "v")


def test_the_kinematics_take_a_list_and_keep_the_loops_array(planar):
    assert np.array_equal(planar.tip_position([0.1, 0.2, 0.3]),
                          planar.tip_position(np.array([0.1, 0.2, 0.3])))
    q = np.array([0.1, 0.2, 0.3])
    assert planar.kinematics(q, np.zeros(3)).q is q  # no copy in the control loop


def test_a_mass_the_parser_cannot_read_is_one_error_with_its_words(tmp_path, capfd):
    """urdfdom drops link 3's inertial for ``<mass value="abc"/>`` and prints six lines on
    fd 2; the model is refused (link 3 then carries no mass), and the parser's words are in
    the error instead of above it."""
    path = planar_urdf(tmp_path, (LINK3_MASS, '<mass value="abc"/>'))
    capfd.readouterr()
    with pytest.raises(ModelError) as err:
        load_robot(path)
    msg = str(err.value)
    assert msg.startswith("robot 'arm': ") and "joint3" in msg, msg
    assert "(the URDF parser: Inertial: mass [abc] is not a float" in msg, msg
    assert capfd.readouterr().err == ""
