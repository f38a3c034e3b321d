"""A scan of the task's self-motion set: where can the arm go without moving the tip?

The gradient flow (10) is local: squeezed between an obstacle and a joint limit, or with the
obstacle inside the elbow, the self-motion that lowers (20) here can lead into a dead end
while the way out lies the other way around. For the planar 3R arm with a 2-D task the
postures that put the tip on the reference form a closed curve: the last link's absolute
angle phi on two elbow branches, joined where the first two links stretch out or fold
(:meth:`~wholearm.planar.PlanarArm.self_motion`). :class:`SelfMotionScan` samples that curve
at the current reference, scores every posture by its clearance from the measured obstacles
and its joint margin, and walks the curve from the current posture both ways to find the
best posture that can be reached without passing closer to an obstacle (or to a joint
limit) than the arm is now, or than ``floor`` [m], whichever is smaller.

It only chooses a direction along the self-motion; the gradient flow moves the arm there
through a term of its objective (:class:`~wholearm.objective.SelfMotionTerm`). No joint
reference is computed or tracked: the PID still acts on the Cartesian error alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .exceptions import ParameterError
from .planar import PlanarArm


@dataclass(frozen=True)
class ScanResult:
    """Outcome of one scan.

    ``direction`` is +1 (phi increasing on the current branch) or -1, or 0 when no
    posture is better than the current one by ``margin``. ``distance`` is the joint-space
    path length to the best posture [rad], ``score`` its score and ``current`` the current
    posture's score [m] (clearance, or joint margin times ``rad_to_m``, whichever is
    smaller, capped). ``options`` holds ``(direction, score, distance)`` for each way.
    ``tangent`` ``(3,)`` is the unit joint-space direction of +1 at the current posture.
    """

    direction: int
    distance: float
    score: float
    current: float
    tangent: np.ndarray
    options: tuple = ()

    def choose(self, previous: int, margin: float) -> tuple[int, float]:
        """Direction and distance with hysteresis: keep ``previous`` while it still leads
        to a posture at least as good as this one, unless the other way is better by
        ``margin``."""
        best = {s: (v, d) for s, v, d in self.options}
        if previous in best and best[previous][0] >= self.current - 1e-9:
            other = best.get(-previous)
            if other is None or other[0] <= best[previous][0] + margin:
                return previous, best[previous][1]
        return self.direction, self.distance


class SelfMotionScan:
    """Samples the planar self-motion curve and walks it both ways from the current posture.

    Args:
        arm: the planar arm's closed-form geometry.
        samples: number of phi samples on each branch.
        q_limit: joint limits the scan respects: +-q_limit (the paper's q*, a scalar or
            one per joint), or None for the model's own limits.
        floor: a path may pass no closer than min(current score, floor) [m].
        cap: scores are capped here [m]: beyond it every posture is as good.
        margin: a direction must beat staying by this much [m].
        rad_to_m: weight of a joint margin [m/rad] in the score.
        per_rad: what a posture further along the curve must gain per radian of joint
            travel [m/rad]: the nearer of two good postures is chosen.
    """

    def __init__(self, arm: PlanarArm, samples: int = 360, q_limit=None, floor: float = 0.02,
                 cap: float = 0.12, margin: float = 0.01, rad_to_m: float = 0.25,
                 per_rad: float = 0.005):
        if int(samples) < 8:
            raise ParameterError(f"scan samples must be at least 8, got {samples!r}")
        for name, val in (("floor", floor), ("cap", cap), ("rad_to_m", rad_to_m)):
            if not (math.isfinite(val) and val > 0):
                raise ParameterError(f"scan {name} must be positive, got {val!r}")
        if not (math.isfinite(margin) and margin >= 0):
            raise ParameterError(f"scan margin must be non-negative, got {margin!r}")
        self.arm = arm
        self.P = int(samples)
        self.phi = np.linspace(-math.pi, math.pi, self.P, endpoint=False)
        if q_limit is None:
            self.lower, self.upper = arm.lower, arm.upper
        else:
            lim = np.broadcast_to(np.asarray(q_limit, float), (3,))
            self.lower, self.upper = -lim, lim.copy()
        if not (math.isfinite(per_rad) and per_rad >= 0):
            raise ParameterError(f"scan per_rad must be non-negative, got {per_rad!r}")
        self.floor, self.cap, self.margin, self.rad_to_m = floor, cap, margin, rad_to_m
        self.per_rad = per_rad

    def scores(self, x_ref: np.ndarray, obstacles: np.ndarray, radii: np.ndarray):
        """Postures ``(2, P, 3)``, reached ``(2, P)`` and scores ``(2, P)`` [m] at x_ref."""
        q, reached = self.arm.self_motion(np.asarray(x_ref, float)[None, :2], self.phi)
        q, reached = q[0], reached[0]
        return q, reached, self._score(q, obstacles, radii)

    def _score(self, q: np.ndarray, obstacles: np.ndarray, radii: np.ndarray) -> np.ndarray:
        jm = np.minimum(q - self.lower, self.upper - q).min(axis=-1) * self.rad_to_m
        if len(radii):
            c = self.arm.clearance(q, np.asarray(obstacles, float), radii).min(axis=(-1, -2))
            jm = np.minimum(jm, c)
        return np.minimum(jm, self.cap)

    def _walk(self, b: int, i: int, step: int, reached: np.ndarray):
        """Nodes met walking the curve from (b, i) with phi moving by ``step`` ``(M, 2)``.

        Past the last reached sample of a branch the walk turns onto the other branch,
        which meets it there (stretched or folded elbow), going back; it stops where it
        would revisit its start or after ``2 P`` nodes.
        """
        P = self.P
        out = []
        for _ in range(2 * P):
            j = (i + step) % P
            if reached[b, j]:
                i = j
            else:  # the end of this branch's arc: the other branch continues it
                if not reached[1 - b, i]:
                    break
                b, step = 1 - b, -step
            out.append((b, i))
            if len(out) > 2 and out[-1] == out[0]:
                break
        return out

    def scan(self, q: np.ndarray, x_ref: np.ndarray, obstacles: np.ndarray,
             radii: np.ndarray) -> ScanResult:
        """Where along the self-motion of x_ref lies the best posture reachable from q?"""
        Q, reached, V = self.scores(x_ref, obstacles, radii)
        now = float(self._score(np.asarray(q, float)[None], obstacles, radii)[0])
        dq = Q - np.asarray(q, float)
        dq -= (2 * math.pi) * np.rint(dq / (2 * math.pi))
        dist = np.where(reached, np.abs(dq).max(axis=-1), np.inf)
        b0, i0 = np.unravel_index(int(np.argmin(dist)), dist.shape)
        t = Q[b0, (i0 + 1) % self.P] - Q[b0, i0]
        t -= (2 * math.pi) * np.rint(t / (2 * math.pi))
        tangent = t / max(float(np.linalg.norm(t)), 1e-12)
        if not np.isfinite(dist[b0, i0]) or now >= self.cap:
            return ScanResult(0, 0.0, now, now, tangent)
        floor = min(now, self.floor)
        best = (0, 0.0, now)
        options = []
        for sign in (1, -1):
            nodes = self._walk(int(b0), int(i0), sign, reached)
            if not nodes:
                continue
            bb, ii = np.array(nodes).T
            v = V[bb, ii]
            ok = np.minimum.accumulate(v) >= floor  # the path so far keeps the floor
            if not ok[0]:
                continue
            steps = np.diff(Q[np.r_[b0, bb], np.r_[i0, ii]], axis=0)
            steps -= (2 * math.pi) * np.rint(steps / (2 * math.pi))
            arc = np.cumsum(np.linalg.norm(steps, axis=1))  # path length to each node
            k = int(np.argmax(np.where(ok, v - self.per_rad * arc, -np.inf)))
            d = float(arc[k])
            options.append((sign, float(v[k]), d))
            u = v[k] - self.per_rad * d
            if u > best[2] - self.per_rad * best[1] + (0.0 if best[0] else self.margin):
                best = (sign, d, float(v[k]))
        return ScanResult(best[0], best[1], best[2], now, tangent, tuple(options))
