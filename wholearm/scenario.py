"""Scenario files: TOML in, a validated and resolved dictionary, and a ready Simulation.

:func:`load` reads a file, :func:`resolve` validates a dictionary against the schema and
fills the defaults (every error names its key and the valid choices), :func:`build`
assembles the objects of a run. The schema is :mod:`wholearm.config` (documented in the README).
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .config import ControllerSection, RobotConfig, ScenarioConfig, option_table_name
from .exceptions import InvalidFrame, ModelError, ParameterError, ScenarioError, WholearmError

if TYPE_CHECKING:
    from .mapping import WorkspaceMap
    from .obstacle import Motion, Obstacle
    from .robot import Robot
    from .sim import Simulation

#: The top-level keys of a scenario file.
TOP = tuple(ScenarioConfig.specs())


def defaults() -> dict:
    """The default scenario (the paper's writing task, no obstacle)."""
    return ScenarioConfig.from_table({}, "").to_dict()


def read_toml(path: str | Path, key: str = "", what: str = "scenario file") -> dict:
    """A TOML file's table, unresolved.

    Raises:
        ScenarioError: under ``key``: the file (``what``) is missing, unreadable or not TOML.
    """
    p = Path(path)
    if not p.is_file():
        raise ScenarioError(key, f"{what} not found: {p}")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(key, f"{p}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ScenarioError(key, f"cannot read {p}: {exc.strerror or exc}") from None


def load(path: str | Path) -> dict:
    """Read and resolve a scenario TOML file."""
    return resolve(read_toml(path))


def resolve(raw: dict) -> dict:
    """Validate ``raw`` against the schema and fill the defaults; returns a new dict.

    The schema is :class:`wholearm.config.ScenarioConfig`; :func:`configure` gives the
    typed object itself.
    """
    return configure(raw).to_dict()


def configure(raw: dict) -> ScenarioConfig:
    """The typed, frozen configuration of a raw (or resolved) scenario table."""
    return ScenarioConfig.from_table(raw, "")


def build(s: dict) -> Simulation:
    """Assemble a :class:`~wholearm.sim.Simulation` from a resolved scenario.

    A table that lacks a top-level key of a resolved scenario (a raw one, ``{}``, or not
    a table) is resolved first (:func:`resolve`): it is refused with the key at fault, or
    filled with the defaults, instead of failing on the missing key.

    Raises:
        ScenarioError: an invalid scenario, or one that does not fit its robot.
    """
    from .camera import CameraConfig
    from .master import ParallelMaster3
    from .metrics import check_geometry
    from .obstacle import segments
    from .runtime import Controller, ControllerConfig
    from .supervisor import SUPERVISOR_KEYS, SupervisorConfig
    from .sim import Simulation
    from .stereo import make_camera
    from .task import waypoint_path, writing_path

    if not isinstance(s, Mapping) or any(k not in s for k in TOP):
        s = resolve(s)  # not a table: refused by resolve
    else:
        s = copy.deepcopy(s)
    r = s["robot"]
    robot = robot_from_config(r)
    _check_sizes(s, robot)
    m = s["master"]
    try:
        master = ParallelMaster3(m["l2"], m["l3"], m["dk"])
    except ParameterError as exc:
        raise _relabel(exc, {"form": "master.dk"}, "master.l2") from None
    start = np.array(m["start"] + [0.0] * (3 - len(m["start"])))
    try:
        if "waypoints" in m:
            path = waypoint_path(m["waypoints"], start=start)
        else:
            path = writing_path(
                m["text"], duration=s["duration"], start=start, origin=m["origin"][:2],
                height=m["height"], width=m.get("width"), font=m["font"],
                hold_start=m["hold_start"], hold_end=m["hold_end"], lift=m["lift"],
            )
    except ParameterError as exc:
        raise _relabel(exc, {}, "master", "master.") from None
    mapping = build_mapping(s, robot)
    obstacles = build_obstacles(s)
    if obstacles:  # the metrics measure the clearances on the links' collision geometry
        try:
            check_geometry(robot)
        except ModelError as exc:
            raise ScenarioError("robot.model", str(exc)) from None
    try:
        cam = make_camera(CameraConfig(**s["camera"], seed=s["seed"]))
    except ParameterError as exc:
        raise _relabel(exc, {}, "camera", "camera.") from None
    if cam.config.baseline <= 0:
        for k, ob in enumerate(obstacles):
            if ob.length > 0:
                raise ScenarioError(f"obstacle[{k}].shape", "a capsule is seen by the stereo "
                                    "camera only: set camera.baseline > 0")
    _check_view(cam, obstacles, s["duration"])
    c = s["controller"]
    sub = option_table_name(c["avoidance"])
    try:
        config = ControllerConfig(
            kp=c["kp"], kd=c["kd"], ki=c["ki"], anti_windup=c["anti_windup"],
            gravity_compensation=c["gravity_compensation"], joint_damping=c["joint_damping"],
            rate_hz=c["rate_hz"], avoidance=c["avoidance"], options=c.get(sub, {}),
            fallback_decay_s=c["fallback_decay_s"],
            supervision=SupervisorConfig(**{k: c[k] for k in SUPERVISOR_KEYS}))
        config.slave_controller(robot)  # the gains of (6) and the slave controller (5)
    except ParameterError as exc:
        # The effort limits are the robot model's; the other parameters are [controller]'s.
        raise _relabel(exc, {"effort_limit": "robot.model"}, "controller", "controller.") from None
    # The avoidance part builds its models from the robot and the slave controller at its
    # reset, which the controller's construction does: an option that does not fit them is
    # refused here, before any run folder exists.
    try:
        controller = Controller(robot, config, [o.radius for o in obstacles],
                                obstacle_segments=segments(obstacles))
    except ParameterError as exc:
        raise _relabel(exc, {"obstacle_radii": "obstacle", "obstacle_segments": "obstacle"},
                       f"controller.{sub}",
                       f"controller.{sub}.") from None
    q0 = np.asarray(r["q0"], float) if "q0" in r else None
    _check_start(np.zeros(robot.n) if q0 is None else q0, robot, default=q0 is None)
    try:
        sim = Simulation(
            controller, master, path, mapping, obstacles, cam, duration=s["duration"],
            plant_substeps=s["simulation"]["plant_substeps"], settle_s=s["settle_s"], q0=q0,
        )
    except ParameterError as exc:
        if exc.parameter == "position":  # the master's inverse kinematics along the path
            where = "master.waypoints" if "waypoints" in m else "master.origin"
            raise ScenarioError(where, f"the master cannot follow the pen path: {exc}") from None
        raise _relabel(exc, {"substeps": "simulation.plant_substeps", "obstacles": "obstacle"},
                       "simulation") from None
    _check_reach(sim, robot)
    return sim


def _relabel(exc: ParameterError, keys: Mapping[str, str], default: str,
             prefix: str | None = None) -> ScenarioError:
    """The scenario error for a library's :class:`ParameterError`: its key is the scenario
    key of the parameter at fault (``keys``, else ``prefix + parameter`` when a prefix is
    given), or ``default`` when the error names no parameter."""
    p = exc.parameter
    if p is None:
        key = default
    elif p in keys:
        key = keys[p]
    else:
        key = f"{prefix}{p}" if prefix is not None else default
    msg = str(exc)
    if p is not None and key.endswith(p):  # the parameter's name is in the key already
        for named in (f"{p}: ", f"{p} "):
            if msg.startswith(named):
                msg = msg[len(named):]
                break
    return ScenarioError(key, msg)


def robot_from_config(table: Mapping[str, Any]) -> Robot:
    """The robot of a scenario's ``[robot]`` table, raw or resolved.

    The one place where a configuration becomes a :class:`~wholearm.robot.Robot`: the
    simulation, the figures, the viewer and the notebook all build their robot here. The
    table is checked against the schema and its defaults are filled first (``q0``, the
    initial posture, is checked but not used here).

    Raises:
        ScenarioError: the key at fault (``robot.model``, ``robot.armature``, ...): an
            invalid value, an unknown robot or frame.
    """
    from .robot import load_robot

    if not isinstance(table, Mapping):
        raise ScenarioError("robot", f"expected a table, got {table!r}")
    r = RobotConfig.from_table(dict(table), "robot").to_dict()
    try:
        return load_robot(
            r["model"], gravity=r["gravity"], armature=r["armature"],
            tip_frame=r.get("tip_frame"), link_frames=r.get("link_frames"),
            task_axes=r.get("task_axes"),
        )
    except InvalidFrame as exc:  # the key that names the frame
        links = list(r.get("link_frames") or ())
        key = ("robot.tip_frame" if exc.name == r.get("tip_frame") else
               f"robot.link_frames[{links.index(exc.name)}]" if exc.name in links else "robot")
        raise ScenarioError(key, str(exc)) from None
    except ModelError as exc:  # an unknown robot, or a URDF that does not load
        raise ScenarioError("robot.model", str(exc)) from None
    except ParameterError as exc:  # armature, gravity, task_axes: the parameter's key
        raise _relabel(exc, {}, "robot", "robot.") from None
    except WholearmError as exc:
        raise ScenarioError("robot", str(exc)) from None


def _check_start(q0: np.ndarray, robot: Robot, default: bool = False) -> None:
    """Refuse an initial posture ``robot.q0`` (its size is checked with the table), or the
    default one (all zeros) when none is given, outside the model's joint limits, where
    they are finite: no arm starts there, and a run from it spends its time in the
    fallback."""
    lo, hi = np.asarray(robot.lower, float), np.asarray(robot.upper, float)
    for i in range(robot.n):
        if not lo[i] <= q0[i] <= hi[i]:
            if default:
                raise ScenarioError("robot.q0", f"the default start (every joint at 0 rad, "
                                    f"as no q0 is given) has joint {i + 1} outside its "
                                    f"limits [{lo[i]:g}, {hi[i]:g}] rad; set robot.q0")
            raise ScenarioError("robot.q0", f"joint {i + 1} at {q0[i]:g} rad lies outside "
                                f"its limits [{lo[i]:g}, {hi[i]:g}] rad")


def build_mapping(s: dict, robot: Robot) -> WorkspaceMap:
    """The :class:`~wholearm.mapping.WorkspaceMap` of a resolved scenario's ``[mapping]``."""
    from .mapping import WorkspaceMap

    mp = s["mapping"]
    axes = tuple(mp.get("axes", robot.task_axes))
    if len(axes) != robot.m:
        raise ScenarioError("mapping.axes", f"must have {robot.m} entries (the task "
                            f"dimension), got {list(axes)!r}")
    offset = list(mp["offset"])
    if len(offset) != robot.m:
        offset = (offset + [0.0] * robot.m)[: robot.m]
    try:
        mapping = WorkspaceMap(axes, mp["scale"], math.radians(mp["rotation_deg"]), tuple(offset),
                               mp["board"], tuple(math.radians(a) for a in mp["rotation_rpy_deg"]))
    except ParameterError as exc:
        raise _relabel(exc, {"rotation": "mapping.rotation_deg",
                             "rpy": "mapping.rotation_rpy_deg"}, "mapping", "mapping.") from None
    return mapping


def build_obstacles(s: dict) -> list[Obstacle]:
    """The :class:`~wholearm.obstacle.Obstacle` objects of a resolved scenario."""
    from .obstacle import CircularMotion, ConstantVelocity, Obstacle, WaypointMotion

    obstacles = []
    for o in s["obstacle"]:
        mo: Motion
        if o["motion"] == "waypoints":
            mo = WaypointMotion(o["waypoints"])
        elif o["motion"] == "constant":
            mo = ConstantVelocity(o["start"], o["velocity"], o["t0"], o.get("t1", math.inf))
        else:
            mo = CircularMotion(o["center"], o["circle_radius"], o["omega"], o["phase"])
        obstacles.append(Obstacle(o["radius"], mo, o.get("length", 0.0),
                                  tuple(o.get("axis", (0.0, 0.0, 1.0)))))
    return obstacles


def check_view(s: dict, obstacles: list[Obstacle]) -> None:
    """Refuse, as :func:`build` does, an obstacle of the resolved scenario ``s`` that its
    camera never sees whole in any frame of the run (``obstacles``: its
    :func:`build_obstacles`).

    Raises:
        ScenarioError: at ``camera``: such an obstacle, or a bad camera table.
    """
    from .camera import CameraConfig
    from .stereo import make_camera

    try:
        cam = make_camera(CameraConfig(**s["camera"], seed=s["seed"]))
    except ParameterError as exc:
        raise _relabel(exc, {}, "camera", "camera.") from None
    _check_view(cam, obstacles, s["duration"])


def _check_view(cam, obstacles: list[Obstacle], duration: float) -> None:
    """Refuse an obstacle the camera never sees whole in any frame of the run: the stream
    would hold its first position for the whole run, and the avoidance act on that."""
    if not obstacles:
        return
    t = np.arange(0.0, duration + 1e-9, 1.0 / cam.config.rate_hz)
    radii = np.array([ob.radius for ob in obstacles])
    for k, ob in enumerate(obstacles):
        c = ob.motion.positions(t)
        seen = cam.in_view(c, np.full(len(t), radii[k]),
                           segments=ob.segment if ob.length > 0 else None)
        if not seen.any():
            p = ", ".join(f"{v:g}" for v in c[0])
            raise ScenarioError("camera", f"obstacle {k + 1} (at [{p}] m at the start) is never "
                                "wholly inside the camera's image; move camera.center over "
                                "it or raise camera.distance (the default camera looks at "
                                "the paper's plane)")


def _check_sizes(s: dict, robot: Robot) -> None:
    """Refuse a per-joint, per-axis or per-link list whose length does not fit the robot."""
    from .avoidance import REGISTRY

    sizes = {"joint": (robot.n, "joint"), "axis": (robot.m, "task axis"),
             "link": (len(robot.link_ids), "link frame")}

    def values(k: int) -> str:
        return f"{k} value" if k == 1 else f"{k} values"

    c = s["controller"]
    sub = option_table_name(c["avoidance"])
    option_table = REGISTRY[c["avoidance"]].option_table
    tables = [("robot", s["robot"], RobotConfig.specs()),
              ("controller", c, ControllerSection.specs()),
              (f"controller.{sub}", c.get(sub, {}),
               option_table.specs() if option_table is not None else {})]
    for where, table, specs in tables:
        for k, spec in specs.items():
            v = table.get(k)
            if spec.per is None or spec.per not in sizes or not isinstance(v, list | tuple):
                continue
            size, what = sizes[spec.per]
            want = f"{values(size)} (one per {what})"
            if len(v) != size:
                got = len(v) if spec.kind == "vec" else values(len(v))
                either = "" if spec.kind == "vec" else "a number or "
                raise ScenarioError(f"{where}.{k}", f"expected {either}{want}, got {got}")


def _check_reach(sim, robot) -> None:
    """Refuse a reference that leaves the slave's reachable workspace (with a 1 cm margin)."""
    _, ref = sim.reference()
    base = robot.link_points(np.zeros(robot.n))[0][list(robot.task_axes)]
    d = np.linalg.norm(ref - base, axis=1)
    k = int(np.argmax(d))
    if d[k] > robot.reach - 0.01:
        raise ScenarioError(
            "master.origin",
            f"the reference reaches {np.round(ref[k], 3).tolist()} at t = {sim.t[k]:.2f} s, "
            f"{d[k]:.3f} m from the base, beyond the slave's reach {robot.reach:.3f} m less a "
            "1 cm margin; move master.origin, shrink master.height or set mapping.scale",
        )
