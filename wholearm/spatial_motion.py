"""A scan of a spatial arm's self-motion: sampled postures that keep the tip, and the best.

The planar 3R arm's self-motion is one curve, walked in closed form by
:class:`wholearm.self_motion.SelfMotionScan`. A spatial arm with a position task (the
Panda: n - m = 4 free directions, the UR5: 3) has a self-motion manifold of that
dimension and no closed form. :class:`SpatialScan` samples it around the current posture:
along fixed directions of the null space of the tip Jacobian J (each column of a basis and
its opposite, and further unit combinations), at growing path lengths, each sample
projected back onto the reference's manifold by Gauss-Newton steps on the tip position
(Pinocchio's kinematics and frame Jacobian). Each sample is scored as the planar scan
scores: the smaller of its whole-arm clearance (:class:`wholearm.distance.WholeArmDistance`,
coal) and its joint margin times ``rad_to_m``, capped. A direction's path keeps the floor
when its shorter samples do. The chosen posture is the best one that beats staying by
``margin``, a longer path paying ``per_rad``. The drive then tracks a velocity toward it
in the null space (:meth:`velocity`), through the null-space damping of the recommended
flow, exactly as on the planar arm (deviation 31).

The sample directions are drawn once, from a fixed seed, in the coordinates of the null
space basis: the scan is deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .distance import WholeArmDistance
from .exceptions import ParameterError
from .robot import Robot
from .schema import count, finite
from .self_motion import joint_margin, run_parts


@dataclass(frozen=True)
class SpatialScanResult:
    """The outcome of one scan: the chosen posture ``target`` ``(n,)`` (None: stay), its
    score and the current posture's [m], and the path length to it [rad]."""

    target: np.ndarray | None
    score: float
    current: float
    distance: float
    samples: int


