"""The scenario's schema, stated once: one typed, frozen object per section of the file.

:class:`ScenarioConfig` is a whole scenario file; :class:`RobotConfig`,
:class:`MasterConfig`, :class:`MappingConfig`, :class:`ObstacleConfig` (with its motion:
:class:`WaypointMotion`, :class:`ConstantMotion` or :class:`CircleMotion`),
:class:`CameraConfig`, :class:`ControllerSection` and :class:`SimulationConfig` are its
sections. The ``[controller]`` section validates the chosen avoidance method's sub-table
with that method's own :class:`~wholearm.schema.Options` (``option_table``), so a method
states its options, defaults and presets in its own module. The checks are
:mod:`wholearm.schema`'s; every error names the exact key.

``ScenarioConfig.from_table(raw, "").to_dict()`` is the resolved plain dictionary that
:func:`wholearm.scenario.resolve` returns and a run folder's ``scenario.toml`` holds.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

from .avoidance import REGISTRY, choices
from .exceptions import ScenarioError
from .schema import Gain, Options, Rows, Section, Spec, _join, as_table, check_value, finite, key


# -- the sections of a scenario file ------------------------------------------------------
def _axes(k: str, v: Any, *, distinct: bool) -> tuple[int, ...]:
    bad = not isinstance(v, list) or any(isinstance(a, bool) or a not in (0, 1, 2) for a in v)
    if distinct and not bad:
        bad = not v or len(set(v)) != len(v)
    if bad:
        raise ScenarioError(k, "expected distinct axes among 0, 1, 2" if distinct
                            else "expected a list of master axes among 0, 1, 2")
    return tuple(int(a) for a in v)


def _frame_names(k: str, v: Any) -> tuple[str, ...]:
    if not isinstance(v, list) or not v:
        raise ScenarioError(k, "expected a non-empty list of frame names")
    return tuple(check_value(f"{k}[{i}]", x, Spec("str")) for i, x in enumerate(v))


def _font_names() -> list[str]:
    from HersheyFonts import HersheyFonts

    return sorted(HersheyFonts().default_font_names)


def _text(k: str, v: Any) -> str:
    s = check_value(k, v, Spec("str"))
    if not s.strip():
        raise ScenarioError(k, "must not be empty")
    return str(s)


@dataclass(frozen=True, kw_only=True)
class RobotConfig(Section):
    """``[robot]``: the slave's model and its frames."""

    model: str = key("str", "planar3r", "packaged name, .urdf path, or erd:<name>")
    gravity: tuple[float, ...] = key("vec", (0.0, -9.81, 0.0), "[m/s^2]", sizes=(3,))
    armature: Gain = key("num_or_vec", 1e-3, "[kg m^2] (0 by default except on planar3r)",
                         nonneg=True, per="joint")
    tip_frame: str | None = key("str", None)
    link_frames: tuple[str, ...] | None = key("custom", None, check=_frame_names)
    task_axes: tuple[int, ...] | None = key(
        "custom", None, check=lambda k, v: _axes(k, v, distinct=True))
    q0: tuple[float, ...] | None = key("vec", None, "[rad] initial posture", per="joint")

    @classmethod
    def _refine(cls, values: dict[str, Any], table: dict[str, Any], where: str) -> None:
        if values["model"] != "planar3r" and "armature" not in table:
            values["armature"] = 0.0


@dataclass(frozen=True, kw_only=True)
class MasterConfig(Section):
    """``[master]``: the parallel master and the pen path written with it."""

    device: str = key("str", "parallel3", choices=("parallel3",))
    dk: str = key("str", "consistent", choices=("consistent", "printed"))
    l2: float = key("num", 0.25, "[m]", pos=True)
    l3: float = key("num", 0.26, "[m]", pos=True)
    text: str | None = key("custom", "meca", check=_text)
    waypoints: Rows | None = key("rows", None, "[t, x, y(, z)] rows")
    font: str = key("str", "scripts", choices=_font_names)
    origin: tuple[float, ...] = key("vec", (0.0, -0.32), "[m]", sizes=(2, 3))
    height: float = key("num", 0.04, "[m]", pos=True, hi=10.0)
    width: float | None = key("num", None, "[m]", pos=True, hi=10.0)
    start: tuple[float, ...] = key("vec", (0.25, -0.26), "[m]", sizes=(2, 3))
    hold_start: float = key("num", 3.0, "[s]", nonneg=True)
    hold_end: float = key("num", 2.0, "[s]", nonneg=True)
    lift: float = key("num", 0.01, "[m]", nonneg=True)

    @classmethod
    def _base(cls, table: dict[str, Any], where: str) -> dict[str, Any]:
        if "text" in table and "waypoints" in table:
            raise ScenarioError(where, "give either text or waypoints, not both")
        values = super()._base(table, where)
        if "waypoints" in table:
            values["text"] = None
        return values


