"""Generated scenario suites for a spatial arm (the Panda, the UR5): the draws, the labels,
the files.

``wholearm suite generate --arm panda`` (or ``--arm ur5``) writes these; the suite
runner, ``compare`` and the report read them as they read the planar suites (the same
``index.csv`` columns). Scenario ``i`` of seed ``S`` depends only on (S, i), through
``SeedSequence(S, spawn_key=(i, ...))`` streams, as in :mod:`wholearm.suite.generator`.

One scenario is drawn in these steps:

1. **The task** (stream ``(i, 0)``): a word of :data:`~wholearm.suite.generator.WORDS` in
   the Hershey ``scripts`` font, 3-5 cm high, at most 16 cm wide, at one of the planar
   suite's pen speeds, the path lasting 15-35 s, on a board placed at random in the arm's
   workspace: standing (``board = "vertical"``, its centre 0.40-0.55 m from the base axis at
   a height of 0.30-0.65 m) or lying (``"flat"``, 0.35-0.55 m out, 0.10-0.35 m up), within
   35 degrees of the arm's x axis, facing the base (a lying board turned by up to 30 degrees
   more). The master starts 3-8 cm above the word's centre (pen lifted), and the arm starts
   at rest with its tip there (``[master] start`` maps onto ``[robot] q0``: no start-up
   jump), in the posture that Gauss-Newton steps on the tip reach from the arm's ready
   posture (:data:`ARMS`; the same board bands for both arms), then moved by up to
   :data:`SELF_MOTION_RAD` along a random direction of its self-motion, every joint at
   least :data:`START_MARGIN_RAD` inside the model's limits.
   A draw whose board the arm or the master cannot reach is drawn again.
2. **The PID-only run** of that task (avoidance "none", no obstacle): the nominal motion.
3. **The obstacles** (set ``k``: stream ``(i, 1, k)`` draws how many, one or two, and
   each one's behaviour; stream ``(i, 1, k, j, attempt)`` the rest): spheres of radius
   30-50 mm, or with :data:`CAPSULE_P` capsules of that radius, 10-25 cm long, about a
   random axis, on straight paths of 0.7 m, in a direction drawn uniformly in azimuth and
   within 45 degrees of the horizontal, at a peak speed of 0.03-0.3 m/s (log-uniform),
   whose centre passes within about half a radius of a point of one of the arm's links (a
   link drawn, a point along it, farther than :data:`HAND_M` from the tool point: the tip
   cannot leave its path) on the nominal motion at a time drawn over 15-85 % of the path.
   The behaviours: ``pass`` (through the point and on, then at rest), ``stop`` (comes to
   the point and stays) and ``return`` (comes to the point, goes back out along its path
   and comes to the point again). An attempt is redrawn (up to :data:`ATTEMPTS`) unless
   the obstacle keeps :data:`START_CLEARANCE_M` from the nominal arm until ``settle_s +
   1`` s and both cameras of the stereo pair see it whole all along. An obstacle set that
   the oracle finds infeasible is replaced by the next (up to
   :data:`~wholearm.suite.generator.OBSTACLE_SETS`; the last is kept).
4. **The camera** (stream ``(i, 2)``): the stereo pair of the shipped scenarios
   (overhead, 3.5 m, 1.4 m apart), with the planar suite's faults
   (:func:`~wholearm.suite.generator.draw_camera`).

The scenario files say ``avoidance = "gradient-flow"`` with ``[controller.gradient_flow]
preset = "spatial"``: ``wholearm simulate`` runs the spatial settings, and so does the
suite runner's ``--method gradient-flow`` (it drops the table for other methods).

Labels: ``trivial`` when the nominal arm never touches an obstacle; ``feasible`` from the
sampled-posture oracle (:func:`check`); ``counted`` = feasible and not trivial.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..exceptions import ParameterError
from ..schema import finite
from .generator import (
    HOLD_END_S,
    HOLD_START_S,
    OBSTACLE_SETS,
    PATH_TIME_S,
    PEN_SPEEDS,
    SETTLE_S,
    WORDS,
    Generated,
    Labels,
    _check_args,
    _check_span,
    _r,
    _rng,
    _text_duration,
    draw_camera,
    file_header,
    index_row,
    write_suite,
)
from .oracle import Feasibility, Nominal, nominal_run


@dataclass(frozen=True)
class SpatialArm:
    """What the generator needs of an arm: its model, a ready posture, a stereo pair, and
    the ``[controller]`` keys its files set (the Cartesian PID's gains)."""

    model: str
    ready: tuple[float, ...]
    camera: tuple[tuple[str, object], ...]
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    controller: tuple[tuple[str, object], ...] = ()


#: The stereo pair of the shipped spatial scenarios: overhead, 3.5 m up, 1.4 m apart.
STEREO = (("center", [0.3, 0.0, 0.3]), ("distance", 3.5), ("baseline", 1.4))

#: The arms ``suite generate --arm`` knows.
ARMS: dict[str, SpatialArm] = {
    "panda": SpatialArm("erd:panda", (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785), STEREO),
    # upper arm up, forearm forward, tool down (scenarios/spatial/ur5-table.toml); the
    # PID 4 times stiffer than the paper's (kd and ki scaled to keep its damping ratio
    # and about its integral time): with the paper's gains the UR5's PID-only tracking is
    # 2.5-3.3 mm rms at the suite's faster pen speeds, at the success rule's 3 mm (README)
    "ur5": SpatialArm("erd:ur5", (0.0, -1.57, 1.57, -1.57, -1.57, 0.0), STEREO,
                      controller=(("kp", 4000.0), ("kd", 120.0), ("ki", 100.0))),
}

TEXT_HEIGHT_M = (0.03, 0.05)
TEXT_WIDTH_M = 0.16
MASTER_ORIGIN = (0.0, -0.32)  # the word's lower-left corner on the master's board [m]
START_LIFT_M = (0.03, 0.08)
AZIMUTH_DEG = 35.0
VERTICAL_RHO_M, VERTICAL_Z_M = (0.40, 0.55), (0.30, 0.65)
FLAT_RHO_M, FLAT_Z_M = (0.35, 0.55), (0.10, 0.35)
FLAT_TURN_DEG = 30.0
SELF_MOTION_RAD = 0.6
START_MARGIN_RAD = 0.3
RADIUS_M = (0.03, 0.05)
SPEED_MPS = (0.03, 0.3)  # peak speed, log-uniform
N_OBSTACLES_P = (0.6, 0.4)
BEHAVIOURS = ("pass", "stop", "return")
BEHAVIOUR_P = (0.45, 0.3, 0.25)
CAPSULE_P = 0.3  # the chance that an obstacle is a capsule
CAPSULE_LENGTH_M = (0.1, 0.25)
HALF_PATH_M = 0.35
ELEVATION_DEG = 45.0
HAND_M = 0.15
EARLIEST_S = 0.5
START_CLEARANCE_M = 0.05
ATTEMPTS = 30
TASK_ATTEMPTS = 40


# -- the oracle ---------------------------------------------------------------------------
@dataclass(frozen=True)
class SpatialOracleOptions:
    """The spatial oracle's search (defaults: README, "Spatial suites").

    Attributes:
        rate_hz: time layers per second [Hz].
        beam: postures kept per layer.
        steps: self-motion steps tried from each kept posture along each null-space basis
            direction and its opposite [rad].
        max_joint_speed: bound on every joint's speed between layers [rad/s].
        clearance_m: the clearance every link keeps from every obstacle, at each layer
            and half-way between layers [m].
        joint_margin_rad: the joints stay this far inside the model's limits [rad].
        branch_within_m: postures branch (try the steps) only while some obstacle is
            nearer than this to the arm; farther, each kept posture only follows the tip.
        tolerance_m: a projected posture's tip within this of the reference [m].
        rank_cap_m: clearances are capped here when the candidates are ranked [m].
        lookahead_s: candidates are ranked by their clearance over this much of the
            future too (the posture held against the obstacles' known motion) [s]; 0: the
            present only.
    """

    rate_hz: float = 5.0
    beam: int = 10
    steps: tuple[float, ...] = (0.15, 0.35)
    max_joint_speed: float = 2.0
    clearance_m: float = 0.01
    joint_margin_rad: float = 0.05
    branch_within_m: float = 0.25
    tolerance_m: float = 2e-3
    rank_cap_m: float = 0.3
    lookahead_s: float = 0.0

    def __post_init__(self) -> None:
        for k in ("rate_hz", "max_joint_speed", "branch_within_m", "tolerance_m",
                  "rank_cap_m"):
            v = getattr(self, k)
            if not (isinstance(v, int | float) and finite(v) and v > 0):
                raise ParameterError(f"oracle {k} must be a positive number, got {v!r}")
        if not (isinstance(self.beam, int) and self.beam >= 1):
            raise ParameterError(f"oracle beam must be a positive integer, got {self.beam!r}")
        if not self.steps or not all(finite(s) and s > 0 for s in self.steps):
            raise ParameterError(f"oracle steps must be positive, got {self.steps!r}")
        if not (finite(self.lookahead_s) and self.lookahead_s >= 0):
            raise ParameterError(f"oracle lookahead_s must be >= 0, got {self.lookahead_s!r}")
        if not (finite(self.clearance_m) and finite(self.joint_margin_rad)):
            raise ParameterError("oracle clearance_m and joint_margin_rad must be finite")


def check(scenario: dict, nominal: Nominal | None = None,
          options: SpatialOracleOptions | None = None, robot=None) -> Feasibility:
    """The sampled-posture oracle of a spatial scenario (resolved or raw), knowing the
    obstacles' whole future.

    From the nominal posture at ``settle_s``, time layers ``1 / rate_hz`` apart to the end
    of the run; at each layer every kept posture is carried to the reference's tip by
    Gauss-Newton steps (:meth:`~wholearm.spatial_motion.SpatialScan.project`), and, while
    an obstacle is within ``branch_within_m``, also moved first by each of ``steps`` along
    each direction of a basis of the tip Jacobian's null space and its opposite. A
    candidate is kept when its tip reaches the reference, it moves no joint faster than
    ``max_joint_speed``, its joints keep ``joint_margin_rad`` inside the limits, and it
    and the mid-point posture keep ``clearance_m`` from the obstacles (coal, whole-arm) at
    the layer's and the half-way instant. ``beam`` candidates survive each layer: the
    clearest (the sum of the present clearance, or the smallest over ``lookahead_s`` to
    come, and the path's smallest, each capped at ``rank_cap_m``; ties to the nearest the
    nominal posture), each at least 0.1 rad from those before it. Feasible when a posture
    survives the last layer. ``robot``: the scenario's robot, if the caller has it.

    The search is incomplete: "feasible" is proven (the path is returned, and kept every
    condition at the layers and half-way), "infeasible" only means that the beam found no
    path (README, "Spatial suites": how often that was wrong).
    """
    from ..obstacle import segments
    from ..scenario import build_obstacles, resolve, robot_from_config
    from ..self_motion import joint_margin
    from ..spatial_motion import SpatialScan

    o = options or SpatialOracleOptions()
    s = resolve(scenario)
    if nominal is None:
        nominal = nominal_run(s)
    if robot is None:
        robot = robot_from_config(s["robot"])
    obstacles = build_obstacles(s)
    scan = SpatialScan(robot, iterations=5, tolerance=o.tolerance_m)
    dist = scan.distance
    lo, hi = robot.lower + o.joint_margin_rad, robot.upper - o.joint_margin_rad
    dt = 1.0 / o.rate_hz
    t = np.arange(s["settle_s"], nominal.t[-1] + 1e-9, dt)
    idx = np.minimum(np.searchsorted(nominal.t, t), len(nominal.t) - 1)
    x_ref = nominal.x_ref[idx]
    q_nom = nominal.q[idx]
    radii = np.array([ob.radius for ob in obstacles])
    seg = segments(obstacles)

    def centres(tt: float) -> np.ndarray:
        return np.array([ob.motion.positions(np.array([tt]))[0] for ob in obstacles])

    def clearance(q: np.ndarray, c: np.ndarray) -> float:
        if not len(radii):
            return math.inf
        return float(dist.query(c, radii, q=q, gradient=False, segments=seg).min)

    q0 = q_nom[0]
    c0 = clearance(q0, centres(t[0]))
    if c0 < o.clearance_m or joint_margin(q0, lo, hi) < 0:
        return Feasibility(False, -math.inf, float(t[0]), "the start posture is not admissible",
                           t, None, None, q0, math.inf)
    # layer arrays: postures, the path's smallest clearance, the present one, the parent
    qs, path_c, now_c = [np.array([q0])], [np.array([c0])], [np.array([c0])]
    parents: list[np.ndarray] = [np.array([-1])]
    speed = o.max_joint_speed * dt
    for k in range(1, len(t)):
        c_now, c_mid = centres(t[k]), centres(t[k] - 0.5 * dt)
        ahead = [centres(t[k] + h) for h in (0.5 * o.lookahead_s, o.lookahead_s)] \
            if o.lookahead_s > 0 else []
        branch = bool(len(radii)) and float(now_c[-1].min()) < o.branch_within_m
        cand_q, cand_path, cand_now, cand_rank, cand_parent = [], [], [], [], []
        for p, (q, cp) in enumerate(zip(qs[-1], path_c[-1], strict=True)):
            moves = [np.zeros_like(q)]
            if branch:
                _, J = scan.tip(q)
                N = scan.null_basis(J)
                moves += [sign * step * N[:, i] for step in o.steps
                          for i in range(N.shape[1]) for sign in (1.0, -1.0)]
            for d in moves:
                qc, err = scan.project(q + d, x_ref[k])
                if not err <= o.tolerance_m or np.abs(qc - q).max() > speed:
                    continue
                if joint_margin(qc, lo, hi) < 0:
                    continue
                c = clearance(qc, c_now)
                if c < o.clearance_m:
                    continue
                cm = clearance(0.5 * (q + qc), c_mid)
                if cm < o.clearance_m:
                    continue
                cand_q.append(qc)
                cand_path.append(min(cp, c, cm))
                cand_now.append(c)
                cand_rank.append(min([c] + [clearance(qc, a) for a in ahead]) if branch
                                 else c)
                cand_parent.append(p)
        if not cand_q:
            return Feasibility(False, -math.inf, float(t[k]),
                               f"no sampled posture path past t = {t[k]:.1f} s", t[:k],
                               None, None, q0, 0.0)
        Q = np.array(cand_q)
        cap = o.rank_cap_m
        key = np.minimum(cand_rank, cap) + np.minimum(cand_path, cap)
        near = np.abs(Q - q_nom[k]).max(axis=1)
        order = np.lexsort((near, -key))
        keep: list[int] = []
        for i in order:
            if all(np.abs(Q[i] - Q[j]).max() >= 0.1 for j in keep):
                keep.append(int(i))
                if len(keep) == o.beam:
                    break
        qs.append(Q[keep])
        path_c.append(np.array(cand_path)[keep])
        now_c.append(np.array(cand_now)[keep])
        parents.append(np.array(cand_parent)[keep])
    best = int(np.argmax(path_c[-1]))
    path = np.zeros((len(t), robot.n))
    along = np.zeros(len(t))
    i = best
    for k in range(len(t) - 1, -1, -1):
        path[k], along[k] = qs[k][i], now_c[k][i]
        i = int(parents[k][i])
    return Feasibility(True, float(path_c[-1][best]), None, "feasible", t, path, along, q0,
                       0.0)


def label(scenario: dict, nominal: Nominal | None = None,
          options: SpatialOracleOptions | None = None, robot=None) -> Labels:
    """A spatial scenario's labels: trivial (the PID-only arm does not collide) and
    feasible (:func:`check`). ``robot``: the scenario's robot, if the caller has it."""
    from ..distance import WholeArmDistance
    from ..obstacle import segments
    from ..scenario import build_obstacles, resolve, robot_from_config

    s = resolve(scenario)
    if nominal is None:
        nominal = nominal_run(s)
    obstacles = build_obstacles(s)
    if robot is None:
        robot = robot_from_config(s["robot"])
    nom_c = math.inf
    if obstacles:
        dist = WholeArmDistance(robot, influence=0.1)
        radii = np.array([ob.radius for ob in obstacles])
        every = max(1, int(round(0.02 / float(nominal.t[1] - nominal.t[0]))))
        tt = nominal.t[::every]
        cs = np.stack([ob.motion.positions(tt) for ob in obstacles], axis=1)
        seg = segments(obstacles)
        nom_c = min(float(dist.query(c, radii, q=q, gradient=False, segments=seg).min)
                    for q, c in zip(nominal.q[::every], cs, strict=True))
    f = check(s, nominal, options, robot)
    return Labels(nom_c > 0.0, f.feasible, nom_c, f.min_clearance_m, f.blocked_at_s, f.reason)


# -- the draws ----------------------------------------------------------------------------
@dataclass(frozen=True)
class SpatialTask:
    """The drawn task: the ``[master]``, ``[mapping]`` and ``[robot]`` tables, and what
    they mean."""

    master: dict
    mapping: dict
    q0: tuple[float, ...]
    duration: float
    path_span: tuple[float, float]  # [s] the pen's path, between the rests
    speed: float  # [m/s] mean pen speed
    detail: str


def _ik(scan, q: np.ndarray, x: np.ndarray, iterations: int = 200) -> np.ndarray | None:
    """A posture from q with the tip at x (damped Gauss-Newton steps of at most 5 cm, on
    ``scan``'s :meth:`~wholearm.spatial_motion.SpatialScan.tip`), or None when the steps
    do not get the tip within 0.1 mm inside the limits."""
    for _ in range(iterations):
        tip, J = scan.tip(q)
        e = x - tip
        if float(np.linalg.norm(e)) < 1e-4:
            return q if np.all(q > scan.lower) and np.all(q < scan.upper) else None
        e = e * min(1.0, 0.05 / float(np.linalg.norm(e)))
        q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(len(e)), e),
                    scan.lower, scan.upper)
    return None


