"""Terms of the objective (20) and their gradients with respect to the state xi.

Each term returns its value and ``dI/dxi`` (k,); terms made of per-link or per-joint parts
also return each part's gradient and the joint it belongs to, for the paper's decoupled
gradient (21) ("when i != j, alpha_i and mu_i were set to zero": component j keeps only
link j's obstacle term and joint j's barrier). The gradient with respect to tau_o is then
``dI/dxi @ S`` (11), with S from (14).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin

from .exceptions import ParameterError
from .robot import Kinematics, Robot


@dataclass
class TermValue:
    """Value [-] and gradient ``(k,)``; ``parts`` ``(P, k)`` owned by joints ``owners`` (P,)."""

    value: float
    grad: np.ndarray
    parts: np.ndarray | None = None
    owners: np.ndarray | None = None
    info: dict = field(default_factory=dict)


class ObjectiveContext:
    """What the terms need at one instant; link Jacobians computed at most once.

    The robot's ``data`` must hold this instant's kinematics (``Robot.kinematics``).
    """

    def __init__(self, robot: Robot, kin: Kinematics, x_ref: np.ndarray,
                 obstacles: np.ndarray, radii: np.ndarray):
        self.robot, self.kin, self.x_ref = robot, kin, x_ref
        self.obstacles, self.radii = obstacles, radii
        self.n, self.m = robot.n, robot.m
        self.k = 2 * self.n + self.m
        self._link_end_J: np.ndarray | None = None

    def link_end_jacobians(self) -> np.ndarray:
        """Jacobians of the link end points X_s,i ``(L, 3, n)`` (LOCAL_WORLD_ALIGNED)."""
        if self._link_end_J is None:
            r = self.robot
            self._link_end_J = np.array([
                pin.getFrameJacobian(r.model, r.data, f, pin.LOCAL_WORLD_ALIGNED)[:3]
                for f in r.link_ids
            ])
        return self._link_end_J

    def point_jacobian(self, joint: int, p: np.ndarray) -> np.ndarray:
        """Jacobian ``(3, n)`` of the material point at world position p on ``joint``."""
        r = self.robot
        Jw = pin.getJointJacobian(r.model, r.data, joint, pin.WORLD)
        return Jw[:3] - np.cross(p, Jw[3:], axisa=0, axisb=0, axisc=0)


class Term(ABC):
    """One term of (20)."""

    @abstractmethod
    def evaluate(self, ctx: ObjectiveContext) -> TermValue:
        """Value and gradient at the instant ``ctx``."""


class TrackingTerm(Term):
    """Tracking: ``I_c = 1/2 w e_c^T e_c`` with e_c of (7) (the scalar form of e_c in (20)).

    The paper writes e_c, a vector, in a scalar objective (paper note 10); this is the
    stated choice. ``dI_c/dq = -w e_c^T J``.
    """

    def __init__(self, weight: float = 1.0):
        if not weight >= 0:
            raise ParameterError(f"tracking weight must be non-negative, got {weight}")
        self.w = float(weight)

    def evaluate(self, ctx: ObjectiveContext) -> TermValue:
        """Value and gradient."""
        e = ctx.x_ref - ctx.kin.x
        g = np.zeros(ctx.k)
        g[: ctx.n] = -self.w * (e @ ctx.kin.J)
        return TermValue(0.5 * self.w * float(e @ e), g)


class ObstacleTerm(Term):
    """Obstacle potentials ``sum_i alpha_i / (e_o,i + rho_i)`` of (19)-(20), over all obstacles.

    ``distance="link-ends"``: e_o,i of (18), the squared distance from the obstacle centre
    to the end point of link i. ``distance="whole-arm"``: ``e_o,i = c_i``, the signed
    distance [m] from the obstacle's surface to link i's collision geometry (coal), whose
    gradient is ``-n^T J_p(w_i)`` at the link's witness point w_i. The distance enters
    linearly, not squared as in (18): with e = c^2 the potential's slope
    ``-2 alpha c / (c^2 + rho)^2`` vanishes at contact, so the push fades exactly when the
    obstacle touches the link; with e = c it is largest there (``alpha / rho^2``). Inside
    the geometry (c < 0) the potential continues linearly with that slope, so it stays
    finite and keeps pushing out.
    """

    def __init__(self, robot: Robot, alpha, rho, distance: str = "link-ends"):
        L = len(robot.link_ids)
        self.alpha = _per(alpha, L, "alpha")
        self.rho = _per(rho, L, "rho")
        if np.any(self.rho <= 0):
            raise ParameterError("rho must be positive (it keeps the potential finite)")
        if distance not in ("link-ends", "whole-arm"):
            raise ParameterError(f"unknown distance '{distance}'; choices: link-ends, whole-arm")
        self.distance = distance
        self.robot = robot
        self.L = L
        if distance == "whole-arm":
            self.gmodel = robot.collision_model
            self.gdata = pin.GeometryData(self.gmodel)
            self.link_geoms = []
            for j in robot.link_joint:
                ids = [i for i, g in enumerate(self.gmodel.geometryObjects) if g.parentJoint == j]
                if not ids:
                    raise ParameterError(
                        f"whole-arm distance: no collision geometry on joint "
                        f"'{robot.model.names[j]}'; use distance = 'link-ends'"
                    )
                self.link_geoms.append(ids)
            self.req = coal.DistanceRequest()
            self.req.enable_signed_distance = True
            self.res = coal.DistanceResult()
        # Joint that owns link i in the decoupled gradient: the link's own joint index.
        self.owners = np.array([robot.model.joints[j].idx_v for j in robot.link_joint])

    def distances(self, ctx: ObjectiveContext):
        """e_o ``(K, L)`` and de_o/dq ``(K, L, n)``; whole-arm also returns clearances."""
        K, n = len(ctx.radii), ctx.n
        e = np.zeros((K, self.L))
        de = np.zeros((K, self.L, n))
        clear = np.zeros((K, self.L))
        if self.distance == "link-ends":
            Jl = ctx.link_end_jacobians()
            for o in range(K):
                d = ctx.obstacles[o] - ctx.kin.link_ends  # (L, 3)
                e[o] = np.einsum("ia,ia->i", d, d)
                de[o] = -2.0 * np.einsum("ia,ian->in", d, Jl)
                clear[o] = np.sqrt(e[o]) - ctx.radii[o]
            return e, de, clear
        r = self.robot
        pin.updateGeometryPlacements(r.model, r.data, self.gmodel, self.gdata)
        for o in range(K):
            sphere = coal.Sphere(float(ctx.radii[o]))
            tf = coal.Transform3s(np.eye(3), np.asarray(ctx.obstacles[o], float))
            for i, ids in enumerate(self.link_geoms):
                best = (np.inf, None, None, None)
                for gid in ids:
                    self.res.clear()
                    M = self.gdata.oMg[gid]
                    d = coal.distance(self.gmodel.geometryObjects[gid].geometry,
                                      coal.Transform3s(M.rotation, M.translation), sphere, tf,
                                      self.req, self.res)
                    if d < best[0]:
                        best = (d, self.res.getNearestPoint1().copy(),
                                self.res.normal.copy(), self.gmodel.geometryObjects[gid].parentJoint)
                c, w, nrm, joint = best
                clear[o, i] = c
                e[o, i] = c
                de[o, i] = -(nrm @ ctx.point_jacobian(joint, w))
        return e, de, clear

    def evaluate(self, ctx: ObjectiveContext) -> TermValue:
        """Value, gradient and per-link parts."""
        n, k = ctx.n, ctx.k
        if len(ctx.radii) == 0:
            return TermValue(0.0, np.zeros(k), np.zeros((self.L, k)), self.owners)
        e, de, clear = self.distances(ctx)
        a, rho = self.alpha[None, :], self.rho[None, :]
        if self.distance == "whole-arm":
            # Linear continuation below contact: C1, finite, slope alpha / rho^2.
            inside = e < 0.0
            den = np.where(inside, rho, e + rho)
            pot = np.where(inside, a / rho - a / rho**2 * e, a / den)
            coef = -a / den**2  # dI/de (K, L)
        else:
            den = e + rho
            pot = a / den
            coef = -a / den**2
        value = float(np.sum(pot))
        parts = np.zeros((self.L, k))
        parts[:, :n] = np.einsum("ol,oln->ln", coef, de)
        return TermValue(value, parts.sum(axis=0), parts, self.owners,
                         {"clearance_min": float(clear.min())})


class JointLimitBarrier(Term):
    """Barrier of (20): ``-sum_i 2 mu_i q* / (q_i^2 - q*^2)``, positive inside +-q*.

    Its gradient is ``4 mu_i q* q_i / (q*^2 - q_i^2)^2`` (checked by finite differences;
    (21) prints ``-2 mu_i q* q_i / (...)^2``, paper note 14). At or beyond +-q* the barrier
    is evaluated at ``(1 - 1e-6) q*`` so that it stays finite.
    """

    def __init__(self, n: int, mu, q_star):
        self.mu = _per(mu, n, "mu")
        self.qs = _per(q_star, n, "q_star")
        if np.any(self.qs <= 0):
            raise ParameterError("q_star must be positive")
        self.owners = np.arange(n)

    def evaluate(self, ctx: ObjectiveContext) -> TermValue:
        """Value, gradient and per-joint parts."""
        n, k = ctx.n, ctx.k
        q = np.clip(ctx.kin.q, -(1 - 1e-6) * self.qs, (1 - 1e-6) * self.qs)
        den = self.qs**2 - q**2
        value = float(np.sum(2 * self.mu * self.qs / den))
        g = 4 * self.mu * self.qs * q / den**2
        parts = np.zeros((n, k))
        parts[np.arange(n), np.arange(n)] = g
        grad = np.zeros(k)
        grad[:n] = g
        return TermValue(value, grad, parts, self.owners)


def _per(value, size: int, what: str) -> np.ndarray:
    a = np.asarray(value, float)
    if a.ndim == 0:
        a = np.full(size, float(a))
    if a.shape != (size,) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ParameterError(f"{what} must be non-negative, scalar or {size} values")
    return a