@dataclass(frozen=True, kw_only=True)
class MappingConfig(Section):
    """``[mapping]``: x_ref = offset + scale R X_m[axes]; R from ``rotation_deg`` (planar)
    or ``board`` and ``rotation_rpy_deg`` (spatial)."""

    scale: float = key("num", 1.0, pos=True)
    rotation_deg: float = key("num", 0.0, "[deg] planar tasks")
    board: str = key("str", "flat", "spatial tasks: the board's orientation",
                     choices=("flat", "vertical"))
    rotation_rpy_deg: tuple[float, ...] = key("vec", (0.0, 0.0, 0.0),
                                              "[deg] spatial tasks: roll, pitch, yaw",
                                              sizes=(3,))
    offset: tuple[float, ...] = key("vec", (0.0, 0.0), "[m]", sizes=(2, 3))
    axes: tuple[int, ...] | None = key(
        "custom", None, check=lambda k, v: _axes(k, v, distinct=False))


# An obstacle's motion: one of three kinds, told apart by the keys the table gives.
@dataclass(frozen=True, kw_only=True)
class WaypointMotion(Section):
    """Through time-stamped ``waypoints``, quintic (rest to rest) between them, held after
    the last."""

    kind: ClassVar[str] = "waypoints"
    waypoints: Rows = key("rows")


@dataclass(frozen=True, kw_only=True)
class ConstantMotion(Section):
    """From ``start`` at ``velocity`` between ``t0`` and ``t1``."""

    kind: ClassVar[str] = "constant"
    start: tuple[float, ...] = key("vec", sizes=(2, 3))
    velocity: tuple[float, ...] = key("vec", sizes=(2, 3))
    t0: float = key("num", 0.0, "[s]", nonneg=True)
    t1: float | None = key("num", None, "[s]", nonneg=True)

    @classmethod
    def _refine(cls, values: dict[str, Any], table: dict[str, Any], where: str) -> None:
        t1 = values.get("t1")
        if t1 is not None and t1 < values["t0"]:
            raise ScenarioError(_join(where, "t1"), f"must not come before t0 "
                                f"({values['t0']:g} s), got {t1:g}")


@dataclass(frozen=True, kw_only=True)
class CircleMotion(Section):
    """On a circle of ``circle_radius`` about ``center`` at ``omega`` [rad/s]."""

    kind: ClassVar[str] = "circle"
    center: tuple[float, ...] = key("vec", sizes=(2, 3))
    circle_radius: float = key("num", pos=True)
    omega: float = key("num")
    phase: float = key("num", 0.0)


MOTIONS: dict[str, type[Section]] = {"waypoints": WaypointMotion, "constant": ConstantMotion,
                                     "circle": CircleMotion}
#: The keys that tell the motion's kind.
_MOTION_SIGNS = (("waypoints", ("waypoints",)), ("constant", ("velocity",)),
                 ("circle", ("circle_radius", "omega")))
_MISSING_MOTION = {"constant": "missing for a constant-velocity obstacle",
                   "circle": "missing for a circular obstacle"}

Motion = WaypointMotion | ConstantMotion | CircleMotion


