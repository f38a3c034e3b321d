"""The planar arm's geometry in closed form, vectorized over postures, times and obstacles.

The oracle, the generator and the self-motion scan evaluate many postures; Pinocchio and
coal, one call a posture, are too slow for that. :class:`PlanarArm` reads the same model once (joint
placements, tip frame, each link's collision boxes, joint limits) and then gives, with numpy
broadcasting:

* :meth:`PlanarArm.joint_origins`: forward kinematics;
* :meth:`PlanarArm.self_motion`: the self-motion set of a 2-D tip position, parameterized
  by the last link's absolute angle phi, on the two elbow branches;
* :meth:`PlanarArm.clearance`: the signed distance from obstacle spheres to each link's
  collision boxes, equal to coal's (``wholearm.metrics``) for a sphere and a box: outside,
  the Euclidean distance to the box less the radius; inside, minus the radius and the depth
  to the nearest face.

Conventions (those of ``urdf/planar3r.urdf``): every joint turns about the world z axis;
joint i's frame has the absolute angle theta_i = sum_{k <= i} (rho_k + q_k), with rho_k the
z rotation of joint k's placement; the arm hangs along -y at q = 0.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from .exceptions import ModelError


def _rot(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.cos(theta), np.sin(theta)


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi]."""
    a = np.asarray(a, float)
    return a - (2 * math.pi) * np.rint(a / (2 * math.pi))


