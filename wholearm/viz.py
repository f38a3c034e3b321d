"""MeshCat replay of a run folder (optional extra ``viz``).

The run plays as a MeshCat animation: the slave arm from its URDF visual geometry (blue
links), each obstacle as a red sphere of its radius at its true position with a small yellow
marker at its measured position, the master's target ``x_master`` as a green point with its
trail, the slave tip's trail (orange) and, when the run folder has a sibling ``no-obstacle``
run, that run's arm as a translucent grey ghost.

A planar arm is seen face-on (camera on +z, x to the right, y up) and the view is fitted to
what the run shows. The same scene goes to a live MeshCat server (:meth:`Replay.show`, the
``wholearm replay`` command) or into a self-contained HTML page (:meth:`Replay.to_html`,
``wholearm replay --html``) that needs neither a server nor the network. Such a page opens
paused at a run time when its address ends with ``#t=SECONDS``.

MeshCat is imported inside the functions only: ``import wholearm`` never needs it.
"""

from __future__ import annotations

import base64
import contextlib
import io
import math
import queue
import sys
import threading
import time
from pathlib import Path

import numpy as np

from .exceptions import ParameterError, WholearmError

#: Colours (RGBA in [0, 1]). A screenshot test looks for ARM_RGBA and OBSTACLE_RGBA.
ARM_RGBA = (0.10, 0.30, 0.90, 1.0)
BASE_RGBA = (0.25, 0.25, 0.28, 1.0)
GHOST_RGBA = (0.55, 0.55, 0.58, 0.35)
OBSTACLE_RGBA = (0.90, 0.05, 0.05, 1.0)
MEASURED_RGBA = (1.00, 0.80, 0.00, 1.0)
MASTER_RGBA = (0.00, 0.60, 0.20, 1.0)
TIP_TRAIL_RGBA = (1.00, 0.50, 0.00, 1.0)
GRID_RGBA = (0.80, 0.81, 0.84, 1.0)
BACKGROUND = ((1.0, 1.0, 1.0), (0.90, 0.91, 0.93))  # top, bottom

#: Scene root under MeshCat's ``/meshcat``.
ROOT = "wholearm"
#: Vertical field of view of the camera [deg] and the window aspect the view is fitted to.
FOV_DEG = 30.0
FIT_ASPECT = 4.0 / 3.0
#: The ghost is drawn this far behind the task plane [m] so the live arm stays in front.
GHOST_DEPTH = 0.03
#: Upper bound on animation frames (use a lower fps or a higher speed beyond it).
MAX_FRAMES = 100_000
#: Trails are split in at most this many pieces, each shown once its end time is reached.
TRAIL_PIECES = 200

_INSTALL = 'the viewer needs meshcat: pip install "wholearm[viz]"'


def _meshcat():
    """Import MeshCat, or raise WholearmError naming the extra to install."""
    try:
        import meshcat
        import meshcat.animation
        import meshcat.commands
        import meshcat.geometry
    except ImportError:
        raise WholearmError(_INSTALL) from None
    return meshcat


def _hex(rgba) -> int:
    r, g, b = (int(round(255 * float(c))) for c in rgba[:3])
    return (r << 16) + (g << 8) + b


def _robot_of(scenario: dict):
    from .robot import load_robot

    r = scenario["robot"]
    return load_robot(r["model"], gravity=r["gravity"], armature=r["armature"],
                      tip_frame=r.get("tip_frame"), link_frames=r.get("link_frames"),
                      task_axes=r.get("task_axes"))


