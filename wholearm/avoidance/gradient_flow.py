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
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from .. import _fast
from ..closed_loop import ClosedLoop
from ..controller import SlaveController
from ..estimation import ObstacleEstimator
from ..exceptions import ParameterError
from ..objective import (
    JointLimitBarrier,
    ObjectiveContext,
    PostureTerm,
    SelfMotionTerm,
    SpatialSelfMotionTerm,
    Term,
    TrackingTerm,
    obstacle_term,
    obstacle_term_class,
)
from ..robot import Robot
from ..schema import Gain, Options, choice_key, key, option_key
from ..sensitivity import SensitivitySystem
from . import register
from .base import Avoidance

#: The paper's printed parameters (Sec. VI) with the project's defaults for the rest.
PAPER = {
    "gamma": 0.1, "alpha": 0.002, "rho": 0.001, "mu": 0.01, "q_star": 2.618,
    "distance": "link-ends", "gradient": "paper",
}

#: The first-order flow of the project's first release, kept for comparison ("gradient").
GRADIENT = {
    "gamma": 20.0, "alpha": 0.05, "rho": 0.08, "mu": 0.01, "q_star": 2.618,
    "distance": "whole-arm", "gradient": "full", "tracking_weight": 1.0e4, "tau_o_leak": 5.0,
}

#: The project's recommended preset: the Levenberg-Marquardt flow with null-space damping
#: (README: why it is stable for any gain, how it was tuned, what it achieves). The gain is
#: the middle of the measured window: on the tuning suite 40, 160 and 640 succeed on 113,
#: 114 and 114 of 135, and 160 loses no scenario that 40 wins (README, "The gain window").
RECOMMENDED = {
    **GRADIENT, "flow": "levenberg-marquardt", "gamma": 160.0, "tau_o_leak": 0.0,
    "null_space_damping": 20.0, "relative_leak": 0.5, "lm_mu": 0.05, "lm_step_max": 0.3,
    "self_motion": 0.5, "self_motion_drive": "damping", "scan_foresight_s": 1.0,
    "scan_urgency": 0.75,
}

#: The recommended flow for arms other than the planar 3R (the Panda, the UR5): the sampled
#: self-motion scan in place of the planar 3R's closed-form curve, the barrier on each
#: joint's own URDF range, a faster leak, a posture term that keeps what the task leaves
#: free from drifting, and the distance query's far field (README, "Spatial arms").
SPATIAL = {
    **RECOMMENDED, "gamma": 40.0, "self_motion_space": "sampled",  # the gain its suites measured
    "joint_limits": "model", "relative_leak": 2.0, "posture": 0.1, "sampled_per_step": 2,
    "far_field": 0.1, "scan_urgency": 0.0,  # the planar curve's scan only
}

#: :class:`~wholearm.objective.SelfMotionTerm`'s keyword arguments, each with the option
#: that gives it and its type: the term is built from this table, and a parameter error
#: the term raises is relabelled with the option's name by it.
SCAN_ARGUMENTS: dict[str, tuple[str, type]] = {
    "period": ("self_motion_period", float), "drive_speed": ("drive_speed", float),
    "drive_lead": ("drive_lead_s", float), "chunks": ("self_motion_chunks", int),
    "foresight_s": ("scan_foresight_s", float),
    "foresight_slack": ("scan_foresight_slack", float),
    "joint_floor": ("scan_joint_floor", float), "urgency": ("scan_urgency", float),
    "foresight_reach": ("scan_foresight_reach", float),
    "foresight_max_s": ("scan_foresight_max_s", float), "timed": ("scan_timed", bool),
    "foresight_samples": ("scan_foresight_samples", int),
    "reverse_margin": ("scan_reverse_margin", float),
    "rise_rate": ("scan_rise_rate", float), "joint_reserve": ("scan_joint_reserve", float),
    "cap": ("scan_cap", float), "reference_s": ("scan_reference_s", float),
    "evidence": ("scan_evidence", float), "room": ("scan_room", float),
}

PRESETS = {"paper": PAPER, "gradient": GRADIENT, "recommended": RECOMMENDED,
           "spatial": SPATIAL}


