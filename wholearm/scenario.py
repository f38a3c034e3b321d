"""Scenario files: TOML in, a validated and resolved dictionary, and a ready Simulation.

:func:`load` reads a file, :func:`resolve` validates a dictionary against the schema and
fills the defaults (every error names its key and the valid choices), :func:`build`
assembles the objects of a run. The schema is documented in the README.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .exceptions import ParameterError, ScenarioError, WholearmError

if TYPE_CHECKING:
    from .obstacle import Motion, Obstacle
    from .robot import Robot
    from .sim import Simulation

_MISSING = object()


# -- small validators -------------------------------------------------------------------
def _num(key, v, *, pos=False, nonneg=False, lo=None, hi=None, integer=False):
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ScenarioError(key, f"expected a number, got {v!r}")
    if integer and not isinstance(v, int):
        raise ScenarioError(key, f"expected an integer, got {v!r}")
    if not math.isfinite(v):
        raise ScenarioError(key, f"must be finite, got {v!r}")
    if pos and not v > 0:
        raise ScenarioError(key, f"must be positive, got {v!r}")
    if nonneg and v < 0:
        raise ScenarioError(key, f"must be non-negative, got {v!r}")
    if lo is not None and v < lo or hi is not None and v > hi:
        raise ScenarioError(key, f"must lie in [{lo}, {hi}], got {v!r}")
    return int(v) if integer else float(v)


def _vec(key, v, size=None, sizes=None, **kw):
    if not isinstance(v, list | tuple):
        raise ScenarioError(key, f"expected a list of numbers, got {v!r}")
    ok = sizes or ((size,) if size else None)
    if ok and len(v) not in ok:
        want = " or ".join(str(s) for s in ok)
        raise ScenarioError(key, f"expected {want} numbers, got {len(v)}")
    return [_num(f"{key}[{i}]", x, **kw) for i, x in enumerate(v)]


def _scalar_or_vec(key, v, **kw):
    if isinstance(v, list | tuple):
        return _vec(key, v, **kw)
    return _num(key, v, **kw)


def _str(key, v, choices=None):
    if not isinstance(v, str):
        raise ScenarioError(key, f"expected a string, got {v!r}")
    if choices is not None and v not in choices:
        raise ScenarioError(key, f"unknown value '{v}'; choices: {', '.join(choices)}")
    return v


def _bool(key, v):
    if not isinstance(v, bool):
        raise ScenarioError(key, f"expected true or false, got {v!r}")
    return v


def _table(key, v):
    if not isinstance(v, dict):
        raise ScenarioError(key, f"expected a table, got {v!r}")
    return v


def _check_keys(key, table, valid):
    for k in table:
        if k not in valid:
            where = f"[{key}]" if key else "the top level"
            raise ScenarioError(
                f"{key}.{k}" if key else k,
                f"unknown key in {where}; valid keys: {', '.join(sorted(valid))}",
            )


def _rows(key, v, widths):
    if not isinstance(v, list) or not v:
        raise ScenarioError(key, "expected a non-empty list of rows [t, x, y]")
    out = []
    for i, row in enumerate(v):
        out.append(_vec(f"{key}[{i}]", row, sizes=widths))
        if len(out[i]) != len(out[0]):
            raise ScenarioError(f"{key}[{i}]", f"has {len(out[i])} numbers, row 0 has "
                                f"{len(out[0])}; every row is [t, x, y] or every row [t, x, y, z]")
    t = [r[0] for r in out]
    if any(b <= a for a, b in zip(t[:-1], t[1:], strict=True)) or t[0] < 0:
        raise ScenarioError(key, "row times must be non-negative and increasing")
    return out


# -- the schema -------------------------------------------------------------------------
TOP = ("name", "duration", "settle_s", "seed", "robot", "master", "mapping", "obstacle",
       "camera", "controller", "simulation")
ROBOT = ("model", "gravity", "armature", "tip_frame", "link_frames", "task_axes", "q0")
MASTER = ("device", "dk", "l2", "l3", "text", "waypoints", "font", "origin", "height",
          "width", "start", "hold_start", "hold_end", "lift")
MAPPING = ("scale", "rotation_deg", "offset", "axes")
OBSTACLE = ("radius", "motion", "waypoints", "start", "velocity", "t0", "t1", "center",
            "circle_radius", "omega", "phase")
CAMERA = ("rate_hz", "latency_s", "noise_px", "dropout", "width_px", "height_px", "center",
          "distance", "focal_px")
CONTROLLER = ("rate_hz", "kp", "kd", "ki", "anti_windup", "gravity_compensation",
              "joint_damping", "avoidance")
SIMULATION = ("plant_substeps",)


def defaults() -> dict:
    """The default scenario (the paper's writing task, no obstacle)."""
    return {
        "name": "scenario",
        "duration": 60.0,
        "settle_s": 2.0,
        "seed": 0,
        "robot": {"model": "planar3r", "gravity": [0.0, -9.81, 0.0], "armature": 1e-3},
        "master": {
            "device": "parallel3", "dk": "consistent", "l2": 0.25, "l3": 0.26,
            "text": "meca", "font": "scripts", "origin": [0.0, -0.32], "height": 0.04,
            "start": [0.25, -0.26], "hold_start": 3.0, "hold_end": 2.0, "lift": 0.01,
        },
        "mapping": {"scale": 1.0, "rotation_deg": 0.0, "offset": [0.0, 0.0]},
        "obstacle": [],
        "camera": {"rate_hz": 10.0, "latency_s": 0.0, "noise_px": 0.0, "dropout": 0.0,
                   "width_px": 640, "height_px": 480, "center": [0.0, -0.25, 0.0],
                   "distance": 1.5, "focal_px": 1000.0},
        "controller": {"rate_hz": 500.0, "kp": 1000.0, "kd": 60.0, "ki": 50.0,
                       "anti_windup": True, "gravity_compensation": True,
                       "joint_damping": 0.0, "avoidance": "none"},
        "simulation": {"plant_substeps": 4},
    }


def load(path: str | Path) -> dict:
    """Read and resolve a scenario TOML file."""
    p = Path(path)
    if not p.is_file():
        raise ScenarioError("", f"scenario file not found: {p}")
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError("", f"{p}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ScenarioError("", f"cannot read {p}: {exc.strerror or exc}") from None
    return resolve(raw)


def resolve(raw: dict) -> dict:
    """Validate ``raw`` against the schema and fill the defaults; returns a new dict."""
    from .avoidance import REGISTRY, choices

    _table("", raw)
    _check_keys("", raw, TOP)
    s = defaults()
    for k in ("name",):
        if k in raw:
            s[k] = _str(k, raw[k])
    if "duration" in raw:
        # At most an hour: the run keeps every control step in memory (about 0.5 GB/h).
        s["duration"] = _num("duration", raw["duration"], pos=True, hi=3600.0)
    if "settle_s" in raw:
        s["settle_s"] = _num("settle_s", raw["settle_s"], nonneg=True)
    if "seed" in raw:
        s["seed"] = _num("seed", raw["seed"], integer=True, nonneg=True)

    r = _table("robot", raw.get("robot", {}))
    _check_keys("robot", r, ROBOT)
    if "model" in r:
        s["robot"]["model"] = _str("robot.model", r["model"])
        if r["model"] != "planar3r" and "armature" not in r:
            s["robot"]["armature"] = 0.0
    if "gravity" in r:
        s["robot"]["gravity"] = _vec("robot.gravity", r["gravity"], size=3)
    if "armature" in r:
        s["robot"]["armature"] = _scalar_or_vec("robot.armature", r["armature"], nonneg=True)
    for k in ("tip_frame",):
        if k in r:
            s["robot"][k] = _str(f"robot.{k}", r[k])
    if "link_frames" in r:
        lf = r["link_frames"]
        if not isinstance(lf, list) or not lf:
            raise ScenarioError("robot.link_frames", "expected a non-empty list of frame names")
        s["robot"]["link_frames"] = [_str(f"robot.link_frames[{i}]", x) for i, x in enumerate(lf)]
    if "task_axes" in r:
        ax = r["task_axes"]
        if not isinstance(ax, list) or not ax or any(a not in (0, 1, 2) for a in ax) \
                or len(set(ax)) != len(ax):
            raise ScenarioError("robot.task_axes", "expected distinct axes among 0, 1, 2")
        s["robot"]["task_axes"] = list(ax)
    if "q0" in r:
        s["robot"]["q0"] = _vec("robot.q0", r["q0"])

    m = _table("master", raw.get("master", {}))
    _check_keys("master", m, MASTER)
    sm = s["master"]
    if "device" in m:
        sm["device"] = _str("master.device", m["device"], ("parallel3",))
    if "dk" in m:
        sm["dk"] = _str("master.dk", m["dk"], ("consistent", "printed"))
    for k in ("l2", "l3", "height"):
        if k in m:
            sm[k] = _num(f"master.{k}", m[k], pos=True)
    for k in ("hold_start", "hold_end", "lift"):
        if k in m:
            sm[k] = _num(f"master.{k}", m[k], nonneg=True)
    if "width" in m:
        sm["width"] = _num("master.width", m["width"], pos=True)
    if "text" in m and "waypoints" in m:
        raise ScenarioError("master", "give either text or waypoints, not both")
    if "text" in m:
        sm["text"] = _str("master.text", m["text"])
        if not sm["text"].strip():
            raise ScenarioError("master.text", "must not be empty")
    if "waypoints" in m:
        sm.pop("text", None)
        sm["waypoints"] = _rows("master.waypoints", m["waypoints"], (3, 4))
    if "font" in m:
        from HersheyFonts import HersheyFonts

        sm["font"] = _str("master.font", m["font"], sorted(HersheyFonts().default_font_names))
    for k in ("origin", "start"):
        if k in m:
            sm[k] = _vec(f"master.{k}", m[k], sizes=(2, 3))

    mp = _table("mapping", raw.get("mapping", {}))
    _check_keys("mapping", mp, MAPPING)
    if "scale" in mp:
        s["mapping"]["scale"] = _num("mapping.scale", mp["scale"], pos=True)
    if "rotation_deg" in mp:
        s["mapping"]["rotation_deg"] = _num("mapping.rotation_deg", mp["rotation_deg"])
    if "offset" in mp:
        s["mapping"]["offset"] = _vec("mapping.offset", mp["offset"], sizes=(2, 3))
    if "axes" in mp:
        ax = mp["axes"]
        if not isinstance(ax, list) or any(a not in (0, 1, 2) for a in ax):
            raise ScenarioError("mapping.axes", "expected a list of master axes among 0, 1, 2")
        s["mapping"]["axes"] = list(ax)

    obs = raw.get("obstacle", [])
    if isinstance(obs, dict):
        obs = [obs]
    if not isinstance(obs, list):
        raise ScenarioError("obstacle", "expected [[obstacle]] tables")
    s["obstacle"] = [_obstacle(f"obstacle[{i}]", o) for i, o in enumerate(obs)]

    c = _table("camera", raw.get("camera", {}))
    _check_keys("camera", c, CAMERA)
    for k in ("rate_hz", "distance", "focal_px"):
        if k in c:
            s["camera"][k] = _num(f"camera.{k}", c[k], pos=True)
    for k in ("latency_s", "noise_px"):
        if k in c:
            s["camera"][k] = _num(f"camera.{k}", c[k], nonneg=True)
    if "dropout" in c:
        s["camera"]["dropout"] = _num("camera.dropout", c["dropout"], lo=0.0, hi=0.99)
    for k in ("width_px", "height_px"):
        if k in c:
            s["camera"][k] = _num(f"camera.{k}", c[k], integer=True, lo=8, hi=8192)
    if "center" in c:
        s["camera"]["center"] = _vec("camera.center", c["center"], size=3)

    ct = _table("controller", raw.get("controller", {}))
    valid_ct = set(CONTROLLER) | {name.replace("-", "_") for name in REGISTRY}
    _check_keys("controller", ct, valid_ct)
    sc = s["controller"]
    if "rate_hz" in ct:
        sc["rate_hz"] = _num("controller.rate_hz", ct["rate_hz"], pos=True)
    for k in ("kp", "kd", "ki", "joint_damping"):
        if k in ct:
            sc[k] = _scalar_or_vec(f"controller.{k}", ct[k], nonneg=True)
    for k in ("anti_windup", "gravity_compensation"):
        if k in ct:
            sc[k] = _bool(f"controller.{k}", ct[k])
    if "avoidance" in ct:
        sc["avoidance"] = _str("controller.avoidance", ct["avoidance"], choices())
    for name, cls in REGISTRY.items():
        sub = name.replace("-", "_")
        if sub in ct:
            if name != sc["avoidance"]:
                raise ScenarioError(
                    f"controller.{sub}", f"given but controller.avoidance is '{sc['avoidance']}'"
                )
        if name == sc["avoidance"] and hasattr(cls, "resolve_options"):
            sc[sub] = cls.resolve_options(_table(f"controller.{sub}", ct.get(sub, {})),
                                          f"controller.{sub}")

    sim = _table("simulation", raw.get("simulation", {}))
    _check_keys("simulation", sim, SIMULATION)
    if "plant_substeps" in sim:
        s["simulation"]["plant_substeps"] = _num("simulation.plant_substeps",
                                                 sim["plant_substeps"], integer=True, lo=1,
                                                 hi=1000)
    if s["settle_s"] >= s["duration"]:
        raise ScenarioError("settle_s", f"must be shorter than duration ({s['duration']} s)")
    return s


def _obstacle(key: str, o) -> dict:
    _table(key, o)
    _check_keys(key, o, OBSTACLE)
    if "radius" not in o:
        raise ScenarioError(f"{key}.radius", "missing; the obstacle's radius [m] is required")
    out: dict[str, Any] = {"radius": _num(f"{key}.radius", o["radius"], pos=True)}
    kinds = [k for k, keys in (("waypoints", ("waypoints",)), ("constant", ("velocity",)),
                               ("circle", ("circle_radius", "omega"))) if any(x in o for x in keys)]
    if len(kinds) != 1:
        raise ScenarioError(
            key, "give exactly one motion: waypoints = [[t, x, y], ...]; or start + velocity "
            "(constant); or center + circle_radius + omega (circle)"
        )
    kind = kinds[0]
    if "motion" in o and o["motion"] != kind:
        raise ScenarioError(f"{key}.motion", f"is '{o['motion']}' but the keys given describe "
                            f"'{kind}'; choices: waypoints, constant, circle")
    out["motion"] = kind
    if kind == "waypoints":
        out["waypoints"] = _rows(f"{key}.waypoints", o["waypoints"], (3, 4))
    elif kind == "constant":
        if "start" not in o:
            raise ScenarioError(f"{key}.start", "missing for a constant-velocity obstacle")
        out["start"] = _vec(f"{key}.start", o["start"], sizes=(2, 3))
        out["velocity"] = _vec(f"{key}.velocity", o["velocity"], sizes=(2, 3))
        out["t0"] = _num(f"{key}.t0", o.get("t0", 0.0), nonneg=True)
        if "t1" in o:
            out["t1"] = _num(f"{key}.t1", o["t1"], nonneg=True)
    else:
        for k in ("center", "circle_radius", "omega"):
            if k not in o:
                raise ScenarioError(f"{key}.{k}", "missing for a circular obstacle")
        out["center"] = _vec(f"{key}.center", o["center"], sizes=(2, 3))
        out["circle_radius"] = _num(f"{key}.circle_radius", o["circle_radius"], pos=True)
        out["omega"] = _num(f"{key}.omega", o["omega"])
        out["phase"] = _num(f"{key}.phase", o.get("phase", 0.0))
    return out


def build(s: dict) -> Simulation:
    """Assemble a :class:`~wholearm.sim.Simulation` from a resolved scenario."""
    from .camera import Camera, CameraConfig
    from .mapping import WorkspaceMap
    from .master import ParallelMaster3
    from .runtime import Controller, ControllerConfig
    from .sim import Simulation
    from .task import waypoint_path, writing_path

    s = copy.deepcopy(s)
    r = s["robot"]
    robot = robot_from_config(r)
    _check_sizes(s, robot)
    m = s["master"]
    master = ParallelMaster3(m["l2"], m["l3"], m["dk"])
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
        raise ScenarioError("master", str(exc)) from None
    mp = s["mapping"]
    axes = tuple(mp.get("axes", robot.task_axes))
    offset = list(mp["offset"])
    if len(offset) != robot.m:
        offset = (offset + [0.0] * robot.m)[: robot.m]
    try:
        mapping = WorkspaceMap(axes, mp["scale"], math.radians(mp["rotation_deg"]), tuple(offset))
    except ParameterError as exc:
        raise ScenarioError("mapping", str(exc)) from None
    if len(axes) != robot.m:
        raise ScenarioError("mapping.axes", f"must have {robot.m} entries (the task dimension)")
    obstacles = build_obstacles(s)
    cam = Camera(CameraConfig(**s["camera"], seed=s["seed"]))
    c = s["controller"]
    sub = c["avoidance"].replace("-", "_")
    config = ControllerConfig(
        kp=c["kp"], kd=c["kd"], ki=c["ki"], anti_windup=c["anti_windup"],
        gravity_compensation=c["gravity_compensation"], joint_damping=c["joint_damping"],
        rate_hz=c["rate_hz"], avoidance=c["avoidance"], options=c.get(sub, {}))
    try:
        config.pid_gains(robot.m)
    except ParameterError as exc:
        raise ScenarioError("controller", str(exc)) from None
    try:
        config.slave_controller(robot)
    except ParameterError as exc:
        raise ScenarioError("controller.joint_damping", str(exc)) from None
    # The avoidance part builds its models from the robot and the slave controller at its
    # reset, which the controller's construction does: an option that does not fit them is
    # refused here, before any run folder exists.
    try:
        controller = Controller(robot, config, [o.radius for o in obstacles])
    except ParameterError as exc:
        raise ScenarioError(f"controller.{sub}", str(exc)) from None
    q0 = np.asarray(r["q0"], float) if "q0" in r else None
    try:
        sim = Simulation(
            controller, master, path, mapping, obstacles, cam, duration=s["duration"],
            plant_substeps=s["simulation"]["plant_substeps"], settle_s=s["settle_s"], q0=q0,
        )
    except ParameterError as exc:
        raise ScenarioError("master.origin", f"the master cannot follow the pen path: {exc}") from None
    _check_reach(sim, robot)
    return sim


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
    r = resolve({"robot": dict(table)})["robot"]
    try:
        return load_robot(
            r["model"], gravity=r["gravity"], armature=r["armature"],
            tip_frame=r.get("tip_frame"), link_frames=r.get("link_frames"),
            task_axes=r.get("task_axes"),
        )
    except WholearmError as exc:
        msg = str(exc)
        key = next((f"robot.{k}" for k in ("armature", "gravity", "task_axes")
                    if msg.startswith(k)), "robot")
        raise ScenarioError(key, msg) from None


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
        obstacles.append(Obstacle(o["radius"], mo))
    return obstacles


def _check_sizes(s: dict, robot) -> None:
    """Refuse a per-joint, per-axis or per-link list whose length does not fit the robot."""
    n, m, L = robot.n, robot.m, len(robot.link_ids)

    def values(k):
        return f"{k} value" if k == 1 else f"{k} values"

    joint, axis, link = (f"{values(n)} (one per joint)", f"{values(m)} (one per task axis)",
                         f"{values(L)} (one per link frame)")
    if "q0" in s["robot"] and len(s["robot"]["q0"]) != n:
        raise ScenarioError("robot.q0", f"expected {joint}, got {len(s['robot']['q0'])}")

    def check(key, v, want, size):
        if isinstance(v, list | tuple) and len(v) != size:
            raise ScenarioError(key, f"expected a number or {want}, got {values(len(v))}")

    c = s["controller"]
    for k in ("kp", "kd", "ki"):
        check(f"controller.{k}", c[k], axis, m)
    check("controller.joint_damping", c["joint_damping"], joint, n)
    from .avoidance import REGISTRY

    cls = REGISTRY[c["avoidance"]]
    sub = c["avoidance"].replace("-", "_")
    for k, v in c.get(sub, {}).items():
        if k in cls.per_joint:
            check(f"controller.{sub}.{k}", v, joint, n)
        elif k in cls.per_link:
            check(f"controller.{sub}.{k}", v, link, L)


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
