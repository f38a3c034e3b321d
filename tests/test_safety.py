"""The null-space safety filter (SF): its correction at one instant, against the model."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from wholearm.avoidance.gradient_flow import GradientFlowOptions
from wholearm.avoidance.safety import NullSpaceSafetyFilter
from wholearm.exceptions import ParameterError

Q = np.array([0.4, 0.9, -0.7])  # away from the straight (singular) posture
V = np.array([0.3, -0.5, 0.8])
RADIUS = np.array([0.02])
LIMIT = np.array([10.0, 8.0, 5.0])


def mass_and_bias(robot, q, v):
    data = robot.model.createData()
    M = pin.crba(robot.model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    h = pin.nonLinearEffects(robot.model, data, q, v) + robot.damping * v
    return M, h


def approaching(robot, gap=0.02, speed=0.3, link=1):
    """Kinematics and an obstacle ``gap`` [m] beside the middle of ``link``, moving at
    ``speed`` [m/s] straight at it (from the side of its normal)."""
    kin = robot.kinematics(Q.copy(), V.copy())
    a, b = kin.link_starts[link], kin.link_ends[link]
    axis = (b - a) / np.linalg.norm(b - a)
    side = np.array([-axis[1], axis[0], 0.0])
    centre = (a + b) / 2 + side * (gap + RADIUS[0])
    return kin, centre[None, :], (-speed * side)[None, :]


def test_the_correction_keeps_every_condition_and_leaves_the_tip_alone(planar):
    f = NullSpaceSafetyFilter(planar, LIMIT, rate=5.0, margin=0.01, influence=0.1)
    kin, obs, v_obs = approaching(planar)
    tau = np.array([0.5, -0.2, 0.1])
    M, h = mass_and_bias(planar, kin.q, kin.v)
    qdd0 = np.linalg.solve(M, tau - h)
    G, b = f.conditions(kin, obs, RADIUS, v_obs, qdd0)
    assert b.max() > 1.0  # the uncorrected torque breaks a condition by 1 m/s^2
    dtau = f.correct(kin, tau, obs, RADIUS, v_obs)
    assert np.linalg.norm(dtau) > 0.01 and not f.violated
    qdd1 = np.linalg.solve(M, tau + dtau - h)
    # the tip's acceleration is the uncorrected torque's: J M^-1 dtau = 0
    dqdd = qdd1 - qdd0
    assert np.linalg.norm(kin.J @ dqdd) <= 1e-9 * np.linalg.norm(dqdd)
    # every condition now holds, the tightest one with equality (the least correction)
    G1, b1 = f.conditions(kin, obs, RADIUS, v_obs, qdd1)
    assert b1.max() == pytest.approx(0.0, abs=1e-9)
    # the clearance's first derivative, by finite differences, is the one of (SF)
    r = f.distance.query(obs, RADIUS)
    i = int(np.argmin(r.clearance))
    eps = 1e-6
    plus = f.distance.query(obs + eps * v_obs, RADIUS, q=kin.q + eps * kin.v).clearance
    minus = f.distance.query(obs - eps * v_obs, RADIUS, q=kin.q - eps * kin.v).clearance
    dpsi_fd = (plus.ravel()[i] - minus.ravel()[i]) / (2 * eps)
    dpsi = r.gradient.reshape(-1, 3)[i] @ kin.v + r.normal.reshape(-1, 3)[i] @ v_obs[0]
    assert dpsi == pytest.approx(dpsi_fd, rel=1e-5, abs=1e-8)


def test_no_correction_when_the_conditions_hold(planar):
    f = NullSpaceSafetyFilter(planar, LIMIT, rate=5.0, margin=0.01, influence=0.1)
    kin, obs, _ = approaching(planar, gap=0.3)  # beyond the influence
    tau = np.array([0.5, -0.2, 0.1])
    assert np.array_equal(f.correct(kin, tau, obs, RADIUS), np.zeros(3))
    assert f.active == 0
    kin, obs, v_obs = approaching(planar, gap=0.06, speed=-0.2)  # near, moving away
    assert np.array_equal(f.correct(kin, tau, obs, RADIUS, v_obs), np.zeros(3))
    assert f.active >= 1  # pairs within the influence, none broken


def test_the_corrected_torque_keeps_the_effort_limits(planar):
    small = np.array([0.6, 0.4, 0.2])
    f = NullSpaceSafetyFilter(planar, small, rate=20.0, margin=0.01, influence=0.1)
    kin, obs, v_obs = approaching(planar, gap=0.012, speed=0.4)
    tau = np.array([0.5, -0.2, 0.1])
    dtau = f.correct(kin, tau, obs, RADIUS, v_obs)
    assert np.linalg.norm(dtau) > 0
    assert np.all(np.abs(tau + dtau) <= small + 1e-12)
    # and one limit is reached: the filter asks for all the limits allow
    assert np.any(np.isclose(np.abs(tau + dtau), small, rtol=0, atol=1e-9))


def test_the_joint_barrier(planar):
    """A joint moving fast toward its limit is braked in the null space."""
    f = NullSpaceSafetyFilter(planar, LIMIT, rate=5.0, q_limit=np.array([3.0, 1.0, 3.0]),
                              joint_margin=0.05)
    q = np.array([0.4, 0.9, -0.7])  # joint 2 at 0.9, 0.05 rad from its 0.95 barrier
    v = np.array([0.0, 1.0, -1.0])
    kin = planar.kinematics(q, v)
    M, h = mass_and_bias(planar, q, v)
    tau = h.copy()  # no acceleration: joint 2 coasts onto its barrier at 1 rad/s
    dtau = f.correct(kin, tau, np.zeros((0, 3)), np.zeros(0))
    assert f.active == 1 and np.linalg.norm(dtau) > 0
    qdd1 = np.linalg.solve(M, tau + dtau - h)
    # joint 2's barrier: psi'' + 10 psi' + 25 psi >= 0 with psi = 0.95 - q2
    psi, dpsi = 0.95 - q[1], -v[1]
    assert -qdd1[1] + 10 * dpsi + 25 * psi == pytest.approx(0.0, abs=1e-9)
    assert np.linalg.norm(kin.J @ (qdd1 - np.linalg.solve(M, tau - h))) < 1e-9


def test_a_pinch_is_reported(planar):
    """Obstacles closing on a link from both sides: no self-motion keeps both."""
    f = NullSpaceSafetyFilter(planar, LIMIT, rate=5.0, margin=0.01, influence=0.1)
    kin, o1, v1 = approaching(planar, gap=0.015, speed=0.3)
    _, o2, v2 = approaching(planar, gap=-0.015 - 2 * RADIUS[0], speed=0.3)  # other side
    obs, v_obs = np.vstack([o1, o2]), np.vstack([v1, -v2])
    f.correct(kin, np.zeros(3), obs, np.concatenate([RADIUS, RADIUS]), v_obs)
    assert f.violated


@pytest.mark.parametrize("bad,key", [({"safety_rate": -1.0}, "safety_rate"),
                                     ({"safety_rate": 5.0, "safety_influence": 0.0},
                                      "safety_influence")])
def test_options_are_checked(bad, key):
    with pytest.raises(ParameterError) as err:
        GradientFlowOptions.resolve({"preset": "recommended", **bad})
    assert key in str(err.value) or err.value.parameter == key


def test_parameters_are_checked(planar):
    with pytest.raises(ParameterError, match="positive"):
        NullSpaceSafetyFilter(planar, LIMIT, rate=0.0)
    with pytest.raises(ParameterError, match="non-negative"):
        NullSpaceSafetyFilter(planar, LIMIT, rate=1.0, margin=-0.01)


def test_the_correction_is_bounded(planar):
    """accel_max bounds the self-motion acceleration asked; speed_max stops a push that
    would speed the self-motion further."""
    kin, obs, v_obs = approaching(planar, gap=0.012, speed=0.4)
    tau = np.array([0.5, -0.2, 0.1])
    M, h = mass_and_bias(planar, kin.q, kin.v)
    free = NullSpaceSafetyFilter(planar, LIMIT, rate=20.0).correct(kin, tau, obs, RADIUS,
                                                                   v_obs)
    s_free = np.linalg.norm(np.linalg.solve(M, free))
    assert s_free > 5.0
    capped = NullSpaceSafetyFilter(planar, LIMIT, rate=20.0, accel_max=5.0)
    dtau = capped.correct(kin, tau, obs, RADIUS, v_obs)
    assert np.linalg.norm(np.linalg.solve(M, dtau)) == pytest.approx(5.0, rel=1e-9)
    assert capped.correction == pytest.approx(5.0)
    # the same push, with the self-motion already at speed_max the way it pushes: none
    z = np.linalg.svd(kin.J)[2][2]
    direction = np.sign(z @ np.linalg.solve(M, free))
    fast = planar.kinematics(kin.q.copy(), 2.5 * direction * z)
    slow = NullSpaceSafetyFilter(planar, LIMIT, rate=20.0, speed_max=2.0)
    assert np.array_equal(slow.correct(fast, tau, obs, RADIUS, v_obs), np.zeros(3))


def test_the_flow_sends_the_correction(planar):
    """With safety_rate > 0 the gradient flow's command adds the filter's correction, in
    the null space of the task, to the flow's own tau_o."""
    from wholearm.controller import ControlInput
    from wholearm.runtime import ControllerConfig

    kin, obs, _ = approaching(planar, gap=0.012)
    u = ControlInput(3.0, kin, kin.x.copy(), np.zeros(2), np.zeros(2), obs, RADIUS)
    cmds = []
    for rate in (0.0, 20.0):
        cfg = ControllerConfig(avoidance="gradient-flow",
                               options={"safety_rate": rate, "safety_accel_max": 1e3,
                                        "safety_speed_max": 1e3})
        m = cfg.avoidance_method(planar.n)
        m.reset(planar, cfg.slave_controller(planar), 0.002)
        cmds.append(m.command(u).copy())
    d = cmds[1] - cmds[0]
    M, _ = mass_and_bias(planar, kin.q, kin.v)
    assert np.linalg.norm(d) > 1e-3
    assert np.linalg.norm(kin.J @ np.linalg.solve(M, d)) <= 1e-9 * np.linalg.norm(
        np.linalg.solve(M, d))
