"""Numerical guards of the controller: nothing non-finite or absurd reaches the motors.

:class:`Guard` screens what :meth:`wholearm.runtime.Controller.step` is given (the measured
q and v, the reference and its velocity, the obstacle measurements) and what the avoidance
part returns (tau_o, its internal state). A value that is not finite, or whose size is
beyond any that a working arm, camera or flow produces (:class:`GuardLimits`), starts a
*fallback*:

- a bad measurement or reference is not used: the controller keeps the last sane one (q,
  v, x_ref each on its own; the reference's velocity is then zero);
- the torque is the PID part of (5) alone, saturated as always, plus the last sane tau_o
  decaying as ``tau_o(t0) exp(-(t - t0) / decay_s)`` (``fallback_decay_s``, default 50 ms):
  no step in the torque when the avoidance drops out;
- q_I does not integrate an error made from a held sample (q, v or reference held);
- the event is recorded: the time, what was bad and why (:attr:`Guard.events`).

A bad obstacle measurement is the exception, once a sane one has been seen: it carries no
more information than a lost frame, and it is dropped like one (:meth:`Guard.reject`,
``rejected_measurements`` in the metrics), the last sane centres held while the avoidance
goes on, as between two of the camera's frames. A fallback there would leave the arm to
the PID alone while the task carries it toward an obstacle it has just seen: in the fault
table's NaN burst (0.5 s) the task swept link 2 from 220 to 51 mm of the obstacle during
the fallback, and the flow, restarted there, could not turn it (-18.3 mm; dropped as lost
frames, it keeps its clearance). Only a first measurement that is bad, with nothing to
hold, starts a fallback.

When every input is sane again the avoidance method is restarted from its reset state
(its own state was either corrupt or not integrated during the fallback); its tau_o is
faded in as ``(1 - exp(-(t - t1) / decay_s))`` from the recovery at t1 while the residual
goes on decaying, so the recovery is smooth too (the recommended preset's null-space
damping, a function of v, would otherwise come back as a step). Wrong shapes are not a fault of the sensors but of the caller: they still raise
:class:`~wholearm.exceptions.ParameterError`.

Why a module of its own: the checks and the fallback's bookkeeping are one concern, kept
out of the control period's computation (:mod:`wholearm.runtime`), which only asks this
module whether to use the avoidance's tau_o.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .exceptions import ParameterError
from .schema import finite


@dataclass(frozen=True)
class GuardLimits:
    """Sizes beyond which a finite value is taken as absurd (a broken sensor or state).

    They are far beyond anything a run of this package produces (the largest tau_o over
    1890 stored suite runs is 2.9 times the effort limit; a planar arm with no hard stop may
    wind up tens of radians), so that they never act on a working loop and the default
    behaviour stays bit for bit that of an unguarded controller.
    """

    q_rad: float = 1e6  # |q| [rad]
    v_rad_s: float = 1e4  # |v| [rad/s]
    position_m: float = 1e3  # |x_ref|, |obstacle centre| [m]
    velocity_m_s: float = 1e4  # |xd_ref| [m/s]
    tau_o_ratio: float = 100.0  # |tau_o| / effort limit [-]
    stamp_ahead_s: float = 1.0  # a stamp later than the control instant by more [s]


@dataclass(frozen=True)
class GuardEvent:
    """One fallback: when it started, what was bad and why; when it ended (None: not yet)."""

    t: float  # [s]
    what: str  # "q", "v", "x_ref", "xd_ref", "obstacles", "tau_o", "avoidance_state", ...
    why: str
    until: float | None = None  # [s] first step back on the avoidance's tau_o
    steps: int = 0  # control steps in fallback

    def to_dict(self) -> dict[str, Any]:
        """The event as metrics.json holds it."""
        return {"t": self.t, "what": self.what, "why": self.why, "until": self.until,
                "steps": self.steps}


_FLOAT = np.dtype(float)


def as_input(value: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    """``value`` as a float array of ``shape``.

    Raises:
        ParameterError: another shape, or values that are not real numbers (complex,
            booleans, strings, objects that are not numbers).
    """
    if type(value) is np.ndarray and value.dtype is _FLOAT and value.shape == shape:
        return value  # the control loop's case, checked first: no cast, no copy
    try:
        got = np.shape(value)
    except ValueError:  # a ragged list ([[0.0], 0.0, 0.0]) has no shape
        raise ParameterError(f"{name} must have shape {shape}, got a ragged sequence "
                             f"{value!r}", parameter=name) from None
    if got != shape:
        raise ParameterError(f"{name} must have shape {shape}, got {got}", parameter=name)
    a = np.asarray(value)
    if a.dtype is _FLOAT:  # the control loop's case: no cast, no copy
        return a
    try:
        if a.dtype.kind not in "fiuO":  # a cast would drop an imaginary part, or parse text
            raise TypeError
        return np.asarray(a, dtype=float)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an int beyond a float
        raise ParameterError(f"{name} must hold numbers (real ones: not complex, boolean or "
                             f"text) within a float's range, got {value!r}"[:300],
                             parameter=name) from None


def _bad(a: np.ndarray, bound: float, unit: str) -> str | None:
    """Why ``a`` is not sane (non-finite, or some |a_i| > bound), or None.

    The sane case, every control period, is a loop over the few values in Python: a
    third of what numpy's reductions cost on arrays this small (as in the distance
    query); a NaN fails the comparison.
    """
    lo = -bound
    for x in a.ravel().tolist():
        if not lo <= x <= bound:
            break
    else:
        return None
    if not np.isfinite(a).all():
        return "not finite"
    return f"absurd: |value| = {float(np.max(np.abs(a))):.3g} {unit} > {bound:g} {unit}"


class Guard:
    """The checks of one controller and the state of its fallback.

    Args:
        effort_limit: the slave's effort limits ``(n,)`` [N m].
        decay_s: time constant [s] of tau_o's decay in a fallback.
        limits: what counts as absurd.

    Raises:
        ParameterError: a decay time that is not positive and finite.
    """

    def __init__(self, effort_limit: np.ndarray, decay_s: float = 0.05,
                 limits: GuardLimits | None = None):
        if isinstance(decay_s, bool) or not isinstance(decay_s, int | float) \
                or not finite(decay_s) or not decay_s > 0:
            raise ParameterError(f"fallback_decay_s must be a positive, finite time [s], got "
                                 f"{decay_s!r}", parameter="fallback_decay_s")
        self.decay_s = float(decay_s)
        self.limits = limits or GuardLimits()
        self.effort_limit = np.asarray(effort_limit, float)
        self._tau_o_bound = self.limits.tau_o_ratio * self.effort_limit
        self._tau_o_bounds = self._tau_o_bound.tolist()
        n = len(self.effort_limit)
        self._good_tau_o = np.zeros(n)  # the last sane tau_o applied
        self._residual0 = np.zeros(n)  # tau_o at the fault's start, decaying
        self.reset()

    def reset(self) -> None:
        """No fault, no event, nothing held."""
        self.events: list[GuardEvent] = []
        self.active = False  # in a fallback now
        self._t0 = -math.inf  # start of the last fallback [s]
        self._t1 = -math.inf  # end of the last fallback [s]
        self._residual0[:] = 0.0
        self._good_tau_o[:] = 0.0
        self.restart_avoidance = False  # the avoidance must be reset before its next use
        self.have_q = self.have_v = False
        self.rejected = 0  # control steps whose obstacle measurement was dropped
        self.rejections: list[tuple[float, str]] = []  # (t, why) at each burst's start
        self._last_reject = -math.inf

    # -- checks ----------------------------------------------------------------------------
    def joint(self, q: np.ndarray, v: np.ndarray) -> tuple[str | None, str | None]:
        """Why q and why v are not sane (None for a sane one)."""
        lim = self.limits
        return _bad(q, lim.q_rad, "rad"), _bad(v, lim.v_rad_s, "rad/s")

    def reference(self, x_ref: np.ndarray, xd_ref: np.ndarray | None) -> tuple[str | None,
                                                                               str | None]:
        """Why x_ref and why xd_ref (when given) are not sane."""
        lim = self.limits
        return (_bad(x_ref, lim.position_m, "m"),
                None if xd_ref is None else _bad(xd_ref, lim.velocity_m_s, "m/s"))

    def velocity(self, xd: np.ndarray) -> str | None:
        """Why the reference's velocity (given or differenced) is not sane."""
        return _bad(xd, self.limits.velocity_m_s, "m/s")

    def obstacles(self, p: np.ndarray) -> str | None:
        """Why an obstacle measurement ``(K, 3)`` is not sane."""
        return _bad(p, self.limits.position_m, "m")

    def stamps(self, s: np.ndarray, t: float, dt: float) -> str | None:
        """Why the exposure times ``(K,)`` [s] of a measurement at control instant t are
        not sane: NaN or +inf, or later than t by more than ``stamp_ahead_s`` (an
        exposure after the instant it is given at; -inf, no frame yet, is allowed)."""
        if np.isnan(s).any() or (s == np.inf).any():
            return "not finite (NaN or +inf)"
        ahead = float(np.max(s)) - t if len(s) else -math.inf
        if ahead > self.limits.stamp_ahead_s:
            return f"absurd: exposed {ahead:.3g} s after the control instant"
        return None

    def tau_o(self, tau_o: np.ndarray) -> str | None:
        """Why the avoidance's tau_o is not sane (beyond ``tau_o_ratio`` effort limits)."""
        for x, b in zip(tau_o.tolist(), self._tau_o_bounds, strict=True):
            if not -b <= x <= b:
                break
        else:
            return None
        if not np.isfinite(tau_o).all():
            return "not finite"
        over = np.abs(tau_o) > self._tau_o_bound
        if over.any():
            j = int(np.argmax(over))
            return (f"absurd: |tau_o[{j}]| = {abs(float(tau_o[j])):.3g} N m > "
                    f"{self.limits.tau_o_ratio:g} x the effort limit")
        return None

    @staticmethod
    def state(x: np.ndarray) -> str | None:
        """Why the avoidance's internal state (tau_o, sensitivity, ...) is not sane."""
        return None if finite(float(np.sum(x))) or np.isfinite(x).all() \
            else "not finite"

    def reject(self, t: float, why: str, dt: float) -> None:
        """A bad obstacle measurement at time t, dropped like a lost frame: counted, and a
        burst (steps more than 2 dt apart start a new one) recorded once, at its start."""
        self.rejected += 1
        if self.rejected == 1 or self._last_reject < t - 2 * dt:
            self.rejections.append((t, why))
        self._last_reject = t

    # -- the fallback ----------------------------------------------------------------------
    def engage(self, t: float, what: str, why: str) -> None:
        """A fault at time t: start a fallback (or go on with the one under way)."""
        if not self.active and t == self._t1:
            # Released at this very step (the inputs were sane again) but the restarted
            # avoidance failed at once: the same fallback goes on, its residual decaying
            # from where it was, not re-armed from the last sane tau_o every period.
            self.active = True
        elif not self.active:
            self.active = True
            self._residual0[:] = self._good_tau_o  # what was applied last, residual included
            self._t0 = t
            self.events.append(GuardEvent(t, what, why))
        ev = self.events[-1]
        self.events[-1] = GuardEvent(ev.t, ev.what, ev.why, None, ev.steps + 1)
        self.restart_avoidance = True

    def release(self, t: float) -> None:
        """Every input is sane again at time t: the avoidance's tau_o is used again."""
        if self.active:
            self.active = False
            self._t1 = t
            ev = self.events[-1]
            self.events[-1] = GuardEvent(ev.t, ev.what, ev.why, t, ev.steps)

    def residual(self, t: float) -> np.ndarray | None:
        """The decaying tau_o of the last fallback at time t ``(n,)`` [N m].

        None once it is below 4e-18 of its start (40 time constants), and before any
        fallback: then nothing is added to the avoidance's tau_o, which stays bit for bit
        the method's own.
        """
        s = (t - self._t0) / self.decay_s
        if not s < 40.0:
            return None
        return self._residual0 * math.exp(-s)

    def blend(self, t: float, tau_o: np.ndarray) -> np.ndarray:
        """The tau_o to apply at a sane step: the avoidance's own (the same object) unless
        a fallback ended less than 40 time constants ago; then faded in, plus the residual."""
        s = (t - self._t1) / self.decay_s
        if not s < 40.0:
            return tau_o
        res = self.residual(t)
        out = tau_o * (1.0 - math.exp(-s))
        return out if res is None else out + res

    def note(self, tau_o: np.ndarray) -> None:
        """The tau_o applied at a sane step (where a later fallback's decay starts)."""
        self._good_tau_o[:] = tau_o

    def metrics(self) -> dict[str, Any]:
        """``fallbacks`` (how many), ``fallback_steps`` and ``fallback_events`` (when, why)."""
        return {"fallbacks": len(self.events),
                "fallback_steps": int(sum(e.steps for e in self.events)),
                "fallback_events": [e.to_dict() for e in self.events]}
