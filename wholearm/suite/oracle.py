"""Feasibility oracle for the planar arm: does any collision-free posture path exist.

The oracle knows the obstacles' true future. For a 3R arm and a 2-D task the postures that
put the tip on the reference x_ref(t) form, at each instant, a one-dimensional set: the
last link's absolute angle phi on two elbow branches (:meth:`PlanarArm.self_motion`). The
oracle samples that set on a grid (``n_phi`` angles x 2 branches) at time layers
``rate_hz`` apart, from ``settle_s`` to the end of the run, and marks a sample admissible
when

* the wrist is reachable (the reference is reached exactly),
* every joint lies strictly inside +-q* (the limits the controller's barrier enforces),
  intersected with the model's own limits, and
* every link's collision box keeps at least ``clearance_m`` from every obstacle sphere
  (the same geometry and signed distance as ``wholearm.metrics``, in closed form).

Two samples of consecutive layers are linked when no joint moves more than
``max_joint_speed * dt`` between them (a joint-speed bound; branch changes included, which
are possible only near the stretched elbow). A dynamic programme over the layers computes,
for every sample, the best bottleneck: the largest, over posture paths from the start to
that sample, of the smallest clearance along the path (joint limits and reach are hard).
The task is feasible when the best bottleneck at the last layer is at least
``clearance_m``; that bottleneck is ``min_clearance_m``.

The start is the posture of the PID-only run at ``settle_s``: every method starts from the
same ``q0`` and, before the obstacles come, has little reason to move the arm in its null
space, so the posture at settling is given, not chosen. The path starts from the admissible
samples of the first layer nearest to it (within one step of the nearest): the posture
itself when it is admissible, else the nearest ones inside the limits, where a joint-limit
barrier would hold the arm (the PID alone may leave +-q* in a saturated start).
``start="any"`` lets the path start from any admissible sample instead (an upper bound on
feasibility). Before ``settle_s`` the arm is the PID-only run's, which every method shares
through the saturated start-up: a scenario whose obstacle comes within ``clearance_m`` of
that arm before settling is infeasible, whatever follows (except with ``start="any"``).

Where it can be wrong (README, "Generated scenario suites"): it is optimistic in ignoring
the arm's dynamics and torque limits, the camera (it knows the future) and what happens
between time layers; it is conservative in asking for exact tracking (success allows 3 mm
rms), a 10 mm clearance (success needs > 0), a joint-speed bound below the arm's, and in
its grid (paths between grid angles are not searched).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..exceptions import ParameterError
from ..planar import PlanarArm
from ..schema import finite
from ..self_motion import backtrack, search_layers

#: The joint limit the controller's barrier enforces (the README's ``q_star``) [rad].
Q_STAR = 2.618


@dataclass(frozen=True)
class Feasibility:
    """What the oracle found for one scenario.

    Attributes:
        feasible: a posture path exists that meets every condition.
        min_clearance_m: the best achievable smallest clearance along a path that reaches
            the reference inside the joint limits and the speed bound [m]; ``-inf`` when no
            such path exists at all, ``inf`` with no obstacle.
        blocked_at_s: the first time at which every path has failed [s] (None if feasible).
        reason: one line: why it is infeasible, or "feasible".
        t: the time layers ``(L,)`` [s].
        q: the best path ``(L, 3)`` [rad] (the one achieving ``min_clearance_m``), or None.
        clearance: the clearance along that path ``(L,)`` [m], or None.
        q_start: the start posture given ``(3,)`` [rad], or None for ``start="any"``.
        start_offset_rad: how far (largest joint difference) the nearest admissible sample
            of the first layer is from ``q_start`` [rad]; 0 when it is admissible, ``inf``
            when the first layer has no admissible sample.
    """

    feasible: bool
    min_clearance_m: float
    blocked_at_s: float | None
    reason: str
    t: np.ndarray
    q: np.ndarray | None
    clearance: np.ndarray | None
    q_start: np.ndarray | None
    start_offset_rad: float = 0.0


@dataclass(frozen=True)
class OracleOptions:
    """The oracle's discretization and bounds (defaults: README, "Generated scenario suites").

    Attributes:
        rate_hz: time layers per second [Hz].
        n_phi: grid angles of the last link over a full turn.
        max_joint_speed: bound on every joint's speed between layers [rad/s].
        clearance_m: the clearance every link must keep from every obstacle [m].
        q_star: symmetric joint limit [rad] (intersected with the model's limits).
    """

    rate_hz: float = 25.0
    n_phi: int = 720
    max_joint_speed: float = 2.0
    clearance_m: float = 0.01
    q_star: float = Q_STAR

    def __post_init__(self) -> None:
        for k in ("rate_hz", "max_joint_speed", "q_star"):
            v = getattr(self, k)
            if not (isinstance(v, int | float) and finite(v) and v > 0):
                raise ParameterError(f"oracle {k} must be a positive number, got {v!r}")
        if not (isinstance(self.n_phi, int) and self.n_phi >= 8):
            raise ParameterError(f"oracle n_phi must be an integer >= 8, got {self.n_phi!r}")
        if not finite(self.clearance_m):
            raise ParameterError(f"oracle clearance_m must be finite, got {self.clearance_m!r}")


def feasibility(arm: PlanarArm, t: np.ndarray, x_ref: np.ndarray, centers: np.ndarray,
                radii: np.ndarray, q_start: np.ndarray | None,
                options: OracleOptions | None = None,
                pinned: np.ndarray | None = None) -> Feasibility:
    """Search the self-motion set over the time layers ``t`` (see the module docstring).

    Args:
        arm: the planar arm's geometry.
        t: time layers ``(L,)`` [s], equally spaced.
        x_ref: the reference at those times ``(L, 2)`` [m].
        centers: obstacle centres at those times ``(L, K, 3)`` [m].
        radii: obstacle radii ``(K,)`` [m].
        q_start: the start posture ``(3,)`` [rad], or None to start anywhere admissible.
        options: discretization and bounds.
        pinned: postures ``(Lp, 3)`` the path must keep over the first Lp layers (the
            samples nearest to them, as for the start): the "causal" oracle of
            :func:`check`.
    """
    o = options or OracleOptions()
    t = np.asarray(t, float)
    L, P = len(t), o.n_phi
    if L < 2:
        raise ParameterError("the oracle needs at least two time layers")
    dt = float(t[1] - t[0])
    step = o.max_joint_speed * dt  # [rad] per joint between layers
    phi = np.linspace(-math.pi, math.pi, P, endpoint=False)
    dphi = 2 * math.pi / P
    # phi = theta_3 is a sum of the three joints (plus constants): it moves <= 3 steps.
    W = min(int(math.ceil(3 * step / dphi)), (P - 1) // 2)
    lo = np.maximum(arm.lower, -o.q_star)
    hi = np.minimum(arm.upper, o.q_star)
    radii = np.asarray(radii, float)
    centers = np.asarray(centers, float).reshape(L, len(radii), 3)

    q, reached = arm.self_motion(np.asarray(x_ref, float), phi)  # (L, 2, P, 3), (L, 2, P)
    ok = reached & np.all((q > lo) & (q < hi), axis=-1)
    c = np.full((L, 2, P), -np.inf)
    c[ok] = _node_clearance(arm, q, ok, centers, radii)

    # -- start --------------------------------------------------------------------------
    V = c[0].copy()
    start_offset = 0.0
    if q_start is not None:
        # The admissible samples nearest to the start posture (within one step of the
        # nearest): the posture itself when it is admissible, else its nearest admissible
        # neighbours, as a joint-limit barrier would hold the arm just inside.
        q_start = np.asarray(q_start, float)
        dist = np.where(np.isfinite(V), np.max(np.abs(q[0] - q_start), axis=-1), np.inf)
        start_offset = float(dist.min())
        V[dist > start_offset + step] = -np.inf
    pin_q = np.zeros((0, 3)) if pinned is None else np.asarray(pinned, float)
    for k in range(1, min(len(pin_q), L)):
        dist = np.where(np.isfinite(c[k]), np.max(np.abs(q[k] - pin_q[k]), axis=-1), np.inf)
        c[k, dist > float(dist.min()) + step] = -np.inf
    elbow_ok = np.abs(arm.elbow(q)) <= step  # (L, 2, P): a branch change is possible here
    V, back, best = search_layers(q, c, V, step, W, elbow_ok, "bottleneck")

    thr = o.clearance_m
    feasible = bool(best[-1] >= thr)
    blocked = None
    path = path_c = None
    if best[-1] > -np.inf:
        path, nodes = backtrack(q, back, L - 1, int(np.argmax(V)))
        path_c = c[np.arange(L), nodes[:, 0], nodes[:, 1]]
    if feasible:
        reason = "feasible"
    else:
        kb = int(np.argmax(best < thr))
        blocked = float(t[kb])
        if kb == 0:
            reason = ("no admissible posture at settling: every posture is out of the "
                      "limits or within the clearance of an obstacle")
        elif best[kb] == -np.inf:
            reason = (f"blocked at t = {t[kb]:.2f} s: no posture path reaches the reference "
                      f"inside +-{o.q_star:g} rad at <= {o.max_joint_speed:g} rad/s")
        else:
            reason = (f"blocked at t = {t[kb]:.2f} s: every posture path comes within "
                      f"{best[kb] * 1e3:.1f} mm of an obstacle (< {thr * 1e3:g} mm)")
    return Feasibility(feasible, float(best[-1]), blocked, reason, t, path, path_c,
                       None if q_start is None else q_start.copy(), start_offset)


def _node_clearance(arm: PlanarArm, q: np.ndarray, ok: np.ndarray, centers: np.ndarray,
                    radii: np.ndarray, chunk: int = 50_000) -> np.ndarray:
    """Smallest clearance over links and obstacles of the admissible samples ``(M,)`` [m]."""
    lk = np.nonzero(ok)
    M = len(lk[0])
    if not len(radii):
        return np.full(M, np.inf)
    qs = q[lk]  # (M, 3)
    out = np.empty(M)
    for a in range(0, M, chunk):
        b = min(a + chunk, M)
        cl = arm.clearance(qs[a:b], centers[lk[0][a:b]], radii)  # (m, K, 3)
        out[a:b] = cl.min(axis=(1, 2))
    return out


# -- scenarios ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Nominal:
    """The PID-only (avoidance "none") run of a scenario's task, without its obstacles.

    With no avoidance the arm's motion does not depend on the obstacles or the camera, so
    this run is also the scenario's own "none" run.

    Attributes:
        t: control instants ``(N,)`` [s].
        q: joint positions ``(N, 3)`` [rad].
        x_ref: the reference ``(N, 2)`` [m].
        tracking_rms_m, tracking_max_m: tracking after ``settle_s`` [m].
        settle_s: [s].
    """

    t: np.ndarray
    q: np.ndarray
    x_ref: np.ndarray
    tracking_rms_m: float
    tracking_max_m: float
    settle_s: float

    def q_at(self, t: float) -> np.ndarray:
        """Posture at the control instant nearest to t ``(3,)``."""
        return self.q[int(np.clip(np.searchsorted(self.t, t), 0, len(self.t) - 1))]


def nominal_run(scenario: dict) -> Nominal:
    """Run a resolved scenario's task with avoidance "none" and no obstacle.

    Raises:
        SimulationError: the PID-only run did not complete.
    """
    from ..exceptions import SimulationError
    from ..scenario import build, resolve

    raw = {k: v for k, v in scenario.items() if k not in ("obstacle", "controller")}
    ctl = {k: v for k, v in scenario.get("controller", {}).items()
           if not isinstance(v, dict)}
    raw["controller"] = {**ctl, "avoidance": "none"}
    s = resolve(raw)
    res = build(s).run()
    if res.error in ("interrupted", "terminated"):
        from ..exceptions import Terminated

        raise Terminated if res.error == "terminated" else KeyboardInterrupt
    if not res.completed:
        raise SimulationError(f"the PID-only run of '{s['name']}' stopped: {res.error}")
    a = res.arrays
    return Nominal(a["t"], a["q"], a["x_master"], res.metrics["tracking_rms_m"],
                   res.metrics["tracking_max_m"], s["settle_s"])


def check(scenario: dict, nominal: Nominal | None = None,
          options: OracleOptions | None = None, start: str = "nominal",
          reaction_s: float = 0.3) -> Feasibility:
    """The oracle on a scenario (resolved or raw): layers from ``settle_s`` to the end.

    Args:
        scenario: a scenario dictionary (the TOML schema).
        nominal: its PID-only run (:func:`nominal_run`); run here when not given.
        options: discretization and bounds.
        start: ``"nominal"``: from the PID-only posture at settling (default, see the
            module docstring); ``"any"``: from any admissible posture; ``"causal"``: as
            "nominal", and the path keeps the PID-only posture until ``reaction_s`` after
            the first obstacle starts to move. An obstacle at rest does not tell where it
            will go, so no controller that sees only the present can move out of its way
            before then; the plain oracle may (it knows the future), and counts scenarios
            that only foresight solves.
        reaction_s: [s] with "causal".

    Raises:
        ScenarioError: an invalid scenario; ModelError: a robot that is not planar 3R.
    """
    from ..scenario import build_obstacles, resolve, robot_from_config

    if start not in ("nominal", "any", "causal"):
        raise ParameterError(f"oracle start must be 'nominal', 'any' or 'causal', got {start!r}")
    if not (finite(reaction_s) and reaction_s >= 0):
        raise ParameterError(f"oracle reaction_s must be non-negative, got {reaction_s!r}")
    o = options or OracleOptions()
    s = resolve(scenario)
    arm = PlanarArm.from_robot(robot_from_config(s["robot"]))
    if nominal is None:
        nominal = nominal_run(s)
    t = layer_times(s["settle_s"], s["duration"], o.rate_hz)
    k = np.clip(np.searchsorted(nominal.t, t - 1e-9), 0, len(nominal.t) - 1)
    obstacles = build_obstacles(s)
    centers = np.array([[ob.position(float(ti)) for ob in obstacles] for ti in t])
    radii = np.array([ob.radius for ob in obstacles])
    centers = centers.reshape(len(t), len(radii), 3)
    q0 = None if start == "any" else nominal.q_at(s["settle_s"])
    if q0 is not None and len(radii):
        early = _before_settling(arm, nominal, obstacles, radii, o.clearance_m)
        if early is not None:
            t_e, c_e = early
            reason = (f"blocked at t = {t_e:.2f} s, before settling ({s['settle_s']:g} s): "
                      f"the arm at its start comes within {c_e * 1e3:.1f} mm of an "
                      f"obstacle (< {o.clearance_m * 1e3:g} mm)")
            return Feasibility(False, c_e, t_e, reason, t, None, None, q0.copy())
    pinned = None
    if start == "causal" and len(radii):
        moved = np.any(np.linalg.norm(centers - centers[:1], axis=-1) > 1e-3, axis=1)
        t_move = float(t[int(np.argmax(moved))]) if moved.any() else math.inf
        pinned = nominal.q[k[t < t_move + reaction_s]]
    return feasibility(arm, t, nominal.x_ref[k], centers, radii, q0, o, pinned)


def _before_settling(arm: PlanarArm, nominal: Nominal, obstacles, radii: np.ndarray,
                     clearance_m: float, every: int = 5) -> tuple[float, float] | None:
    """The first instant before ``settle_s`` at which the PID-only arm comes within
    ``clearance_m`` of an obstacle, and its clearance then; None if it never does.

    The search starts at settling from the PID-only posture, which every method shares
    until then (the avoidance starts after the saturated start-up), so an obstacle that
    reaches that arm earlier makes the scenario infeasible: no posture path can start.
    Every ``every``-th control instant is checked (10 ms at 500 Hz).
    """
    k = np.nonzero(nominal.t < nominal.settle_s)[0][::every]
    if not len(k):
        return None
    tk = nominal.t[k]
    centers = np.stack([ob.motion.positions(tk) for ob in obstacles], axis=1)
    c = arm.clearance(nominal.q[k], centers, radii).min(axis=(1, 2))  # (len(k),)
    bad = np.nonzero(c < clearance_m)[0]
    if not len(bad):
        return None
    return float(tk[bad[0]]), float(c[bad[0]])


def layer_times(t0: float, t1: float, rate_hz: float) -> np.ndarray:
    """Equally spaced layers ``1 / rate_hz`` apart from t0 to at most t1 ``(L,)`` [s]."""
    n = int(math.floor((t1 - t0) * rate_hz + 1e-9)) + 1
    return t0 + np.arange(max(n, 2)) / rate_hz
