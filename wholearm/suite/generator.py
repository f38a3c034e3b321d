"""Generated scenario suites for the planar arm: the draws, the labels, the files.

Scenario ``i`` of seed ``S`` depends only on (S, i): its random numbers come from
``numpy.random.SeedSequence(S, spawn_key=(i, ...))`` streams, so a suite is the same
whatever the count (a smaller suite is a prefix of a larger one) and whatever ``--jobs``.

One scenario is drawn in these steps:

1. **The task** (stream ``(i, 0)``): a word of :data:`WORDS` written in the Hershey
   ``scripts`` font (``[master] text``, 2.5-5 cm high, at most 22 cm wide), a rectangle
   (sides 4-16 cm, any orientation) traced one or more times, or a smooth random closed
   curve (a loop plus 1-3 Fourier harmonics, 3-8 cm) traced through waypoints about 2.5 cm
   apart (``[master] waypoints``; the pen stops at each waypoint: the schema's time law).
   The mean pen speed is one of :data:`PEN_SPEEDS`, the path lasts 15-35 s
   (``path_time_s``), after a 3 s rest at its first point and before a 1.5 s rest at its
   end. The path's centre is 17-34 cm from the base, within 65 degrees of the downward
   vertical, and every reference point stays between :data:`R_MIN` and :data:`R_MAX` from
   the base and below ``y =`` :data:`Y_MAX` (the writing task's own check only refuses
   points beyond the reach less 1 cm). The arm starts at rest on the path's first point
   (``[robot] q0``), in a posture drawn uniformly over the self-motion set there (both
   elbows), every joint at least :data:`START_MARGIN_RAD` inside +-q*.
2. **The PID-only run** of that task (avoidance "none", no obstacle): the nominal motion.
3. **The obstacles** (set ``k``: stream ``(i, 1, k)`` draws how many, one to three, and
   each one's behaviour; stream ``(i, 1, k, j, attempt)`` the rest of obstacle j): radius
   10-35 mm, peak speed 0.01-0.4 m/s (log-uniform), aimed at a point of one link (link
   drawn, 25-95 % along links 1 and 2, 20-75 % along link 3, away from the tip) of the
   nominal motion at a time drawn over 10-80 % of the path, arriving there from a
   direction drawn uniformly over the circle. The behaviours:

   * ``stop``: comes and stays there (waypoints);
   * ``pass``: constant velocity through the point, on and on;
   * ``circle``: a circle through the point (radius 4-12 cm, at most 1.5 rad/s), from t = 0;
   * ``return``: comes (at 10-40 % of the path), stays 0.5-3 s, retreats 6-18 cm, waits
     1-4 s and comes back to where that link point is then, and stays.

   An approach starts where its line leaves the camera's view or a 0.5 m disc about the
   base, or closer when its speed leaves too little time. An attempt is redrawn (up to
   :data:`ATTEMPTS`; the last is kept) unless it comes at the link from a side and not
   through the rest of the nominal arm (its approach keeps 10 mm from the nominal posture
   until 3 cm plus its radius from the point), a ``pass`` leaves base and tip on one side
   of its line and a ``circle`` both outside its circle (else no posture path exists at
   all: the arm would have to cut the obstacle's path), the point is in the camera's view,
   and the obstacle keeps :data:`START_CLEARANCE_M` from the nominal arm until
   ``settle_s + 1`` s. An obstacle set that the oracle finds infeasible is replaced by the
   next set (up to :data:`OBSTACLE_SETS`; the last is kept): infeasible scenarios remain
   in the suite, fewer than one draw would leave. So is a set with an obstacle that the
   camera never sees whole (:func:`label`: such a scenario cannot be built).
4. **The camera** (stream ``(i, 2)``): 60 % perfect; else one fault: latency 0.03-0.2 s,
   dropout 5-30 %, centroid noise 0.5-3 px, or all three.

``speed`` plays the master's path ``speed`` times faster: the same draws (the obstacle set
and attempts that speed 1 keeps), the path's timing divided by ``speed``, the obstacles
aimed at the same fractions of the new path (so at the new nominal motion), and the labels
recomputed.

Labels (:func:`label`): ``trivial`` when the nominal arm never touches an obstacle (its
smallest clearance over the whole run is > 0, as ``metrics.json``'s ``collided``),
``feasible`` from the oracle (:mod:`wholearm.suite.oracle`), ``counted`` = feasible and not
trivial. Every value is rounded for the file before the nominal run and the labels, so the
labels are those of the file as written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..exceptions import ParameterError
from ..planar import PlanarArm
from ..schema import finite
from .oracle import Q_STAR, Nominal, OracleOptions, check, nominal_run

#: Words of the writing task (Hershey "scripts", lowercase).
WORDS = (
    "arm", "robot", "meca", "whole", "line", "avoid", "slave", "master", "gain", "flow",
    "path", "link", "joint", "torque", "hand", "write", "pen", "ink", "word", "safe",
    "move", "near", "loop", "plan", "reach", "track", "sense", "image", "frame", "guide",
    "steer", "hold", "null", "space", "local", "limit", "model", "pose", "elbow", "wrist",
    "shape", "curve", "dance", "touch",
)
PATH_KINDS = ("word", "rectangle", "curve")
PEN_SPEEDS = (0.015, 0.03, 0.06)  # [m/s] mean pen speed along the path
PATH_TIME_S = (15.0, 35.0)  # [s] the path's duration at speed 1
HOLD_START_S = 3.0  # [s] rest at the path's first point (the PID settles meanwhile)
HOLD_END_S = 1.5  # [s]
R_MIN, R_MAX = 0.12, 0.39  # [m] reference distance from the base
Y_MAX = -0.06  # [m] the reference stays below this height (the master's lower half)
BEHAVIOURS = ("stop", "pass", "circle", "return")
BEHAVIOUR_P = (0.35, 0.25, 0.15, 0.25)
RADIUS_M = (0.010, 0.035)
SPEED_MPS = (0.01, 0.4)  # peak speed, log-uniform
N_OBSTACLES_P = (0.5, 0.3, 0.2)  # one, two, three
CIRCLE_RADIUS_M = (0.04, 0.12)
CIRCLE_MAX_OMEGA = 1.5  # [rad/s]
START_CLEARANCE_M = 0.05  # candidates closer to the nominal arm before settling are redrawn
ATTEMPTS = 40
OBSTACLE_SETS = 3  # obstacle sets drawn until the oracle finds one feasible (the last kept)
START_DISC_M = 0.50  # [m] approaches start at most this far from the base
EARLIEST_S = 0.5  # [s] no obstacle moves before this
MIN_APPROACH_M = 0.02  # [m] shorter approaches are redrawn
APPROACH_CLEARANCE_M = 0.01  # [m] an approach keeps this from the rest of the nominal arm
APPROACH_SKIP_M = 0.03  # [m] ... until this far (plus its radius) from its target
SIDE_MARGIN_M = 0.04  # [m] base and tip this far (plus the radius) from a pass or circle
CAMERA_FAULT_P = 0.4
CAMERA_FAULTS = ("latency", "dropout", "noise", "combined")
QUINTIC_PEAK = 1.875  # peak over mean speed of the rest-to-rest quintic of waypoints
SETTLE_S = 2.0
START_MARGIN_RAD = 0.5  # the drawn start posture keeps this far inside +-q*

#: index.csv columns, in order.
INDEX_COLUMNS = (
    "scenario", "number", "seed", "speed_factor", "feasible", "trivial", "counted",
    "path_kind", "path_detail", "path_speed", "duration_s", "n_obstacles",
    "max_obstacle_speed_mps", "motion_kinds", "target_links", "radii_m", "camera_fault",
    "latency_s", "dropout", "noise_px", "nominal_min_clearance_m", "oracle_min_clearance_m",
    "oracle_blocked_at_s", "nominal_tracking_rms_m", "nominal_tracking_max_m",
    "obstacle_set", "obstacle_attempts",
)


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(key)))


def _r(x, nd: int = 4):
    """Round for the file (the labels are computed on the rounded scenario)."""
    if isinstance(x, list | tuple | np.ndarray):
        return [_r(v, nd) for v in x]
    return round(float(x), nd)


# -- 1. the task --------------------------------------------------------------------------
@dataclass(frozen=True)
class TaskDraw:
    """The drawn task, before its timing is fixed by the speed factor.

    A waypoint task has ``points`` and ``leg_times`` (at speed 1); a word has ``text`` (the
    ``[master]`` keys text, origin, height, width). ``path_time`` is the path's duration at
    speed 1 and ``start`` its first point, where the arm starts in posture ``q0``.
    """

    kind: str
    speed: float  # [m/s] mean pen speed at speed 1
    path_time: float  # [s] at speed 1
    detail: str
    start: tuple[float, float]
    points: np.ndarray | None = None  # (M, 2) waypoints after the start
    leg_times: np.ndarray | None = None  # (M,) [s] at speed 1
    text: dict = field(default_factory=dict)
    q0: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [rad] the arm's start posture


def _inside(p: np.ndarray) -> bool:
    r = np.hypot(p[:, 0], p[:, 1])
    return bool(np.all((r >= R_MIN) & (r <= R_MAX) & (p[:, 1] <= Y_MAX)))


def _centre(rng: np.random.Generator) -> np.ndarray:
    r = rng.uniform(0.17, 0.34)
    a = rng.uniform(-math.radians(65), math.radians(65))  # from the -y axis
    return np.array([r * math.sin(a), -r * math.cos(a)])


def _polyline_task(kind, rng, speed, target_time, make, span) -> TaskDraw | None:
    for _ in range(60):
        pts, detail = make(rng)
        closed = np.vstack([pts, pts[:1]])
        seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
        per = float(seg.sum())
        if per / speed > span[1]:  # one lap must fit: shrink about the centre
            c = pts.mean(axis=0)
            pts = c + (pts - c) * (span[1] * speed / per)
            closed = np.vstack([pts, pts[:1]])
            seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
            per = float(seg.sum())
        laps = max(1, int(round(target_time * speed / per)))
        while laps > 1 and laps * per / speed > span[1]:
            laps -= 1
        route = np.vstack([np.tile(pts, (laps, 1)), pts[:1]])
        # Dense samples of the legs, to check the region (straight legs).
        u = np.linspace(0, 1, 12)[:, None]
        dense = np.vstack([a + u * (b - a) for a, b in zip(route[:-1], route[1:], strict=True)])
        if not _inside(dense):
            continue
        times = np.tile(seg, laps) / speed
        return TaskDraw(kind, speed, float(times.sum()), f"{detail} x{laps}",
                        (float(route[0, 0]), float(route[0, 1])), route[1:], times)
    return None


def _rectangle(rng):
    c = _centre(rng)
    w, h = rng.uniform(0.04, 0.16, 2)
    a = rng.uniform(0, math.pi / 2)
    corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
    if rng.random() < 0.5:
        corners = corners[::-1]
    corners = np.roll(corners, int(rng.integers(4)), axis=0)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return c + corners @ R.T, f"{w * 100:.0f}x{h * 100:.0f} cm"


def _curve(rng):
    c = _centre(rng)
    size = rng.uniform(0.03, 0.08)
    n_h = int(rng.integers(1, 4))
    s = np.linspace(0, 2 * math.pi, 400, endpoint=False)
    xy = np.zeros((len(s), 2))
    for k in range(1, n_h + 1):
        a = rng.normal(0, size / k**1.5, (2, 2))
        xy[:, 0] += a[0, 0] * np.cos(k * s) + a[0, 1] * np.sin(k * s)
        xy[:, 1] += a[1, 0] * np.cos(k * s) + a[1, 1] * np.sin(k * s)
    xy[:, 0] += size * np.cos(s)  # a base loop so that the curve does not collapse
    xy[:, 1] += size * np.sin(s) * rng.uniform(0.5, 1.0)
    # Waypoints about 2.5 cm apart along the arc.
    seg = np.linalg.norm(np.diff(np.vstack([xy, xy[:1]]), axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(8, int(round(arc[-1] / 0.025)))
    si = np.linspace(0, arc[-1], n, endpoint=False)
    ext = np.vstack([xy, xy[:1]])
    pts = np.column_stack([np.interp(si, arc, ext[:, 0]), np.interp(si, arc, ext[:, 1])])
    return c + pts, f"{n_h} harmonics, {size * 100:.0f} cm"


def _word(rng, speed, span) -> TaskDraw | None:
    from ..task import writing_path

    word = WORDS[int(rng.integers(len(WORDS)))]
    for _ in range(60):
        height = float(rng.uniform(0.025, 0.05))
        width = 0.22
        c = _centre(rng)
        origin = c - np.array([width / 2, height / 2])
        path = writing_path(word, duration=100.0, start=(0.0, 0.0, 0.0), origin=origin,
                            height=height, width=width, hold_start=0.0, hold_end=0.0)
        X, _, _, _ = path.sample(np.linspace(0.0, 100.0, 20001))
        first = path.segments[1].curve.eval(np.zeros(1))[0][0]  # the first stroke's start
        ink = X[np.searchsorted(np.linspace(0.0, 100.0, 20001), path.segments[1].t0):]
        if not _inside(ink[:, :2]):
            continue
        length = float(np.sum(np.linalg.norm(np.diff(ink, axis=0), axis=1)))
        T = float(np.clip(length / speed, *span))
        return TaskDraw("word", length / T, T, word, (float(first[0]), float(first[1])),
                        text={"text": word, "origin": [float(origin[0]), float(origin[1])],
                              "height": height, "width": width})
    return None


def draw_task(seed: int, number: int, arm: PlanarArm,
              path_time_s: tuple[float, float] = PATH_TIME_S) -> TaskDraw:
    """The task of scenario ``number`` (stream ``(number, 0)``); see the module docstring.

    ``path_time_s`` is the range of the path's duration at speed 1 [s].
    """
    rng = _rng(seed, number, 0)
    phi = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    for _ in range(20):
        kind = PATH_KINDS[int(rng.integers(len(PATH_KINDS)))]
        speed = float(PEN_SPEEDS[int(rng.integers(len(PEN_SPEEDS)))])
        target = float(rng.uniform(*path_time_s))
        if kind == "word":
            task = _word(rng, speed, path_time_s)
        else:
            task = _polyline_task(kind, rng, speed, target,
                                  _rectangle if kind == "rectangle" else _curve, path_time_s)
        if task is None:
            continue
        # The start posture: uniform over the self-motion set at the path's first point,
        # both elbows, every joint at least START_MARGIN_RAD inside +-q*.
        q, ok = arm.self_motion(np.array([task.start]), phi)
        good = ok[0] & np.all(np.abs(q[0]) <= Q_STAR - START_MARGIN_RAD, axis=-1)
        if not good.any():
            continue
        b, j = np.nonzero(good)
        k = int(rng.integers(len(b)))
        return replace(task, q0=tuple(_r(q[0, b[k], j[k]])))
    raise ParameterError(f"no task placement found for scenario {number} of seed {seed}")


def _holds(duration: float) -> tuple[float, float]:
    """The rests that ``writing_path`` keeps in a run of ``duration`` (it caps them)."""
    return min(HOLD_START_S, 0.25 * duration), min(HOLD_END_S, 0.15 * duration)


def _text_duration(writing: float) -> float:
    """The duration whose writing time (the duration less the capped rests) is ``writing``."""
    lo, hi = writing, writing / 0.6  # the writing time is increasing in the duration
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if mid - sum(_holds(mid)) < writing:
            lo = mid
        else:
            hi = mid
    return hi


def master_section(task: TaskDraw, speed: float) -> tuple[dict, float, tuple[float, float]]:
    """The master's path played ``speed`` times faster.

    Returns:
        the ``[master]`` table, the run's duration [s] and the path's time span [s].
    """
    if task.kind == "word":
        d = math.ceil(_text_duration(task.path_time / speed) * 100) / 100
        hs, he = _holds(d)
        return ({**{k: _r(v) for k, v in task.text.items() if k != "text"},
                 "text": task.text["text"], "start": _r(task.start),
                 "hold_start": HOLD_START_S, "hold_end": HOLD_END_S}, d, (hs, d - he))
    t = HOLD_START_S + np.cumsum(task.leg_times / speed)
    rows = [[HOLD_START_S, *_r(task.start)]]
    for ti, p in zip(t, task.points, strict=True):
        ti = max(round(float(ti), 3), rows[-1][0] + 0.001)
        rows.append([ti, *_r(p)])
    d = math.ceil((rows[-1][0] + HOLD_END_S) * 100) / 100
    return {"waypoints": rows, "start": _r(task.start)}, d, (HOLD_START_S, rows[-1][0])


# -- 3. obstacles -------------------------------------------------------------------------
@dataclass(frozen=True)
class ObstacleDraw:
    """One obstacle as drawn: its schema table and what it means."""

    table: dict
    behaviour: str
    link: int  # 1-3
    speed: float  # [m/s] peak
    attempt: int  # the attempt of its stream kept (0: the first)


def _view_box(camera: dict) -> tuple[float, float, float, float]:
    mpp = camera["distance"] / camera["focal_px"]
    cx, cy = camera["center"][:2]
    hw, hh = camera["width_px"] * mpp / 2, camera["height_px"] * mpp / 2
    return cx - hw, cx + hw, cy - hh, cy + hh


def _exit_distance(p: np.ndarray, d: np.ndarray, box, margin: float) -> float:
    """Distance from p along direction d to the boundary of disc and box (p inside)."""
    x0, x1, y0, y1 = box[0] + margin, box[1] - margin, box[2] + margin, box[3] - margin
    s = math.inf
    for k, (lo, hi) in enumerate(((x0, x1), (y0, y1))):
        if d[k] > 1e-12:
            s = min(s, (hi - p[k]) / d[k])
        elif d[k] < -1e-12:
            s = min(s, (lo - p[k]) / d[k])
    # Disc |p + s d| = R: s = -p.d + sqrt((p.d)^2 - |p|^2 + R^2).
    R = START_DISC_M
    pd = float(p @ d)
    disc = pd * pd - float(p @ p) + R * R
    if disc > 0:
        s = min(s, -pd + math.sqrt(disc))
    return max(s, 0.0)


def _clear_approach(arm: PlanarArm, q: np.ndarray, a: np.ndarray, b: np.ndarray,
                    radius: float, skip: float) -> bool:
    """Whether a sphere moving from a to b keeps clear of the posture q until near b.

    Clear means APPROACH_CLEARANCE_M, until ``skip`` from b: the obstacle comes at the link
    from a side, not through the rest of the arm.
    """
    d = float(np.linalg.norm(b - a))
    if d <= skip:
        return True
    s = np.linspace(0.0, (d - skip) / d, max(2, int(d / 0.005)))
    pts = np.column_stack([a + s[:, None] * (b - a), np.zeros(len(s))])
    c = arm.clearance(np.broadcast_to(q, (len(s), 3)), pts[:, None, :], np.array([radius]))
    return bool(c.min() >= APPROACH_CLEARANCE_M)


def _obstacle_candidate(rng, behaviour: str, arm, nominal: Nominal,
                        t_path: tuple[float, float], box, t_end: float):
    """One candidate obstacle.

    Every value is drawn whatever the behaviour, so that attempts use their streams alike.

    Returns:
        its table, link (0-2), peak speed, and whether it meets the aim's conditions (module
        docstring).
    """
    radius = float(rng.uniform(*RADIUS_M))
    v = float(math.exp(rng.uniform(math.log(SPEED_MPS[0]), math.log(SPEED_MPS[1]))))
    link = int(rng.integers(3))
    frac = float(rng.uniform(0.25, 0.95) if link < 2 else rng.uniform(0.2, 0.75))
    u_arrive = float(rng.uniform(0.1, 0.4) if behaviour == "return" else rng.uniform(0.1, 0.8))
    ang = float(rng.uniform(0, 2 * math.pi))
    dwell, wait = float(rng.uniform(0.5, 3.0)), float(rng.uniform(1.0, 4.0))
    back = float(rng.uniform(0.06, 0.18))
    rc = float(rng.uniform(*CIRCLE_RADIUS_M))
    spin = 1.0 if rng.random() < 0.5 else -1.0
    psi = float(rng.uniform(0, 2 * math.pi))

    t0p, t1p = t_path
    ta = round(t0p + u_arrive * (t1p - t0p), 3)
    qa = nominal.q_at(ta)
    target = arm.link_point(qa, link, frac)
    tip = arm.joint_origins(qa)[3]
    base = arm.base
    u = np.array([math.cos(ang), math.sin(ang)])  # direction of motion at arrival
    margin = radius + SIDE_MARGIN_M
    ok = (box[0] + radius <= target[0] <= box[1] - radius
          and box[2] + radius <= target[1] <= box[3] - radius)
    if behaviour == "circle":
        omega = spin * min(v / rc, CIRCLE_MAX_OMEGA)
        v = abs(omega) * rc
        centre = target - rc * np.array([math.cos(psi), math.sin(psi)])
        phase = (psi - omega * ta) % (2 * math.pi)
        # Base and tip outside the circle: it does not wind about one end of the arm.
        ok = ok and min(np.linalg.norm(base - centre), np.linalg.norm(tip - centre)) >= rc + margin
        table = {"radius": _r(radius, 3), "center": _r(centre), "circle_radius": _r(rc),
                 "omega": _r(omega), "phase": _r(phase)}
        return table, link, v, ok
    vmean = v / QUINTIC_PEAK if behaviour != "pass" else v
    D = min(_exit_distance(target, -u, box, radius + 0.01), vmean * (ta - EARLIEST_S))
    start = target - D * u
    ok = ok and D >= MIN_APPROACH_M and _clear_approach(arm, qa, start, target, radius,
                                                          radius + APPROACH_SKIP_M)
    if behaviour == "pass":
        # Base and tip on one side of the line: the arm can get out of its way.
        side_b = u[0] * (base[1] - target[1]) - u[1] * (base[0] - target[0])
        side_t = u[0] * (tip[1] - target[1]) - u[1] * (tip[0] - target[0])
        ok = ok and side_b * side_t > 0 and min(abs(side_b), abs(side_t)) >= margin
        t0 = round(ta - D / v, 3)
        table = {"radius": _r(radius, 3), "start": _r(start), "velocity": _r(v * u, 5),
                 "t0": t0}
        return table, link, v, ok
    ts = round(ta - QUINTIC_PEAK * D / v, 3)
    wps = [[ts, *_r(start)], [ta, *_r(target)]]
    if behaviour == "return":
        t2 = ta + dwell
        pr = target - back * u
        t3 = t2 + QUINTIC_PEAK * back / v
        t4 = t3 + wait
        pb, tb = target, t4
        for _ in range(3):  # arrive where that link point is at the arrival time
            tb = t4 + QUINTIC_PEAK * float(np.linalg.norm(pb - pr)) / v
            pb = arm.link_point(nominal.q_at(min(tb, t_end)), link, frac)
        ok = ok and _clear_approach(arm, nominal.q_at(min(tb, t_end)), pr, pb, radius,
                                    radius + APPROACH_SKIP_M)
        wps += [[t2, *_r(target)], [t3, *_r(pr)], [t4, *_r(pr)], [tb, *_r(pb)]]
    for k in range(1, len(wps)):  # strictly increasing after rounding
        wps[k][0] = max(round(float(wps[k][0]), 3), wps[k - 1][0] + 0.001)
    return {"radius": _r(radius, 3), "waypoints": wps}, link, v, ok


def draw_obstacles(seed: int, number: int, arm: PlanarArm, nominal: Nominal,
                   t_path: tuple[float, float], camera: dict, t_end: float,
                   obstacle_set: int = 0, attempts: list[int] | None = None
                   ) -> list[ObstacleDraw]:
    """Obstacle set ``obstacle_set`` of scenario ``number``, aimed at its nominal motion.

    Stream ``(number, 1, obstacle_set)`` draws how many and each one's behaviour; stream
    ``(number, 1, obstacle_set, j, a)`` draws attempt ``a`` of obstacle j. The first attempt
    that meets the aim's conditions and keeps START_CLEARANCE_M from the nominal arm until
    ``settle_s + 1`` s is kept (the last one if none does). ``attempts`` re-aims given
    attempts instead, with no test (the same draws at another speed).
    """
    from ..scenario import build_obstacles, resolve

    rng = _rng(seed, number, 1, obstacle_set)
    k = int(rng.choice(3, p=N_OBSTACLES_P)) + 1
    behaviours = [BEHAVIOURS[int(rng.choice(len(BEHAVIOURS), p=BEHAVIOUR_P))]
                  for _ in range(k)]
    box = _view_box(camera)
    early = nominal.t <= nominal.settle_s + 1.0
    q_early = nominal.q[early][::10]
    t_early = nominal.t[early][::10]
    out = []
    for j, behaviour in enumerate(behaviours):
        tries = range(ATTEMPTS) if attempts is None else (attempts[j],)
        for a in tries:
            table, link, v, ok = _obstacle_candidate(
                _rng(seed, number, 1, obstacle_set, j, a), behaviour, arm, nominal, t_path,
                box, t_end)
            if attempts is not None:
                break
            if not ok:
                continue
            ob = build_obstacles(resolve({"obstacle": [table]}))[0]
            centres = ob.motion.positions(t_early)
            c = arm.clearance(q_early, centres[:, None, :], np.array([ob.radius]))
            if float(c.min()) >= START_CLEARANCE_M:
                break
        out.append(ObstacleDraw(table, behaviour, link + 1, v, a))
    return out


def draw_camera(seed: int, number: int) -> tuple[str, dict]:
    """Camera fault kind and the ``[camera]`` keys of scenario ``number``."""
    rng = _rng(seed, number, 2)
    fault = "none"
    if rng.random() < CAMERA_FAULT_P:
        fault = CAMERA_FAULTS[int(rng.integers(len(CAMERA_FAULTS)))]
    lat, drop, noise = (round(float(rng.uniform(0.03, 0.2)), 3),
                        round(float(rng.uniform(0.05, 0.3)), 2),
                        round(float(rng.uniform(0.5, 3.0)), 1))
    cam: dict = {}
    if fault in ("latency", "combined"):
        cam["latency_s"] = lat
    if fault in ("dropout", "combined"):
        cam["dropout"] = drop
    if fault in ("noise", "combined"):
        cam["noise_px"] = noise
    return fault, cam


# -- labels -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Labels:
    """A scenario's labels (see the module docstring)."""

    trivial: bool
    feasible: bool
    nominal_min_clearance_m: float
    oracle_min_clearance_m: float
    oracle_blocked_at_s: float | None
    oracle_reason: str

    @property
    def counted(self) -> bool:
        """Feasible and not trivial: the scenarios a success rate is taken over."""
        return self.feasible and not self.trivial


