"""The recommended gradient-flow preset on the paper's scenario and on four more."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from wholearm.paper import paper_runs
from wholearm.scenario import build, resolve

HERE = Path(__file__).parent / "scenarios"
SCENARIOS = ["link1", "link3", "fast", "stop", "circle", "faulty-camera"]


def with_avoidance(raw: dict, **options) -> dict:
    raw = dict(raw)
    raw["controller"] = {**raw.get("controller", {}), "avoidance": "gradient-flow"}
    if options:
        raw["controller"]["gradient_flow"] = options
    return raw


def run(raw: dict):
    sim = build(resolve(raw))
    return sim, sim.run(progress=False)


@pytest.fixture(scope="module")
def paper_recommended():
    return run(paper_runs()["obstacle-recommended"])


def test_recommended_preset_reproduces_the_paper(paper_recommended, planar):
    sim, res = paper_recommended
    m = res.metrics
    assert m["completed"] and m["finite"]
    assert not m["collided"]
    assert min(m["min_clearance_per_link_m"]) >= 0.010
    assert m["tracking_rms_m"] <= 3e-3
    assert m["tracking_max_m"] <= 15e-3
    q = res.arrays["q"]
    assert np.all(np.abs(q) < 2.618)
    assert np.all(np.abs(res.arrays["tau"]) <= planar.effort_limit + 1e-12)
    assert m["max_abs_tau_o_nm"] and max(m["max_abs_tau_o_nm"]) > 0.01


def test_second_link_moves_away_from_the_obstacle(paper_recommended):
    """Fig. 4: link 2 is farther from the obstacle than without avoidance."""
    sim, res = paper_recommended
    base = paper_runs()["obstacle-no-avoidance"]
    _, ref = run(base)
    c_rec = res.metrics["min_clearance_per_link_m"][1]
    c_ref = ref.metrics["min_clearance_per_link_m"][1]
    assert c_ref < 0 < c_rec
    assert c_rec - c_ref > 0.05  # at least 5 cm farther
    # The configurations differ: the avoiding arm takes another posture.
    k = int(20.0 / 0.002)
    assert np.max(np.abs(res.arrays["q"][k] - ref.arrays["q"][k])) > 0.3


@pytest.mark.parametrize("name", SCENARIOS)
def test_recommended_preset_on_more_scenarios(name, planar):
    raw = tomllib.loads((HERE / f"{name}.toml").read_text())
    _, ref = run(raw)
    assert ref.metrics["collided"], "the scenario must be a real test: it collides without"
    _, res = run(with_avoidance(raw))
    m = res.metrics
    assert m["finite"] and m["completed"]
    assert not m["collided"], m["min_clearance_per_link_m"]
    assert m["joints_inside_limits"] and m["torques_inside_limits"]
    assert np.all(np.abs(res.arrays["q"]) < 2.618)


def test_paper_preset_runs_and_is_reported():
    """The printed parameters are run as they are; what they achieve is in the README."""
    sim, res = run(paper_runs()["obstacle-paper-parameters"])
    opts = sim.avoidance.options
    assert (opts["gamma"], opts["alpha"], opts["rho"], opts["mu"]) == (0.1, 0.002, 0.001, 0.01)
    assert opts["distance"] == "link-ends" and opts["gradient"] == "paper"
    m = res.metrics
    assert m["finite"] and m["joints_inside_limits"] and m["torques_inside_limits"]


def test_potential_field_alternative_runs_and_validates():
    """The classic alternative: registered, validated, and it does push the arm."""
    from wholearm.avoidance.potential_field import PotentialField
    from wholearm.exceptions import ScenarioError

    with pytest.raises(ScenarioError, match="valid keys"):
        PotentialField.resolve_options({"etta": 1.0}, "controller.potential_field")
    with pytest.raises(ScenarioError, match="impossible"):
        PotentialField.resolve_options({"influence": 0.0}, "controller.potential_field")
    raw = paper_runs()["obstacle-no-avoidance"]
    raw["controller"] = {**raw["controller"], "avoidance": "potential-field"}
    _, res = run(raw)
    m = res.metrics
    assert m["finite"] and m["joints_inside_limits"] and m["torques_inside_limits"]
    assert max(m["max_abs_tau_o_nm"]) > 0.01
    assert not m["collided"]  # it clears the paper's scenario (README: not all the others)
