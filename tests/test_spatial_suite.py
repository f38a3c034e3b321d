"""Spatial suites (``wholearm suite generate --arm panda``): the draws, the sampled-posture
oracle's labels, and the files the runner reads."""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest

from conftest import one_line_error
from wholearm.exceptions import ParameterError
from wholearm.suite.generator import dumps_toml
from wholearm.suite.oracle import nominal_run
from wholearm.suite.runner import apply_overrides
from wholearm.suite.spatial import SpatialOracleOptions, check, generate_one

SPAN = (6.0, 8.0)  # short paths: the tests' runs take seconds


@pytest.fixture(scope="module")
def drawn():
    """Scenario 1 of seed 3 (counted: it collides without avoidance, the oracle finds a
    path), its nominal run and its oracle result."""
    g = generate_one(3, 1, path_time_s=SPAN)
    sc = tomllib.loads(g.toml())
    nominal = nominal_run(sc)
    return g, sc, nominal, check(sc, nominal)


def test_a_drawn_scenario_is_labelled_and_its_file_is_the_scenario(drawn):
    g, sc, nominal, f = drawn
    assert sc == g.scenario  # the file reads back as the drawn scenario
    row = g.row
    assert row["counted"] == (row["feasible"] and not row["trivial"])
    assert row["counted"] and row["nominal_min_clearance_m"] < 0  # PID-only collides
    assert row["oracle_min_clearance_m"] == pytest.approx(f.min_clearance_m, abs=1e-6)
    assert f.feasible and f.min_clearance_m >= 0.01
    # the arm starts at rest with its tip where the master's start maps: no start-up jump
    from wholearm.scenario import build, resolve

    sim = build(resolve(sc))
    x0 = sim.robot.tip_position(np.asarray(sc["robot"]["q0"]))
    assert np.linalg.norm(x0 - sim.mapping(np.asarray(sc["master"]["start"]))) < 2e-4
    # the draw is a function of (seed, number) alone
    assert generate_one(3, 1, path_time_s=SPAN).toml() == g.toml()


def test_a_ur5_draw_starts_on_its_board_with_its_stiffer_pid():
    """The UR5's draws: its model and the generator's PID gains in the file, the arm at
    rest with its tip at the master's mapped start, and a label with its oracle result."""
    from wholearm.scenario import build, resolve

    g = generate_one(3, 0, "ur5", path_time_s=SPAN)
    sc = tomllib.loads(g.toml())
    assert sc["robot"]["model"] == "erd:ur5" and g.name == "ur5-seed3-0000"
    assert {k: sc["controller"][k] for k in ("kp", "kd", "ki")} == \
        {"kp": 4000.0, "kd": 120.0, "ki": 100.0}
    sim = build(resolve(sc))
    assert sim.robot.n == 6
    x0 = sim.robot.tip_position(np.asarray(sc["robot"]["q0"]))
    assert np.linalg.norm(x0 - sim.mapping(np.asarray(sc["master"]["start"]))) < 2e-4
    row = g.row
    assert row["counted"] == (row["feasible"] and not row["trivial"])
    if row["feasible"]:
        assert row["oracle_min_clearance_m"] >= 0.01


def test_the_oracles_path_keeps_every_condition(drawn):
    """Checked again without the oracle's broad phase: the tip on the reference, joints
    inside the limits, the speed bound, and 10 mm from every obstacle at each layer."""
    from wholearm.distance import WholeArmDistance
    from wholearm.scenario import build_obstacles, resolve, robot_from_config

    _, sc, nominal, f = drawn
    s = resolve(sc)
    robot = robot_from_config(s["robot"])
    o = SpatialOracleOptions()
    dist = WholeArmDistance(robot)
    obstacles = build_obstacles(s)
    radii = np.array([ob.radius for ob in obstacles])
    assert f.q.shape == (len(f.t), robot.n)
    assert np.all(np.abs(np.diff(f.q, axis=0)).max(axis=1) <= o.max_joint_speed / o.rate_hz
                  + 1e-9)
    assert np.all(f.q > robot.lower) and np.all(f.q < robot.upper)
    idx = np.minimum(np.searchsorted(nominal.t, f.t), len(nominal.t) - 1)
    smallest = np.inf
    for k, (tk, q) in enumerate(zip(f.t, f.q, strict=True)):
        assert np.linalg.norm(robot.tip_position(q) - nominal.x_ref[idx[k]]) <= o.tolerance_m
        c = np.array([ob.motion.positions(np.array([tk]))[0] for ob in obstacles])
        smallest = min(smallest, float(dist.query(c, radii, q=q, gradient=False).min))
    assert smallest >= o.clearance_m
    assert smallest >= f.min_clearance_m - 1e-9  # the layers' part of the path's minimum


