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

    Returns ``T`` with ``T[:, j, l] = d J[:, j] / d q_l`` ``(6, n, n)`` (a view, no copy).
    """
    return np.asarray(H).reshape(n, n, 6).transpose(2, 1, 0)


#: Levi-Civita symbol: (a x b)_i = EPS[i, j, k] a_j b_k.
EPS = np.zeros((3, 3, 3))
EPS[0, 1, 2] = EPS[1, 2, 0] = EPS[2, 0, 1] = 1.0
EPS[0, 2, 1] = EPS[2, 1, 0] = EPS[1, 0, 2] = -1.0




#: ``skew(w).ravel() = w @ _E2``: the Levi-Civita symbol laid out as (j, i * 3 + k).
_E2 = EPS.transpose(1, 0, 2).reshape(3, 9)


def skew(p) -> np.ndarray:
    """The matrix ``[p]x`` with ``[p]x b = p x b``."""
    return (p @ _E2).reshape(3, 3)


def point_hessian(p: np.ndarray, Jw: np.ndarray, Hw: np.ndarray, Jp: np.ndarray,
                  Sp: np.ndarray | None = None) -> np.ndarray:
    """``d J_p[:, j] / d q_l`` ``(3, n, n)`` for the point p fixed on a joint.

    ``J_p = J_v - [p]x J_w`` from the WORLD joint Jacobian ``Jw`` (6, n) and Hessian ``Hw``
    (6, n, n); the chain rule adds ``- J_p[:, l] x J_w[:, j] = [J_w[:, j]]x J_p[:, l]``.
    ``Sp`` is ``skew(p)`` when the caller has it.
    """
    n = Jw.shape[1]
    if Sp is None:
        Sp = skew(p)
    T = Hw[:3] - (Sp @ Hw[3:].reshape(3, n * n)).reshape(3, n, n)
    Sk = (Jw[3:].T @ _E2).reshape(n, 3, 3)  # Sk[j] = [J_w[:, j]]x (angular rows only)
    T += (Sk @ Jp).transpose(1, 0, 2)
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
        self.rows = robot._rows
        self._Kp_col = gains.kp[:, None]
        self._Kd_col = gains.kd[:, None]
        self._C = np.zeros((n, self.k))
        self._F_diag = np.diag(self.friction)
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
        The returned arrays are this object's buffers, overwritten by the next call.
        """
        model, rdata, data = self.model, self.robot.data, self.data
        n = self.n
        q, v, J = kin.q, kin.v, kin.J
        # Kinematic Hessian of the tip point (WORLD, from the step's joint Jacobians).
        pin.computeJointKinematicHessians(model, rdata, q)
        Hw = _tensor(pin.getJointKinematicHessian(model, rdata, self.tip_joint, pin.WORLD), n)
        # The tip frame's LOCAL_WORLD_ALIGNED Jacobian: rows 0-2 are the point Jacobian J_p,
        # rows 3-5 the angular Jacobian (the same in WORLD).
        Jw = kin.J6
        T = point_hessian(kin.p, Jw, Hw, Jw[:3])[self.rows]
        dJv_dq = v @ T  # d(J v)/dq (m, n)
        C = self._C  # d(tau_cmd)/d(xi) (n, k)
        # d(J^T F)/dq at fixed F, plus J^T dF/dq with dF/dq = -Kp J - Kd d(J v)/dq.
        C[:, :n] = (F @ T.reshape(self.m, n * n)).reshape(n, n) - J.T @ (
            self._Kp_col * J + self._Kd_col * dJv_dq)
        if self.gc:
            C[:, :n] += pin.computeGeneralizedGravityDerivatives(model, data, q)
        JTKd = J.T * self.Kd
        C[:, n : 2 * n] = -(JTKd @ J)  # d(tau_cmd)/dv = -J^T Kd J
        C[:, 2 * n :] = J.T * self.Ki
        unsat = tau == tau_cmd
        ddq_dq, ddq_dv, Minv = pin.computeABADerivatives(model, data, q, v,
                                                         tau - self.friction * v)
        A, B = self._A, self._B
        rows = A[n : 2 * n]
        if unsat.all():  # the usual case: D = I
            C[:, n : 2 * n] -= self._F_diag  # friction -F v acts on the torque side
            rows[:] = Minv @ C
            B[n : 2 * n] = Minv
            integrating = True
        else:
            Mu = Minv * unsat  # Minv D (a saturated joint passes no derivative)
            rows[:] = Mu @ C
            rows[:, n : 2 * n] -= Minv * self.friction
            B[n : 2 * n] = Mu
            integrating = not self.anti_windup
        rows[:, :n] += ddq_dq
        rows[:, n : 2 * n] += ddq_dv
        A[2 * n :, :n] = -J if integrating else 0.0
        return LoopJacobians(A, B, unsat, integrating)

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
