"""A = df/dxi and B = df/dtau_o of the closed loop (13) against central finite differences.

Each block of A and B is compared against its own scale (``block_errors``), on random states
of the planar arm and of the 7-DOF Panda, saturated ones included.
"""

from __future__ import annotations

import re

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


def block_errors(A, B, A_ref, B_ref, n: int) -> dict[str, float]:
    """Error of each block of A and B, relative to that block's own largest reference entry.

    The blocks are A's (q, v, q_I) rows x (q, v, q_I) columns, and B's (q, v, q_I) rows.
    The entries of A span eight orders of magnitude (the v rows reach 1e4, the identity
    block is 1), so one scale for the whole matrix would hide an error in a small block. A
    block whose reference is exactly zero (q' = v does not depend on q, q_I' = e not on v or
    q_I) must be exactly zero: its error is then the largest entry, unscaled.
    """
    parts = {"q": slice(0, n), "v": slice(n, 2 * n), "q_I": slice(2 * n, None)}
    pairs = [(f"A[{r},{c}]", A[rs, cs], A_ref[rs, cs])
             for r, rs in parts.items() for c, cs in parts.items()]
    pairs += [(f"B[{r}]", B[rs], B_ref[rs]) for r, rs in parts.items()]
    out = {}
    for name, a, ref in pairs:
        scale = np.max(np.abs(ref))
        diff = np.max(np.abs(a - ref))
        out[name] = diff / scale if scale > 0 else diff
    return out


def assert_blocks_match(A, B, A_ref, B_ref, n: int, tol: float = 1e-6) -> None:
    bad = {k: v for k, v in block_errors(A, B, A_ref, B_ref, n).items() if not v < tol}
    assert not bad, f"blocks off by more than {tol:g} of their own scale: {bad}"


@pytest.mark.parametrize("spec", ["planar3r", "erd:panda"])
@pytest.mark.parametrize("gravity_compensation", [False, True])
def test_analytic_jacobians_match_finite_differences(spec, gravity_compensation, rng):
    robot = load_robot(spec, armature=1e-3)
    loop = ClosedLoop.from_gains(robot, PIDGains.make([1000.0, 800.0, 900.0][: robot.m], 60.0, 50.0,
                                           robot.m), robot.effort_limit * 50,
                      gravity_compensation)
    for _ in range(5):
        xi, xr, xdr, to = random_state(robot, rng)
        lj = loop.jacobians_at(xi, to, xr, xdr)
        assert lj.unsaturated.all()
        A, B = loop.jacobians_fd(xi, to, xr, xdr)
        assert_blocks_match(lj.A, lj.B, A, B, robot.n)


def test_the_block_check_catches_a_one_percent_error_in_any_block(planar, panda, rng):
    """Plant a 1 % error (of the block's own scale) in one entry of each block in turn."""
    for robot in (planar, panda):
        n = robot.n
        loop = ClosedLoop.from_gains(robot, PIDGains.make(1000, 60, 50, robot.m), robot.effort_limit * 50,
                          True)
        xi, xr, xdr, to = random_state(robot, rng)
        lj = loop.jacobians_at(xi, to, xr, xdr)
        A_fd, B_fd = loop.jacobians_fd(xi, to, xr, xdr)
        A, B = lj.A.copy(), lj.B.copy()
        assert_blocks_match(A, B, A_fd, B_fd, n)  # the unplanted copy passes
        parts = {"q": slice(0, n), "v": slice(n, 2 * n), "q_I": slice(2 * n, None)}
        blocks = [(f"A[{r},{c}]", 0, rs, cs) for r, rs in parts.items()
                  for c, cs in parts.items()]
        blocks += [(f"B[{r}]", 1, rs, slice(None)) for r, rs in parts.items()]
        scales = {name: np.max(np.abs((A_fd, B_fd)[k][rs, cs])) for name, k, rs, cs in blocks}
        smallest = min(x for x in scales.values() if x > 0)  # dq'/dv = I, or dq_I'/dq = -J
        for name, k, rs, cs in blocks:
            planted = [A.copy(), B.copy()]
            block, ref = planted[k][rs, cs], (A_fd, B_fd)[k][rs, cs]
            i, j = np.unravel_index(np.argmin(np.abs(ref)), ref.shape)  # its smallest entry
            block[i, j] += 0.01 * (scales[name] or smallest)  # zero block: 1 % of the smallest
            err = block_errors(*planted, A_fd, B_fd, n)[name]
            assert err >= (0.0099 if scales[name] else 1e-3), (name, err)
            with pytest.raises(AssertionError, match=re.escape(name)):
                assert_blocks_match(*planted, A_fd, B_fd, n)
        if robot is planar:  # the former check, one scale for the whole matrix, missed it
            M = A.copy()
            M[:n, n : 2 * n] *= 1.01  # 1 % error in the identity block
            assert rel_err(M, A_fd) < 1e-6


@pytest.mark.parametrize(("spec", "limit_scale"), [("planar3r", 1.0), ("erd:panda", 0.05)])
def test_saturated_joints_pass_no_derivative(spec, limit_scale, rng):
    """Saturated states against finite differences, on the planar arm and on the Panda."""
    robot = load_robot(spec, armature=1e-3)
    n, m = robot.n, robot.m
    loop = ClosedLoop.from_gains(robot, PIDGains.make(1000, 60, 50, m), robot.effort_limit * limit_scale,
                      True)
    seen = 0
    for _ in range(40):
        xi, xr, xdr, to = random_state(robot, rng, err=0.004)
        kin, out = loop._command(xi, to, xr, xdr)
        lj = loop.jacobians_at(xi, to, xr, xdr)
        if lj.unsaturated.all() or not lj.unsaturated.any():
            continue
        # Stay away from the kink |cmd| = limit where f is not differentiable: the step
        # h = 1e-7 moves the command by less than 1e-3 N m.
        if np.min(np.abs(np.abs(out.tau_cmd) - loop.limit)) < 1e-2:
            continue
        A, B = loop.jacobians_fd(xi, to, xr, xdr, h=1e-7)
        assert_blocks_match(lj.A, lj.B, A, B, n)
        sat = ~lj.unsaturated
        assert np.all(lj.B[:, sat] == 0.0)
        assert not lj.integrating and np.all(lj.A[2 * n :] == 0.0)  # anti-windup row
        seen += 1
    assert seen >= 3


def test_jacobian_shapes_follow_the_task_dimension(panda):
    loop = ClosedLoop.from_gains(panda, PIDGains.make(1000, 60, 50, 3), panda.effort_limit)
    assert loop.k == 2 * 7 + 3
    xi = np.zeros(loop.k)
    lj = loop.jacobians_at(xi, np.zeros(7), panda.tip_position(np.zeros(7)), np.zeros(3))
    assert lj.A.shape == (17, 17) and lj.B.shape == (17, 7)


def test_joint_damping_enters_a(planar, rng):
    loop = ClosedLoop.from_gains(planar, PIDGains.make(1000, 60, 50, 2), planar.effort_limit * 50, True,
                      joint_damping=[0.3, 0.2, 0.1])
    for _ in range(3):
        xi, xr, xdr, to = random_state(planar, rng)
        lj = loop.jacobians_at(xi, to, xr, xdr)
        A, B = loop.jacobians_fd(xi, to, xr, xdr)
        assert_blocks_match(lj.A, lj.B, A, B, planar.n)
