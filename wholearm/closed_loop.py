"""The closed loop (12)-(13) and its Jacobians A = df/dxi, B = df/dtau_o.

State ``xi = [q, q', q_I]`` (k = 2n + m). With the controller (5)-(8)::

    q'   = v
    v'   = ABA(q, v, sat(J^T F_PID + G_c(q) + tau_o) - F v)          (12)
    q_I' = e   (0 while saturated, with anti-windup)

A and B are analytic: ``computeABADerivatives`` for the plant, the tip frame's kinematic
Hessian (``computeJointKinematicHessians``, ``getFrameKinematicHessian`` in
LOCAL_WORLD_ALIGNED, whose linear rows are d J_p / dq) for the q-dependence of
J(q)^T F_PID and of J(q) q', ``computeGeneralizedGravityDerivatives`` for the gravity
feed-forward, and the saturation mask D (a saturated joint passes no derivative).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from . import _fast
from .controller import CartesianPID, ControlInput, PIDGains, SlaveController
from .robot import Robot


def _tensor(H, n: int) -> np.ndarray:
    """Pinocchio 4.1 returns a kinematic Hessian as a C-strided view of column-major data.

    Returns ``T`` with ``T[:, j, l] = d J[:, j] / d q_l`` ``(6, n, n)`` (a view, no copy).
    """
    return np.asarray(H).reshape(n, n, 6).transpose(2, 1, 0)


@dataclass
class LoopJacobians:
    """A = df/dxi ``(k, k)``, B = df/dtau_o ``(k, n)``, and the saturation mask ``(n,)``."""

    A: np.ndarray
    B: np.ndarray
    unsaturated: np.ndarray
    integrating: bool


class ClosedLoop:
    """f(xi, tau_o) of (13) for a robot under the controller (5), and its Jacobians.

    Args:
        robot: the slave's model.
        controller: the slave controller (5)-(8) whose loop this is; its gains, effort
            limits, gravity feed-forward, joint damping and anti-windup define f, and
            :meth:`f` evaluates the torque with it.
        backend: "numba" (compiled, :mod:`wholearm._fast`) or "numpy" (the reference) for
            :meth:`jacobians`; None for the default.
    """

    def __init__(self, robot: Robot, controller: SlaveController, backend: str | None = None):
        self.backend = _fast.backend(backend)
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.controller = controller
        gains = controller.pid.gains
        self.gains = gains
        self.limit = controller.limit
        self.gc = controller.gravity_compensation
        self.anti_windup = bool(controller.pid.anti_windup)
        self.friction = robot.damping
        n, m = robot.n, robot.m
        self.jd = controller.joint_damping
        self.n, self.m, self.k = n, m, 2 * n + m
        self.Kp, self.Kd, self.Ki = gains.kp, gains.kd, gains.ki
        self.rows = robot.task_rows
        self._Kp_col = gains.kp[:, None]
        self._Kd_col = gains.kd[:, None]
        self._C = np.zeros((n, self.k))
        self._F_diag = np.diag(self.friction)
        self._zero_nn = np.zeros((n, n))
        self._D_diag = np.diag(self.jd)
        self._no_obstacles, self._no_radii = np.zeros((0, 3)), np.zeros(0)
        self._A = np.zeros((self.k, self.k))
        self._A[:n, n : 2 * n] = np.eye(n)
        self._B = np.zeros((self.k, n))

    @classmethod
    def from_gains(cls, robot: Robot, gains: PIDGains, effort_limit: np.ndarray,
                   gravity_compensation: bool = False, anti_windup: bool = True,
                   joint_damping=0.0, backend: str | None = None) -> ClosedLoop:
        """The loop of the controller (5) with these gains and options."""
        return cls(robot, SlaveController(CartesianPID(gains, anti_windup), effort_limit,
                                          gravity_compensation, robot, joint_damping),
                   backend)

    def split(self, xi: np.ndarray):
        """(q, v, q_I) from xi."""
        n = self.n
        return xi[:n], xi[n : 2 * n], xi[2 * n :]

    # -- f, for simulation of the continuous loop and for finite differences ---------------
    def _command(self, xi: np.ndarray, tau_o: np.ndarray, x_ref: np.ndarray,
                 xd_ref: np.ndarray):
        """Kinematics at xi and the controller's output (5) there (the one implementation)."""
        q, v, qI = self.split(xi)
        kin = self.robot.kinematics(q.copy(), v.copy())
        u = ControlInput(0.0, kin, x_ref, xd_ref, qI, self._no_obstacles, self._no_radii)
        return kin, self.controller.compute(u, tau_o)

    def f(self, xi: np.ndarray, tau_o: np.ndarray, x_ref: np.ndarray,
          xd_ref: np.ndarray) -> np.ndarray:
        """xi' = f(xi, tau_o) (13), evaluated from scratch (kinematics recomputed)."""
        kin, out = self._command(xi, tau_o, x_ref, xd_ref)
        a = pin.aba(self.model, self.data, kin.q, kin.v, out.tau - self.friction * kin.v)
        return np.concatenate([kin.v, a, self.controller.integral_rate(out)])

    # -- analytic Jacobians --------------------------------------------------------------
    def jacobians(self, kin, e: np.ndarray, ed: np.ndarray, F: np.ndarray,
                  tau: np.ndarray, tau_cmd: np.ndarray,
                  damping: np.ndarray | None = None) -> LoopJacobians:
        """A and B at the instant described by ``kin`` and the controller's quantities.

        ``kin`` is the step's :class:`~wholearm.robot.Kinematics` (its Jacobians are in
        ``robot.data``, computed once); ``tau`` is the saturated torque actually applied.
        The returned arrays are this object's buffers, overwritten by the next call.
        ``damping`` ``(n, n)`` is a velocity feedback ``-damping v`` that the avoidance part
        adds to the command (the gradient flow's null-space damping); it enters the v
        columns of A. Its dependence on q is not differentiated: that term is proportional
        to v and is dropped (README, "Deviations from the paper").
        """
        model, rdata, data = self.model, self.robot.data, self.data
        n = self.n
        q, v, J = kin.q, kin.v, kin.J
        # d J_p / dq of the tip point: the LOCAL_WORLD_ALIGNED frame kinematic Hessian, whose
        # linear rows are the derivative of the point Jacobian (from the step's Jacobians).
        pin.computeJointKinematicHessians(model, rdata, q)
        T = _tensor(pin.getFrameKinematicHessian(model, rdata, self.robot.tip_id,
                                                 pin.LOCAL_WORLD_ALIGNED), n)[self.rows]
        dG = (pin.computeGeneralizedGravityDerivatives(model, data, q) if self.gc
              else self._zero_nn)
        unsat = tau == tau_cmd
        ddq_dq, ddq_dv, Minv = pin.computeABADerivatives(model, data, q, v,
                                                         tau - self.friction * v)
        A, B = self._A, self._B
        Dv = self._D_diag if damping is None else self._D_diag + damping
        if self.backend == "numba":  # the same arithmetic, compiled (wholearm._fast)
            integrating = _fast.loop_jacobians(J, T, F, v, self.Kp, self.Kd, self.Ki, dG,
                                               self.gc, ddq_dq, ddq_dv, Minv, unsat,
                                               self.friction, Dv, self.anti_windup, A, B)
            return LoopJacobians(A, B, unsat, bool(integrating))
        dJv_dq = v @ T  # d(J v)/dq (m, n)
        C = self._C  # d(tau_cmd)/d(xi) (n, k)
        # d(J^T F)/dq at fixed F, plus J^T dF/dq with dF/dq = -Kp J - Kd d(J v)/dq.
        C[:, :n] = (F @ T.reshape(self.m, n * n)).reshape(n, n) - J.T @ (
            self._Kp_col * J + self._Kd_col * dJv_dq) + dG
        JTKd = J.T * self.Kd
        C[:, n : 2 * n] = -(JTKd @ J) - Dv  # d(tau_cmd)/dv = -J^T Kd J - D
        C[:, 2 * n :] = J.T * self.Ki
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
        kin, out = self._command(xi, tau_o, x_ref, xd_ref)
        return self.jacobians(kin, out.e, out.ed, out.force, out.tau, out.tau_cmd)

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