def label(scenario: dict, nominal: Nominal | None = None,
          options: OracleOptions | None = None) -> Labels:
    """Label a scenario: trivial (the PID-only arm does not collide) and feasible (oracle).

    A scenario with an obstacle that its camera never sees whole (which :func:`build
    <wholearm.scenario.build>` refuses) is infeasible, without the oracle: no controller
    that sees through that camera can avoid it, and the scenario cannot be run.
    """
    from ..exceptions import ScenarioError
    from ..robot import load_robot
    from ..scenario import build_obstacles, check_view, resolve

    s = resolve(scenario)
    if nominal is None:
        nominal = nominal_run(s)
    r = s["robot"]
    arm = PlanarArm.from_robot(load_robot(r["model"], gravity=r["gravity"],
                                          armature=r["armature"]))
    obstacles = build_obstacles(s)
    if obstacles:
        centres = np.stack([o.motion.positions(nominal.t) for o in obstacles], axis=1)
        radii = np.array([o.radius for o in obstacles])
        nom_c = float(arm.clearance(nominal.q, centres, radii).min())
    else:
        nom_c = math.inf
    try:
        check_view(s, obstacles)
    except ScenarioError as exc:
        return Labels(nom_c > 0.0, False, nom_c, math.nan, None,
                      f"not run ({str(exc).split(';')[0]})")
    f = check(s, nominal, options)
    return Labels(nom_c > 0.0, f.feasible, nom_c, f.min_clearance_m, f.blocked_at_s, f.reason)


