"""The operator's task: a pen path on the board in the master's workspace.

A :class:`PenPath` is a chain of segments, each a smooth curve traversed with a quintic
time law s(t) (zero velocity and acceleration at both ends), so position, velocity and
acceleration are continuous everywhere. :func:`writing_path` builds one from text in a
single-stroke cursive Hershey font: pen-down strokes are clamped cubic B-splines through the
font's polyline (C2 geometry), pen-up moves lift the pen off the board along master z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .exceptions import ParameterError
from .schema import finite


def _smoothstep(tau: np.ndarray):
    """Quintic time law and its first two derivatives with respect to tau in [0, 1]."""
    t = np.clip(tau, 0.0, 1.0)
    s = t**3 * (10 - 15 * t + 6 * t * t)
    ds = 30 * t**2 * (1 - t) ** 2
    dds = 60 * t * (1 - t) * (1 - 2 * t)
    return s, ds, dds


class _Curve:
    """A curve p(u), u in [0, 1], with analytic first and second derivatives."""

    def eval(self, u: np.ndarray):  # pragma: no cover - interface
        raise NotImplementedError


class _Line(_Curve):
    def __init__(self, a: np.ndarray, b: np.ndarray, lift: float = 0.0):
        self.a, self.b, self.lift = a, b, lift

    def eval(self, u):
        u = u[:, None]
        d = self.b - self.a
        p = self.a + u * d
        dp = np.broadcast_to(d, p.shape).copy()
        ddp = np.zeros_like(p)
        if self.lift:
            # Pen-up: a smooth bump along master z, zero at both ends.
            p[:, 2] += self.lift * np.sin(math.pi * u[:, 0]) ** 2
            dp[:, 2] += self.lift * math.pi * np.sin(2 * math.pi * u[:, 0])
            ddp[:, 2] += self.lift * 2 * math.pi**2 * np.cos(2 * math.pi * u[:, 0])
        return p, dp, ddp


class _BSpline(_Curve):
    """Clamped uniform cubic B-spline with the given control points (C2)."""

    def __init__(self, ctrl: np.ndarray):
        c = np.asarray(ctrl, float)
        # Triple end points: the curve starts and ends on them.
        self.c = np.vstack([c[:1], c[:1], c, c[-1:], c[-1:]])
        self.nseg = len(self.c) - 3

    def eval(self, u):
        x = np.clip(u, 0.0, 1.0) * self.nseg
        i = np.minimum(x.astype(int), self.nseg - 1)
        t = (x - i)[:, None]
        c0, c1, c2, c3 = (self.c[i + k] for k in range(4))
        b0 = (1 - t) ** 3 / 6
        b1 = (3 * t**3 - 6 * t**2 + 4) / 6
        b2 = (-3 * t**3 + 3 * t**2 + 3 * t + 1) / 6
        b3 = t**3 / 6
        d0 = -((1 - t) ** 2) / 2
        d1 = (3 * t**2 - 4 * t) / 2
        d2 = (-3 * t**2 + 2 * t + 1) / 2
        d3 = t**2 / 2
        e0 = 1 - t
        e1 = 3 * t - 2
        e2 = -3 * t + 1
        e3 = t
        p = b0 * c0 + b1 * c1 + b2 * c2 + b3 * c3
        dp = (d0 * c0 + d1 * c1 + d2 * c2 + d3 * c3) * self.nseg
        ddp = (e0 * c0 + e1 * c1 + e2 * c2 + e3 * c3) * self.nseg**2
        return p, dp, ddp


@dataclass
class Segment:
    """One piece of the path, traversed between t0 and t1 [s]."""

    t0: float
    t1: float
    curve: _Curve
    pen_down: bool


class PenPath:
    """A pen path X_m(t) in the master frame [m], C2 in time."""

    def __init__(self, segments: list[Segment], start: np.ndarray, duration: float):
        self.segments = segments
        self.start = np.asarray(start, float)
        self.duration = float(duration)

    def sample(self, t: np.ndarray):
        """Position, velocity, acceleration ``(N, 3)`` and pen-down flags ``(N,)`` at times t."""
        t = np.asarray(t, float)
        X = np.tile(self.start, (len(t), 1))
        V = np.zeros_like(X)
        A = np.zeros_like(X)
        down = np.zeros(len(t), bool)
        for seg in self.segments:
            # Before its start a segment leaves the previous value; after its end it holds.
            sel = t >= seg.t0
            if not np.any(sel):
                continue
            T = seg.t1 - seg.t0
            tau = (t[sel] - seg.t0) / T
            s, ds, dds = _smoothstep(tau)
            p, dp, ddp = seg.curve.eval(s)
            X[sel] = p
            inside = tau < 1.0
            V[sel] = np.where(inside[:, None], dp * (ds / T)[:, None], 0.0)
            A[sel] = np.where(
                inside[:, None], ddp * (ds / T)[:, None] ** 2 + dp * (dds / T**2)[:, None], 0.0
            )
            down[sel] = seg.pen_down & inside
        return X, V, A, down


def waypoint_path(waypoints, start=None) -> PenPath:
    """A path through time-stamped waypoints ``[[t, x, y(, z)], ...]``, held after the last.

    Each leg is a straight line with the quintic time law (the pen stops at each waypoint).
    """
    W = np.asarray(waypoints, float)
    if W.ndim != 2 or W.shape[1] not in (3, 4) or len(W) < 1:
        raise ParameterError("waypoints must be rows [t, x, y] or [t, x, y, z]")
    if not np.all(np.isfinite(W)) or np.any(np.diff(W[:, 0]) <= 0) or W[0, 0] < 0:
        raise ParameterError("waypoint times must be finite, non-negative and increasing")
    P = np.zeros((len(W), 3))
    P[:, : W.shape[1] - 1] = W[:, 1:]
    s = P[0] if start is None else np.asarray(start, float)
    segs = []
    prev_t, prev_p = (W[0, 0], P[0]) if start is None else (0.0, s)
    first = 1 if start is None else 0
    for k in range(first, len(W)):
        if W[k, 0] > prev_t:
            segs.append(Segment(prev_t, W[k, 0], _Line(prev_p, P[k]), True))
        prev_t, prev_p = W[k, 0], P[k]
    return PenPath(segs, s, W[-1, 0])


def text_strokes(text: str, font: str = "scripts") -> list[np.ndarray]:
    """Strokes of ``text`` in a Hershey single-stroke font, in font units, y up."""
    from HersheyFonts import HersheyFonts

    if not isinstance(text, str) or not text.strip():
        raise ParameterError("text must be a non-empty string", parameter="text")
    f = HersheyFonts()
    try:
        f.load_default_font(font)
    except Exception:
        raise ParameterError(
            f"unknown font '{font}'; choices: {', '.join(sorted(f.default_font_names))}",
            parameter="font") from None
    strokes = [np.asarray(s, float) for s in f.strokes_for_text(text) if len(s) >= 2]
    if not strokes:
        raise ParameterError(f"text {text!r} has no drawable character in font '{font}'",
                             parameter="text")
    return strokes


def _resample(poly: np.ndarray, ds: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    poly = poly[keep]
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return poly[:1].repeat(2, axis=0)
    k = max(2, int(math.ceil(s[-1] / ds)) + 1)
    si = np.linspace(0.0, s[-1], k)
    return np.column_stack([np.interp(si, s, poly[:, j]) for j in range(poly.shape[1])])


def writing_path(
    text: str = "meca",
    *,
    duration: float = 60.0,
    start=(0.25, -0.26, 0.0),
    origin=(0.02, -0.33),
    height: float = 0.05,
    width: float | None = None,
    font: str = "scripts",
    hold_start: float = 3.0,
    hold_end: float = 2.0,
    lift: float = 0.01,
    ds: float = 0.002,
) -> PenPath:
    """The writing task: ``text`` written on the board (master plane z = 0).

    Args:
        text: any text; strokes come from a single-stroke Hershey font.
        duration: total time [s]; the pen rests at ``start`` for ``hold_start`` s, moves to
            the first stroke, writes, and rests at the end for ``hold_end`` s (the holds
            shrink to at most 25 % and 15 % of a short duration).
        start: master position at t = 0 [m] (the paper's (0.25, -0.26)).
        origin: board position of the text's lower-left corner [m].
        height: height of the text's bounding box [m]; ``width`` (if given) caps its width.
        lift: pen-up height along master z [m].
        ds: spacing of the B-spline control points along each stroke [m].
    """
    if not (duration > 0 and finite(duration)):
        raise ParameterError(f"duration must be positive, got {duration}")
    # Short runs (previews, tests) keep the same shape: holds shrink with the duration.
    hold_start = min(hold_start, 0.25 * duration)
    hold_end = min(hold_end, 0.15 * duration)
    if not (height > 0 and finite(height)):
        raise ParameterError(f"height must be positive, got {height}", parameter="height")
    strokes = text_strokes(text, font)
    allp = np.vstack(strokes)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    size = np.maximum(hi - lo, 1e-9)
    k = height / size[1] if size[1] > 1e-6 else height / size[0]
    if width is not None:
        k = min(k, width / size[0])
    o = np.asarray(origin, float)
    paths = []
    for s in strokes:
        xy = (s - lo) * k + o
        paths.append(_resample(np.column_stack([xy, np.zeros(len(xy))]), ds))
    start = np.asarray(start, float)
    if start.shape == (2,):
        start = np.append(start, 0.0)
    # Legs: pen-up from start to stroke 1, stroke 1, pen-up to stroke 2, ...
    legs: list[tuple[_Curve, float, bool]] = []
    prev = start
    for p in paths:
        legs.append((_Line(prev, p[0], lift), float(np.linalg.norm(p[0] - prev)), False))
        length = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
        legs.append((_BSpline(p), length, True))
        prev = p[-1]
    # Time in proportion to length (pen-up legs count a little extra for the lift), with a
    # floor per leg so that short legs are not rushed.
    L = np.array([max(length + (0 if down else 2 * lift), 0.005) for _, length, down in legs])
    avail = duration - hold_start - hold_end
    T = L / L.sum() * avail
    segs, t = [], hold_start
    for (curve, _, down), Ti in zip(legs, T, strict=True):
        segs.append(Segment(t, t + Ti, curve, down))
        t += Ti
    return PenPath(segs, start, duration)
