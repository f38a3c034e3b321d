"""The baselines against the paper's method: their equations at one instant, and each one
clearing a scenario that collides without avoidance."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from wholearm.avoidance.null_space import NullSpace, null_space_projector
from wholearm.controller import ControlInput
from wholearm.exceptions import ParameterError
from wholearm.runtime import ControllerConfig
from wholearm.scenario import build, resolve

HERE = Path(__file__).parent / "scenarios"
Q = np.array([0.4, 0.9, -0.7])  # away from the straight (singular) posture
V = np.array([0.3, -0.5, 0.8])


def instant(robot, q=Q, v=V, offset=(0.0, 0.035, 0.0), link=1):
    """A ControlInput with one obstacle ``offset`` from the end of ``link``."""
    kin = robot.kinematics(q.copy(), v.copy())
    obst = (kin.link_ends[link] + np.asarray(offset))[None, :]
    return ControlInput(0.5, kin, kin.x + 0.01, np.zeros(robot.m), np.zeros(robot.m), obst,
                        np.array([0.02]))


def method(robot, name, **options):
    cfg = ControllerConfig(avoidance=name, options=options)
    m = cfg.avoidance_method(robot.n)
    m.reset(robot, cfg.slave_controller(robot), 0.002)
    return m


def run_scenario(name: str, avoidance: str, duration: float | None = None, **options):
    raw = tomllib.loads((HERE / f"{name}.toml").read_text())
    if duration is not None:
        raw["duration"] = duration
    raw["controller"] = {**raw.get("controller", {}), "avoidance": avoidance}
    if options:
        raw["controller"][avoidance.replace("-", "_")] = options
    return build(resolve(raw)).run().metrics


@pytest.fixture(scope="module")
def link1_without_avoidance():
    return run_scenario("link1", "none")


# -- null-space -----------------------------------------------------------------------------
def test_null_space_torque_does_not_accelerate_the_tip(planar):
    ns = method(planar, "null-space", gain=3.0, damping=20.0)
    u = instant(planar)
    tau = ns.command(u)
    M = ns.mass(u.kin.q)
    acc = u.kin.J @ np.linalg.solve(M, tau)  # J M^-1 tau_o
    assert np.linalg.norm(tau) > 0.05  # a torque that would move the tip if not projected
    assert np.linalg.norm(acc) <= 1e-5 * np.linalg.norm(np.linalg.solve(M, tau))
    # Undamped, the projector is exact: idempotent, N^T J^T = 0 and J M^-1 N^T = 0.
    NT = null_space_projector(M, u.kin.J, eps=0.0)
    np.testing.assert_allclose(NT @ NT, NT, atol=1e-10)
    np.testing.assert_allclose(NT @ u.kin.J.T, 0.0, atol=1e-10)
    np.testing.assert_allclose(u.kin.J @ np.linalg.solve(M, NT), 0.0, atol=1e-10)
    # the default damping (1e-6 of the trace) moves it by about that much
    assert np.max(np.abs(null_space_projector(M, u.kin.J) - NT)) < 1e-4


def test_null_space_torque_is_the_projected_gradient_and_damping(planar):
    """tau_o = -N^T (k grad H + b M v), grad H the objective's obstacle and barrier terms."""
    k, b = 2.0, 15.0
    ns = method(planar, "null-space", gain=k, damping=b, tau_max=1.0)
    u = instant(planar)
    tau = ns.command(u)
    # grad H by central differences of the cost at q
    from wholearm.objective import ObjectiveContext

    def cost(q):
        kin = planar.kinematics(q, V.copy())
        ctx = ObjectiveContext(planar, kin, u.x_ref, u.obstacles, u.radii)
        return ns.obst.value_grad_q(ctx)[0] + ns.barrier.value_grad_q(ctx)[0]

    h = 1e-6
    grad = np.array([(cost(Q + h * e) - cost(Q - h * e)) / (2 * h) for e in np.eye(3)])
    kin = planar.kinematics(Q.copy(), V.copy())
    M = ns.mass(Q)
    expect = -null_space_projector(M, kin.J) @ (k * grad + b * M @ V)
    np.testing.assert_allclose(tau, expect, rtol=1e-5, atol=1e-7)
    # the damping part alone dissipates: v^T (-N^T b M v) = -b v^T M N v <= 0
    damp = method(planar, "null-space", gain=0.0, damping=b)
    assert V @ damp.command(u) < 0


def test_null_space_torque_is_scaled_into_its_bound_as_a_whole(planar):
    ns = method(planar, "null-space", gain=1e4, tau_max=0.5)
    u = instant(planar, offset=(0.0, 0.022, 0.0))
    tau = ns.command(u)
    bound = 0.5 * planar.effort_limit
    assert np.max(np.abs(tau) / bound) == pytest.approx(1.0)
    free = method(planar, "null-space", gain=1e4, tau_max=1.0)
    raw = free.command(u)
    # scaled, not clipped: the same direction, so still in the null space
    np.testing.assert_allclose(tau / np.linalg.norm(tau), raw / np.linalg.norm(raw), atol=1e-9)


def test_null_space_options_are_checked(planar):
    with pytest.raises(ParameterError) as e:
        NullSpace(3, gain=-1.0)
    assert e.value.parameter == "gain"
    with pytest.raises(ParameterError) as e:
        NullSpace(3, rho=0.0)
    assert e.value.parameter == "rho"


def test_null_space_clears_link1_which_collides_without_avoidance(link1_without_avoidance):
    assert link1_without_avoidance["collided"]
    m = run_scenario("link1", "null-space")
    assert m["completed"] and not m["collided"]
    assert m["min_clearance_m"] > 0.02
    assert m["tracking_max_m"] <= 0.015 and m["joints_inside_limits"]