# -- one scenario -------------------------------------------------------------------------
@dataclass(frozen=True)
class Generated:
    """One generated scenario: name, schema dictionary, index row, and its file's heading."""

    name: str
    scenario: dict
    row: dict
    header: str

    def toml(self) -> str:
        """The scenario file's text (comments, then the schema)."""
        return self.header + dumps_toml(self.scenario)


def _toml_value(v) -> str:
    import json

    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        if not finite(v):
            raise ParameterError(f"cannot write the non-finite number {v!r} to TOML")
        return repr(float(v))
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    if isinstance(v, list | tuple):
        if v and all(isinstance(x, list | tuple) for x in v):  # rows: one a line
            return "[\n" + "".join(f"  {_toml_value(x)},\n" for x in v) + "]"
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ParameterError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(sc: dict) -> str:
    """A scenario dictionary as compact TOML: rows of numbers one a line, tables (nested
    ones as ``[a.b]``) and arrays of tables."""
    def tables(v) -> bool:
        return isinstance(v, list) and any(isinstance(x, dict) for x in v)

    def body(d: dict, prefix: str) -> list[str]:
        out = [f"{k} = {_toml_value(v)}" for k, v in d.items()
               if not isinstance(v, dict) and not tables(v)]
        for k, v in d.items():
            if isinstance(v, dict):
                out.append(f"\n[{prefix}{k}]")
                out += body(v, f"{prefix}{k}.")
            elif tables(v):
                for item in v:
                    out.append(f"\n[[{prefix}{k}]]")
                    out += body(item, f"{prefix}{k}.")
        return out

    return "\n".join(body(sc, "")) + "\n"


