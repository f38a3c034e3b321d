"""A safety filter in the task's null space: second-order barriers on the self-motion alone.

The gradient flow decides where the arm should go; this filter only checks, every control
period, that the torque about to be sent keeps each link-obstacle clearance and each joint
inside its barrier, and corrects it by the least self-motion acceleration that does. The
correction lies in the task's dynamically consistent null space, so the tip's acceleration
is the PID's (5)-(8) to the model's accuracy: the filter never trades tracking for
clearance, unlike the ``cbf-qp`` baseline (:mod:`wholearm.avoidance.cbf_qp`).

With ``Z`` ``(n, r)`` an orthonormal basis of the kernel of the task Jacobian J, a torque
``dtau = M Z s`` changes the joint acceleration by ``Z s`` and the tip's by ``J Z s = 0``
(``dtau`` lies in the range of ``N^T``: ``N^T M Z = M Z``). For every barrier psi_i (a
clearance ``c - margin`` below ``influence``, or a joint's distance to ``q* - joint_margin``)
the second-order condition of the ``cbf-qp`` baseline (Nguyen and Sreenath 2016)

    psi'' + 2 a psi' + a^2 psi >= 0,   psi'' ~ g_i (q''_0 + Z s)                       (SF)

(``g_i`` = dpsi/dq, ``q''_0 = M^-1 (sat(tau) - C v - G - F v)`` the acceleration the torque
about to be sent gives, ``psi' = g_i v + n . v_obs``) is linear in s: ``(g_i Z) s >= b_i``.
The filter takes the s of least kinetic energy ``s^T Z^T M Z s`` that keeps every condition
and keeps the corrected torque inside the effort limits. With one degree of redundancy
(r = 1: the planar 3R arm with a 2-D task) the conditions are an interval of s, solved in
closed form; when the interval is empty (the arm is pinched from both sides) the filter
does nothing and leaves the way out to the flow. The correction is bounded (``accel_max``,
and none that speeds the self-motion beyond ``speed_max``), and the effort limits bound
it last: a corrected torque never saturates a joint the uncorrected one did not.

References:
    Q. Nguyen and K. Sreenath, "Exponential control barrier functions for enforcing high
    relative-degree safety-critical constraints", ACC 2016.
    O. Khatib, "A unified approach for motion and force control of robot manipulators: the
    operational space formulation", IEEE J. Robotics and Automation, 1987.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from ..distance import WholeArmDistance
from ..exceptions import ParameterError
from ..robot import Robot


class NullSpaceSafetyFilter:
    """The filter (SF) for one robot: :meth:`correct` returns ``dtau = M Z s``.

    Args:
        robot: the slave's model (its collision geometry gives the clearances).
        limit: the effort limits ``(n,)`` [N m] the corrected torque keeps.
        rate: a [1/s] of (SF): the barrier's rate (both roots of its characteristic
            polynomial at -a).
        margin: [m] clearance the barrier keeps.
        influence: [m] a link-obstacle pair enters (SF) below this clearance.
        q_limit: [rad] ``(n,)`` or a number: the joints' barrier at +-q_limit - joint_margin,
            or None for no joint barrier.
        joint_margin: [rad] see q_limit.
        accel_max: [rad/s^2] the largest correction |s| (the self-motion acceleration).
        speed_max: [rad/s] no correction pushes the self-motion faster than this.
        obstacles: whether the link-obstacle clearances enter (SF) (False: the joints only).

    Raises:
        ParameterError: a non-positive rate or influence, or a negative margin.
    """

    def __init__(self, robot: Robot, limit: np.ndarray, rate: float, margin: float = 0.01,
                 influence: float = 0.1, q_limit: np.ndarray | float | None = None,
                 joint_margin: float = 0.05, accel_max: float = math.inf,
                 speed_max: float = math.inf, obstacles: bool = True):
        if not (rate > 0 and math.isfinite(rate)):
            raise ParameterError(f"must be positive, got {rate}", parameter="rate")
        if not (influence > 0 and math.isfinite(influence)):
            raise ParameterError(f"must be positive, got {influence}", parameter="influence")
        if not (margin >= 0 and math.isfinite(margin)):
            raise ParameterError(f"must be non-negative, got {margin}", parameter="margin")
        self.robot = robot
        self.n = robot.n
        self.limit = np.asarray(limit, float)
        self.k1 = 2.0 * rate
        self.k0 = rate * rate
        self.margin = float(margin)
        self.influence = float(influence)
        self.q_max = (None if q_limit is None else
                      np.broadcast_to(np.asarray(q_limit, float), (robot.n,)) - joint_margin)
        if not accel_max > 0:
            raise ParameterError(f"must be positive, got {accel_max}", parameter="accel_max")
        if not speed_max > 0:
            raise ParameterError(f"must be positive, got {speed_max}", parameter="speed_max")
        self.accel_max = float(accel_max)
        self.speed_max = float(speed_max)
        self.obstacles = bool(obstacles)
        self.joint_influence = 0.3  # [rad] a joint's barrier enters (SF) below this
        self.distance = WholeArmDistance(robot)
        self.data = robot.model.createData()
        self.friction = robot.damping
        self.active = 0  # barriers in the last call
        self.correction = 0.0  # |s| of the last call [rad/s^2]
        self.violated = False  # whether the last call's conditions could not all be kept

    def conditions(self, kin, obstacles: np.ndarray, radii: np.ndarray,
                   v_obs: np.ndarray | None, qdd0: np.ndarray,
                   segments: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The active conditions of (SF) as ``G qdd >= b`` rows: G ``(p, n)``, b ``(p,)``,
        with ``b_i = -2 a psi_i' - a^2 psi_i`` (the curvature of c left out)."""
        rows: list[np.ndarray] = []
        rhs: list[np.ndarray] = []
        q, v = kin.q, kin.v
        if len(radii) and self.obstacles:
            r = self.distance.query(obstacles, radii, segments=segments)
            near = r.clearance < self.influence
            if near.any():
                g = r.gradient[near]
                dpsi = g @ v
                if v_obs is not None:
                    k = np.nonzero(near)[0]
                    dpsi = dpsi + np.einsum("pa,pa->p", r.normal[near], v_obs[k])
                rows.append(g)
                rhs.append(-self.k1 * dpsi - self.k0 * (r.clearance[near] - self.margin))
        if self.q_max is not None:
            psi = np.concatenate([self.q_max - q, q + self.q_max])
            near_j = psi < self.joint_influence
            if near_j.any():
                eye = np.eye(self.n)
                rows.append(np.vstack([-eye, eye])[near_j])  # upper, lower
                dpsi = np.concatenate([-v, v])[near_j]
                rhs.append(-self.k1 * dpsi - self.k0 * psi[near_j])
        if not rows:
            return np.zeros((0, self.n)), np.zeros(0)
        G = np.vstack(rows)
        return G, np.concatenate(rhs) - G @ qdd0

    def correct(self, kin, tau: np.ndarray, obstacles: np.ndarray, radii: np.ndarray,
                v_obs: np.ndarray | None = None,
                segments: np.ndarray | None = None) -> np.ndarray:
        """``dtau`` ``(n,)`` [N m] to add to the torque ``tau`` about to be sent (before
        saturation) so that (SF) holds, zero when it holds already.

        Raises:
            ParameterError: the task leaves more than one degree of redundancy (the
                closed-form solution is for r = 1).
        """
        model = self.robot.model
        q, v, J = kin.q, kin.v, kin.J
        tau_s = np.clip(tau, -self.limit, self.limit)
        M = pin.crba(model, self.data, q)
        M = np.triu(M) + np.triu(M, 1).T
        h = pin.nonLinearEffects(model, self.data, q, v) + self.friction * v
        qdd0 = np.linalg.solve(M, tau_s - h)
        G, b = self.conditions(kin, obstacles, radii, v_obs, qdd0, segments)
        self.active = len(b)
        self.violated = False
        self.correction = 0.0
        if not len(b) or np.all(b <= 0.0):
            return np.zeros(self.n)  # s = 0 keeps every condition
        Z = np.linalg.svd(J)[2][J.shape[0]:].T  # (n, r): the kernel of J
        if Z.shape[1] != 1:
            raise ParameterError(f"the null-space safety filter needs one degree of "
                                 f"redundancy, this task leaves {Z.shape[1]}",
                                 parameter="safety_rate")
        z = Z[:, 0]
        a = G @ z
        lo, hi = -math.inf, math.inf
        for i in range(len(b)):
            if abs(a[i]) < 1e-9:
                continue  # the self-motion does not move this barrier
            x = b[i] / a[i]
            if a[i] > 0:
                lo = max(lo, x)
            else:
                hi = min(hi, x)
        if lo <= hi:
            s = min(max(0.0, lo), hi)
        else:  # pinched: no self-motion keeps both; leave the choice to the flow
            self.violated = True
            s = 0.0
        # bounded: at most accel_max, and no push beyond speed_max along the self-motion
        s = min(max(s, -self.accel_max), self.accel_max)
        w = float(z @ v)
        if s * w > 0 and abs(w) >= self.speed_max:
            s = 0.0
        Mz = M @ z
        # the effort limits: |tau_s + Mz s| <= limit, an interval that holds s = 0
        with np.errstate(divide="ignore", invalid="ignore"):
            up = np.where(Mz > 0, (self.limit - tau_s) / Mz, (-self.limit - tau_s) / Mz)
            dn = np.where(Mz > 0, (-self.limit - tau_s) / Mz, (self.limit - tau_s) / Mz)
        ok = np.abs(Mz) > 1e-12
        if ok.any():
            s = min(max(s, float(dn[ok].max())), float(up[ok].min()))
        self.correction = abs(s)
        return Mz * s