@dataclass(frozen=True, kw_only=True)
class ObstacleConfig:
    """One ``[[obstacle]]``: a sphere of ``radius`` [m] and its motion, or with
    ``shape = "capsule"`` a capsule of that radius whose segment is ``length`` [m] long
    along ``axis`` (world frame, normalized; default +z), centred on the motion's point."""

    radius: float
    motion: Motion
    shape: str = "sphere"
    length: float = 0.0
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)

    KEYS: ClassVar[tuple[str, ...]] = ("radius", "motion", "waypoints", "start", "velocity",
                                       "t0", "t1", "center", "circle_radius", "omega", "phase",
                                       "shape", "length", "axis")

    @classmethod
    def from_table(cls, table: Any, where: str) -> ObstacleConfig:
        """Validate one obstacle table; its keys are flat (the motion's beside the radius)."""
        o = as_table(where, table)
        for k in o:
            if k not in cls.KEYS:
                raise ScenarioError(f"{where}.{k}", f"unknown key in [{where}]; valid keys: "
                                    f"{', '.join(sorted(cls.KEYS))}")
        if "radius" not in o:
            raise ScenarioError(f"{where}.radius", "missing; the obstacle's radius [m] is required")
        radius = check_value(f"{where}.radius", o["radius"], Spec("num", pos=True, hi=10.0))
        kinds = [k for k, signs in _MOTION_SIGNS if any(x in o for x in signs)]
        if len(kinds) != 1:
            raise ScenarioError(
                where, "give exactly one motion: waypoints = [[t, x, y], ...]; or start + "
                "velocity (constant); or center + circle_radius + omega (circle)")
        kind = kinds[0]
        if "motion" in o and o["motion"] != kind:
            raise ScenarioError(f"{where}.motion", f"is '{o['motion']}' but the keys given "
                                f"describe '{kind}'; choices: waypoints, constant, circle")
        mcls = MOTIONS[kind]
        sub = {k: v for k, v in o.items() if k in mcls.specs()}
        for k in mcls.specs():
            if k not in sub and k not in mcls.defaults():
                raise ScenarioError(f"{where}.{k}", _MISSING_MOTION[kind])
        motion = mcls.from_table(sub, where)
        assert isinstance(motion, WaypointMotion | ConstantMotion | CircleMotion)
        shape = o.get("shape", "sphere")
        if shape not in ("sphere", "capsule"):
            raise ScenarioError(f"{where}.shape", f"must be 'sphere' or 'capsule', got {shape!r}")
        if shape == "sphere":
            for k in ("length", "axis"):
                if k in o:
                    raise ScenarioError(f"{where}.{k}", "is for a capsule; set shape = 'capsule'")
            return cls(radius=radius, motion=motion)
        if "length" not in o:
            raise ScenarioError(f"{where}.length", "missing; a capsule's segment length [m] "
                                "is required")
        length = check_value(f"{where}.length", o["length"], Spec("num", pos=True, hi=10.0))
        axis = check_value(f"{where}.axis", o.get("axis", [0.0, 0.0, 1.0]),
                           Spec("vec", sizes=(3,)))
        norm = math.hypot(*(float(a) for a in axis))
        if not norm > 1e-9:
            raise ScenarioError(f"{where}.axis", "must be a non-zero direction [x, y, z]")
        unit = tuple(float(a) / norm for a in axis)
        return cls(radius=radius, motion=motion, shape="capsule", length=length,
                   axis=unit)  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, Any]:
        """The resolved flat table: radius, motion kind and the motion's keys (and a
        capsule's shape, length and axis)."""
        out = {"radius": self.radius, "motion": self.motion.kind, **self.motion.to_dict()}
        if self.shape == "capsule":
            out.update(shape="capsule", length=self.length, axis=list(self.axis))
        return out


@dataclass(frozen=True, kw_only=True)
class CameraConfig(Section):
    """``[camera]``: the overhead camera (or the stereo pair) that measures the obstacles."""

    rate_hz: float = key("num", 10.0, "[Hz]", pos=True, hi=10000.0)
    latency_s: float = key("num", 0.0, "[s]", nonneg=True)
    noise_px: float = key("num", 0.0, "[px]", nonneg=True)
    dropout: float = key("num", 0.0, "probability", lo=0.0, hi=0.99)
    width_px: int = key("int", 640, lo=8, hi=8192)
    height_px: int = key("int", 480, lo=8, hi=8192)
    center: tuple[float, ...] = key("vec", (0.0, -0.25, 0.0), "[m]", sizes=(3,))
    distance: float = key("num", 1.5, "[m]", pos=True)
    focal_px: float = key("num", 1000.0, "[px]", pos=True)
    lost_s: tuple[tuple[float, float], ...] = key(
        "custom", (), "[[t0, t1], ...] frames exposed in [t0, t1) are lost",
        check=lambda k, v: _windows(k, v))
    nan_s: tuple[tuple[float, float], ...] = key(
        "custom", (), "[[t0, t1], ...] frames exposed in [t0, t1) give NaN centres",
        check=lambda k, v: _windows(k, v))
    reflections: tuple[tuple[float, ...], ...] = key(
        "custom", (), "[[x, y, radius], ...] [m] white discs that are not obstacles",
        check=lambda k, v: _discs(k, v))
    association: str = key("str", "nearest", choices=("nearest", "gated"))
    gate_sigma: float = key("num", 3.0, "Mahalanobis gate", pos=True)
    baseline: float = key("num", 0.0, "[m] > 0: a stereo pair this far apart, which "
                          "triangulates z", nonneg=True)


