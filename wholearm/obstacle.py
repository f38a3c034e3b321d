"""Obstacles: a sphere or a capsule of given radius on a motion unknown to the controller."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from .exceptions import ParameterError
from .schema import finite


class Motion(ABC):
    """Position of an obstacle's centre as a function of time."""

    @abstractmethod
    def position(self, t: float) -> np.ndarray:
        """Centre ``(3,)`` [m] at time t [s]."""

    def positions(self, t: np.ndarray) -> np.ndarray:
        """Centres ``(N, 3)`` [m] at times t."""
        return np.array([self.position(float(ti)) for ti in np.asarray(t)])


class WaypointMotion(Motion):
    """Time-stamped waypoints ``[[t, x, y(, z)], ...]``, quintic between them, held after the last.

    The obstacle rests at the first waypoint before its time.
    """

    def __init__(self, waypoints):
        W = np.asarray(waypoints, dtype=float)
        if W.ndim != 2 or W.shape[1] not in (3, 4) or len(W) < 1:
            raise ParameterError("obstacle waypoints must be rows [t, x, y] or [t, x, y, z]")
        if not np.all(np.isfinite(W)):
            raise ParameterError("obstacle waypoints must be finite")
        if np.any(np.diff(W[:, 0]) <= 0):
            raise ParameterError("obstacle waypoint times must increase")
        self.t = W[:, 0].copy()
        self.p = np.zeros((len(W), 3))
        self.p[:, : W.shape[1] - 1] = W[:, 1:]

    def position(self, t: float) -> np.ndarray:
        """Quintic (C2, rest-to-rest) interpolation between waypoints."""
        if t <= self.t[0]:
            return self.p[0].copy()
        if t >= self.t[-1]:
            return self.p[-1].copy()
        k = int(np.searchsorted(self.t, t, side="right")) - 1
        s = (t - self.t[k]) / (self.t[k + 1] - self.t[k])
        s = s**3 * (10 - 15 * s + 6 * s * s)
        return self.p[k] + s * (self.p[k + 1] - self.p[k])


class ConstantVelocity(Motion):
    """Straight-line motion ``p0 + v (t - t0)`` for t >= t0, at rest at p0 before."""

    def __init__(self, start, velocity, t0: float = 0.0, t1: float = math.inf):
        self.p0 = _vec3(start, "obstacle start")
        self.v = _vec3(velocity, "obstacle velocity")
        self.t0, self.t1 = float(t0), float(t1)

    def position(self, t: float) -> np.ndarray:
        """Centre at time t."""
        return self.p0 + self.v * (min(max(t, self.t0), self.t1) - self.t0)


class CircularMotion(Motion):
    """Circle of given radius about a centre in the x-y plane, angular rate omega [rad/s]."""

    def __init__(self, center, radius: float, omega: float, phase: float = 0.0):
        self.c = _vec3(center, "obstacle circle centre")
        if not (radius > 0 and finite(radius) and finite(omega)):
            raise ParameterError("circle radius must be positive and omega finite")
        self.r, self.w, self.phase = float(radius), float(omega), float(phase)

    def position(self, t: float) -> np.ndarray:
        """Centre at time t."""
        a = self.w * t + self.phase
        return self.c + self.r * np.array([math.cos(a), math.sin(a), 0.0])


@dataclass
class Obstacle:
    """An obstacle on a motion: a sphere of ``radius`` [m] (paper note 13: it has a size),
    or, with ``length`` > 0, a capsule: the points within ``radius`` of the segment of that
    ``length`` [m] along the unit ``axis`` (fixed in the world), centred on the motion's
    point. The motion moves its centre; it does not turn.
    """

    radius: float
    motion: Motion
    length: float = 0.0
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if not (finite(self.radius) and self.radius > 0):
            raise ParameterError(f"obstacle radius must be positive, got {self.radius}")
        if not (finite(self.length) and self.length >= 0):
            raise ParameterError(f"obstacle length must be finite and >= 0, got {self.length}",
                                 parameter="length")
        a = np.asarray(self.axis, float)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or not np.linalg.norm(a) > 1e-9:
            raise ParameterError(f"obstacle axis must be a non-zero 3-vector, got {self.axis!r}",
                                 parameter="axis")
        self.axis = tuple(float(x) for x in a / np.linalg.norm(a))  # type: ignore[assignment]

    @property
    def shape(self) -> str:
        """``"sphere"`` or ``"capsule"``."""
        return "capsule" if self.length > 0 else "sphere"

    @property
    def segment(self) -> np.ndarray:
        """The capsule's half-axis ``(3,)`` [m]: its segment runs from centre - segment to
        centre + segment (zero for a sphere)."""
        return 0.5 * self.length * np.asarray(self.axis)

    def position(self, t: float) -> np.ndarray:
        """Centre ``(3,)`` at time t."""
        return self.motion.position(t)


def segments(obstacles) -> np.ndarray | None:
    """The half-axes ``(K, 3)`` of a list of obstacles, or None when all are spheres (the
    form :meth:`wholearm.distance.WholeArmDistance.query` and the cameras take)."""
    if not any(o.length > 0 for o in obstacles):
        return None
    return np.array([o.segment for o in obstacles]).reshape(-1, 3)


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, float)
    if a.shape == (2,):
        a = np.append(a, 0.0)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ParameterError(f"{what} must be 2 or 3 finite values, got {v!r}")
    return a
