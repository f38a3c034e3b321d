"""A simulated camera that sees the obstacle as the paper's testbed does.

The image plane is parallel to the workspace (paper Sec. V-B, note 15). Each frame, the
camera renders a binarized image (white obstacle on black robot and background) by
casting one ray per pixel against each obstacle sphere, finds each blob's centroid from its
image moments, and back-projects it to metres on the obstacle plane with its pinhole
calibration. Between frames the 500 Hz loop holds the last measurement.

A harder camera (opt-in, ``association = "gated"``, needs scipy: the ``camera`` extra):

- **Reflections** (``reflections``: fixed white discs on the obstacle plane) make blobs
  that are not an obstacle. Each blob is labelled on its own (``scipy.ndimage.label``); the
  stream keeps a constant-velocity Kalman track of each obstacle and accepts a blob for an
  obstacle only inside the Mahalanobis gate ``|z - p| / sqrt(sigma_p^2 + sigma_z^2) <
  gate_sigma`` (p, sigma_p: the track's prediction at the exposure and its standard
  deviation; sigma_z: the centroid's, from the pixel size and the noise), then assigns the
  gated blobs to obstacles by minimum total distance (the Hungarian method,
  ``scipy.optimize.linear_sum_assignment``). A blob in no gate is rejected and counted.
- **The image's edge**: a blob that touches the border is clipped, its centroid biased
  toward the inside, so it is discarded and counted; an obstacle partly or wholly outside
  the image is then not seen, and the controller's estimate (or its stale behaviour) takes
  over until it is whole in the image again.
- **Bursts of lost frames**: ``lost_s`` windows (and ``dropout``).
- **Merged blobs**: when two obstacles overlap in the image they make one blob. A blob in
  the gates of two or more obstacles and larger than 1.3 times the largest of their
  expected areas is split: each of its pixels goes to the nearest predicted obstacle, each
  part gives that obstacle's centroid. While the obstacles overlap these centroids are
  biased away from each other (each part loses its disc beyond the bisector of the
  predictions); the frame is counted as merged.

With the default ``association = "nearest"`` the camera is the paper's: each white pixel
goes to the nearest previous measurement and a reflection biases the centroid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .exceptions import ParameterError
from .schema import finite

if TYPE_CHECKING:
    from .stereo import StereoCamera


@dataclass
class CameraConfig:
    """Camera parameters.

    Attributes:
        rate_hz: frame rate [Hz] (the paper's 10 Hz).
        latency_s: delay from exposure to the measurement reaching the controller [s].
        noise_px: standard deviation of Gaussian centroid noise [px].
        dropout: probability that a frame is lost [-].
        width_px, height_px: image size [px].
        center: world point on the optical axis, in the workspace plane ``(3,)`` [m].
        distance: distance from the optical centre to the workspace plane [m].
        focal_px: focal length [px].
        seed: random seed for noise and dropouts.
        lost_s: windows ``[(t0, t1), ...]`` [s]: a frame exposed inside one is lost (a burst
            of lost frames).
        nan_s: windows [s] in which the vision process fails: each frame exposed inside
            gives NaN centres, which the stream passes on (the controller's guards take them).
        baseline: [m] 0: this overhead camera; positive: a stereo pair that far apart along
            x, both ``distance`` above ``center`` and aimed at it, which triangulates the
            obstacles' 3-D centres (:class:`wholearm.stereo.StereoCamera`).
    """

    rate_hz: float = 10.0
    latency_s: float = 0.0
    noise_px: float = 0.0
    dropout: float = 0.0
    width_px: int = 640
    height_px: int = 480
    center: tuple[float, float, float] = (0.0, -0.25, 0.0)
    distance: float = 1.5
    focal_px: float = 1000.0
    seed: int = 0
    lost_s: tuple[tuple[float, float], ...] = ()
    nan_s: tuple[tuple[float, float], ...] = ()
    reflections: tuple[tuple[float, float, float], ...] = ()  # (x, y, radius) [m]
    association: str = "nearest"
    gate_sigma: float = 3.0
    baseline: float = 0.0  # [m] > 0: a stereo pair (wholearm.stereo)

    def __post_init__(self) -> None:
        checks = {
            "rate_hz": self.rate_hz > 0,
            "latency_s": self.latency_s >= 0,
            "noise_px": self.noise_px >= 0,
            "dropout": 0 <= self.dropout < 1,
            "width_px": self.width_px >= 8,
            "height_px": self.height_px >= 8,
            "distance": self.distance > 0,
            "focal_px": self.focal_px > 0,
            "baseline": self.baseline >= 0,
        }
        for key, ok in checks.items():
            val = getattr(self, key)
            if not (ok and finite(val)):
                raise ParameterError(f"{key} has an impossible value: {val}", parameter=key)
        for key in ("lost_s", "nan_s"):
            try:
                wins = tuple((float(a), float(b)) for a, b in getattr(self, key))
            except (TypeError, ValueError):
                wins = ((math.nan, math.nan),)
            if any(not (finite(a) and finite(b) and 0 <= a < b) for a, b in wins):
                raise ParameterError(f"{key} windows must be [t0, t1] with 0 <= t0 < t1, got "
                                     f"{getattr(self, key)!r}", parameter=key)
            setattr(self, key, wins)
        try:
            refl = tuple((float(x), float(y), float(r)) for x, y, r in self.reflections)
        except (TypeError, ValueError):
            refl = ((math.nan, 0.0, 0.0),)
        if any(not all(finite(v) for v in b) or b[2] <= 0 for b in refl):
            raise ParameterError(f"reflections must be [x, y, radius] with a positive radius, "
                                 f"got {self.reflections!r}", parameter="reflections")
        self.reflections = refl
        if self.association not in ("nearest", "gated"):
            raise ParameterError(f"association must be 'nearest' or 'gated', got "
                                 f"{self.association!r}", parameter="association")
        if not (finite(self.gate_sigma) and self.gate_sigma > 0):
            raise ParameterError(f"gate_sigma must be positive, got {self.gate_sigma!r}",
                                 parameter="gate_sigma")

    def frame_lost(self, t: float, rng: np.random.Generator) -> bool:
        """Whether the frame exposed at t is lost: a ``dropout`` draw (one draw from rng
        when dropout > 0), or t in a ``lost_s`` window."""
        if self.dropout > 0 and rng.random() < self.dropout:
            return True
        return any(a - 1e-9 <= t < b - 1e-9 for a, b in self.lost_s)

    def vision_fails(self, t: float) -> bool:
        """Whether the frame exposed at t falls in a ``nan_s`` window (NaN centres)."""
        return any(a - 1e-9 <= t < b - 1e-9 for a, b in self.nan_s)

    @property
    def metres_per_px(self) -> float:
        """Ground sampling distance on the workspace plane [m/px]."""
        return self.distance / self.focal_px


@dataclass
class Frame:
    """One processed frame."""

    t_exposure: float  # [s]
    t_available: float  # [s]
    centroids: np.ndarray  # (K, 3) [m]; NaN rows for obstacles not seen
    image: np.ndarray | None = field(default=None, repr=False)
    #: A failed vision process: the NaN centres are passed on, not taken as "not seen".
    corrupt: bool = False
    #: With gated association: counts of ``rejected``, ``clipped`` and ``merged`` blobs.
    info: dict = field(default_factory=dict)


def nearest_groups(image: np.ndarray, guess_uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The white pixels ``(N, 2)`` (u, v) of a binarized image, and for each the index of
    the nearest guess ``guess_uv`` ``(K, 2)`` [px] (the paper's rule: each white pixel goes
    to the nearest previous measurement; all 0 with one guess).

    The pixels are found inside the smallest block of rows and columns that holds every
    white one (two ``any`` reductions, then ``nonzero`` on the block): the same pixels in
    the same row-major order as ``nonzero`` on the whole image, at a tenth of its cost on
    a 640 x 480 frame with one obstacle."""
    rows, cols = np.flatnonzero(image.any(axis=1)), np.flatnonzero(image.any(axis=0))
    if len(rows) == 0:
        vs = us = np.zeros(0, np.intp)
    else:
        r0, c0 = int(rows[0]), int(cols[0])
        vs, us = np.nonzero(image[r0 : int(rows[-1]) + 1, c0 : int(cols[-1]) + 1])
        vs, us = vs + r0, us + c0
    pix = np.column_stack([us, vs]).astype(float)
    if len(guess_uv) <= 1 or len(pix) == 0:
        return pix, np.zeros(len(pix), int)
    return pix, np.argmin(((pix[:, None, :] - guess_uv[None]) ** 2).sum(-1), axis=1)


class Camera:
    """Pinhole camera looking along -z at the workspace plane z = center[2]."""

    def __init__(self, config: CameraConfig | None = None):
        self.config = config or CameraConfig()
        c = self.config
        self.cx = (c.width_px - 1) / 2
        self.cy = (c.height_px - 1) / 2
        self.eye = np.array(c.center, float) + np.array([0.0, 0.0, c.distance])
        self.rng = np.random.default_rng(c.seed)

    def reseed(self) -> None:
        """Restart the noise and dropout draws from ``seed`` (each stream, so each run, does:
        a second run of one simulation draws what the first drew)."""
        self.rng = np.random.default_rng(self.config.seed)

    # -- calibration ----------------------------------------------------------------------
    def project(self, p: np.ndarray) -> np.ndarray:
        """Pixel coordinates (u, v) of world point(s) ``p`` (u right = +x, v down = -y)."""
        p = np.atleast_2d(p)
        d = p - self.eye
        depth = -d[:, 2]
        u = self.cx + self.config.focal_px * d[:, 0] / depth
        v = self.cy - self.config.focal_px * d[:, 1] / depth
        return np.column_stack([u, v])

    def back_project(self, uv: np.ndarray, plane_z: float = 0.0) -> np.ndarray:
        """World point on the plane z = plane_z seen at pixel(s) uv."""
        uv = np.atleast_2d(uv)
        f = self.config.focal_px
        ray = np.column_stack([(uv[:, 0] - self.cx) / f, -(uv[:, 1] - self.cy) / f, -np.ones(len(uv))])
        s = (plane_z - self.eye[2]) / ray[:, 2]
        return self.eye + s[:, None] * ray

    def in_view(self, centers: np.ndarray, radii: np.ndarray,
                segments: np.ndarray | None = None) -> np.ndarray:
        """Whether each sphere ``(K,)`` lies wholly inside the image, below the camera:
        the blobs the camera can measure (a sphere cut by the image's edge or above the
        optical centre gives no centroid, or a biased one).

        Raises:
            ParameterError: capsules (``segments``): this camera renders spheres only.
        """
        if segments is not None:
            raise ParameterError("the overhead camera renders spheres only; capsules need "
                                 "the stereo pair (baseline > 0)", parameter="segments")
        centers = np.atleast_2d(np.asarray(centers, float))
        radii = np.asarray(radii, float)
        depth = self.eye[2] - centers[:, 2]
        ok = np.all(np.isfinite(centers), axis=1) & (depth > radii)
        uv = self.project(np.where(ok[:, None], centers, self.eye - [0.0, 0.0, 1.0]))
        rpx = self.config.focal_px * radii / np.maximum(depth - radii, 1e-9)
        c = self.config
        return ok & (uv[:, 0] - rpx >= 0) & (uv[:, 0] + rpx <= c.width_px - 1) \
            & (uv[:, 1] - rpx >= 0) & (uv[:, 1] + rpx <= c.height_px - 1)

    # -- imaging --------------------------------------------------------------------------
    def render(self, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Binarized image ``(H, W)`` bool: True where a pixel's ray hits an obstacle sphere."""
        c = self.config
        img = np.zeros((c.height_px, c.width_px), bool)
        for k in range(len(centers)):
            img |= self._sphere_mask(centers[k], radii[k], (c.height_px, c.width_px))
        return img

    def _sphere_mask(self, center, radius, shape) -> np.ndarray:
        H, W = shape
        mask = np.zeros(shape, bool)
        if not (np.all(np.isfinite(center)) and np.isfinite(radius)):
            return mask  # nothing the camera could see
        uv = self.project(center)[0]
        if not np.all(np.isfinite(uv)):
            return mask
        depth = self.eye[2] - center[2]
        rpx = self.config.focal_px * radius / max(depth - radius, 1e-9) + 2
        u0, u1 = int(max(0, math.floor(uv[0] - rpx))), int(min(W - 1, math.ceil(uv[0] + rpx)))
        v0, v1 = int(max(0, math.floor(uv[1] - rpx))), int(min(H - 1, math.ceil(uv[1] + rpx)))
        if u1 < u0 or v1 < v0:
            return mask
        uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
        f = self.config.focal_px
        dirs = np.stack([(uu - self.cx) / f, -(vv - self.cy) / f, -np.ones_like(uu, float)], -1)
        dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        oc = self.eye - center
        b = dirs @ oc
        disc = b * b - (oc @ oc - radius * radius)
        mask[v0 : v1 + 1, u0 : u1 + 1] = disc >= 0
        return mask

    def measure(self, image: np.ndarray, guesses: np.ndarray, plane_z: np.ndarray) -> np.ndarray:
        """Centroids ``(K, 3)`` [m] of the white blobs, assigned to the nearest guess.

        With one obstacle the blob is the whole white set. With several, each white pixel
        goes to the nearest guess (the previous measurement), then moments per group.
        """
        K = len(guesses)
        out = np.full((K, 3), np.nan)
        pix, labels = nearest_groups(image, self.project(guesses) if K > 1 else np.zeros((K, 2)))
        for k in range(K):
            sel = labels == k
            m00 = np.count_nonzero(sel)
            if m00 == 0:
                continue
            uv = pix[sel].sum(axis=0) / m00  # (m10 / m00, m01 / m00)
            if self.config.noise_px > 0:
                uv = uv + self.rng.normal(0.0, self.config.noise_px, 2)
            out[k] = self.back_project(uv, plane_z[k])[0]
        return out

    def measure_gated(self, image: np.ndarray, pred: np.ndarray, spread: np.ndarray | None,
                      plane_z: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, dict]:
        """Centroids ``(K, 3)`` [m] of the blobs gated to each predicted obstacle, and
        counts ``{"rejected", "clipped", "merged"}`` (see the module's text)."""
        from scipy import ndimage, optimize

        c = self.config
        K = len(pred)
        out = np.full((K, 3), np.nan)
        info = {"rejected": 0, "clipped": 0, "merged": 0}
        lab, nb = ndimage.label(image)
        if nb == 0 or K == 0:
            info["rejected"] = int(nb)
            return out, info
        idx = np.arange(1, nb + 1)
        edge = set(np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))) - {0}
        keep = np.array([j not in edge for j in idx])
        info["clipped"] = int(np.count_nonzero(~keep))
        area = np.asarray(ndimage.sum_labels(image, lab, idx), float)
        rc = np.array(ndimage.center_of_mass(image, lab, idx), float).reshape(nb, 2)
        uv = rc[:, ::-1]  # (u, v) = (column, row)
        z = self.back_project(uv, float(plane_z[0]))  # (nb, 3)
        mpp = c.metres_per_px
        sz = mpp * math.hypot(1.0, c.noise_px)
        sp = np.zeros(K) if spread is None else np.asarray(spread, float)
        d = np.linalg.norm(z[None, :, :2] - pred[:, None, :2], axis=2)  # (K, nb) [m]
        maha = d / np.sqrt(sp[:, None] ** 2 + sz * sz)
        gated = (maha < c.gate_sigma) & keep[None, :]
        depth = self.eye[2] - np.asarray(plane_z, float)
        expected = math.pi * (c.focal_px * np.asarray(radii, float) / depth) ** 2  # [px]
        used = np.zeros(nb, bool)
        done = np.zeros(K, bool)
        for j in range(nb):  # merged blobs: split among the obstacles gating them
            ks = np.flatnonzero(gated[:, j])
            if len(ks) >= 2 and area[j] > 1.3 * expected[ks].max():
                vs, us = np.nonzero(lab == idx[j])
                pix = np.column_stack([us, vs]).astype(float)
                g = self.project(pred[ks])
                near = np.argmin(((pix[:, None, :] - g[None]) ** 2).sum(-1), axis=1)
                for i, k in enumerate(ks):
                    sel = near == i
                    if np.any(sel):
                        out[k] = self._centroid(pix[sel].mean(axis=0), float(plane_z[k]))
                        done[k] = True
                used[j] = True
                info["merged"] += 1
        cost = np.where(gated & ~used[None, :] & ~done[:, None], maha, np.inf)
        if np.isfinite(cost).any():
            big = 1e6 + float(np.nanmax(cost[np.isfinite(cost)]))
            rows, cols = optimize.linear_sum_assignment(np.where(np.isfinite(cost), cost, big))
            for k, j in zip(rows, cols, strict=True):
                if np.isfinite(cost[k, j]):
                    out[k] = self._centroid(uv[j], float(plane_z[k]))
                    used[j] = True
        info["rejected"] = int(np.count_nonzero(~used & keep))
        return out, info

    def _centroid(self, uv: np.ndarray, plane_z: float) -> np.ndarray:
        if self.config.noise_px > 0:
            uv = uv + self.rng.normal(0.0, self.config.noise_px, 2)
        return self.back_project(uv, plane_z)[0]

    def frame(self, t: float, centers: np.ndarray, radii: np.ndarray, guesses: np.ndarray,
              keep_image: bool = False, spread: np.ndarray | None = None,
              segments: np.ndarray | None = None) -> Frame | None:
        """Expose at time t; ``None`` if the frame is dropped.

        Raises:
            ParameterError: capsules (``segments``): this camera renders spheres only.
        """
        if segments is not None:
            raise ParameterError("the overhead camera renders spheres only; capsules need "
                                 "the stereo pair (baseline > 0)", parameter="segments")
        c = self.config
        if c.frame_lost(t, self.rng):
            return None
        img = self.render(centers, radii)
        if c.reflections:
            z = float(centers[0, 2]) if len(centers) else float(c.center[2])
            b = np.array(c.reflections)
            img |= self.render(np.column_stack([b[:, :2], np.full(len(b), z)]), b[:, 2])
        if c.association == "gated":
            cen, info = self.measure_gated(img, guesses, spread, centers[:, 2], radii)
        else:
            cen, info = self.measure(img, guesses, centers[:, 2]), {}
        fr = Frame(t, t + c.latency_s, cen, img if keep_image else None)
        fr.info = info
        if c.vision_fails(t):
            fr.centroids = np.full_like(cen, np.nan)
            fr.corrupt = True
        return fr


class CameraStream:
    """Schedules frames at ``rate_hz`` and holds the last measurement that has arrived."""

    def __init__(self, camera: Camera | StereoCamera, initial: np.ndarray,
                 segments: np.ndarray | None = None):
        self.camera = camera
        camera.reseed()  # a run's draws are its seed's, whatever ran on this camera before
        #: capsules' half-axes ``(K, 3)`` for the stereo camera's rendering (None: spheres)
        self.segments = segments
        self.period = 1.0 / camera.config.rate_hz
        self.next_exposure = 0.0
        self.pending: list[Frame] = []
        self.held = np.asarray(initial, float).copy()  # (K, 3)
        self.stamps = np.full(len(self.held), -math.inf)  # (K,) exposure time of each held value
        self.last_update = -math.inf
        #: Blob counts of the gated association over the frames so far.
        self.counts = {"rejected": 0, "clipped": 0, "merged": 0}
        self.tracker = None
        if camera.config.association == "gated":
            from .estimation import ObstacleEstimator

            self.tracker = ObstacleEstimator(self.held, sigma_m=camera.config.distance
                                             / camera.config.focal_px * 2.0)

    def step(self, t: float, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """Advance to time t (seconds) and return the held measurement ``(K, 3)``."""
        eps = 1e-9
        while self.next_exposure <= t + eps:
            te = self.next_exposure
            if self.tracker is None:
                fr = self.camera.frame(te, centers, radii, self.held,
                                       segments=self.segments)
            else:  # gate against the track's prediction at the exposure
                fr = self.camera.frame(te, centers, radii, self.tracker.predict(te),
                                       spread=self.tracker.position_std(te),
                                       segments=self.segments)
            if fr is not None:
                self.pending.append(fr)
                for key, n in fr.info.items():
                    self.counts[key] += n
                if self.tracker is not None:
                    for k in np.flatnonzero(np.all(np.isfinite(fr.centroids), axis=1)):
                        self.tracker.update(int(k), te, fr.centroids[k])
            self.next_exposure += self.period
        while self.pending and self.pending[0].t_available <= t + eps:
            fr = self.pending.pop(0)
            seen = np.all(np.isfinite(fr.centroids), axis=1) | fr.corrupt
            self.held[seen] = fr.centroids[seen]
            self.stamps[seen] = fr.t_exposure
            self.last_update = fr.t_available
        return self.held.copy()