@dataclass(frozen=True, kw_only=True)
class GradientFlowOptions(Options):
    """``[controller.gradient_flow]``: a preset, and any option below over it.

    The five printed parameters and the two modes have no default of their own: the preset
    sets them. The other defaults are the design parameters the paper does not print, each
    with its reason. ``per="joint"`` or ``"link"``: a number or one value per joint (per
    link frame); the others are numbers. Every number is finite and non-negative.
    """

    presets = PRESETS
    preset: str = choice_key(PRESETS, "recommended", "the values below this preset sets")
    gamma: Gain = option_key(doc="gain of (10)", per="joint")
    alpha: Gain = option_key(doc="weight of each obstacle potential (19), in the unit of e_o "
                             "(obstacle_unit: m^2 with 'link-ends', m with 'whole-arm')",
                             per="link")
    rho: Gain = option_key(doc="range of the potential (19), in the unit of e_o (as alpha)",
                           per="link", pos=True)
    mu: Gain = option_key(doc="weight of the joint-limit barrier (20)", per="joint")
    q_star: Gain = option_key(doc="[rad] joint limit of the barrier (20)", per="joint",
                              pos=True)
    distance: str = choice_key(("link-ends", "whole-arm"), doc="e_o of (18) or coal's")
    gradient: str = choice_key(("paper", "full"), doc="(21) decoupled, or (11) in full")
    tracking_weight: float = option_key(1.0, "w of I_c = 1/2 w |e_c|^2 (paper note 10)")
    forgetting: float = option_key(2.0, "[1/s] leak of (14): S bounded in the null space "
                                   "(note 8)")
    tau_o_max: Gain = option_key(1.0, "fraction of each effort limit: |tau_o| bound (note 9)",
                                 per="joint", hi=1.0)
    tau_o_leak: Gain = option_key(2.0, "[1/s] damping of the flow: without it the null space "
                                  "is an undamped oscillator under (10) (README)", per="joint")
    start_s: float = option_key(1.0, "[s] the flow starts after the saturated start (note 6)")
    sensitivity: str = choice_key(("implicit-euler", "explicit-euler"), "implicit-euler",
                                  "A-stable for the stiff loop (note 7)")
    whole_arm_form: str = choice_key(("linear", "squared", "influence"), "linear",
                                     "e_o = c (README: the square's slope vanishes at contact)"
                                     "; 'influence': a potential that ends at influence")
    influence: float = option_key(0.1, "[m] d0: with 'influence', no push beyond this "
                                  "clearance", pos=True, when=("whole_arm_form", "influence"))
    far_field: float = option_key(0.0, "[m] with 'linear': a link-obstacle pair farther "
                                  "apart than this is held on its last witness point (0: "
                                  "every pair in full every step)",
                                  when=("whole_arm_form", "linear"))
    far_drift: float = option_key(0.001, "[m] a held pair is computed again once its "
                                  "obstacle has moved this far on the link (its clearance "
                                  "is within twice this)", pos=True, when=("far_field", ">0"))
    far_budget: int = key("int", 8, "[pairs] at most this many held pairs computed again a "
                          "step, the most moved first", nonneg=True, hi=100000,
                          when=("far_field", ">0"))
    joint_limits: str = choice_key(("q_star", "model"), "q_star",
                                   "barrier on +-q* (20), or each joint's URDF limits")
    flow: str = choice_key(("gradient", "levenberg-marquardt"), "gradient",
                           "(10) as printed, or the Levenberg-Marquardt step (README)")
    null_space_damping: float = option_key(0.0, "[1/s] b of -b M N v: damps the self-motion "
                                           "only")
    relative_leak: float = option_key(0.5, "[-] kappa: the LM flow's leak is kappa * gamma",
                                      when=("flow", "levenberg-marquardt"))
    lm_mu: float = option_key(10.0, "[1/rad^2] LM damping of the model, in joint space",
                              when=("flow", "levenberg-marquardt"))
    lm_step_max: float = option_key(0.3, "[rad] trust region: largest self-motion a step may "
                                    "predict", when=("flow", "levenberg-marquardt"))
    posture: float = option_key(0.0, "weight w of 1/2 w |q - q0|^2: pulls what the task "
                                "leaves free back to the initial posture (spatial arms)",
                                when=("flow", "levenberg-marquardt"))
    self_motion: float = option_key(0.0, "weight of the self-motion scan's pull (0: off; "
                                    "planar 3R)")
    self_motion_period: float = option_key(0.1, "[s] how often the self-motion curve is "
                                           "scanned", when=("self_motion", ">0"), pos=True)
    self_motion_chunks: int = key("int", 8, "slices of the scan's grid: the scan is spread "
                                  "over 2 chunks + 4 control steps from its start (0: all in "
                                  "one step)", nonneg=True, hi=360,
                                  when=("self_motion", ">0"))
    self_motion_mode: str = choice_key(("scan", "plan"), "scan",
                                       "obstacles as seen now, or predicted "
                                       "(wholearm.self_motion.SelfMotionPlanner)")
    plan_horizon_s: float = option_key(1.5, "[s] the planner's horizon",
                                       when=("self_motion_mode", "plan"), pos=True, hi=60.0)
    plan_lead_s: float = option_key(0.5, "[s] the arm is pulled toward the plan's posture "
                                    "this far ahead", when=("self_motion_mode", "plan"))
    plan_joint_speed: float = option_key(1.5, "[rad/s] joint speed bound of the planned paths",
                                         when=("self_motion_mode", "plan"))
    plan_spread: float = option_key(0.5, "[-] the planned obstacle may be this much slower "
                                    "than estimated", when=("self_motion_mode", "plan"))
    scan_foresight_s: float = option_key(0.0, "[s] the scan also ranks postures against the "
                                         "obstacles predicted this far ahead (Kalman "
                                         "estimate; 0: the present only; with the "
                                         "scan, not the plan)",
                                         when=("self_motion", ">0"), hi=60.0)
    scan_foresight_slack: float = option_key(0.02, "[m/s] a prediction tau ahead counts with "
                                             "this times tau added to its clearance",
                                             when=("scan_foresight_s", ">0"))
    scan_foresight_reach: float = option_key(0.0, "[m] 0, or each obstacle is predicted "
                                             "over the time it takes to travel this far, "
                                             "within [scan_foresight_s, "
                                             "scan_foresight_max_s]",
                                             when=("scan_foresight_s", ">0"))
    scan_foresight_max_s: float = option_key(4.0, "[s] the longest horizon "
                                             "scan_foresight_reach gives",
                                             when=("scan_foresight_reach", ">0"), hi=60.0)
    scan_timed: bool = key("bool", False, "the scan scores a posture from the instant the "
                                  "drive (drive_speed) gets there, over the predicted "
                                  "instants, and a path must keep the floor when it "
                                  "passes each posture", when=("scan_foresight_s", ">0"))
    scan_foresight_samples: int = key("int", 4, "predicted instants of the foresight",
                                      lo=1, hi=64, when=("scan_foresight_s", ">0"))
    scan_joint_floor: float = option_key(0.0, "[rad] a path the scan chooses passes no "
                                         "nearer a joint limit than this (or than now)",
                                         when=("self_motion", ">0"))
    scan_urgency: float = option_key(0.0, "[-] u: the scan's stay bias (margin, travel "
                                     "cost) is scaled by max(1 - u, score / cap): the nearer "
                                     "an obstacle, the readier the arm is to move",
                                     hi=1.0, when=("self_motion", ">0"))
    scan_reverse_margin: float = option_key(0.0, "[m] 0, or the other way must beat the "
                                            "way the arm is going by this much for the scan "
                                            "to turn back (0: the stay margin, scaled by "
                                            "the urgency)", when=("self_motion", ">0"))
    scan_rise_rate: float = option_key(0.0, "[m/s] 0, or the scores that rank the "
                                       "postures may rise by at most this rate from one "
                                       "scan to the next (a fall counts at once): a noisy "
                                       "prediction does not swing the choice",
                                       when=("self_motion", ">0"))
    scan_joint_reserve: float = option_key(0.0, "[rad] the scan and its drive treat each "
                                           "joint's limit as this much nearer (the "
                                           "barrier keeps the limit): the arm is not "
                                           "parked where the task's motion carries a "
                                           "joint out", when=("self_motion", ">0"))
    scan_cap: float = option_key(0.12, "[m] the scan's scores (clearance, joint margin "
                                 "times 0.25 m/rad) are capped here: postures that score "
                                 "it are equally good, and the scan chooses only once "
                                 "the current posture scores less", pos=True,
                                 when=("self_motion", ">0"))
    scan_reference_s: float = option_key(0.0, "[s] 0, or the scan also ranks each posture "
                                         "where the task will have carried it: at the "
                                         "reference extrapolated this far ahead at its "
                                         "velocity, against the obstacles predicted there",
                                         when=("self_motion", ">0"), hi=60.0)
    scan_evidence: float = option_key(0.0, "[m s] 0, or a scan that would stay takes a "
                                      "way whose advantage over staying, summed over the "
                                      "scans while it lasts, has reached this",
                                      when=("self_motion", ">0"), hi=60.0)
    scan_room: float = option_key(0.0, "[rad] 0, or the scan ranks each posture by the "
                                  "lowest ranking score within this much of its last-link "
                                  "angle on its elbow branch (the path's floor keeps the "
                                  "present scores; not with scan_timed): the arm keeps "
                                  "away from stretches of its branch an obstacle blocks",
                                  when=("self_motion", ">0"), hi=math.pi)
    self_motion_space: str = choice_key(
        ("curve", "sampled"), "curve", "the planar 3R arm's self-motion curve in closed form, "
        "or the sampled self-motion manifold of any redundant arm "
        "(wholearm.spatial_motion)")
    sampled_directions: int = key("int", 12, "with 'sampled': directions in the null space "
                                  "besides a basis and its opposite", nonneg=True, hi=256,
                                  when=("self_motion_space", "sampled"))
    sampled_steps: float = key("num_or_vec", (0.2, 0.4, 0.7, 1.0), "[rad] with 'sampled': "
                               "the path lengths tried along each direction",
                               pos=True, when=("self_motion_space", "sampled"))
    sampled_per_step: int = key("int", 0, "with 'sampled': samples of a scan per control "
                                "step, spreading the scan over steps from its start (0: the "
                                "whole scan in the step that starts it)", nonneg=True,
                                hi=100000, when=("self_motion_space", "sampled"))
    self_motion_drive: str = choice_key(
        ("flow", "damping"), "flow", "the flow's pull moves the arm along the self-motion, or "
        "the null-space damping tracks a velocity toward the chosen posture")
    drive_speed: float = option_key(1.5, "[rad/s] with 'damping'",
                                    when=("self_motion_drive", "damping"), pos=True)
    drive_lead_s: float = option_key(0.5, "[s] with 'damping': v = distance left / "
                                     "drive_lead_s", when=("self_motion_drive", "damping"),
                                     pos=True)
    obstacles: str = choice_key(("held", "kalman"), "held",
                                "the camera's held samples, or a Kalman estimate "
                                "(wholearm.estimation)")
    lookahead_s: float = option_key(0.0, "[s] with 'kalman': obstacles predicted this far "
                                    "ahead", when=("obstacles", "kalman"))
    estimate_sigma_a: float = option_key(1.0, "[m/s^2] the flow's obstacle estimate "
                                         "(foresight, plan, 'kalman'): its white-noise "
                                         "acceleration; smaller is a smoother velocity, "
                                         "slower to follow a stop or a turn", pos=True,
                                         lo=1e-6, hi=1e4)
    backend: str = choice_key(("auto",) + _fast.BACKENDS, "auto",
                              "the compiled kernels (numba, the extra 'fast'), the numpy "
                              "reference, or numba when installed (auto)")


    #: the options whose unit is that of e_o, which ``distance`` and ``whole_arm_form`` set
    OBSTACLE_WEIGHTS = ("alpha", "rho")

    @staticmethod
    def obstacle_unit(distance: str, whole_arm_form: str = "linear") -> str:
        """The unit of e_o, and so of alpha and rho: "m^2" with ``"link-ends"`` ((18), the
        squared distance) or ``whole_arm_form = "squared"``, "m" with the linear whole-arm
        clearance (:attr:`wholearm.objective.ObstacleTerm.unit`)."""
        return obstacle_term_class(distance, whole_arm_form).unit

    @classmethod
    def unit_note(cls, distance: str, whole_arm_form: str = "linear") -> str:
        """What an error about alpha or rho adds: their unit with these options."""
        form = f", whole_arm_form = '{whole_arm_form}'" if distance == "whole-arm" else ""
        return (f"alpha and rho are in {cls.obstacle_unit(distance, whole_arm_form)} with "
                f"distance = '{distance}'{form}")

    @classmethod
    def _error_note(cls, name: str, table: dict[str, Any]) -> str | None:
        """An error about alpha or rho also names their unit under this table's
        ``distance`` and ``whole_arm_form`` (:meth:`unit_note`)."""
        if name not in cls.OBSTACLE_WEIGHTS:
            return None
        preset = table.get("preset", cls.defaults()["preset"])
        base = {**cls.defaults(), **cls.presets.get(preset, {})}
        d, f = (table.get(k, base[k]) for k in ("distance", "whole_arm_form"))
        if d not in ("link-ends", "whole-arm") or f not in ("linear", "squared"):
            return None
        return cls.unit_note(d, f)


