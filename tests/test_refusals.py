"""Inputs that once ran with a wrong result or ended in a traceback, each refused now with
one line naming its key (exit 2), or read right: a URDF loaded by path checks its first
link, integers beyond a float's range, absurd sizes, a suite index naming files outside
its suite, and a default start outside the joint limits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tomli_w
from conftest import one_line_error

from wholearm.exceptions import ModelError, ScenarioError, SuiteError
from wholearm.robot import load_robot, urdf_dir
from wholearm.scenario import build, resolve

BIG = 10 ** 400  # an integer TOML reads, beyond a float's range
SCENE = {"duration": 0.3, "settle_s": 0.1, "master": {"text": "meca"},
         "controller": {"avoidance": "none"}}


def _toml(path: Path, raw: dict) -> Path:
    text = tomli_w.dumps(raw)
    path.write_text(text)
    return path


# -- the model -----------------------------------------------------------------------------
def test_a_urdf_loaded_by_path_checks_its_first_link_as_the_packaged_arm_does():
    """Its default link ends are the joints' own frames (joint2, joint3, tip); each ends the
    link before it. Read as their own joints they skipped link 1 and counted link 3 twice:
    an obstacle on link 1 went unseen (no collision, where the packaged arm has -24.8 mm)."""
    raw = {**SCENE, "duration": 0.3, "obstacle": [{"radius": 0.02,
                                                    "waypoints": [[0.0, 0.0, -0.06]]}]}
    per_link = {}
    for model in ("planar3r", str(urdf_dir() / "planar3r.urdf")):
        r = load_robot(model, tip_frame="tip", task_axes=[0, 1])
        assert r.link_joint == [1, 2, 3]
        m = build(resolve({**raw, "robot": {"model": model, "tip_frame": "tip",  # the
                                            "task_axes": [0, 1], "armature": 1e-3}})  # same
                  ).run().metrics  # dynamics: the packaged arm's armature
        assert m["collided"]
        per_link[model] = m["min_clearance_per_link_m"]
    a, b = per_link.values()
    np.testing.assert_allclose(a, b, atol=1e-12)
    assert a[0] < -0.02 < 0.05 < a[1] < a[2]


@pytest.mark.parametrize("model", ["erd:panda", "erd:ur5"])
def test_the_spatial_arms_check_every_moving_link_once(model):
    r = load_robot(model)
    assert r.link_joint == list(range(1, r.n + 1))
    geoms = r.link_geometry_ids()
    assert all(geoms) and len({g for ids in geoms for g in ids}) == sum(map(len, geoms))


def test_the_first_joints_own_frame_is_no_link_end():
    with pytest.raises(ModelError, match="'joint1' is on the fixed base"):
        load_robot(str(urdf_dir() / "planar3r.urdf"), tip_frame="tip", task_axes=[0, 1],
                   link_frames=["joint1", "joint2", "joint3"])


@pytest.mark.parametrize(("size", "why"), [("nan 0.175 0.009525", "box size of \"nan"),
                                           ("-0.025 0.175 0.009525", "box size of \"-0.025"),
                                           ("0.025 0.175", "box size of \"0.025 0.175\"")])
def test_a_collision_box_of_impossible_size_is_refused(tmp_path, cli, size, why):
    text = (urdf_dir() / "planar3r.urdf").read_text()
    assert text.count('<box size="0.025 0.175 0.009525"/>') == 2  # link 1's visual, collision
    i = text.index("<collision>")
    box = '<box size="0.025 0.175 0.009525"/>'
    j = text.index(box, i)
    urdf = tmp_path / "bad.urdf"
    urdf.write_text(text[:j] + f'<box size="{size}"/>' + text[j + len(box):])
    sc = _toml(tmp_path / "s.toml", {**SCENE, "robot": {
        "model": str(urdf), "tip_frame": "tip", "task_axes": [0, 1]}})
    one_line_error(cli("simulate", sc, "--out", tmp_path / "out"), "robot.model",
                   "the link 'link1'", why)
    assert not (tmp_path / "out").exists()


def test_a_default_start_outside_the_joint_limits_is_refused():
    with pytest.raises(ScenarioError, match=r"robot.q0: the default start .* joint 4 "
                                            r"outside its limits"):
        build(resolve({**SCENE, "robot": {"model": "erd:panda"}}))


# -- numbers -------------------------------------------------------------------------------
def test_an_integer_beyond_a_floats_range_is_not_finite(tmp_path, cli):
    sc = tmp_path / "big.toml"
    sc.write_text(f"duration = {BIG}\n")
    one_line_error(cli("simulate", sc, "--out", tmp_path / "o"), "duration: must be finite",
                   "401 digits")
    spec = tmp_path / "sweep.toml"
    _toml(tmp_path / "base.toml", SCENE)
    spec.write_text('scenario = "base.toml"\nsample = "random"\ncount = 2\n'
                    f'[parameters]\n"controller.kp" = [0, {BIG}]\n')
    one_line_error(cli("sweep", spec, "--out", tmp_path / "w", "--no-progress"),
                   "parameters.controller.kp", "an integer of 401 digits")


@pytest.mark.parametrize(("table", "key", "value", "message"), [
    ("camera", "rate_hz", 1e300, "camera.rate_hz: must be at most"),
    ("camera", "reflections", [[0.0, -0.25, 1e300]], "camera.reflections[0]: the radius"),
    ("camera", "reflections", [[0.0, -0.25, BIG]], "camera.reflections[0]: expected"),
    ("gradient_flow", "plan_horizon_s", 1e300, "gradient_flow.plan_horizon_s: must be at most"),
    ("gradient_flow", "plan_horizon_s", 0.0, "gradient_flow.plan_horizon_s: must be positive"),
    ("gradient_flow", "scan_foresight_s", 1e300, "gradient_flow.scan_foresight_s: must be at"),
    ("gradient_flow", "estimate_sigma_a", 1e-300, "gradient_flow.estimate_sigma_a: must lie"),
    ("gradient_flow", "sampled_steps", 0.0, "gradient_flow.sampled_steps: must be positive"),
])
def test_an_absurd_size_is_refused_at_its_own_key(table, key, value, message):
    raw = {**SCENE, "controller": {"avoidance": "gradient-flow", "gradient_flow": {}}}
    if table == "camera":
        raw["camera"] = {key: value}
    else:
        raw["controller"]["gradient_flow"] = {key: value, "self_motion_mode": "plan"} \
            if key == "plan_horizon_s" else {key: value, "self_motion_space": "sampled"} \
            if key == "sampled_steps" else {key: value}
    with pytest.raises(ScenarioError) as err:
        build(resolve(raw))
    assert message in str(err.value)


# -- suites and sweeps ---------------------------------------------------------------------
def _suite(d: Path, rows: list[str], header: str = "scenario,feasible,trivial,counted") -> Path:
    d.mkdir()
    (d / "index.csv").write_text(header + "\n" + "".join(r + "\n" for r in rows))
    _toml(d / "s1.toml", SCENE)
    return d


@pytest.mark.parametrize(("rows", "header", "message"), [
    (["../../escape,true,false,true"], None, "scenario '../../escape' is not a plain name"),
    (["/tmp/elsewhere,true,false,true"], None, "is not a plain name"),
    (["s1,true,false,true", "s1,true,false,true"], None, "row 2: scenario s1 is listed twice"),
    (["s1,true,false,true,false"], "scenario,feasible,trivial,counted,counted",
     "the header repeats the column(s) counted"),
])
def test_a_suite_index_naming_files_outside_it_or_twice_is_refused(tmp_path, cli, rows, header,
                                                                   message):
    d = _suite(tmp_path / "suite", rows, *([header] if header else []))
    one_line_error(cli("suite", "run", d, "--method", "none", "--out", tmp_path / "out",
                       "--no-progress"), message)
    assert not (tmp_path / "out").exists() and not (tmp_path / "escape").exists()


def test_suite_diff_takes_one_and_zero_for_no_booleans(tmp_path, cli):
    head = "scenario,method,overrides,feasible,trivial,counted,success\n"
    (tmp_path / "a.csv").write_text(head + "s0,none,,true,false,true,false\n")
    (tmp_path / "b.csv").write_text(head + "s0,none,,true,false,true,1\n")
    one_line_error(cli("suite", "diff", tmp_path / "a.csv", tmp_path / "b.csv"),
                   "success must be true or false, got 1")


def test_suite_diff_of_a_run_with_itself_reads_nan_as_the_same(tmp_path, cli):
    head = "scenario,method,overrides,feasible,trivial,counted,success,duration_s\n"
    (tmp_path / "a.csv").write_text(head + "s0,none,,true,false,true,false,nan\n")
    r = cli("suite", "diff", tmp_path / "a.csv", tmp_path / "a.csv")
    assert r.returncode == 0, r.stderr
    assert "won by B: none" in r.stdout and "lost by B: none" in r.stdout


def test_a_sweep_names_the_point_whose_value_is_refused_and_a_base_that_is_no_table(tmp_path,
                                                                                     cli):
    _toml(tmp_path / "base.toml", SCENE)
    spec = tmp_path / "sweep.toml"
    spec.write_text('scenario = "base.toml"\nmethod = "none"\n'
                    '[parameters]\n"controller.kp" = [1000.0, -1.0]\n')
    one_line_error(cli("sweep", spec, "--out", tmp_path / "w", "--no-progress"),
                   "point 0001 (method=none, controller.kp=-1.0): controller.kp: must be "
                   "non-negative")
    (tmp_path / "bad.toml").write_text('controller = "x"\n')
    spec.write_text('scenario = "bad.toml"\n')
    one_line_error(cli("sweep", spec, "--out", tmp_path / "w2", "--no-progress"),
                   "controller: expected a table")
    with pytest.raises(SuiteError, match="not a suite folder"):
        from wholearm.suite.runner import read_index
        read_index(tmp_path)


# -- the Python API ------------------------------------------------------------------------
def test_the_api_refuses_ragged_huge_and_mistyped_arguments_with_parameter_errors():
    from wholearm.exceptions import ParameterError
    from wholearm.runtime import Controller, ControllerConfig

    sim = build(resolve({**SCENE, "controller": {"avoidance": "gradient-flow"},
                         "obstacle": [{"radius": 0.02, "waypoints": [[0.0, -0.2, -0.24]]}]}))
    ctl, robot = sim.controller, sim.robot
    q, v = sim.q0.copy(), np.zeros(3)
    x = sim.mapping(sim.master.dk(sim.qm[0]))
    ob = np.array([[-0.2, -0.24, 0.0]])
    calls = {
        "q": [lambda: ctl.step([[0.0], 0.0, 0.0], v, x, ob),
              lambda: ctl.step([BIG, 0, 0], v, x, ob),
              lambda: robot.kinematics([[0.0], 0.0, 0.0], v),
              lambda: sim.plant.step([[0.0], 0.0, 0.0], v, np.zeros(3), 0.002)],
        "dt": [lambda: sim.plant.step(q, v, np.zeros(3), BIG)],
        "X_m": [lambda: sim.mapping([[0.0], 0.0, 0.0])],
        "gamma": [lambda: Controller(robot, ControllerConfig(
            avoidance="gradient-flow", options={"gamma": [1.0] * 4}), [0.02])],
        "avoidance": [lambda: ControllerConfig(avoidance=["none"])],
        "supervision": [lambda: ControllerConfig(supervision=3)],
        "rate_hz": [lambda: ControllerConfig(rate_hz=BIG)],
        "link_frames": [lambda: load_robot("planar3r", link_frames=3)],
    }
    for name, fs in calls.items():
        for f in fs:
            with pytest.raises(ParameterError) as err:
                ctl.reset()
                f()
            assert err.value.parameter == name, (name, err.value)


def _public_classes():
    """Every public class of the package that needs nothing but a robot or an arm."""
    import importlib
    import inspect
    import pkgutil

    import wholearm

    for m in pkgutil.walk_packages(wholearm.__path__, "wholearm."):
        if any(part in m.name for part in ("viz", "_fast", "cli")):
            continue
        mod = importlib.import_module(m.name)
        for name, cls in inspect.getmembers(mod, inspect.isclass):
            if cls.__module__ != mod.__name__ or name.startswith("_"):
                continue
            try:
                sig = inspect.signature(cls)
            except (TypeError, ValueError):
                continue
            params = sig.parameters.values()
            required = [p.name for p in params if p.default is inspect.Parameter.empty
                        and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
            numeric = [p.name for p in params if isinstance(p.default, int | float)
                       and not isinstance(p.default, bool)]
            if numeric and set(required) <= {"robot", "arm"}:
                yield cls, required, numeric


def test_every_constructor_refuses_huge_and_non_finite_numbers_with_its_own_errors():
    """A library class given an integer beyond a float's range, NaN or infinity raises the
    package's ParameterError (or takes the value), never OverflowError or ValueError."""
    from wholearm.exceptions import WholearmError
    from wholearm.planar import PlanarArm

    robot = load_robot("planar3r")
    fill = {"robot": robot, "arm": PlanarArm.from_robot(robot)}
    checked, leaks = 0, []
    for cls, required, numeric in _public_classes():
        base = {r: fill[r] for r in required}
        for name in numeric:
            for value in (BIG, -BIG, float("nan"), float("inf")):
                try:
                    cls(**base, **{name: value})
                except WholearmError:
                    pass
                except Exception as exc:  # noqa: BLE001 - the leak is what is tested
                    leaks.append(f"{cls.__name__}({name}={value!r:.12}): {type(exc).__name__}")
                checked += 1
    assert checked > 300  # the sweep reaches the classes it means to
    assert not leaks, leaks


def test_a_count_takes_an_integral_float_and_refuses_a_fraction_nan_and_bool():
    from wholearm.exceptions import ParameterError
    from wholearm.schema import count

    assert count("samples", 4.0, 1) == 4 and count("samples", np.int64(9), 8) == 9
    for bad in (4.5, float("nan"), True, BIG, 0, "4"):
        with pytest.raises(ParameterError) as err:
            count("samples", bad, 1, 1000)
        assert err.value.parameter == "samples"
