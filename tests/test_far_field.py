"""The whole-arm query's far field (WholeArmDistance(far_field=...)): exact wherever a pair is
nearer than far_field, beyond it an upper bound within 2 far_drift while the budget lasts,
and at rest nothing computed twice."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.bench import PANDA_Q0 as Q0
from wholearm.distance import WholeArmDistance
from wholearm.exceptions import ParameterError, ScenarioError
from wholearm.objective import obstacle_term
from wholearm.scenario import build, resolve

from test_distance import check_geometry, near_links

PANDA_Q0 = np.array(Q0)


def spheres_about(robot, q, rng, K):
    """K spheres of 3-5 cm scattered about the arm, none inside it at q."""
    obs = near_links(robot, q, rng, K) + rng.normal(0.0, 0.15, (K, 3))
    radii = rng.uniform(0.03, 0.05, K)
    exact = WholeArmDistance(robot).query(obs, radii, q=q, gradient=False)
    keep = exact.clearance.min(axis=1) > 0.005
    return obs[keep], radii[keep]


@pytest.mark.parametrize("capsules", [False, True])
def test_along_a_motion_near_pairs_are_exact_and_far_ones_bounded(panda, rng, capsules):
    """A 1 s motion at up to 0.5 rad/s per joint among 12 spheres (or capsules): every
    clearance below far_field is coal's, bit for bit, with its gradient; the others are
    upper bounds, within 2 far_drift with an unbounded budget, and a few millimetres off
    with a budget of 8 pairs a step."""
    obs, radii = spheres_about(panda, PANDA_Q0, rng, 12)
    seg = rng.normal(0.0, 0.05, obs.shape) if capsules else None
    exact = WholeArmDistance(panda)
    free = WholeArmDistance(panda, far_field=0.1, far_drift=0.002, far_budget=10**6)
    tight = WholeArmDistance(panda, far_field=0.1, far_drift=0.002, far_budget=8)
    amp, w = rng.uniform(0.1, 0.3, 7), rng.uniform(1.0, 1.7, 7)  # amp * w <= 0.5 rad/s
    worst = {"free": 0.0, "tight": 0.0}
    near_seen = 0
    for k in range(500):
        q = PANDA_Q0 + amp * np.sin(w * 0.002 * k)
        a = exact.query(obs, radii, q=q, segments=seg)
        near = a.clearance < 0.1
        near_seen += int(near.sum())
        for name, far in (("free", free), ("tight", tight)):
            b = far.query(obs, radii, q=q, segments=seg)
            assert np.array_equal(a.clearance[near], b.clearance[near])
            assert np.array_equal(a.gradient[near], b.gradient[near])
            assert np.all(b.clearance >= a.clearance - 1e-12)  # a point of the link
            worst[name] = max(worst[name], float(np.max(b.clearance - a.clearance)))
    assert near_seen > 0  # the motion brings some pairs within far_field
    assert worst["free"] <= 2 * 0.002 + 1e-12, worst
    assert worst["tight"] < 0.01, worst
    if not capsules:
        check_geometry(b, obs, radii)


@pytest.mark.parametrize("capsules", [False, True])
def test_at_rest_the_held_pairs_are_coals_and_not_computed_again(panda, rng, capsules):
    """At a fixed state a held witness point is coal's own nearest point, so every
    clearance, normal and gradient is coal's to round-off, for spheres and capsules; and
    after the first query only the pairs nearer than far_field are computed."""
    obs, radii = spheres_about(panda, PANDA_Q0, rng, 8)
    seg = rng.normal(0.0, 0.05, obs.shape) if capsules else None
    far = WholeArmDistance(panda, far_field=0.05)
    a = WholeArmDistance(panda).query(obs, radii, q=PANDA_Q0, segments=seg)
    b = far.query(obs, radii, q=PANDA_Q0, segments=seg)
    assert not far._far.any()  # the first query computes every pair
    for _ in range(3):
        b = far.query(obs, radii, q=PANDA_Q0, segments=seg)
        assert np.array_equal(~far._far, far._far_lb <= 0.05)  # then the near ones only
    assert far._far.sum() > 0.5 * far._far.size  # most pairs are held
    assert np.allclose(b.clearance, a.clearance, rtol=0, atol=1e-9)
    assert np.allclose(b.normal, a.normal, rtol=0, atol=1e-6)
    assert np.allclose(b.gradient, a.gradient, rtol=0, atol=1e-6)
    assert np.array_equal(b.geometry, a.geometry)


def test_with_every_pair_held_the_query_still_answers(panda):
    """Obstacles far from the arm at rest: after the first query no pair is computed, and
    the held clearances are coal's."""
    obs = np.array([[1.5, 0.0, 0.5], [0.0, -1.6, 0.3]])
    radii = np.array([0.05, 0.04])
    far = WholeArmDistance(panda, far_field=0.1)
    a = WholeArmDistance(panda).query(obs, radii, q=PANDA_Q0)
    for _ in range(2):
        b = far.query(obs, radii, q=PANDA_Q0)
    assert far._far.all()
    assert np.allclose(b.clearance, a.clearance, rtol=0, atol=1e-9)
    assert b.min == pytest.approx(a.min, abs=1e-9)


