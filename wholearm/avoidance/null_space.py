"""A baseline: gradient projection of the objective's obstacle and joint-limit cost into the
task's dynamically consistent null space, at torque level.

Liegeois (1977) resolved redundancy by projecting the gradient of a cost H(q) into the null
space of the task Jacobian, ``q' = J^+ x' + (I - J^+ J) (-k grad H)``. At torque level the
projector that leaves the task's dynamics untouched is Khatib's (1987) dynamically
consistent one: with ``Jbar = M^-1 J^T Lambda``, ``Lambda = (J M^-1 J^T)^-1`` and
``N = I - Jbar J``,

    tau_o = -N^T (k grad H(q) + b M v),                                    (NS)

so ``J M^-1 tau_o = 0``: tau_o does not accelerate the tip, and ``-N^T b M v = -b M N v``
damps the self-motion alone (the same null-space damping as the gradient flow's). H is the
same cost as the gradient flow's (20) without its tracking term: the whole-arm obstacle
potentials ``sum alpha / (c + rho)`` over the coal clearances c
(:class:`wholearm.objective.ClearanceTerm`) and the joint-limit barrier
(:class:`wholearm.objective.JointLimitBarrier`). No sensitivities, no internal state: the
torque follows from the measured state at each instant. It is scaled down as a whole (not
clipped per joint, which would leave the null space) so that ``|tau_o,i| <= tau_max_i``.

References:
    A. Liegeois, "Automatic supervisory control of the configuration and behavior of
    multibody mechanisms", IEEE Trans. SMC 7(12), 1977.
    O. Khatib, "A unified approach for motion and force control of robot manipulators: the
    operational space formulation", IEEE J. Robotics and Automation 3(1), 1987.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..controller import ControlInput, SlaveController
from ..exceptions import MeasurementError, SimulationError
from ..objective import JointLimitBarrier, ObjectiveContext, obstacle_term
from ..robot import Kinematics, Robot
from ..schema import Options, option_key
from . import register
from .base import Avoidance


@dataclass(frozen=True, kw_only=True)
class NullSpaceOptions(Options):
    """``[controller.null_space]``: every option has a default (tuned: README)."""

    gain: float = option_key(10.0, "[N m] k of (NS): torque per unit of the cost's gradient")
    alpha: float = option_key(0.05, "[m] weight of each obstacle potential alpha / (c + rho)")
    rho: float = option_key(0.08, "[m] range of the potential", pos=True)
    mu: float = option_key(0.01, "weight of the joint-limit barrier of (20)")
    q_star: float = option_key(2.618, "[rad] joint limit of the barrier", pos=True)
    damping: float = option_key(20.0, "[1/s] b of (NS): damping of the self-motion")
    tau_max: float = option_key(1.0, "fraction of each effort limit", hi=1.0)


def null_space_projector(M: np.ndarray, J: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """``N^T = I - J^T Jbar^T`` ``(n, n)``, the transpose of the dynamically consistent
    null-space projector (Khatib 1987).

    ``Lambda = (J M^-1 J^T + eps tr I)^-1`` is damped by ``eps`` relative to its trace, so that
    it stays finite at a singular posture (the planar arm starts straight); away from one the
    projector is exact to about ``eps``: ``J M^-1 N^T = eps tr Lambda^-1 Lambda J M^-1``.

    Raises:
        SimulationError: M is singular.
    """
    try:
        MiJT = np.linalg.solve(M, J.T)
    except np.linalg.LinAlgError:
        raise SimulationError("the mass matrix became singular") from None
    Lam_inv = J @ MiJT
    Lam_inv = Lam_inv + eps * np.trace(Lam_inv) * np.eye(len(Lam_inv))
    JbarT = np.linalg.solve(Lam_inv, MiJT.T)  # Jbar^T = Lambda J M^-1, (m, n)
    return np.eye(M.shape[0]) - J.T @ JbarT


@register
class NullSpace(Avoidance):
    """(NS): the cost's gradient and the self-motion damping, in the dynamic null space."""

    name = "null-space"
    option_table = NullSpaceOptions

    def reset(self, robot: Robot, controller: SlaveController, dt: float) -> None:
        """The cost's terms, a data for the mass matrix and the torque bound."""
        o = self.options
        self.robot = robot
        self.obst = obstacle_term(robot, o["alpha"], o["rho"], "whole-arm", "linear")
        self.barrier = JointLimitBarrier(robot.n, o["mu"], o["q_star"])
        self.data = robot.model.createData()
        self.tau_max = o["tau_max"] * controller.limit
        self.tau_o = np.zeros(robot.n)
        self._cost = float("nan")

    def mass(self, q: np.ndarray) -> np.ndarray:
        """M(q) ``(n, n)``, symmetric."""
        M = pin.crba(self.robot.model, self.data, q)
        return np.triu(M) + np.triu(M, 1).T

    def cost_gradient(self, ctx: ObjectiveContext) -> np.ndarray:
        """``grad H`` ``(n,)``: obstacle potentials and joint barrier (sets the cost)."""
        v1, g1 = self.obst.value_grad_q(ctx)
        v2, g2 = self.barrier.value_grad_q(ctx)
        self._cost = v1 + v2
        return g1 + g2

    def torque(self, kin: Kinematics, grad: np.ndarray) -> np.ndarray:
        """(NS) at the kinematics ``kin`` for the gradient ``grad``, scaled into the bound."""
        o = self.options
        M = self.mass(kin.q)
        NT = null_space_projector(M, kin.J)
        tau = -NT @ (o["gain"] * grad + o["damping"] * (M @ kin.v))
        over = float(np.max(np.abs(tau) / self.tau_max))
        if over > 1.0:
            tau /= over
        return tau

    def command(self, u: ControlInput) -> np.ndarray:
        """tau_o of (NS) at this instant."""
        if not np.isfinite(u.obstacles).all():
            raise MeasurementError(f"obstacle measurement is not finite at t = {u.t:.3f} s")
        ctx = ObjectiveContext(self.robot, u.kin, u.x_ref, u.obstacles, u.radii,
                               segments=u.segments)
        self.tau_o = self.torque(u.kin, self.cost_gradient(ctx))
        return self.tau_o

    def diagnostics(self) -> dict[str, float]:
        """The cost H at the last step."""
        return {"I": self._cost}
