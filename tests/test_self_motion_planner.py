"""The self-motion planner (wholearm.self_motion.SelfMotionPlanner), the velocity it asks
of the null-space damping, and the oracle's causal variant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wholearm.exceptions import ParameterError, ScenarioError
from wholearm.planar import PlanarArm
from wholearm.robot import load_robot
from wholearm.scenario import build, resolve
from wholearm.self_motion import SelfMotionPlanner
from wholearm.suite.oracle import check, nominal_run

X = np.array([0.05, -0.30])
R = np.array([0.02])


@pytest.fixture(scope="module")
def arm():
    return PlanarArm.from_robot(load_robot("planar3r"))


@pytest.fixture(scope="module")
def planner(arm):
    return SelfMotionPlanner(arm, q_limit=2.618)


@pytest.fixture(scope="module")
def start(arm, planner):
    """A posture on the reference's first elbow branch, and its elbow point."""
    Q, reached = arm.self_motion(X[None], planner.phi)
    qs = Q[0, 0][reached[0, 0]]
    q = qs[len(qs) // 2]
    return q, arm.joint_origins(q)[2]


def _approach(elbow, speed=0.15, dist=0.15):
    """An obstacle ``dist`` from the elbow on +x, coming at it at ``speed``."""
    c = np.array([[elbow[0] + dist, elbow[1], 0.0]])
    return c, np.array([[-speed, 0.0, 0.0]])


def _true_min(arm, planner, path, c, v):
    cs = c[None] + planner.times[: len(path), None, None] * v[None]
    return float(arm.clearance(path, cs, R).min())


def test_planned_postures_reach_the_reference_within_the_speed_bound(arm, planner, start):
    q, elbow = start
    c, v = _approach(elbow)
    p = planner.plan(q, X, c, v, R)
    assert p.path.shape == (planner.L, 3) and len(p.score) == planner.L
    assert np.abs(arm.joint_origins(p.path)[:, -1] - X).max() < 1e-9  # tip on x_ref
    steps = np.diff(p.path, axis=0)
    steps -= 2 * math.pi * np.rint(steps / (2 * math.pi))
    assert np.abs(steps).max() <= planner.step + 1e-9  # the joint speed bound
    assert np.abs(p.path[0] - q).max() <= 2 * planner.step  # it starts where the arm is
    assert np.all(np.abs(p.path) < 2.618)  # inside the limits it was given
    np.testing.assert_array_equal(p.target, p.path[planner.lead_layer])


def test_the_prediction_moves_the_arm_out_of_the_obstacles_way(arm, planner, start):
    """Planned against the obstacle's motion the path keeps clear of where it goes; planned
    against where it is now (as the scan does), the arm stays in its way."""
    q, elbow = start
    c, v = _approach(elbow)
    moving = planner.plan(q, X, c, v, R)
    static = planner.plan(q, X, c, 0 * v, R)
    assert _true_min(arm, planner, moving.path, c, v) > 0.01
    assert _true_min(arm, planner, static.path, c, v) < 0.0
    # the plan's own prediction is the true clearance here (constant velocity, held x_ref)
    assert moving.score.min() == pytest.approx(_true_min(arm, planner, moving.path, c, v),
                                               abs=1e-9)


def test_a_plan_through_given_positions_is_the_plan_of_their_prediction(arm, planner, start):
    """``plan_through`` searches against any obstacle path: given the constant-velocity
    prediction it is :meth:`plan`, bit for bit; given an obstacle that stops 4 cm short of
    the elbow (which the constant-velocity prediction sweeps through) it keeps clear of that
    obstacle with less joint travel than the plan against the sweep."""
    q, elbow = start
    c, v = _approach(elbow)
    cs = c[None] + planner.times[:, None, None] * v[None]
    a, b = planner.plan(q, X, c, v, R), planner.plan_through(q, X, cs, R)
    np.testing.assert_array_equal(a.path, b.path)
    np.testing.assert_array_equal(a.score, b.score)
    stop = c[0, 0] - (0.15 - 0.04 - R[0])  # the centre's x where it stops
    held = cs.copy()
    held[:, 0, 0] = np.maximum(cs[:, 0, 0], stop)
    p = planner.plan_through(q, X, held, R)
    assert float(arm.clearance(p.path, held[: len(p.path)], R).min()) > 0.01

    def travel(path):
        d = np.diff(path, axis=0)
        return float(np.abs(d - 2 * math.pi * np.rint(d / (2 * math.pi))).sum())

    assert travel(p.path) < travel(a.path)
    # a reference given per layer: held, it is the held reference's plan; moving, every
    # planned posture reaches its own layer's reference
    many = planner.plan_through(q, np.tile(X, (planner.L, 1)), cs, R)
    np.testing.assert_array_equal(many.path, b.path)
    np.testing.assert_allclose(many.score, b.score, rtol=0, atol=1e-15)
    xs = X + np.outer(planner.times, [-0.02, 0.01])
    moving = planner.plan_through(q, xs, cs, R)
    tips = arm.joint_origins(moving.path)[:, -1]
    assert np.abs(tips - xs[: len(tips)]).max() < 1e-9
    with pytest.raises(ParameterError):
        planner.plan_through(q, np.tile(X, (3, 1)), cs, R)


def _plan_value(planner, q, p):
    """What the planner's search maximizes, recomputed from a plan's path and scores."""
    node = planner.node_values(p.score)
    d = np.diff(np.vstack([q, p.path]), axis=0)
    d -= 2 * math.pi * np.rint(d / (2 * math.pi))
    return float(node.sum() - planner.per_rad * np.abs(d).max(axis=1).sum())


def test_branch_changes_happen_only_at_a_straight_elbow_and_never_cost(arm):
    """With ``branch_changes`` a path may cross to the other elbow branch, only where the
    elbow is within a step of straight (the oracle's rule); the search then has more ways,
    so its plan is worth at least the one-branch plan (the value recomputed from both
    paths), and here more: an obstacle at rest by the first elbow branch, which the other
    branch keeps farther from. Without the option the path keeps its branch.

    The reference is one whose grid holds a nearly straight elbow (0.006 rad), and the
    speed bound 4 rad/s: next to the straight elbow the grid's postures are 0.37 rad
    apart in q2 (the curve's square-root turn), more than a 0.1 s layer allows at 1.5
    rad/s, where no path passes the junction on this grid."""
    x = np.array([0.05, -0.34035])
    kw = dict(q_limit=2.618, horizon=2.0, spread=0.0, max_joint_speed=4.0)
    one = SelfMotionPlanner(arm, **kw)
    both = SelfMotionPlanner(arm, branch_changes=True, **kw)
    Q, reached = arm.self_motion(x[None], one.phi)
    e = arm.elbow(Q[0])
    assert np.abs(e[reached[0]]).min() < 0.01
    q = Q[0, 0, 69]  # on the first branch, 0.9 rad from straight
    assert reached[0, 0, 69] and arm.elbow(q) > 0.5
    cs = np.tile([[[-0.02, -0.1257, 0.0]]], (one.L, 1, 1))
    cs[:5] = [[10.0, 10.0, 0.0]]  # it appears after 0.4 s
    R3 = np.array([0.03])
    a, b = one.plan_through(q, x, cs, R3), both.plan_through(q, x, cs, R3)
    ea, eb = arm.elbow(a.path), arm.elbow(b.path)
    assert np.all(ea > 0)  # one branch: the elbow's sign never changes
    crossed = np.nonzero(np.sign(eb[1:]) != np.sign(eb[:-1]))[0]
    assert len(crossed) == 1 and eb[-1] < 0  # the other plan crosses, once
    assert min(abs(eb[crossed[0]]), abs(eb[crossed[0] + 1])) <= both.step
    assert _plan_value(both, q, b) > _plan_value(one, q, a)
    assert b.score[-1] > a.score[-1] + 0.02  # 77 against 44 mm


def test_the_plan_stays_put_when_nothing_is_near(arm, planner, start):
    q, _ = start
    p = planner.plan(q, X, np.array([[1.0, 1.0, 0.0]]), np.zeros((1, 3)), R)
    assert np.abs(p.target - q).max() <= planner.step  # the nearest grid posture
    assert np.abs(np.diff(p.path, axis=0)).max() < 1e-12  # no motion planned


@pytest.mark.parametrize("kw", [{"samples": 4}, {"horizon": 0.0}, {"layer_dt": -0.1},
                                {"max_joint_speed": math.nan}, {"lead": -1.0},
                                {"cap": 0.0}, {"per_rad": -1.0}])
def test_bad_planner_options_are_refused(arm, kw):
    with pytest.raises(ParameterError):
        SelfMotionPlanner(arm, **kw)


NEAR = {
    "duration": 1.5, "settle_s": 0.5,
    "master": {"waypoints": [[0.0, 0.25, -0.26], [1.5, 0.22, -0.28]]},
    "obstacle": [{"radius": 0.02, "start": [0.05, -0.12], "velocity": [0.0, -0.1]}],
    "controller": {"avoidance": "gradient-flow",
                   "gradient_flow": {"self_motion_mode": "plan", "start_s": 0.2,
                                     "self_motion_drive": "damping"}},
}


def test_the_damping_tracks_the_plans_velocity_in_the_null_space_only():
    """With a plan the command is tau_o - b M N (v - v_ref): v_ref lies in ker J and points
    toward the plan's target, and the torque it adds does not accelerate the tip."""
    sim = build(resolve(NEAR))
    sim.run()
    flow = sim.avoidance
    term = flow.drive
    assert term is not None and term.plan is not None and term.scans > 5
    assert term.sign != 0.0  # the obstacle is on its way: the last plan moves the arm
    robot = sim.robot
    q = term.q_scan  # where the last plan started
    kin = robot.kinematics(q, np.zeros(robot.n))
    vref = term.velocity_reference(kin)
    assert np.abs(kin.J @ vref).max() < 1e-9 * max(1.0, np.abs(vref).max())
    d = term.plan.target - q
    assert float(vref @ d) > 0.0  # toward the target
    assert np.linalg.norm(vref) <= term.drive_speed + 1e-12
    D = flow.null_space_damping_matrix(kin)
    import pinocchio as pin

    M = pin.crba(robot.model, robot.data, q)
    M = np.triu(M) + np.triu(M, 1).T
    assert np.abs(kin.J @ np.linalg.solve(M, D @ vref)).max() < 1e-9


def test_plan_mode_options_are_checked():
    raw = {**NEAR, "controller": {"avoidance": "gradient-flow",
                                  "gradient_flow": {"self_motion_mode": "foresee"}}}
    with pytest.raises(ScenarioError, match="self_motion_mode"):
        build(resolve(raw))
    raw = {**NEAR, "controller": {"avoidance": "gradient-flow",
                                  "gradient_flow": {"plan_horizon_s": -1.0}}}
    with pytest.raises(ScenarioError, match="plan"):
        build(resolve(raw))


def _meca(duration, obstacles):
    return {"name": "t", "duration": duration, "robot": {"model": "planar3r", "armature": 1e-3},
            "master": {"text": "meca"}, "obstacle": obstacles}


def test_the_causal_oracle_needs_the_arm_to_wait_for_the_obstacle_to_move():
    """An obstacle at rest 30 cm below link 1 that sets off at 0.4 m/s and stops across
    the link's PID-only posture: the plain oracle moves the arm out of the way beforehand
    (it knows the future) and clears it; the causal one holds the PID-only posture until
    the obstacle has moved for reaction_s, and cannot. (At 25 cm the obstacle at rest is
    within 10 mm of the arm's start posture before settling, which the oracle refuses.)"""
    nom = nominal_run(resolve(_meca(12.0, [])))
    arm = PlanarArm.from_robot(load_robot("planar3r"))
    o = arm.joint_origins(nom.q[int(np.searchsorted(nom.t, 8.0))])
    mid = 0.5 * (o[1] + o[2])
    speed, dist = 0.4, 0.30
    t0 = 8.0 - dist / speed
    sc = _meca(12.0, [{"radius": 0.02, "start": [mid[0], mid[1] - dist],
                       "velocity": [0.0, speed], "t0": t0, "t1": t0 + (dist - 0.03) / speed}])
    plain = check(sc, nom)
    causal = check(sc, nom, start="causal")
    assert plain.feasible and plain.min_clearance_m > 0.02
    assert not causal.feasible and causal.min_clearance_m < plain.min_clearance_m - 0.02
    # until t0 + reaction_s the causal path is the PID-only posture (within the one-step
    # slack the oracle allows around it: 2 rad/s x 40 ms)
    kk = causal.t < t0 + 0.3 - 1e-9
    kn = np.clip(np.searchsorted(nom.t, causal.t[kk] - 1e-9), 0, len(nom.t) - 1)
    assert kk.sum() > 10 and np.abs(causal.q[kk] - nom.q[kn]).max() <= 2 * 0.08 + 1e-9
    # and with no reaction time to wait, the arm may move as soon as the obstacle does
    assert check(sc, nom, start="causal", reaction_s=0.0).min_clearance_m >= \
        causal.min_clearance_m
    with pytest.raises(ParameterError):
        check(sc, nom, start="causal", reaction_s=-1.0)


def test_the_drive_slows_to_a_stop_at_a_joint_limit():
    """The drive's velocity is scaled down over the last LIMIT_ZONE before the limit of a
    joint it moves toward it, to zero at the limit: it never pushes a joint out."""
    sim = build(resolve(NEAR))
    sim.run()
    term = sim.avoidance.drive
    robot = sim.robot
    q = term.q_scan.copy()
    kin = robot.kinematics(q, np.zeros(robot.n))
    sc = term.scanner
    lower, upper = sc.lower.copy(), sc.upper.copy()
    try:
        sc.lower, sc.upper = np.full(3, -10.0), np.full(3, 10.0)  # far: no scaling
        free = term.velocity_reference(kin)
        assert np.linalg.norm(free) > 0
        j = int(np.argmax(np.abs(free)))  # the joint the drive moves most
        for room in (0.6, 0.3, 0.15, 0.0):
            sc.lower, sc.upper = np.full(3, -10.0), np.full(3, 10.0)
            if free[j] > 0:
                sc.upper[j] = q[j] + room
            else:
                sc.lower[j] = q[j] - room
            v = term.velocity_reference(kin)
            np.testing.assert_allclose(v, free * min(1.0, room / term.LIMIT_ZONE),
                                       rtol=1e-12, atol=1e-15)
        # a joint the drive moves away from its limit does not slow it
        sc.lower, sc.upper = np.full(3, -10.0), np.full(3, 10.0)
        if free[j] > 0:
            sc.lower[j] = q[j]
        else:
            sc.upper[j] = q[j]
        np.testing.assert_allclose(term.velocity_reference(kin), free, rtol=1e-12)
    finally:
        sc.lower, sc.upper = lower, upper
