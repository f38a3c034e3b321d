"""The paper's on-line optimal controller: tau_o from the gradient flow (10).

    tau_o' = -gamma grad_{tau_o} I^T                                           (10)
    grad_{tau_o} I = dI/dxi  d(xi)/d(tau_o) + dI/d(tau_o)                      (11)

with d(xi)/d(tau_o) = S from the sensitivity system (14) of the closed loop (13), and I the
objective (20) made of the terms in :mod:`wholearm.objective`. The terms here do not
depend on tau_o directly, so the second part of (11) is zero.

Beyond the printed scheme (paper notes 8, 9; README "Deviations from the paper"):

* ``forgetting``: leak of the sensitivity system, keeps S bounded in the null space.
* ``tau_o_max``: bound on |tau_o| (fraction of each effort limit); with conditional
  integration (a component that pushes a saturated joint further is not integrated) it is
  the anti-windup of the flow: the total torque stays inside the limits by saturation and
  tau_o cannot wind up behind it.
* ``tau_o_leak``: ``tau_o' = -gamma grad^T - leak tau_o``. The arm's null space has no
  stiffness, so (10) acting on it through S is an undamped oscillator (tau_o integrates the
  gradient, the null-space velocity integrates tau_o); the leak damps it and lets tau_o
  return to zero when nothing asks for it.
* ``start_s``: the flow starts after the saturated start-up transient.
"""

from __future__ import annotations

import math

import numpy as np

from .. import _fast
from ..closed_loop import ClosedLoop
from ..exceptions import ParameterError, ScenarioError
from ..objective import JointLimitBarrier, ObjectiveContext, ObstacleTerm, TrackingTerm
from ..sensitivity import SensitivitySystem
from . import register
from .base import Avoidance

#: The paper's printed parameters (Sec. VI) with the project's defaults for the rest.
PAPER = {
    "gamma": 0.1, "alpha": 0.002, "rho": 0.001, "mu": 0.01, "q_star": 2.618,
    "distance": "link-ends", "gradient": "paper",
}

#: The project's recommended preset (see README: how it was chosen and what it achieves).
RECOMMENDED = {
    "gamma": 20.0, "alpha": 0.05, "rho": 0.08, "mu": 0.01, "q_star": 2.618,
    "distance": "whole-arm", "gradient": "full", "tracking_weight": 1.0e4, "tau_o_leak": 5.0,
}

#: Design parameters the paper does not print: defaults and reasons.
COMMON = {
    "tracking_weight": 1.0,   # w of I_c = 1/2 w |e_c|^2 (paper note 10)
    "forgetting": 2.0,        # [1/s] leak of (14): S bounded in the null space (note 8)
    "tau_o_max": 1.0,         # fraction of each effort limit: |tau_o| bound (note 9)
    "tau_o_leak": 2.0,        # [1/s] damping of the flow: without it the null space is an
                              # undamped oscillator under (10) (README)
    "start_s": 1.0,           # [s] the flow starts after the saturated start (note 6)
    "sensitivity": "implicit-euler",  # A-stable for the stiff loop (note 7)
    "whole_arm_form": "linear",  # e_o = c (README: the square's slope vanishes at contact)
    "joint_limits": "q_star",  # barrier on +-q* (20), or "model": each joint's URDF limits
}

PRESETS = {"paper": PAPER, "recommended": RECOMMENDED}
_NUMERIC = ("gamma", "alpha", "rho", "mu", "q_star", "tracking_weight", "forgetting",
            "tau_o_max", "tau_o_leak", "start_s")
#: Options given as a scalar or one value per joint, or one value per link frame; the
#: scenario checks their lengths against the robot before the run. The others are scalars.
PER_JOINT = ("gamma", "mu", "q_star", "tau_o_max", "tau_o_leak")
PER_LINK = ("alpha", "rho")
_CHOICES = {"distance": ("link-ends", "whole-arm"), "gradient": ("paper", "full"),
            "sensitivity": ("implicit-euler", "explicit-euler"),
            "whole_arm_form": ("linear", "squared"), "joint_limits": ("q_star", "model")}