def _number_rows(k: str, v: Any, size: int, shape: str, unit: str) -> list[tuple[float, ...]]:
    """``v`` as rows of ``size`` finite numbers, or an error naming the list or the row."""
    if not isinstance(v, list | tuple):
        raise ScenarioError(k, f"expected a list of {shape}, got {v!r}")
    for i, w in enumerate(v):
        if not isinstance(w, list | tuple) or len(w) != size or any(
                isinstance(x, bool) or not isinstance(x, int | float) or not finite(x)
                for x in w):
            raise ScenarioError(f"{k}[{i}]", f"expected {shape} in {unit}, got {w!r}")
    return [tuple(float(x) for x in w) for w in v]


def _discs(k: str, v: Any) -> tuple[tuple[float, ...], ...]:
    out = _number_rows(k, v, 3, "[x, y, radius]", "metres")
    for i, (_, _, r) in enumerate(out):
        if not 0 < r <= 10.0:  # as an obstacle's radius
            raise ScenarioError(f"{k}[{i}]", f"the radius must lie in (0, 10] m, got "
                                f"{v[i][2]!r}")
    return tuple(out)


def _windows(k: str, v: Any) -> tuple[tuple[float, float], ...]:
    out = _number_rows(k, v, 2, "[t0, t1]", "seconds")
    for i, (t0, t1) in enumerate(out):
        if not 0 <= t0 < t1:
            raise ScenarioError(f"{k}[{i}]", f"expected 0 <= t0 < t1, got {list(v[i])!r}")
    return tuple((t0, t1) for t0, t1 in out)


def option_table_name(method: str) -> str:
    """The sub-table of ``[controller]`` that holds a method's options."""
    return method.replace("-", "_")


@dataclass(frozen=True, kw_only=True)
class ControllerSection(Section):
    """``[controller]``: the slave controller (5)-(8) and its avoidance method's options."""

    rate_hz: float = key("num", 500.0, "[Hz]", pos=True, lo=1.0, hi=100000.0)
    kp: Gain = key("num_or_vec", 1000.0, "[N/m]", nonneg=True, per="axis")
    kd: Gain = key("num_or_vec", 60.0, "[N s/m]", nonneg=True, per="axis")
    ki: Gain = key("num_or_vec", 50.0, "[N/(m s)]", nonneg=True, per="axis")
    anti_windup: bool = key("bool", True)
    gravity_compensation: bool = key("bool", True)
    joint_damping: Gain = key("num_or_vec", 0.0, "[N m s/rad]", nonneg=True, per="joint")
    avoidance: str = key("str", "none", choices=choices)
    fallback_decay_s: float = key("num", 0.05, "[s] tau_o's decay in a fallback", pos=True)
    estimation: str = key("str", "none", choices=("none", "kalman"))
    estimation_k_sigma: float = key("num", 2.0, "radius + k sigma", nonneg=True)
    estimation_sigma_m: float = key("num", 0.003, "[m]", pos=True, lo=1e-6, hi=10.0)
    estimation_sigma_a: float = key("num", 1.0, "[m/s^2]", pos=True, lo=1e-6, hi=1e4)
    estimation_inflation_max_m: float = key("num", 0.05, "[m]", nonneg=True)
    staleness_s: float = key("num", 0.0, "[s] 0: no limit", nonneg=True)
    stale_behaviour: str = key("str", "hold", choices=("hold", "slow", "stop"))
    stale_slow_factor: float = key("num", 0.25, lo=0.0, hi=1.0)
    stale_catch_up_m_s: float = key("num", 0.05, "[m/s]", pos=True)
    stop_kq: float = key("num", 2.0, "[N m/rad]", nonneg=True)
    stop_kd: float = key("num", 0.2, "[N m s/rad]", nonneg=True)
    stop_blend_s: float = key("num", 0.05, "[s]", pos=True)
    #: The chosen method's options (None for a method without options).
    options: Options | None = None

    @classmethod
    def from_table(cls, table: Any, where: str) -> ControllerSection:
        """Validate ``[controller]`` with the sub-table of its avoidance method."""
        t = as_table(where, table)
        subs = {option_table_name(name): name for name in REGISTRY}
        plain = cls._checked(where, {k: v for k, v in t.items() if k not in subs})
        for sub, name in subs.items():
            if sub in t and name != plain.avoidance:
                raise ScenarioError(f"{where}.{sub}",
                                    f"given but {where}.avoidance is '{plain.avoidance}'")
        table_cls = REGISTRY[plain.avoidance].option_table
        if table_cls is None:
            return plain
        sub = option_table_name(plain.avoidance)
        options = table_cls.from_table(t.get(sub, {}), f"{where}.{sub}")
        return dataclasses.replace(plain, options=options)

    @classmethod
    def _checked(cls, where: str, table: dict[str, Any]) -> ControllerSection:
        specs = cls.specs()
        for k in table:
            if k not in specs:
                valid = sorted([*specs, *(option_table_name(n) for n in REGISTRY)])
                raise ScenarioError(f"{where}.{k}", f"unknown key in [{where}]; valid keys: "
                                    f"{', '.join(valid)}")
        return super().from_table(table, where)

    def to_dict(self) -> dict[str, Any]:
        """The resolved table, the method's options under their sub-table's name."""
        out = super().to_dict()
        options = out.pop("options", None)
        if options is not None:
            out[option_table_name(self.avoidance)] = options
        return out


