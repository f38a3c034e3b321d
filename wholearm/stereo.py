"""A stereo pair of the paper's cameras, for obstacles out of one plane.

The overhead camera of :mod:`wholearm.camera` measures x and y and back-projects on the
obstacle's own height: it cannot see z. Here two calibrated pinhole cameras, a baseline
apart and both aimed at the workspace point ``center`` from ``distance`` above it, each
render the binarized image (one ray per pixel against each obstacle sphere or capsule), find each
obstacle's blob centroid from its image moments, and the two centroids' rays are
triangulated: the midpoint of their common perpendicular. Frames come at ``rate_hz`` with
the latency, noise (on each image's centroid), dropout and lost or NaN windows of
:class:`~wholearm.camera.CameraConfig`; :class:`~wholearm.camera.CameraStream` schedules
and holds them as for one camera.

With several obstacles each white pixel of an image goes to the nearest projected previous
measurement (the paper's rule, :meth:`wholearm.camera.Camera.measure`). When two blobs
merge in one image, each keeps the pixels nearest its own prediction: while they overlap
both centroids are biased away from each other (each loses its disc beyond the bisector),
and an obstacle whose pixels touch an image's
border is not seen in that frame (its clipped centroid would be biased), so the stream
holds its last measurement. Reflections and the gated association are one-camera features
and are refused here.

A capsule (a segment of half-axis h swept by its radius) is rendered as the pixels whose ray
passes within the radius of its segment. Its blob's centroid is not exactly the image of
its centre under perspective; the triangulated centre is within 2 mm of the truth for the
shipped capsules at zero noise (tested), and the capsule's axis is known to the controller,
not measured.
"""

from __future__ import annotations

import math

import numpy as np

from .camera import CameraConfig, Frame, nearest_groups
from .exceptions import ParameterError
from .schema import finite