def scenario_name(seed: int, number: int) -> str:
    """File stem of scenario ``number`` of ``seed``."""
    return f"seed{seed}-{number:04d}"


def file_header(what_made: str, task: str, obs: list, fault: str, lab: Labels) -> str:
    """A scenario file's heading: how it was made, what was drawn, how it is labelled."""
    what = "; ".join(f"{o.behaviour} at link {o.link} ({o.table['radius'] * 1e3:.0f} mm"
                     + (f" capsule {o.table['length'] * 1e3:.0f} mm long"
                        if o.table.get("shape") == "capsule" else "")
                     + f", {o.speed:.3g} m/s)" for o in obs)
    counted = "counted" if lab.counted else ("trivial" if lab.trivial else "not counted")
    return (
        f"# Generated: `{what_made}.\n"
        f"# Task: {task}. Obstacles: {what}. Camera: {fault}.\n"
        f"# Labels: {'feasible' if lab.feasible else 'infeasible'}, "
        f"{'trivial' if lab.trivial else 'collides without avoidance'} ({counted}); "
        f"PID-only min clearance {lab.nominal_min_clearance_m * 1e3:.1f} mm; oracle: "
        f"{lab.oracle_reason}"
        + (f", best {lab.oracle_min_clearance_m * 1e3:.1f} mm" if lab.feasible else "")
        + ".\n\n"
    )