@register
class GradientFlow(Avoidance):
    """Gradient flow (10) over the closed-loop sensitivities (11)-(14), minimizing (20)."""

    name = "gradient-flow"
    per_joint = PER_JOINT
    per_link = PER_LINK

    def __init__(self, n: int, preset: str = "recommended", **options):
        opts = self.resolve_options({"preset": preset, **options}, "controller.gradient_flow")
        self.options = opts
        self.n = n
        self.gamma = np.broadcast_to(np.asarray(opts["gamma"], float), (n,)).copy()
        self.tau_o = np.zeros(n)
        self._last = (math.nan, math.nan, math.nan, math.nan)

    @classmethod
    def resolve_options(cls, table: dict, key: str) -> dict:
        """Validate a ``[controller.gradient_flow]`` table and fill it from its preset."""
        valid = {"preset", *_NUMERIC, *_CHOICES}
        for k in table:
            if k not in valid:
                raise ScenarioError(f"{key}.{k}",
                                    f"unknown key; valid keys: {', '.join(sorted(valid))}")
        preset = table.get("preset", "recommended")
        if not isinstance(preset, str) or preset not in PRESETS:
            raise ScenarioError(f"{key}.preset",
                                f"unknown preset '{preset}'; choices: {', '.join(PRESETS)}")
        out = {"preset": preset, **COMMON, **PRESETS[preset]}
        for k, v in table.items():
            if k == "preset":
                continue
            if k in _CHOICES:
                if v not in _CHOICES[k]:
                    raise ScenarioError(f"{key}.{k}", f"unknown value {v!r}; choices: "
                                        f"{', '.join(_CHOICES[k])}")
                out[k] = v
                continue
            if isinstance(v, list) and k not in PER_JOINT + PER_LINK:
                raise ScenarioError(f"{key}.{k}", f"expected a number (one value, not a list), "
                                    f"got {v!r}")
            vals = v if isinstance(v, list) else [v]
            if not vals or any(isinstance(x, bool) or not isinstance(x, int | float)
                               or not math.isfinite(x) for x in vals):
                raise ScenarioError(f"{key}.{k}", f"expected a finite number (or list), got {v!r}")
            if k in ("rho", "q_star") and any(x <= 0 for x in vals):
                raise ScenarioError(f"{key}.{k}", f"must be positive, got {v!r}")
            if any(x < 0 for x in vals):
                raise ScenarioError(f"{key}.{k}", f"must be non-negative, got {v!r}")
            if k == "tau_o_max" and any(x > 1 for x in vals):
                raise ScenarioError(f"{key}.{k}", "is a fraction of the effort limit, at most 1")
            out[k] = [float(x) for x in v] if isinstance(v, list) else float(v)
        return out

    # -- the loop's interface ------------------------------------------------------------
    def reset(self, sim) -> None:
        """Build the closed-loop model, the sensitivity system and the objective."""
        o = self.options
        robot, ctl = sim.robot, sim.controller
        self.robot = robot
        self.loop = ClosedLoop(robot, ctl.pid.gains, ctl.limit, ctl.gravity_compensation,
                               ctl.pid.anti_windup, ctl.joint_damping)
        self.sens = SensitivitySystem(self.loop.k, robot.n, o["forgetting"], o["sensitivity"])
        try:
            self.track = TrackingTerm(o["tracking_weight"])
            self.obst = ObstacleTerm(robot, o["alpha"], o["rho"], o["distance"],
                                     o["whole_arm_form"])
            if o["joint_limits"] == "model":  # asymmetric limits: centre +- half range
                lo, hi = robot.lower, robot.upper
                self.barrier = JointLimitBarrier(robot.n, o["mu"], (hi - lo) / 2, (hi + lo) / 2)
            else:
                self.barrier = JointLimitBarrier(robot.n, o["mu"], o["q_star"])
        except ParameterError as exc:
            raise ScenarioError("controller.gradient_flow", str(exc)) from None
        if o["gradient"] == "paper" and len(robot.link_ids) != robot.n:
            raise ScenarioError("controller.gradient_flow.gradient",
                                "'paper' pairs link i with joint i and needs one link per "
                                "joint; use 'full'")
        self.tau_max = np.asarray(o["tau_o_max"], float) * ctl.limit
        self._neg_tau_max = -self.tau_max
        self.start_s = o["start_s"]
        self.leak = np.broadcast_to(np.asarray(o["tau_o_leak"], float), (robot.n,)).copy()
        self.decoupled = o["gradient"] == "paper"
        self.tau_o = np.zeros(robot.n)
        self.sens.reset()
        self._values = np.zeros(4)
        self._no_eo = np.zeros((0, len(robot.link_ids)))
        self._no_de = np.zeros((0, len(robot.link_ids), robot.n))

    def command(self, u) -> np.ndarray:
        """The flow's current tau_o."""
        return self.tau_o

    def gradient(self, ctx: ObjectiveContext, S: np.ndarray):
        """grad_{tau_o} I (11) ``(n,)`` and the objective's value (20)."""
        n = self.n
        vt, gt = self.track.value_grad_q(ctx)
        vo, go = self.obst.value_grad_q(ctx)
        vb, gb = self.barrier.value_grad_q(ctx)
        Sq = S[:n]  # the terms depend on q only: dI/dxi S = dI/dq S_q
        if not self.decoupled:
            g = (gt + go + gb) @ Sq
        else:
            # (21) with alpha_i = mu_i = 0 for i != j: column j keeps link j and joint j.
            ov = self.obst.evaluate(ctx)
            own = np.zeros((n, ctx.k))
            np.add.at(own, ov.owners, ov.parts)
            g = gt @ Sq + np.einsum("jq,qj->j", own[:, :n], Sq) + gb * np.diag(Sq)
        value = vt + vo + vb
        self._last = (value, vt, vo, vb)
        return g, value

    def advance(self, u, out, dt: float) -> None:
        """Integrate (14) and (10) over one control period (implicit / explicit Euler)."""
        if not np.isfinite(u.obstacles).all():
            from ..exceptions import MeasurementError

            raise MeasurementError(f"obstacle measurement is not finite at t = {u.t:.3f} s")
        lj = self.loop.jacobians(u.kin, out.e, out.ed, out.force, out.tau, out.tau_cmd)
        S = self.sens.step(lj.A, lj.B, dt)
        ctx = ObjectiveContext(self.robot, u.kin, u.x_ref, u.obstacles, u.radii)
        if _fast.enabled and not self.decoupled:
            self._advance_fast(u, out, ctx, S, dt)
            return
        g, _ = self.gradient(ctx, S)
        if u.t < self.start_s:
            return
        step = -dt * (self.gamma * g + self.leak * self.tau_o)  # (10), with a leak
        if out.saturated.any():
            # Conditional integration: do not push a saturated joint further (anti-windup).
            step[out.saturated & (step * out.tau_cmd > 0)] = 0.0
        self.tau_o = np.minimum(np.maximum(self.tau_o + step, self._neg_tau_max), self.tau_max)
        if not np.isfinite(self.tau_o).all():
            from ..exceptions import SimulationError

            raise SimulationError(f"tau_o became non-finite at t = {u.t:.3f} s")

    def _advance_fast(self, u, out, ctx: ObjectiveContext, S: np.ndarray, dt: float) -> None:
        """:meth:`gradient` (full) and the step of (10) in one compiled call (wholearm._fast)."""
        ob, bar = self.obst, self.barrier
        if len(u.radii):
            eo, de, _ = ob.distances(ctx)  # sets ob.last_clearance
        else:
            eo, de = self._no_eo, self._no_de
            ob.last_clearance = math.nan
        ok = _fast.flow_step(u.x_ref - u.kin.x, u.kin.J, self.track.w, eo, de, ob.alpha, ob.rho,
                             ob.distance == "whole-arm" and not ob.squared,
                             u.kin.q - bar.center, bar.qs2,
                             bar._q_in, bar._c1, bar._c2, S, self.gamma, self.leak, self.tau_o,
                             self.tau_max, out.saturated, out.tau_cmd, dt,
                             u.t >= self.start_s, self._values)
        self._last = self._values  # read as floats by diagnostics()
        if not ok:
            from ..exceptions import SimulationError

            raise SimulationError(f"tau_o became non-finite at t = {u.t:.3f} s")

    def diagnostics(self) -> dict[str, float]:
        """Objective terms and the sensitivity's size at the last step."""
        value, vt, vo, vb = (float(x) for x in self._last)
        return {"I": value, "I_track": vt, "I_obstacle": vo, "I_barrier": vb,
                "clearance_est": self.obst.last_clearance if hasattr(self, "obst") else math.nan,
                "S_norm": float(np.abs(self.sens.S).max()) if hasattr(self, "sens") else 0.0}
