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


def instant(robot, q=Q, v=V, offset=(0.0, 0.035, 0.0), link=1, error=0.01):
    """A ControlInput with one obstacle ``offset`` from the end of ``link``, the reference
    ``error`` [m] off the tip on each axis."""
    kin = robot.kinematics(q.copy(), v.copy())
    obst = (kin.link_ends[link] + np.asarray(offset))[None, :]
    return ControlInput(0.5, kin, kin.x + error, np.zeros(robot.m), np.zeros(robot.m), obst,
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


# -- cbf-qp ---------------------------------------------------------------------------------
def second_order_condition(robot, filt, u, tau):
    """psi'' + (a1 + a2) psi' + a1 a2 psi of every barrier under the torque tau (the
    plant's dynamics: ABA with friction)."""
    import pinocchio as pin

    o = filt.options
    data = robot.model.createData()
    qdd = pin.aba(robot.model, data, u.kin.q, u.kin.v, tau - robot.damping * u.kin.v)
    psi, dpsi, R = filt.barriers(u)
    return R @ qdd + (o["a1"] + o["a2"]) * dpsi + o["a1"] * o["a2"] * psi


def test_cbf_qp_solution_keeps_every_barrier_condition(planar):
    # link 2 moving toward an obstacle 3 cm away: the nominal torque breaks the condition
    v = np.array([0.0, 2.0, 0.0])
    filt = method(planar, "cbf-qp", obstacle_velocity="zero")
    kin = planar.kinematics(Q.copy(), v.copy())
    # the obstacle 5 cm ahead of link 2's end, on the way it moves
    import pinocchio as pin

    pin_end = kin.link_ends[1]
    Jl = pin.getFrameJacobian(planar.model, planar.data, planar.link_ids[1],
                              pin.LOCAL_WORLD_ALIGNED)[:3]
    d = Jl @ v / np.linalg.norm(Jl @ v)
    obst = (pin_end + 0.05 * d)[None, :]
    u = ControlInput(0.5, kin, kin.x.copy(), np.zeros(2), np.zeros(2), obst, np.array([0.02]))
    tau_o = filt.command(u)
    tau_nom = filt.controller.compute(u, np.zeros(3)).tau_cmd
    tau = tau_nom + tau_o
    nominal = second_order_condition(planar, filt, u, tau_nom)
    filtered = second_order_condition(planar, filt, u, tau)
    assert nominal.min() < -1.0  # the obstacle's barrier is broken by the PID alone
    assert filtered.min() >= -1e-5  # and held by the filter, with no slack
    assert filt.diagnostics()["qp_slack"] <= 1e-6
    assert np.all(np.abs(tau) <= planar.effort_limit + 1e-9)
    # Optimal: the barrier is active, and moving tau along the QP's cost gradient breaks it.
    k = int(np.argmin(filtered))
    assert filtered[k] == pytest.approx(0.0, abs=1e-5)
    assert second_order_condition(planar, filt, u, tau + 1e-3 * (tau_nom - tau)).min() < 0


def test_cbf_qp_passes_the_nominal_torque_when_it_is_safe(planar):
    # rates of 10 1/s: with the tuned 5 1/s the joint barrier of this state (at rest, the
    # PID accelerating a joint toward its limit) already binds
    filt = method(planar, "cbf-qp", a1=10.0, a2=10.0)
    # far, at rest, near the reference: only the joint barriers, none of them active
    u = instant(planar, v=np.zeros(3), offset=(0.0, 0.5, 0.0), error=0.001)
    tau_nom = filt.controller.compute(u, np.zeros(3)).tau_cmd
    assert np.all(np.abs(tau_nom) < planar.effort_limit)
    assert second_order_condition(planar, filt, u, tau_nom).min() > 0
    tau_o = filt.command(u)
    np.testing.assert_allclose(tau_o, 0.0, atol=1e-6)
    assert filt.diagnostics()["qp_constraints"] == 2 * planar.n


def test_cbf_qp_without_a_safe_torque_uses_slack_within_the_limits(planar):
    """Inside the obstacle at speed with a tenth of the torque: no torque keeps the
    condition, the slack takes it and the torque stays inside the limits."""
    v = np.array([0.0, 3.0, 0.0])
    # rates of 10 1/s: with the tuned 5 1/s this state's condition is (just) kept
    filt = method(planar, "cbf-qp", tau_max=0.1, obstacle_velocity="zero", a1=10.0, a2=10.0)
    kin = planar.kinematics(Q.copy(), v.copy())
    obst = kin.link_ends[1][None, :] + np.array([[0.0, 0.01, 0.0]])
    u = ControlInput(0.5, kin, kin.x.copy(), np.zeros(2), np.zeros(2), obst, np.array([0.02]))
    tau = filt.command(u) + filt.controller.compute(u, np.zeros(3)).tau_cmd
    assert np.all(np.isfinite(tau))
    assert np.all(np.abs(tau) <= 0.1 * planar.effort_limit + 1e-9)
    assert filt.diagnostics()["qp_slack"] > 1.0
    assert filt.diagnostics()["qp_fallbacks"] == 0


def test_cbf_qp_brakes_when_the_solver_fails(planar, monkeypatch):
    import pinocchio as pin

    from wholearm.avoidance import cbf_qp

    filt = method(planar, "cbf-qp", brake=5.0)
    monkeypatch.setattr(cbf_qp, "solve_qp", lambda *a, **k: None)
    u = instant(planar)
    tau = filt.command(u) + filt.controller.compute(u, np.zeros(3)).tau_cmd
    data = planar.model.createData()
    M = pin.crba(planar.model, data, Q)
    M = np.triu(M) + np.triu(M, 1).T
    brake = pin.computeGeneralizedGravity(planar.model, data, Q) - 5.0 * M @ V
    np.testing.assert_allclose(tau, np.clip(brake, -planar.effort_limit, planar.effort_limit),
                               atol=1e-9)
    assert V @ (tau - pin.computeGeneralizedGravity(planar.model, data, Q)) < 0  # it brakes
    assert filt.diagnostics()["qp_fallbacks"] == 1


def test_cbf_qp_options_and_a_missing_solver_are_refused(planar, monkeypatch):
    with pytest.raises(ParameterError) as e:
        method(planar, "cbf-qp", solver="cvxopt")
    assert e.value.parameter == "solver"
    import qpsolvers

    monkeypatch.setattr(qpsolvers, "available_solvers", [])
    with pytest.raises(ParameterError, match="not installed") as e:
        method(planar, "cbf-qp")
    assert e.value.parameter == "solver"


def test_cbf_qp_clears_link1_which_collides_without_avoidance(link1_without_avoidance):
    assert link1_without_avoidance["collided"]
    m = run_scenario("link1", "cbf-qp", **{"margin": 0.01})
    assert m["completed"] and not m["collided"]
    assert m["min_clearance_m"] > 0.005
    assert m["torques_inside_limits"] and m["joints_inside_limits"]
