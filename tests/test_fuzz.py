"""The controller and short runs, broken at random with hypothesis.

- The step API fuzzed: NaN, inf, huge values and wrong shapes in every input. Each call
  returns a safe torque (finite, inside the effort limits) or raises one of the documented
  errors (ParameterError for a wrong shape or a value that is not a number,
  MeasurementError when there has never been an obstacle measurement).
- Short closed-loop runs of the planar arm over random obstacle paths, start states,
  camera faults and admissible parameters: the torque is always finite and inside the
  limits, every run writes a complete run folder, and its metrics.json is what the
  metrics recomputed from its run.npz give.

The example budgets are fixed and the examples derandomized, so CI runs the same cases
every time (about 30 s in all); on a failure hypothesis prints the failing example, the
``@reproduce_failure`` blob that replays it (``print_blob``), and the runs' scenario with
``note``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st

from wholearm.exceptions import MeasurementError, ParameterError
from wholearm.io import RUN_FILES, read_run, write_run
from wholearm.metrics import compute_metrics, fallback_metrics, stale_metrics
from wholearm.runtime import Controller, ControllerConfig
from wholearm.scenario import build, resolve

BAD = st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e300, 1e12])
FINE = st.floats(-2.0, 2.0, allow_nan=False)


def vector(n: int):
    """n numbers, each either a sane one or a bad one; sometimes the wrong length."""
    good = st.lists(st.one_of(FINE, FINE, FINE, BAD), min_size=n, max_size=n)
    wrong = st.lists(FINE, min_size=0, max_size=n + 2).filter(lambda v: len(v) != n)
    return st.one_of(good, good, good, wrong).map(np.array)


def obstacles():
    rows = st.lists(st.lists(st.one_of(FINE, FINE, FINE, BAD), min_size=3, max_size=3),
                    min_size=1, max_size=1)
    return st.one_of(st.none(), rows.map(np.array),
                     st.just(np.zeros(3)), st.just(np.zeros((2, 3))))


STEP = st.tuples(vector(3), vector(3), vector(2), obstacles(),
                 st.one_of(st.none(), vector(2)))


@pytest.fixture(scope="module")
def controller(planar):
    return Controller(planar, ControllerConfig(avoidance="gradient-flow",
                                               options={"preset": "recommended"}),
                      obstacle_radii=[0.02])


@settings(max_examples=60, derandomize=True, deadline=None, print_blob=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture,
                                 HealthCheck.too_slow])
@given(steps=st.lists(STEP, min_size=1, max_size=8))
def test_the_step_gives_a_safe_torque_or_a_documented_error(controller, steps):
    ctl = controller
    ctl.reset()
    lim = ctl.robot.effort_limit
    x0 = np.array([0.0, -0.45])
    ob0 = np.array([[-0.2, -0.24, 0.0]])
    ctl.step(np.zeros(3), np.zeros(3), x0, ob0)  # a sane start, then the fuzzed steps
    for q, v, x, ob, xd in steps:
        k = ctl.k
        try:
            r = ctl.step(q, v, x, ob, xd_ref=xd)
        except ParameterError as exc:
            assert "must have shape" in str(exc) or "must hold numbers" in str(exc)
            assert ctl.k == k  # nothing was applied
            continue
        except MeasurementError as exc:  # pragma: no cover - a first obstacle is given
            raise AssertionError(f"undocumented MeasurementError: {exc}") from exc
        assert np.all(np.isfinite(r.tau)) and np.all(np.abs(r.tau) <= lim), r.tau
        assert np.all(np.isfinite(r.tau_o)) and np.all(np.isfinite(r.q_int))
        sane = all(np.isfinite(a).all() and np.abs(a).max() < 1e3 for a in (q, v, x)) \
            and (ob is None or np.isfinite(ob).all() and np.abs(ob).max() < 1e3) \
            and (xd is None or np.isfinite(xd).all() and np.abs(xd).max() < 1e3)
        if not sane:
            assert r.fallback
        ctl.advance()
        assert np.all(np.isfinite(ctl.avoidance.get_state()))


def test_the_first_step_needs_an_obstacle(controller):
    controller.reset()
    with pytest.raises(MeasurementError, match="no obstacle measurement yet"):
        controller.step(np.zeros(3), np.zeros(3), np.zeros(2))


# -- short runs over random scenes -------------------------------------------------------
@st.composite
def scenes(draw):
    """A 2.5 s planar run: an obstacle moving at constant velocity past the pen's path, a
    start posture, a camera with faults and admissible avoidance parameters."""
    start = [draw(st.floats(-0.25, 0.05)), draw(st.floats(-0.30, -0.18))]
    vel = [draw(st.floats(-0.05, 0.05)), draw(st.floats(-0.05, 0.05))]
    q0 = [draw(st.floats(-0.3, 0.3)) for _ in range(3)]
    camera = {"latency_s": draw(st.sampled_from([0.0, 0.05, 0.2])),
              "dropout": draw(st.sampled_from([0.0, 0.3, 0.8])),
              "noise_px": draw(st.sampled_from([0.0, 1.0, 5.0])),
              "lost_s": draw(st.sampled_from([[], [[0.5, 1.5]]])),
              "nan_s": draw(st.sampled_from([[], [[1.0, 1.4]], [[0.2, 0.4], [1.8, 2.4]]])),
              "reflections": draw(st.sampled_from([[], [[-0.1, -0.2, 0.01]]])),
              "association": draw(st.sampled_from(["nearest", "gated"]))}
    method = draw(st.sampled_from(["gradient-flow", "potential-field", "none"]))
    controller: dict = {"avoidance": method,
                        "estimation": draw(st.sampled_from(["none", "kalman"])),
                        "staleness_s": draw(st.sampled_from([0.0, 0.3])),
                        "stale_behaviour": draw(st.sampled_from(["hold", "slow", "stop"]))}
    if method == "gradient-flow":
        controller["gradient_flow"] = {
            "preset": draw(st.sampled_from(["recommended", "gradient", "paper"])),
            "gamma": draw(st.sampled_from([5.0, 20.0, 80.0]))}
    return {"name": "fuzz", "duration": 2.5, "settle_s": 0.5,
            "seed": draw(st.integers(0, 1000)),
            "robot": {"q0": q0}, "camera": camera, "controller": controller,
            "obstacle": [{"radius": draw(st.sampled_from([0.01, 0.02, 0.04])),
                          "start": start, "velocity": vel}]}


def _recomputed(sim, arrays, m):
    radii = arrays["obstacle_radius"]
    out = compute_metrics(sim.robot, arrays, radii, sim.settle_s, m["sim_time_s"],
                          m["wall_time_s"])
    out.update(fallback_metrics(arrays, []))
    out.update(stale_metrics(arrays, []))
    return out


@settings(max_examples=12, derandomize=True, deadline=None, print_blob=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(scene=scenes())
def test_short_runs_are_safe_complete_and_their_metrics_agree(tmp_path_factory, scene):
    note(json.dumps(scene))
    sc = resolve(scene)
    sim = build(sc)
    res = sim.run()
    a = res.arrays
    lim = sim.robot.effort_limit
    assert res.completed, res.error
    assert np.all(np.isfinite(a["tau"])) and np.all(np.abs(a["tau"]) <= lim)
    out = write_run(tmp_path_factory.mktemp("run"), sc, res)
    assert all((out / f).is_file() for f in RUN_FILES)
    _, arrays, metrics = read_run(out)
    assert metrics["control_steps"] == len(arrays["t"]) == sim.steps
    for k in ("q", "v", "tau", "tau_o", "fallback", "stale", "obstacle_true",
              "obstacle_measured"):
        assert len(arrays[k]) == sim.steps, k
    again = json.loads(json.dumps(_recomputed(sim, arrays, metrics)))
    events = metrics.pop("fallback_events")
    assert len(events) == metrics["fallbacks"]
    assert [e["t"] for e in events] == metrics["fallback_start_s"]
    stale = metrics.pop("stale_events")
    assert sum(((e["until"] or metrics["sim_time_s"] + 0.002) - e["t"]) for e in stale) \
        == pytest.approx(metrics["stale_time_s"], abs=1e-9)
    for k in ("fallback_events", "stale_events", "rejected_measurements"):
        again.pop(k)
    for k, v in again.items():
        assert metrics[k] == v, k
