"""The 3-D workspace map: a board that lies flat or stands vertical, oriented by roll, pitch
and yaw; its scenario keys and their errors."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from wholearm import scenario
from wholearm.exceptions import ParameterError, ScenarioError
from wholearm.mapping import BOARDS, WorkspaceMap, rpy_matrix

SPATIAL = Path(__file__).resolve().parent.parent / "scenarios" / "spatial"


def test_rpy_matrix_is_z_y_x_about_fixed_axes():
    r, p, y = 0.3, -0.7, 1.9
    def rx(a): return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    def ry(a): return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    def rz(a): return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    R = rpy_matrix(r, p, y)
    assert np.allclose(R, rz(y) @ ry(p) @ rx(r), atol=1e-15)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-15) and math.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(BOARDS["vertical"], rx(math.pi / 2), atol=1e-15)


def test_flat_board_is_a_translation_and_scale():
    mp = WorkspaceMap((0, 1, 2), 2.0, 0.0, (0.4, 0.1, 0.3))
    x = np.array([0.01, -0.3, 0.02])
    assert np.allclose(mp(x), [0.42, -0.5, 0.34], atol=1e-15)


def test_vertical_board_stands_the_text_up_and_lifts_the_pen_off_it():
    # yaw -90 deg: the board faces the robot at x = offset[0]; the text runs along -y, its
    # height along +z, and the pen lifts toward the robot (-x).
    mp = WorkspaceMap((0, 1, 2), 1.0, 0.0, (0.45, 0.06, 0.77), "vertical",
                      (0.0, 0.0, -math.pi / 2))
    o = mp(np.zeros(3))
    assert np.allclose(mp(np.array([0.1, 0.0, 0.0])) - o, [0.0, -0.1, 0.0], atol=1e-15)
    assert np.allclose(mp(np.array([0.0, 0.1, 0.0])) - o, [0.0, 0.0, 0.1], atol=1e-15)
    assert np.allclose(mp(np.array([0.0, 0.0, 0.01])) - o, [-0.01, 0.0, 0.0], atol=1e-15)
    # distances on the board are kept (scale 1): a rigid map
    X = np.random.default_rng(1).normal(size=(20, 3))
    Y = mp(X)
    assert np.allclose(np.linalg.norm(np.diff(Y, axis=0), axis=1),
                       np.linalg.norm(np.diff(X, axis=0), axis=1), atol=1e-14)


def test_board_orientation_needs_a_spatial_task():
    with pytest.raises(ParameterError) as err:
        WorkspaceMap((0, 1), board="vertical")
    assert err.value.parameter == "board"
    with pytest.raises(ParameterError) as err:
        WorkspaceMap((0, 1), rpy=(0.0, 0.0, 0.1))
    assert err.value.parameter == "rpy"
    with pytest.raises(ParameterError) as err:
        WorkspaceMap((0, 1, 2), offset=(0.0, 0.0, 0.0), board="tilted")
    assert err.value.parameter == "board"


def test_scenario_keys_reach_the_map():
    raw = tomllib.loads((SPATIAL / "panda-board.toml").read_text())
    sim = scenario.build(scenario.resolve(raw))
    mp = sim.mapping
    assert mp.board == "vertical" and np.allclose(mp.rpy, (0.0, 0.0, -math.pi / 2))
    # the master's start maps onto the tip at q0: no jump at the start
    _, ref = sim.reference()
    tip = sim.robot.tip_position(sim.q0)
    assert np.linalg.norm(ref[0] - tip) < 1e-3
    # the written text lies on the board x = 0.45 m (pen down), the lift toward the robot
    assert np.max(ref[:, 0]) <= 0.45 + 1e-12


@pytest.mark.parametrize("mapping, key", [
    ({"board": "sideways"}, "mapping.board"),
    ({"rotation_rpy_deg": [0.0, 90.0]}, "mapping.rotation_rpy_deg"),
])
def test_bad_board_keys_name_the_key(mapping, key):
    raw = tomllib.loads((SPATIAL / "panda-board.toml").read_text())
    raw["mapping"].update(mapping)
    with pytest.raises(ScenarioError) as err:
        scenario.build(scenario.resolve(raw))
    assert err.value.key == key


def test_a_board_on_the_planar_arm_is_refused_with_its_key():
    with pytest.raises(ScenarioError) as err:
        scenario.build(scenario.resolve({"mapping": {"board": "vertical"}, "duration": 5.0}))
    assert err.value.key == "mapping.board"


def test_board_coordinates_invert_the_map():
    """plots.board_coordinates takes a slave point to the board's frame: the master's own
    x, y (times the scale) in the board's plane, and the pen's lift as the third."""
    from wholearm.plots import board_coordinates

    mp = WorkspaceMap((0, 1, 2), 1.5, 0.0, (0.45, 0.06, 0.77), "vertical",
                      (0.2, -0.1, -math.pi / 2))
    X = np.random.default_rng(2).normal(0.0, 0.05, (30, 3))
    assert np.allclose(board_coordinates(mp(X), mp), 1.5 * X, atol=1e-14)


@pytest.fixture(scope="module")
def board_run(tmp_path_factory):
    """A 1.2 s run folder of the Panda writing on its vertical board."""
    from wholearm.io import write_run

    raw = scenario.load(SPATIAL / "panda-board.toml")
    raw["duration"], raw["settle_s"] = 1.2, 0.6
    s = scenario.resolve(raw)
    return write_run(tmp_path_factory.mktemp("spatial") / "run", s, scenario.build(s).run())


def test_a_spatial_run_is_plotted_in_the_boards_plane_in_3d_and_in_clearance(board_run):
    pytest.importorskip("matplotlib")
    import matplotlib.image as mpimg

    from wholearm.plots import plot_run

    paths = plot_run(board_run)
    assert [p.name for p in paths] == ["fig2_trajectories.png", "fig3_errors.png",
                                       "fig4_configurations.png", "clearance.png"]
    for p in paths:
        img = mpimg.imread(p)
        assert img.shape[0] > 200 and len(np.unique(img[..., :3].reshape(-1, 3), axis=0)) > 20


def test_a_spatial_run_is_replayed_with_its_meshes_and_a_3d_view(board_run):
    """The Panda's visual meshes, the sphere, and a camera off the axes (not the planar
    arm's face-on view)."""
    pytest.importorskip("meshcat")
    from wholearm import viz

    rep = viz.load_replay(board_run)
    cmds = rep.commands(play=False)
    meshes = [c for c in cmds if type(c).__name__.endswith("MeshGeometry")]  # the links
    spheres = [c for c in cmds if type(c).__name__ == "SetObject"
               and type(getattr(c.object, "geometry", None)).__name__ == "Sphere"]
    assert len(meshes) >= 8  # the Panda's links with visuals
    assert any("obstacles/0/true" in c.path.lower() for c in spheres)
    assert not rep.planar
    cam = np.array(rep._camera_position())
    assert np.all(np.abs(cam) > 0.1)  # a view from above and aside, on every axis
