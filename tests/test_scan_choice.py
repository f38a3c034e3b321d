"""Two options of the self-motion scan's choice.

* ``joint_floor`` (``scan_joint_floor``): a path the scan chooses keeps every joint at
  least ``min(current margin, joint_floor)`` from its limit. Without it a path may pass
  ``floor / rad_to_m`` (0.08 rad) from a limit; while the arm travels such a path the
  reference moves, the curve's fold deepens, and the joint leaves its range.
* ``urgency`` (``scan_urgency``): the stay bias (margin, travel cost) shrinks as the arm
  nears an obstacle.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from wholearm.exceptions import ParameterError
from wholearm.planar import PlanarArm
from wholearm.self_motion import SelfMotionScan


def near_states(robot, count: int, seed: int):
    """Postures, many of them near a joint limit, with an obstacle near a link."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = rng.uniform(-2.5, 2.5, 3)
        pts = robot.link_points(q)
        o = np.array([pts[rng.integers(1, 4)] + np.r_[rng.normal(0, 0.05, 2), 0.0]])
        yield q, pts[-1][:2], o, rng.uniform(0.01, 0.03, 1)


def path_margins(sc: SelfMotionScan, q, x, o, r, direction: int, distance: float):
    """Joint margins [rad] of the grid postures the scan's path passes to go
    ``distance`` along ``direction`` from q (the walk of the scan, rebuilt)."""
    Q, reached, _ = sc.scores(x, o, r)
    dq = Q - q
    dq -= 2 * math.pi * np.rint(dq / (2 * math.pi))
    dist = np.where(reached, np.abs(dq).max(axis=-1), np.inf)
    b0, i0 = np.unravel_index(int(np.argmin(dist)), dist.shape)
    nodes = sc._walk(int(b0), int(i0), direction, reached)
    bb, ii = nodes.T
    steps = np.diff(Q[np.r_[b0, bb], np.r_[i0, ii]], axis=0)
    steps -= 2 * math.pi * np.rint(steps / (2 * math.pi))
    arc = np.cumsum(np.linalg.norm(steps, axis=1))
    P = Q[bb, ii][arc <= distance + 1e-12]
    return np.minimum(P - sc.lower, sc.upper - P).min(axis=-1)


def test_a_chosen_path_keeps_the_joint_floor(planar):
    arm = PlanarArm.from_robot(planar)
    plain = SelfMotionScan(arm, q_limit=2.618)
    floored = SelfMotionScan(arm, q_limit=2.618, joint_floor=0.5)
    checked = changed = 0
    for q, x, o, r in near_states(planar, 300, seed=5):
        res = floored.scan(q, x, o, r)
        base = plain.scan(q, x, o, r)
        changed += (res.direction, res.distance) != (base.direction, base.distance)
        if res.direction == 0:
            continue
        now = float(np.minimum(q - floored.lower, floored.upper - q).min())
        m = path_margins(floored, q, x, o, r, res.direction, res.distance)
        # the path's grid postures keep the floor (the start's own node may sit a grid step
        # nearer the limit than q itself)
        assert m[1:].min() >= min(now, 0.5) - 1e-12
        checked += 1
    assert checked > 30
    # and without the floor some chosen paths pass nearer than 0.5 rad: the floor matters
    assert changed > 5


def test_paths_that_dip_below_the_floor_are_cut(planar):
    """Among the states where the plain scan's path passes within 0.2 rad of a limit, the
    floored scan's path never does (unless the arm is already that near)."""
    arm = PlanarArm.from_robot(planar)
    plain = SelfMotionScan(arm, q_limit=2.618)
    floored = SelfMotionScan(arm, q_limit=2.618, joint_floor=0.5)
    dipping = 0
    for q, x, o, r in near_states(planar, 300, seed=6):
        base = plain.scan(q, x, o, r)
        now = float(np.minimum(q - plain.lower, plain.upper - q).min())
        if base.direction == 0 or now < 0.5:
            continue
        if path_margins(plain, q, x, o, r, base.direction, base.distance)[1:].min() > 0.2:
            continue
        dipping += 1
        res = floored.scan(q, x, o, r)
        if res.direction:
            assert path_margins(floored, q, x, o, r, res.direction,
                                res.distance)[1:].min() >= 0.5 - 1e-12
    assert dipping > 3


def test_the_floor_changes_nothing_far_from_the_limits(planar):
    """A floor below what the score's own floor keeps (0.08 rad) leaves the scan as it
    was, bit for bit, for an arm clear of the obstacles (in contact, the score's floor is
    the negative score of now, which no longer bounds the joint margin)."""
    arm = PlanarArm.from_robot(planar)
    plain = SelfMotionScan(arm, q_limit=2.618)
    floored = SelfMotionScan(arm, q_limit=2.618, joint_floor=1e-9)
    compared = 0
    for q, x, o, r in near_states(planar, 100, seed=7):
        a, b = plain.scan(q, x, o, r), floored.scan(q, x, o, r)
        if a.current <= 0:
            continue
        compared += 1
        assert (a.direction, a.distance, a.score, a.options) == \
            (b.direction, b.distance, b.score, b.options)
    assert compared > 30


def test_a_floored_scan_in_parts_is_the_whole_scan(planar):
    sc = SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618, joint_floor=0.5)
    for q, x, o, r in near_states(planar, 30, seed=8):
        whole = sc.scan(q, x, o, r)
        job = sc.start(q, x, o, r, 8)
        while not job.step():
            pass
        assert (job.result.direction, job.result.distance, job.result.options) == \
            (whole.direction, whole.distance, whole.options)


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf])
def test_a_bad_joint_floor_is_refused(planar, bad):
    with pytest.raises(ParameterError, match="joint_floor"):
        SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618, joint_floor=bad)


# -- urgency: the stay bias shrinks near an obstacle ---------------------------------------
def test_urgency_scales_the_stay_bias_by_the_current_score(planar):
    """With urgency u the scan's margin and travel cost are scaled by
    ``max(1 - u, min(1, score / cap))``: a scan that goes somewhere without urgency goes
    somewhere with it (its best way gains no less and needs less), and near an obstacle
    some scans that stayed now go."""
    arm = PlanarArm.from_robot(planar)
    plain = SelfMotionScan(arm, q_limit=2.618)
    urgent = SelfMotionScan(arm, q_limit=2.618, urgency=0.75)
    more = 0
    for q, x, o, r in near_states(planar, 300, seed=9):
        a, b = plain.scan(q, x, o, r), urgent.scan(q, x, o, r)
        assert a.bias == 1.0
        if b.options:  # the walk ran: the bias follows the current score
            assert b.bias == pytest.approx(max(0.25, min(1.0, b.current / urgent.cap)))
        if a.direction:
            assert b.direction
        more += b.direction != 0 and a.direction == 0
    assert more > 5


def test_a_bad_urgency_is_refused(planar):
    for bad in (-0.1, 1.5, math.nan):
        with pytest.raises(ParameterError, match="urgency"):
            SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618, urgency=bad)