def test_the_oracle_refuses_a_sphere_on_the_tips_path(drawn):
    """A sphere at rest on the reference: no posture puts the tip there, so the search
    dies at the layer before the tip reaches it."""
    _, sc, nominal, _ = drawn
    # the reference point farthest from where the tip is at settle_s
    k0 = int(np.searchsorted(nominal.t, sc["settle_s"]))
    far = np.linalg.norm(nominal.x_ref - nominal.x_ref[k0], axis=1) * (nominal.t > 3.0)
    k = int(np.argmax(far))
    assert far[k] > 0.04  # the tip comes from away
    t_hit = float(nominal.t[k])
    p = [round(float(v), 4) for v in nominal.x_ref[k]]
    raw = copy.deepcopy(sc)
    raw["obstacle"] = [{"radius": 0.01, "waypoints": [[0.0, *p], [1.0, *p]]}]
    f = check(raw, nominal)
    assert not f.feasible and f.q is None
    # blocked after the start (the start posture is admissible), by the time the tip is
    # on the sphere's centre
    assert sc["settle_s"] < f.blocked_at_s <= t_hit + 1e-9
    assert "no sampled posture path past" in f.reason


def test_the_runner_drops_the_spatial_preset_for_other_methods(drawn):
    from wholearm.scenario import resolve

    _, sc, _, _ = drawn
    raw = apply_overrides(sc, "none", {})
    assert "gradient_flow" not in raw["controller"]
    resolve(raw)  # a gradient_flow table with avoidance "none" would be refused
    raw = apply_overrides(sc, "gradient-flow", {})
    assert resolve(raw)["controller"]["gradient_flow"]["preset"] == "spatial"
    from wholearm.exceptions import ScenarioError

    with pytest.raises(ScenarioError, match="controller.gradient_flow"):
        resolve(apply_overrides(sc, "none", {"controller.gradient_flow.gamma": 5.0}))


def test_nested_tables_are_written_as_toml():
    sc = {"name": "x", "controller": {"avoidance": "gradient-flow",
                                      "gradient_flow": {"preset": "spatial", "gamma": 5.0}},
          "obstacle": [{"radius": 0.03, "waypoints": [[0.0, 1.0, 2.0, 3.0]]}]}
    text = dumps_toml(sc)
    assert "[controller.gradient_flow]" in text
    assert tomllib.loads(text) == sc


def test_bad_spatial_arguments_are_refused(tmp_path, cli):
    import wholearm.suite as ws

    with pytest.raises(ParameterError, match="unknown spatial arm 'ur10'; choices: panda, ur5"):
        ws.generate_spatial(tmp_path / "a", seed=1, count=1, arm="ur10")
    with pytest.raises(ParameterError, match="count must be"):
        ws.generate_spatial(tmp_path / "b", seed=1, count=0)
    with pytest.raises(ParameterError, match="duration range"):
        ws.generate_spatial(tmp_path / "b", seed=1, count=1, path_time_s=(8.0, 6.0))
    with pytest.raises(ParameterError, match="unknown spatial arm"):
        generate_one(1, 0, "ur10")
    with pytest.raises(ParameterError, match="beam"):
        SpatialOracleOptions(beam=0)
    r = cli("suite", "generate", "--arm", "panda", "--speed", "2", "--seed", "1", "--count",
            "1", "--out", tmp_path / "c")
    one_line_error(r, "speed 1 only")


def test_the_command_line_writes_a_spatial_suite(tmp_path, cli):
    """Scenario 0 of seed 3 with short paths, counted: it collides without avoidance and the
    oracle finds a path."""
    from wholearm.suite.runner import read_index

    out = tmp_path / "suite"
    r = cli("suite", "generate", "--arm", "panda", "--seed", "3", "--count", "1",
            "--path-time", *SPAN, "--no-progress", "--out", out, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "1 scenarios in" in r.stdout and "1 counted, 0 trivial, 0 infeasible" in r.stdout
    rows = read_index(out)
    assert [row["scenario"] for row in rows] == ["panda-seed3-0000"]
    assert rows[0]["feasible"] and rows[0]["counted"]
    assert rows[0]["oracle_min_clearance_m"] >= 0.01
    assert rows[0]["nominal_min_clearance_m"] < 0
    sc = tomllib.loads((out / "panda-seed3-0000.toml").read_text())
    assert sc["robot"]["model"] == "erd:panda" and sc["mapping"]["board"] in ("flat",
                                                                              "vertical")


def test_the_wider_ranking_finds_the_path_a_narrow_one_misses():
    """Scenario 0 of seed 3 (short paths): a beam that ranks clearances capped at 0.1 m
    (the default until this release) stays near the nominal posture while the obstacles
    are farther, and is caught at 4.6 s. Ranked up to 0.3 m (the default) the search finds
    a path, and it keeps every condition."""
    sc = tomllib.loads(generate_one(3, 0, path_time_s=SPAN).toml())
    nominal = nominal_run(sc)
    f = check(sc, nominal, SpatialOracleOptions(rank_cap_m=0.1))
    assert not f.feasible and f.blocked_at_s == pytest.approx(4.6)
    g = check(sc, nominal)
    assert SpatialOracleOptions().rank_cap_m == 0.3
    assert g.feasible and g.min_clearance_m >= 0.01
    assert np.all(np.abs(np.diff(g.q, axis=0)).max(axis=1) <= 2.0 / 5.0 + 1e-9)
    with pytest.raises(ParameterError, match="lookahead_s"):
        SpatialOracleOptions(lookahead_s=-1.0)

