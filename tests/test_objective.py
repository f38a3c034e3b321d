"""Terms of (20): each gradient against finite differences; the flow (10) and Theorem 1."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.avoidance.gradient_flow import GradientFlow
from wholearm.exceptions import ScenarioError
from wholearm.objective import (
    JointLimitBarrier,
    ObjectiveContext,
    TrackingTerm,
    obstacle_term,
)


def context(robot, q, x_ref, obstacles, radii):
    kin = robot.kinematics(q.copy(), np.zeros(robot.n))
    return ObjectiveContext(robot, kin, x_ref, np.asarray(obstacles, float),
                            np.asarray(radii, float))


def fd_grad(robot, term, q, x_ref, obstacles, radii, h=1e-7):
    g = np.zeros(robot.n)
    for j in range(robot.n):
        d = np.zeros(robot.n)
        d[j] = h
        vp = term.evaluate(context(robot, q + d, x_ref, obstacles, radii)).value
        vm = term.evaluate(context(robot, q - d, x_ref, obstacles, radii)).value
        g[j] = (vp - vm) / (2 * h)
    return g


def check(robot, term, q, x_ref, obs, radii, tol=1e-6):
    tv = term.evaluate(context(robot, q, x_ref, obs, radii))
    fd = fd_grad(robot, term, q, x_ref, obs, radii)
    assert np.max(np.abs(tv.grad[: robot.n] - fd)) <= tol * max(1.0, np.max(np.abs(fd)))
    assert np.all(tv.grad[robot.n :] == 0.0)  # no v or q_I dependence
    if tv.parts is not None:
        assert np.allclose(tv.parts.sum(axis=0), tv.grad)
    return tv


def test_tracking_term(planar, rng):
    term = TrackingTerm(3.0)
    for _ in range(5):
        q = rng.uniform(-2, 2, 3)
        xr = planar.tip_position(q) + rng.normal(0, 0.01, 2)
        tv = check(planar, term, q, xr, np.zeros((0, 3)), [])
        e = xr - planar.tip_position(q)
        assert np.isclose(tv.value, 1.5 * e @ e)


@pytest.mark.parametrize(("distance", "form"), [("link-ends", "linear"),
                                               ("whole-arm", "linear"),
                                               ("whole-arm", "squared")])
def test_obstacle_term(planar, rng, distance, form):
    term = obstacle_term(planar, alpha=[0.002, 0.003, 0.001], rho=[0.001, 0.002, 0.003],
                        distance=distance, whole_arm_form=form)
    n_checked = 0
    while n_checked < 6:
        q = rng.uniform(-1.5, 1.5, 3)
        obs = np.array([[rng.uniform(-0.3, 0.3), rng.uniform(-0.45, 0.0), 0.0],
                        [rng.uniform(-0.3, 0.3), rng.uniform(-0.45, 0.0), 0.0]])
        radii = [0.02, 0.03]
        tv = term.evaluate(context(planar, q, np.zeros(2), obs, radii))
        if distance == "whole-arm" and abs(tv.info["clearance_min"]) < 1e-3:
            continue  # stay off the contact kink
        check(planar, term, q, np.zeros(2), obs, radii)
        n_checked += 1


def test_link_ends_distance_is_18(planar):
    term = obstacle_term(planar, 0.002, 0.001, "link-ends")
    q = np.zeros(3)
    obs = np.array([[0.1, -0.305, 0.0]])
    e, _, _ = term.distances(context(planar, q, np.zeros(2), obs, [0.02]))
    assert np.allclose(e[0], [0.1**2 + 0.13**2, 0.1**2, 0.1**2 + 0.147**2])


def test_whole_arm_sees_the_middle_of_a_link(planar):
    """Paper note 12: an obstacle at the middle of link 2 is far from every link end."""
    q = np.zeros(3)
    obs = np.array([[0.05, -0.24, 0.0]])  # 50 mm beside the middle of link 2
    ctx = context(planar, q, np.zeros(2), obs, [0.02])
    _, _, c_ends = obstacle_term(planar, 0.002, 0.001, "link-ends").distances(ctx)
    _, _, c_arm = obstacle_term(planar, 0.002, 0.001, "whole-arm").distances(ctx)
    assert np.isclose(c_arm[0, 1], 0.05 - 0.0125 - 0.02, atol=1e-9)  # surface to surface
    assert c_ends[0, 1] > 0.05


def test_whole_arm_keeps_pushing_inside_the_link(planar):
    term = obstacle_term(planar, 0.05, 0.08, "whole-arm")
    q = np.zeros(3)
    obs = np.array([[0.02, -0.24, 0.0]])  # penetrates link 2 by 12.5 mm
    tv = check(planar, term, q, np.zeros(2), obs, [0.02])
    assert tv.info["clearance_min"] < 0
    assert np.isfinite(tv.value) and np.linalg.norm(tv.grad) > 0


def test_barrier(planar, rng):
    term = JointLimitBarrier(3, mu=[0.01, 0.02, 0.03], q_star=2.618)
    for _ in range(5):
        q = rng.uniform(-2.5, 2.5, 3)
        tv = check(planar, term, q, np.zeros(2), np.zeros((0, 3)), [])
        assert tv.value > 0
    # Sign check of (21) (paper note 14): the gradient points away from the nearer limit.
    tv = term.evaluate(context(planar, np.array([2.0, -2.0, 0.0]), np.zeros(2),
                                np.zeros((0, 3)), []))
    assert tv.grad[0] > 0 and tv.grad[1] < 0 and tv.grad[2] == 0


def test_paper_gradient_is_decoupled_full_is_not(planar):
    S = np.random.default_rng(3).normal(size=(8, 3))
    q = np.array([0.3, 0.8, 0.6])
    ctx = context(planar, q, planar.tip_position(q), np.array([[-0.05, -0.2, 0.0]]), [0.02])
    flows = {}
    for mode in ("paper", "full"):
        gf = GradientFlow(3, preset="paper", gradient=mode)
        gf.reset(planar, _controller(planar), 0.002)
        flows[mode], _ = gf.gradient(ctx, S)
    tv = gf.track.evaluate(ctx)
    ov = gf.obst.evaluate(ctx)
    bv = gf.barrier.evaluate(ctx)
    full = (tv.grad + ov.grad + bv.grad) @ S
    bparts = np.zeros((3, 8))  # joint j's barrier depends on q_j only
    bparts[np.arange(3), np.arange(3)] = bv.grad[:3]
    paper = np.array([(tv.grad + ov.parts[j] + bparts[j]) @ S[:, j] for j in range(3)])
    assert np.allclose(flows["full"], full)
    assert np.allclose(flows["paper"], paper)
    assert not np.allclose(full, paper)


def _controller(robot):
    from wholearm.controller import CartesianPID, PIDGains, SlaveController

    return SlaveController(CartesianPID(PIDGains.make(1000, 60, 50, 2)), robot.effort_limit,
                           True, robot)


def test_theorem_1_objective_non_increasing_with_frozen_state(planar):
    """(15)-(17): along tau_o' = -gamma grad^T the objective does not increase.

    The state is frozen at xi0; the sensitivity S predicts xi(tau_o) = xi0 + S (tau_o -
    tau_o0) (what (14) linearizes). With I evaluated at the predicted state and a small
    step, I must decrease monotonically (dI/dt = -grad gamma grad^T <= 0).
    """
    from wholearm.closed_loop import ClosedLoop
    from wholearm.sensitivity import SensitivitySystem

    q0 = np.array([-0.6, 0.95, 1.1])
    xr = planar.tip_position(q0) + np.array([0.002, -0.001])
    obs = np.array([[-0.11, -0.2, 0.0]])
    gf = GradientFlow(3, preset="recommended")
    gf.reset(planar, _controller(planar), 0.002)
    loop = ClosedLoop(planar, _controller(planar))
    xi0 = np.concatenate([q0, np.zeros(5)])
    lj = loop.jacobians_at(xi0, np.zeros(3), xr, np.zeros(2))
    sens = SensitivitySystem(8, 3, forgetting=2.0)
    for _ in range(500):
        S = sens.step(lj.A, lj.B, 0.002)
    tau = np.zeros(3)
    values = []
    for _ in range(200):
        q = q0 + S[:3] @ tau
        ctx = context(planar, q, xr, obs, [0.02])
        g, value = gf.gradient(ctx, S)
        values.append(value)
        tau = tau - 1e-4 * g
    values = np.array(values)
    assert np.all(np.diff(values) <= 1e-15)
    assert values[-1] < values[0] - 1e-6


def test_bad_gradient_flow_options():
    options = GradientFlow.option_table
    with pytest.raises(ScenarioError, match="choices: paper, gradient, recommended"):
        options.from_table({"preset": "fast"}, "controller.gradient_flow")
    with pytest.raises(ScenarioError, match="valid keys"):
        options.from_table({"gama": 1.0}, "controller.gradient_flow")
    with pytest.raises(ScenarioError, match="positive"):
        options.from_table({"rho": 0.0}, "controller.gradient_flow")
    with pytest.raises(ScenarioError, match="link-ends, whole-arm"):
        options.from_table({"distance": "mesh"}, "controller.gradient_flow")
    paper = options.from_table({"preset": "paper"}, "k").to_dict()
    assert (paper["gamma"], paper["alpha"], paper["rho"], paper["mu"], paper["q_star"]) == \
        (0.1, 0.002, 0.001, 0.01, 2.618)


def test_barrier_with_asymmetric_limits(panda, rng):
    lo, hi = panda.lower, panda.upper
    term = JointLimitBarrier(panda.n, 0.01, (hi - lo) / 2, (hi + lo) / 2)
    for _ in range(3):
        q = lo + (hi - lo) * rng.uniform(0.1, 0.9, panda.n)
        tv = check(panda, term, q, panda.tip_position(q), np.zeros((0, 3)), [])
        assert tv.value > 0
    # Smallest at the middle of each range, where the gradient vanishes.
    mid = (hi + lo) / 2
    g = term.evaluate(context(panda, mid, panda.tip_position(mid), np.zeros((0, 3)), [])).grad
    assert np.allclose(g, 0.0)
