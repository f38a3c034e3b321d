"""A baseline: a torque-level control-barrier-function safety filter (CBF-QP).

At each control instant the filter takes the nominal torque of (5) without tau_o,
``tau_nom = J^T F_PID + G(q) - D q'``, and returns the torque closest to it that keeps every
barrier's second-order condition, within the effort limits:

    min_{tau, s}  1/2 |tau - tau_nom|^2 + 1/2 w |s|^2
    s.t.   psi'' + (a1 + a2) psi' + a1 a2 psi >= -s_i    for every barrier psi_i   (CBF)
           -tau_max <= tau <= tau_max,   s >= 0

This is the exponential (Nguyen and Sreenath 2016) or high-order (Xiao and Belta 2019)
barrier of relative degree two: with ``psi_1 = psi' + a1 psi`` the condition reads
``psi_1' + a2 psi_1 >= 0``, so psi stays non-negative when it starts so (Ames et al. 2019).
The barriers are

* link-obstacle clearances: ``psi = c_kl - margin`` for every obstacle k and link l closer
  than ``influence``; ``psi' = dc/dq v + n . v_obs`` and ``psi'' ~ dc/dq q''`` (the
  curvature of c, ``v^T d2c/dq2 v``, is left out), through the distance module's gradients
  (:mod:`wholearm.distance`; n: the normal from the link to the obstacle, v_obs: the
  obstacle's velocity, differenced from the camera's samples or zero);
* joint limits: ``psi = q* - margin_q -+ q_j`` per joint and side;

with ``q'' = M^-1 (tau - C v - G - F v)`` (the model's dynamics (1)). Each condition has its
own slack s_i of weight w: the QP is feasible at every instant (tau = clip(tau_nom), s large
enough), so an obstacle the limits cannot escape costs slack, never the torque. If the
solver still fails (a numerical failure: no solution, or a non-finite one), the filter
brakes: ``tau = clip(G(q) - brake D_M v)`` with ``D_M = M`` [1/s] scaled by ``brake``, and
counts it (``qp_fallbacks`` in the diagnostics). The motors are never left without a torque.

The QP is small and dense (n torques and one slack per active barrier: 3 + up to 12 on the
planar arm) and solved at 500 Hz with an existing solver through ``qpsolvers`` (the ``qp``
extra); ``solver`` chooses it (README: why daqp, by measurement).

References:
    A. D. Ames, S. Coogan, M. Egerstedt, G. Notomista, K. Sreenath and P. Tabuada,
    "Control barrier functions: theory and applications", ECC 2019.
    Q. Nguyen and K. Sreenath, "Exponential control barrier functions for enforcing high
    relative-degree safety-critical constraints", ACC 2016.
    W. Xiao and C. Belta, "Control barrier functions for systems with high relative degree",
    CDC 2019.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from ..controller import ControlInput, SlaveController
from ..distance import WholeArmDistance
from ..exceptions import MeasurementError, ParameterError
from ..robot import Robot
from ..schema import Options, choice_key, option_key
from . import register
from .base import Avoidance

#: Solvers the filter can be told to use (each a package of its own, through qpsolvers).
SOLVERS = ("daqp", "proxqp", "quadprog", "osqp")


@dataclass(frozen=True, kw_only=True)
class CbfQpOptions(Options):
    """``[controller.cbf_qp]``: every option has a default (tuned: README)."""

    a1: float = option_key(5.0, "[1/s] first rate of the second-order barrier", pos=True)
    a2: float = option_key(5.0, "[1/s] second rate of the second-order barrier", pos=True)
    margin: float = option_key(0.01, "[m] clearance the barrier keeps")
    influence: float = option_key(0.15, "[m] a link-obstacle pair enters the QP below this "
                                  "clearance", pos=True)
    q_star: float = option_key(2.618, "[rad] joint limit of the barrier", pos=True)
    joint_margin: float = option_key(0.05, "[rad] the joint barrier keeps this far inside")
    slack_weight: float = option_key(1e6, "w: weight of each barrier's slack "
                                     "[(N m)^2 / (m/s^2)^2]", pos=True)
    obstacle_velocity: str = choice_key(("difference", "zero"), "difference",
                                        "v_obs from the camera's samples, or zero")
    brake: float = option_key(5.0, "[1/s] the fallback's braking rate if the solver fails")
    tau_max: float = option_key(1.0, "fraction of each effort limit", hi=1.0)
    solver: str = choice_key(SOLVERS, "daqp", "the QP solver (qpsolvers' name)")


def solve_qp(P: np.ndarray, q: np.ndarray, G: np.ndarray, h: np.ndarray, lb: np.ndarray,
             ub: np.ndarray, solver: str) -> np.ndarray | None:
    """``min 1/2 x^T P x + q^T x`` s.t. ``G x <= h``, ``lb <= x <= ub``; None if it fails.

    Through qpsolvers (the ``qp`` extra, with daqp).

    Raises:
        ParameterError: qpsolvers or the solver is not installed.
    """
    try:
        import qpsolvers
    except ImportError:
        raise ParameterError("avoidance 'cbf-qp' needs qpsolvers and a solver: pip install "
                             "'wholearm[qp]'", parameter="solver") from None
    if solver not in qpsolvers.available_solvers:
        raise ParameterError(f"QP solver '{solver}' is not installed (installed: "
                             f"{', '.join(sorted(qpsolvers.available_solvers)) or 'none'}); "
                             "pip install 'wholearm[qp]'", parameter="solver")
    try:
        x = qpsolvers.solve_qp(P, q, G, h, lb=lb, ub=ub, solver=solver)
    except Exception:  # noqa: BLE001 - any solver failure is handled by the fallback
        return None
    if x is None or not np.all(np.isfinite(x)):
        return None
    return np.asarray(x, dtype=float)


@register
class CbfQp(Avoidance):
    """The CBF safety filter (CBF): tau_o = tau* - tau_nom, tau* the QP's torque."""

    name = "cbf-qp"
    option_table = CbfQpOptions

    def reset(self, robot: Robot, controller: SlaveController, dt: float) -> None:
        """Distances, a data for the dynamics and the bookkeeping of the last samples."""
        o = self.options
        solve_qp(np.eye(1), np.zeros(1), np.zeros((0, 1)), np.zeros(0), -np.ones(1),
                 np.ones(1), o["solver"])  # refuse a missing solver before the run
        self.robot = robot
        self.controller = controller
        self.distance = WholeArmDistance(robot)
        self.data = robot.model.createData()
        self.friction = robot.damping
        self.limit = o["tau_max"] * controller.limit
        self.tau_o = np.zeros(robot.n)
        self._zero = np.zeros(robot.n)
        self._joint_rows = np.vstack([-np.eye(robot.n), np.eye(robot.n)])  # upper, lower
        self._last_obs: np.ndarray | None = None
        self._last_obs_t = -math.inf
        self._v_obs: np.ndarray | None = None
        self.fallbacks = 0
        self.slack_max = 0.0
        self.active = 0
        self.last: dict[str, Any] = {}

    # -- the barriers ----------------------------------------------------------------------
    def obstacle_velocity(self, u: ControlInput) -> np.ndarray:
        """v_obs ``(K, 3)`` [m/s]: the difference of the last two distinct samples, or zero."""
        K = len(u.radii)
        if self.options["obstacle_velocity"] == "zero" or K == 0:
            return np.zeros((K, 3))
        obs = np.asarray(u.obstacles, dtype=float)
        if self._last_obs is None:
            self._last_obs, self._last_obs_t = obs.copy(), u.t
            self._v_obs = np.zeros((K, 3))
        elif not np.array_equal(obs, self._last_obs):
            dt = u.t - self._last_obs_t
            if dt > 0:
                self._v_obs = (obs - self._last_obs) / dt
            self._last_obs, self._last_obs_t = obs.copy(), u.t
        assert self._v_obs is not None
        return self._v_obs

    def barriers(self, u: ControlInput) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The active barriers: psi ``(p,)``, psi' ``(p,)`` and d(psi'')/dq'' ``(p, n)``.

        The link-obstacle pairs closer than ``influence`` first, then each joint's upper and
        lower limit.
        """
        o = self.options
        q, v = u.kin.q, u.kin.v
        qmax = o["q_star"] - o["joint_margin"]
        psi_j = np.concatenate([qmax - q, q + qmax])
        dpsi_j = np.concatenate([-v, v])
        if not len(u.radii):
            return psi_j, dpsi_j, self._joint_rows
        r = self.distance.query(u.obstacles, u.radii, segments=u.segments)
        near = r.clearance < o["influence"]
        g = r.gradient[near]  # (p, n)
        k = np.nonzero(near)[0]
        v_obs = self.obstacle_velocity(u)
        dpsi_o = g @ v + np.einsum("pa,pa->p", r.normal[near], v_obs[k])
        return (np.concatenate([r.clearance[near] - o["margin"], psi_j]),
                np.concatenate([dpsi_o, dpsi_j]), np.vstack([g, self._joint_rows]))

    # -- the filter ------------------------------------------------------------------------
    def problem(self, u: ControlInput, tau_nom: np.ndarray) -> dict[str, np.ndarray]:
        """The QP of (CBF) at this instant, as ``solve_qp`` takes it (x = [tau, s])."""
        o, n = self.options, self.n
        q, v = u.kin.q, u.kin.v
        M = np.triu(pin.crba(self.robot.model, self.data, q))  # upper triangle filled
        M += np.triu(M, 1).T
        h = pin.nonLinearEffects(self.robot.model, self.data, q, v) + self.friction * v
        psi, dpsi, R = self.barriers(u)
        p = len(psi)
        A = np.linalg.solve(M, R.T).T  # R M^-1 (M symmetric)
        b = A @ h - (o["a1"] + o["a2"]) * dpsi - (o["a1"] * o["a2"]) * psi
        P = np.eye(n + p)
        P[n:, n:] *= o["slack_weight"]
        qv = np.zeros(n + p)
        qv[:n] = -tau_nom
        G = np.empty((p, n + p))
        G[:, :n] = -A
        G[:, n:] = -np.eye(p)  # A tau + s >= b
        lb = np.zeros(n + p)
        lb[:n] = -self.limit
        ub = np.full(n + p, np.inf)
        ub[:n] = self.limit
        return {"P": P, "q": qv, "G": G, "h": -b, "lb": lb, "ub": ub, "M": M, "A": A, "b": b}

    def braking(self, u: ControlInput, M: np.ndarray) -> np.ndarray:
        """The fallback torque: gravity held, the joints braked at ``brake`` [1/s]."""
        G = pin.computeGeneralizedGravity(self.robot.model, self.data, u.kin.q)
        tau = G - self.options["brake"] * (M @ u.kin.v)
        return np.clip(tau, -self.limit, self.limit)

    def command(self, u: ControlInput) -> np.ndarray:
        """tau_o = tau* - tau_nom, with tau* the QP's torque (or the braking torque)."""
        if not np.isfinite(u.obstacles).all():
            raise MeasurementError(f"obstacle measurement is not finite at t = {u.t:.3f} s")
        n = self.n
        tau_nom = self.controller.compute(u, self._zero).tau_cmd
        qp = self.problem(u, tau_nom)
        if np.all(qp["A"] @ tau_nom >= qp["b"]) and np.all(np.abs(tau_nom) <= self.limit):
            # tau_nom keeps every condition: it is the QP's solution, with no slack
            x: np.ndarray | None = np.concatenate([tau_nom, np.zeros(len(qp["b"]))])
        else:
            x = solve_qp(qp["P"], qp["q"], qp["G"], qp["h"], qp["lb"], qp["ub"],
                         self.options["solver"])
        if x is None:
            self.fallbacks += 1
            tau = self.braking(u, qp["M"])
            slack = math.nan
        else:
            tau = np.clip(x[:n], -self.limit, self.limit)
            slack = float(x[n:].max()) if len(x) > n else 0.0
            self.slack_max = max(self.slack_max, slack)
        self.active = len(qp["b"])
        self.last = {"x": x, "tau": tau, **qp}
        self._slack = slack
        self.tau_o = tau - tau_nom
        return self.tau_o

    def diagnostics(self) -> dict[str, float]:
        """The largest slack of the last QP, the barriers in it, the fallbacks so far."""
        return {"qp_slack": getattr(self, "_slack", math.nan),
                "qp_constraints": float(self.active), "qp_fallbacks": float(self.fallbacks)}
