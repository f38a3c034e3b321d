"""Obstacle estimation between camera frames: a constant-velocity Kalman filter.

The camera (paper Sec. V) delivers a centroid per obstacle at 10 Hz, late by its latency,
and sometimes not at all. Between frames the 500 Hz loop needs a position; the raw held
sample is up to one period plus the latency old. :class:`ObstacleEstimator` keeps, per
obstacle, a constant-velocity Kalman filter (white-noise acceleration, each axis alike),
updates it with each frame at the frame's exposure time, and predicts the position at any
later instant: the latency is compensated by prediction, and a ``lookahead`` predicts a
little past the present, so that the avoidance reacts to where a moving obstacle is going.
"""

from __future__ import annotations

import math

import numpy as np

from .exceptions import ParameterError


class ObstacleEstimator:
    """Constant-velocity Kalman filters for K obstacles (state: position, velocity).

    Args:
        initial: initial positions ``(K, 3)`` [m] (velocity starts at zero).
        sigma_m: standard deviation of a centroid measurement [m].
        sigma_a: standard deviation of the obstacle's acceleration (white noise) [m/s^2].
        sigma_v0: initial velocity standard deviation [m/s].
    """

    def __init__(self, initial: np.ndarray, sigma_m: float = 0.003, sigma_a: float = 1.0,
                 sigma_v0: float = 0.3):
        for name, val in (("sigma_m", sigma_m), ("sigma_a", sigma_a), ("sigma_v0", sigma_v0)):
            # the filter works with the variances: a positive sigma whose square underflows
            # to 0 (1e-170) would divide by zero, and NaN the estimate for the whole run
            if not 1e-12 <= val <= 1e150:  # NaN fails too
                raise ParameterError(f"estimator {name} must lie in [1e-12, 1e150], got "
                                     f"{val!r}", parameter=name)
        p0 = np.asarray(initial, float).reshape(-1, 3)
        K = len(p0)
        self.p = p0.copy()  # (K, 3) position at self.t
        self.v = np.zeros((K, 3))  # (K, 3) velocity
        # Covariance per obstacle of (position, velocity), one axis (all axes alike).
        self.P = np.tile(np.array([[sigma_m**2, 0.0], [0.0, sigma_v0**2]]), (K, 1, 1))
        self.t = np.zeros(K)  # time of the estimate [s]
        self.r = sigma_m**2
        self.qa = sigma_a**2
        self.stamp = np.full(K, -math.inf)  # exposure time of the last frame used

    def _predict_cov(self, P: np.ndarray, dt: float) -> np.ndarray:
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = self.qa * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        return F @ P @ F.T + Q

    def update(self, k: int, stamp: float, z: np.ndarray) -> None:
        """Fuse the measurement ``z`` ``(3,)`` of obstacle k exposed at ``stamp`` [s]."""
        if not stamp > self.stamp[k] or not np.all(np.isfinite(z)):
            return
        dt = max(stamp - self.t[k], 0.0)
        P = self._predict_cov(self.P[k], dt)
        p = self.p[k] + dt * self.v[k]
        S = P[0, 0] + self.r
        Kg = P[:, 0] / S  # (2,) gain on (position, velocity)
        innov = z - p
        self.p[k] = p + Kg[0] * innov
        self.v[k] = self.v[k] + Kg[1] * innov
        self.P[k] = P - np.outer(Kg, P[0])
        self.t[k] = stamp
        self.stamp[k] = stamp

    def step(self, stamps: np.ndarray, held: np.ndarray) -> None:
        """Fuse every obstacle whose held measurement carries a newer exposure stamp."""
        for k in range(len(stamps)):
            if stamps[k] > self.stamp[k]:
                self.update(k, float(stamps[k]), held[k])

    def predict(self, t: float) -> np.ndarray:
        """Positions ``(K, 3)`` [m] predicted at time t."""
        return self.p + (t - self.t)[:, None] * self.v

    def position_std(self, t: float) -> np.ndarray:
        """Standard deviation of each predicted position, per axis ``(K,)`` [m]."""
        out = np.empty(len(self.t))
        for k in range(len(self.t)):
            out[k] = math.sqrt(self._predict_cov(self.P[k], max(t - self.t[k], 0.0))[0, 0])
        return out
