"""The slave robot: a Pinocchio model loaded from URDF, and the kinematics of one instant.

A :class:`Robot` owns the Pinocchio ``Model``/``Data``, the collision geometry, the frames
the controller needs (the tip X_s and each link's end point X_s,i of (18)) and the task axes.
:meth:`Robot.kinematics` runs forward kinematics and Jacobians once and returns a
:class:`Kinematics` snapshot that every consumer of that control step shares.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from .exceptions import InvalidFrame, ModelError, ParameterError
from .guards import as_input
from .schema import finite

if TYPE_CHECKING:
    from xml.etree.ElementTree import Element

#: Packaged robots: name -> (urdf file, tip frame, link end frames, task axes).
PACKAGED = {
    "planar3r": (
        "planar3r.urdf",
        "tip",
        ("link1_end", "link2_end", "link3_end"),
        (0, 1),
    ),
}

#: Defaults for example-robot-data arms: name -> (tip frame, joints to lock).
ERD_DEFAULTS = {
    "panda": ("panda_hand_tcp", ("panda_finger_joint1", "panda_finger_joint2")),
}


def urdf_dir() -> Path:
    """Directory of the packaged URDF files (installed wheel or source checkout)."""
    installed = resources.files("wholearm") / "urdf"
    if installed.is_dir():
        return Path(str(installed))
    source = Path(__file__).resolve().parent.parent / "urdf"
    if source.is_dir():
        return source
    raise ModelError("packaged URDF directory not found; reinstall wholearm")


def robot_choices() -> list[str]:
    """Names accepted by :func:`load_robot` besides a path."""
    return sorted(PACKAGED) + ["erd:<name> (example-robot-data)", "<path>.urdf"]


class Kinematics:
    """Kinematic quantities of one instant, computed once and shared.

    Attributes:
        q: joint positions ``(n,)`` [rad].
        v: joint velocities ``(n,)`` [rad/s].
        x: tip position on the task axes ``(m,)`` [m].
        xd: tip velocity ``J v`` on the task axes ``(m,)`` [m/s].
        J: tip Jacobian on the task axes ``(m, n)``.
        J6: the tip frame's full Jacobian ``(6, n)`` (LOCAL_WORLD_ALIGNED: rows 0-2 are the
            tip point's velocity Jacobian, rows 3-5 the angular one).
        p: tip position in the world ``(3,)`` [m].

    ``link_ends`` (X_s,i of (18), ``(L, 3)`` [m]) and ``link_starts`` (each link's joint
    origin) are read from the robot's data on first use: valid until the robot's next
    :meth:`Robot.kinematics` call, that is, within the control step.
    """

    __slots__ = ("q", "v", "x", "xd", "J", "J6", "p", "_robot", "_ends", "_starts")

    def __init__(self, q: np.ndarray, v: np.ndarray, x: np.ndarray, xd: np.ndarray,
                 J: np.ndarray, robot: Robot | None = None, J6: np.ndarray | None = None,
                 p: np.ndarray | None = None):
        self.q, self.v, self.x, self.xd, self.J = q, v, x, xd, J
        self.J6, self.p = J6, p
        self._robot = robot
        self._ends: np.ndarray | None = None
        self._starts: np.ndarray | None = None

    @property
    def link_ends(self) -> np.ndarray:
        """End point of each link in the world ``(L, 3)`` [m]."""
        if self._ends is None:
            assert self._robot is not None, "a Kinematics made by Robot.kinematics"
            d = self._robot.data
            self._ends = np.array([d.oMf[i].translation for i in self._robot.link_ids])
        return self._ends

    @property
    def link_starts(self) -> np.ndarray:
        """Start point (joint origin) of each link ``(L, 3)`` [m]."""
        if self._starts is None:
            assert self._robot is not None, "a Kinematics made by Robot.kinematics"
            d = self._robot.data
            self._starts = np.array([d.oMi[j].translation for j in self._robot.link_joint])
        return self._starts


@dataclass
class Robot:
    """A fixed-base arm ready for simulation and control.

    Build it with :func:`load_robot`.
    """

    name: str
    model: pin.Model
    collision_model: pin.GeometryModel
    visual_model: pin.GeometryModel
    urdf_path: str | None
    package_dirs: list[str]
    tip_frame: str
    link_frames: tuple[str, ...]
    task_axes: tuple[int, ...]
    link_width: float = 0.025  # [m] in-plane width used for segment clearances
    data: pin.Data = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.data = self.model.createData()
        names = [f.name for f in self.model.frames]
        for fname in (self.tip_frame, *self.link_frames):
            if not self.model.existFrame(fname):
                raise InvalidFrame(fname, names)
        self.tip_id = self.model.getFrameId(self.tip_frame)
        self.link_ids = [self.model.getFrameId(f) for f in self.link_frames]
        # Start of link i: the joint frame that carries it; link i spans joint i .. end i.
        # A joint's own frame (the default ends: joint j + 1's frame ends link j) is on the
        # joint it names, but it ends the link before: that link is carried by its parent
        # (read as the frame's own joint, the first link went unchecked and the last twice).
        self.link_joint = []
        for f, i in zip(self.link_frames, self.link_ids, strict=True):
            fr = self.model.frames[i]
            j = fr.parentJoint
            if fr.type == pin.FrameType.JOINT and self.model.names[j] == fr.name:
                j = self.model.parents[j]
            if j == 0:
                raise ModelError(f"robot '{self.name}': link frame '{f}' is on the fixed base "
                                 "(the first joint's own frame ends no moving link)")
            self.link_joint.append(j)
        ax = list(self.task_axes)
        # Rows of the task axes: a slice when contiguous (a view, no copy) else an index list.
        self._rows = slice(ax[0], ax[-1] + 1) if ax == list(range(ax[0], ax[-1] + 1)) else ax
        lim = np.asarray(self.model.effortLimit, dtype=float)
        if not np.all(np.isfinite(lim)) or np.any(lim <= 0):
            raise ModelError(
                f"robot '{self.name}': every joint needs a positive finite effort limit, "
                f"got {lim.tolist()}"
            )

    # -- sizes and limits ---------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of joints."""
        return self.model.nv

    @property
    def m(self) -> int:
        """Task dimension."""
        return len(self.task_axes)

    @property
    def effort_limit(self) -> np.ndarray:
        """Joint torque limits ``(n,)`` [N m]."""
        return np.asarray(self.model.effortLimit, dtype=float).copy()

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits ``(n,)`` [rad]."""
        return np.asarray(self.model.lowerPositionLimit, dtype=float).copy()

    @property
    def upper(self) -> np.ndarray:
        """Upper joint limits ``(n,)`` [rad]."""
        return np.asarray(self.model.upperPositionLimit, dtype=float).copy()

    @property
    def damping(self) -> np.ndarray:
        """Viscous friction coefficients F of (1) ``(n,)`` [N m s/rad]."""
        return np.asarray(self.model.damping, dtype=float).copy()

    @property
    def reach(self) -> float:
        """Sum of the link lengths from the base to the tip at q = 0 [m] (upper bound on reach)."""
        data = self.model.createData()
        q0 = pin.neutral(self.model)
        pin.framesForwardKinematics(self.model, data, q0)
        pts = [data.oMi[1].translation] + [data.oMf[i].translation for i in self.link_ids]
        return float(sum(np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:], strict=True)))

    # -- kinematics ---------------------------------------------------------------------
    def _posture(self, q: ArrayLike) -> np.ndarray:
        """q as ``n`` finite floats (a list is taken; Pinocchio's own errors are C++'s)."""
        q = as_input(q, (self.n,), "q")
        if not np.all(np.isfinite(q)):
            raise ParameterError(f"q must be finite, got {q!r}", parameter="q")
        return q

    def kinematics(self, q: np.ndarray, v: np.ndarray) -> Kinematics:
        """Forward kinematics, frame placements and Jacobians at (q, v): once per step.

        q and v are used as given: a NaN in them gives NaN kinematics, as the hot loop's
        call is not checked twice (the controller screens its measurements first,
        :mod:`wholearm.guards`; :meth:`tip_position` refuses one).

        Raises:
            ParameterError: q or v not of shape ``(n,)``, or not real numbers.
        """
        q, v = as_input(q, (self.n,), "q"), as_input(v, (self.n,), "v")
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        J6 = pin.getFrameJacobian(model, data, self.tip_id, pin.LOCAL_WORLD_ALIGNED)
        J = J6[self._rows]
        p = data.oMf[self.tip_id].translation
        return Kinematics(q, v, p[self._rows], J @ v, J, self, J6, p)

    def tip_position(self, q: np.ndarray) -> np.ndarray:
        """Tip position on the task axes (2) ``(m,)`` [m].

        Raises:
            ParameterError: q not ``n`` finite numbers.
        """
        q = self._posture(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tip_id].translation[list(self.task_axes)].copy()

    @property
    def task_rows(self) -> slice | list[int]:
        """The rows of the task axes in a 6-row frame Jacobian or a 3-vector: a slice when
        they are contiguous (indexing with it gives a view), else the index list."""
        return self._rows

    def link_geometry_ids(self) -> list[list[int]]:
        """Collision objects of each link: those attached to the joint that carries it."""
        geoms = self.collision_model.geometryObjects
        return [[k for k, g in enumerate(geoms) if g.parentJoint == j] for j in self.link_joint]

    def link_points(self, q: np.ndarray) -> np.ndarray:
        """Base, then each link's end point, in the world ``(L + 1, 3)`` [m].

        Raises:
            ParameterError: q not ``n`` finite numbers.
        """
        q = self._posture(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        starts = [self.data.oMi[self.link_joint[0]].translation]
        return np.array(starts + [self.data.oMf[i].translation for i in self.link_ids])


def _as_vector(value: ArrayLike, n: int, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ParameterError(f"{what} must be a finite scalar or {n} values, got {value!r}"
                             [:300], parameter=what) from None
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ParameterError(f"{what} must be a finite scalar or {n} values, got {value!r}",
                             parameter=what)
    return arr


def load_robot(
    spec: str = "planar3r",
    *,
    gravity: ArrayLike = (0.0, -9.81, 0.0),
    armature: ArrayLike = 0.0,
    tip_frame: str | None = None,
    link_frames: tuple[str, ...] | list[str] | None = None,
    task_axes: tuple[int, ...] | list[int] | None = None,
) -> Robot:
    """Load a slave robot.

    Args:
        spec: a packaged name (``"planar3r"``), a path to a ``.urdf`` file, or
            ``"erd:<name>"`` for an example-robot-data robot (``"erd:panda"``).
        gravity: gravity vector in the world [m/s^2] (paper note 4: not stated by the paper).
        armature: joint-side rotor inertia, scalar or per joint [kg m^2] (paper note 5).
        tip_frame: frame whose origin is the end effector X_s.
        link_frames: frames at the end of each link, X_s,i of (18).
        task_axes: world axes of the task space (``(0, 1)`` for a planar arm).

    Raises:
        ModelError: unknown name, missing or malformed URDF, unsupported joints.
        InvalidFrame: a frame that does not exist.
    """
    if not isinstance(spec, str) or not spec:
        raise ModelError(f"robot model must be a string; choices: {', '.join(robot_choices())}")
    locked: tuple[str, ...] = ()
    path: str | None
    axes0: tuple[int, ...]
    if spec in PACKAGED:
        fname, tip0, links0, axes0 = PACKAGED[spec]
        path = str(urdf_dir() / fname)
        name = spec
        model, cmodel, vmodel, printed = _build_from_urdf(path, [str(urdf_dir())])
        pkg_dirs = [str(urdf_dir())]
    elif spec.startswith("erd:"):
        name = spec[4:]
        try:
            import example_robot_data as erd
        except ImportError as exc:  # pragma: no cover - a core dependency
            raise ModelError("example-robot-data-loaders is not installed") from exc
        try:
            wrapper = erd.load(name)
        except Exception as exc:
            raise ModelError(f"unknown example-robot-data robot '{name}': {exc}") from None
        model, cmodel, vmodel = wrapper.model, wrapper.collision_model, wrapper.visual_model
        printed = []
        path = getattr(wrapper, "urdf", None)
        pkg_dirs = []
        tip0, locked = ERD_DEFAULTS.get(name, (model.frames[len(model.frames) - 1].name, ()))
        links0 = None
        axes0 = (0, 1, 2)
    elif spec.endswith(".urdf") or os.path.sep in spec:
        path = spec
        if not os.path.isfile(path):
            raise ModelError(f"URDF file not found: {path}")
        name = Path(path).stem
        pkg_dirs = [str(Path(path).resolve().parent)]
        model, cmodel, vmodel, printed = _build_from_urdf(path, pkg_dirs)
        tip0 = model.frames[len(model.frames) - 1].name
        links0 = None
        axes0 = (0, 1, 2)
    else:
        raise ModelError(
            f"unknown robot '{spec}'; choices: {', '.join(robot_choices())}"
        )
    if locked:
        ids = [model.getJointId(j) for j in locked if model.existJointName(j)]
        q0 = pin.neutral(model)
        model, (cmodel, vmodel) = pin.buildReducedModel(model, [cmodel, vmodel], ids, q0)
    if model.nq != model.nv:
        raise ModelError(
            f"robot '{name}' has joints with nq != nv (continuous or free joints); "
            "only revolute and prismatic joints are supported"
        )
    if model.nv < 1:
        raise ModelError(f"robot '{name}' has no actuated joint")
    if tip_frame is not None and not isinstance(tip_frame, str):
        raise ParameterError(f"tip_frame must be a frame name (a string), got {tip_frame!r}",
                             parameter="tip_frame")
    tip = tip_frame or tip0
    if links0 is None:
        # End of link j = origin of joint j + 1; the last link ends at the tip.
        links0 = tuple(model.names[j] for j in range(2, model.njoints)) + (tip,)
    if isinstance(link_frames, str):  # one frame, not its letters
        link_frames = (link_frames,)
    if link_frames is not None and not isinstance(link_frames, list | tuple):
        raise ParameterError(f"link_frames must be a list of frame names, got "
                             f"{link_frames!r}", parameter="link_frames")
    links = tuple(link_frames) if link_frames else links0
    if not all(isinstance(f, str) for f in links):
        raise ParameterError(f"link_frames must be frame names (strings), got {link_frames!r}",
                             parameter="link_frames")
    if len(set(links)) != len(links):
        raise ParameterError(f"link_frames must be distinct frames, got {list(links)!r}",
                             parameter="link_frames")
    axes = _task_axes(task_axes if task_axes is not None else axes0)
    try:
        g = np.asarray(gravity, dtype=float)
    except (TypeError, ValueError, OverflowError):
        g = np.full(0, np.nan)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ParameterError(f"gravity must be 3 finite values, got {gravity!r}",
                             parameter="gravity")
    model.gravity.linear = g
    arm = _as_vector(armature, model.nv, "armature")
    if np.any(arm < 0):
        raise ParameterError(f"armature must be non-negative, got {armature!r}",
                             parameter="armature")
    model.armature = arm
    try:
        if path and os.path.isfile(path):  # the joints and links as written, before any merge
            _check_urdf_file(path, name, model)
        else:
            _check_physics(model, name)
    except ModelError as exc:  # what the parser said (a mass "abc") goes into the one line
        reason = _parser_reason(printed)
        raise ModelError(f"{exc} (the URDF parser: {reason})" if reason else str(exc)) \
            from None
    if printed:  # a model that loads and passes: what the parser said (warnings) is shown
        sys.stderr.write("\n".join(printed) + "\n")
    return Robot(
        name=name,
        model=model,
        collision_model=cmodel,
        visual_model=vmodel,
        urdf_path=path,
        package_dirs=pkg_dirs,
        tip_frame=tip,
        link_frames=links,
        task_axes=axes,
    )


def carried_by(model: pin.Model, j: int) -> str:
    """What joint ``j`` of ``model`` carries, for a message: "link 'link2' (joint 'joint2')",
    the first URDF link it moves (links on fixed joints are merged into it)."""
    bodies = [f.name for f in model.frames
              if f.parentJoint == j and f.type == pin.FrameType.BODY]
    return f"link '{bodies[0]}' (joint '{model.names[j]}')" if bodies \
        else f"joint '{model.names[j]}'"


def _check_urdf_file(path: str, name: str, model: pin.Model) -> None:
    """Refuse what the URDF itself says and Pinocchio's model no longer shows: a link of
    negative or non-finite mass, or whose rotational inertia is not positive semi-definite
    (Pinocchio merges a link on a fixed joint into its parent's body, where a negative mass
    can hide in a positive sum; :func:`_check_physics` sees only the sums); a moving joint
    with a zero axis, or a negative damping (:func:`_joint_refusal`); a file
    that is not well-formed XML, which Pinocchio's lenient parser may still load. Between
    the joints and the links, :func:`_check_physics` checks the model built from the file,
    so that a moving link's fault is named with its joint.

    Raises:
        ModelError: naming the link or the joint.
    """
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, UnicodeDecodeError, ValueError) as exc:
        # Pinocchio's parser is lenient (junk after </robot>, undeclared Latin-1 bytes)
        raise ModelError(f"robot '{name}': {path} is not well-formed XML ({exc})") from None
    for joint in root.iter("joint"):
        why = _joint_refusal(joint)
        if why:
            raise ModelError(f"robot '{name}': the joint '{joint.get('name')}' {why}")
    _check_physics(model, name)
    for link in root.iter("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        m = inertial.find("mass")
        try:
            mass = float(m.get("value", "0")) if m is not None else 0.0
        except ValueError:
            mass = math.nan
        i = inertial.find("inertia")
        try:  # the URDF's six entries of the symmetric 3 x 3 inertia, absent ones 0
            v = [float(i.get(k, "0")) if i is not None else 0.0
                 for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")]
        except ValueError:
            v = [math.nan] * 6
        inertia = np.array([[v[0], v[1], v[2]], [v[1], v[3], v[4]], [v[2], v[4], v[5]]])
        why = _body_refusal(mass, inertia)
        if why:
            raise ModelError(f"robot '{name}': the link '{link.get('name')}' {why}")
    for link in root.iter("link"):
        for col in link.findall("collision"):
            why = _shape_refusal(col.find("geometry"))
            if why:
                raise ModelError(f"robot '{name}': a collision shape of the link "
                                 f"'{link.get('name')}' {why}")


#: The dimensions of each URDF primitive: (attribute, how many numbers).
_SHAPES = {"box": (("size", 3),), "cylinder": (("radius", 1), ("length", 1)),
           "sphere": (("radius", 1),), "capsule": (("radius", 1), ("length", 1))}


def _shape_refusal(geometry: Element | None) -> str:
    """Why a ``<collision>``'s primitive shape is impossible (a dimension that is not a
    positive finite number: the parser drops a NaN box with a message and keeps a negative
    one, and either gives the clearances of another arm), or ""."""
    if geometry is None:
        return ""
    for shape in geometry:
        for attr, count in _SHAPES.get(shape.tag, ()):
            text = shape.get(attr)
            if text is None:
                continue
            try:
                vals = [float(x) for x in text.split()]
            except ValueError:
                vals = []
            if len(vals) != count or not all(finite(x) and x > 0 for x in vals):
                return (f"has a {shape.tag} {attr} of \"{text}\": expected {count} positive "
                        "finite number" + ("s" if count > 1 else ""))
    return ""


def _joint_refusal(joint: Element) -> str:
    """Why a URDF ``<joint>`` element is impossible (a moving joint about or along a zero
    axis, which Pinocchio loads as a joint that moves nothing; a negative damping, which
    feeds energy in), or ""."""
    if joint.get("type") in ("revolute", "continuous", "prismatic"):
        axis = joint.find("axis")
        if axis is not None:
            try:
                xyz = [float(a) for a in axis.get("xyz", "1 0 0").split()]
            except ValueError:
                xyz = [math.nan]
            if len(xyz) == 3 and all(finite(a) for a in xyz) and not any(xyz):
                return "has a zero axis (xyz = \"0 0 0\"): it would move nothing"
    dyn = joint.find("dynamics")
    if dyn is not None:
        try:
            val = float(dyn.get("damping", "0"))
        except ValueError:
            val = 0.0  # Pinocchio's own parser reports it
        if val < 0:
            return f"has a negative damping ({val:g}): it would feed energy into the arm"
    return ""


def _body_refusal(mass: float, inertia: np.ndarray) -> str:
    """Why a body's mass [kg] and rotational inertia ``(3, 3)`` [kg m^2] are impossible
    (negative or non-finite mass, inertia not positive semi-definite), or ""."""
    if not finite(mass) or mass < 0:
        return f"has mass {mass:g} kg; a mass must be finite and >= 0"
    eig = np.linalg.eigvalsh(inertia) if np.all(np.isfinite(inertia)) else np.full(3, math.nan)
    if not np.all(eig >= -1e-12 * max(1.0, float(np.max(np.abs(eig))))):  # NaN: refused
        return (f"has a rotational inertia that is not positive semi-definite (eigenvalues "
                f"{', '.join(f'{e:.3g}' for e in eig)} kg m^2)")
    return ""


def _check_physics(model: pin.Model, name: str) -> None:
    """Refuse physical values of a model that no arm has, before any run integrates them.

    Raises:
        ModelError: a moving body of negative or non-finite mass, or whose rotational
            inertia is not positive semi-definite; a joint whose lower position limit is
            above its upper one; a joint-space mass matrix (armature included) that is not
            positive definite, where the forward dynamics (ABA) would divide by zero: a
            joint that moves no mass or inertia. A massless link whose joint moves
            massive links beyond it is not refused.
    """
    for j in range(1, model.njoints):  # 0 is the universe: it does not move
        body = model.inertias[j]
        why = _body_refusal(float(body.mass), np.asarray(body.inertia, dtype=float))
        if why:
            raise ModelError(f"robot '{name}': the {carried_by(model, j)} {why}")
    lo, hi = np.asarray(model.lowerPositionLimit), np.asarray(model.upperPositionLimit)
    for j in range(1, model.njoints):
        i, nq = model.joints[j].idx_q, model.joints[j].nq
        if np.any(lo[i:i + nq] > hi[i:i + nq]):
            raise ModelError(f"robot '{name}': joint '{model.names[j]}' has its lower limit "
                             f"{lo[i]:g} above its upper limit {hi[i]:g}")
    q = np.clip(pin.neutral(model), lo, hi)  # a sample posture inside the limits
    M = pin.crba(model, model.createData(), q)
    M = 0.5 * (M + M.T)  # crba fills the upper triangle
    if not np.all(np.isfinite(M)):
        raise ModelError(f"robot '{name}': the joint-space mass matrix is not finite; check "
                         "the links' masses and inertias")
    ev, vec = np.linalg.eigh(M)
    if not ev[0] > 1e-9 * ev[-1]:
        k = int(np.argmax(np.abs(vec[:, 0])))  # the joint that moves least
        j = next(j for j in range(1, model.njoints) if model.joints[j].idx_v <= k
                 < model.joints[j].idx_v + model.joints[j].nv)
        raise ModelError(f"robot '{name}': the joint-space mass matrix (armature included) is "
                         f"singular: joint '{model.names[j]}' moves no mass or inertia; give "
                         "the links it carries a mass and an inertia, or the joint an armature")


def _task_axes(value: Any) -> tuple[int, ...]:
    """``task_axes`` as a tuple of distinct world axes among 0, 1, 2.

    Raises:
        ParameterError: anything else (a name, a fraction, a repeated axis, none).
    """
    items = [] if isinstance(value, str) or not np.iterable(value) else list(value)
    if not items or len(set(items)) != len(items) or not all(
            isinstance(a, int | np.integer) and not isinstance(a, bool) and a in (0, 1, 2)
            for a in items):
        raise ParameterError(f"task_axes must be distinct values among 0, 1, 2; got {value!r}",
                             parameter="task_axes")
    return tuple(int(a) for a in items)


@contextlib.contextmanager
def _c_stderr() -> Iterator[list[str]]:
    """Capture what C and C++ code write to file descriptor 2 inside the block (urdfdom
    prints its parse errors there, not into the exception); the list gets its lines."""
    lines: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with tempfile.TemporaryFile() as tmp:
            os.dup2(tmp.fileno(), 2)
            try:
                yield lines
            finally:
                os.dup2(saved, 2)
                tmp.seek(0)
                lines += tmp.read().decode("utf-8", "replace").splitlines()
    finally:
        os.close(saved)


_TINYXML = re.compile(r"Error=(\w+) ErrorID=\d+ \(0x[0-9a-fA-F]+\) Line number=(\d+)"
                      r"(?:: XMLElement name=(\S+))?")


def _parser_reason(lines: list[str]) -> str:
    """The parse errors urdfdom printed, as one line ("" if none): its ``Error:`` lines
    without their source locations, a tinyxml2 error as "KIND at line N, element E"."""
    reasons = []
    for line in lines:
        text = line.strip()
        if not text.startswith("Error:"):
            continue
        text = text[len("Error:"):].strip()
        m = _TINYXML.search(text)
        if m:
            text = m[1] + (f" at line {m[2]}" if m[2] != "0" else "") \
                + (f", element {m[3]}" if m[3] else "")
        if text and text not in reasons:
            reasons.append(text)
    return "; ".join(reasons)


def _build_from_urdf(path: str, package_dirs: list[str]) -> tuple[Any, Any, Any, list[str]]:
    """Pinocchio's model, collision and visual models of a URDF, and the lines its parser
    printed (shown by :func:`load_robot` only once the model passes its checks).

    Raises:
        ModelError: the URDF does not load, with the parser's reason.
    """
    with _c_stderr() as printed:
        try:
            model = pin.buildModelFromUrdf(path)
            cmodel = pin.buildGeomFromUrdf(model, path, pin.COLLISION,
                                           package_dirs=package_dirs)
            vmodel = pin.buildGeomFromUrdf(model, path, pin.VISUAL, package_dirs=package_dirs)
            failure = None
        except Exception as exc:  # Pinocchio raises ValueError/RuntimeError on bad XML
            failure = exc
    if failure is None:
        return model, cmodel, vmodel, printed
    msg = str(failure).strip().splitlines()[0] if str(failure).strip() \
        else type(failure).__name__
    reason = _parser_reason(printed)
    raise ModelError(f"cannot load URDF '{path}': {reason or msg}")