def index_row(name: str, number: int, seed: int, speed_factor: float, lab: Labels,
              nominal: Nominal, obs: list, fault: str, cam: dict, path_kind: str,
              path_detail: str, path_speed: float, duration: float,
              obstacle_set: int) -> dict:
    """A scenario's ``index.csv`` row (:data:`INDEX_COLUMNS`); ``obs`` are the drawn
    obstacles (``table``, ``behaviour``, ``link``, ``speed``, ``attempt``)."""
    return {
        "scenario": name, "number": number, "seed": seed, "speed_factor": speed_factor,
        "feasible": lab.feasible, "trivial": lab.trivial, "counted": lab.counted,
        "path_kind": path_kind, "path_detail": path_detail,
        "path_speed": round(path_speed, 5), "duration_s": duration,
        "n_obstacles": len(obs), "max_obstacle_speed_mps": round(max(o.speed for o in obs), 4),
        "motion_kinds": "+".join(o.behaviour for o in obs),
        "target_links": "+".join(str(o.link) for o in obs),
        "radii_m": "+".join(f"{o.table['radius']:g}" for o in obs),
        "camera_fault": fault, "latency_s": cam.get("latency_s", 0.0),
        "dropout": cam.get("dropout", 0.0), "noise_px": cam.get("noise_px", 0.0),
        "nominal_min_clearance_m": _r(lab.nominal_min_clearance_m, 6),
        "oracle_min_clearance_m": (_r(lab.oracle_min_clearance_m, 6)
                                   if finite(lab.oracle_min_clearance_m) else None),
        "oracle_blocked_at_s": (None if lab.oracle_blocked_at_s is None
                                else round(lab.oracle_blocked_at_s, 3)),
        "nominal_tracking_rms_m": _r(nominal.tracking_rms_m, 7),
        "nominal_tracking_max_m": _r(nominal.tracking_max_m, 7),
        "obstacle_set": obstacle_set,
        "obstacle_attempts": "+".join(str(o.attempt) for o in obs),
    }