@dataclass(frozen=True)
class PlanarArm:
    """A planar 3R arm with box links, read from a :class:`~wholearm.robot.Robot`.

    Attributes:
        base: origin of joint 1 in the plane ``(2,)`` [m].
        rho: z rotation of each joint's placement ``(3,)`` [rad].
        offsets: origin of joint 2, of joint 3, and the tip, each in the previous joint's
            frame ``(3, 2)`` [m].
        box_link: the link (0, 1, 2) of each collision box ``(B,)``.
        box_center: each box's centre in its joint's frame ``(B, 3)`` [m].
        box_angle: each box's z rotation in its joint's frame ``(B,)`` [rad].
        box_half: each box's half sizes ``(B, 3)`` [m].
        lower, upper: joint limits ``(3,)`` [rad].
    """

    base: np.ndarray
    rho: np.ndarray
    offsets: np.ndarray
    box_link: np.ndarray
    box_center: np.ndarray
    box_angle: np.ndarray
    box_half: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    n_links = 3

    @functools.cached_property
    def _one_box_per_link(self) -> bool:
        return len(self.box_link) == self.n_links and bool(
            np.array_equal(self.box_link, np.arange(self.n_links)))

    @classmethod
    def from_robot(cls, robot) -> PlanarArm:
        """Read the geometry of a planar 3R robot (``planar3r`` or one built alike).

        Raises:
            ModelError: the robot is not a 3R arm turning about z with box collision links
                in the x-y plane and task axes (0, 1).
        """
        import coal

        model = robot.model
        name = robot.name
        if model.nq != 3 or model.njoints != 4 or tuple(robot.task_axes) != (0, 1):
            raise ModelError(f"robot '{name}': the closed-form planar geometry (the "
                             "self-motion scan, the suite's oracle) needs a planar 3R arm "
                             f"with task axes (0, 1); got {model.nq} joints, task axes "
                             f"{tuple(robot.task_axes)}")
        rho, trans = [], []
        for j in range(1, 4):
            if model.joints[j].shortname() != "JointModelRZ":
                raise ModelError(f"robot '{name}': joint {j} does not turn about z "
                                 f"({model.joints[j].shortname()}); the closed-form "
                                 "geometry is planar")
            M = model.jointPlacements[j]
            rho.append(_z_angle(M.rotation, f"joint {j}'s placement", name))
            trans.append(M.translation)
        if int(model.frames[robot.tip_id].parentJoint) != 3:
            raise ModelError(f"robot '{name}': the tip frame must hang on joint 3")
        tip = model.frames[robot.tip_id].placement
        _z_angle(tip.rotation, "the tip frame", name)
        for t in (*trans, tip.translation):
            if abs(t[2]) > 1e-9:
                raise ModelError(f"robot '{name}': a joint or the tip lies out of the x-y plane")
        box_link, box_center, box_angle, box_half = [], [], [], []
        geoms = robot.collision_model.geometryObjects
        for i, ids in enumerate(robot.link_geometry_ids()):
            if not ids:
                raise ModelError(f"robot '{name}': link {i + 1} has no collision geometry")
            for k in ids:
                g = geoms[k]
                if not isinstance(g.geometry, coal.Box):
                    raise ModelError(f"robot '{name}': collision object '{g.name}' is a "
                                     f"{type(g.geometry).__name__}; the oracle handles boxes")
                box_link.append(i)
                box_center.append(np.asarray(g.placement.translation, float))
                box_angle.append(_z_angle(g.placement.rotation, f"'{g.name}'", name))
                box_half.append(np.asarray(g.geometry.halfSide, float))
        return cls(
            base=np.asarray(trans[0][:2], float),
            rho=np.asarray(rho, float),
            offsets=np.array([trans[1][:2], trans[2][:2], tip.translation[:2]], float),
            box_link=np.asarray(box_link, int),
            box_center=np.asarray(box_center, float),
            box_angle=np.asarray(box_angle, float),
            box_half=np.asarray(box_half, float),
            lower=robot.lower,
            upper=robot.upper,
        )

    # -- kinematics ---------------------------------------------------------------------
    def angles(self, q: np.ndarray) -> np.ndarray:
        """Absolute angle of each joint frame ``(..., 3)`` [rad] for postures ``(..., 3)``."""
        th = np.add(q, self.rho)
        th[..., 1] += th[..., 0]  # the running sum, in cumsum's order
        th[..., 2] += th[..., 1]
        return th

    def joint_origins(self, q: np.ndarray) -> np.ndarray:
        """Joint 1, 2, 3 origins and the tip ``(..., 4, 2)`` [m] for postures ``(..., 3)``."""
        th = self.angles(q)
        c, s = _rot(th)
        ox, oy = self.offsets[:, 0], self.offsets[:, 1]
        pts = np.empty(th.shape[:-1] + (4, 2))
        pts[..., 0, :] = self.base
        pts[..., 1:, 0] = c * ox - s * oy  # each link's step, then summed from the base
        pts[..., 1:, 1] = s * ox + c * oy
        pts[..., 1, :] += pts[..., 0, :]
        pts[..., 2, :] += pts[..., 1, :]
        pts[..., 3, :] += pts[..., 2, :]
        return pts

    def link_point(self, q: np.ndarray, link: int, frac: float) -> np.ndarray:
        """Point at fraction ``frac`` from the start to the end of ``link`` (0-2) ``(..., 2)``."""
        o = self.joint_origins(q)
        return o[..., link, :] + frac * (o[..., link + 1, :] - o[..., link, :])

    def self_motion(self, x: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Postures that put the tip at ``x``, for each last-link angle ``phi``, two elbows.

        The wrist (joint 3's origin) is w = x - R(phi) p_tip; the first two links reach it
        by the closed-form 2R inverse kinematics, elbow angle +acos (branch 0) or -acos
        (branch 1). phi is the absolute angle of joint 3's frame (q1 + q2 + q3 when the
        placements carry no rotation).

        Args:
            x: tip positions ``(T, 2)`` [m].
            phi: last-link angles ``(P,)`` [rad].

        Returns:
            q ``(T, 2, P, 3)`` [rad], wrapped to [-pi, pi], and ``reached`` ``(T, 2, P)``:
            whether the wrist lies inside the first two links' annulus (where it does not,
            q holds the nearest stretched or folded posture and must not be used).
        """
        x = np.asarray(x, float)[:, None, :]  # (T, 1, 2)
        phi = np.asarray(phi, float)  # (P,)
        c, s = _rot(phi)
        tx, ty = self.offsets[2]
        wx = x[..., 0] - (c * tx - s * ty) - self.base[0]  # (T, P)
        wy = x[..., 1] - (s * tx + c * ty) - self.base[1]
        (l1, a2), (l2, a3) = ((math.hypot(*p), math.atan2(p[1], p[0])) for p in self.offsets[:2])
        cd = (wx * wx + wy * wy - l1 * l1 - l2 * l2) / (2 * l1 * l2)
        reached = np.abs(cd) <= 1.0
        cd = np.minimum(np.maximum(cd, -1.0), 1.0)  # np.clip's values, with less overhead
        d = np.arccos(cd)  # elbow angle of branch 0 (>= 0); branch 1 has -d
        e = np.arctan2(l2 * np.sqrt(1.0 - cd * cd), l1 + l2 * cd)  # its share of the wrist angle
        aw = np.arctan2(wy, wx)
        T, P = cd.shape
        q = np.empty((T, 2, P, 3))
        for br, sg in ((0, 1.0), (1, -1.0)):
            th1 = aw - sg * e - a2
            th2 = th1 + a2 + sg * d - a3
            q[:, br, :, 0] = th1 - self.rho[0]
            q[:, br, :, 1] = th2 - th1 - self.rho[1]
            q[:, br, :, 2] = phi - th2 - self.rho[2]
        q -= (2 * math.pi) * np.rint(q / (2 * math.pi))
        return q, np.broadcast_to(reached[:, None, :], (T, 2, P))

    def elbow(self, q: np.ndarray) -> np.ndarray:
        """Signed elbow angle of :meth:`self_motion` ``(...,)``: >= 0 on branch 0, <= 0 on 1."""
        a2, a3 = (math.atan2(p[1], p[0]) for p in self.offsets[:2])
        return wrap(np.asarray(q)[..., 1] + self.rho[1] + a3 - a2)

    # -- clearance ----------------------------------------------------------------------
    def clearance(self, q: np.ndarray, centers: np.ndarray, radii: np.ndarray,
                  backend: str = "numpy") -> np.ndarray:
        """Signed surface distance from obstacle spheres to each link ``(..., K, 3)`` [m].

        Args:
            q: postures ``(..., 3)``.
            centers: sphere centres ``(..., K, 3)``, broadcastable against ``q``'s batch.
            radii: ``(K,)`` [m].
            backend: "numpy" (the reference) or "numba" (:func:`wholearm._fast.box_clearance`
                after the same numpy sines and cosines: the same values, bit for bit, without
                the temporaries of the broadcast).
        """
        centers = np.asarray(centers, float)
        radii = np.asarray(radii, float)
        if backend == "numba":
            return self._clearance_compiled(np.asarray(q, float), centers, radii)
        th = self.angles(q)  # (..., 3)
        o = self.joint_origins(q)  # (..., 4, 2)
        # Every box at once (..., B, K): the same arithmetic per element as box by box.
        i = self.box_link
        ang = th[..., i]  # (..., B)
        c, s = _rot(ang)
        bc, h = self.box_center, self.box_half
        cx = o[..., i, 0] + (c * bc[:, 0] - s * bc[:, 1])  # (..., B) box centres
        cy = o[..., i, 1] + (s * bc[:, 0] + c * bc[:, 1])
        rx = centers[..., None, :, 0] - cx[..., None]  # (..., B, K)
        ry = centers[..., None, :, 1] - cy[..., None]
        ca, sa = _rot(ang + self.box_angle)
        ca, sa = ca[..., None], sa[..., None]
        ax = np.abs(ca * rx + sa * ry) - h[:, 0, None]  # per box axis: distance beyond the face
        ay = np.abs(ca * ry - sa * rx) - h[:, 1, None]
        az = np.abs(centers[..., None, :, 2] - bc[:, 2, None]) - h[:, 2, None]  # no q: planar
        outside = np.sqrt(np.maximum(ax, 0.0) ** 2 + np.maximum(ay, 0.0) ** 2
                          + np.maximum(az, 0.0) ** 2)
        inside = np.maximum(np.maximum(ax, ay), az)
        signed = np.where(inside > 0, outside, inside) - radii  # (..., B, K)
        signed = np.swapaxes(signed, -1, -2)  # (..., K, B)
        if self._one_box_per_link:
            return signed
        out = np.full(signed.shape[:-1] + (self.n_links,), np.inf)
        for b in range(len(i)):
            out[..., i[b]] = np.minimum(out[..., i[b]], signed[..., b])
        return out

    def _clearance_compiled(self, q: np.ndarray, centers: np.ndarray,
                            radii: np.ndarray) -> np.ndarray:
        """:meth:`clearance` with numpy's sines and cosines and the rest compiled
        (:func:`wholearm._fast.box_clearance`), over the broadcast batch."""
        from . import _fast

        K = len(radii)
        if centers.ndim == 2:  # one set of obstacles for every posture (the scan's)
            batch = q.shape[:-1]
            qf = q.reshape(-1, 3)
        else:
            batch = np.broadcast_shapes(q.shape[:-1], centers.shape[:-2])
            qf = np.broadcast_to(q, batch + (3,)).reshape(-1, 3)
        Nb = len(qf)
        th = self.angles(qf)
        c, s = _rot(th)  # as in joint_origins
        ang = np.ascontiguousarray(th[:, self.box_link])  # one compiled signature
        cb, sb = (c, s) if self._one_box_per_link else _rot(ang)
        ca, sa = _rot(ang + self.box_angle)
        cen = (centers.reshape(1, K, 3) if centers.ndim == 2 else np.ascontiguousarray(
            np.broadcast_to(centers, batch + (K, 3))).reshape(Nb, K, 3))
        out = np.full((Nb, K, self.n_links), np.inf)
        _fast.box_clearance(c, s, cb, sb, ca, sa, np.asarray(self.base, float),
                            self.offsets, cen, radii, self._box_link64, self.box_center,
                            self.box_half, out)
        return out.reshape(batch + (K, self.n_links))

    @functools.cached_property
    def _box_link64(self) -> np.ndarray:
        return np.ascontiguousarray(self.box_link, np.int64)


def _z_angle(R: np.ndarray, what: str, name: str) -> float:
    R = np.asarray(R, float)
    if abs(R[2, 2] - 1.0) > 1e-9:
        raise ModelError(f"robot '{name}': {what} is rotated out of the x-y plane")
    return math.atan2(R[1, 0], R[0, 0])
