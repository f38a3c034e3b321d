"""The scene of a run folder: the arm, the obstacles, the master's target and the trails.

The run plays as a MeshCat animation: the slave arm from its URDF visual geometry (blue
links), each obstacle as a red sphere of its radius at its true position with a small yellow
marker at its measured position, the master's target ``x_master`` as a green point with its
trail, the slave tip's trail (orange) and, when a ghost run is given, that run's arm as a
translucent grey ghost.

A planar arm is seen face-on (camera on +z, x to the right, y up) and the view is fitted to
what the run shows. The scene's commands go to a live MeshCat server (:meth:`Replay.show`,
:mod:`wholearm.viz.server`) or into a self-contained page (:meth:`Replay.to_html`,
:mod:`wholearm.viz.html`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from ..exceptions import ParameterError, WholearmError
from ..io import check_arrays, read_run, run_robot
from ..schema import finite
from . import html
from ._common import (
    ARM_RGBA,
    BACKGROUND,
    BASE_RGBA,
    FIT_ASPECT,
    FOV_DEG,
    GHOST_DEPTH,
    GHOST_RGBA,
    GRID_RGBA,
    MASTER_RGBA,
    MAX_FRAMES,
    MEASURED_RGBA,
    OBSTACLE_RGBA,
    ROOT,
    TIP_TRAIL_RGBA,
    TRAIL_PIECES,
    hex_color,
    require_meshcat,
)
from .server import Server

#: A colour, RGBA in [0, 1].
RGBA = tuple[float, float, float, float]


def _nearest(t: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the sample of ``t`` nearest to each of ``times``."""
    i = np.clip(np.searchsorted(t, times), 1, len(t) - 1)
    left = times - t[i - 1] < t[i] - times
    return np.where(left, i - 1, i)


def _number(value: Any) -> float:
    """``value`` as a float; NaN (refused by the caller's range check) for a non-number."""
    if isinstance(value, bool):
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


class _Recorder:
    """A MeshCat window that keeps the commands instead of sending them."""

    def __init__(self) -> None:
        self.commands: list[Any] = []

    def send(self, command: Any) -> None:
        self.commands.append(command)