def _nearest(t: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the sample of ``t`` nearest to each of ``times``."""
    i = np.clip(np.searchsorted(t, times), 1, len(t) - 1)
    left = times - t[i - 1] < t[i] - times
    return np.where(left, i - 1, i)


class _Recorder:
    """A MeshCat window that keeps the commands instead of sending them."""

    def __init__(self):
        self.commands: list = []

    def send(self, command) -> None:
        self.commands.append(command)


def _sibling_ghost(run_dir: Path) -> Path | None:
    cand = run_dir.parent / "no-obstacle"
    if (cand / "run.npz").is_file() and cand.resolve() != run_dir.resolve():
        return cand
    return None


class Replay:
    """The animation of one run folder, ready for a MeshCat viewer or a static page.

    Args:
        run_dir: a run folder (``scenario.toml``, ``run.npz``, ``metrics.json``).
        ghost: ``None`` draws the sibling ``no-obstacle`` run as a ghost when there is one,
            ``False`` draws none, ``True`` requires the sibling, a path names another run.
        speed: playback speed factor (2 plays a 60 s run in 30 s).
        start: first run time shown [s] (default: the run's start).
        end: last run time shown [s] (default: the run's end).
        fps: animation frames per second of playback; the run is subsampled to it.

    Raises:
        WholearmError: not a run folder, an empty time range, bad speed or fps, or MeshCat
            missing (the message names the extra ``viz``).

    """

    def __init__(self, run_dir, *, ghost=None, speed: float = 1.0, start: float | None = None,
                 end: float | None = None, fps: float = 30.0):
        from .io import read_run

        _meshcat()
        self.run_dir = Path(run_dir)
        if not self.run_dir.is_dir():
            raise WholearmError(f"run folder not found: {self.run_dir}")
        self.scenario, self.arrays, self.metrics = read_run(self.run_dir)
        for k in ("t", "q", "x_master", "x_slave"):
            if k not in self.arrays:
                raise WholearmError(f"{self.run_dir}/run.npz has no array '{k}'")
        self.robot = _robot_of(self.scenario)
        self.speed, self.fps = self._positive("speed", speed), self._positive("fps", fps)
        self.times, self.index = self._frames(start, end)
        self.ghost_dir = self._ghost_dir(ghost)
        self.ghost_q = None
        if self.ghost_dir is not None:
            _, ga, _ = read_run(self.ghost_dir)
            if ga["q"].shape[1] != self.robot.n:
                raise WholearmError(f"ghost run {self.ghost_dir} has another robot")
            self.ghost_q = ga["q"][_nearest(ga["t"], self.times)]
        axes = tuple(self.robot.task_axes)
        self.planar = len(axes) == 2 and set(axes) == {0, 1}
        self.center, self.distance = self._fit()
        self._scene: list | None = None
        self._animation = None
        self._server: Server | None = None

    # -- set-up ---------------------------------------------------------------------------
    @staticmethod
    def _positive(name: str, value) -> float:
        v = float(value)
        if not (math.isfinite(v) and v > 0):
            raise ParameterError(f"{name} must be a positive number, got {value!r}")
        return v

    def _frames(self, start, end) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(self.arrays["t"], dtype=float)
        if t.ndim != 1 or len(t) < 2:
            raise WholearmError(f"{self.run_dir}: the run has fewer than two samples")
        t0, t1 = float(t[0]), float(t[-1])
        a = t0 if start is None else float(start)
        b = t1 if end is None else float(end)
        if not (math.isfinite(a) and math.isfinite(b)) or a >= b or a >= t1 or b <= t0:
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

    def _ghost_dir(self, ghost) -> Path | None:
        if ghost is False:
            return None
        if ghost is None or ghost is True:
            has_obstacle = self.arrays.get("obstacle_radius", np.zeros(0)).size > 0
            found = _sibling_ghost(self.run_dir) if (has_obstacle or ghost is True) else None
            if ghost is True and found is None:
                raise WholearmError(f"no sibling run 'no-obstacle' next to {self.run_dir}")
            return found
        d = Path(ghost)
        if not (d / "run.npz").is_file():
            raise WholearmError(f"ghost run folder not found: {d}")
        return d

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
        for j, r in enumerate(radius):
            c = true[:, j, :]
            pts += [c - r, c + r]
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

    def _build(self):
        """Record the scene's commands and build its animation (once)."""
        if self._scene is not None:
            return
        mc = _meshcat()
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
        self._obstacle_nodes(root, g, anim)
        xm = self._to3(self.arrays["x_master"][self.index])
        marker = g.MeshPhongMaterial(color=_hex(MASTER_RGBA), depthTest=False, transparent=True)
        root["master/target"].set_object(g.Sphere(0.005), marker)
        self._track(anim, root["master/target"], "position", "vector3", xm.tolist())
        self._trail(root["master/trail"], g, anim, "x_master", MASTER_RGBA)
        self._trail(root["tip/trail"], g, anim, "x_slave", TIP_TRAIL_RGBA)
        self._scene = rec.commands
        self._animation = anim

    def _grid(self, node, g, spacing: float = 0.1) -> None:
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
                                       g.LineBasicMaterial(color=_hex(GRID_RGBA))))

    def _arm(self, vis, prefix: str, Q: np.ndarray, rgba, anim) -> list[str]:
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

    def _obstacle_nodes(self, root, g, anim) -> None:
        true, meas, radius = self._obstacles()
        for j, r in enumerate(radius):
            node = root[f"obstacles/{j}/true"]
            node.set_object(g.Sphere(float(r)), g.MeshPhongMaterial(color=_hex(OBSTACLE_RGBA)))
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
                color=_hex(MEASURED_RGBA), depthTest=False, transparent=True))
            self._track(anim, mk, "position", "vector3", held.tolist())
            if not ok.all():
                self._track(anim, mk, "visible", "boolean", [bool(v) for v in ok])

    def _trail(self, node, g, anim, key: str, rgba) -> None:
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
        mat = g.LineBasicMaterial(color=_hex(rgba), depthTest=False, transparent=True)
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
    def _track(anim, node, prop: str, jstype: str, values: list, frames=None) -> None:
        from meshcat.animation import AnimationClip, AnimationTrack

        clip = anim.clips.get(node.path)
        if clip is None:
            clip = anim.clips[node.path] = AnimationClip(fps=anim.default_framerate)
        frames = list(range(len(values))) if frames is None else list(frames)
        clip.tracks[prop] = AnimationTrack(prop, jstype, frames=frames, values=values)

    def commands(self, play: bool = True) -> list:
        """The MeshCat commands of the scene, then its animation."""
        from meshcat.commands import SetAnimation

        self._build()
        return [*self._scene, SetAnimation(self._animation, play=play, repetitions=1)]

    # -- output ---------------------------------------------------------------------------
    def show(self, vis=None, play: bool = True):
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
        """A self-contained HTML page of the animation (MeshCat's viewer inlined).

        Args:
            at: open paused at this run time [s] (the page's ``#t=SECONDS`` does the same).
            play: start playing when the page opens (ignored with ``at``).

        """
        import umsgpack

        mc = _meshcat()
        js = (Path(mc.__file__).parent / "viewer" / "dist" / "main.min.js").read_text("utf-8")
        cmds = [base64.b64encode(umsgpack.packb(c.lower())).decode("ascii")
                for c in self.commands(play=True)]
        at_js = "null" if at is None else repr(float(at))
        return _PAGE.format(
            title=f"wholearm replay: {self.run_dir.name}",
            mainjs=js.replace("</script", "<\\/script"),
            commands=",\n".join(f'"{c}"' for c in cmds),
            start=repr(float(self.times[0])), speed=repr(self.speed), at=at_js,
            play="true" if play else "false",
        )

    def to_html(self, path, at: float | None = None, play: bool = True) -> Path:
        """Write :meth:`static_html` to ``path``; returns the path."""
        p = Path(path)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise WholearmError(f"cannot write {p}: {exc.strerror}") from None
        p.write_text(self.static_html(at=at, play=play), encoding="utf-8")
        return p

    def iframe(self, height: int = 480, at: float | None = None):
        """The static page in an ``<iframe srcdoc>`` for a notebook (no server needed)."""
        from html import escape

        from IPython.display import HTML

        doc = escape(self.static_html(at=at), quote=True)
        return HTML(f'<div style="width: 100%; height: {int(height)}px; resize: both; '
                    f'overflow: hidden"><iframe srcdoc="{doc}" style="width: 100%; '
                    'height: 100%; border: none"></iframe></div>')

    def project(self, points, width: int, height: int) -> np.ndarray:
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


