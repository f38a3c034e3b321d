"""The scan's foresight (``scan_foresight_s``): postures ranked against the obstacles
predicted at constant velocity, paths still held to the present clearances
(wholearm.self_motion.SelfMotionScan, docs/flow-design.md, section 3)."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.exceptions import ParameterError, ScenarioError
from wholearm.planar import PlanarArm
from wholearm.scenario import build, resolve
from wholearm.self_motion import SelfMotionScan

X = np.array([0.05, -0.30])
R = np.array([0.02])


@pytest.fixture(scope="module")
def arm(planar):
    return PlanarArm.from_robot(planar)


@pytest.fixture(scope="module")
def start(arm):
    """A posture on the reference's first elbow branch, and its elbow point."""
    sc = SelfMotionScan(arm, q_limit=2.618)
    Q, reached, _ = sc.scores(X, np.zeros((0, 3)), np.zeros(0))
    qs = Q[0][reached[0]]
    q = qs[len(qs) // 2]
    return q, arm.joint_origins(q)[2]


def _future_min(arm, q, c, v, horizon, n=60):
    """The true smallest clearance of posture q over [0, horizon] (constant velocity)."""
    taus = np.linspace(0.0, horizon, n)
    return float(min(arm.clearance(q[None], c + t * v, R).min() for t in taus))


def test_foresight_moves_before_an_approaching_obstacle_is_near(arm, start):
    """An obstacle 15 cm from the elbow coming at it at 0.15 m/s: seen as it is now it is
    beyond the scan's cap (nothing to do); seen 1.5 s ahead, the current posture is struck
    and the scan chooses a way along the self-motion whose posture stays clear."""
    q, elbow = start
    c = np.array([[elbow[0] + 0.15, elbow[1], 0.0]])
    v = np.array([[-0.15, 0.0, 0.0]])
    plain = SelfMotionScan(arm, q_limit=2.618)
    assert plain.scan(q, X, c, R).direction == 0
    assert plain.scan(q, X, c, R, v).direction == 0  # foresight off by default
    sc = SelfMotionScan(arm, q_limit=2.618, foresight_s=1.5)
    r = sc.scan(q, X, c, R, v)
    assert _future_min(arm, q, c, v, 1.5) < 0.0  # staying collides
    assert r.current < 0.0 + sc.foresight_slack * 1.5
    assert r.direction in (1, -1)
    assert r.score > r.current + sc.margin
    # the chosen posture: walk the sampled curve that way by the returned arc length
    Q, reached, _ = sc.scores(X, c, R)
    dq = Q - q
    dq -= 2 * np.pi * np.rint(dq / (2 * np.pi))
    dist = np.where(reached, np.abs(dq).max(axis=-1), np.inf)
    b0, i0 = np.unravel_index(int(np.argmin(dist)), dist.shape)
    nodes = sc._walk(int(b0), int(i0), r.direction, reached)
    steps = np.diff(Q[np.r_[b0, nodes[:, 0]], np.r_[i0, nodes[:, 1]]], axis=0)
    steps -= 2 * np.pi * np.rint(steps / (2 * np.pi))
    arc = np.cumsum(np.linalg.norm(steps, axis=1))
    k = int(np.argmin(np.abs(arc - r.distance)))
    target = Q[nodes[k, 0], nodes[k, 1]]
    assert _future_min(arm, target, c, v, 1.5) > 0.02  # truly clear over the horizon
    # and the path there keeps the present floor
    present = sc.scores(X, c, R)[2][nodes[: k + 1, 0], nodes[: k + 1, 1]]
    assert present.min() >= min(sc.floor, r.current) - 1e-12


def test_foresight_with_obstacles_at_rest_is_the_present_scan(arm, start):
    """With zero velocities every prediction is the present, which the slack only raises:
    the scan's answer is the plain one, exactly."""
    q, elbow = start
    c = np.array([[elbow[0] + 0.04, elbow[1], 0.0]])
    plain = SelfMotionScan(arm, q_limit=2.618).scan(q, X, c, R)
    seen = SelfMotionScan(arm, q_limit=2.618, foresight_s=2.0).scan(q, X, c, R,
                                                                    np.zeros((1, 3)))
    assert plain.direction in (1, -1)
    assert (seen.direction, seen.distance, seen.score, seen.current, seen.options) == \
        (plain.direction, plain.distance, plain.score, plain.current, plain.options)


@pytest.mark.parametrize("kw", [{"foresight_s": -1.0}, {"foresight_slack": float("nan")},
                                {"foresight_samples": 0}])
def test_bad_foresight_parameters_are_refused(arm, kw):
    with pytest.raises(ParameterError):
        SelfMotionScan(arm, **kw)


def test_the_foresight_option_is_checked():
    raw = {"duration": 0.1, "settle_s": 0.05,
           "master": {"waypoints": [[0.0, 0.05, -0.3], [0.1, 0.05, -0.3]]},
           "controller": {"avoidance": "gradient-flow",
                          "gradient_flow": {"scan_foresight_s": -0.5}}}
    with pytest.raises(ScenarioError, match="scan_foresight_s"):
        build(resolve(raw))