def generate_one(seed: int, number: int, speed: float = 1.0,
                 options: OracleOptions | None = None,
                 path_time_s: tuple[float, float] = PATH_TIME_S) -> Generated:
    """Draw, simulate and label scenario ``number`` of ``seed`` (module docstring)."""
    from ..robot import load_robot
    from ..scenario import defaults

    arm = PlanarArm.from_robot(load_robot("planar3r", armature=1e-3))
    task = draw_task(seed, number, arm, path_time_s)
    master, duration, t_path = master_section(task, speed)
    name = scenario_name(seed, number)
    fault, cam = draw_camera(seed, number)
    cam_seed = int(_rng(seed, number, 3).integers(2**31 - 1))
    sc: dict = {
        "name": name, "duration": duration,
        "settle_s": SETTLE_S, "seed": cam_seed,
        "robot": {"model": "planar3r", "armature": 1e-3, "q0": list(task.q0)},
        "master": master,
        "controller": {"avoidance": "none"},
    }
    if cam:
        sc["camera"] = cam
    nominal = nominal_run(sc)
    camera = {**defaults()["camera"], **cam}
    if speed == 1.0:
        choice = None
    else:  # the obstacle set and attempts that speed 1 keeps, re-aimed at this speed
        g1 = generate_one(seed, number, 1.0, options, path_time_s)
        choice = (g1.row["obstacle_set"],
                  [int(a) for a in str(g1.row["obstacle_attempts"]).split("+")])
    for obstacle_set in range(OBSTACLE_SETS) if choice is None else (choice[0],):
        obs = draw_obstacles(seed, number, arm, nominal, t_path, camera, sc["duration"],
                             obstacle_set, None if choice is None else choice[1])
        sc["obstacle"] = [o.table for o in obs]
        lab = label(sc, nominal, options)
        if lab.feasible:
            break
    row = index_row(name, number, seed, speed, lab, nominal, obs, fault, cam,
                    task.kind, task.detail, task.speed * speed, sc["duration"], obstacle_set)
    header = file_header(f"wholearm suite generate --seed {seed}`, scenario {number}, "
                         f"master's path x{speed:g}",
                         f"{task.kind} ({task.detail}), {task.speed * speed * 1e3:.0f} mm/s",
                         obs, fault, lab)
    return Generated(name, sc, row, header)


