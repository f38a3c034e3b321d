"""A scan of the task's self-motion manifold: where can the arm go without moving the tip?

The gradient flow (10) is local: squeezed between an obstacle and a joint limit, or with the
obstacle inside the elbow, the self-motion that lowers (20) here can lead into a dead end
while the way out lies the other way around. For an arm with one degree of redundancy (the
planar 3R arm with a 2-D task) the self-motion set of the current reference is a closed
curve (both elbow branches, joined where the first two links stretch out). This module
follows that curve from the current posture in both directions, by continuation along the
null space of J with a Gauss-Newton correction back onto the reference (no inverse
kinematics is solved), and measures the clearance along the way with coal.

:class:`SelfMotionScan` returns the direction in which the best posture lies, and how far,
where "best" is the largest clearance reachable without passing closer to an obstacle than
the arm is now (or than ``safe`` [m], whichever is smaller). The gradient flow turns that
into a term of its objective (:class:`~wholearm.objective.SelfMotionTerm`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from .exceptions import ParameterError
from .robot import Robot


@dataclass(frozen=True)
class ScanResult:
    """Outcome of one scan.

    ``direction`` is +1 or -1 along :meth:`SelfMotionScan.null_vector` (sign-aligned with
    ``reference``), or 0 when no posture is better than the current one by ``margin``.
    ``distance`` is the joint-space arc length to the best posture [rad], ``clearance`` the
    clearance there [m] and ``current`` the clearance now [m].
    """

    direction: int
    distance: float
    clearance: float
    current: float
    reference: np.ndarray  # (n,) the null vector the direction refers to
    options: tuple = ()  # ((sign, clearance, distance), ...): the best of each direction

    def choose(self, previous: int, margin: float) -> tuple[int, float]:
        """Direction and distance with hysteresis: keep ``previous`` while it still leads
        to a posture at least as clear as this one, unless the other way is better by
        ``margin`` [m]."""
        best = {s: (v, d) for s, v, d in self.options}
        if previous in best and best[previous][0] >= self.current - 1e-9:
            other = best.get(-previous)
            if other is None or other[0] <= best[previous][0] + margin:
                return previous, best[previous][1]
        return self.direction, self.distance


class SelfMotionScan:
    """Continuation along the self-motion curve, both ways, with clearances from coal."""

    def __init__(self, robot: Robot, step: float = 0.08, max_length: float = 2 * math.pi,
                 q_limit=None, safe: float = 0.02, cap: float = 0.12, margin: float = 0.01):
        if robot.n - robot.m != 1:
            raise ParameterError(
                f"the self-motion scan needs one degree of redundancy (n - m = 1); this "
                f"robot has n = {robot.n}, m = {robot.m}")
        for name, val in (("step", step), ("max_length", max_length), ("safe", safe),
                          ("cap", cap)):
            if not (math.isfinite(val) and val > 0):
                raise ParameterError(f"scan {name} must be positive, got {val!r}")
        if not (math.isfinite(margin) and margin >= 0):
            raise ParameterError(f"scan margin must be non-negative, got {margin!r}")
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.step, self.steps = float(step), max(2, int(max_length / step))
        lim = np.asarray(q_limit if q_limit is not None else np.inf, float)
        self.lower = np.broadcast_to(-lim, (robot.n,)).copy() if lim.ndim == 0 else -lim
        self.upper = -self.lower
        self.safe, self.cap, self.margin = float(safe), float(cap), float(margin)
        self.gmodel = robot.collision_model
        self.gdata = pin.GeometryData(self.gmodel)
        self.geoms = [k for ids in robot.link_geometry_ids() for k in ids]
        self.req = coal.DistanceRequest()
        self.req.enable_signed_distance = True
        self.res = coal.DistanceResult()
        self._rows = robot._rows

    # -- kinematics on the scan's own data -------------------------------------------------
    def _jacobian(self, q: np.ndarray):
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        J = pin.getFrameJacobian(model, data, self.robot.tip_id, pin.LOCAL_WORLD_ALIGNED)
        x = data.oMf[self.robot.tip_id].translation
        return J[self._rows], x[self._rows]

    @staticmethod
    def null_vector(J: np.ndarray) -> np.ndarray:
        """Unit vector spanning the null space of J ``(m, m + 1)``."""
        return np.linalg.svd(J)[2][-1]

    def clearance(self, q: np.ndarray, obstacles: np.ndarray, radii: np.ndarray) -> float:
        """Smallest signed distance from any obstacle sphere to any link at q [m]."""
        pin.updateGeometryPlacements(self.model, self.data, self.gmodel, self.gdata, q)
        best = math.inf
        for o in range(len(radii)):
            sphere = coal.Sphere(float(radii[o]))
            tf = coal.Transform3s(np.eye(3), np.asarray(obstacles[o], float))
            for k in self.geoms:
                self.res.clear()
                M = self.gdata.oMg[k]
                d = coal.distance(self.gmodel.geometryObjects[k].geometry,
                                  coal.Transform3s(M.rotation, M.translation), sphere, tf,
                                  self.req, self.res)
                best = min(best, d)
        return best

    # -- the scan --------------------------------------------------------------------------
    def _follow(self, q0: np.ndarray, x_ref: np.ndarray, n0: np.ndarray, obstacles, radii):
        """Clearances along one direction of the curve ``(s,)`` with their arc lengths."""
        q, n_prev = q0.copy(), n0
        cl, arc = [], []
        for i in range(1, self.steps + 1):
            J, _ = self._jacobian(q)
            n = self.null_vector(J)
            if n @ n_prev < 0:
                n = -n
            q = q + self.step * n
            for _ in range(2):  # Gauss-Newton back onto the reference
                J, x = self._jacobian(q)
                q = q + J.T @ np.linalg.solve(J @ J.T, x_ref - x)
            J, x = self._jacobian(q)
            if np.linalg.norm(x_ref - x) > 1e-3 or np.any(q < self.lower) \
                    or np.any(q > self.upper):
                break  # off the reference (a singularity) or past a joint limit
            if i > 2 and np.linalg.norm(q - q0) < self.step:
                break  # around the whole closed curve
            cl.append(self.clearance(q, obstacles, radii))
            arc.append(i * self.step)
            n_prev = n
        return np.array(cl), np.array(arc)

    def scan(self, q: np.ndarray, x_ref: np.ndarray, obstacles: np.ndarray,
             radii: np.ndarray) -> ScanResult:
        """Follow the curve both ways from q; return where the best posture lies."""
        J, _ = self._jacobian(q)
        n0 = self.null_vector(J)
        if len(radii) == 0:
            return ScanResult(0, 0.0, math.inf, math.inf, n0)
        now = self.clearance(q, obstacles, radii)
        if now >= self.cap:  # clear enough here: nothing to look for
            return ScanResult(0, 0.0, now, now, n0)
        floor = min(now, self.safe)  # the path may not pass closer than this
        best = (0, 0.0, min(now, self.cap))
        options = []
        for sign in (1, -1):
            cl, arc = self._follow(q, x_ref, sign * n0, obstacles, radii)
            if not len(cl):
                continue
            ok = np.minimum.accumulate(cl) >= floor  # the path so far keeps the floor
            if not ok.any():
                continue
            idx = np.flatnonzero(ok)
            val = np.minimum(cl[idx], self.cap)
            j = idx[int(np.argmax(val))]  # first (shortest) of the best
            v = min(cl[j], self.cap)
            options.append((sign, float(v), float(arc[j])))
            if v > best[2] + self.margin or (best[0] and v > best[2] - 1e-9
                                              and arc[j] < best[1]):
                best = (sign, float(arc[j]), v)
        return ScanResult(best[0], best[1], best[2], min(now, self.cap), n0, tuple(options))