class PinholeView:
    """A pinhole camera at ``eye`` looking at ``target``; image v runs along ``down``.

    Pixel (u, v) of a point p: with camera axes right r, down d and forward f (unit,
    right-handed), ``u = cx + F (p - eye).r / (p - eye).f`` and likewise v with d.
    """

    def __init__(self, eye, target, up, focal_px: float, width_px: int, height_px: int):
        self.eye = np.asarray(eye, float)
        f = np.asarray(target, float) - self.eye
        if not np.linalg.norm(f) > 1e-9:
            raise ParameterError("a stereo camera's eye coincides with its target")
        f /= np.linalg.norm(f)
        r = np.cross(f, np.asarray(up, float))
        if not np.linalg.norm(r) > 1e-9:
            raise ParameterError("a stereo camera looks along its up direction")
        r /= np.linalg.norm(r)
        self.R = np.stack([r, np.cross(f, r), f])  # rows: right, down, forward
        self.focal = float(focal_px)
        self.W, self.H = int(width_px), int(height_px)
        self.cx, self.cy = (self.W - 1) / 2, (self.H - 1) / 2

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(N, 2)`` of points ``(N, 3)`` and their depths along the axis ``(N,)``."""
        c = (np.atleast_2d(p) - self.eye) @ self.R.T
        z = c[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.column_stack([self.cx + self.focal * c[:, 0] / z,
                                  self.cy + self.focal * c[:, 1] / z])
        return uv, z

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit world directions ``(N, 3)`` of the rays through pixels uv ``(N, 2)``."""
        uv = np.atleast_2d(uv)
        c = np.column_stack([(uv[:, 0] - self.cx) / self.focal, (uv[:, 1] - self.cy) / self.focal,
                             np.ones(len(uv))])
        d = c @ self.R
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def _box(self, center: np.ndarray, radius: float) -> tuple[int, int, int, int] | None:
        """Pixel bounds (u0, u1, v0, v1) that hold the sphere's image, or None if none."""
        uv, z = self.project(center[None])
        if not (z[0] > radius and np.all(np.isfinite(uv))):
            return None
        off = float(np.hypot(*(uv[0] - (self.cx, self.cy)))) / self.focal
        rpx = self.focal * radius / math.sqrt(z[0] ** 2 - radius ** 2) * (1 + off * off) + 2
        u0, u1 = max(0, math.floor(uv[0, 0] - rpx)), min(self.W - 1, math.ceil(uv[0, 0] + rpx))
        v0, v1 = max(0, math.floor(uv[0, 1] - rpx)), min(self.H - 1, math.ceil(uv[0, 1] + rpx))
        return (u0, u1, v0, v1) if u0 <= u1 and v0 <= v1 else None

    def render(self, centers: np.ndarray, radii: np.ndarray,
               segments: np.ndarray | None = None) -> np.ndarray:
        """Binarized image ``(H, W)``: True where a pixel's ray hits an obstacle sphere, or
        a capsule of half-axis ``segments[k]`` ``(K, 3)`` (None: spheres)."""
        img = np.zeros((self.H, self.W), bool)
        centers = np.atleast_2d(centers)
        for k, (c, r) in enumerate(zip(centers, radii, strict=True)):
            if not (np.all(np.isfinite(c)) and finite(r)):
                continue
            h = None if segments is None or not np.any(segments[k]) else \
                np.asarray(segments[k], float)
            if h is None:
                box = self._box(c, float(r))
            else:  # the two end caps' boxes
                b1, b2 = self._box(c - h, float(r)), self._box(c + h, float(r))
                box = None if b1 is None or b2 is None else (
                    min(b1[0], b2[0]), max(b1[1], b2[1]), min(b1[2], b2[2]), max(b1[3], b2[3]))
            if box is None:
                continue
            u0, u1, v0, v1 = box
            uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
            d = self.rays(np.column_stack([uu.ravel(), vv.ravel()]))
            hit = self._hits(d, c, float(r)) if h is None else self._hits_capsule(d, c, h, float(r))
            img[v0:v1 + 1, u0:u1 + 1] |= hit.reshape(uu.shape)
        return img

    def _hits(self, d: np.ndarray, c: np.ndarray, r: float) -> np.ndarray:
        """Which rays ``(N, 3)`` from the eye hit the sphere (c, r) in front of the camera."""
        oc = self.eye - c
        b = d @ oc
        return (b * b - (oc @ oc - r * r) >= 0) & (b < 0)

    def _hits_capsule(self, d: np.ndarray, c: np.ndarray, h: np.ndarray,
                      r: float) -> np.ndarray:
        """Which rays ``(N, 3)`` from the eye pass within r of the segment c +- h (ahead
        of the eye): the closest points of the ray and the segment, the segment's
        parameter clamped to [-1, 1] and the ray's to s >= 0, then the segment's again."""
        w = self.eye - c  # ray origin relative to the centre
        hh = float(h @ h)
        b = d @ h  # (N,)
        e = float(w @ h)
        dw = d @ w  # (N,)
        den = hh - b * b  # |d| = 1; zero when the ray runs along the segment
        # the infinite lines' closest points: minimise |w + s d - t h|^2 over s and t
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(den > 1e-12 * hh, (e - b * dw) / den, 0.0)
        t = np.clip(t, -1.0, 1.0)
        s = np.maximum(t * b - dw, 0.0)
        t = np.clip((e + s * b) / hh, -1.0, 1.0)
        p = w[None] + s[:, None] * d - t[:, None] * h[None]
        return ((p * p).sum(axis=1) <= r * r) & (s > 0)

    def in_view(self, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Whether each sphere ``(K,)`` lies wholly inside the image, in front of the camera."""
        centers = np.atleast_2d(np.asarray(centers, float))
        radii = np.asarray(radii, float)
        uv, z = self.project(centers)
        ok = np.all(np.isfinite(centers), axis=1) & (z > radii)
        off2 = ((uv - (self.cx, self.cy)) ** 2).sum(axis=1) / self.focal ** 2
        with np.errstate(invalid="ignore"):
            rpx = self.focal * radii / np.sqrt(np.maximum(z * z - radii * radii, 1e-18)) \
                * (1 + np.where(ok, off2, 0.0))
            return ok & (uv[:, 0] - rpx >= 0) & (uv[:, 0] + rpx <= self.W - 1) \
                & (uv[:, 1] - rpx >= 0) & (uv[:, 1] + rpx <= self.H - 1)

    def centroids(self, image: np.ndarray, guesses: np.ndarray) -> np.ndarray:
        """Blob centroid ``(K, 2)`` [px] of each obstacle (each white pixel to the nearest
        projected guess), NaN where an obstacle has no pixel or its pixels touch the
        border."""
        K = len(guesses)
        out = np.full((K, 2), np.nan)
        pix, labels = nearest_groups(image, self.project(guesses)[0] if K > 1
                                     else np.zeros((K, 2)))
        us, vs = pix[:, 0], pix[:, 1]
        edge = (us == 0) | (us == self.W - 1) | (vs == 0) | (vs == self.H - 1)
        for k in range(K):
            sel = labels == k
            if np.any(sel) and not np.any(edge[sel]):
                out[k] = pix[sel].mean(axis=0)
        return out


def triangulate(o1: np.ndarray, d1: np.ndarray, o2: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Midpoints ``(N, 3)`` of the common perpendiculars of rays ``o1 + s d1`` and
    ``o2 + t d2`` (``d`` ``(N, 3)`` unit); NaN where the rays are near parallel."""
    w = o1 - o2
    b = (d1 * d2).sum(axis=1)
    d, e = (d1 * w).sum(axis=1), (d2 * w).sum(axis=1)
    den = 1.0 - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(den > 1e-9, (b * e - d) / den, np.nan)
        t = np.where(den > 1e-9, (e - b * d) / den, np.nan)
    return 0.5 * (o1 + s[:, None] * d1 + o2 + t[:, None] * d2)


class StereoCamera:
    """Two :class:`PinholeView` cameras ``baseline`` apart along x, both ``distance``
    above ``center`` and aimed at it (image "up" is +y, as the overhead camera's), that
    measure each obstacle's 3-D centre by triangulation (the module's text).

    It has the one camera's interface for :class:`~wholearm.camera.CameraStream`:
    :attr:`config`, :meth:`frame` and :meth:`in_view`.
    """

    def __init__(self, config: CameraConfig):
        c = config
        if not (finite(c.baseline) and c.baseline > 0):
            raise ParameterError(f"a stereo camera needs a positive baseline, got "
                                 f"{c.baseline!r}", parameter="baseline")
        if c.association != "nearest" or c.reflections:
            raise ParameterError("the stereo camera uses the nearest rule: reflections and "
                                 "the gated association are for one camera",
                                 parameter="association" if c.association != "nearest"
                                 else "reflections")
        self.config = c
        target = np.asarray(c.center, float)
        top = target + [0.0, 0.0, c.distance]
        self.views = tuple(PinholeView(top + [s * c.baseline / 2, 0.0, 0.0], target,
                                       [0.0, 1.0, 0.0], c.focal_px, c.width_px, c.height_px)
                           for s in (-1.0, 1.0))
        self.rng = np.random.default_rng(c.seed)

    def reseed(self) -> None:
        """Restart the noise and dropout draws from ``seed`` (as :meth:`Camera.reseed`)."""
        self.rng = np.random.default_rng(self.config.seed)

    def in_view(self, centers: np.ndarray, radii: np.ndarray,
                segments: np.ndarray | None = None) -> np.ndarray:
        """Whether each sphere ``(K,)`` is wholly inside both images; with half-axes
        ``segments`` (``(3,)`` or ``(K, 3)``), each capsule: both its end caps are (the
        capsule's image is their images' convex hull)."""
        if segments is not None:
            h = np.asarray(segments, float)
            return self.in_view(centers - h, radii) & self.in_view(centers + h, radii)
        return self.views[0].in_view(centers, radii) & self.views[1].in_view(centers, radii)

    def render(self, centers: np.ndarray, radii: np.ndarray,
               segments: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The two binarized images (capsules with their half-axes ``segments``)."""
        return (self.views[0].render(centers, radii, segments),
                self.views[1].render(centers, radii, segments))

    def measure(self, images, guesses: np.ndarray, radii: np.ndarray | None = None,
                segments: np.ndarray | None = None) -> np.ndarray:
        """Triangulated centres ``(K, 3)`` [m], NaN for an obstacle not seen in both.

        A capsule's blob centroid lies off its centre's image (perspective enlarges the
        nearer end). With its radius and half-axis (``radii``, ``segments``: known to the
        scene)
        each image's centroid is corrected by the offset of the capsule's own rendered
        centroid from its projected centre, at the triangulated estimate, twice.
        """
        uv = [v.centroids(img, guesses) for v, img in zip(self.views, images, strict=True)]
        if self.config.noise_px > 0:
            uv = [u + self.rng.normal(0.0, self.config.noise_px, u.shape) for u in uv]
        seen = np.all(np.isfinite(uv[0]), axis=1) & np.all(np.isfinite(uv[1]), axis=1)
        out = self._triangulate(uv, seen)
        if segments is None or not seen.any():
            return out
        if radii is None:
            raise ParameterError("measuring capsules needs their radii")
        radii = np.asarray(radii, float)
        for k in np.flatnonzero(seen & np.any(np.asarray(segments) != 0, axis=1)):
            h = np.asarray(segments[k], float)[None]
            p = out[k:k + 1]
            for _ in range(2):
                fixed = []
                for view, u in zip(self.views, uv, strict=True):
                    img = view.render(p, radii[k:k + 1], h)
                    model = view.centroids(img, p)
                    fixed.append(u[k:k + 1] - (model - view.project(p)[0]))
                if not all(np.all(np.isfinite(f)) for f in fixed):
                    break
                p = self._triangulate(fixed, np.ones(1, bool))
            out[k] = p[0]
        return out

    def _triangulate(self, uv: list[np.ndarray], seen: np.ndarray) -> np.ndarray:
        """Centres ``(K, 3)`` from the two images' pixels, NaN where not ``seen``."""
        out = np.full((len(seen), 3), np.nan)
        if seen.any():
            a, b = self.views
            out[seen] = triangulate(np.broadcast_to(a.eye, (int(seen.sum()), 3)),
                                    a.rays(uv[0][seen]),
                                    np.broadcast_to(b.eye, (int(seen.sum()), 3)),
                                    b.rays(uv[1][seen]))
        return out

    def frame(self, t: float, centers: np.ndarray, radii: np.ndarray, guesses: np.ndarray,
              keep_image: bool = False, spread: np.ndarray | None = None,
              segments: np.ndarray | None = None) -> Frame | None:
        """Expose both cameras at time t; ``None`` if the frame is dropped. ``segments``:
        capsules' half-axes ``(K, 3)`` (None: spheres)."""
        c = self.config
        if c.frame_lost(t, self.rng):
            return None
        images = self.render(centers, radii, segments)
        fr = Frame(t, t + c.latency_s, self.measure(images, guesses, radii, segments),
                   np.stack(images) if keep_image else None)
        if c.vision_fails(t):
            fr.centroids = np.full_like(fr.centroids, np.nan)
            fr.corrupt = True
        return fr


def make_camera(config: CameraConfig):
    """The camera a configuration describes: a :class:`StereoCamera` when its ``baseline``
    is positive, else the overhead :class:`~wholearm.camera.Camera`."""
    from .camera import Camera

    return StereoCamera(config) if config.baseline > 0 else Camera(config)