@dataclass(frozen=True, kw_only=True)
class SimulationConfig(Section):
    """``[simulation]``: the plant's integration."""

    plant_substeps: int = key("int", 4, "RK4 steps per control period", lo=1, hi=1000)


def _section(cls: type[Section]) -> Any:
    """A key whose value is a whole table, checked by ``cls``."""
    return key("custom", check=lambda k, v: cls.from_table(v, k))


_SECTIONS: dict[str, type[Section]] = {
    "robot": RobotConfig, "master": MasterConfig, "mapping": MappingConfig,
    "camera": CameraConfig, "controller": ControllerSection, "simulation": SimulationConfig,
}


@dataclass(frozen=True, kw_only=True)
class ScenarioConfig(Section):
    """A whole scenario file: the top-level keys and one object per section."""

    name: str = key("str", "scenario")
    # At most an hour: the run keeps every control step in memory (about 0.5 GB/h).
    duration: float = key("num", 60.0, "[s]", pos=True, hi=3600.0)
    settle_s: float = key("num", 2.0, "[s] tracking metrics start here", nonneg=True)
    seed: int = key("int", 0, nonneg=True)
    robot: RobotConfig = _section(RobotConfig)
    master: MasterConfig = _section(MasterConfig)
    mapping: MappingConfig = _section(MappingConfig)
    obstacle: tuple[ObstacleConfig, ...] = key("custom", ())
    camera: CameraConfig = _section(CameraConfig)
    controller: ControllerSection = _section(ControllerSection)
    simulation: SimulationConfig = _section(SimulationConfig)

    _refined: ClassVar[tuple[str, ...]] = ("obstacle",)

    @classmethod
    def _refine(cls, values: dict[str, Any], table: dict[str, Any], where: str) -> None:
        for name, sec in _SECTIONS.items():
            if name not in table:
                values[name] = sec.from_table({}, name)
        obs = table.get("obstacle", [])
        if isinstance(obs, dict):
            obs = [obs]
        if not isinstance(obs, list):
            raise ScenarioError("obstacle", "expected [[obstacle]] tables")
        values["obstacle"] = tuple(ObstacleConfig.from_table(o, f"obstacle[{i}]")
                                   for i, o in enumerate(obs))
        if values["settle_s"] >= values["duration"]:
            raise ScenarioError("settle_s", f"must be shorter than duration "
                                f"({values['duration']} s)")

    def to_dict(self) -> dict[str, Any]:
        """The resolved scenario as plain tables (what ``scenario.toml`` holds)."""
        out = super().to_dict()
        out["obstacle"] = [o.to_dict() for o in self.obstacle]
        return out
