"""Scenario files: the schema, defaults, and bad input refused before the run."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from wholearm.exceptions import ScenarioError
from wholearm.paper import paper_scenario
from wholearm.scenario import build, defaults, load, resolve


def test_issue_example_is_accepted(tmp_path):
    text = """
name = "paper-meca"
duration = 60.0
[robot]
model = "planar3r"
gravity = [0.0, -9.81, 0.0]
[master]
text = "meca"
[mapping]
scale = 1.0
offset = [0.0, 0.0]
[[obstacle]]
radius = 0.02
waypoints = [[0.0, -0.25, -0.24], [20.0, -0.02, -0.24]]
[camera]
rate_hz = 10.0
latency_s = 0.0
noise_px = 0.0
dropout = 0.0
[controller]
rate_hz = 500.0
kp = 1000.0
kd = 60.0
ki = 50.0
avoidance = "none"
"""
    p = tmp_path / "s.toml"
    p.write_text(text)
    sc = load(p)
    assert sc["controller"]["kp"] == 1000.0 and sc["obstacle"][0]["radius"] == 0.02
    sim = build(sc)
    assert sim.steps == 30001


def test_defaults_round_trip_through_toml():
    import tomli_w

    sc = resolve(paper_scenario())
    again = resolve(tomllib.loads(tomli_w.dumps(sc)))
    assert again == sc
    assert defaults()["controller"]["kp"] == 1000.0


BAD = [
    ({"duration": "long"}, "duration", "expected a number"),
    ({"robot": {"modle": "planar3r"}}, "robot.modle", "valid keys"),
    ({"obstacle": [{"radius": -0.02, "waypoints": [[0, 0, 0]]}]}, "obstacle[0].radius",
     "positive"),
    ({"camera": {"rate_hz": -10.0}}, "camera.rate_hz", "positive"),
    ({"controller": {"rate_hz": 0.0}}, "controller.rate_hz", "positive"),
    ({"controller": {"avoidance": "magic"}}, "controller.avoidance", "choices"),
    ({"controller": {"kp": float("inf")}}, "controller.kp", "finite"),
    ({"robot": {"gravity": [0.0, float("nan"), 0.0]}}, "robot.gravity[1]", "finite"),
    ({"master": {"dk": "wrong"}}, "master.dk", "consistent, printed"),
    ({"obstacle": [{"radius": 0.02}]}, "obstacle[0]", "exactly one motion"),
    ({"bogus": 1}, "bogus", "valid keys"),
    ({"settle_s": 100.0}, "settle_s", "shorter"),
    # Found by the mutation test (test_scenario_mutations.py): they gave tracebacks.
    ({"obstacle": [{"radius": 0.02, "waypoints": [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]}]},
     "obstacle[0].waypoints[1]", "row 0 has 3"),
    ({"master": {"waypoints": [[0.0, 0.25, -0.26], [1.0, 0.2, -0.3, 0.0]]}},
     "master.waypoints[1]", "row 0 has 3"),
    ({"controller": {"avoidance": "gradient-flow", "gradient_flow": {"preset": ["paper"]}}},
     "controller.gradient_flow.preset", "choices: paper, gradient, recommended"),
]


@pytest.mark.parametrize(("raw", "key", "text"), BAD)
def test_bad_values_name_the_key(raw, key, text):
    with pytest.raises(ScenarioError) as err:
        resolve(raw)
    assert err.value.key == key
    assert text in str(err.value)


def test_unknown_robot_and_frame_and_unreachable_text():
    with pytest.raises(ScenarioError, match="choices: planar3r"):
        build(resolve({"robot": {"model": "r2d2"}}))
    with pytest.raises(ScenarioError, match="link3_end"):
        build(resolve({"robot": {"tip_frame": "nope"}}))
    with pytest.raises(ScenarioError, match="reach") as err:
        build(resolve({"master": {"origin": [0.3, -0.3], "height": 0.05}}))
    assert err.value.key == "master.origin"


@pytest.mark.parametrize(
    "text",
    [
        '[robot]\nmodel = 3\n',
        '[[obstacle]]\nradius = -1.0\nwaypoints = [[0.0, 0.0, 0.0]]\n',
        '[camera]\nrate_hz = nan\n',
        '[master]\norigin = [0.4, -0.1]\n',
        'name = "unterminated\n',
        '[robot]\nmodel = "planar3r"\ntip_frame = "hand"\n',
    ],
)
def test_cli_refuses_bad_scenarios_with_one_line_and_exit_2(cli, tmp_path, text):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    r = cli("simulate", str(p), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wholearm: error:"), r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


def test_cli_missing_file(cli):
    r = cli("simulate", "/nonexistent.toml", "--out", "/tmp/x")
    assert r.returncode == 2 and "not found" in r.stderr


# -- per-joint and per-link options: checked against the robot before the run ------------
GF = 'duration = 0.5\nsettle_s = 0.1\n[controller]\navoidance = "gradient-flow"\n'


@pytest.mark.parametrize(("text", "key", "want"), [
    # Lists the schema used to accept and that then failed inside the run (issue 7).
    ("[controller.gradient_flow]\ntau_o_leak = [1.0, 2.0]\n",
     "controller.gradient_flow.tau_o_leak", "3 values (one per joint), got 2"),
    ("[controller.gradient_flow]\ngamma = [1.0, 2.0]\n",
     "controller.gradient_flow.gamma", "3 values (one per joint), got 2"),
    ("[controller.gradient_flow]\ntau_o_max = [0.5, 0.5]\n",
     "controller.gradient_flow.tau_o_max", "3 values (one per joint), got 2"),
    ("[controller.gradient_flow]\nalpha = [0.1, 0.2]\n",
     "controller.gradient_flow.alpha", "3 values (one per link frame), got 2"),
    ("[controller.gradient_flow]\nrho = [0.1, 0.2, 0.1, 0.1]\n",
     "controller.gradient_flow.rho", "3 values (one per link frame), got 4"),
    ("[controller.gradient_flow]\nmu = [0.1, 0.2]\n",
     "controller.gradient_flow.mu", "3 values (one per joint), got 2"),
    ("[controller.gradient_flow]\nq_star = [1.0, 2.0]\n",
     "controller.gradient_flow.q_star", "3 values (one per joint), got 2"),
    # Scalars only: a list is refused by the schema itself.
    ("[controller.gradient_flow]\nforgetting = [1.0, 2.0, 3.0]\n",
     "controller.gradient_flow.forgetting", "one value, not a list"),
    ("[controller.gradient_flow]\ntracking_weight = [1.0, 2.0, 3.0]\n",
     "controller.gradient_flow.tracking_weight", "one value, not a list"),
    ("[controller.gradient_flow]\nstart_s = [1.0, 2.0, 3.0]\n",
     "controller.gradient_flow.start_s", "one value, not a list"),
    ("joint_damping = [0.1, 0.2]\n", "controller.joint_damping",
     "3 values (one per joint), got 2"),
    ("kp = [1000.0, 1000.0, 1000.0]\n", "controller.kp", "2 values (one per task axis), got 3"),
    ("[robot]\narmature = [0.1, 0.2]\n", "robot.armature", "3 values"),
    ("[robot]\nq0 = [0.1, 0.2]\n", "robot.q0", "3 values (one per joint), got 2"),
    ("[controller.gradient_flow]\ngradient = 'paper'\n[robot]\n"
     "link_frames = ['link1_end', 'link3_end']\n",
     "controller.gradient_flow.gradient", "one link per joint"),
])
def test_sized_options_are_checked_before_the_run(tmp_path, capsys, text, key, want):
    from wholearm.cli import main

    p = tmp_path / "s.toml"
    p.write_text(GF + text)
    out = tmp_path / "o"
    assert main(["simulate", str(p), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"wholearm: error: {key}: "), err
    assert want in err[0], err
    assert not out.exists()  # refused before the run: no folder


PER_JOINT_OPTIONS = [
    {"tau_o_leak": [4.0, 5.0, 6.0]},
    {"gamma": [15.0, 20.0, 25.0], "tau_o_max": [0.8, 0.9, 1.0]},
    {"alpha": [0.04, 0.05, 0.06], "rho": [0.07, 0.08, 0.09]},
    {"mu": [0.01, 0.02, 0.03], "q_star": [2.6, 2.5, 2.4]},
    {"joint_limits": "model"},
    {"whole_arm_form": "squared"},
    {"distance": "link-ends", "tau_o_leak": [1.0, 2.0, 3.0]},
    {"sensitivity": "explicit-euler"},
    {"preset": "paper", "tau_o_leak": [1.0, 2.0, 3.0]},
    # [controller] options enter A and B (the compiled loop_jacobians) too.
    {"controller": {"kp": [900.0, 1100.0], "kd": [50.0, 70.0], "ki": [40.0, 60.0]}},
    {"controller": {"anti_windup": False, "gravity_compensation": False}},
]


@pytest.mark.parametrize("options", PER_JOINT_OPTIONS, ids=lambda o: ",".join(o))
def test_every_accepted_option_runs_on_both_paths(options):
    """A short avoiding run per option set, on the compiled and on the numpy path, and one
    step of (10)-(14) from the same state on both, which must agree to round-off."""
    from wholearm import _fast
    from wholearm.controller import ControlInput

    # The master drifts slowly; the obstacle comes to 18 mm of link 2 at 1 s (without
    # avoidance), so every term of the objective acts.
    options = dict(options)
    controller = options.pop("controller", {})
    raw = {"duration": 2.0, "settle_s": 0.5,
           "master": {"waypoints": [[0.0, 0.25, -0.26], [3.0, 0.22, -0.28]]},
           "obstacle": [{"radius": 0.02,
                         "waypoints": [[0.0, -0.15, -0.257], [1.0, -0.001, -0.257]]}],
           "controller": {"avoidance": "gradient-flow", "joint_damping": [0.0, 0.1, 0.05],
                          **controller, "gradient_flow": {"start_s": 0.3, **options}}}
    sc = resolve(raw)
    runs = {}
    for fast in ([True, False] if _fast.AVAILABLE else [False]):
        sim = build(sc)
        sim.avoidance.backend = "numba" if fast else "numpy"
        runs[fast] = sim.run()
    for res in runs.values():
        assert res.completed, res.error
        assert res.metrics["finite"]
        assert np.max(np.abs(res.arrays["tau_o"])) > 1e-4  # the flow acted
    if not _fast.AVAILABLE:
        return
    a = runs[True].arrays
    flows = [build(sc), build(sc)]
    rng = np.random.default_rng(1)
    for k in (200, 400, 600, 900):  # after start_s, none saturated
        assert not a["saturated"][k].any()
        S = rng.normal(size=(8, 3))
        res = []
        for fast, f in zip((True, False), flows, strict=True):
            av = f.avoidance
            av.backend = "numba" if fast else "numpy"
            av.sens.S = S.copy()
            av.tau_o = a["tau_o"][k].copy()
            kin = f.robot.kinematics(a["q"][k].copy(), a["v"][k].copy())
            u = ControlInput(a["t"][k], kin, a["x_master"][k], np.zeros(2), a["q_int"][k],
                             a["obstacle_measured"][k], a["obstacle_radius"])
            out = f.controller.slave.compute(u, av.command(u))
            av.advance(u, out, 0.002)
            res.append((av.sens.S.copy(), av.tau_o.copy()))
        assert np.allclose(res[0][0], res[1][0], rtol=1e-9, atol=1e-12)
        assert np.allclose(res[0][1], res[1][1], rtol=1e-9, atol=1e-12)
        assert np.any(res[0][1] != a["tau_o"][k])  # the step moved tau_o


@pytest.mark.parametrize("raw, key, text", [
    ({"duration": -1}, "duration", "must be positive"),
    (None, "", "expected a table, got None"),
    ([], "", "expected a table"),
])
def test_build_refuses_an_invalid_table_with_the_key(raw, key, text):
    with pytest.raises(ScenarioError, match=text) as err:
        build(raw)
    assert err.value.key == key


def test_build_resolves_a_raw_table_as_resolve_does():
    sim = build({})  # every key has a default, as `wholearm simulate` of an empty file
    assert sim.robot.name == "planar3r" and sim.steps == len(sim.t)