def test_bad_far_field_is_refused(panda):
    for bad in (-0.1, 0.0, np.inf, np.nan):
        with pytest.raises(ParameterError, match="far_field must be positive"):
            WholeArmDistance(panda, far_field=bad)
    for bad in (-1e-3, 0.0, np.nan):
        with pytest.raises(ParameterError, match="far_drift must be positive"):
            WholeArmDistance(panda, far_field=0.1, far_drift=bad)
    for bad in (-3, 2.5, True):
        with pytest.raises(ParameterError, match="far_budget must be a non-negative integer"):
            WholeArmDistance(panda, far_field=0.1, far_budget=bad)
    with pytest.raises(ParameterError, match="two broad phases") as err:
        WholeArmDistance(panda, influence=0.1, far_field=0.1)
    assert err.value.parameter == "far_field"
    with pytest.raises(ParameterError) as err:
        obstacle_term(panda, 0.05, 0.08, "whole-arm", far_field=-1.0)
    assert err.value.parameter == "far_field"  # not relabelled as a distance error


def test_the_flow_option_reaches_the_query_and_a_bad_one_names_its_key():
    from wholearm.bench import panda_scenario

    s = panda_scenario(2)
    s["controller"]["gradient_flow"].update(far_field=0.12, far_drift=0.003, far_budget=5)
    query = build(resolve(s)).avoidance.obst.query
    assert (query.far_field, query.far_drift, query.far_budget) == (0.12, 0.003, 5)
    s["controller"]["gradient_flow"].update(far_field=0.0)  # off
    assert build(resolve(s)).avoidance.obst.query.far_field is None
    s["controller"]["gradient_flow"].update(far_field=-0.1)
    with pytest.raises(ScenarioError) as err:
        build(resolve(s))
    assert err.value.key == "controller.gradient_flow.far_field"
    for k, bad in (("far_drift", 0.0), ("far_budget", -1)):
        s["controller"]["gradient_flow"].update(far_field=0.1, far_drift=0.001, far_budget=8)
        s["controller"]["gradient_flow"][k] = bad
        with pytest.raises(ScenarioError) as err:
            build(resolve(s))
        assert err.value.key == f"controller.gradient_flow.{k}"


def test_the_far_field_acts_on_the_linear_form_only(panda):
    """The spatial preset's far field serves the linear whole-arm clearance; another form
    over that preset (as the README's variants set) computes its own way, without it."""
    from wholearm.bench import panda_scenario

    s = panda_scenario(1)
    assert build(resolve(s)).avoidance.obst.query.far_field == 0.1  # the preset's
    for form in ("influence", "squared"):
        s = panda_scenario(1)
        s["controller"]["gradient_flow"]["whole_arm_form"] = form
        assert build(resolve(s)).avoidance.obst.query.far_field is None