class SpatialScan:
    """Sampled self-motion postures of a spatial arm around q, scored by clearance.

    Args:
        robot: the arm (its task axes give the tip coordinates the samples keep).
        directions: unit directions in null-space coordinates besides the basis' +- columns.
        steps: path lengths [rad] tried along each direction, increasing.
        iterations: Gauss-Newton steps that put each sample's tip back on the reference.
        floor: a path may pass no closer than min(current score, floor) [m].
        cap: scores are capped here [m].
        margin: a posture must beat staying by this much [m].
        rad_to_m: weight of a joint margin [m/rad] in the score.
        per_rad: what a posture further along must gain per radian [m/rad].
        tolerance: [m] a sample whose tip ends further than this from the reference is
            dropped (the projection did not converge: the manifold turns away there).
        seed: of the extra directions.
        foresight_s: [s] 0, or a sample is also scored against the obstacles predicted at
            constant velocity at ``foresight_samples`` instants up to this far ahead, each
            plus ``foresight_slack`` times how far ahead (as the planar scan, deviation 27).
    """

    def __init__(self, robot: Robot, directions: int = 12,
                 steps: tuple[float, ...] = (0.2, 0.4, 0.7, 1.0), iterations: int = 5,
                 floor: float = 0.02, cap: float = 0.12, margin: float = 0.01,
                 rad_to_m: float = 0.25, per_rad: float = 0.005, tolerance: float = 2e-3,
                 seed: int = 0, foresight_s: float = 0.0, foresight_samples: int = 4,
                 foresight_slack: float = 0.02):
        self.robot = robot
        n, m = robot.n, robot.m
        self.free = n - m
        if self.free < 1:
            raise ParameterError(f"a self-motion scan needs a redundant arm; this one has "
                                 f"{n} joints for a {m}-D task")
        directions = count("directions", directions, 0, 10_000)
        iterations = count("iterations", iterations, 1, 10_000)
        seed = count("seed", seed, 0)
        foresight_samples = count("foresight_samples", foresight_samples, 1, 1000)
        steps = tuple(float(s) for s in steps)
        if not steps or any(not (finite(s) and s > 0) for s in steps) or \
                list(steps) != sorted(steps):
            raise ParameterError(f"scan steps must be positive and increasing, got {steps}")
        for name, val in (("floor", floor), ("cap", cap), ("rad_to_m", rad_to_m),
                          ("tolerance", tolerance)):
            if not (finite(val) and val > 0):
                raise ParameterError(f"scan {name} must be positive, got {val!r}")
        for name, val in (("margin", margin), ("per_rad", per_rad)):
            if not (finite(val) and val >= 0):
                raise ParameterError(f"scan {name} must be non-negative, got {val!r}")
        eye = np.eye(self.free)
        extra = np.random.default_rng(seed).normal(size=(int(directions), self.free))
        extra /= np.maximum(np.linalg.norm(extra, axis=1, keepdims=True), 1e-12)
        #: directions in null-space coordinates ``(D, n - m)``
        self.coords = np.vstack([eye, -eye, extra])
        self.steps = np.array(steps)
        self.iterations = int(iterations)
        self.floor, self.cap, self.margin = float(floor), float(cap), float(margin)
        self.rad_to_m, self.per_rad, self.tol = float(rad_to_m), float(per_rad), float(tolerance)
        self.lower, self.upper = robot.lower, robot.upper
        self.data = robot.model.createData()
        # the score's smallest clearance (WholeArmDistance.min_clearance: no pair is
        # computed whose bound exceeds the best so far, nor the cap)
        self.distance = WholeArmDistance(robot)
        # the foresight's predicted obstacles ((T + 1) K of them) in a query of their own:
        # one query for both sizes would rebuild its geometry model at every switch
        self.rank_distance = WholeArmDistance(robot)
        self.rows = robot.task_rows
        if not (finite(foresight_s) and foresight_s >= 0 and int(foresight_samples) >= 1
                and finite(foresight_slack) and foresight_slack >= 0):
            raise ParameterError("scan foresight_s and foresight_slack must be non-negative "
                                 "and foresight_samples at least 1")
        self.taus = float(foresight_s) * np.arange(1, int(foresight_samples) + 1) \
            / int(foresight_samples) if foresight_s > 0 else np.zeros(0)
        self.slack = float(foresight_slack)

    def tip(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tip on the task axes ``(m,)`` and its Jacobian ``(m, n)`` at q (own data)."""
        model, data, r = self.robot.model, self.data, self.robot
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        # a copy: the translation is a view of this scan's own data, which the next call
        # overwrites (a caller keeping x as a reference would see it move)
        x = data.oMf[r.tip_id].translation[self.rows].copy()
        J = pin.getFrameJacobian(model, data, r.tip_id, pin.LOCAL_WORLD_ALIGNED)[:3][self.rows]
        return x, J

    def null_basis(self, J: np.ndarray) -> np.ndarray:
        """An orthonormal basis of the null space of J ``(n, n - m)`` (SVD)."""
        return np.linalg.svd(J)[2][J.shape[0]:].T

    def project(self, q: np.ndarray, x_ref: np.ndarray) -> tuple[np.ndarray, float]:
        """q moved onto the reference by Gauss-Newton steps; the tip error left [m]."""
        for _ in range(self.iterations):
            x, J = self.tip(q)
            e = x_ref - x
            q = q + J.T @ np.linalg.solve(J @ J.T + 1e-9 * np.eye(len(e)), e)
        x, _ = self.tip(q)
        return q, float(np.linalg.norm(x_ref - x))

    def score(self, q: np.ndarray, obstacles: np.ndarray, radii: np.ndarray,
              offset: np.ndarray | None = None, segments: np.ndarray | None = None,
              distance: WholeArmDistance | None = None) -> float:
        """The smaller of the clearance [m] and the joint margin times rad_to_m, capped.
        ``offset`` ``(K,)`` [m] is added to each obstacle's clearance (the slack of a
        prediction); ``segments``: capsules' half-axes ``(K, 3)`` (None: spheres);
        ``distance``: the query to use (default: :attr:`distance`)."""
        s = min(float(joint_margin(q, self.lower, self.upper)) * self.rad_to_m, self.cap)
        if len(radii):  # only the smallest clearance, pairs nearest first (branch and bound)
            s = (distance or self.distance).min_clearance(obstacles, radii, q, offset, s,
                                                          segments)
        return s

    def scan(self, q: np.ndarray, x_ref: np.ndarray, obstacles: np.ndarray,
             radii: np.ndarray, velocities: np.ndarray | None = None,
             segments: np.ndarray | None = None) -> SpatialScanResult:
        """The best sampled posture reachable from q at the reference x_ref; with
        ``velocities`` ``(K, 3)`` and ``foresight_s`` > 0 the samples are ranked by the
        smaller of their present and predicted scores (the path keeps the present floor).
        ``segments``: capsules' half-axes ``(K, 3)`` (None: spheres)."""
        return run_parts(self.parts(q, x_ref, obstacles, radii, velocities, segments))

    def parts(self, q: np.ndarray, x_ref: np.ndarray, obstacles: np.ndarray,
              radii: np.ndarray, velocities: np.ndarray | None = None,
              segments: np.ndarray | None = None):
        """:meth:`scan` as a generator that yields before each sample (the first part is
        the present posture's score, the null basis and nothing more) and returns the
        :class:`SpatialScanResult`: a caller can spread one scan over control steps
        (:class:`wholearm.objective.SpatialSelfMotionTerm`). Its inputs are copied."""
        q = np.array(q, float)
        x_ref = np.array(x_ref, float)
        obstacles = np.array(obstacles, float)
        radii = np.array(radii, float)
        segments = None if segments is None else np.array(segments, float)
        rank = None  # (obstacles, radii, offsets) the samples are ranked against
        if velocities is not None and len(self.taus) and len(radii):
            K = len(radii)
            pred = np.vstack([obstacles] + [obstacles + t * np.asarray(velocities, float)
                                            for t in self.taus])
            rank = (pred, np.tile(radii, len(self.taus) + 1),
                    np.concatenate([np.zeros(K), np.repeat(self.slack * self.taus, K)]),
                    None if segments is None else np.tile(segments, (len(self.taus) + 1, 1)))
        now = self.score(q, obstacles, radii, segments=segments)
        now_goal = now if rank is None else self.score(q, *rank, distance=self.rank_distance)
        if now_goal >= self.cap:
            return SpatialScanResult(None, now_goal, now_goal, 0.0, 0)
        _, J = self.tip(q)
        N = self.null_basis(J)
        floor = min(now, self.floor)
        best_u, best, best_d = now_goal, None, 0.0
        count = 0
        for c in self.coords:
            u = N @ c  # unit: N is orthonormal, c a unit vector
            for s in self.steps:
                yield  # a part ends before each sample
                qc, err = self.project(q + s * u, x_ref)
                count += 1
                if not err <= self.tol:  # (NaN too) the projection did not reach the tip:
                    break  # the manifold turns away, this direction ends here
                v = self.score(qc, obstacles, radii, segments=segments)
                if v < floor:
                    break  # the path would pass nearer than the floor
                if rank is not None:
                    v = min(v, self.score(qc, *rank, distance=self.rank_distance))
                d = float(np.abs(qc - q).max())
                gain = v - self.per_rad * d
                if gain > best_u - self.per_rad * best_d + (0.0 if best is not None
                                                            else self.margin):
                    best_u, best, best_d = v, qc, d
        return SpatialScanResult(best, best_u, now_goal, best_d, count)

    @staticmethod
    def velocity(q: np.ndarray, J: np.ndarray, target: np.ndarray, speed: float,
                 lead: float) -> np.ndarray:
        """The joint velocity toward ``target`` in the null space of J ``(n,)`` [rad/s]:
        ``N (target - q)``, scaled to ``min(speed, |.| / lead)`` (N = I - J^+ J)."""
        d = target - q
        d = d - np.linalg.pinv(J) @ (J @ d)
        norm = float(np.linalg.norm(d))
        if norm < 1e-9:
            return np.zeros_like(q)
        return d * (min(speed, norm / lead) / norm)
