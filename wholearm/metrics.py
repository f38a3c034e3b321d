"""Metrics of a run: clearances from the collision geometry (coal), tracking, limits."""

from __future__ import annotations

import numpy as np

from .distance import WholeArmDistance
from .exceptions import ModelError
from .guards import GuardEvent
from .supervisor import StaleEvent
from .robot import Robot, carried_by


def check_geometry(robot: Robot) -> None:
    """Refuse a robot whose clearances the metrics cannot measure (before a run, not after).

    Raises:
        ModelError: a link without collision geometry; the message says what needs it and
            what to do.
    """
    for j, ids in zip(robot.link_joint, robot.link_geometry_ids(), strict=True):
        if not ids:
            raise ModelError(
                f"robot '{robot.name}': the {carried_by(robot.model, j)} has no collision "
                "geometry; the metrics' clearances to the obstacles (min_clearance_m, "
                "collided) are measured on every link's collision geometry: add a "
                "<collision> element to that link in the URDF (or simulate without "
                "[[obstacle]])")


def clearances(robot: Robot, q: np.ndarray, obstacles: np.ndarray, radii: np.ndarray,
               every: int = 1, segments: np.ndarray | None = None) -> np.ndarray:
    """Clearance ``(N, K, L)`` [m] along a trajectory; rows not sampled (``every``) are NaN.

    Signed surface-to-surface distances from the obstacle spheres (or capsules, with their
    half-axes ``segments`` ``(K, 3)``) to each link's collision geometry
    (:class:`wholearm.distance.WholeArmDistance`, the query of the whole-arm obstacle
    term); negative means penetration.
    """
    check_geometry(robot)
    query = WholeArmDistance(robot)
    radii = np.asarray(radii, float)
    N, K = len(q), len(radii)
    out = np.full((N, K, query.L), np.nan)
    if N:
        out[::every] = query.clearances(obstacles[::every], radii, q[::every], segments)
    return out


def compute_metrics(robot: Robot, arrays: dict, radii: np.ndarray, settle_s: float,
                    sim_time_s: float, wall_time_s: float) -> dict:
    """The metrics.json dictionary of a run (see the README for each key)."""
    t, q, tau = arrays["t"], arrays["q"], arrays["tau"]
    lim = robot.effort_limit
    finite = bool(all(np.all(np.isfinite(arrays[k])) for k in ("q", "v", "tau", "tau_o")))
    m: dict = {"finite": finite, "control_steps": int(len(t))}
    K = len(radii)
    if K:
        c = clearances(robot, q, arrays["obstacle_true"], radii,
                       segments=arrays.get("obstacle_segment"))
        per_link = np.nanmin(c, axis=(0, 1)) if len(t) else np.full(c.shape[2], np.nan)
        m["min_clearance_m"] = float(np.nanmin(per_link)) if len(t) else None
        m["min_clearance_per_link_m"] = [float(x) for x in per_link]
        m["collided"] = bool(np.nanmin(per_link) <= 0.0) if len(t) else False
        hit = np.nanmin(c, axis=1) <= 0.0  # (N, L)
        m["collision_time_s"] = float(t[np.argmax(np.any(hit, axis=1))]) if np.any(hit) else None
        m["collided_links"] = [int(i + 1) for i in np.nonzero(np.any(hit, axis=0))[0]]
    else:
        m.update(min_clearance_m=None, min_clearance_per_link_m=[], collided=False,
                 collision_time_s=None, collided_links=[])
    e = arrays["x_master"] - arrays["x_slave"]
    en = np.linalg.norm(e, axis=1)
    after = t >= settle_s
    m["settle_s"] = float(settle_s)
    m["tracking_rms_m"] = float(np.sqrt(np.mean(en[after] ** 2))) if np.any(after) else None
    m["tracking_max_m"] = float(np.max(en[after])) if np.any(after) else None
    margin = np.minimum(q - robot.lower, robot.upper - q) if len(t) else np.zeros((0, robot.n))
    m["min_joint_margin_rad"] = float(np.min(margin)) if len(t) else None
    m["joints_inside_limits"] = bool(np.all(margin > 0)) if len(t) else True
    m["max_abs_torque_nm"] = [float(x) for x in np.max(np.abs(tau), axis=0)] if len(t) else []
    m["torque_limits_nm"] = [float(x) for x in lim]
    m["torques_inside_limits"] = bool(np.all(np.abs(tau) <= lim * (1 + 1e-12)))
    sat = arrays.get("saturated")
    m["saturated_fraction"] = float(np.mean(np.any(sat, axis=1))) if len(t) else 0.0
    m["max_abs_tau_o_nm"] = [float(x) for x in np.max(np.abs(arrays["tau_o"]), axis=0)] \
        if len(t) else []
    m["sim_time_s"] = float(sim_time_s)
    m["wall_time_s"] = float(wall_time_s)
    m["realtime_factor"] = float(sim_time_s / wall_time_s) if wall_time_s > 0 else None
    return m


def fallback_metrics(arrays: dict, events: list[GuardEvent]) -> dict:
    """``fallbacks``, ``fallback_time_s`` and ``fallback_events`` of a run.

    The count and the times come from the run's ``fallback`` array (one flag per control
    step, so that they can be recomputed from ``run.npz``); ``fallback_events`` adds what
    was bad and why, from the controller's record (:mod:`wholearm.guards`). An event's
    ``until`` is the first step back on the avoidance's tau_o (None: it lasted to the end).
    """
    t = arrays["t"]
    flag = np.asarray(arrays.get("fallback", np.zeros(len(t), bool)), bool)
    starts = np.flatnonzero(flag & ~np.concatenate([[False], flag[:-1]]))
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    return {"fallbacks": int(len(starts)),
            "fallback_time_s": float(np.count_nonzero(flag) * dt),
            "fallback_start_s": [float(t[i]) for i in starts],
            "fallback_events": [e.to_dict() for e in events if e.t <= float(t[-1])]
            if len(t) else []}


def stale_metrics(arrays: dict, events: list[StaleEvent],
                  rejected: list[tuple[float, str]] | None = None) -> dict:
    """``stale_time_s`` (from the run's ``stale`` array) and ``stale_events``: each period
    with no valid frame for ``staleness_s``, when, until and the behaviour that acted;
    ``rejected_measurements``: the bursts of bad obstacle measurements dropped like lost
    frames (time of each burst's start, why; :meth:`wholearm.guards.Guard.reject`)."""
    t = arrays["t"]
    flag = np.asarray(arrays.get("stale", np.zeros(len(t), bool)), bool)
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    return {"stale_time_s": float(np.count_nonzero(flag) * dt),
            "stale_events": [e.to_dict() for e in events if len(t) and e.t <= float(t[-1])],
            "rejected_measurements": [{"t": a, "why": b} for a, b in rejected or []]}