@register
class GradientFlow(Avoidance):
    """Gradient flow (10) over the closed-loop sensitivities (11)-(14), minimizing (20).

    The objective is the list :attr:`terms` (tracking, obstacle potentials, joint barrier:
    :mod:`wholearm.objective`), summed; ``backend`` chooses the compiled kernels ("numba",
    :mod:`wholearm._fast`) or the numpy reference ("numpy") for this controller ("auto" or
    None: the default, numba when installed). It is also the option ``backend`` (the
    argument, when given, overrides it) and can be changed after construction
    (:attr:`backend`).
    """

    name = "gradient-flow"
    option_table = GradientFlowOptions

    def __init__(self, n: int, preset: str = "recommended", backend: str | None = None,
                 **options):
        if backend is not None:
            options["backend"] = backend
        opts = GradientFlowOptions.resolve({"preset": preset, **options})
        for k in GradientFlowOptions.per("joint"):  # the scenario checks them at its build
            size = np.size(opts[k])
            if size not in (1, n):
                raise ParameterError(f"must be a number or one per joint ({n}), got {size} "
                                     "values", parameter=k)
        self.options = opts
        self.n = n
        self._backend = _fast.backend(None if opts["backend"] == "auto" else opts["backend"])
        self.terms: list[Term] = []
        self.gamma = np.broadcast_to(np.asarray(opts["gamma"], float), (n,)).copy()
        self.tau_o = np.zeros(n)
        self._last = (math.nan, math.nan, math.nan, math.nan)

    @property
    def backend(self) -> str:
        """"numba" (compiled kernels) or "numpy" (the reference), for the flow, its closed-
        loop Jacobians, its sensitivity step and the planar self-motion scan's clearances."""
        return self._backend

    @backend.setter
    def backend(self, name: str) -> None:
        self._backend = _fast.backend(name)
        if hasattr(self, "loop"):
            self.loop.backend = self.sens.backend = self._backend
        for term in getattr(self, "extra", ()):
            if isinstance(term, SelfMotionTerm):
                term.scanner.backend = self._backend
                if term.planner is not None:
                    term.planner.backend = self._backend

    # -- the loop's interface ------------------------------------------------------------
    def reset(self, robot: Robot, controller: SlaveController, dt: float) -> None:
        """Build the closed-loop model of ``controller`` (13), the sensitivity system (14)
        and the objective (20)."""
        o = self.options
        ctl = controller
        self.robot = robot
        self.loop = ClosedLoop(robot, ctl, self._backend)
        self.sens = SensitivitySystem(self.loop.k, robot.n, o["forgetting"], o["sensitivity"],
                                      self._backend)
        # The terms name their own parameters; an error names the option it came from.
        with _option_error({"weight": "tracking_weight"}):
            self.track = TrackingTerm(o["tracking_weight"])
        with _option_error({}):
            self.obst = obstacle_term(robot, o["alpha"], o["rho"], o["distance"],
                                      o["whole_arm_form"], o["influence"],
                                      o["far_field"] or None, o["far_drift"],
                                      o["far_budget"])
        if o["joint_limits"] == "model":  # asymmetric limits: centre +- half range
            lo, hi = robot.lower, robot.upper
            with _option_error({"center": "joint_limits", "q_star": "joint_limits"}):
                self.barrier = JointLimitBarrier(robot.n, o["mu"], (hi - lo) / 2,
                                                 (hi + lo) / 2)
        else:
            with _option_error({}):
                self.barrier = JointLimitBarrier(robot.n, o["mu"], o["q_star"])
        self.terms = [self.track, self.obst, self.barrier]  # the objective (20)
        if o["gradient"] == "paper" and len(robot.link_ids) != robot.n:
            raise ParameterError("'paper' pairs link i with joint i and needs one link per "
                                 "joint; use 'full'", parameter="gradient")
        self.tau_max = np.asarray(o["tau_o_max"], float) * ctl.limit
        self._neg_tau_max = -self.tau_max
        self.start_s = o["start_s"]
        self.leak = np.broadcast_to(np.asarray(o["tau_o_leak"], float), (robot.n,)).copy()
        self.decoupled = o["gradient"] == "paper"
        self.lm = o["flow"] == "levenberg-marquardt"
        if self.lm and self.decoupled:
            raise ParameterError("the levenberg-marquardt flow uses the full gradient (11); "
                                 "set gradient = 'full'", parameter="gradient")
        self.kappa = float(o["relative_leak"])
        self.lm_mu = float(o["lm_mu"])
        self.lm_step_max = float(o["lm_step_max"])
        if self.lm and not self.lm_step_max > 0:
            raise ParameterError("must be positive with the levenberg-marquardt flow",
                                 parameter="lm_step_max")
        self.nsd = float(o["null_space_damping"])
        self.extra: list = []  # further terms of (20), summed outside the compiled kernel
        spatial_scan = o["self_motion"] > 0 and o["self_motion_space"] == "sampled"
        if o["self_motion"] > 0 and not self.lm:  # the scans' terms run in the LM step alone
            raise ParameterError("needs flow = 'levenberg-marquardt'", parameter="self_motion")
        if spatial_scan:
            if o["self_motion_drive"] != "damping":
                raise ParameterError("the sampled scan moves the arm by the drive: set "
                                     "self_motion_drive = 'damping'",
                                     parameter="self_motion_space")
            self.extra.append(SpatialSelfMotionTerm(
                robot, float(o["self_motion_period"]), drive_speed=float(o["drive_speed"]),
                drive_lead=float(o["drive_lead_s"]), per_step=int(o["sampled_per_step"]),
                steps=tuple(
                    float(x) for x in np.atleast_1d(o["sampled_steps"])),
                directions=int(o["sampled_directions"]),
                foresight_s=float(o["scan_foresight_s"]),
                foresight_samples=int(o["scan_foresight_samples"]),
                foresight_slack=float(o["scan_foresight_slack"])))
        elif o["self_motion"] > 0:
            lim = (None if o["joint_limits"] == "model" else o["q_star"])
            try:
                planner = {"horizon": float(o["plan_horizon_s"]),
                           "lead": float(o["plan_lead_s"]),
                           "max_joint_speed": float(o["plan_joint_speed"]),
                           "spread": float(o["plan_spread"])}
                self.extra.append(SelfMotionTerm(
                    robot, float(o["self_motion"]), q_limit=lim, mode=o["self_motion_mode"],
                    planner=planner, backend=self._backend,
                    **{arg: cast(o[opt]) for arg, (opt, cast) in SCAN_ARGUMENTS.items()}))
            except ParameterError as exc:
                option = SCAN_ARGUMENTS.get(exc.parameter or "", (None,))[0]
                if option is not None:
                    raise ParameterError(str(exc), parameter=option) from None
                if exc.parameter == "robot":  # not the planar 3R arm
                    raise ParameterError(f"{exc}; use preset = 'spatial' (or set "
                                         "self_motion = 0) for this robot",
                                         parameter="self_motion") from None
                raise ParameterError(str(exc), parameter="self_motion") from None
        self.drive = None  # the self-motion term whose velocity the damping tracks
        if self.extra and o["self_motion_drive"] == "damping":
            if self.nsd <= 0:
                raise ParameterError("'damping' needs null_space_damping > 0",
                                     parameter="self_motion_drive")
            self.drive = self.extra[-1]
        if o["posture"] > 0:  # after the drive's term: the drive follows the scan alone
            self.extra.append(PostureTerm(robot.n, float(o["posture"])))
        self.kalman = o["obstacles"] == "kalman"
        # the planner predicts with the estimator's velocities, whatever the objective sees
        self.estimate = self.kalman or (o["self_motion"] > 0 and (
            o["self_motion_mode"] == "plan" or o["scan_foresight_s"] > 0))
        self._estimate: tuple[np.ndarray, np.ndarray] | None = None
        self.lookahead = float(o["lookahead_s"])
        self.sigma_a = float(o["estimate_sigma_a"])
        self.estimator: ObstacleEstimator | None = None
        self._g_x = np.zeros(robot.n)
        self._H_x = np.zeros((robot.n, robot.n))
        self._mdata = robot.model.createData()
        self._D = None  # (n, n) null-space damping matrix of this step, or None
        self._cmd = np.zeros(robot.n)
        self._Dbuf = np.zeros((robot.n, robot.n))
        self._leak_n = np.broadcast_to(np.asarray(self.leak, float), (robot.n,)).copy()
        self._eye_n = np.eye(robot.n)
        self._eye_m = np.eye(robot.m)
        self.tau_o = np.zeros(robot.n)
        self.sens.reset()
        self._gq_zero = np.zeros(robot.n)
        self._H_none = np.zeros((0, 0))
        if self._backend == "numba" and self.nsd > 0:
            # Compile (or load from numba's cache) now, not in the first control period.
            _fast.null_space_damping(np.eye(robot.n), np.eye(robot.m, robot.n), self.nsd,
                                     1e-6, np.zeros((robot.n, robot.n)))

    def scan_whole(self) -> None:
        """From now on take each self-motion scan whole, its decision at once
        (``self_motion_chunks = 0``), dropping a scan under way: for a one-period map
        (:class:`wholearm.stability.LoopMap`), whose repeated evaluations of one period must
        all see the same decision rather than advance a scan in parts."""
        for term in self.extra:
            if isinstance(term, SelfMotionTerm):
                term.chunks = 0
                term.job = None
            elif isinstance(term, SpatialSelfMotionTerm):
                term.per_step = 0
                term.job = None

    def command(self, u) -> np.ndarray:
        """The flow's current tau_o, plus the null-space damping ``-b M N v`` if set."""
        if self.nsd <= 0.0:
            return self.tau_o
        self._D = self.null_space_damping_matrix(u.kin)
        v = u.kin.v
        if self.drive is not None:  # track the planner's self-motion velocity
            v = v - self.drive.velocity_reference(u.kin)
        np.subtract(self.tau_o, self._D @ v, out=self._cmd)
        return self._cmd

    def null_space_damping_matrix(self, kin) -> np.ndarray:
        """``b M N = b (M - J^T Lambda J)`` ``(n, n)``: damping of the self-motion alone.

        ``N = I - Jbar J`` is the task's dynamically consistent null-space projector
        (``Jbar = M^-1 J^T Lambda``, ``Lambda = (J M^-1 J^T)^-1``, Khatib 1987). The torque
        ``-b M N v = -N^T (b M v)`` lies in the range of ``N^T``, so it does not accelerate
        the tip (``J M^-1 N^T = 0``), and ``v^T M N v >= 0``: it only dissipates, at the
        same rate b [1/s] in every self-motion direction whatever the arm's inertia.
        Lambda is damped near singularities (``1e-6 tr``), as in ``potential-field``.
        """
        model = self.robot.model
        M = pin.crba(model, self._mdata, kin.q)  # upper triangle filled
        J = kin.J
        if self._backend == "numba":
            if not _fast.null_space_damping(M, J, self.nsd, 1e-6, self._Dbuf):
                from ..exceptions import SimulationError

                raise SimulationError("the mass matrix became singular")
            return self._Dbuf
        M = np.triu(M) + np.triu(M, 1).T
        MiJT = np.linalg.solve(M, J.T)
        Lam = J @ MiJT
        Lam += (1e-6 * np.trace(Lam)) * self._eye_m
        return self.nsd * (M - J.T @ np.linalg.solve(Lam, J))

    def gradient(self, ctx: ObjectiveContext, S: np.ndarray):
        """grad_{tau_o} I (11) ``(n,)`` and the objective's value (20)."""
        Sq = S[: self.n]  # the terms depend on q only: dI/dxi S = dI/dq S_q
        values = []
        g = None
        for term in self.terms:
            if self.decoupled:
                # (21) with alpha_i = mu_i = 0 for i != j: column j keeps link j and joint j.
                v, gi = term.decoupled_gradient(ctx, Sq)
            else:
                v, gi = term.value_grad_q(ctx)
            values.append(v)
            g = gi if g is None else g + gi
        if g is None:
            g = self._gq_zero.copy()
        if not self.decoupled:
            g = g @ Sq
        return g, self._record(values)

    def _record(self, values) -> float:
        """Keep the terms' values for :meth:`diagnostics`; returns their sum, I (20)."""
        value = sum(values)
        self._last = (value, *values)
        return value

    def advance(self, u, out, dt: float) -> None:
        """Integrate (14) and (10) over one control period (implicit / explicit Euler)."""
        if not np.isfinite(u.obstacles).all():
            from ..exceptions import MeasurementError

            raise MeasurementError(f"obstacle measurement is not finite at t = {u.t:.3f} s")
        lj = self.loop.jacobians(u.kin, out.e, out.ed, out.force, out.tau, out.tau_cmd,
                                 self._D)
        S = self.sens.step(lj.A, lj.B, dt)
        ctx = ObjectiveContext(self.robot, u.kin, u.x_ref, self.obstacle_positions(u), u.radii,
                               self._estimate, u.segments)
        if self.lm:
            self._advance_lm(u, out, ctx, S, dt)
            return
        if self._backend == "numba" and not self.decoupled:
            self._advance_fast(u, out, ctx, S, dt)
            return
        g, _ = self.gradient(ctx, S)
        if u.t < self.start_s:
            return
        self._integrate(-dt * (self.gamma * g + self.leak * self.tau_o), out, u.t)  # (10)

    def takes_capsules(self) -> bool:
        """The whole-arm obstacle term, and no planar closed-form self-motion scan."""
        return self.obst.capsules and not any(isinstance(t, SelfMotionTerm)
                                              for t in self.extra)

    def obstacle_positions(self, u) -> np.ndarray:
        """Obstacle centres ``(K, 3)`` the objective sees: the camera's held samples, or the
        Kalman estimate (latency compensated) predicted ``lookahead_s`` ahead."""
        if not self.estimate or u.stamps is None or not len(u.radii):
            return u.obstacles
        if self.estimator is None:
            self.estimator = ObstacleEstimator(u.obstacles, sigma_a=self.sigma_a)
        self.estimator.step(u.stamps, u.obstacles)
        now = self.estimator.predict(u.t)
        self._estimate = (now, self.estimator.v)
        if not self.kalman:
            return u.obstacles
        return now if self.lookahead == 0.0 else self.estimator.predict(u.t + self.lookahead)

    def lm_step(self, ctx: ObjectiveContext, S: np.ndarray):
        """The Levenberg-Marquardt step in tau_o ``(n,)`` and the objective's value.

        With ``S_q`` the q rows of S, ``g`` = dI/dq and ``H`` the Gauss-Newton model of
        d2I/dq2 (:meth:`~wholearm.objective.Term.value_grad_hess_q`), the step is

            dtau = -(S_q^T (H + mu I) S_q)^-1 S_q^T g

        the change of tau_o that minimizes the local model of I through the sensitivities,
        with ``mu`` [1/rad^2] the LM damping in joint space: where I is curved more than mu
        the step is Newton's (scale-free), where it is flatter it is a gradient step of
        gain 1/mu. S_q^T g is the gradient (11) of the paper's flow.

        The joint-limit barrier enters g but not H: Newton's step on a barrier stops
        where its quadratic model has its minimum, a small fraction of the way back from
        the limit, so near a limit its push would vanish under the normalization. As a
        gradient term it pushes back at the trust region's rate.
        """
        values = []
        g = H = None
        for term in self.terms:
            v, gi, Hi = term.value_grad_hess_q(ctx)
            values.append(v)
            g = gi if g is None else g + gi
            if term.curvature_in_step:  # the barrier's is left out (see the docstring)
                H = Hi if H is None else H + Hi
        gx, Hx = self._extra_terms(ctx)
        Sq = S[: self.n]
        H = Hx.copy() if H is None else H + Hx
        H += self.lm_mu * self._eye_n
        Mt = Sq.T @ H @ Sq
        Mt += (1e-12 * np.trace(Mt) + 1e-300) * self._eye_n
        value = self._record(values)
        dtau = -np.linalg.solve(Mt, (gx if g is None else g + gx) @ Sq)
        pred = float(np.abs(Sq @ dtau).max())  # the joint motion the step predicts [rad]
        if pred > self.lm_step_max:  # trust region
            dtau *= self.lm_step_max / pred
        return dtau, value

    def _extra_terms(self, ctx: ObjectiveContext):
        """Summed gradient and Hessian model of the terms beyond (20)'s three."""
        if not self.extra:
            return self._g_x, self._H_x
        g = np.zeros(self.n)
        H = np.zeros((self.n, self.n))
        for term in self.extra:
            term.update(ctx, self._t)
            _, gi, Hi = term.value_grad_hess_q(ctx)
            g += gi
            H += Hi
        return g, H

    def _advance_lm(self, u, out, ctx: ObjectiveContext, S: np.ndarray, dt: float) -> None:
        """tau_o' = gamma (dtau - kappa tau_o) - leak tau_o, bounded, with anti-windup."""
        self._t = u.t
        if self._backend == "numba":
            self._advance_lm_fast(u, out, ctx, S, dt)
            return
        dtau, _ = self.lm_step(ctx, S)
        if u.t < self.start_s:
            return
        self._integrate(
            dt * (self.gamma * (dtau - self.kappa * self.tau_o) - self.leak * self.tau_o), out, u.t)

    def _integrate(self, step: np.ndarray, out, t: float) -> None:
        """tau_o += step, bounded by +-tau_max, with conditional integration: a component
        that would push a saturated joint further is not integrated (anti-windup)."""
        if out.saturated.any():
            step[out.saturated & (step * out.tau_cmd > 0)] = 0.0
        self.tau_o = np.minimum(np.maximum(self.tau_o + step, self._neg_tau_max), self.tau_max)
        if not np.isfinite(self.tau_o).all():
            _non_finite(t)

    def _compiled_terms(self, ctx: ObjectiveContext, hessian: bool):
        """dI/dq ``(n,)`` and, if ``hessian``, the Gauss-Newton model ``(n, n)`` of the terms,
        each by its own compiled kernel (:meth:`~wholearm.objective.Term.kernel`; numpy for
        a term without one), seeded with the further terms (LM only); keeps the values."""
        kernels = [term.kernel(ctx) for term in self.terms]
        if hessian:
            gx, Hx = self._extra_terms(ctx)
            # _extra_terms' arrays are new when there are further terms, else shared zeros
            gq, H = (gx, Hx) if self.extra else (gx.copy(), Hx.copy())
        else:
            gq, H = self._gq_zero.copy(), self._H_none
        values = []
        for term, kernel in zip(self.terms, kernels, strict=True):
            model = hessian and term.curvature_in_step
            if kernel is None:
                v, gi, Hi = term.value_grad_hess_q(ctx)
                gq += gi
                if model:
                    H += Hi
            else:
                fn, args = kernel
                v = fn(*args, gq, H, model)
            values.append(v)
        self._record(values)
        return gq, H

    def _advance_lm_fast(self, u, out, ctx: ObjectiveContext, S: np.ndarray,
                         dt: float) -> None:
        """:meth:`lm_step` and the step of :meth:`_advance_lm`, compiled (wholearm._fast)."""
        gq, H = self._compiled_terms(ctx, True)
        if u.t < self.start_s:
            return
        if not _fast.lm_update(gq, H, S, self.lm_mu, self.lm_step_max, self.gamma, self.kappa,
                               self._leak_n, self.tau_o, self.tau_max, out.saturated,
                               out.tau_cmd, dt):
            _non_finite(u.t)

    def _advance_fast(self, u, out, ctx: ObjectiveContext, S: np.ndarray, dt: float) -> None:
        """:meth:`gradient` (full) and the step of (10), compiled (wholearm._fast)."""
        gq, _ = self._compiled_terms(ctx, False)
        if u.t < self.start_s:
            return
        if not _fast.flow_update(gq, S, self.gamma, self.leak, self.tau_o, self.tau_max,
                                 out.saturated, out.tau_cmd, dt):
            _non_finite(u.t)

    def get_state(self) -> np.ndarray:
        """The flow's evolving state, flat ``(n + k n,)``, k = 2n + m (after :meth:`reset`).

        Layout (indices into the returned vector)::

            [0, n)             tau_o [N m], the state of (10)
            [n, n + k n)       S of (14), row-major: entry n + i n + j = d xi_i / d tau_o,j,
                               with xi = [q, q', q_I] (rows 0..n-1, n..2n-1, 2n..k-1)

        States added to the flow later are appended after S, so that these indices keep
        their meaning (:func:`wholearm.stability.state_blocks` names the blocks).
        The same layout serves both flows: the LM flow's null-space damping is a function of
        (q, v), not a state. The self-motion scan's chosen direction and the obstacle
        estimator's filter change only at scans and camera frames; they are not part of
        this vector and stay as they are across :meth:`set_state`.
        """
        if not hasattr(self, "sens"):
            raise ParameterError("gradient-flow: the state exists after reset()")
        return np.concatenate([self.tau_o, self.sens.S.ravel()])

    def set_state(self, x: np.ndarray) -> None:
        """Restore a state from :meth:`get_state` (copied; the layout is documented there)."""
        if not hasattr(self, "sens"):
            raise ParameterError("gradient-flow: the state exists after reset()")
        n, k = self.n, self.sens.k
        x = np.asarray(x, dtype=float)
        if x.shape != (n + k * n,) or not np.all(np.isfinite(x)):
            raise ParameterError(f"gradient-flow state must be {n + k * n} finite values "
                                 f"(tau_o, then S row-major), got shape {x.shape}")
        self.tau_o = x[:n].copy()
        self.sens.S = x[n:].reshape(k, n).copy()

    def diagnostics(self) -> dict[str, float]:
        """Objective terms and the sensitivity's size at the last step."""
        out = {"I": float(self._last[0])}
        names = [t.name for t in self.terms] or ["track", "obstacle", "barrier"]
        out.update({f"I_{k}": float(x) for k, x in zip(names, self._last[1:], strict=True)})
        return {**out,
                "clearance_est": self.obst.last_clearance if hasattr(self, "obst") else math.nan,
                "S_norm": float(np.abs(self.sens.S).max()) if hasattr(self, "sens") else 0.0}


class _option_error:
    """Re-raise a term's :class:`ParameterError` with the option it came from in
    ``parameter`` (``keys`` maps the term's parameter names that are not option names)."""

    def __init__(self, keys: dict[str, str]):
        self.keys = keys

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind, exc, tb) -> bool:
        if isinstance(exc, ParameterError) and exc.parameter in self.keys:
            exc.parameter = self.keys[exc.parameter]
        return False


def _non_finite(t: float) -> None:
    from ..exceptions import SimulationError

    raise SimulationError(f"tau_o became non-finite at t = {t:.3f} s")
