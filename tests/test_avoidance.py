"""The gradient-flow presets on the paper's scenario and on every file in tests/scenarios/."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from wholearm.paper import paper_runs
from wholearm.scenario import build, resolve

HERE = Path(__file__).parent / "scenarios"
SCENARIOS = sorted(p.stem for p in HERE.glob("*.toml"))  # every file there is tested

#: The paper's claims as the README takes them (after settle_s = 2 s), and the clearance
#: margin the recommended preset keeps on every link in every scenario.
TRACKING_RMS_M, TRACKING_MAX_M, CLEARANCE_M = 3e-3, 15e-3, 0.010


def with_avoidance(raw: dict, **options) -> dict:
    raw = dict(raw)
    raw["controller"] = {**raw.get("controller", {}), "avoidance": "gradient-flow"}
    if options:
        raw["controller"]["gradient_flow"] = options
    return raw


def run(raw: dict):
    sim = build(resolve(raw))
    return sim, sim.run()


@pytest.fixture(scope="module")
def paper_recommended():
    return run(paper_runs()["obstacle-recommended"])


def test_recommended_preset_reproduces_the_paper(paper_recommended, planar):
    sim, res = paper_recommended
    m = res.metrics
    assert m["completed"] and m["finite"]
    assert not m["collided"]
    assert min(m["min_clearance_per_link_m"]) >= CLEARANCE_M
    assert m["tracking_rms_m"] <= TRACKING_RMS_M
    assert m["tracking_max_m"] <= TRACKING_MAX_M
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


def test_the_scenario_folder_holds_the_scenarios_the_readme_lists():
    assert {"link1", "link3", "fast", "stop", "circle", "faulty-camera"} <= set(SCENARIOS)


@pytest.mark.parametrize("name", SCENARIOS)
def test_recommended_preset_on_more_scenarios(name, planar):
    raw = tomllib.loads((HERE / f"{name}.toml").read_text())
    _, ref = run(raw)
    assert ref.metrics["collided"], "the scenario must be a real test: it collides without"
    sim, res = run(with_avoidance(raw))
    assert sim.avoidance.options["preset"] == "recommended"
    assert sim.settle_s == 2.0
    m = res.metrics
    assert m["finite"] and m["completed"]
    assert not m["collided"], m["min_clearance_per_link_m"]
    # A margin, not only no contact, and the tracking the paper claims, after 2 s.
    assert min(m["min_clearance_per_link_m"]) >= CLEARANCE_M, m["min_clearance_per_link_m"]
    assert m["tracking_rms_m"] <= TRACKING_RMS_M, m["tracking_rms_m"]
    assert m["tracking_max_m"] <= TRACKING_MAX_M, m["tracking_max_m"]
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
    # What the README reports: they are hit, on link 2, at about 10.7 s, as deep as without
    # avoidance (the obstacle's 20 mm radius plus half the link's 9.525 mm thickness: its
    # centre inside the link's box), and the tracking is not degraded.
    assert m["collided"] and 2 in m["collided_links"]
    assert m["min_clearance_per_link_m"][1] == pytest.approx(-(0.020 + 0.009525 / 2), abs=1e-5)
    assert 10.0 < m["collision_time_s"] < 11.5
    assert m["tracking_rms_m"] <= TRACKING_RMS_M and m["tracking_max_m"] <= TRACKING_MAX_M
    # With gamma = 0.1, tau_o has moved by 0.019 N m when the obstacle touches link 2, and
    # by 0.14 N m at most, after the contact (README): far too little to change the posture.
    k = int(round(m["collision_time_s"] / sim.dt))
    assert 0.015 < np.max(np.abs(res.arrays["tau_o"][: k + 1])) < 0.025
    assert 0.12 < np.max(np.abs(res.arrays["tau_o"])) < 0.16


def test_potential_field_alternative_runs_and_validates():
    """The classic alternative: registered, validated, and it does push the arm."""
    from wholearm.avoidance.potential_field import PotentialField
    from wholearm.exceptions import ScenarioError

    options = PotentialField.option_table
    assert options is not None
    with pytest.raises(ScenarioError, match="valid keys"):
        options.from_table({"etta": 1.0}, "controller.potential_field")
    with pytest.raises(ScenarioError, match="must be positive, got 0.0") as err:
        options.from_table({"influence": 0.0}, "controller.potential_field")
    assert err.value.key == "controller.potential_field.influence"
    raw = tomllib.loads((HERE / "link1.toml").read_text())
    raw["controller"] = {**raw.get("controller", {}), "avoidance": "none"}
    _, res = run(raw)
    assert res.metrics["collided"]  # link1 collides without avoidance
    raw["controller"] = {**raw["controller"], "avoidance": "potential-field"}
    _, res = run(raw)
    m = res.metrics
    assert m["finite"] and m["joints_inside_limits"] and m["torques_inside_limits"]
    assert max(m["max_abs_tau_o_nm"]) > 0.01
    # with its tuned defaults it clears link1 (README: not the paper's scenario, nor most
    # of the others)
    assert not m["collided"] and m["min_clearance_m"] > 0.02
