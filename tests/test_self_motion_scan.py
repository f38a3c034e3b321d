"""The self-motion scan spread over control steps (wholearm.self_motion.ScanJob).

A scan done in parts must give the whole scan's result for the same inputs, exactly; the
term that uses it (SelfMotionTerm with ``chunks`` > 0) takes that decision
``2 chunks + 3`` steps after the scan's start, measured from the posture of the start, and holds the
previous one until then.
"""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.exceptions import ParameterError
from wholearm.objective import ObjectiveContext, SelfMotionTerm
from wholearm.planar import PlanarArm
from wholearm.self_motion import DECISION_PARTS, ScanResult, SelfMotionScan


def near_states(robot, count: int, seed: int):
    """Postures with obstacles placed near a link, so that most scans choose a way."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = rng.uniform(-2.0, 2.0, 3)
        pts = robot.link_points(q)
        K = int(rng.integers(1, 3))
        o = np.array([pts[rng.integers(1, 4)] + np.r_[rng.normal(0, 0.05, 2), 0.0]
                      for _ in range(K)])
        yield q, pts[-1][:2], o, rng.uniform(0.01, 0.03, K)


def same(a: ScanResult, b: ScanResult) -> bool:
    return (a.direction == b.direction and a.distance == b.distance and a.score == b.score
            and a.current == b.current and np.array_equal(a.tangent, b.tangent)
            and a.options == b.options)


@pytest.mark.parametrize("chunks", [1, 3, 8, 47, 360])
def test_a_scan_in_parts_is_the_whole_scan_exactly(planar, chunks):
    sc = SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618)
    chose = 0
    for q, x, o, r in near_states(planar, 60, seed=chunks):
        whole = sc.scan(q, x, o, r)
        job = sc.start(q, x, o, r, chunks)
        steps = 1
        while not job.step():
            steps += 1
        assert same(job.result, whole)
        # chunks slices, then the decision's parts (one when the arm is clear already)
        assert job.parts == 2 * chunks + DECISION_PARTS
        assert steps in (job.parts - 2, job.parts)  # two fewer when the walk is not needed
        assert steps == job.parts or not whole.options
        chose += whole.direction != 0
    assert chose > 10  # the states exercise the walk and the choice, not only "stay"


def test_the_job_copies_its_inputs(planar):
    sc = SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618)
    q, x, o, r = next(near_states(planar, 1, seed=4))
    whole = sc.scan(q, x, o, r)
    job = sc.start(q, x, o, r, 8)
    job.step()
    q[:] = 0.0  # the caller's buffers change during the period
    o[:] += 0.3
    assert same(job.finish(), whole)


def test_chunks_out_of_range_are_refused(planar):
    sc = SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618)
    q, x, o, r = next(near_states(planar, 1, seed=5))
    for bad in (0, 361):
        with pytest.raises(ParameterError) as err:
            sc.start(q, x, o, r, bad)
        assert err.value.parameter == "chunks"
    with pytest.raises(ParameterError, match=r"self-motion chunks must be an integer in "
                                             r"\[0, 360\], got 2.5"):
        SelfMotionTerm(planar, 0.5, chunks=2.5)


def test_the_term_decides_2_chunks_plus_3_steps_after_the_start(planar):
    """Two terms see the same steps: one scans at once (chunks = 0), one in 4 slices.
    The spread one keeps its previous decision for 11 steps, then takes the immediate
    one's decision of the start, from the start's posture; across periods, with the
    hysteresis of ScanResult.choose, the two stay the same once each decision is in."""
    dt, period, chunks = 0.002, 0.1, 4
    last = 2 * chunks + DECISION_PARTS - 1  # steps from the start to the decision
    at_once = SelfMotionTerm(planar, 0.5, period, q_limit=2.618, chunks=0)
    spread = SelfMotionTerm(planar, 0.5, period, q_limit=2.618, chunks=chunks)
    states = list(near_states(planar, 12, seed=11))
    decided = 0
    k = 0
    start, q_start, scans = -1, None, 0
    for q0, x, o, r in states:  # one state per period, moved a little at each step
        for j in range(round(period / dt)):
            q = q0 + 1e-3 * j
            ctx = ObjectiveContext(planar, planar.kinematics(q, np.zeros(3)), x, o, r)
            before = (spread.sign, spread.dist, spread.q_scan.copy())
            at_once.update(ctx, k * dt)
            spread.update(ctx, k * dt)
            if spread.scans > scans:  # a scan started at this step (k dt crossed a period)
                scans, start, q_start = spread.scans, k, q.copy()
            s = k - start  # steps since the scan's start
            if spread.job is not None:  # the scan is under way: the last decision holds
                assert 0 <= s < last
                assert (spread.sign, spread.dist) == before[:2]
                assert np.array_equal(spread.q_scan, before[2])
            elif last - 2 <= s <= last:  # just decided (two steps earlier when the arm
                # was clear and the walk was not needed)
                assert (spread.sign, spread.dist) == (at_once.sign, at_once.dist)
                assert np.array_equal(spread.q_scan, q_start)
                assert np.array_equal(at_once.q_scan, q_start)
                decided += s == last and at_once.sign != 0
            else:
                assert s > last
            k += 1
    assert spread.scans == at_once.scans >= len(states) - 1
    assert decided > 2


@pytest.mark.parametrize("chunks", [1, 8])
def test_a_foreseeing_scan_in_parts_is_the_whole_scan_exactly(planar, chunks):
    """With foresight (obstacle velocities given) each slice adds a step for its predicted
    scores, and the result is still the whole scan's, bit for bit."""
    sc = SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618, foresight_s=1.0)
    rng = np.random.default_rng(11)
    differs = 0
    for q, x, o, r in near_states(planar, 40, seed=20 + chunks):
        vel = np.c_[rng.normal(0.0, 0.1, (len(r), 2)), np.zeros(len(r))]
        whole = sc.scan(q, x, o, r, vel)
        job = sc.start(q, x, o, r, chunks, vel)
        steps = 1
        while not job.step():
            steps += 1
        assert same(job.result, whole)
        assert job.parts == 3 * chunks + DECISION_PARTS
        assert steps in (job.parts - 2, job.parts)
        differs += not same(whole, sc.scan(q, x, o, r))
    assert differs > 5  # the velocities change the answer in these states


