"""The closed loop (12)-(13) and its Jacobians A = df/dxi, B = df/dtau_o.

State ``xi = [q, q', q_I]`` (k = 2n + m). With the controller (5)-(8)::

    q'   = v
    v'   = ABA(q, v, sat(J^T F_PID + G_c(q) + tau_o) - F v)          (12)
    q_I' = e   (0 while saturated, with anti-windup)

A and B are analytic: ``computeABADerivatives`` for the plant, the WORLD-frame kinematic
Hessian of the tip's joint (``computeJointKinematicHessians``) for the q-dependence of
J(q)^T F_PID and of J(q) q', ``computeGeneralizedGravityDerivatives`` for the gravity
feed-forward, and the saturation mask D (a saturated joint passes no derivative).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .controller import PIDGains
from .robot import Robot


def _tensor(H, n: int) -> np.ndarray:
    """Pinocchio 4.1 returns the kinematic Hessian as a C-strided view of column-major data.

    Returns ``T`` with ``T[:, j, l] = d J[:, j] / d q_l`` ``(6, n, n)``.
    """
    return np.asarray(H).ravel(order="C").reshape((6, n, n), order="F")


def point_hessian(p: np.ndarray, Jw: np.ndarray, Hw: np.ndarray, Jp: np.ndarray) -> np.ndarray:
    """``d J_p[:, j] / d q_l`` ``(3, n, n)`` for the point p fixed on a joint.

    ``J_p = J_v - [p]x J_w`` from the WORLD joint Jacobian ``Jw`` (6, n) and Hessian ``Hw``
    (6, n, n); the chain rule adds ``- J_p[:, l] x J_w[:, j]``.
    """
    Hv, Hw_ = Hw[:3], Hw[3:]
    T = Hv - np.cross(p, Hw_, axisa=0, axisb=0, axisc=0)
    T -= np.cross(Jp[:, None, :], Jw[3:, :, None], axisa=0, axisb=0, axisc=0)
    return T


@dataclass
class LoopJacobians:
    """A = df/dxi ``(k, k)``, B = df/dtau_o ``(k, n)``, and the saturation mask ``(n,)``."""

    A: np.ndarray
    B: np.ndarray
    unsaturated: np.ndarray
    integrating: bool


class ClosedLoop:
    """f(xi, tau_o) of (13) for a robot under the controller (5), and its Jacobians."""

    def __init__(self, robot: Robot, gains: PIDGains, effort_limit: np.ndarray,
                 gravity_compensation: bool = False, anti_windup: bool = True):
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.gains = gains
        self.limit = np.asarray(effort_limit, float)
        self.gc = bool(gravity_compensation)
        self.anti_windup = bool(anti_windup)
        self.friction = robot.damping
        n, m = robot.n, robot.m
        self.n, self.m, self.k = n, m, 2 * n + m
        self.ax = list(robot.task_axes)
        self.tip_joint = robot.model.frames[robot.tip_id].parentJoint
        self.Kp, self.Kd, self.Ki = gains.kp, gains.kd, gains.ki
        self._A = np.zeros((self.k, self.k))
        self._A[:n, n : 2 * n] = np.eye(n)
        self._B = np.zeros((self.k, n))

    def split(self, xi: np.ndarray):
        """(q, v, q_I) from xi."""
        n = self.n
        return xi[:n], xi[n : 2 * n], xi[2 * n :]

    # -- f, for simulation of the continuous loop and for finite differences ---------------
    def f(self, xi: np.ndarray, tau_o: np.ndarray, x_ref: np.ndarray,
          xd_ref: np.ndarray) -> np.ndarray:
        """xi' = f(xi, tau_o) (13), evaluated from scratch (no cached kinematics)."""
        model, data = self.model, self.data
        q, v, qI = self.split(xi)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        J = pin.getFrameJacobian(model, data, self.robot.tip_id, pin.LOCAL_WORLD_ALIGNED)[self.ax]
        x = data.oMf[self.robot.tip_id].translation[self.ax]
        e = x_ref - x
        F = self.Kp * e + self.Kd * (xd_ref - J @ v) + self.Ki * qI
        cmd = J.T @ F + tau_o
        if self.gc:
            cmd = cmd + pin.computeGeneralizedGravity(model, data, q)
        tau = np.clip(cmd, -self.limit, self.limit)
        a = pin.aba(model, data, q, v, tau - self.friction * v)
        sat = np.any(np.abs(cmd) > self.limit)
        qId = np.zeros_like(e) if (self.anti_windup and sat) else e
        return np.concatenate([v, a, qId])

    # -- analytic Jacobians --------------------------------------------------------------
    def jacobians(self, kin, e: np.ndarray, ed: np.ndarray, F: np.ndarray,
                  tau: np.ndarray, tau_cmd: np.ndarray) -> LoopJacobians:
        """A and B at the instant described by ``kin`` and the controller's quantities.

        ``kin`` is the step's :class:`~wholearm.robot.Kinematics` (its Jacobians are in
        ``robot.data``, computed once); ``tau`` is the saturated torque actually applied.
        """
        model, rdata = self.model, self.robot.data
        n, m = self.n, self.m
        q, v = kin.q, kin.v
        # Kinematic Hessian of the tip point (WORLD, from the step's joint Jacobians).
        pin.computeJointKinematicHessians(model, rdata, q)
        Hw = _tensor(pin.getJointKinematicHessian(model, rdata, self.tip_joint, pin.WORLD), n)
        Jw = pin.getJointJacobian(model, rdata, self.tip_joint, pin.WORLD)
        p = rdata.oMf[self.robot.tip_id].translation
        Jp = Jw[:3] - np.cross(p, Jw[3:], axisa=0, axisb=0, axisc=0)
        T = point_hessian(p, Jw, Hw, Jp)[self.ax]  # (m, n, n)
        J = kin.J
        dJv_dq = np.einsum("ajl,j->al", T, v)  # d(J v)/dq (m, n)
        dJTF_dq = np.einsum("a,ajl->jl", F, T)  # d(J^T F)/dq at fixed F (n, n)
        dF_dq = -self.Kp[:, None] * J - self.Kd[:, None] * dJv_dq
        JT = J.T
        dcmd_dq = dJTF_dq + JT @ dF_dq
        if self.gc:
            dcmd_dq = dcmd_dq + pin.computeGeneralizedGravityDerivatives(model, self.data, q)
        dcmd_dv = -(JT * self.Kd) @ J
        dcmd_dqI = JT * self.Ki
        unsat = np.abs(tau_cmd) <= self.limit
        D = unsat.astype(float)[:, None]
        ddq_dq, ddq_dv, Minv = pin.computeABADerivatives(
            model, self.data, q, v, tau - self.friction * v
        )
        Minv = np.asarray(Minv)
        A, B = self._A, self._B
        A[n : 2 * n, :n] = ddq_dq + Minv @ (D * dcmd_dq)
        A[n : 2 * n, n : 2 * n] = ddq_dv + Minv @ (D * dcmd_dv - np.diag(self.friction))
        A[n : 2 * n, 2 * n :] = Minv @ (D * dcmd_dqI)
        integrating = not (self.anti_windup and not np.all(unsat))
        A[2 * n :, :n] = -J if integrating else 0.0
        B[n : 2 * n] = Minv * unsat.astype(float)[None, :]
        _ = (e, ed, m)
        return LoopJacobians(A.copy(), B.copy(), unsat, integrating)

    def jacobians_at(self, xi: np.ndarray, tau_o: np.ndarray, x_ref: np.ndarray,
                     xd_ref: np.ndarray) -> LoopJacobians:
        """A and B at a state, computing the kinematics itself (tests and benchmarks)."""
        q, v, qI = self.split(xi)
        kin = self.robot.kinematics(q.copy(), v.copy())
        e = x_ref - kin.x
        ed = xd_ref - kin.xd
        F = self.Kp * e + self.Kd * ed + self.Ki * qI
        cmd = kin.J.T @ F + tau_o
        if self.gc:
            cmd = cmd + pin.computeGeneralizedGravity(self.model, self.data, q)
        tau = np.clip(cmd, -self.limit, self.limit)
        return self.jacobians(kin, e, ed, F, tau, cmd)

    def jacobians_fd(self, xi: np.ndarray, tau_o: np.ndarray, x_ref: np.ndarray,
                     xd_ref: np.ndarray, h: float = 1e-6):
        """Central finite differences of :meth:`f` (the reference the tests check against)."""
        k, n = self.k, self.n
        A = np.empty((k, k))
        B = np.empty((k, n))
        for i in range(k):
            d = np.zeros(k)
            d[i] = h
            A[:, i] = (self.f(xi + d, tau_o, x_ref, xd_ref)
                       - self.f(xi - d, tau_o, x_ref, xd_ref)) / (2 * h)
        for i in range(n):
            d = np.zeros(n)
            d[i] = h
            B[:, i] = (self.f(xi, tau_o + d, x_ref, xd_ref)
                       - self.f(xi, tau_o - d, x_ref, xd_ref)) / (2 * h)
        return A, B
