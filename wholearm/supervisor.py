"""What the avoidance sees of the obstacles, and what happens when the camera goes stale.

:class:`Supervisor` sits between the measurements and the avoidance part of
:class:`wholearm.runtime.Controller` (every method alike), when ``estimation`` is
``"kalman"`` or a ``staleness_s`` limit is set:

**Estimation** (``estimation = "kalman"``). Each obstacle has a constant-velocity Kalman
filter (:class:`wholearm.estimation.ObstacleEstimator`), fused with every new frame at its
exposure time (its stamp) and predicted to the control instant: the camera's latency is
compensated by prediction, and between 10 Hz frames the position moves on at the estimated
velocity instead of being held. The prediction's position standard deviation sigma grows
while no frame arrives; the avoidance sees it as an inflated radius
``radius + min(k_sigma * sigma, inflation_max_m)`` (the cap keeps a long outage from
swallowing the arm).

**Staleness** (``staleness_s > 0``). When the newest valid frame of some obstacle was
exposed more than ``staleness_s`` ago, ``stale_behaviour`` takes over until a frame
arrives:

- ``hold``: the estimate is held where it was at the limit (no more extrapolation), and
  inflated by its growing sigma (the raw sample is held without estimation);
- ``slow``: as ``hold``, and the reference's progress is scaled by ``stale_slow_factor``
  (the tip moves along the master's motion, slower);
- ``stop``: as ``hold``, and the reference is frozen at the tip's position at the limit,
  with zero velocity, and the whole posture is held: tau_o is blended (time constant
  ``stop_blend_s``) from the avoidance's to a joint-space hold
  ``stop_kq (q_hold - q) - stop_kd v`` at the posture q_hold of the limit, since the
  Cartesian PID alone leaves the redundant arm's self-motion free. The gains are the
  planar arm's (its links' inertia is small: 30 N m/rad with 3 N m s/rad, discretized at
  500 Hz, chatters at the effort limits); a heavier arm needs its own. After a frame, the
  hold is blended out with the same time constant.

After ``slow`` or ``stop`` the reference returns to the master's at most
``stale_catch_up_m_s`` faster than the master moves, so that the end of a stale period is
not a jump of the reference.

Stamps drive both: a frame is new when its stamp is newer than the last one fused. A
caller that gives no stamps gets the control instant as the stamp of each measurement it
passes (so a loop that passes ``None`` between frames is right; one that passes the held
sample every period never goes stale).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .estimation import ObstacleEstimator
from .exceptions import ParameterError
from .schema import finite

BEHAVIOURS = ("hold", "slow", "stop")


@dataclass(frozen=True)
class SupervisorConfig:
    """The controller's estimation and staleness options (README's ``[controller]`` keys).

    Raises:
        ParameterError: an unknown choice or an impossible number; ``parameter`` names it.
    """

    estimation: str = "none"  # "none" | "kalman"
    estimation_k_sigma: float = 2.0  # [-]
    estimation_sigma_m: float = 0.003  # [m] a centroid's standard deviation
    estimation_sigma_a: float = 1.0  # [m/s^2] the obstacle's acceleration (white noise)
    estimation_inflation_max_m: float = 0.05  # [m]
    staleness_s: float = 0.0  # [s] 0: no limit
    stale_behaviour: str = "hold"
    stale_slow_factor: float = 0.25  # [-]
    stale_catch_up_m_s: float = 0.05  # [m/s]
    stop_kq: float = 2.0  # [N m/rad]
    stop_kd: float = 0.2  # [N m s/rad]
    stop_blend_s: float = 0.05  # [s]

    def __post_init__(self) -> None:
        if self.estimation not in ("none", "kalman"):
            raise ParameterError(f"estimation must be 'none' or 'kalman', got "
                                 f"{self.estimation!r}", parameter="estimation")
        if self.stale_behaviour not in BEHAVIOURS:
            raise ParameterError(f"stale_behaviour must be one of {', '.join(BEHAVIOURS)}, "
                                 f"got {self.stale_behaviour!r}", parameter="stale_behaviour")
        for name, lo, strict in (("estimation_k_sigma", 0.0, False),
                                 ("estimation_sigma_m", 0.0, True),
                                 ("estimation_sigma_a", 0.0, True),
                                 ("estimation_inflation_max_m", 0.0, False),
                                 ("staleness_s", 0.0, False),
                                 ("stale_slow_factor", 0.0, False),
                                 ("stale_catch_up_m_s", 0.0, True),
                                 ("stop_kq", 0.0, False), ("stop_kd", 0.0, False),
                                 ("stop_blend_s", 0.0, True)):
            v = getattr(self, name)
            ok = isinstance(v, int | float) and not isinstance(v, bool) and finite(v) \
                and (v > lo if strict else v >= lo)
            if not ok:
                raise ParameterError(f"{name} must be a {'positive' if strict else 'non-negative'}"
                                     f" finite number, got {v!r}", parameter=name)
        if self.stale_slow_factor > 1.0:
            raise ParameterError(f"stale_slow_factor must lie in [0, 1], got "
                                 f"{self.stale_slow_factor!r}", parameter="stale_slow_factor")

    @property
    def active(self) -> bool:
        """Whether the controller needs a supervisor (else: the raw held sample, as ever)."""
        return self.estimation != "none" or self.staleness_s > 0


#: The ``[controller]`` keys of :class:`SupervisorConfig`.
SUPERVISOR_KEYS = tuple(SupervisorConfig.__dataclass_fields__)


@dataclass(frozen=True)
class StaleEvent:
    """One stale period: when the limit was passed, when a frame came back, what acted."""

    t: float  # [s]
    behaviour: str
    until: float | None = None  # [s]

    def to_dict(self) -> dict[str, Any]:
        """The event as metrics.json holds it."""
        return {"t": self.t, "behaviour": self.behaviour, "until": self.until}


class Supervisor:
    """Estimation and the stale behaviour of one controller (see the module's text).

    Args:
        config: the options.
        radii: the obstacles' radii ``(K,)`` [m].
        m: the task's dimension.
        dt: the control period [s].
    """

    def __init__(self, config: SupervisorConfig, radii: np.ndarray, m: int, dt: float):
        self.config = config
        self.radii = np.asarray(radii, float)
        self.K, self.m, self.dt = len(self.radii), m, dt
        self.kalman = config.estimation == "kalman"
        self._obstacles = np.zeros((self.K, 3))
        self._radii = self.radii.copy()
        self._x = np.zeros(m)  # the reference given to the PID
        self._xd = np.zeros(m)
        self._x_prev = np.zeros(m)  # the master's reference at the last step
        self.reset()

    def reset(self) -> None:
        """No estimate, no frame, not stale."""
        self.estimator: ObstacleEstimator | None = None
        self.last_stamp = np.full(self.K, -math.inf)  # newest fused exposure per obstacle
        self.stale = False
        self.events: list[StaleEvent] = []
        self._held = np.zeros((self.K, 3))
        self._shaped = False  # the reference differs from the master's
        self._have_prev = False
        self.sigma = np.zeros(self.K)
        self.t_start = 0.0
        self._stop_on = -math.inf  # onset of the last stop [s]
        self._stop_off = -math.inf  # its release [s]
        self._h_off = 0.0  # the hold's weight at the release

    # -- obstacles ---------------------------------------------------------------------------
    def obstacles(self, t: float, raw: np.ndarray, stamps: np.ndarray | None,
                  fresh: bool) -> tuple[np.ndarray, np.ndarray]:
        """The positions ``(K, 3)`` and radii ``(K,)`` the avoidance sees at time t.

        ``raw`` is the last sane measurement, ``stamps`` its exposure times (None: the
        caller gives none), ``fresh`` whether a sane measurement was passed this step.
        """
        c = self.config
        if stamps is None:
            st = np.full(self.K, t if fresh else -math.inf)
            st = np.maximum(st, self.last_stamp)
        else:
            st = stamps
        if self.estimator is None:  # the first step: the first sample, at rest
            self.estimator = ObstacleEstimator(raw, c.estimation_sigma_m, c.estimation_sigma_a)
            self.estimator.t[:] = t
            self.t_start = t
        est = self.estimator
        new = st > self.last_stamp
        for k in np.flatnonzero(new):
            est.update(int(k), float(st[k]), raw[k])
        self.last_stamp = np.maximum(self.last_stamp, st)
        # no frame yet: the age counts from the controller's start
        age = t - max(float(np.min(self.last_stamp)), self.t_start) if self.K else 0.0
        was = self.stale
        self.stale = c.staleness_s > 0 and age > c.staleness_s
        if self.stale and not was:
            self._held[:] = est.predict(t) if self.kalman else raw
            self.events.append(StaleEvent(t, c.stale_behaviour))
        elif was and not self.stale:
            ev = self.events[-1]
            self.events[-1] = StaleEvent(ev.t, ev.behaviour, t)
        self.sigma = est.position_std(t)
        if self.stale:
            self._obstacles[:] = self._held
        elif self.kalman:
            self._obstacles[:] = est.predict(t)
        else:
            self._obstacles[:] = raw
        if self.kalman or self.stale:
            np.minimum(c.estimation_k_sigma * self.sigma, c.estimation_inflation_max_m,
                       out=self._radii)
            self._radii += self.radii
            return self._obstacles, self._radii
        return self._obstacles, self.radii

    # -- the reference -----------------------------------------------------------------------
    def reference(self, x_ref: np.ndarray, xd_ref: np.ndarray,
                  x_tip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The reference ``(m,)`` and its velocity the PID is given (the master's unless
        stale with ``slow`` or ``stop``, or catching up after one)."""
        c, dt = self.config, self.dt
        dx = x_ref - self._x_prev if self._have_prev else np.zeros(self.m)
        self._x_prev[:] = x_ref
        self._have_prev = True
        acting = self.stale and c.stale_behaviour in ("slow", "stop")
        if not acting and not self._shaped:
            return x_ref, xd_ref
        if not self._shaped:  # the first stale step: start from the master's reference
            self._x[:] = x_ref - dx
            self._shaped = True
            if c.stale_behaviour == "stop":
                self._x[:] = x_tip
        x_old = self._x.copy()
        if acting and c.stale_behaviour == "stop":
            pass  # frozen where the tip was
        elif acting:
            self._x += c.stale_slow_factor * dx
        else:  # catch up with the master's reference, at most stale_catch_up_m_s faster
            self._x += dx
            gap = x_ref - self._x
            d = float(np.linalg.norm(gap))
            step = c.stale_catch_up_m_s * dt
            if d <= step:
                self._x[:] = x_ref
                self._shaped = False
            else:
                self._x += gap * (step / d)
        np.subtract(self._x, x_old, out=self._xd)
        self._xd /= dt
        if not self._shaped:
            return x_ref, xd_ref
        return self._x, self._xd

    def _hold_weight(self, t: float) -> float:
        T = self.config.stop_blend_s
        if self._stop_off < self._stop_on:  # stopping now
            return 1.0 - math.exp(-(t - self._stop_on) / T)
        s = (t - self._stop_off) / T
        return self._h_off * math.exp(-s) if s < 40.0 else 0.0

    def posture(self, t: float, tau_o: np.ndarray, q: np.ndarray,
                v: np.ndarray) -> np.ndarray:
        """tau_o blended with the posture hold of ``stop`` (the same object when neither
        stopping nor blending out)."""
        c = self.config
        stopping = self.stale and c.stale_behaviour == "stop"
        if stopping and self._stop_off >= self._stop_on:  # the onset
            self._stop_on = t
            self._q_hold = q.copy()
        elif not stopping and self._stop_off < self._stop_on:  # the release
            self._h_off = self._hold_weight(t)
            self._stop_off = t
        h = self._hold_weight(t)
        if h == 0.0:
            return tau_o
        hold = c.stop_kq * (self._q_hold - q) - c.stop_kd * v
        return (1.0 - h) * tau_o + h * hold

