"""Terms of the objective (20) and their gradients with respect to the state xi.

Each term returns its value and ``dI/dxi`` (k,); terms made of per-link or per-joint parts
also return each part's gradient and the joint it belongs to, for the paper's decoupled
gradient (21) ("when i != j, alpha_i and mu_i were set to zero": component j keeps only
link j's obstacle term and joint j's barrier). The gradient with respect to tau_o is then
``dI/dxi @ S`` (11), with S from (14).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from . import _fast
from .distance import WholeArmDistance
from .exceptions import ParameterError
from .robot import Kinematics, Robot
from .schema import finite

if TYPE_CHECKING:
    from .self_motion import ScanJob, ScanResult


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

    __slots__ = ("robot", "kin", "x_ref", "obstacles", "radii", "segments", "estimate", "n",
                 "m", "k", "_link_end_J")

    def __init__(self, robot: Robot, kin: Kinematics, x_ref: np.ndarray,
                 obstacles: np.ndarray, radii: np.ndarray,
                 estimate: tuple[np.ndarray, np.ndarray] | None = None,
                 segments: np.ndarray | None = None):
        self.robot, self.kin, self.x_ref = robot, kin, x_ref
        self.obstacles, self.radii = obstacles, radii
        #: capsules' half-axes ``(K, 3)`` [m], or None when every obstacle is a sphere
        self.segments = segments
        #: the obstacle estimate now, when known: positions ``(K, 3)`` [m] and velocities
        #: ``(K, 3)`` [m/s] (the self-motion planner predicts with them)
        self.estimate = estimate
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


class Term(ABC):
    """One term of (20). Terms here depend on q only, so dI/dxi = [dI/dq, 0, 0].

    A term gives its value and ``dI/dq`` (:meth:`value_grad_q`), with a Gauss-Newton model
    of its Hessian for the Levenberg-Marquardt flow (:meth:`value_grad_hess_q`), its part of
    the paper's decoupled gradient (21) (:meth:`decoupled_gradient`), and, when it has
    one, the compiled kernel of the same arithmetic (:meth:`kernel`).
    """

    #: the term's label in the flow's diagnostics (``I_<name>``)
    name = "term"
    #: whether the Levenberg-Marquardt step's model includes this term's curvature
    curvature_in_step = True

    def kernel(self, ctx: ObjectiveContext):
        """``(function, args)`` of the compiled kernel of this term at ``ctx``, or None.

        ``function(*args, g, H, hessian)`` adds dI/dq to ``g`` ``(n,)`` and, if
        ``hessian``, the Gauss-Newton model to ``H`` ``(n, n)``, and returns the value: the
        arithmetic of :meth:`value_grad_hess_q` (:mod:`wholearm._fast`). A term without a
        kernel is evaluated with numpy on the compiled path too.
        """
        return None

    @abstractmethod
    def value_grad_q(self, ctx: ObjectiveContext) -> tuple[float, np.ndarray]:
        """Value and ``dI/dq`` ``(n,)``: the hot path of the flow."""

    @abstractmethod
    def value_grad_hess_q(self, ctx: ObjectiveContext):
        """Value, ``dI/dq`` ``(n,)`` and a positive semi-definite Gauss-Newton model of the
        Hessian ``d2I/dq2`` ``(n, n)``: for a term ``p(r(q))`` it is ``p'' dr/dq^T dr/dq``
        (the curvature of ``r`` itself is left out, which keeps it positive)."""

    def evaluate(self, ctx: ObjectiveContext) -> TermValue:
        """Value and gradient with respect to xi ``(k,)`` at the instant ``ctx``."""
        value, gq = self.value_grad_q(ctx)
        g = np.zeros(ctx.k)
        g[: ctx.n] = gq
        return TermValue(value, g)

    def decoupled_gradient(self, ctx: ObjectiveContext,
                           Sq: np.ndarray) -> tuple[float, np.ndarray]:
        """Value and the term's part of the paper's decoupled gradient (21) ``(n,)``.

        Component j keeps only the parts owned by joint j ("when i != j, alpha_i and mu_i
        were set to zero"); a term without parts is not decoupled: ``dI/dq S_q``.
        """
        value, g = self.value_grad_q(ctx)
        return value, g @ Sq


class TrackingTerm(Term):
    """Tracking: ``I_c = 1/2 w e_c^T e_c`` with e_c of (7) (the scalar form of e_c in (20)).

    The paper writes e_c, a vector, in a scalar objective (paper note 10); this is the
    stated choice. ``dI_c/dq = -w e_c^T J``. w is in 1/m^2 (the value is dimensionless).
    """

    name = "track"

    def __init__(self, weight: float = 1.0):
        if not (finite(weight) and weight >= 0):
            raise ParameterError(f"tracking weight must be finite and non-negative, got {weight}",
                                 parameter="weight")
        self.w = float(weight)

    def value_grad_q(self, ctx: ObjectiveContext) -> tuple[float, np.ndarray]:
        """Value and gradient."""
        e = ctx.x_ref - ctx.kin.x
        return 0.5 * self.w * float(e @ e), (-self.w * e) @ ctx.kin.J

    def value_grad_hess_q(self, ctx: ObjectiveContext):
        """Value, gradient and ``w J^T J``."""
        e = ctx.x_ref - ctx.kin.x
        J = ctx.kin.J
        return 0.5 * self.w * float(e @ e), (-self.w * e) @ J, self.w * (J.T @ J)

    def kernel(self, ctx: ObjectiveContext):
        """:func:`wholearm._fast.tracking_terms` with e_c, J and w."""
        return _fast.tracking_terms, (ctx.x_ref - ctx.kin.x, ctx.kin.J, self.w)


class ObstacleTerm(Term):
    """Obstacle potentials ``sum_i alpha_i / (e_o,i + rho_i)`` of (19)-(20), over all obstacles.

    e_o,i measures how near obstacle k is to link i. Each subclass fixes that measure, and
    with it the unit of alpha and rho (both in the unit of e, :attr:`unit`, so that each
    potential is dimensionless): :class:`LinkEndTerm` (m^2, (18) as printed),
    :class:`ClearanceTerm` (m) and :class:`SquaredClearanceTerm` (m^2).
    :func:`obstacle_term` picks one from the options ``distance`` and ``whole_arm_form``.
    """

    name = "obstacle"
    #: the unit of e_o, and so of alpha and rho
    unit = ""
    #: whether the potential continues linearly below contact (e < 0)
    linear_inside = False
    #: whether e_o is defined for capsule obstacles (the whole-arm clearance is)
    capsules = False

    def __init__(self, robot: Robot, alpha, rho):
        L = len(robot.link_ids)
        self.alpha = _per(alpha, L, "alpha", self.unit)
        self.rho = _per(rho, L, "rho", self.unit)
        if np.any(self.rho <= 0):
            raise ParameterError(f"rho must be positive (it keeps the potential finite) "
                                 f"[{self.unit}]", parameter="rho")
        self.robot = robot
        self.L = L
        self.last_clearance = float("nan")
        # Joint that owns link i in the decoupled gradient: the link's own joint index.
        self.owners = np.array([robot.model.joints[j].idx_v for j in robot.link_joint])
        self._no_eo = np.zeros((0, L))
        self._no_de = np.zeros((0, L, robot.n))

    @abstractmethod
    def distances(self, ctx: ObjectiveContext):
        """e_o ``(K, L)`` [:attr:`unit`], de_o/dq ``(K, L, n)`` and the clearances ``(K, L)``
        [m]; sets :attr:`last_clearance`."""

    def _potential(self, ctx: ObjectiveContext):
        """Value, dI/de ``(K, L)``, de/dq ``(K, L, n)`` and the smallest clearance."""
        e, de, clear = self.distances(ctx)
        a, rho = self.alpha, self.rho
        cmin = float(clear.min())
        if self.linear_inside and cmin < 0.0:
            # Linear continuation below contact: C1, finite, slope alpha / rho^2.
            inside = e < 0.0
            den = np.where(inside, rho, e + rho)
            pot = np.where(inside, a / rho - a / rho**2 * e, a / den)
        else:
            den = e + rho
            pot = a / den
        self._den = den  # (K, L): e + rho, or rho below contact (the Hessian model reads it)
        return float(pot.sum()), -a / (den * den), de, cmin

    def value_grad_hess_q(self, ctx: ObjectiveContext):
        """Value, gradient and ``sum p''(e) de^T de`` with ``p = alpha / (e + rho)``.

        Below contact, where the potential continues linearly, the curvature at contact
        ``2 alpha / rho^3`` is kept, so that the model does not lose the obstacle there.
        """
        n = ctx.n
        if len(ctx.radii) == 0:
            self.last_clearance = float("nan")
            return 0.0, np.zeros(n), np.zeros((n, n))
        value, coef, de, _ = self._potential(ctx)
        curv = 2.0 * self.alpha / self._den**3  # (K, L)
        D = de.reshape(-1, n)
        return value, coef.ravel() @ D, (D.T * curv.ravel()) @ D

    def value_grad_q(self, ctx: ObjectiveContext) -> tuple[float, np.ndarray]:
        """Value and dI/dq."""
        if len(ctx.radii) == 0:
            self.last_clearance = float("nan")
            return 0.0, np.zeros(ctx.n)
        value, coef, de, _ = self._potential(ctx)
        return value, coef.ravel() @ de.reshape(-1, ctx.n)

    def kernel(self, ctx: ObjectiveContext):
        """:func:`wholearm._fast.potential_terms` with e_o, de_o/dq, alpha, rho and whether
        the potential continues linearly inside."""
        if len(ctx.radii):
            eo, de, _ = self.distances(ctx)
        else:
            self.last_clearance = math.nan
            eo, de = self._no_eo, self._no_de
        return _fast.potential_terms, (eo, de, self.alpha, self.rho, self.linear_inside)

    def decoupled_gradient(self, ctx: ObjectiveContext,
                           Sq: np.ndarray) -> tuple[float, np.ndarray]:
        """(21): component j keeps the potentials of link j (the parts joint j owns)."""
        n = ctx.n
        ov = self.evaluate(ctx)
        own = np.zeros((n, ctx.k))
        np.add.at(own, ov.owners, ov.parts)
        return ov.value, np.einsum("jq,qj->j", own[:, :n], Sq)

    def evaluate(self, ctx: ObjectiveContext) -> TermValue:
        """Value, gradient and per-link parts."""
        n, k = ctx.n, ctx.k
        parts = np.zeros((self.L, k))
        if len(ctx.radii) == 0:
            return TermValue(0.0, np.zeros(k), parts, self.owners)
        value, coef, de, cmin = self._potential(ctx)
        parts[:, :n] = (coef[:, :, None] * de).sum(axis=0)
        return TermValue(value, parts.sum(axis=0), parts, self.owners, {"clearance_min": cmin})


class LinkEndTerm(ObstacleTerm):
    """(19)-(20) with e_o,i of (18): the squared distance [m^2] from the obstacle centre to
    the end point X_s,i of link i. alpha and rho are in m^2 (the paper's 0.002 and 0.001).

    The reported clearance is the centre distance less the radius [m]; de/dq is
    ``-2 (x_o - X_s,i)^T J(X_s,i)``.
    """

    unit = "m^2"

    def distances(self, ctx: ObjectiveContext):
        """e_o ``(K, L)`` [m^2], de_o/dq ``(K, L, n)`` and the clearances ``(K, L)`` [m]."""
        K, n = len(ctx.radii), ctx.n
        e = np.zeros((K, self.L))
        de = np.zeros((K, self.L, n))
        clear = np.zeros((K, self.L))
        Jl = ctx.link_end_jacobians()
        for o in range(K):
            d = ctx.obstacles[o] - ctx.kin.link_ends  # (L, 3)
            e[o] = np.einsum("ia,ia->i", d, d)
            de[o] = -2.0 * np.einsum("ia,ian->in", d, Jl)
            clear[o] = np.sqrt(e[o]) - ctx.radii[o]
        self.last_clearance = float(clear.min())
        return e, de, clear


class ClearanceTerm(ObstacleTerm):
    """(19)-(20) with ``e_o,i = c_i``, the signed clearance [m] from the obstacle's surface
    to link i's collision geometry (:mod:`wholearm.distance`); alpha and rho are in m.

    The clearance enters linearly, not squared as in (18): with e = c^2 the potential's
    slope ``-2 alpha c / (c^2 + rho)^2`` vanishes at contact, so the push fades exactly when
    the obstacle touches the link; with e = c it is largest there (``alpha / rho^2``).
    Inside the geometry (c < 0) the potential continues linearly with that slope, so it
    stays finite and keeps pushing out.

    ``far_field`` [m] (None: off), ``far_drift`` [m] and ``far_budget`` are the query's
    far-field broad phase (:class:`wholearm.distance.WholeArmDistance`): a pair farther
    apart than ``far_field`` is held on its last witness point, within ``2 far_drift`` of
    its clearance while the budget keeps up, and computed again once its obstacle has moved
    ``far_drift`` on the link (at most ``far_budget`` pairs a step, the most moved first).
    Every clearance up to ``far_field`` is exact at each step.

    Raises:
        ParameterError: a link carries no collision geometry, or a bad ``far_field``,
            ``far_drift`` or ``far_budget``.
    """

    unit = "m"
    linear_inside = True
    capsules = True

    def __init__(self, robot: Robot, alpha, rho, far_field: float | None = None,
                 far_drift: float = 0.001, far_budget: int = 8):
        super().__init__(robot, alpha, rho)
        try:
            self.query = WholeArmDistance(robot, far_field=far_field, far_drift=far_drift,
                                          far_budget=far_budget)
        except ParameterError as exc:
            if exc.parameter in ("far_field", "far_drift", "far_budget"):
                raise
            raise ParameterError(f"{exc}; use distance = 'link-ends'",
                                 parameter="distance") from None

    def distances(self, ctx: ObjectiveContext):
        """e_o = c ``(K, L)`` [m], dc/dq ``(K, L, n)`` and the clearances ``(K, L)`` [m]."""
        r = self.query.query(ctx.obstacles, ctx.radii, segments=ctx.segments)
        self.last_clearance = r.min
        return r.clearance, r.gradient, r.clearance


class SquaredClearanceTerm(ClearanceTerm):
    """(19)-(20) with (18)'s square kept on the whole-arm clearance: ``e_o,i = max(c_i, 0)^2``
    [m^2]; alpha and rho are in m^2. For comparison with :class:`ClearanceTerm`."""

    unit = "m^2"
    linear_inside = False

    def distances(self, ctx: ObjectiveContext):
        """e_o ``(K, L)`` [m^2], de_o/dq ``(K, L, n)`` and the clearances ``(K, L)`` [m]."""
        _, de, clear = super().distances(ctx)
        cp = np.maximum(clear, 0.0)
        return cp * cp, (2.0 * cp)[:, :, None] * de, clear


class InfluenceClearanceTerm(ClearanceTerm):
    """An obstacle potential that ends at an influence distance d0 (not the paper's form).

    ``p(c) = alpha (1/(c + rho) - 1/(d0 + rho))^2`` for ``0 <= c < d0``, zero beyond d0,
    and below contact continued linearly with its slope at contact (alpha in m^2, rho and
    d0 in m). Its Gauss-Newton step on one pair, ``-(c + rho) (1 - (c + rho)/(d0 + rho))``,
    goes to zero at d0: an obstacle beyond d0 asks for no motion at all. With (19)'s
    ``alpha / (c + rho)`` the Levenberg-Marquardt step is ``-(c + rho) / 2`` whatever alpha
    and however far the obstacle, so on a spatial arm distant obstacles drive the free
    joints as fast as near ones (README "Spatial arms").
    """

    unit = "m^2"
    linear_inside = True

    def __init__(self, robot: Robot, alpha, rho, influence: float):
        super().__init__(robot, alpha, rho)
        if not (finite(influence) and influence > 0):
            raise ParameterError(f"influence must be positive and finite, got {influence}",
                                 parameter="influence")
        self.d0 = float(influence)
        self.query.influence = self.d0  # the broad phase: pairs beyond d0 are not computed

    def kernel(self, ctx: ObjectiveContext):
        """None: evaluated with numpy on the compiled path too."""
        return None

    def _pieces(self, ctx: ObjectiveContext):
        e, de, clear = self.distances(ctx)
        a, rho = self.alpha, self.rho
        cc = np.clip(e, 0.0, self.d0)  # the potential's argument; linear below 0
        den = cc + rho
        r = 1.0 / den - 1.0 / (self.d0 + rho)  # >= 0, zero at and beyond d0
        dr = -1.0 / (den * den)
        pot = a * r * r
        slope = 2.0 * a * r * dr  # dp/dc
        inside = e < 0.0
        pot = np.where(inside, pot + slope * e, pot)
        return float(pot.sum()), slope, de, float(clear.min()), 2.0 * a * dr * dr

    def _potential(self, ctx: ObjectiveContext):
        value, slope, de, cmin, _ = self._pieces(ctx)
        return value, slope, de, cmin

    def value_grad_hess_q(self, ctx: ObjectiveContext):
        """Value, gradient and the Gauss-Newton model ``2 alpha r'(c)^2 dc^T dc`` (zero
        beyond d0)."""
        n = ctx.n
        if len(ctx.radii) == 0:
            self.last_clearance = float("nan")
            return 0.0, np.zeros(n), np.zeros((n, n))
        value, slope, de, _, curv = self._pieces(ctx)
        curv = np.where(slope != 0.0, curv, 0.0)
        D = de.reshape(-1, n)
        return value, slope.ravel() @ D, (D.T * curv.ravel()) @ D


def obstacle_term(robot: Robot, alpha, rho, distance: str = "link-ends",
                  whole_arm_form: str = "linear", influence: float = 0.1,
                  far_field: float | None = None, far_drift: float = 0.001,
                  far_budget: int = 8) -> ObstacleTerm:
    """The obstacle term of the options ``distance`` and ``whole_arm_form``.

    ``"link-ends"``: :class:`LinkEndTerm` (alpha, rho in m^2); ``"whole-arm"`` with
    ``"linear"``: :class:`ClearanceTerm` (m; with its far field, ``far_field``,
    ``far_drift`` and ``far_budget``, which the other terms do not take), with
    ``"squared"``:
    :class:`SquaredClearanceTerm` (m^2), with ``"influence"``:
    :class:`InfluenceClearanceTerm` (alpha in m^2, zero beyond ``influence`` [m]).

    Raises:
        ParameterError: an unknown choice, or bad alpha or rho.
    """
    if distance not in ("link-ends", "whole-arm"):
        raise ParameterError(f"unknown distance '{distance}'; choices: link-ends, whole-arm",
                             parameter="distance")
    if whole_arm_form not in ("linear", "squared", "influence"):
        raise ParameterError(
            f"unknown whole_arm_form '{whole_arm_form}'; choices: linear, squared, influence",
            parameter="whole_arm_form")
    cls = obstacle_term_class(distance, whole_arm_form)
    if cls is InfluenceClearanceTerm:
        return InfluenceClearanceTerm(robot, alpha, rho, influence)
    if cls is ClearanceTerm:
        return ClearanceTerm(robot, alpha, rho, far_field, far_drift, far_budget)
    return cls(robot, alpha, rho)


def obstacle_term_class(distance: str, whole_arm_form: str = "linear") -> type[ObstacleTerm]:
    """The class of :func:`obstacle_term` for these options (its :attr:`~ObstacleTerm.unit`
    is the unit of alpha and rho; with ``"influence"``, of alpha, rho being in m)."""
    if distance == "link-ends":
        return LinkEndTerm
    return {"squared": SquaredClearanceTerm,
            "influence": InfluenceClearanceTerm}.get(whole_arm_form, ClearanceTerm)


class JointLimitBarrier(Term):
    """Barrier of (20): ``-sum_i 2 mu_i q* / (q_i^2 - q*^2)``, positive inside +-q*.

    Its gradient is ``4 mu_i q* q_i / (q*^2 - q_i^2)^2`` (checked by finite differences;
    (21) prints ``-2 mu_i q* q_i / (...)^2``, paper note 14). At or beyond +-q* the barrier
    is evaluated at ``(1 - 1e-6) q*`` so that it stays finite. ``center`` shifts the
    interval to ``center +- q*`` (asymmetric limits, such as a spatial arm's), with q_i
    measured from it; the paper's symmetric case is ``center = 0``.
    """

    name = "barrier"
    #: Newton's step on a barrier stops at its quadratic model's minimum, a small fraction
    #: of the way back from the limit: the LM flow takes it through its gradient only
    #: (:meth:`GradientFlow.lm_step <wholearm.avoidance.gradient_flow.GradientFlow.lm_step>`)
    curvature_in_step = False

    def __init__(self, n: int, mu, q_star, center=0.0):
        self.mu = _per(mu, n, "mu")
        self.qs = _per(q_star, n, "q_star")
        c = np.broadcast_to(np.asarray(center, float), (n,)).copy()
        if not np.all(np.isfinite(c)):
            raise ParameterError("the barrier's centre must be finite", parameter="center")
        self.center = c
        if np.any(self.qs <= 0):
            raise ParameterError("q_star must be positive", parameter="q_star")
        self.owners = np.arange(n)
        self.qs2 = self.qs**2
        self.q_in = (1 - 1e-6) * self.qs  # where the barrier is evaluated at or beyond q*
        self._den_min = float(np.min(self.qs2 - self.q_in**2))
        self.c1 = 2 * self.mu * self.qs  # value: sum c1 / (q*^2 - q^2)
        self.c2 = 4 * self.mu * self.qs  # gradient: c2 q / (q*^2 - q^2)^2

    def kernel_args(self, q: np.ndarray) -> tuple[np.ndarray, ...]:
        """The arguments of :func:`wholearm._fast.barrier_terms` at joint positions q:
        ``(q - center, q*^2, q_in, c1, c2)``."""
        return (q - self.center, self.qs2, self.q_in, self.c1, self.c2)

    def kernel(self, ctx: ObjectiveContext):
        """:func:`wholearm._fast.barrier_terms` with :meth:`kernel_args`."""
        return _fast.barrier_terms, self.kernel_args(ctx.kin.q)

    def decoupled_gradient(self, ctx: ObjectiveContext,
                           Sq: np.ndarray) -> tuple[float, np.ndarray]:
        """(21): joint j's barrier depends on q_j only, ``dI_j/dq_j dq_j/dtau_o,j``."""
        value, g = self.value_grad_q(ctx)
        return value, g * np.diag(Sq)

    def value_grad_q(self, ctx: ObjectiveContext) -> tuple[float, np.ndarray]:
        """Value and dI/dq."""
        q = ctx.kin.q - self.center
        den = self.qs2 - q * q
        if den.min() <= self._den_min:  # at or beyond +-q*: evaluate just inside
            q = np.clip(q, -self.q_in, self.q_in)
            den = self.qs2 - q * q
        return float((self.c1 / den).sum()), self.c2 * q / (den * den)

    def value_grad_hess_q(self, ctx: ObjectiveContext):
        """Value, gradient and the diagonal Hessian ``c2 (den + 4 q^2) / den^3``."""
        value, g = self.value_grad_q(ctx)
        q = np.clip(ctx.kin.q - self.center, -self.q_in, self.q_in)
        den = self.qs2 - q * q
        return value, g, np.diag(self.c2 * (den + 4 * q * q) / den**3)

    def evaluate(self, ctx: ObjectiveContext) -> TermValue:
        """Value, gradient and per-joint parts (joint i's barrier depends on q_i only)."""
        tv = super().evaluate(ctx)
        tv.owners = self.owners
        return tv


def _per(value, size: int, what: str, unit: str = "") -> np.ndarray:
    a = np.asarray(value, float)
    if a.ndim == 0:
        a = np.full(size, float(a))
    if a.shape != (size,) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ParameterError(f"{what} must be non-negative, scalar or {size} values"
                             + (f" [{unit}]" if unit else ""), parameter=what)
    return a


def _slowed_near_limits(v: np.ndarray, q: np.ndarray, lower: np.ndarray,
                        upper: np.ndarray, zone: float) -> np.ndarray:
    """The drive's velocity v scaled down to zero as a joint it moves comes within
    ``zone`` [rad] of its limit: the drive never pushes a joint out."""
    moving = np.abs(v) > 1e-9
    room = np.where(v > 0, upper - q, q - lower)[moving]
    if len(room):
        v *= float(np.clip(room.min() / zone, 0.0, 1.0))
    return v


def _self_motion_number(what: str, value, *, positive: bool = True) -> float:
    """``value`` as a float, refused with a ParameterError keyed ``what`` unless finite and
    positive (``positive=False``: non-negative): the self-motion terms' numeric options."""
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        v = math.nan
    if not (finite(v) and (v > 0 if positive else v >= 0)):
        raise ParameterError(f"self-motion {what} must be "
                             f"{'positive' if positive else 'non-negative'}, got {value!r}",
                             parameter=what)
    return v


class SelfMotionTerm(Term):
    """A pull along the self-motion toward the best posture found by a scan.

    Every ``period`` [s] a :class:`~wholearm.self_motion.SelfMotionScan` follows the
    self-motion curve of the current reference both ways with the measured obstacles, and
    returns the direction of the posture with the largest clearance reachable without
    passing closer to an obstacle than now. Until the next scan this term adds
    ``g = -w s n(q) min(1, d / d0)`` to dI/dq: n(q) is the null vector of J (the cross
    product of its two rows, continuous in q), s the scan's direction and d the remaining
    arc length [rad]. It is a direction field rather than a potential (its value is
    reported as ``w d``), with the Gauss-Newton model ``(w / d0) n n^T``. Requires one
    degree of redundancy (the planar 3R arm with a 2-D task).

    With ``chunks`` > 0 a scan is spread over control steps (:class:`~wholearm.self_motion.
    ScanJob`): the step that starts a period copies the reference, the obstacles, q and
    n(q) of that instant and computes the postures of the first of ``chunks`` slices of
    the grid; each
    following step (:meth:`update`) does one more part, and the step of the last part,
    ``2 chunks + 3`` steps after the start, takes the decision: the one :meth:`scan
    <wholearm.self_motion.SelfMotionScan.scan>` gives for the inputs of the start, bit for
    bit, measured from the posture of the start. Until then the previous decision holds. A
    scan not finished when the next period starts is finished first. ``chunks = 0``: the
    whole scan in the step that starts the period, its decision at once. ``backend`` is
    the scan's clearance backend (the same values either way; the flow passes its own).
    """

    def __init__(self, robot: Robot, weight: float, period: float = 0.1, d0: float = 0.3,
                 q_limit=None, mode: str = "scan", planner: dict | None = None,
                 drive_speed: float = 1.5, drive_lead: float = 0.5, chunks: int = 0,
                 foresight_s: float = 0.0, foresight_slack: float = 0.02,
                 joint_floor: float = 0.0, urgency: float = 0.0,
                 foresight_reach: float = 0.0, foresight_max_s: float = 4.0,
                 timed: bool = False, foresight_samples: int = 4,
                 backend: str | None = None, reverse_margin: float = 0.0,
                 rise_rate: float = 0.0, joint_reserve: float = 0.0, cap: float = 0.12,
                 reference_s: float = 0.0, evidence: float = 0.0, room: float = 0.0):
        from .exceptions import ModelError
        from .planar import PlanarArm
        from .self_motion import SelfMotionPlanner, SelfMotionScan

        try:
            arm = PlanarArm.from_robot(robot)
        except ModelError as exc:
            raise ParameterError(f"the self-motion scan needs a planar 3R arm: {exc}",
                                 parameter="robot") from None
        self.w = _self_motion_number("weight", weight, positive=False)
        self.period = _self_motion_number("period", period)
        self.d0 = _self_motion_number("d0", d0)
        if mode not in ("scan", "plan"):
            raise ParameterError(f"self-motion mode must be 'scan' or 'plan', got {mode!r}")
        self.mode = mode
        self.drive_speed = _self_motion_number("drive_speed", drive_speed)
        self.drive_lead = _self_motion_number("drive_lead", drive_lead)
        self.reverse_margin = _self_motion_number("reverse_margin", reverse_margin,
                                                  positive=False)
        rise_rate = _self_motion_number("rise_rate", rise_rate, positive=False)
        reserve = _self_motion_number("joint_reserve", joint_reserve, positive=False)
        cap = _self_motion_number("cap", cap)
        self.scanner = SelfMotionScan(arm, q_limit=q_limit, foresight_s=foresight_s,
                                      foresight_slack=foresight_slack,
                                      joint_floor=joint_floor, urgency=urgency,
                                      foresight_reach=foresight_reach,
                                      foresight_max_s=foresight_max_s,
                                      foresight_samples=foresight_samples,
                                      arrival_speed=drive_speed if timed else 0.0,
                                      backend=backend, rise=rise_rate * self.period,
                                      joint_reserve=reserve,  # the drive reads its limits
                                      cap=cap, reference_s=reference_s, room=room)
        if isinstance(chunks, bool) or not isinstance(chunks, int) \
                or not 0 <= chunks <= self.scanner.P:
            raise ParameterError(f"self-motion chunks must be an integer in [0, "
                                 f"{self.scanner.P}], got {chunks!r}", parameter="chunks")
        self.chunks = chunks
        self.job: ScanJob | None = None  # the scan under way
        self._job_null = np.zeros(robot.n)  # n(q) at its start
        self.planner = (SelfMotionPlanner(arm, q_limit=q_limit, backend=backend,
                                          **(planner or {}))
                        if mode == "plan" else None)
        self.plan = None  # the last PlanResult
        self.next_t = -math.inf
        self.sign = 0.0  # direction along the cross-product null vector
        self.dist = 0.0
        self.q_scan = np.zeros(robot.n)
        self.scans = 0
        self._ref_last: tuple[float, np.ndarray] | None = None  # (t, x_ref) of the last scan
        #: [m s] the evidence rule's threshold (0: off, :meth:`_weigh`)
        self.evidence = _self_motion_number("evidence", evidence, positive=False)
        self._evidence: dict[float, float] = {}  # each way's summed advantage [m s]

    @staticmethod
    def _null(J: np.ndarray) -> np.ndarray:
        n = np.cross(J[0], J[1])
        return n / max(float(np.linalg.norm(n)), 1e-12)

    def update(self, ctx: ObjectiveContext, t: float) -> None:
        """Start a scan if ``period`` has passed since the last one started; do the next
        part of the scan under way (``chunks`` > 0), and decide when it is done."""
        if t >= self.next_t:
            if self.job is not None:  # the last scan has not finished in its period
                self._decide(self.job.finish(), self.job.q, self._job_null)
                self.job = None
            self.next_t = t + self.period
            self.scans += 1
            if self.planner is not None:
                self._follow_plan(ctx)
                return
            obstacles, vel = ctx.obstacles, None
            if self.scanner.foresight_s > 0 and ctx.estimate is not None:
                obstacles, vel = ctx.estimate  # the estimate now, and its velocities
            xd = self._reference_velocity(ctx.x_ref, t)
            if self.chunks == 0:
                r = self.scanner.scan(ctx.kin.q, ctx.x_ref, obstacles, ctx.radii, vel, xd)
                self._decide(r, ctx.kin.q, self._null(ctx.kin.J))
                return
            self.job = self.scanner.start(ctx.kin.q, ctx.x_ref, obstacles, ctx.radii,
                                          self.chunks, vel, xd)
            self._job_null = self._null(ctx.kin.J)
        if self.job is not None and self.job.step():
            assert self.job.result is not None
            self._decide(self.job.result, self.job.q, self._job_null)
            self.job = None

    def _reference_velocity(self, x_ref: np.ndarray, t: float) -> np.ndarray | None:
        """The reference's velocity over the last scan period [m/s] (the difference of the
        references the scans started at), or None at the first scan or with
        ``reference_s = 0``."""
        if self.scanner.reference_s <= 0:
            return None
        last, self._ref_last = self._ref_last, (t, np.array(x_ref, float))
        if last is None or not t > last[0]:
            return None
        return (self._ref_last[1] - last[1]) / (t - last[0])

    def _decide(self, r: ScanResult, q: np.ndarray, n: np.ndarray) -> None:
        """Take the direction and distance of scan ``r`` made from posture q, where the
        null vector was n."""
        align = float(np.sign(n @ r.tangent))  # the scan's +1 direction against n(q)
        direction, self.dist = r.choose(int(self.sign * align), self.scanner.margin,
                                        self.reverse_margin)
        if self.evidence > 0:
            direction, self.dist = self._weigh(r, align, direction, self.dist)
        self.sign = direction * align
        self.q_scan = q.copy()

    def _weigh(self, r: ScanResult, align: float, direction: int,
               dist: float) -> tuple[int, float]:
        """The evidence rule (``evidence`` h [m s]): each way's advantage over staying,
        ``score - per_rad bias d - current``, is summed over the scans while it lasts
        (``E = max(0, E + period advantage)``, a one-sided CUSUM, kept by the way's
        direction along n(q)); a scan that would stay takes the way whose sum has reached
        h. A way that stays a little better for long is taken, as one much better at
        once is; a noisy advantage that swings about zero is not."""
        per_rad = self.scanner.per_rad * r.bias
        seen = {}
        for s, v, d in r.options:
            key = s * align
            adv = v - per_rad * d - r.current
            seen[key] = (max(0.0, self._evidence.get(key, 0.0) + self.period * adv), s, d)
        self._evidence = {k: e for k, (e, _, _) in seen.items()}
        if direction != 0 or not seen:
            return direction, dist
        e, s, d = max(seen.values())
        return (s, d) if e >= self.evidence else (direction, dist)

    def _follow_plan(self, ctx: ObjectiveContext) -> None:
        """Plan again and pull toward the planned posture at the lead time."""
        if ctx.estimate is not None:
            pos, vel = ctx.estimate
        else:
            pos, vel = ctx.obstacles, np.zeros((len(ctx.radii), 3))
        q = ctx.kin.q
        self.plan = p = self.planner.plan(q, ctx.x_ref, pos, vel, ctx.radii)
        self.q_scan = q.copy()
        if p.target is None:
            self.sign, self.dist = 0.0, 0.0
            return
        d = p.target - q
        d -= (2 * math.pi) * np.rint(d / (2 * math.pi))
        along = float(self._null(ctx.kin.J) @ d)
        self.sign = float(np.sign(along))
        self.dist = abs(along)

    #: [rad] the drive slows down over this last stretch before a joint limit
    LIMIT_ZONE = 0.3

    def velocity_reference(self, kin: Kinematics) -> np.ndarray:
        """The self-motion velocity toward the chosen posture ``(n,)`` [rad/s]:
        ``s n(q) min(drive_speed, d / drive_lead)`` with d the arc still to go (zero when
        the scan or the plan chose to stay), scaled down to zero as a joint it moves comes
        within ``LIMIT_ZONE`` of its limit (the scan's limits): the drive never pushes a
        joint out; the barrier of (20) keeps acting through the flow."""
        if self.sign == 0.0:
            return np.zeros(len(kin.q))
        n = self._null(kin.J)
        q = kin.q
        # the distance still to go: progress counts with its sign (moving back adds to it)
        left = max(self.dist - self.sign * float(n @ (q - self.q_scan)), 0.0)
        v = (self.sign * min(self.drive_speed, left / self.drive_lead)) * n
        return _slowed_near_limits(v, q, self.scanner.lower, self.scanner.upper,
                                   self.LIMIT_ZONE)

    def value_grad_hess_q(self, ctx: ObjectiveContext):
        """Value ``w d``, the pull and its Gauss-Newton model."""
        nq = ctx.n
        if self.sign == 0.0 or self.w == 0.0:
            return 0.0, np.zeros(nq), np.zeros((nq, nq))
        n = self._null(ctx.kin.J)
        # the distance still to go, as the drive counts it: moving back adds to it
        left = max(self.dist - self.sign * float(n @ (ctx.kin.q - self.q_scan)), 0.0)
        g = (-self.w * self.sign * min(1.0, left / self.d0)) * n
        return self.w * left, g, (self.w / self.d0) * np.outer(n, n)

    def value_grad_q(self, ctx: ObjectiveContext) -> tuple[float, np.ndarray]:
        """Value and pull."""
        v, g, _ = self.value_grad_hess_q(ctx)
        return v, g


class SpatialSelfMotionTerm(Term):
    """The self-motion scan and drive of a spatial arm (:mod:`wholearm.spatial_motion`).

    Every ``period`` [s] a :class:`~wholearm.spatial_motion.SpatialScan` samples the
    self-motion manifold around q at the reference and chooses the best posture; until the
    next scan the drive (:meth:`velocity_reference`) asks for a null-space velocity toward
    it, which the flow's null-space damping tracks (``self_motion_drive = "damping"``),
    slowed to zero as a joint it moves comes within ``LIMIT_ZONE`` of its limit. It adds
    nothing to the flow's gradient (value 0): the drive alone moves the arm there.
    """

    name = "self_motion"
    LIMIT_ZONE = SelfMotionTerm.LIMIT_ZONE

    def __init__(self, robot: Robot, period: float = 0.1, drive_speed: float = 1.5,
                 drive_lead: float = 0.5, per_step: int = 0, **scan):
        from .spatial_motion import SpatialScan

        self.period = _self_motion_number("period", period)
        self.drive_speed = _self_motion_number("drive_speed", drive_speed)
        self.drive_lead = _self_motion_number("drive_lead", drive_lead)
        if not (isinstance(per_step, int) and per_step >= 0):
            raise ParameterError(f"samples per step must be a non-negative integer, got "
                                 f"{per_step!r}", parameter="per_step")
        #: samples of a scan done per control step (0: the whole scan in one step)
        self.per_step = per_step
        self.scanner = SpatialScan(robot, **scan)
        self.target: np.ndarray | None = None
        self.next_t = -math.inf
        self.scans = 0
        self.last = None  # the last SpatialScanResult
        self.job = None  # a scan under way (SpatialScan.parts), or None

    def update(self, ctx: ObjectiveContext, t: float) -> None:
        """Scan again once ``period`` has passed since the last scan; with ``per_step``
        > 0 a scan is spread over steps, ``per_step`` samples a step (its setup is the
        first), and its choice replaces the target when it ends. A scan still under way
        when the next period starts is finished at once."""
        if self.job is not None:
            self._advance(self.per_step if t < self.next_t else 0)
        if t < self.next_t:
            return
        self.next_t = t + self.period
        self.scans += 1
        obstacles, vel = ctx.obstacles, None
        if len(self.scanner.taus) and ctx.estimate is not None:
            obstacles, vel = ctx.estimate  # the estimate now, and its velocities
        self.job = self.scanner.parts(ctx.kin.q, ctx.x_ref, obstacles, ctx.radii, vel,
                                      segments=ctx.segments)
        self._advance(self.per_step)

    def _advance(self, parts: int) -> None:
        """Run ``parts`` parts of the scan under way (0: all); take its choice if it ends."""
        assert self.job is not None
        k = 0
        try:
            while parts == 0 or k < parts:
                next(self.job)
                k += 1
        except StopIteration as done:
            self.last = r = done.value
            self.target = r.target
            self.job = None

    def velocity_reference(self, kin: Kinematics) -> np.ndarray:
        """The null-space velocity toward the chosen posture ``(n,)`` [rad/s] (zero when
        the scan chose to stay)."""
        if self.target is None:
            return np.zeros(len(kin.q))
        sc = self.scanner
        v = sc.velocity(kin.q, kin.J, self.target, self.drive_speed, self.drive_lead)
        return _slowed_near_limits(v, kin.q, sc.lower, sc.upper, self.LIMIT_ZONE)

    def value_grad_hess_q(self, ctx: ObjectiveContext):
        """Nothing: the drive acts through the null-space damping."""
        n = ctx.n
        return 0.0, np.zeros(n), np.zeros((n, n))

    def value_grad_q(self, ctx: ObjectiveContext) -> tuple[float, np.ndarray]:
        """Nothing."""
        return 0.0, np.zeros(ctx.n)


class PostureTerm(Term):
    """A pull toward a rest posture: ``I_p = 1/2 w |q - q_p|^2`` (not in the paper).

    On a spatial arm the task leaves several joint directions free (four on the Panda with a
    position task); the flow's obstacle and barrier terms move the arm along them and
    nothing brings it back. This term does, with ``dI/dq = w (q - q_p)`` and the exact
    Hessian ``w I``. Its tip component is small against the tracking term's (its weight is
    of order 1 against 1e4), so in effect it acts on the self-motion. ``q_p`` is the
    posture given, or the first one the term sees (:meth:`update`): the initial posture.
    """

    name = "posture"

    def __init__(self, n: int, weight: float, q_rest: np.ndarray | None = None):
        if not (finite(weight) and weight >= 0):
            raise ParameterError(f"posture weight must be finite and non-negative, got "
                                 f"{weight}", parameter="posture")
        self.n, self.w = n, float(weight)
        self.q_rest: np.ndarray | None = None
        if q_rest is not None:
            self.q_rest = np.asarray(q_rest, float)
            if self.q_rest.shape != (n,) or not np.all(np.isfinite(self.q_rest)):
                raise ParameterError(f"rest posture must be {n} finite values",
                                     parameter="posture")
        self._H = self.w * np.eye(n)

    def update(self, ctx: ObjectiveContext, t: float) -> None:
        """Take the rest posture from the first instant seen, if none was given."""
        if self.q_rest is None:
            self.q_rest = np.array(ctx.kin.q, float)

    def value_grad_hess_q(self, ctx: ObjectiveContext):
        """Value, ``w (q - q_p)`` and ``w I``."""
        if self.q_rest is None:
            self.update(ctx, 0.0)
        assert self.q_rest is not None
        d = ctx.kin.q - self.q_rest
        return 0.5 * self.w * float(d @ d), self.w * d, self._H

    def value_grad_q(self, ctx: ObjectiveContext) -> tuple[float, np.ndarray]:
        """Value and ``w (q - q_p)``."""
        v, g, _ = self.value_grad_hess_q(ctx)
        return v, g
