"""scenario.robot_from_config: the one function that builds a robot from a [robot] table."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.exceptions import ScenarioError
from wholearm.io import run_robot
from wholearm.paper import paper_runs
from wholearm.scenario import build, resolve, robot_from_config


def test_a_raw_table_gets_the_schema_defaults():
    r = robot_from_config({})
    assert r.name == "planar3r" and r.n == 3 and r.task_axes == (0, 1)
    assert np.allclose(r.model.gravity.linear, [0.0, -9.81, 0.0])
    assert np.allclose(r.model.armature, 1e-3)  # planar3r's default armature
    panda = robot_from_config({"model": "erd:panda"})
    assert panda.n == 7 and np.allclose(panda.model.armature, 0.0)  # 0 for other robots


def test_the_table_sets_gravity_armature_frames_and_axes():
    r = robot_from_config({"model": "planar3r", "gravity": [0.0, 0.0, -9.81],
                           "armature": [0.0, 1e-3, 2e-3], "tip_frame": "link2_end",
                           "link_frames": ["link1_end", "link2_end"], "task_axes": [0, 1]})
    assert np.allclose(r.model.gravity.linear, [0.0, 0.0, -9.81])
    assert np.allclose(r.model.armature, [0.0, 1e-3, 2e-3])
    assert r.tip_frame == "link2_end" and r.link_frames == ("link1_end", "link2_end")
    q = np.array([0.3, -0.5, 0.8])
    assert np.allclose(r.tip_position(q), r.link_points(q)[2][:2])  # the tip is link 2's end


def test_the_simulation_builds_the_same_robot():
    s = resolve(paper_runs()["obstacle-no-avoidance"])
    sim_robot, robot = build(s).robot, robot_from_config(s["robot"])
    assert (robot.name, robot.n, robot.task_axes, robot.link_frames) == (
        sim_robot.name, sim_robot.n, sim_robot.task_axes, sim_robot.link_frames)
    assert np.array_equal(robot.model.armature, sim_robot.model.armature)
    q = np.array([0.2, 0.4, -0.6])
    assert np.array_equal(robot.link_points(q), sim_robot.link_points(q))


@pytest.mark.parametrize("table, key, needle", [
    ({"model": 3}, "robot.model", "expected a string"),
    ({"model": "nosuchbot"}, "robot.model", "unknown robot 'nosuchbot'; choices: planar3r"),
    ({"armature": -1.0}, "robot.armature", "non-negative"),
    ({"armature": [0.0, 1e-3]}, "robot.armature", "3 values"),
    ({"gravity": [0.0, -9.81]}, "robot.gravity", "expected 3 numbers"),
    ({"tip_frame": "hand"}, "robot.tip_frame", "unknown frame 'hand'"),
    ({"link_frames": ["link1_end", "hand", "tip"]}, "robot.link_frames[1]",
     "unknown frame 'hand'"),
    ({"model": "/no/such/arm.urdf"}, "robot.model", "URDF file not found"),
    ({"task_axes": [0, 0]}, "robot.task_axes", "distinct"),
    ({"wheels": 4}, "robot.wheels", "unknown key"),
])
def test_bad_tables_name_the_key(table, key, needle):
    with pytest.raises(ScenarioError, match=needle) as info:
        robot_from_config(table)
    assert info.value.key == key


def test_a_table_that_is_not_one_is_refused():
    with pytest.raises(ScenarioError) as info:
        robot_from_config(["planar3r"])  # type: ignore[arg-type]
    assert info.value.key == "robot"


def test_a_run_folder_names_its_file(tmp_path):
    with pytest.raises(ScenarioError, match="scenario.toml: robot: missing") as info:
        run_robot(tmp_path, {"name": "x"})
    assert info.value.key == "robot"
    with pytest.raises(ScenarioError, match=r"scenario.toml: robot.armature: must be") as info:
        run_robot(tmp_path, {"robot": {"armature": -1.0}})
    assert info.value.key == "robot.armature"
    assert run_robot(tmp_path, {"robot": {"model": "planar3r"}}).n == 3
