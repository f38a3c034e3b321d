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
from collections.abc import Generator
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from .exceptions import ParameterError
from .planar import PlanarArm
from .schema import count, finite


def joint_margin(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Each posture's smallest distance to a joint limit ``(...)`` [rad] of postures
    ``(..., 3)`` (negative outside the limits)."""
    return np.minimum(q - lower, upper - q).min(axis=-1)


def _grid(arm: PlanarArm, samples: int, q_limit) -> tuple[int, np.ndarray, np.ndarray,
                                                         np.ndarray]:
    """Samples, their last-link angles ``(P,)`` over a full turn, and the joint limits
    (``+-q_limit``, or the model's own when None)."""
    P = int(samples)
    phi = np.linspace(-math.pi, math.pi, P, endpoint=False)
    if q_limit is None:
        return P, phi, arm.lower, arm.upper
    lim = np.broadcast_to(np.asarray(q_limit, float), (3,))
    return P, phi, -lim, lim.copy()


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
    bias: float = 1.0  # the scale of margin and per_rad in this scan (``urgency``)

    def choose(self, previous: int, margin: float,
               reverse_margin: float = 0.0) -> tuple[int, float]:
        """Direction and distance with hysteresis: keep ``previous`` while it still leads
        to a posture at least as good as this one, unless the other way is better by
        ``margin`` (times :attr:`bias`), or by ``reverse_margin`` [m] when that is
        positive (a fixed margin for turning back, which the urgency does not scale)."""
        best = {s: (v, d) for s, v, d in self.options}
        if previous in best and best[previous][0] >= self.current - 1e-9:
            other = best.get(-previous)
            switch = reverse_margin if reverse_margin > 0 else margin * self.bias
            if other is None or other[0] <= best[previous][0] + switch:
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
        foresight_s: [s] how far ahead :meth:`scan` also scores postures against the
            obstacles predicted at constant velocity (0: the present only).
        foresight_slack: [m/s] a prediction tau ahead counts with this times tau added.
        foresight_samples: predicted instants in (0, foresight_s].
        foresight_reach: [m] 0, or each obstacle is predicted over the time it takes to
            travel this far at its estimated speed, within [foresight_s,
            foresight_max_s]; the slack grows with the fraction of that horizon, as it
            does with tau over foresight_s (a slow obstacle is looked at further ahead).
        foresight_max_s: [s] the longest such horizon.
        arrival_speed: [rad/s] 0, or the scan is timed: a posture a path length d away is
            reached at ``d / arrival_speed`` and scored from then on, over the predicted
            instants (the obstacles' clearance before the arm gets there does not count),
            and a path must keep the floor at the instants it passes each posture
            (:meth:`timeline`).
        backend: the clearance's backend (:meth:`PlanarArm.clearance
            <wholearm.planar.PlanarArm.clearance>`: the same values either way), None for
            the default (:func:`wholearm._fast.backend`); the attribute may be set later.
        urgency: [-] u in [0, 1]: ``margin`` and ``per_rad`` are scaled by
            ``max(1 - u, min(1, s / cap))``, s the current posture's score: the nearer the
            arm is to an obstacle, the less a better posture must gain to be worth going to
            (0: fixed).
        joint_floor: [rad] a path may pass no nearer a joint limit than
            min(current joint margin, joint_floor) (0: only the score's floor, which lets
            a path pass ``floor / rad_to_m`` from a limit).
        rise: [m] 0, or the scores that rank the postures (the current one's included)
            may rise by at most this much from one scan to the next, while a fall counts at
            once: a posture must stay good over several scans to draw the arm, and the
            ranking does not swing up and down with the noise of the estimate it is
            predicted from (:meth:`forget` starts afresh). The path's floor is held to the
            present scores, unfiltered.
        joint_reserve: [rad] 0, or the limits the postures are scored against (and that a
            drive reads as ``lower``, ``upper``) are this much inside the joint limits;
            less than half of each joint's range.
        reference_s: [s] 0, or with the reference's velocity given to :meth:`scan`, each
            posture is also scored where the task will have carried it: at each of
            ``foresight_samples`` instants tau in (0, reference_s], the posture of the
            same last-link angle and elbow at the reference extrapolated at constant
            velocity, against the obstacles predicted to tau (at rest without their
            velocities), with ``foresight_slack * tau`` added (:meth:`reference_scores`).
            It ranks the postures (the current one's included) and leaves the path's
            floor to the present scores. Not with the timed scan.
        room: [rad] 0, or each posture ranks by the lowest ranking score within ``room``
            of its last-link angle on its own elbow branch (:meth:`eroded`; rounded to the
            grid, at least one sample): a posture ranks high only if the curve around it is
            clear too, so the arm keeps away from a blocked stretch of its branch before
            that stretch reaches it, and waits in the middle of a clear one. The window
            stops where the branch's reached arc ends: near the stretched or folded elbow,
            where the curve goes on along the other branch, a posture sees one side only.
            The path's floor keeps the present scores. Not with the timed scan.
    """

    def __init__(self, arm: PlanarArm, samples: int = 360, q_limit=None, floor: float = 0.02,
                 cap: float = 0.12, margin: float = 0.01, rad_to_m: float = 0.25,
                 per_rad: float = 0.005, foresight_s: float = 0.0,
                 foresight_slack: float = 0.02, foresight_samples: int = 4,
                 joint_floor: float = 0.0, urgency: float = 0.0,
                 foresight_reach: float = 0.0, foresight_max_s: float = 4.0,
                 arrival_speed: float = 0.0, backend: str | None = None,
                 rise: float = 0.0, joint_reserve: float = 0.0, reference_s: float = 0.0,
                 room: float = 0.0):
        from . import _fast

        self.backend = _fast.backend(backend)
        samples = count("samples", samples, 8, 100_000)
        for name, val in (("floor", floor), ("cap", cap), ("rad_to_m", rad_to_m)):
            if not (finite(val) and val > 0):
                raise ParameterError(f"scan {name} must be positive, got {val!r}")
        if not (finite(margin) and margin >= 0):
            raise ParameterError(f"scan margin must be non-negative, got {margin!r}")
        self.arm = arm
        self.P, self.phi, self.lower, self.upper = _grid(arm, samples, q_limit)
        if not (finite(joint_reserve) and joint_reserve >= 0):
            raise ParameterError(f"scan joint_reserve must be non-negative, got "
                                 f"{joint_reserve!r}", parameter="joint_reserve")
        if joint_reserve >= 0.5 * float(np.min(self.upper - self.lower)):
            raise ParameterError("scan joint_reserve must be less than half of each joint's "
                                 f"range, got {joint_reserve!r}", parameter="joint_reserve")
        self.lower, self.upper = self.lower + joint_reserve, self.upper - joint_reserve
        if not (finite(per_rad) and per_rad >= 0):
            raise ParameterError(f"scan per_rad must be non-negative, got {per_rad!r}")
        self.floor, self.cap, self.margin, self.rad_to_m = floor, cap, margin, rad_to_m
        self.per_rad = per_rad
        if not (finite(foresight_s) and foresight_s >= 0 and finite(
                foresight_slack) and foresight_slack >= 0):
            raise ParameterError("scan foresight_s and foresight_slack must be non-negative, "
                                 f"got {foresight_s!r}, {foresight_slack!r}")
        foresight_samples = count("foresight_samples", foresight_samples, 1, 1000)
        self.foresight_s, self.foresight_slack = float(foresight_s), float(foresight_slack)
        self.foresight_samples = int(foresight_samples)
        if not (finite(foresight_reach) and foresight_reach >= 0
                and finite(foresight_max_s) and foresight_max_s >= self.foresight_s):
            raise ParameterError("scan foresight_reach must be non-negative and "
                                 "foresight_max_s at least foresight_s, got "
                                 f"{foresight_reach!r}, {foresight_max_s!r}")
        self.foresight_reach, self.foresight_max_s = float(foresight_reach), float(
            foresight_max_s)
        if not (finite(arrival_speed) and arrival_speed >= 0):
            raise ParameterError(f"scan arrival_speed must be non-negative, got "
                                 f"{arrival_speed!r}")
        self.arrival_speed = float(arrival_speed)
        if not (finite(joint_floor) and joint_floor >= 0):
            raise ParameterError(f"scan joint_floor must be non-negative, got {joint_floor!r}")
        self.joint_floor = float(joint_floor)
        if not (finite(urgency) and 0 <= urgency <= 1):
            raise ParameterError(f"scan urgency must lie in [0, 1], got {urgency!r}")
        self.urgency = float(urgency)
        if not (finite(rise) and rise >= 0):
            raise ParameterError(f"scan rise must be non-negative, got {rise!r}",
                                 parameter="rise")
        self.rise = float(rise)
        if not (finite(reference_s) and 0 <= reference_s <= 60):
            raise ParameterError(f"scan reference_s must lie in [0, 60] s, got "
                                 f"{reference_s!r}", parameter="reference_s")
        if reference_s > 0 and self.arrival_speed > 0:
            raise ParameterError("the reference's foresight does not go with the timed scan",
                                 parameter="reference_s")
        self.reference_s = float(reference_s)
        if not (finite(room) and 0 <= room <= math.pi):
            raise ParameterError(f"scan room must lie in [0, pi] rad, got {room!r}",
                                 parameter="room")
        if room > 0 and self.arrival_speed > 0:
            raise ParameterError("the scan's room does not go with the timed scan",
                                 parameter="room")
        self.room = float(room)
        # the window's half-width in grid samples: room rounded to the grid, at least one
        self._room_w = max(1, int(round(self.room / (2 * math.pi / self.P)))) \
            if self.room > 0 else 0
        self._last: tuple[np.ndarray, np.ndarray, float] | None = None

    def forget(self) -> None:
        """Drop the last scan's scores that ``rise`` limits the next ones by."""
        self._last = None

    def _limit_rise(self, G: np.ndarray, reached: np.ndarray,
                    now_goal: float) -> tuple[np.ndarray, float]:
        """The ranking scores G and the current posture's, each at most ``rise`` above
        the last scan's (postures reached in both), and remembered for the next scan."""
        if self.rise <= 0:
            return G, now_goal
        last = self._last
        if last is not None and last[0].shape == G.shape:
            G_last, reached_last, now_last = last
            both = reached & reached_last
            if G.ndim == 3:
                both = both[..., None]
            G = np.where(both, np.minimum(G, G_last + self.rise), G)
            now_goal = min(now_goal, now_last + self.rise)
        self._last = (np.array(G, float), np.array(reached, bool), now_goal)
        return G, now_goal

    def eroded(self, G: np.ndarray, reached: np.ndarray) -> np.ndarray:
        """Ranking scores ``(2, P)`` with ``room``: each reached posture's is the smallest
        of G over the reached postures of its branch whose last-link angle lies within
        ``room`` of its own (the grid is circular; unreached samples do not count, so the
        window does not cross to the other branch where the arc ends). G itself when
        ``room`` is 0."""
        w = self._room_w
        if w <= 0:
            return G
        Gi = np.where(reached, G, np.inf)
        padded = np.concatenate([Gi[:, -w:], Gi, Gi[:, :w]], axis=1)
        low = np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1, axis=1).min(-1)
        return np.where(reached, low, G)

    def scores(self, x_ref: np.ndarray, obstacles: np.ndarray, radii: np.ndarray):
        """Postures ``(2, P, 3)``, reached ``(2, P)`` and scores ``(2, P)`` [m] at x_ref."""
        q, reached = self.arm.self_motion(np.asarray(x_ref, float)[None, :2], self.phi)
        q, reached = q[0], reached[0]
        return q, reached, self._score(q, obstacles, radii)

    def _score(self, q: np.ndarray, obstacles: np.ndarray, radii: np.ndarray) -> np.ndarray:
        jm = joint_margin(q, self.lower, self.upper) * self.rad_to_m
        if len(radii):
            c = self.arm.clearance(q, np.asarray(obstacles, float), radii,
                                   self.backend).min(axis=(-1, -2))
            jm = np.minimum(jm, c)
        return np.minimum(jm, self.cap)

    def _walk(self, b: int, i: int, step: int, reached: np.ndarray) -> np.ndarray:
        """Nodes met walking the curve from (b, i) with phi moving by ``step`` ``(M, 2)``.

        Past the last reached sample of a branch the walk turns onto the other branch,
        which meets it there (stretched or folded elbow), going back; it stops where it
        would revisit its start or after ``2 P`` nodes. Run by run: each stretch of reached
        samples of one branch is taken at once. With the numba backend, node by node in one
        compiled call (:func:`wholearm._fast.self_motion_walk`; the same nodes).
        """
        P = self.P
        if self.backend == "numba":
            from . import _fast

            return _fast.self_motion_walk(int(b), int(i), int(step),
                                          np.ascontiguousarray(reached, dtype=bool))
        ar = np.arange(1, P + 1)
        branch: list[int] = []  # the runs' branches, lengths and indices
        length: list[int] = []
        index: list[np.ndarray] = []
        count = 0
        while count < 2 * P:
            idx = (i + step * ar) % P
            run = reached[b, idx]
            m = P if run.all() else int(run.argmin())  # reached samples in a row
            if m:
                branch.append(b)
                length.append(m)
                index.append(idx[:m])
                count += m
                i = int(idx[m - 1])
            if m == P:
                continue
            if not reached[1 - b, i]:  # the end of both branches' arcs
                break
            b, step = 1 - b, -step  # the other branch continues the curve, going back
            branch.append(b)
            length.append(1)
            index.append(np.array([i]))
            count += 1
        if not branch:
            return np.zeros((0, 2), np.int64)
        out = np.empty((count, 2), np.int64)
        out[:, 0] = np.repeat(branch, length)
        out[:, 1] = np.concatenate(index)
        out = out[: 2 * P]
        back = np.nonzero((out[2:, 0] == out[0, 0]) & (out[2:, 1] == out[0, 1]))[0]
        return out[: back[0] + 3] if len(back) else out

    def foresees(self, velocities: np.ndarray | None, radii: np.ndarray) -> bool:
        """Whether a scan with these obstacle velocities looks ahead."""
        return velocities is not None and self.foresight_s > 0 and len(radii) > 0

    def foresight_scores(self, Q: np.ndarray, V: np.ndarray, centers: np.ndarray,
                         velocities: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Scores ``(..., P)`` [m] that also look ahead: the smaller of the present score
        V and, at each of the ``foresight_samples`` instants tau in (0, foresight_s], the
        clearance from the obstacles predicted at constant velocity
        (``centers + tau velocities``) plus ``foresight_slack * tau`` (a prediction
        further ahead is trusted less), capped like V. One clearance call for every
        instant: the predictions are stacked as further obstacles."""
        base = self.foresight_s * np.arange(1, self.foresight_samples + 1) \
            / self.foresight_samples
        K = len(radii)
        vel = np.asarray(velocities, float)
        taus = np.repeat(base[:, None], K, axis=1)  # (T, K)
        if self.foresight_reach > 0:  # each obstacle over the time to travel the reach
            taus = taus * (self.horizons(vel) / self.foresight_s)[None]
        pred = (np.asarray(centers, float)[None] + taus[:, :, None]
                * vel[None]).reshape(-1, 3)  # (T K, 3)
        c = self.arm.clearance(Q, pred, np.tile(radii, len(base)),
                               self.backend).min(axis=-1)  # (..., T K)
        c += np.repeat(self.foresight_slack * base, K)
        return np.minimum(np.minimum(V, c.min(axis=-1)), self.cap)

    def reference_scores(self, x_ref: np.ndarray, xd_ref: np.ndarray, phi: np.ndarray,
                         centers: np.ndarray, velocities: np.ndarray | None,
                         radii: np.ndarray) -> np.ndarray:
        """Scores ``(2, len(phi))`` [m] of the postures of last-link angles phi where the
        task will have carried them (``reference_s``): at each instant tau of
        ``foresight_samples`` in (0, reference_s], the posture of the same phi and elbow at
        ``x_ref + tau xd_ref``, scored like the present ones (clearance and joint margin)
        against the obstacles predicted to tau (``centers + tau velocities``; at rest with
        no velocities), plus ``foresight_slack * tau``; the smallest over the instants,
        capped. An instant at which the extrapolated reference puts that posture out of
        reach does not count (the cap, no constraint, where none does)."""
        taus = self.reference_s * np.arange(1, self.foresight_samples + 1) \
            / self.foresight_samples
        x = (np.asarray(x_ref, float)[:2][None]
             + taus[:, None] * np.asarray(xd_ref, float)[:2][None])  # (T, 2)
        Qf, rf = self.arm.self_motion(x, phi)  # (T, 2, p, 3), (T, 2, p)
        centers = np.asarray(centers, float)
        out = np.full(rf.shape[1:], np.inf)
        for k, tau in enumerate(taus):
            pred = centers if velocities is None else centers + tau * np.asarray(
                velocities, float)
            sc = self._score(Qf[k], pred, radii) + self.foresight_slack * tau
            out = np.where(rf[k], np.minimum(out, sc), out)
        return np.minimum(out, self.cap)

    def horizons(self, velocities: np.ndarray) -> np.ndarray:
        """Each obstacle's prediction horizon ``(K,)`` [s]: ``foresight_s``, or with
        ``foresight_reach`` the time to travel it, within [foresight_s, foresight_max_s]."""
        vel = np.asarray(velocities, float)
        if self.foresight_reach <= 0:
            return np.full(len(vel), self.foresight_s)
        speed = np.sqrt((vel * vel).sum(axis=-1))
        return np.clip(self.foresight_reach / np.maximum(speed, 1e-9), self.foresight_s,
                       self.foresight_max_s)

    def times(self, velocities: np.ndarray) -> np.ndarray:
        """The instants of :meth:`timeline` ``(T + 1,)`` [s]: now, then
        ``foresight_samples`` evenly up to the longest horizon."""
        H = float(self.horizons(velocities).max())
        return H * np.arange(self.foresight_samples + 1) / self.foresight_samples

    def timeline(self, Q: np.ndarray, V: np.ndarray, centers: np.ndarray,
                 velocities: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Scores over time ``(..., T + 1)`` [m] for the timed scan: the present score V,
        then at each later instant of :meth:`times` the smaller of the joint margin's
        score and the clearance from the obstacles predicted at constant velocity, plus
        the slack ``foresight_slack * foresight_s * tau / H_k`` (an obstacle k counts
        only up to its own horizon H_k, :meth:`horizons`, and with the slack the plain
        foresight gives at its horizon), capped like V."""
        vel = np.asarray(velocities, float)
        H = self.horizons(vel)
        taus = self.times(vel)[1:]
        K = len(radii)
        pred = (np.asarray(centers, float)[None] + taus[:, None, None]
                * vel[None]).reshape(-1, 3)  # (T K, 3)
        c = self.arm.clearance(Q, pred, np.tile(radii, len(taus)), self.backend)  # (..., T K, 3)
        c = c.min(axis=-1).reshape(c.shape[:-2] + (len(taus), K))
        slack = self.foresight_slack * self.foresight_s * taus[:, None] / H[None]
        c = np.where(taus[:, None] <= H[None] * (1 + 1e-12), c + slack, np.inf).min(axis=-1)
        jm = joint_margin(Q, self.lower, self.upper)[..., None] * self.rad_to_m
        out = np.empty(c.shape[:-1] + (len(taus) + 1,))
        out[..., 0] = V
        out[..., 1:] = np.minimum(np.minimum(c, jm), self.cap)
        return out

    def looks_along(self, xd_ref: np.ndarray | None) -> bool:
        """Whether a scan with this reference velocity scores the task's future too."""
        return xd_ref is not None and self.reference_s > 0

    def scan(self, q: np.ndarray, x_ref: np.ndarray, obstacles: np.ndarray,
             radii: np.ndarray, velocities: np.ndarray | None = None,
             xd_ref: np.ndarray | None = None) -> ScanResult:
        """Where along the self-motion of x_ref lies the best posture reachable from q?

        With ``velocities`` ``(K, 3)`` [m/s] and ``foresight_s > 0`` the postures are
        ranked by :meth:`foresight_scores` (``obstacles`` then being the estimate's
        present positions); with ``xd_ref`` [m/s] and ``reference_s > 0`` also by
        :meth:`reference_scores`. The path there is still held to the present
        clearances."""
        Q, reached, V = self.scores(x_ref, obstacles, radii)
        G = V
        if velocities is not None and self.foresees(velocities, radii):
            G = (self.timeline if self.arrival_speed > 0 else self.foresight_scores)(
                Q, V, obstacles, velocities, radii)
        F = None
        if xd_ref is not None and self.looks_along(xd_ref):
            F = self.reference_scores(x_ref, xd_ref, self.phi, obstacles, velocities, radii)
            G = np.minimum(G, F)
        return run_parts(self._decide(Q, reached, V, G, q, obstacles, radii, velocities, F))

    def start(self, q: np.ndarray, x_ref: np.ndarray, obstacles: np.ndarray,
              radii: np.ndarray, chunks: int, velocities: np.ndarray | None = None,
              xd_ref: np.ndarray | None = None) -> ScanJob:
        """:meth:`scan` of these inputs (copied), to be done in parts (:class:`ScanJob`):
        the grid's scores in ``chunks`` slices of phi, then the decision in
        :data:`DECISION_PARTS` parts. The result is :meth:`scan`'s, exactly."""
        return ScanJob(self, q, x_ref, obstacles, radii, chunks, velocities, xd_ref)

    def _decide(self, Q: np.ndarray, reached: np.ndarray, V: np.ndarray, G: np.ndarray,
                q: np.ndarray, obstacles: np.ndarray, radii: np.ndarray,
                velocities: np.ndarray | None,
                F: np.ndarray | None = None) -> Generator[None, None, ScanResult]:
        """The walk and the choice of :meth:`scan` on the scored grid (V: the present
        scores, which the path must keep; G: the scores that rank the postures; F: the
        reference's foresight scores, or None), yielding between its
        :data:`DECISION_PARTS` parts. The first two parts share the current posture's
        work: its present score and the nearest grid posture, then its ranking score and
        the rise limit (the same computations as in one part, each of the two no heavier
        than a slice's postures)."""
        q = np.asarray(q, float)
        now = float(self._score(q[None], obstacles, radii)[0])
        timed = G.ndim == 3  # G: (2, P, T + 1) scores over the instants of times()
        dq = Q - q  # the grid posture nearest the current one
        dq -= (2 * math.pi) * np.rint(dq / (2 * math.pi))
        dist = np.where(reached, np.abs(dq).max(axis=-1), np.inf)
        b0, i0 = np.unravel_index(int(np.argmin(dist)), dist.shape)
        if self._room_w > 0:  # the curve around each posture (room; never timed)
            G = self.eroded(G, reached)
        yield
        now_goal = now
        if timed:
            assert velocities is not None
            now_goal = float(self.timeline(q[None], np.array([now]), obstacles, velocities,
                                           radii)[0].min())
            dtau = float(self.times(velocities)[1])
            last = G.shape[-1] - 1
        elif velocities is not None and self.foresees(velocities, radii):
            now_goal = float(self.foresight_scores(q[None], np.array([now]), obstacles,
                                                   velocities, radii)[0])
        if F is not None:  # the current posture carried by the task: its phi's scores
            now_goal = min(now_goal, float(F[b0, i0]))
        if self._room_w > 0 and np.isfinite(dist[b0, i0]):
            now_goal = min(now_goal, float(G[b0, i0]))
        G, now_goal = self._limit_rise(G, reached, now_goal)
        if timed:  # from each instant on: the score of a posture the arm stays at once there
            S = np.minimum.accumulate(G[..., ::-1], axis=-1)[..., ::-1]
        t = Q[b0, (i0 + 1) % self.P] - Q[b0, i0]
        t -= (2 * math.pi) * np.rint(t / (2 * math.pi))
        tangent = t / max(float(np.linalg.norm(t)), 1e-12)
        if not np.isfinite(dist[b0, i0]) or now_goal >= self.cap:
            return ScanResult(0, 0.0, now_goal, now_goal, tangent)
        floor = min(now, self.floor)
        bias = 1.0
        if self.urgency > 0:
            bias = max(1.0 - self.urgency, min(1.0, now_goal / self.cap))
        per_rad, margin = self.per_rad * bias, self.margin * bias
        J = None  # the grid's joint margins [rad], with the floor a path keeps
        if self.joint_floor > 0:
            J = joint_margin(Q, self.lower, self.upper)
            jfloor = min(float(joint_margin(q, self.lower, self.upper)), self.joint_floor)
        best = (0, 0.0, now_goal)
        options = []
        for sign in (1, -1):
            yield
            nodes = self._walk(int(b0), int(i0), sign, reached)
            if not len(nodes):
                continue
            bb, ii = nodes.T
            steps = np.diff(Q[np.r_[b0, bb], np.r_[i0, ii]], axis=0)
            steps -= (2 * math.pi) * np.rint(steps / (2 * math.pi))
            arc = np.cumsum(np.linalg.norm(steps, axis=1))  # path length to each node
            if timed:  # each node from the instant the drive gets there
                j = np.minimum((arc / (self.arrival_speed * dtau)).astype(np.int64), last)
                v = S[bb, ii, j]
                passing = np.minimum(G[bb, ii, j], G[bb, ii, np.minimum(j + 1, last)])
                ok = np.minimum.accumulate(passing) >= floor
            else:
                v = G[bb, ii]
                ok = np.minimum.accumulate(V[bb, ii]) >= floor  # the path keeps the floor
            if J is not None:
                ok &= np.minimum.accumulate(J[bb, ii]) >= jfloor
            if not ok[0]:
                continue
            k = int(np.argmax(np.where(ok, v - per_rad * arc, -np.inf)))
            d = float(arc[k])
            options.append((sign, float(v[k]), d))
            u = v[k] - per_rad * d
            if u > best[2] - per_rad * best[1] + (0.0 if best[0] else margin):
                best = (sign, d, float(v[k]))
        return ScanResult(best[0], best[1], best[2], now_goal, tangent, tuple(options), bias)


#: The parts of a scan's decision after its scores: the current posture's present score
#: and the nearest grid posture; its ranking score and the rise limit; each way's walk.
DECISION_PARTS = 4


T = TypeVar("T")


def run_parts(parts: Generator[None, None, T]) -> T:
    """Run the generator ``parts`` to its end and return its result (a scan done in parts,
    taken whole)."""
    while True:
        try:
            next(parts)
        except StopIteration as stop:
            return stop.value


class ScanJob:
    """One :meth:`SelfMotionScan.scan` spread over calls of :meth:`step`.

    The inputs are copied when the job starts; each :meth:`step` does one part: the
    self-motion postures of one slice of the phi grid, or their scores (``chunks`` slices,
    each elementwise the same computation as the whole grid's), then the decision of
    :meth:`SelfMotionScan.scan` in :data:`DECISION_PARTS` parts. After :attr:`parts`
    ``= 2 chunks + DECISION_PARTS`` steps (``3 chunks + ...`` with foresight: each slice's
    predicted scores are a step of their own) (two fewer when the arm is clear and the walk is
    not needed) :attr:`result` is what :meth:`SelfMotionScan.scan` returns for the same
    inputs, bit for bit (``tests/test_self_motion_scan.py``).

    Args:
        scanner: the scan.
        q, x_ref, obstacles, radii: its inputs (as :meth:`SelfMotionScan.scan`).
        chunks: slices of the grid, 1 to the grid's size.
    """

    def __init__(self, scanner: SelfMotionScan, q: np.ndarray, x_ref: np.ndarray,
                 obstacles: np.ndarray, radii: np.ndarray, chunks: int,
                 velocities: np.ndarray | None = None, xd_ref: np.ndarray | None = None):
        P = scanner.P
        if not 1 <= int(chunks) <= P:
            raise ParameterError(f"scan chunks must lie in [1, {P}], got {chunks!r}",
                                 parameter="chunks")
        self.scanner = scanner
        self.q = np.array(q, float)
        self.x_ref = np.array(x_ref, float)
        self.obstacles = np.array(obstacles, float)
        self.radii = np.array(radii, float)
        # the predictions of reference_scores; those of the foresight, when it looks ahead
        self._moving = np.array(velocities, float) if velocities is not None else None
        self.velocities = self._moving if scanner.foresees(velocities, self.radii) else None
        self.xd_ref = np.array(xd_ref, float) if scanner.looks_along(xd_ref) else None
        self.bounds = np.linspace(0, P, int(chunks) + 1).round().astype(int)
        # each slice: postures, scores, with foresight the predicted scores, and with the
        # reference's foresight the scores along the task
        self.parts = ((2 + (self.velocities is not None) + (self.xd_ref is not None))
                      * int(chunks) + DECISION_PARTS)
        self.result: ScanResult | None = None
        self._parts = self._run()

    @property
    def done(self) -> bool:
        """Whether :attr:`result` is there."""
        return self.result is not None

    def step(self) -> bool:
        """Do the next part; returns :attr:`done`."""
        if self.result is None:
            try:
                next(self._parts)
            except StopIteration as stop:
                self.result = stop.value
        return self.result is not None

    def finish(self) -> ScanResult:
        """Do every part left and return the result."""
        while not self.step():
            pass
        assert self.result is not None
        return self.result

    def _run(self) -> Generator[None, None, ScanResult]:
        sc = self.scanner
        P = sc.P
        x = self.x_ref[None, :2]
        Q = np.empty((2, P, 3))
        reached = np.empty((2, P), bool)
        V = np.empty((2, P))
        vel = self.velocities
        timed = vel is not None and sc.arrival_speed > 0
        G = V if vel is None else np.empty((2, P, sc.foresight_samples + 1) if timed else (2, P))
        F = None
        xd = self.xd_ref
        if xd is not None:
            F = np.empty((2, P))
            if vel is None:
                G = np.empty((2, P))
        for a, b in zip(self.bounds[:-1], self.bounds[1:], strict=True):
            q, r = sc.arm.self_motion(x, sc.phi[a:b])
            Q[:, a:b], reached[:, a:b] = q[0], r[0]
            yield
            V[:, a:b] = sc._score(q[0], self.obstacles, self.radii)
            yield
            if vel is not None:
                G[:, a:b] = (sc.timeline if timed else sc.foresight_scores)(
                    q[0], V[:, a:b], self.obstacles, vel, self.radii)
                yield
            if F is not None and xd is not None:
                F[:, a:b] = sc.reference_scores(self.x_ref, xd, sc.phi[a:b],
                                                self.obstacles, self._moving, self.radii)
                G[:, a:b] = np.minimum(V[:, a:b] if vel is None else G[:, a:b], F[:, a:b])
                yield
        return (yield from sc._decide(Q, reached, V, G, self.q, self.obstacles, self.radii,
                                      vel, F))


# -- search over time layers (shared with the feasibility oracle) --------------------------
def pad(x: np.ndarray, w: int) -> np.ndarray:
    """``x`` with ``w`` entries of each end wrapped around the other end (axis 1: phi)."""
    return np.concatenate([x[:, -w:], x, x[:, :w]], axis=1) if w else x


def best_source(q_prev: np.ndarray, V_prev: np.ndarray, q_new: np.ndarray, S: int,
                step: float, rows: np.ndarray | None = None,
                per_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Best previous value within the joint bound of each target, and its grid index.

    Target j's candidate sources are the S grid angles centred on j (circular); a source
    ``d`` [rad] away (largest joint move) is worth its value minus ``per_rad * d``.

    Args:
        q_prev: padded postures of one branch at the previous layer ``(P + S - 1, 3)``.
        V_prev: their padded values ``(P + S - 1,)``.
        q_new: the postures of the target branch ``(P, 3)``.
        S: window length (odd).
        step: the joint bound between layers [rad].
        rows: only these targets (default: all).
        per_rad: cost of joint travel [value / rad].
    """
    P = len(q_new)
    win = np.lib.stride_tricks.sliding_window_view(q_prev, S, axis=0)  # (P, 3, S)
    vwin = np.lib.stride_tricks.sliding_window_view(V_prev, S)  # (P, S)
    if rows is not None:
        win, vwin, q_new = win[rows], vwin[rows], q_new[rows]
    d = np.abs(win[:, 0, :] - q_new[:, 0, None])
    np.maximum(d, np.abs(win[:, 1, :] - q_new[:, 1, None]), out=d)
    np.maximum(d, np.abs(win[:, 2, :] - q_new[:, 2, None]), out=d)
    v = vwin - per_rad * d if per_rad else vwin
    v = np.where(d <= step, v, -np.inf)
    a = np.argmax(v, axis=1)
    r = np.arange(len(a))
    j = np.arange(P) if rows is None else rows
    return v[r, a], (j + a - S // 2) % P


def search_layers(q: np.ndarray, node: np.ndarray, V0: np.ndarray, step: float, W: int,
                  elbow_ok: np.ndarray, combine: str, per_rad: float = 0.0):
    """Dynamic programme over time layers of the self-motion set.

    Args:
        q: postures ``(L, 2, P, 3)`` (branch, grid angle).
        node: each posture's value ``(L, 2, P)``; ``-inf`` where it is not admissible.
        V0: values at the first layer ``(2, P)`` (``-inf``: not a start).
        step: largest joint move between layers [rad].
        W: half-width of the grid window searched for sources.
        elbow_ok: where a branch change is possible ``(L, 2, P)``.
        combine: ``"bottleneck"`` (a path is worth its smallest node value: the oracle)
            or ``"sum"`` (the sum of its node values minus ``per_rad`` per radian of joint
            travel: the planner).

    Returns:
        ``(V, back, best)``: the last layer's values ``(2, P)``, back-pointers
        ``(L, 2, P)`` (source as ``branch * P + index``) and each layer's best value
        ``(L,)``; the search stops at the first layer with no admissible path.
    """
    L, _, P = node.shape
    V = V0
    back = np.zeros((L, 2, P), np.int32)
    best = np.full(L, -np.inf)
    best[0] = V.max()
    S = 2 * W + 1
    for k in range(1, L):
        if best[k - 1] == -np.inf:
            break
        Vk = np.full((2, P), -np.inf)
        qp = pad(q[k - 1], W)  # (2, P + 2W, 3)
        Vp = pad(V, W)  # (2, P + 2W)
        for b in range(2):
            if not np.isfinite(node[k, b]).any():
                continue
            val, src = best_source(qp[b], Vp[b], q[k, b], S, step, per_rad=per_rad)
            src = src + b * P
            xj = np.nonzero(elbow_ok[k, b] & np.isfinite(node[k, b]))[0]
            if len(xj):  # across branches: only where the elbow is within a step of straight
                ob = 1 - b
                xv, xs = best_source(qp[ob], Vp[ob], q[k, b], S, step, xj, per_rad)
                better = xv > val[xj]
                val[xj[better]] = xv[better]
                src[xj[better]] = xs[better] + ob * P
            Vk[b] = np.minimum(node[k, b], val) if combine == "bottleneck" else node[k, b] + val
            back[k, b] = src
        V = Vk
        best[k] = V.max()
    return V, back, best


def backtrack(q: np.ndarray, back: np.ndarray, last: int,
              flat: int) -> tuple[np.ndarray, np.ndarray]:
    """The posture path ``(last + 1, 3)`` ending at node ``flat`` of layer ``last``, and
    its nodes ``(last + 1, 2)`` (branch, grid index)."""
    P = q.shape[2]
    path = np.empty((last + 1, 3))
    nodes = np.empty((last + 1, 2), np.int64)
    bi, ji = divmod(int(flat), P)
    for k in range(last, -1, -1):
        path[k] = q[k, bi, ji]
        nodes[k] = bi, ji
        if k:
            bi, ji = divmod(int(back[k, bi, ji]), P)
    return path, nodes


def start_values(q0: np.ndarray, q_first: np.ndarray, admissible: np.ndarray,
                 step: float) -> tuple[np.ndarray, np.ndarray]:
    """Starts of the first layer: the admissible samples within one ``step`` of the one
    nearest to ``q0`` (True), and every sample's distance from ``q0`` [rad]."""
    dq = q_first - q0
    dq -= (2 * math.pi) * np.rint(dq / (2 * math.pi))
    dist = np.where(admissible, np.abs(dq).max(axis=-1), np.inf)
    return dist <= float(dist.min()) + step, dist


@dataclass(frozen=True)
class PlanResult:
    """Outcome of one plan.

    ``path`` ``(L, 3)`` is the planned posture at each layer (layer 0 near the current
    posture), ``times`` ``(L,)`` the layers' offsets from now [s], ``score`` ``(L,)`` each
    planned posture's predicted score [m] and ``target`` the posture the arm is sent
    toward (the path at the lead time), or None when no path was found.
    """

    path: np.ndarray | None
    times: np.ndarray
    score: np.ndarray | None
    target: np.ndarray | None


class SelfMotionPlanner:
    """A receding-horizon search of the self-motion set with predicted obstacles.

    Where :class:`SelfMotionScan` scores postures against the obstacles where they are
    now, the planner predicts them ``horizon`` [s] ahead at constant velocity (the Kalman
    estimate, :mod:`wholearm.estimation`), holds the reference, and searches, as the
    feasibility oracle does but on line, for the posture path that keeps clear of them
    over that horizon with little joint travel: a dynamic programme over layers
    ``layer_dt`` apart, each joint moving at most ``max_joint_speed``, on one elbow branch
    unless ``branch_changes`` (:func:`search_layers`, "sum"). A posture's score at a layer
    is its smallest clearance from the predictions between ``1 - spread`` times that
    layer's time and that time (the obstacle may be slower than estimated), less ``growth``
    [m/s] times the prediction's age, or its joint margin times ``rad_to_m``, whichever is
    smaller. A path is worth the sum over its layers of :meth:`node_values`,
    ``-((cap - s) / cap)^2 - steep * max(0, floor - s) / floor`` (s capped at ``cap`` in the
    first part), less ``per_rad`` per radian of joint travel. The arm is sent
    toward the path's posture ``lead`` [s] ahead
    (:class:`~wholearm.objective.SelfMotionTerm`).

    Args:
        arm: the planar arm's closed-form geometry.
        samples: grid angles of the last link over a full turn, per branch.
        q_limit: joint limits (as :class:`SelfMotionScan`).
        horizon, layer_dt, lead: [s].
        max_joint_speed: [rad/s].
        cap, floor: [m]; steep: [-].
        growth: [m/s].
        rad_to_m: [m/rad].
        per_rad: [1/rad].
        spread: [-] fraction by which an obstacle may be slower than its estimate.
        backend: the clearance's backend, as :class:`SelfMotionScan`'s.
        branch_changes: let a path change elbow branch where the elbow is within a step
            of straight, as the feasibility oracle's paths may (a plan made off line over a
            whole run, ``benchmarks/oracle_follow.py``). Off on line: the change passes the
            stretched (or folded) elbow, a singularity of the first two links, at speed,
            which set off tracking bursts.
    """

    def __init__(self, arm: PlanarArm, samples: int = 180, q_limit=None, horizon: float = 1.5,
                 layer_dt: float = 0.1, lead: float = 0.5, max_joint_speed: float = 1.5,
                 cap: float = 0.08, floor: float = 0.015, steep: float = 10.0,
                 growth: float = 0.0, rad_to_m: float = 0.25, per_rad: float = 0.05,
                 spread: float = 0.5, backend: str | None = None,
                 branch_changes: bool = False):
        from . import _fast

        self.backend = _fast.backend(backend)
        samples = count("samples", samples, 8, 100_000)
        for name, val in (("horizon", horizon), ("layer_dt", layer_dt),
                          ("max_joint_speed", max_joint_speed), ("cap", cap),
                          ("rad_to_m", rad_to_m), ("floor", floor)):
            if not (finite(val) and val > 0):
                raise ParameterError(f"planner {name} must be positive, got {val!r}")
        for name, val in (("lead", lead), ("growth", growth), ("per_rad", per_rad),
                          ("steep", steep)):
            if not (finite(val) and val >= 0):
                raise ParameterError(f"planner {name} must be non-negative, got {val!r}")
        self.arm = arm
        self.P, self.phi, self.lower, self.upper = _grid(arm, samples, q_limit)
        self.L = max(int(round(horizon / layer_dt)), 1) + 1
        self.times = layer_dt * np.arange(self.L)
        self.lead_layer = min(int(round(lead / layer_dt)), self.L - 1)
        self.step = max_joint_speed * layer_dt
        self.W = min(int(math.ceil(3 * self.step / (2 * math.pi / self.P))), (self.P - 1) // 2)
        self.cap, self.growth = cap, growth
        if not (finite(spread) and 0.0 <= spread <= 1.0):
            raise ParameterError(f"planner spread must lie in [0, 1], got {spread!r}")
        self.spread = float(spread)
        self._spread = [(int(math.ceil(k * (1.0 - spread) - 1e-9)), k) for k in range(self.L)]
        self.rad_to_m, self.per_rad = rad_to_m, per_rad
        self.floor, self.steep = floor, steep
        self.branch_changes = bool(branch_changes)

    def node_values(self, s: np.ndarray) -> np.ndarray:
        """What a posture of score s [m] adds to a path's worth: ``-((cap - min(s, cap)) /
        cap)^2 - steep max(0, floor - s) / floor`` (the path's travel is charged apart)."""
        sc = np.minimum(s, self.cap)
        return (-((self.cap - sc) / self.cap) ** 2
                - self.steep * np.maximum(self.floor - s, 0.0) / self.floor)

    def scores(self, q: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Scores ``(L, 2, P)`` [m] of the postures ``(2, P, 3)`` at each layer against
        obstacle centres ``(L, K, 3)`` predicted at the layers (not capped): the clearance
        at layer k is the smallest from the predictions of layers ``(1 - spread) k`` to k,
        as the obstacle may be slower than its estimate by that fraction (``spread = 1``:
        a posture must keep clear of the whole stretch the obstacle may cover by then,
        wherever it stops)."""
        s = joint_margin(q, self.lower, self.upper) * self.rad_to_m  # (2, P)
        s = np.broadcast_to(s, (self.L,) + s.shape)
        if len(radii):
            c = self.arm.clearance(q.reshape(1, -1, 3), centers[:, None], radii,
                                   self.backend)  # (L, 2P, K, 3)
            c = c.min(axis=(-1, -2))
            c = np.array([c[j:k + 1].min(axis=0) for j, k in self._spread]).reshape(s.shape)
            c = c - (self.growth * self.times)[:, None, None]
            s = np.minimum(s, c)
        return s

    def scores_along(self, Q: np.ndarray, centers: np.ndarray,
                     radii: np.ndarray) -> np.ndarray:
        """Scores ``(L, 2, P)`` [m] of postures given per layer ``(L, 2, P, 3)`` (the
        self-motion set of a moving reference), each against the predictions between
        ``(1 - spread) k`` and k, as :meth:`scores`."""
        s = joint_margin(Q, self.lower, self.upper) * self.rad_to_m  # (L, 2, P)
        if not len(radii):
            return s
        L = len(Q)
        c = np.empty(s.shape)
        for j, k in self._spread:  # layer k's postures against predictions j..k
            ck = self.arm.clearance(Q[k].reshape(1, -1, 3), centers[j:k + 1, None], radii,
                                    self.backend)  # (k - j + 1, 2P, K, 3)
            c[k] = ck.min(axis=(0, -1, -2)).reshape(s.shape[1:])
        return np.minimum(s, c - (self.growth * self.times[:L])[:, None, None])

    def plan(self, q: np.ndarray, x_ref: np.ndarray, centers: np.ndarray,
             velocities: np.ndarray, radii: np.ndarray) -> PlanResult:
        """Plan from posture q ``(3,)`` at the reference x_ref ``(2,)`` (held over the
        horizon) with obstacles at ``centers`` ``(K, 3)`` moving at ``velocities``
        ``(K, 3)``."""
        tau = self.times
        radii = np.asarray(radii, float)
        c = (np.asarray(centers, float)[None] + tau[:, None, None]
             * np.asarray(velocities, float)[None]) if len(radii) else np.zeros((self.L, 0, 3))
        return self.plan_through(q, x_ref, c, radii)

    def plan_through(self, q: np.ndarray, x_ref: np.ndarray, centers: np.ndarray,
                     radii: np.ndarray) -> PlanResult:
        """Plan from posture q ``(3,)`` with the obstacle centres given at the layers
        ``(L, K, 3)`` (:attr:`times` from now): the search of :meth:`plan` against any
        prediction, or against the true future. The reference x_ref is ``(2,)``, held, as
        on line, or ``(L, 2)``, one per layer (a reference whose future is known)."""
        tau = self.times
        radii = np.asarray(radii, float)
        c = np.asarray(centers, float).reshape(self.L, len(radii), 3)
        x_ref = np.asarray(x_ref, float)
        if x_ref.ndim == 2:
            if x_ref.shape != (self.L, 2):
                raise ParameterError(f"a reference per layer must be ({self.L}, 2), got "
                                     f"{x_ref.shape}", parameter="x_ref")
            Q, reached = self.arm.self_motion(x_ref, self.phi)  # (L, 2, P, 3)
            ok = reached & np.all((Q > self.lower) & (Q < self.upper), axis=-1)
            s = self.scores_along(Q, c, radii)
        else:
            Q1, reached = self.arm.self_motion(x_ref[None, :2], self.phi)
            ok1 = reached[0] & np.all((Q1[0] > self.lower) & (Q1[0] < self.upper), axis=-1)
            s = self.scores(Q1[0], c, radii)  # (L, 2, P)
            Q = np.broadcast_to(Q1, (self.L,) + Q1.shape[1:])
            ok = np.broadcast_to(ok1, s.shape)
        node = np.where(ok, self.node_values(s), -np.inf)
        start, dist = start_values(np.asarray(q, float), Q[0], ok[0], self.step)
        V0 = np.where(start, node[0] - self.per_rad * dist, -np.inf)
        if self.branch_changes:  # where the elbow is within a step of straight
            elbow_ok = np.abs(self.arm.elbow(Q)) <= self.step
        else:
            elbow_ok = np.zeros(s.shape, bool)
        V, back, best = search_layers(Q, node, V0, self.step, self.W, elbow_ok, "sum",
                                      self.per_rad)
        reached_layers = np.nonzero(np.isfinite(best))[0]
        if not len(reached_layers):
            return PlanResult(None, tau, None, None)
        last = int(reached_layers[-1])
        if last != self.L - 1:  # the search stopped early: redo it to that layer
            V, back, _ = search_layers(Q[: last + 1], node[: last + 1], V0, self.step, self.W,
                                       elbow_ok[: last + 1], "sum", self.per_rad)
        flat = int(np.argmax(V))
        path, nodes = backtrack(Q, back, last, flat)
        score = s[np.arange(last + 1), nodes[:, 0], nodes[:, 1]]
        target = path[min(self.lead_layer, last)]
        return PlanResult(path, tau[: last + 1], score, target)
