"""A = df/dxi and B = df/dtau_o of the closed loop (13) against central finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.closed_loop import ClosedLoop
from wholearm.controller import PIDGains
from wholearm.robot import load_robot


def random_state(robot, rng, err=0.002):
    n, m = robot.n, robot.m
    q = rng.uniform(-1.5, 1.5, n)
    xi = np.concatenate([q, rng.uniform(-1, 1, n), rng.uniform(-0.01, 0.01, m)])
    x_ref = robot.tip_position(q) + rng.normal(0, err, m)
    return xi, x_ref, rng.normal(0, 0.05, m), rng.normal(0, 0.2, n)


def rel_err(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-12)


@pytest.mark.parametrize("spec", ["planar3r", "erd:panda"])
@pytest.mark.parametrize("gravity_compensation", [False, True])
def test_analytic_jacobians_match_finite_differences(spec, gravity_compensation, rng):
    robot = load_robot(spec, armature=1e-3)
    loop = ClosedLoop(robot, PIDGains.make([1000.0, 800.0, 900.0][: robot.m], 60.0, 50.0,
                                           robot.m), robot.effort_limit * 50,
                      gravity_compensation)
    for _ in range(5):
        xi, xr, xdr, to = random_state(robot, rng)
        lj = loop.jacobians_at(xi, to, xr, xdr)
        assert lj.unsaturated.all()
        A, B = loop.jacobians_fd(xi, to, xr, xdr)
        assert rel_err(lj.A, A) < 1e-6
        assert rel_err(lj.B, B) < 1e-6


def test_saturated_joints_pass_no_derivative(planar, rng):
    loop = ClosedLoop(planar, PIDGains.make(1000, 60, 50, 2), planar.effort_limit, True)
    seen = 0
    for _ in range(40):
        xi, xr, xdr, to = random_state(planar, rng, err=0.004)
        lj = loop.jacobians_at(xi, to, xr, xdr)
        if lj.unsaturated.all() or not lj.unsaturated.any():
            continue
        # Stay away from the kink |cmd| = limit where f is not differentiable.
        A, B = loop.jacobians_fd(xi, to, xr, xdr, h=1e-7)
        assert rel_err(lj.A, A) < 1e-6
        assert rel_err(lj.B, B) < 1e-6
        sat = ~lj.unsaturated
        assert np.all(lj.B[:, sat] == 0.0)
        assert not lj.integrating and np.all(lj.A[2 * 3 :] == 0.0)  # anti-windup row
        seen += 1
    assert seen >= 3


def test_jacobian_shapes_follow_the_task_dimension(panda):
    loop = ClosedLoop(panda, PIDGains.make(1000, 60, 50, 3), panda.effort_limit)
    assert loop.k == 2 * 7 + 3
    xi = np.zeros(loop.k)
    lj = loop.jacobians_at(xi, np.zeros(7), panda.tip_position(np.zeros(7)), np.zeros(3))
    assert lj.A.shape == (17, 17) and lj.B.shape == (17, 7)


def test_joint_damping_enters_a(planar, rng):
    loop = ClosedLoop(planar, PIDGains.make(1000, 60, 50, 2), planar.effort_limit * 50, True,
                      joint_damping=[0.3, 0.2, 0.1])
    for _ in range(3):
        xi, xr, xdr, to = random_state(planar, rng)
        lj = loop.jacobians_at(xi, to, xr, xdr)
        A, B = loop.jacobians_fd(xi, to, xr, xdr)
        assert rel_err(lj.A, A) < 1e-6 and rel_err(lj.B, B) < 1e-6