def load_replay(run_dir, **options) -> Replay:
    """:class:`Replay` of a run folder (same options)."""
    return Replay(run_dir, **options)


_PAGE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>body {{ margin: 0; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
</style></head>
<body>
<div id="meshcat-pane"></div>
<script>
{mainjs}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var wholearmCommands = [
{commands}
];
function wholearmBytes(s) {{
  var b = atob(s), a = new Uint8Array(b.length);
  for (var i = 0; i < b.length; i++) a[i] = b.charCodeAt(i);
  return a;
}}
wholearmCommands.forEach(function (c) {{
  try {{ viewer.handle_command_bytearray(wholearmBytes(c)); }}
  catch (e) {{ console.error("wholearm replay: a scene command failed:", e); }}
}});
var wholearmReplay = {{start: {start}, speed: {speed}, at: {at}, play: {play}}};
function wholearmSeek(t) {{
  var clip = Math.max(0, (t - wholearmReplay.start) / wholearmReplay.speed);
  viewer.animator.pause();
  viewer.animator.seek(clip);
  viewer.animator.display_progress(clip);
}}
(function () {{
  var m = /[#&]t=([-+0-9.eE]+)/.exec(window.location.hash);
  if (m) wholearmSeek(parseFloat(m[1]));
  else if (wholearmReplay.at !== null) wholearmSeek(wholearmReplay.at);
  else if (!wholearmReplay.play) wholearmSeek(wholearmReplay.start);
}})();
</script>
</body>
</html>
"""


# -- the live server ------------------------------------------------------------------------
def _bridge_class():
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class LoopbackBridge(ZMQWebSocketBridge):
        """MeshCat's server with its web server bound to 127.0.0.1 only.

        MeshCat 0.3.2 listens on every address; here ``listen`` gets the loopback address.
        """

        def __init__(self, *args, **kwargs):
            self.http_servers: list = []
            super().__init__(*args, **kwargs)

        def make_app(self):
            app = super().make_app()
            listen = app.listen

            def listen_loopback(port, **kw):
                server = listen(port, address="127.0.0.1", **kw)
                self.http_servers.append(server)
                return server

            app.listen = listen_loopback
            return app

    return LoopbackBridge


class Server:
    """A MeshCat server on 127.0.0.1, run in a background thread of this process.

    Args:
        port: the web port (default: the first free one from 7000 on).

    Use it as a context manager, or call :meth:`close`. ``url`` is the viewer's address.

    """

    def __init__(self, port: int | None = None):
        _meshcat()
        if port is not None and not (0 < int(port) < 65536):
            raise ParameterError(f"port must be in 1 .. 65535, got {port}")
        self._bridge = None
        self._client = None
        ready: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, args=(port, ready),
                                        name="wholearm-meshcat", daemon=True)
        self._thread.start()
        item = ready.get(timeout=60)
        if isinstance(item, BaseException):
            self._thread.join(timeout=5)
            where = f"port {port}" if port is not None else "a port"
            raise WholearmError(f"cannot start the MeshCat server on 127.0.0.1, {where}: "
                                f"{item}") from None
        self.url, self.zmq_url = item

    def _run(self, port, ready: queue.Queue) -> None:
        import asyncio

        import zmq

        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            with contextlib.redirect_stderr(io.StringIO()):
                bridge = _bridge_class()(zmq_url="tcp://127.0.0.1:*", host="127.0.0.1",
                                         port=port)
            endpoint = bridge.zmq_socket.getsockopt_string(zmq.LAST_ENDPOINT)
        except Exception as exc:  # port in use, no permission, ...
            ready.put(exc)
            loop.close()
            return
        self._bridge = bridge
        ready.put((bridge.web_url, endpoint))
        bridge.ioloop.start()
        bridge.ioloop.close(all_fds=True)

    def visualizer(self):
        """A ``meshcat.Visualizer`` connected to this server (one per server)."""
        import meshcat

        if self._client is None:
            with contextlib.redirect_stdout(io.StringIO()):
                self._client = meshcat.Visualizer(zmq_url=self.zmq_url)
        return self._client

    def close(self) -> None:
        """Stop the server: close its sockets and end its thread."""
        bridge, self._bridge = self._bridge, None
        if self._client is not None:
            self._client.window.zmq_socket.close(linger=0)
            self._client = None
        if bridge is None:
            return

        def shutdown():
            for s in bridge.http_servers:
                s.stop()
            for ws in list(bridge.websocket_pool):
                ws.close()
            bridge.zmq_stream.close(linger=0)
            bridge.ioloop.stop()

        bridge.ioloop.add_callback(shutdown)
        self._thread.join(timeout=10)

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def serve(port: int | None = None) -> Server:
    """Start a MeshCat server bound to 127.0.0.1 (see :class:`Server`)."""
    return Server(port)


# -- the command line -----------------------------------------------------------------------
def replay_cli(args) -> int:
    """``wholearm replay``: serve the animation until Ctrl-C, or write it as HTML."""
    rp = Replay(args.run_dir, speed=args.speed, start=args.start, end=args.end, fps=args.fps)
    if args.html:
        print(rp.to_html(args.html))
        return 0
    import signal

    def on_signal(signum, frame):
        raise KeyboardInterrupt

    old = {}
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C stops the viewer even when started with SIGINT ignored (a background job);
        # SIGTERM stops it the same clean way.
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, on_signal)
    try:
        with serve(args.port) as server:
            print(server.url, flush=True)
            rp.show(server.visualizer())
            if args.no_wait:
                return 0
            print("wholearm: MeshCat viewer running; press Ctrl-C to stop", file=sys.stderr,
                  flush=True)
            try:
                while True:
                    time.sleep(0.2)
            except KeyboardInterrupt:
                print("wholearm: viewer stopped", file=sys.stderr, flush=True)
        return 0
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