@pytest.mark.parametrize("chunks,foresee", [(1, True), (8, True), (8, False)])
def test_a_scan_along_the_reference_in_parts_is_the_whole_scan_exactly(planar, chunks,
                                                                       foresee):
    """With the reference's foresight (``reference_s``, a reference velocity given) each
    slice adds a step for its scores along the task, with or without the obstacles'
    foresight, and the result is still the whole scan's, bit for bit."""
    sc = SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618,
                        foresight_s=1.0 if foresee else 0.0, reference_s=0.5)
    rng = np.random.default_rng(5)
    differs = 0
    for q, x, o, r in near_states(planar, 40, seed=40 + chunks):
        vel = np.c_[rng.normal(0.0, 0.1, (len(r), 2)), np.zeros(len(r))] if foresee else None
        xd = rng.normal(0.0, 0.1, 2)
        whole = sc.scan(q, x, o, r, vel, xd)
        job = sc.start(q, x, o, r, chunks, vel, xd)
        steps = 1
        while not job.step():
            steps += 1
        assert same(job.result, whole)
        assert job.parts == (3 + foresee) * chunks + DECISION_PARTS
        assert steps in (job.parts - 2, job.parts)
        differs += not same(whole, sc.scan(q, x, o, r, vel))
        # with the reference at rest it scores the present postures against the same
        # predictions once more: no posture ranks higher than without it
        still = sc.scan(q, x, o, r, vel, np.zeros(2))
        assert still.current <= sc.scan(q, x, o, r, vel).current + 1e-15
    assert differs > 5  # the reference's motion changes the answer in these states


def test_the_reference_scores_are_the_postures_scores_where_the_task_carries_them(planar):
    """reference_scores at one instant is the present scan's score of the same phi at the
    extrapolated reference, plus the slack; out of reach there it does not count."""
    arm = PlanarArm.from_robot(planar)
    sc = SelfMotionScan(arm, q_limit=2.618, reference_s=0.4, foresight_samples=1,
                        foresight_slack=0.02)
    q, x, o, r = next(near_states(planar, 1, seed=3))
    xd = np.array([0.05, -0.1])
    F = sc.reference_scores(x, xd, sc.phi, o, None, r)
    _, reached, V = sc.scores(x + 0.4 * xd, o, r)
    np.testing.assert_array_equal(F[reached], np.minimum(V[reached] + 0.02 * 0.4, sc.cap))
    assert (~reached).any() and (F[~reached] == sc.cap).all()  # no constraint from there
    far = sc.reference_scores(x, np.array([10.0, 0.0]), sc.phi, o, None, r)
    assert (far == sc.cap).all()  # the reference leaves the workspace: nothing known
    with pytest.raises(ParameterError, match="reference_s"):
        SelfMotionScan(arm, reference_s=-1.0)
    with pytest.raises(ParameterError, match="timed"):
        SelfMotionScan(arm, reference_s=0.5, foresight_s=1.0, arrival_speed=1.5)


def test_a_scan_with_room_in_parts_is_the_whole_scan_exactly(planar):
    """``room`` erodes the ranking scores in the decision, after the slices: the scan in
    parts gives the whole scan's result, with foresight too, and the room changes it."""
    sc = SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618, foresight_s=1.0,
                        room=0.3)
    plain = SelfMotionScan(PlanarArm.from_robot(planar), q_limit=2.618, foresight_s=1.0)
    rng = np.random.default_rng(12)
    differs = 0
    for q, x, o, r in near_states(planar, 40, seed=31):
        vel = np.c_[rng.normal(0.0, 0.1, (len(r), 2)), np.zeros(len(r))]
        whole = sc.scan(q, x, o, r, vel)
        assert same(sc.start(q, x, o, r, 8, vel).finish(), whole)
        differs += not same(whole, plain.scan(q, x, o, r, vel))
    assert differs > 5
