"""Configuration errors name the exact key; library classes name only their parameter.

``build`` used to relabel errors coarsely: any error of the gains as ``controller``, any
``SlaveController`` error as ``controller.joint_damping`` and any ``Simulation`` error as
``master.origin``. One test per such error below. Most of these values are refused by
the schema already, so the tests give ``build`` a resolved scenario changed afterwards
(as a caller of the Python API may), or a robot whose model is changed.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from conftest import one_line_error

import wholearm.scenario as scenario
from wholearm.avoidance.gradient_flow import GradientFlow, GradientFlowOptions
from wholearm.avoidance.potential_field import PotentialField
from wholearm.config import CircleMotion, ConstantMotion, ScenarioConfig, WaypointMotion
from wholearm.exceptions import ParameterError, ScenarioError
from wholearm.scenario import build, resolve

PACKAGE = Path(scenario.__file__).parent


def build_error(s: dict) -> ScenarioError:
    with pytest.raises(ScenarioError) as err:
        build(s)
    return err.value


# -- the gains of (6): was "controller" ------------------------------------------------------
@pytest.mark.parametrize(("gain", "value"), [("kp", -1.0), ("kd", [60.0, float("nan")]),
                                              ("ki", [50.0, -50.0])])
def test_a_bad_gain_is_reported_as_its_own_key(gain, value):
    s = resolve({})
    s["controller"][gain] = value
    e = build_error(s)
    assert e.key == f"controller.{gain}"
    assert str(e) == f"controller.{gain}: must be non-negative, scalar or 2 values"


# -- the slave controller (5): was always "controller.joint_damping" -------------------------
def test_a_bad_joint_damping_is_still_joint_damping():
    s = resolve({})
    s["controller"]["joint_damping"] = -0.5
    e = build_error(s)
    assert e.key == "controller.joint_damping"
    assert str(e) == "controller.joint_damping: must be non-negative, got -0.5"


def test_an_effort_limit_of_the_model_is_not_called_joint_damping(monkeypatch):
    load = scenario.robot_from_config

    def without_effort(table):
        robot = load(table)
        robot.model.effortLimit[1] = 0.0
        return robot

    monkeypatch.setattr(scenario, "robot_from_config", without_effort)
    e = build_error(resolve({}))
    assert e.key == "robot.model"
    assert str(e) == "robot.model: effort limits must be positive and finite"


# -- the simulation: was always "master.origin" ----------------------------------------------
def test_plant_substeps_are_not_called_master_origin():
    s = resolve({})
    s["simulation"]["plant_substeps"] = 0
    e = build_error(s)
    assert e.key == "simulation.plant_substeps"
    assert str(e) == ("simulation.plant_substeps: plant substeps must be an integer in [1, 1000], "
                      "got 0")


def test_a_pen_path_the_master_cannot_follow_names_what_made_it():
    e = build_error(resolve({"master": {"start": [0.6, 0.0]}}))
    assert e.key == "master.origin"
    assert str(e) == ("master.origin: the master cannot follow the pen path: master cannot "
                      "reach [0.6, 0.0, 0.0] (|x| = 0.600 m)")
    e = build_error(resolve({"master": {"waypoints": [[0.0, 0.25, -0.26], [1.0, 0.6, -0.26]]}}))
    assert e.key == "master.waypoints"  # no text: the origin plays no part
    assert "the master cannot follow the pen path: master cannot reach" in str(e)


# -- the pen path, the mapping and the camera: were "master", "mapping" or unlabelled ---------
@pytest.mark.parametrize(("section", "k", "value", "key", "message"), [
    ("master", "height", -1.0, "master.height", "must be positive, got -1.0"),
    ("mapping", "scale", -1.0, "mapping.scale", "must be positive and finite, got -1.0"),
    ("mapping", "rotation_deg", float("nan"), "mapping.rotation_deg",
     "rotation must be finite, and 0 for a spatial task"),
    ("camera", "focal_px", -1.0, "camera.focal_px", "has an impossible value: -1.0"),
])
def test_path_mapping_and_camera_errors_name_their_key(section, k, value, key, message):
    s = resolve({})
    s[section][k] = value
    e = build_error(s)
    assert (e.key, str(e)) == (key, f"{key}: {message}")


def test_a_text_with_nothing_to_draw_is_master_text():
    e = build_error(resolve({"master": {"text": "\u00e9"}}))
    assert (e.key, str(e)) == ("master.text",
                               "master.text: '\u00e9' has no drawable character in font 'scripts'")


# -- the avoidance part's reset: was "controller.gradient_flow" with the path inside ---------
GF = {"avoidance": "gradient-flow"}


@pytest.mark.parametrize(("options", "key", "message"), [
    ({"preset": "gradient", "self_motion": 0.5}, "self_motion",
     "needs flow = 'levenberg-marquardt'"),
    # the sampled scan too: its term is updated in the LM step alone (it was accepted with
    # the first-order flow and never ran)
    ({"preset": "gradient", "self_motion": 0.5, "self_motion_space": "sampled",
      "self_motion_drive": "damping", "null_space_damping": 20.0}, "self_motion",
     "needs flow = 'levenberg-marquardt'"),
    ({"self_motion_drive": "damping", "null_space_damping": 0.0}, "self_motion_drive",
     "'damping' needs null_space_damping > 0"),
    ({"gradient": "paper"}, "gradient",
     "the levenberg-marquardt flow uses the full gradient (11); set gradient = 'full'"),
    ({"lm_step_max": 0.0}, "lm_step_max", "must be positive with the levenberg-marquardt flow"),
])
def test_an_option_refused_at_reset_is_reported_as_that_option(options, key, message):
    e = build_error(resolve({"controller": {**GF, "gradient_flow": options}}))
    assert e.key == f"controller.gradient_flow.{key}"
    assert str(e) == f"controller.gradient_flow.{key}: {message}"


# -- the objective's terms, built at reset: were all "controller.gradient_flow" ---------------
def _with_robot(monkeypatch, change):
    load = scenario.robot_from_config

    def changed(table):
        robot = load(table)
        change(robot)
        return robot

    monkeypatch.setattr(scenario, "robot_from_config", changed)


def test_a_whole_arm_distance_without_collision_geometry_is_the_distance_key(monkeypatch):
    import pinocchio as pin

    def no_geometry(robot):
        robot.collision_model = pin.GeometryModel()

    _with_robot(monkeypatch, no_geometry)
    e = build_error(resolve({"controller": {**GF, "gradient_flow": {"distance": "whole-arm"}}}))
    assert e.key == "controller.gradient_flow.distance"
    assert str(e).startswith("controller.gradient_flow.distance: whole-arm distance: no "
                             "collision geometry on joint")
    assert str(e).endswith("; use distance = 'link-ends'")


def test_model_joint_limits_that_are_not_finite_are_the_joint_limits_key(monkeypatch):
    def unbounded(robot):
        robot.model.upperPositionLimit[1] = float("inf")

    _with_robot(monkeypatch, unbounded)
    e = build_error(resolve({"controller": {**GF, "gradient_flow": {"joint_limits": "model"}}}))
    assert (e.key, str(e)) == ("controller.gradient_flow.joint_limits",
                               "controller.gradient_flow.joint_limits: q_star must be "
                               "non-negative, scalar or 3 values")


def test_model_joint_limits_with_no_range_are_the_joint_limits_key(monkeypatch):
    def locked(robot):
        robot.model.upperPositionLimit[2] = robot.model.lowerPositionLimit[2]

    _with_robot(monkeypatch, locked)
    e = build_error(resolve({"controller": {**GF, "gradient_flow": {"joint_limits": "model"}}}))
    assert (e.key, str(e)) == ("controller.gradient_flow.joint_limits",
                               "controller.gradient_flow.joint_limits: q_star must be positive")


@pytest.mark.parametrize(("option", "unit"), [("alpha", "m"), ("rho", "m")])
def test_an_obstacle_weight_of_the_wrong_size_at_reset_is_its_own_key(planar, option, unit):
    """Through the Python API (the scenario's sizes are checked before build): alpha or rho
    with one value too few, refused by the obstacle term at reset, names the option and
    the unit that the recommended distance gives it."""
    from wholearm.runtime import Controller, ControllerConfig

    cfg = ControllerConfig(avoidance="gradient-flow", options={option: [0.05, 0.05]})
    with pytest.raises(ParameterError) as err:
        Controller(planar, cfg, [0.02])
    assert err.value.parameter == option
    assert str(err.value) == f"{option} must be non-negative, scalar or 3 values [{unit}]"


def test_a_tracking_weight_refused_by_its_term_is_the_tracking_weight(planar):
    from wholearm.objective import TrackingTerm
    from wholearm.runtime import ControllerConfig

    flow = GradientFlow(3)
    slave = ControllerConfig().slave_controller(planar)
    flow.options = {**flow.options, "tracking_weight": -1.0}  # past the schema, as a caller may
    with pytest.raises(ParameterError) as err:
        flow.reset(planar, slave, 0.002)
    assert err.value.parameter == "tracking_weight"
    with pytest.raises(ParameterError) as err:
        TrackingTerm(-1.0)
    assert err.value.parameter == "weight"  # the term names its own parameter only


# -- the unit of alpha and rho follows distance and whole_arm_form -----------------------------
@pytest.mark.parametrize(("options", "unit", "note"), [
    ({}, "m", "distance = 'whole-arm', whole_arm_form = 'linear'"),
    ({"preset": "paper"}, "m^2", "distance = 'link-ends'"),
    ({"distance": "link-ends"}, "m^2", "distance = 'link-ends'"),
    ({"whole_arm_form": "squared"}, "m^2", "distance = 'whole-arm', whole_arm_form = 'squared'"),
])
def test_errors_about_alpha_and_rho_state_their_unit(planar, options, unit, note):
    from wholearm.objective import obstacle_term

    opts = GradientFlowOptions.resolve(options)
    term = obstacle_term(planar, opts["alpha"], opts["rho"], opts["distance"],
                         opts["whole_arm_form"])
    assert term.unit == unit == GradientFlowOptions.obstacle_unit(opts["distance"],
                                                            opts["whole_arm_form"])
    for key, value, message in (("rho", 0.0, "must be positive, got 0.0"),
                                ("alpha", -1.0, "must be non-negative, got -1.0")):
        with pytest.raises(ScenarioError) as err:
            resolve({"controller": {**GF, "gradient_flow": {**options, key: value}}})
        assert str(err.value) == (f"controller.gradient_flow.{key}: {message} (alpha and rho "
                                  f"are in {unit} with {note})")
    with pytest.raises(ScenarioError) as err:  # other options' errors are left as they are
        resolve({"controller": {**GF, "gradient_flow": {**options, "mu": -1.0}}})
    assert str(err.value) == "controller.gradient_flow.mu: must be non-negative, got -1.0"


def test_the_library_raises_parameter_errors_that_name_the_option_only(planar):
    from wholearm.runtime import ControllerConfig

    with pytest.raises(ParameterError) as err:
        GradientFlow(3, gamma=[1.0, 2.0, -3.0])
    assert err.value.parameter == "gamma[2]"
    assert str(err.value) == "gamma[2]: must be non-negative, got -3.0"
    with pytest.raises(ParameterError) as err:
        PotentialField(3, influence=0.0)
    assert (err.value.parameter, str(err.value)) == ("influence",
                                                     "influence: must be positive, got 0.0")
    flow = GradientFlow(3, preset="gradient", self_motion=0.5)
    slave = ControllerConfig().slave_controller(planar)
    with pytest.raises(ParameterError) as err:
        flow.reset(planar, slave, 0.002)
    assert err.value.parameter == "self_motion" and "controller" not in str(err.value)


LIBRARY = ["avoidance/base.py", "avoidance/gradient_flow.py", "avoidance/potential_field.py",
           "controller.py", "runtime.py", "master.py", "sim.py", "plant.py", "camera.py",
           "mapping.py", "obstacle.py", "task.py", "closed_loop.py", "objective.py",
           "self_motion.py"]


SECTIONS = ("robot", "master", "mapping", "obstacle", "camera", "controller", "simulation")


@pytest.mark.parametrize("module", LIBRARY)
def test_library_classes_raise_no_scenario_error_and_no_toml_path(module):
    tree = ast.parse((PACKAGE / module).read_text(encoding="utf-8"))
    raises = [n for n in ast.walk(tree) if isinstance(n, ast.Raise) and n.exc is not None]
    scenario_errors = [n.lineno for n in raises if "ScenarioError" in ast.unparse(n.exc)]
    assert not scenario_errors, f"{module} raises ScenarioError at lines {scenario_errors}"
    paths = [n.lineno for n in raises for c in ast.walk(n.exc)
             if isinstance(c, ast.Constant) and isinstance(c.value, str)
             and c.value.startswith(tuple(f"{s}." for s in SECTIONS))]
    assert not paths, f"{module} puts a scenario key in an error message at lines {paths}"


# -- the exact key, from the schema ----------------------------------------------------------
@pytest.mark.parametrize(("raw", "key", "message"), [
    ({"obstacle": [{"radius": 0.02, "waypoints": [[0.0, 0.0, 0.0]]},
                   {"radius": -0.02, "waypoints": [[0.0, 0.0, 0.0]]}]},
     "obstacle[1].radius", "must be positive, got -0.02"),
    ({"controller": {**GF, "gradient_flow": {"gamma": [1.0, 2.0, -3.0]}}},
     "controller.gradient_flow.gamma[2]", "must be non-negative, got -3.0"),
    ({"controller": {**GF, "gradient_flow": {"tau_o_max": 2.0}}},
     "controller.gradient_flow.tau_o_max", "must be at most 1.0, got 2.0"),
    ({"controller": {**GF, "gradient_flow": {"gamma": []}}},
     "controller.gradient_flow.gamma", "expected a number or a non-empty list of numbers, got []"),
    ({"obstacle": [{"radius": 0.02, "velocity": [0.1, 0.0]}]},
     "obstacle[0].start", "missing for a constant-velocity obstacle"),
    ({"obstacle": [{"radius": 0.02, "center": [0.0, 0.0], "omega": 1.0}]},
     "obstacle[0].circle_radius", "missing for a circular obstacle"),
    ({"obstacle": [{"radius": 0.02, "waypoints": [[0.0, 0.0, 0.0]], "motion": "circle"}]},
     "obstacle[0].motion", "is 'circle' but the keys given describe 'waypoints'; choices: "
                           "waypoints, constant, circle"),
    ({"camera": {"width_px": 4}}, "camera.width_px", "must lie in [8, 8192], got 4"),
    ({"controller": {"potential_field": {}}}, "controller.potential_field",
     "given but controller.avoidance is 'none'"),
])
def test_schema_errors_name_the_exact_key(raw, key, message):
    with pytest.raises(ScenarioError) as err:
        resolve(raw)
    assert err.value.key == key
    assert str(err.value) == f"{key}: {message}"


def test_the_cli_reports_an_option_refused_at_reset_on_one_line(cli, tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('duration = 0.5\nsettle_s = 0.1\n[controller]\navoidance = "gradient-flow"\n'
                 '[controller.gradient_flow]\npreset = "gradient"\nself_motion = 0.5\n')
    r = cli("simulate", str(p), "--out", str(tmp_path / "o"))
    line = one_line_error(r, "controller.gradient_flow.self_motion: needs flow")
    assert line == ("wholearm: error: controller.gradient_flow.self_motion: needs flow = "
                    "'levenberg-marquardt'")
    assert not (tmp_path / "o").exists()


# -- the typed objects --------------------------------------------------------------------------
def test_the_configuration_is_typed_and_frozen():
    import dataclasses

    c = ScenarioConfig.from_table({
        "obstacle": [{"radius": 0.02, "waypoints": [[0.0, -0.2, -0.2]]},
                     {"radius": 0.03, "start": [0.0, 0.0], "velocity": [0.1, 0.0]},
                     {"radius": 0.04, "center": [0.0, -0.3], "circle_radius": 0.05,
                      "omega": 0.3}],
        "controller": {**GF, "gradient_flow": {"preset": "paper", "gamma": [0.1, 0.2, 0.3]}},
    }, "")
    assert [type(o.motion) for o in c.obstacle] == [WaypointMotion, ConstantMotion, CircleMotion]
    assert c.obstacle[1].motion.t0 == 0.0 and c.obstacle[1].motion.t1 is None
    opts = c.controller.options
    assert opts is not None and opts.preset == "paper" and opts.gamma == (0.1, 0.2, 0.3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.controller.kp = 1.0  # type: ignore[misc]
    assert c.to_dict()["obstacle"][1] == {"radius": 0.03, "motion": "constant",
                                          "start": [0.0, 0.0], "velocity": [0.1, 0.0],
                                          "t0": 0.0}
    assert ScenarioConfig.from_table(c.to_dict(), "") == c  # resolved: read back the same


def test_self_motion_chunks_refused_at_reset_is_its_own_key(planar):
    """Past the schema (which refuses it as controller.gradient_flow.self_motion_chunks),
    the term's own refusal names the option, not self_motion."""
    from wholearm.runtime import ControllerConfig

    flow = GradientFlow(3)
    flow.options = {**flow.options, "self_motion_chunks": 361}
    with pytest.raises(ParameterError) as err:
        flow.reset(planar, ControllerConfig().slave_controller(planar), 0.002)
    assert err.value.parameter == "self_motion_chunks"
    assert str(err.value) == "self-motion chunks must be an integer in [0, 360], got 361"
    with pytest.raises(ScenarioError) as e:
        resolve({"controller": {**GF, "gradient_flow": {"self_motion_chunks": 2.5}}})
    assert str(e.value) == ("controller.gradient_flow.self_motion_chunks: expected an "
                            "integer, got 2.5")



# -- values the schema let through, or named by another key (a fuzzing review) --------------
@pytest.mark.parametrize(("table", "key", "needle"), [
    # the run's arrays grow with duration x rate: 1e9 Hz took the machine's memory
    ({"controller": {"rate_hz": 1e9}}, "controller.rate_hz", "[1.0, 100000.0]"),
    # a control period longer than any run: one step, no tracking, "completed"
    ({"controller": {"rate_hz": 1e-3}}, "controller.rate_hz", "[1.0, 100000.0]"),
    # sigma_m ** 2 underflowed to 0: a NaN estimate for the whole run, exit 0
    ({"controller": {"estimation": "kalman", "estimation_sigma_m": 1e-170}},
     "controller.estimation_sigma_m", "[1e-06, 10.0]"),
    # the text's resampling overflowed (height 1e200) or filled the memory (1e8)
    ({"master": {"height": 20.0}}, "master.height", "at most 10.0"),
    ({"obstacle": [{"radius": 0.02, "start": [0.0, -0.3], "velocity": [0.01, 0.0],
                    "t0": 5.0, "t1": 1.0}]}, "obstacle[0].t1", "before t0 (5 s)"),
    ({"controller": {"avoidance": "gradient-flow",
                     "gradient_flow": {"drive_lead_s": 0.0}}},
     "controller.gradient_flow.drive_lead_s", "positive"),  # was ...self_motion: "spatial"
    ({"controller": {"avoidance": "gradient-flow",
                     "gradient_flow": {"self_motion_period": 0.0}}},
     "controller.gradient_flow.self_motion_period", "positive"),
])
def test_values_refused_at_their_own_key(table, key, needle):
    with pytest.raises(ScenarioError) as err:
        build(resolve(table))
    assert err.value.key == key
    assert needle in str(err.value), str(err.value)


@pytest.mark.parametrize(("obstacle", "key"), [
    ({"radius": 1e300, "waypoints": [[0.0, 0.0, -0.3]]}, "obstacle[0].radius"),
    ({"radius": 0.02, "shape": "capsule", "length": 1e300, "waypoints": [[0.0, 0.0, -0.3]]},
     "obstacle[0].length"),
])
def test_an_obstacle_larger_than_any_workspace_is_refused_at_its_key(obstacle, key):
    """A radius of 1e300 was refused only by the camera's check, with no key."""
    with pytest.raises(ScenarioError) as err:
        resolve({"obstacle": [obstacle]})
    assert err.value.key == key and "at most 10" in str(err.value)


def test_a_huge_capsule_axis_is_normalized_not_overflowed():
    """sqrt(sum(a ** 2)) overflowed (OverflowError) on an axis of 1e200; hypot does not."""
    s = resolve({"obstacle": [{"radius": 0.02, "shape": "capsule", "length": 0.1,
                               "axis": [1e200, 0.0, 0.0],
                               "waypoints": [[0.0, 0.0, -0.3], [1.0, 0.0, -0.3]]}]})
    assert tuple(s["obstacle"][0]["axis"]) == (1.0, 0.0, 0.0)


@pytest.mark.parametrize(("table", "key", "needle"), [
    ({"mapping": {"axes": []}}, "mapping.axes", "must have 2 entries"),  # was mapping.offset
    ({"mapping": {"axes": [0, 1, 2]}}, "mapping.axes", "must have 2 entries"),
    ({"mapping": {"axes": [0, 0]}}, "mapping.axes", "distinct"),  # was accepted: x drove x, y
    ({"robot": {"link_frames": ["link1_end", "link1_end", "link1_end"]}},
     "robot.link_frames", "distinct"),  # was master.origin: the reach of one link
    ({"robot": {"q0": [1e10, 0.0, 0.0]}}, "robot.q0", "joint 1 at 1e+10 rad lies outside"),
])
def test_build_names_the_key_at_fault(table, key, needle):
    e = build_error(resolve(table))
    assert e.key == key
    assert needle in str(e), str(e)


def test_the_planar_geometry_says_what_it_needs():
    """A task on one axis: the scan's error named the suite's oracle."""
    e = build_error(resolve({"robot": {"task_axes": [0]}, "mapping": {"axes": [0]},
                             "controller": {"avoidance": "gradient-flow"}}))
    assert e.key == "controller.gradient_flow.self_motion"
    assert "task axes (0,)" in str(e) and "self-motion scan" in str(e)


def test_numpy_numbers_and_arrays_count_as_the_values_they_hold():
    """resolve({"seed": np.int64(3)}) said 'expected a number' (np.float64 passed, being a
    float); an array for a list was refused."""
    import numpy as np

    s = resolve({"seed": np.int64(3), "robot": {"q0": np.array([0.1, 0.2, 0.3])},
                 "controller": {"kp": np.array([900.0, 1000.0]), "rate_hz": np.float32(500)}})
    assert s["seed"] == 3 and isinstance(s["seed"], int)
    assert list(s["robot"]["q0"]) == [0.1, 0.2, 0.3]
    assert list(s["controller"]["kp"]) == [900.0, 1000.0] and s["controller"]["rate_hz"] == 500
    with pytest.raises(ScenarioError, match="duration: expected a number, got True"):
        resolve({"duration": np.bool_(True)})
    with pytest.raises(ScenarioError, match="seed: expected an integer"):
        resolve({"seed": np.float64(3.5)})
