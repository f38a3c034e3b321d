"""Metrics of a run: clearances from the collision geometry (coal), tracking, limits."""

from __future__ import annotations

import math

import coal
import numpy as np
import pinocchio as pin

from .robot import Robot


class ClearanceModel:
    """Signed distance from obstacle spheres to each link's collision geometry (coal).

    Link i owns the collision objects attached to the joint that carries link i.
    Distances are surface to surface [m]; negative means penetration.
    """

    def __init__(self, robot: Robot):
        self.robot = robot
        self.gmodel = robot.collision_model
        self.gdata = pin.GeometryData(self.gmodel)
        self.data = robot.model.createData()
        self.link_geoms = robot.link_geometry_ids()
        self.req = coal.DistanceRequest()
        self.req.enable_signed_distance = True
        self.res = coal.DistanceResult()

    def update(self, q: np.ndarray) -> None:
        """Place the geometry at configuration q."""
        pin.forwardKinematics(self.robot.model, self.data, q)
        pin.updateGeometryPlacements(self.robot.model, self.data, self.gmodel, self.gdata)

    def link_distances(self, center: np.ndarray, radius: float) -> np.ndarray:
        """Signed surface distance from the sphere to each link ``(L,)`` [m] (after update)."""
        sphere = coal.Sphere(float(radius))
        tf = coal.Transform3s(np.eye(3), np.asarray(center, float))
        out = np.full(len(self.link_geoms), math.inf)
        for i, ids in enumerate(self.link_geoms):
            for k in ids:
                self.res.clear()
                geom = self.gmodel.geometryObjects[k].geometry
                M = self.gdata.oMg[k]
                d = coal.distance(
                    geom, coal.Transform3s(M.rotation, M.translation), sphere, tf, self.req, self.res
                )
                out[i] = min(out[i], d)
        return out


def clearances(robot: Robot, q: np.ndarray, obstacles: np.ndarray, radii: np.ndarray,
               every: int = 1) -> np.ndarray:
    """Clearance ``(N, K, L)`` [m] along a trajectory; rows not sampled (``every``) are NaN."""
    cm = ClearanceModel(robot)
    N, K = len(q), len(radii)
    out = np.full((N, K, len(cm.link_geoms)), np.nan)
    for k in range(0, N, every):
        cm.update(q[k])
        for o in range(K):
            out[k, o] = cm.link_distances(obstacles[k, o], radii[o])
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
        c = clearances(robot, q, arrays["obstacle_true"], radii)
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