def draw_task(seed: int, number: int, arm: SpatialArm, robot,
              path_time_s: tuple[float, float] = PATH_TIME_S) -> SpatialTask:
    """The task of scenario ``number`` (stream ``(number, 0)``; module docstring)."""
    from ..mapping import WorkspaceMap
    from ..master import ParallelMaster3
    from ..self_motion import joint_margin
    from ..spatial_motion import SpatialScan
    from ..task import writing_path

    rng = _rng(seed, number, 0)
    master = ParallelMaster3()
    scan = SpatialScan(robot, iterations=20)
    for _ in range(TASK_ATTEMPTS):
        word = WORDS[int(rng.integers(len(WORDS)))]
        speed = float(PEN_SPEEDS[int(rng.integers(len(PEN_SPEEDS)))])
        height = float(rng.uniform(*TEXT_HEIGHT_M))
        board = ("vertical", "flat")[int(rng.integers(2))]
        phi = math.radians(float(rng.uniform(-AZIMUTH_DEG, AZIMUTH_DEG)))
        rho, z = (rng.uniform(*VERTICAL_RHO_M), rng.uniform(*VERTICAL_Z_M)) \
            if board == "vertical" else (rng.uniform(*FLAT_RHO_M), rng.uniform(*FLAT_Z_M))
        yaw = math.degrees(phi) - 90.0
        if board == "flat":
            yaw += float(rng.uniform(-FLAT_TURN_DEG, FLAT_TURN_DEG))
        lift = float(rng.uniform(*START_LIFT_M))
        turn = float(rng.uniform(-SELF_MOTION_RAD, SELF_MOTION_RAD))
        direction = rng.normal(size=robot.n - robot.m)
        # the word on the master's board, its ink's centre and length
        path = writing_path(word, duration=100.0, start=(0.0, 0.0, 0.0), origin=MASTER_ORIGIN,
                            height=height, width=TEXT_WIDTH_M, hold_start=0.0, hold_end=0.0)
        ts = np.linspace(0.0, 100.0, 20001)
        X = path.sample(ts)[0]
        ink = X[np.searchsorted(ts, path.segments[1].t0):]
        m_c = np.append(0.5 * (ink[:, :2].min(axis=0) + ink[:, :2].max(axis=0)), 0.0)
        m_s = m_c + np.array([0.0, 0.0, lift])
        if not all(master.reachable(p) for p in (m_s, *ink[:: max(1, len(ink) // 40)])):
            continue
        length = float(np.sum(np.linalg.norm(np.diff(ink, axis=0), axis=1)))
        T = float(np.clip(length / speed, *path_time_s))
        rpy = (0.0, 0.0, round(yaw, 2))
        M = WorkspaceMap((0, 1, 2), 1.0, 0.0, (0.0, 0.0, 0.0), board,
                         tuple(math.radians(a) for a in rpy)).matrix
        centre = np.array([rho * math.cos(phi), rho * math.sin(phi), z])
        offset = np.array(_r(centre - M @ m_c))
        x_s = offset + M @ np.array(_r(m_s))
        q = _ik(scan, np.array(arm.ready, float), x_s)
        if q is None:
            continue
        # every corner of the word's box must be reachable from the start posture too
        box = [offset + M @ np.array([a, b, 0.0]) for a in (ink[:, 0].min(), ink[:, 0].max())
               for b in (ink[:, 1].min(), ink[:, 1].max())]
        if any(_ik(scan, q.copy(), p) is None for p in box):
            continue
        _, J = scan.tip(q)
        u = scan.null_basis(J) @ (direction / np.linalg.norm(direction))
        q1, err = scan.project(q + turn * u, x_s)
        if not err <= 1e-4:
            q1 = q
        if joint_margin(q1, robot.lower + START_MARGIN_RAD, robot.upper - START_MARGIN_RAD) < 0:
            if joint_margin(q, robot.lower + START_MARGIN_RAD,
                            robot.upper - START_MARGIN_RAD) < 0:
                continue
            q1 = q
        d = math.ceil(_text_duration(T) * 100) / 100
        hs, he = min(HOLD_START_S, 0.25 * d), min(HOLD_END_S, 0.15 * d)
        return SpatialTask(
            master={"text": word, "origin": list(MASTER_ORIGIN), "height": _r(height),
                    "width": TEXT_WIDTH_M, "start": _r(m_s), "hold_start": HOLD_START_S,
                    "hold_end": HOLD_END_S},
            mapping={"board": board, "rotation_rpy_deg": list(rpy), "offset": list(offset)},
            q0=tuple(_r(q1, 5)), duration=d, path_span=(hs, d - he), speed=length / T,
            detail=f"{word} on a {board} board, {1e3 * height:.0f} mm")
    raise ParameterError(f"no task placement found for spatial scenario {number} of seed "
                         f"{seed}")


@dataclass(frozen=True)
class SpatialObstacle:
    """One obstacle as drawn: its schema table and what it means."""

    table: dict
    behaviour: str
    link: int  # the link segment aimed at (1: the first beyond the base's)
    speed: float  # [m/s] peak
    attempt: int


def draw_obstacles(seed: int, number: int, robot, nominal: Nominal,
                   path_span: tuple[float, float], camera, settle_s: float,
                   obstacle_set: int) -> list[SpatialObstacle]:
    """Obstacle set ``obstacle_set`` of scenario ``number`` (module docstring)."""
    from ..distance import WholeArmDistance
    from ..obstacle import WaypointMotion

    rng = _rng(seed, number, 1, obstacle_set)
    n = 1 + int(rng.choice(len(N_OBSTACLES_P), p=N_OBSTACLES_P))
    kinds = [BEHAVIOURS[int(rng.choice(len(BEHAVIOURS), p=BEHAVIOUR_P))] for _ in range(n)]
    dist = WholeArmDistance(robot, influence=0.2)
    early = nominal.t <= settle_s + 1.0
    q_early = nominal.q[early][:: 50]
    t_early = nominal.t[early][:: 50]
    t_view = np.linspace(0.0, float(nominal.t[-1]), 200)
    out = []
    for j, kind in enumerate(kinds):
        for attempt in range(ATTEMPTS):
            g = _rng(seed, number, 1, obstacle_set, j, attempt)
            r = float(g.uniform(*RADIUS_M))
            tc = path_span[0] + float(g.uniform(0.15, 0.85)) * (path_span[1] - path_span[0])
            k = min(int(np.searchsorted(nominal.t, tc)), len(nominal.t) - 1)
            pts = robot.link_points(nominal.q[k])
            link = int(g.integers(1, len(pts) - 1))
            p = pts[link] + float(g.uniform()) * (pts[link + 1] - pts[link])
            p = p + g.normal(size=3) * (0.25 * r)
            az = float(g.uniform(0.0, 2 * math.pi))
            el = math.radians(float(g.uniform(-ELEVATION_DEG, ELEVATION_DEG)))
            u = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
            speed = float(math.exp(g.uniform(*np.log(SPEED_MPS))))
            if np.linalg.norm(p - pts[-1]) <= HAND_M:
                continue
            half_t = HALF_PATH_M / speed
            t0 = tc - half_t
            if t0 < EARLIEST_S:
                continue
            a = p - HALF_PATH_M * u
            if kind == "stop":
                rows = [[t0, *a], [tc, *p]]
            elif kind == "return":  # in to the point, back out, and in again
                rows = [[t0, *a], [tc, *p], [tc + half_t, *a], [tc + 2 * half_t, *p]]
            else:
                rows = [[t0, *a], [tc + half_t, *(p + HALF_PATH_M * u)]]
            rows = [[round(float(v), 4) for v in row] for row in rows]
            motion = WaypointMotion(rows)
            table: dict = {"radius": round(r, 4), "waypoints": rows}
            h = np.zeros((1, 3))
            if float(g.uniform()) < CAPSULE_P:  # a capsule of random length and axis
                ax = g.normal(size=3)
                ax = ax / max(float(np.linalg.norm(ax)), 1e-12)
                length = round(float(g.uniform(*CAPSULE_LENGTH_M)), 4)
                ax = np.round(ax, 4)
                table.update(shape="capsule", length=length, axis=[float(x) for x in ax])
                h = (0.5 * length * ax / float(np.linalg.norm(ax)))[None]
            # clear of the nominal arm until settle_s + 1 s, in view all along
            c_early = motion.positions(t_early)
            seg = h if np.any(h) else None
            if min(float(dist.query(c[None], np.array([r]), q=q, gradient=False,
                                    segments=seg).min)
                   for q, c in zip(q_early, c_early, strict=True)) < START_CLEARANCE_M:
                continue
            if not camera.in_view(motion.positions(t_view), np.full(len(t_view), r),
                                  segments=seg).all():
                continue
            out.append(SpatialObstacle(table, kind, link, speed, attempt))
            break
        else:
            raise ParameterError(f"spatial scenario {number} of seed {seed}: no obstacle "
                                 f"{j + 1} in {ATTEMPTS} attempts")
    return out


def scenario_name(seed: int, number: int, arm: str) -> str:
    """File stem of spatial scenario ``number`` of ``seed``."""
    return f"{arm}-seed{seed}-{number:04d}"


def generate_one(seed: int, number: int, arm: str = "panda",
                 options: SpatialOracleOptions | None = None,
                 path_time_s: tuple[float, float] = PATH_TIME_S) -> Generated:
    """Draw, simulate and label spatial scenario ``number`` of ``seed`` (module docstring).

    Raises:
        ParameterError: an unknown arm, or no task or obstacle could be placed.
    """
    from ..camera import CameraConfig
    from ..scenario import defaults, robot_from_config
    from ..stereo import make_camera

    if arm not in ARMS:
        raise ParameterError(f"unknown spatial arm {arm!r}; choices: {', '.join(ARMS)}")
    spec = ARMS[arm]
    robot_table = {"model": spec.model, "gravity": list(spec.gravity)}
    robot = robot_from_config(robot_table)
    task = draw_task(seed, number, spec, robot, path_time_s)
    fault, cam = draw_camera(seed, number)
    cam_seed = int(_rng(seed, number, 3).integers(2**31 - 1))
    name = scenario_name(seed, number, arm)
    camera_table = {**dict(spec.camera), **cam}
    sc: dict = {
        "name": name, "duration": task.duration, "settle_s": SETTLE_S, "seed": cam_seed,
        "robot": {**robot_table, "q0": list(task.q0)},
        "master": task.master, "mapping": task.mapping, "camera": camera_table,
        "controller": {"avoidance": "gradient-flow", **dict(spec.controller),
                       "gradient_flow": {"preset": "spatial"}},
    }
    nominal = nominal_run(sc)
    camera = make_camera(CameraConfig(**{**defaults()["camera"], **camera_table},
                                      seed=cam_seed))
    for obstacle_set in range(OBSTACLE_SETS):
        obs = draw_obstacles(seed, number, robot, nominal, task.path_span, camera, SETTLE_S,
                             obstacle_set)
        sc["obstacle"] = [o.table for o in obs]
        lab = label(sc, nominal, options, robot)
        if lab.feasible:
            break
    row = index_row(name, number, seed, 1.0, lab, nominal, obs, fault, cam, "word",
                    task.detail, task.speed, sc["duration"], obstacle_set)
    header = file_header(f"wholearm suite generate --arm {arm} --seed {seed}`, scenario "
                         f"{number}", f"{task.detail}, {task.speed * 1e3:.0f} mm/s", obs,
                         fault, lab)
    return Generated(name, sc, row, header)


def _work(args):
    seed, number, arm, span = args
    g = generate_one(seed, number, arm, path_time_s=span)
    return number, g.name, g.toml(), g.row


def generate(out, *, seed: int, count: int, arm: str = "panda", jobs: int = 1,
             progress: bool | None = None,
             path_time_s: tuple[float, float] = PATH_TIME_S) -> list[dict]:
    """Write a spatial suite (``count`` scenario files and ``index.csv`` in ``out``) as
    :func:`wholearm.suite.generator.generate` writes a planar one; returns its rows.

    Raises:
        ParameterError: a bad seed, count, jobs, path duration range or arm.
        RunFolderError: ``out`` cannot be written.
        SuiteInterrupted: on Ctrl-C, after the finished scenarios are written.
    """
    _check_args(seed, count, 1.0, jobs)
    if arm not in ARMS:
        raise ParameterError(f"unknown spatial arm {arm!r}; choices: {', '.join(ARMS)}")
    span = _check_span(path_time_s)
    return write_suite(out, _work, [(seed, i, arm, span) for i in range(count)], jobs,
                       progress)


#: ``wholearm.suite.generate_spatial``
generate_spatial = generate