def _check_args(seed, count, speed, jobs) -> None:
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ParameterError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 100_000:
        raise ParameterError(f"count must be an integer in [1, 100000], got {count!r}")
    if not (isinstance(speed, int | float) and finite(speed) and 0 < speed <= 10):
        raise ParameterError(f"speed must be a number in (0, 10], got {speed!r}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ParameterError(f"jobs must be a positive integer, got {jobs!r}")


def _work(args):
    seed, number, speed, options, span = args
    g = generate_one(seed, number, speed, options, span)
    return number, g.name, g.toml(), g.row


def _check_span(path_time_s) -> tuple[float, float]:
    span = (float(path_time_s[0]), float(path_time_s[1]))
    if not (0 < span[0] <= span[1] <= 600):
        raise ParameterError(f"the path's duration range (--path-time) must satisfy "
                             f"0 < MIN <= MAX <= 600 s, got {path_time_s!r}")
    return span


def generate(out: str | Path, *, seed: int, count: int, speed: float = 1.0, jobs: int = 1,
             progress: bool | None = None, options: OracleOptions | None = None,
             path_time_s: tuple[float, float] = PATH_TIME_S) -> list[dict]:
    """Write a suite: ``count`` scenario files and ``index.csv`` in ``out``; returns its rows.

    The index is written as ``index.csv.partial`` while the suite is being made and renamed
    to ``index.csv`` when every scenario is in; an interrupted generation leaves the
    finished scenario files and the partial index. (A spatial suite:
    :func:`wholearm.suite.spatial.generate`.)

    Args:
        out: the suite folder (created).
        seed: the suite's seed.
        count: number of scenarios.
        speed: play the master's path this many times faster (module docstring).
        jobs: worker processes (the suite is the same whatever their number).
        progress: show the progress bar (default: on a terminal).
        options: the oracle's discretization and bounds.
        path_time_s: range of the path's duration at speed 1 [s] (tests use short ones).

    Raises:
        ParameterError: a bad seed, count, speed or jobs.
        RunFolderError: ``out`` cannot be written.
        SuiteInterrupted: on Ctrl-C, after the finished scenarios are written.
    """
    _check_args(seed, count, speed, jobs)
    span = _check_span(path_time_s)
    return write_suite(out, _work, [(seed, i, float(speed), options, span)
                                    for i in range(count)], jobs, progress)


def write_suite(out: str | Path, work, items: list, jobs: int,
                progress: bool | None) -> list[dict]:
    """Run ``work(item)`` -> ``(number, name, toml text, index row)`` for each item on the
    process pool, writing each scenario file as it comes and ``index.csv`` at the end (see
    :func:`generate`)."""
    from ..io import prepare_out
    from .pool import run_pool
    from .table import CsvWriter

    out = prepare_out(out)
    partial = out / "index.csv.partial"
    rows: dict[int, dict] = {}
    with CsvWriter(partial, INDEX_COLUMNS) as w:
        def done(res):
            number, name, text, row = res
            _write_text(out / f"{name}.toml", text)
            w.write(row)
            rows[number] = row

        try:
            run_pool(work, items, jobs, done, progress=progress, label="generate")
        except KeyboardInterrupt as exc:
            from .runner import SuiteInterrupted

            raise SuiteInterrupted.after(
                exc, f"{len(rows)} of {len(items)} scenarios written to {out} "
                f"(index.csv.partial lists them; generate again for a complete suite)",
                [rows[i] for i in sorted(rows)]) from None
    ordered = [rows[i] for i in sorted(rows)]
    from .table import read_csv, write_csv

    write_csv(out / "index.csv", ordered, INDEX_COLUMNS)
    partial.unlink(missing_ok=True)
    return read_csv(out / "index.csv")  # the rows as the file holds them


def _write_text(path: Path, text: str) -> None:
    import os

    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
