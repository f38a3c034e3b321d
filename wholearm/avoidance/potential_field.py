"""A classic alternative for comparison: whole-arm repulsive potentials projected into the
task's null space (Khatib 1986; the dynamically consistent null space of Khatib 1987).

Each link is pushed away from each obstacle by the FIRAS potential

    U_i = 1/2 eta (1/c_i - 1/c0)^2      for c_i < c0, 0 beyond,

with c_i the clearance from coal (:mod:`wholearm.distance`, the same whole-arm query as the
gradient flow's), and the joints are kept off their limits by the barrier of (20). The torque
``tau = -dU/dq`` is projected with ``N^T = I - J^T Jbar^T``, ``Jbar = M^-1 J^T (J M^-1 J^T)^-1``,
so that, to first order, it does not disturb the tip, and bounded by the effort limits. No
sensitivities, no optimization: this is what the paper's on-line optimal controller is
measured against (README, "Against a classic alternative").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..controller import SlaveController
from ..distance import WholeArmDistance
from ..exceptions import MeasurementError
from ..objective import JointLimitBarrier, ObjectiveContext
from ..schema import Options, key, option_key
from ..robot import Robot
from . import register
from .base import Avoidance

@dataclass(frozen=True, kw_only=True)
class PotentialFieldOptions(Options):
    """``[controller.potential_field]``: every option has a default."""

    eta: float = option_key(2e-4, "[N m^3] strength of the FIRAS potential (gradient eta / "
                            "c^2 near contact)")
    influence: float = option_key(0.20, "[m] c0: no push beyond this clearance", pos=True)
    mu: float = option_key(0.01, "joint-limit barrier of (20)")
    q_star: float = option_key(2.618, "[rad]", pos=True)
    null_space: bool = key("bool", True, "project into the task's dynamically consistent "
                           "null space")
    tau_max: float = option_key(1.0, "fraction of each effort limit", hi=1.0)


@register
class PotentialField(Avoidance):
    """Repulsive potentials on every link, mapped by J^T and projected into the null space."""

    name = "potential-field"
    option_table = PotentialFieldOptions

    def reset(self, robot: Robot, controller: SlaveController, dt: float) -> None:
        """Distances, barrier and a data for the mass matrix."""
        o = self.options
        self.robot = robot
        self.distance = WholeArmDistance(robot)
        self.barrier = JointLimitBarrier(robot.n, o["mu"], o["q_star"])
        self.data = robot.model.createData()
        self.tau_max = o["tau_max"] * controller.limit
        self.tau_o = np.zeros(robot.n)

    def command(self, u) -> np.ndarray:
        """tau_o at this instant (computed from the state, no internal dynamics)."""
        if not np.isfinite(u.obstacles).all():
            raise MeasurementError(f"obstacle measurement is not finite at t = {u.t:.3f} s")
        o, n = self.options, self.n
        ctx = ObjectiveContext(self.robot, u.kin, u.x_ref, u.obstacles, u.radii,
                               segments=u.segments)
        grad = np.zeros(n)  # dU/dq
        if len(u.radii):
            r = self.distance.query(u.obstacles, u.radii, segments=u.segments)  # this step's data
            c, dc = r.clearance, r.gradient  # (K, L), (K, L, n)
            ce = np.maximum(c, 1e-3)
            w = np.where(c < o["influence"], o["eta"] * (1 / ce - 1 / o["influence"]) / ce**2,
                         0.0)
            grad -= np.einsum("kl,kln->n", w, dc)
        grad += self.barrier.value_grad_q(ctx)[1]
        tau = -grad
        if o["null_space"]:
            J = u.kin.J
            M = pin.crba(self.robot.model, self.data, u.kin.q)
            M = np.triu(M) + np.triu(M, 1).T
            MiJT = np.linalg.solve(M, J.T)
            # Damped inverse: the arm starts at a singular configuration (straight, q = 0).
            Lam = J @ MiJT
            Jbar = MiJT @ np.linalg.inv(Lam + 1e-6 * np.trace(Lam) * np.eye(len(Lam)))
            tau = tau - J.T @ (Jbar.T @ tau)
        self.tau_o = np.clip(tau, -self.tau_max, self.tau_max)
        return self.tau_o