class Replay:
    """The animation of one run folder, ready for a MeshCat viewer or a static page.

    Args:
        run_dir: a run folder (``scenario.toml``, ``run.npz``, ``metrics.json``).
        ghost: a run folder of the same robot whose arm is drawn as a translucent ghost
            (for a run of ``wholearm reproduce-paper``, :func:`wholearm.paper.ghost_run`
            names the run without the obstacle), or ``None`` for none.
        speed: playback speed factor (2 plays a 60 s run in 30 s).
        start: first run time shown [s] (default: the run's start).
        end: last run time shown [s] (default: the run's end).
        fps: animation frames per second of playback; the run is subsampled to it.

    Raises:
        RunFolderError: ``run_dir`` or ``ghost`` is not a readable run folder.
        ScenarioError: the run's scenario names an unknown robot or an invalid one.
        ParameterError: a run_dir or ghost that is not a path, a start or end that is not
            a finite time, an empty time range, a speed or fps that is not positive, or too
            many frames.
        WholearmError: a ghost run of another robot, or MeshCat missing (the message
            names the extra ``viz``).

    """

    def __init__(self, run_dir: str | Path, *, ghost: str | Path | None = None,
                 speed: float = 1.0, start: float | None = None, end: float | None = None,
                 fps: float = 30.0):
        require_meshcat()
        for name, d in (("run_dir", run_dir), ("ghost", ghost)):
            if not isinstance(d, str | os.PathLike) and not (name == "ghost" and d is None):
                raise ParameterError(f"{name} must be the path of a run folder, got {d!r}",
                                     parameter=name)
        self.run_dir = Path(run_dir)
        self.scenario, self.arrays, self.metrics = read_run(self.run_dir)
        self.robot = run_robot(self.run_dir, self.scenario)
        check_arrays(self.run_dir, self.arrays, self.robot)
        self.speed, self.fps = self._positive("speed", speed), self._positive("fps", fps)
        self.times, self.index = self._frames(start, end)
        self.ghost_dir = None if ghost is None else Path(ghost)
        self.ghost_q: np.ndarray | None = None
        if self.ghost_dir is not None:
            _, ga, _ = read_run(self.ghost_dir)
            if ga["q"].shape[1] != self.robot.n:
                raise WholearmError(f"ghost run {self.ghost_dir} has another robot")
            self.ghost_q = ga["q"][_nearest(ga["t"], self.times)]
        axes = tuple(self.robot.task_axes)
        self.planar = len(axes) == 2 and set(axes) == {0, 1}
        self.center, self.distance = self._fit()
        self._built: tuple[list[Any], Any] | None = None  # (scene commands, animation)
        self._server: Server | None = None

    # -- set-up ---------------------------------------------------------------------------
    @staticmethod
    def _positive(name: str, value: float) -> float:
        v = _number(value)
        if not (finite(v) and v > 0):
            raise ParameterError(f"{name} must be a positive number, got {value!r}")
        return v

    def _frames(self, start: float | None, end: float | None) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(self.arrays["t"], dtype=float)
        if t.ndim != 1 or len(t) < 2:
            raise WholearmError(f"{self.run_dir}: the run has fewer than two samples")
        t0, t1 = float(t[0]), float(t[-1])
        for name, value in (("start", start), ("end", end)):
            if value is not None and not finite(_number(value)):
                raise ParameterError(f"{name} must be a finite time [s], got {value!r}",
                                     parameter=name)
        a = t0 if start is None else _number(start)
        b = t1 if end is None else _number(end)
        if not (finite(a) and finite(b)) or a >= b or a >= t1 or b <= t0:
            raise ParameterError(
                f"empty time range: start {a:g} s, end {b:g} s; the run spans {t0:g} .. {t1:g} s"
            )
        a, b = max(a, t0), min(b, t1)
        step = self.speed / self.fps  # run seconds per frame
        n = int(math.floor((b - a) / step + 1e-9)) + 1
        if n > MAX_FRAMES:
            raise ParameterError(
                f"{n} animation frames is too many (at most {MAX_FRAMES}); lower --fps, "
                "raise --speed or shorten the time range"
            )
        times = a + step * np.arange(n)
        return times, _nearest(t, times)

    def _to3(self, x: np.ndarray) -> np.ndarray:
        """Task-space points ``(N, m)`` to world points ``(N, 3)`` (0 off the task axes)."""
        out = np.zeros((len(x), 3))
        out[:, list(self.robot.task_axes)] = x
        return out

    def _obstacles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, k = self.arrays, self.index
        radius = np.asarray(a.get("obstacle_radius", np.zeros(0)), dtype=float).reshape(-1)
        K = radius.size
        true = np.asarray(a.get("obstacle_true", np.zeros((len(a["t"]), K, 3))), float)[k]
        meas = np.asarray(a.get("obstacle_measured", np.full((len(a["t"]), K, 3), np.nan)),
                          float)[k]
        return true.reshape(len(k), K, 3), meas.reshape(len(k), K, 3), radius

    def _fit(self) -> tuple[np.ndarray, float]:
        """Centre of what the run shows and the camera distance that frames it."""
        pts = [np.zeros((1, 3))]
        sub = np.unique(np.linspace(0, len(self.index) - 1, min(len(self.index), 300))
                        .astype(int))
        for q in self.arrays["q"][self.index[sub]]:
            pts.append(self.robot.link_points(q))
        if self.ghost_q is not None:
            for q in self.ghost_q[sub]:
                pts.append(self.robot.link_points(q))
        pts.append(self._to3(self.arrays["x_master"][self.index]))
        pts.append(self._to3(self.arrays["x_slave"][self.index]))
        true, _, radius = self._obstacles()
        seg = self._segments(len(radius))
        for j, r in enumerate(radius):
            c = true[:, j, :]
            ext = r + float(np.linalg.norm(seg[j]))
            pts += [c - ext, c + ext]
        P = np.vstack(pts)
        P = P[np.all(np.isfinite(P), axis=1)]
        lo, hi = P.min(axis=0), P.max(axis=0)
        center = 0.5 * (lo + hi)
        half = 0.5 * (hi - lo) + 0.03  # the links' width beyond their centre lines
        half *= 1.08
        tan = math.tan(math.radians(FOV_DEG) / 2)
        if self.planar:
            center[2] = 0.0
            d = max(half[1], half[0] / FIT_ASPECT) / tan
        else:
            d = float(np.linalg.norm(half)) / math.sin(math.radians(FOV_DEG) / 2)
        return center, float(d)

    # -- the scene ------------------------------------------------------------------------
    def _camera_position(self) -> list[float]:
        """Camera position in MeshCat's y-up camera frame (world (a, b, c) -> (a, c, -b))."""
        if self.planar:
            return [0.0, self.distance, 0.0]
        w = np.array([1.0, -1.3, 0.8])
        w = self.distance * w / np.linalg.norm(w)
        return [float(w[0]), float(w[2]), float(-w[1])]

    def _build(self) -> tuple[list[Any], Any]:
        """Record the scene's commands and build its animation (once)."""
        if self._built is not None:
            return self._built
        mc = require_meshcat()
        g, tf = mc.geometry, mc.transformations
        rec = _Recorder()
        vis = mc.Visualizer(window=rec)
        root = vis[ROOT]
        # World: background, MeshCat's own grid and axes off, our root centred on the run.
        vis["/Background"].set_property("top_color", list(BACKGROUND[0]))
        vis["/Background"].set_property("bottom_color", list(BACKGROUND[1]))
        vis["/Grid"].set_property("visible", False)
        vis["/Axes"].set_property("visible", False)
        vis["/Cameras/default/rotated"].set_object(g.PerspectiveCamera(
            fov=FOV_DEG, aspect=FIT_ASPECT, near=self.distance / 20, far=self.distance * 20))
        vis["/Cameras/default/rotated/<object>"].set_property(
            "position", self._camera_position())
        root.set_transform(tf.translation_matrix(-self.center))
        self._grid(root["grid"], g)

        anim = mc.animation.Animation(default_framerate=self.fps)
        self._arm(vis, f"{ROOT}/slave", self.arrays["q"][self.index], ARM_RGBA, anim)
        if self.ghost_q is not None:
            if self.planar:
                root["ghost"].set_transform(tf.translation_matrix([0, 0, -GHOST_DEPTH]))
            self._arm(vis, f"{ROOT}/ghost/arm", self.ghost_q, GHOST_RGBA, anim)
        self._obstacle_nodes(root, g, tf, anim)
        xm = self._to3(self.arrays["x_master"][self.index])
        marker = g.MeshPhongMaterial(color=hex_color(MASTER_RGBA), depthTest=False,
                                     transparent=True)
        root["master/target"].set_object(g.Sphere(0.005), marker)
        self._track(anim, root["master/target"], "position", "vector3", xm.tolist())
        self._trail(root["master/trail"], g, anim, "x_master", MASTER_RGBA)
        self._trail(root["tip/trail"], g, anim, "x_slave", TIP_TRAIL_RGBA)
        self._built = (rec.commands, anim)
        return self._built

    def _grid(self, node: Any, g: Any, spacing: float = 0.1) -> None:
        """A light grid of ``spacing`` in the task plane (or the floor), behind the scene."""
        half = self.distance * math.tan(math.radians(FOV_DEG) / 2) * np.array(
            [FIT_ASPECT * 1.6, 1.6])
        c = self.center
        xs = np.arange(math.floor((c[0] - half[0]) / spacing),
                       math.ceil((c[0] + half[0]) / spacing) + 1) * spacing
        ys = np.arange(math.floor((c[1] - half[1]) / spacing),
                       math.ceil((c[1] + half[1]) / spacing) + 1) * spacing
        z = -0.05 if self.planar else 0.0
        seg = []
        for x in xs:
            seg += [[x, ys[0], z], [x, ys[-1], z]]
        for y in ys:
            seg += [[xs[0], y, z], [xs[-1], y, z]]
        P = np.array(seg, dtype=np.float32).T
        node.set_object(g.LineSegments(g.PointsGeometry(P),
                                       g.LineBasicMaterial(color=hex_color(GRID_RGBA))))

    def _arm(self, vis: Any, prefix: str, Q: np.ndarray, rgba: RGBA, anim: Any) -> list[str]:
        """Load the visual geometry under ``prefix`` and animate it along ``Q``."""
        import pinocchio as pin
        from pinocchio.visualize import MeshcatVisualizer

        robot = self.robot
        model, vmodel = robot.model, robot.visual_model
        pv = MeshcatVisualizer(model, robot.collision_model, vmodel)
        pv.viewer = vis
        pv.viewerRootNodeName = prefix
        pv.viewerVisualGroupName = prefix
        data, vdata = model.createData(), pin.GeometryData(vmodel)
        names = []
        for go in vmodel.geometryObjects:
            color = BASE_RGBA if go.parentJoint == 0 else rgba
            # Primitives and STL/OBJ meshes take this colour; COLLADA meshes keep their own
            # materials unless the URDF overrides them (the ghost's opacity is set below).
            pv.loadViewerGeometryObject(go, pin.GeometryType.VISUAL, np.array(color))
            if color[3] < 1 and str(go.meshPath).lower().endswith(".dae"):
                vis[f"{prefix}/{go.name}"].set_property("color", [float(c) for c in color])
        placements = np.zeros((len(Q), vmodel.ngeoms, 7))
        first = []
        for k, q in enumerate(Q):
            pin.forwardKinematics(model, data, q)
            pin.updateGeometryPlacements(model, data, vmodel, vdata)
            for i in range(vmodel.ngeoms):
                placements[k, i] = pin.SE3ToXYZQUAT(vdata.oMg[i])
                if k == 0:
                    first.append(vdata.oMg[i].homogeneous.copy())
        for i, go in enumerate(vmodel.geometryObjects):
            node = vis[f"{prefix}/{go.name}"]
            T = first[i]
            T[:3, :3] = T[:3, :3] * np.asarray(go.meshScale, dtype=float)[None, :]
            node.set_transform(T)
            names.append(node.path.lower())
            if go.parentJoint == 0:
                continue  # fixed to the world: no track
            self._track(anim, node, "position", "vector3", placements[:, i, :3].tolist())
            self._track(anim, node, "quaternion", "quaternion", placements[:, i, 3:].tolist())
        return names

    def _segments(self, K: int) -> np.ndarray:
        """Each obstacle's capsule half-axis ``(K, 3)`` [m] (zeros: spheres)."""
        seg = self.arrays.get("obstacle_segment")
        return np.zeros((K, 3)) if seg is None else np.asarray(seg, float).reshape(K, 3)

    def _obstacle_nodes(self, root: Any, g: Any, tf: Any, anim: Any) -> None:
        true, meas, radius = self._obstacles()
        seg = self._segments(len(radius))
        for j, r in enumerate(radius):
            node = root[f"obstacles/{j}/true"]
            material = g.MeshPhongMaterial(color=hex_color(OBSTACLE_RGBA))
            half = float(np.linalg.norm(seg[j]))
            if half == 0:
                node.set_object(g.Sphere(float(r)), material)
            else:  # a capsule: its two caps and a cylinder (MeshCat's runs along y)
                for side, sign in (("cap0", -1.0), ("cap1", 1.0)):
                    node[side].set_object(g.Sphere(float(r)), material)
                    node[side].set_transform(tf.translation_matrix(sign * seg[j]))
                node["body"].set_object(g.Cylinder(2.0 * half, float(r)), material)
                y_to_axis = pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]),
                                                          seg[j] / half).matrix()
                node["body"].set_transform(pin.SE3(y_to_axis, np.zeros(3)).homogeneous)
            self._track(anim, node, "position", "vector3", true[:, j, :].tolist())
            m = meas[:, j, :]
            ok = np.all(np.isfinite(m), axis=1)
            held = m.copy()
            last = true[0, j, :]
            for k in range(len(held)):  # hold the last valid measurement through dropouts
                if ok[k]:
                    last = held[k]
                else:
                    held[k] = last
            mk = root[f"obstacles/{j}/measured"]
            mk.set_object(g.Sphere(min(0.004, 0.3 * float(r))), g.MeshPhongMaterial(
                color=hex_color(MEASURED_RGBA), depthTest=False, transparent=True))
            self._track(anim, mk, "position", "vector3", held.tolist())
            if not ok.all():
                self._track(anim, mk, "visible", "boolean", [bool(v) for v in ok])

    def _trail(self, node: Any, g: Any, anim: Any, key: str, rgba: RGBA) -> None:
        """A trail of ``arrays[key]``, in pieces that appear as the run reaches them."""
        t, x = self.arrays["t"], self.arrays[key]
        i0, i1 = int(self.index[0]), int(self.index[-1])
        if i1 <= i0:
            return
        dt_run = float(t[1] - t[0]) if len(t) > 1 else 1.0
        stride = max(1, int(round(0.02 / max(dt_run, 1e-9))))  # points at about 50 Hz
        idx = np.unique(np.r_[np.arange(i0, i1 + 1, stride), i1])
        bounds = np.unique(np.linspace(0, len(idx) - 1, min(TRAIL_PIECES, len(idx) - 1) + 1)
                           .astype(int))
        P = self._to3(x[idx])
        mat = g.LineBasicMaterial(color=hex_color(rgba), depthTest=False, transparent=True)
        n = len(self.times)
        for p, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
            piece = node[f"{p:03d}"]
            pts = np.ascontiguousarray(P[a:b + 1].T, dtype=np.float32)
            piece.set_object(g.Line(g.PointsGeometry(pts), mat))
            # Visible from the first frame at or after the piece's last sample.
            k = int(np.searchsorted(self.times, t[idx[b]] - 1e-9))
            if k >= n:
                k = n - 1
            if k > 0:  # the track alone hides it: a property would fight the animation
                self._track(anim, piece, "visible", "boolean", [False, True], frames=[0, k])

    @staticmethod
    def _track(anim: Any, node: Any, prop: str, jstype: str, values: list,
               frames: Sequence[int] | None = None) -> None:
        from meshcat.animation import AnimationClip, AnimationTrack

        clip = anim.clips.get(node.path)
        if clip is None:
            clip = anim.clips[node.path] = AnimationClip(fps=anim.default_framerate)
        frames = list(range(len(values))) if frames is None else list(frames)
        clip.tracks[prop] = AnimationTrack(prop, jstype, frames=frames, values=values)

    def commands(self, play: bool = True) -> list[Any]:
        """The MeshCat commands of the scene, then its animation."""
        from meshcat.commands import SetAnimation

        scene, animation = self._build()
        return [*scene, SetAnimation(animation, play=play, repetitions=1)]

    # -- output ---------------------------------------------------------------------------
    def show(self, vis: Any = None, play: bool = True) -> Any:
        """Send the scene and its animation to a ``meshcat.Visualizer``; returns it.

        Without ``vis``, starts a MeshCat server on 127.0.0.1 (see :func:`serve`) that
        lives as long as this object; its address is ``vis.url()``.
        """
        if vis is None:
            if self._server is None:
                self._server = Server()
            vis = self._server.visualizer()
        for cmd in self.commands(play=play):
            vis.window.send(cmd)
        return vis

    def static_html(self, at: float | None = None, play: bool = True) -> str:
        """A self-contained HTML page of the animation (see :func:`wholearm.viz.html.page`).

        Args:
            at: open paused at this run time [s] (the page's ``#t=SECONDS`` does the same).
            play: start playing when the page opens (ignored with ``at``).

        """
        return html.page(self.commands(play=True), title=f"wholearm replay: {self.run_dir.name}",
                         start=float(self.times[0]), speed=self.speed, at=at, play=play)

    def to_html(self, path: str | Path, at: float | None = None, play: bool = True) -> Path:
        """Write :meth:`static_html` to ``path``; returns the path."""
        return html.write(path, self.static_html(at=at, play=play))

    def iframe(self, height: int = 480, at: float | None = None) -> Any:
        """The static page in an ``<iframe srcdoc>`` for a notebook (no server needed)."""
        return html.iframe(self.static_html(at=at), height)

    def project(self, points: ArrayLike, width: int, height: int) -> np.ndarray:
        """Pixel (column, row) of world points in a ``width`` x ``height`` view, as shown.

        For a planar arm only (the face-on view the page opens with, before any mouse move).
        """
        if not self.planar:
            raise ParameterError("project() knows the face-on view of a planar arm only")
        P = np.atleast_2d(np.asarray(points, dtype=float)) - self.center
        tan = math.tan(math.radians(FOV_DEG) / 2)
        depth = self.distance - P[:, 2]
        xn = P[:, 0] / (depth * tan * (width / height))
        yn = P[:, 1] / (depth * tan)
        return np.column_stack([(xn + 1) * width / 2, (1 - yn) * height / 2])

    def close(self) -> None:
        """Stop the server that :meth:`show` started, if any."""
        if self._server is not None:
            self._server.close()
            self._server = None


def load_replay(run_dir: str | Path, **options: Any) -> Replay:
    """:class:`Replay` of a run folder (same options)."""
    return Replay(run_dir, **options)

