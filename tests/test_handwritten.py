"""A held-out set written by hand, apart from the tuning: tests/scenarios/handwritten/.

Sixteen planar scenarios a new user would try (rectangles and other words, an obstacle that
stops a few centimetres from tests/scenarios/stop.toml's point, fast and creeping ones, two
at once, a pinch from both sides, circling both ways, a faulty camera and a worse one, the
arm starting on the mirrored elbow). Every one collides without avoidance, and the
feasibility oracle finds a way round each. The recommended preset was not tuned on them: it
must clear fifteen by the suite's success rule (README, "Running a suite"). The sixteenth,
fast-040, is lost: the obstacle rests for 10 s, 0.4 m from the arm, then dashes at 0.4 m/s.
The causal oracle (the arm held at its PID-only posture until 0.3 s after the obstacle sets
off) finds no way round, so it takes a posture chosen before the dash; the test checks
that label. (The null-space baseline clears it, from the posture its potential had
already moved the arm to: benchmarks/handwritten.py.)
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from wholearm.scenario import build, resolve

HERE = Path(__file__).parent / "scenarios" / "handwritten"
LOST = "fast-040"  # causally infeasible (see the module's text)
NAMES = sorted(p.stem for p in HERE.glob("*.toml"))
#: the suite's success rule (wholearm.suite.report): tracking after settle_s
TRACKING_RMS_M, TRACKING_MAX_M = 3e-3, 15e-3


def _raw(name: str, avoidance: str) -> dict:
    raw = tomllib.loads((HERE / f"{name}.toml").read_text())
    raw["controller"] = {**raw.get("controller", {}), "avoidance": avoidance}
    return raw


def test_the_set_is_the_one_described():
    assert len(NAMES) == 16 and LOST in NAMES


@pytest.mark.parametrize("name", [n for n in NAMES if n != LOST])
def test_the_recommended_preset_clears_the_handwritten_set(name):
    ref = build(resolve(_raw(name, "none"))).run().metrics
    assert ref["collided"], "a real test: it collides without avoidance"
    sim = build(resolve(_raw(name, "gradient-flow")))
    assert sim.avoidance.options["preset"] == "recommended"
    m = sim.run().metrics
    assert m["completed"] and m["finite"]
    assert not m["collided"], m["min_clearance_per_link_m"]
    assert m["min_clearance_m"] > 0.005, m["min_clearance_per_link_m"]
    assert m["tracking_rms_m"] <= TRACKING_RMS_M, m["tracking_rms_m"]
    assert m["tracking_max_m"] <= TRACKING_MAX_M, m["tracking_max_m"]
    assert m["joints_inside_limits"] and m["torques_inside_limits"]


def test_the_lost_one_needs_foresight():
    """fast-040: feasible for the oracle that knows the future, not for the causal one
    (which holds the PID-only posture until 0.3 s after the dash starts)."""
    from wholearm.suite import check

    raw = _raw(LOST, "none")
    assert check(raw).feasible
    causal = check(raw, start="causal")
    assert not causal.feasible and causal.min_clearance_m < 0.0
