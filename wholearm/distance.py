"""Whole-arm distances: obstacle spheres or capsules against each link's collision geometry
(coal).

One query places the obstacles, runs every link-obstacle pair in C++ (Pinocchio's
``computeDistances`` over coal's signed distance) and returns, for every obstacle k and
link i, a frozen :class:`Clearances`: the signed clearance c_ki [m] (surface to surface,
negative inside), the witness points on the link and on the obstacle, the unit normal n
(link to obstacle) and the gradient ``dc_ki/dq = -n^T J_p(w)`` at the link's witness
point w. This is the whole-arm e_o of the obstacle term (19)-(20) (``distance =
"whole-arm"``, :class:`wholearm.objective.ClearanceTerm`); ``potential-field`` and the run's
metrics read the same query.

An obstacle is a sphere, or with a half-axis h (``segments``) a capsule: the points within
its radius of the segment from centre - h to centre + h (``coal.Capsule``, its axis fixed in
the world). The gradient is the same expression for both: the obstacle does not move with q.

Link i owns the collision objects attached to the joint that carries it
(:meth:`Robot.link_geometry_ids`). A link with several objects reports the nearest one: its
clearance is the smallest, and the witness points, normal and gradient are that object's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from .exceptions import ParameterError
from .robot import Robot
from .schema import finite


@dataclass(frozen=True)
class Clearances:
    """The result of one whole-arm query (K obstacles, L links, n joints); read-only arrays.

    Attributes:
        clearance: signed surface-to-surface distance ``(K, L)`` [m]; negative inside.
        witness_link: nearest point on the link, in the world ``(K, L, 3)`` [m].
        normal: unit normal from the link to the obstacle ``(K, L, 3)``.
        gradient: ``dc/dq`` ``(K, L, n)`` [m/rad], or an empty ``(K, L, 0)`` array when the
            query was asked for clearances only.
        geometry: the collision object of the link that is nearest ``(K, L)`` (an index
            into the robot's ``collision_model.geometryObjects``).
        min: the smallest clearance [m] (NaN without obstacles).
    """

    clearance: np.ndarray
    witness_link: np.ndarray
    normal: np.ndarray
    gradient: np.ndarray
    geometry: np.ndarray
    min: float

    def __post_init__(self) -> None:
        for a in (self.clearance, self.witness_link, self.normal, self.gradient,
                  self.geometry):
            if a.flags.writeable:  # the query's arrays are read-only already
                a.flags.writeable = False

    @property
    def witness_obstacle(self) -> np.ndarray:
        """Nearest point on the obstacle's surface ``(K, L, 3)`` [m]: ``w + c n`` (coal's
        second witness point, to round-off)."""
        out = self.witness_link + self.clearance[..., None] * self.normal
        out.flags.writeable = False
        return out


_NONE = np.zeros(0)


class WholeArmDistance:
    """The whole-arm distance query of one robot, for obstacle spheres (or capsules) of given
    radii.

    The geometry model (the arm's collision objects, one sphere or capsule per obstacle and
    one signed-distance pair per link object and obstacle) is built on the first query and
    again only when the number of obstacles or the capsules' half-axes change; new radii
    (compared by value, so an array changed in place counts) are set on the shapes. Its
    ``gmodel``, ``gdata`` and ``obstacle_objects`` are public, for a caller that times the
    bare Pinocchio calls (``wholearm bench``).

    ``influence`` [m] (None: off) adds a broad phase: a pair whose bounding spheres (each
    link object's, from its local AABB, and the obstacle's) are farther apart than it is not
    computed by coal; it reports the bounding spheres' distance, a lower bound of its
    clearance above ``influence``, with a zero gradient. Pairs nearer than that are
    computed in full, so every clearance up to ``influence`` is exact.

    ``far_field`` [m] (None: off) is a broad phase for a query that is repeated along a
    motion, as in a control loop, and whose far pairs still count (the linear obstacle
    potential). A pair whose bounding spheres are farther apart than ``far_field`` is held:
    its clearance, normal and gradient are those of the link's witness point of its last
    full computation, fixed on the link object. That is an upper bound of its clearance,
    and within ``2 far_drift`` of it while the obstacle has moved less than ``far_drift``
    [m] in the link object's frame since (the clearance is 1-Lipschitz in the obstacle's
    position). A held pair that has moved more is computed again, the most moved first and
    at most ``far_budget`` a query; at rest none is. Every pair nearer than ``far_field``,
    and so every clearance up to it, is computed in full at each query. Queries at
    unrelated states (a scan over postures) must not use it.

    Raises:
        ParameterError: a link carries no collision geometry, a bad ``influence``,
            ``far_field``, ``far_drift`` or ``far_budget``, or both broad phases at once.
    """

    def __init__(self, robot: Robot, influence: float | None = None,
                 far_field: float | None = None, far_drift: float = 0.001,
                 far_budget: int = 8):
        if influence is not None and not (finite(influence) and influence > 0):
            raise ParameterError(f"influence must be positive and finite, got {influence}",
                                 parameter="influence")
        if far_field is not None and not (finite(far_field) and far_field > 0):
            raise ParameterError(f"far_field must be positive and finite, got {far_field}",
                                 parameter="far_field")
        if far_field is not None and influence is not None:
            raise ParameterError("influence and far_field are two broad phases; give one",
                                 parameter="far_field")
        if not (finite(far_drift) and far_drift > 0):
            raise ParameterError(f"far_drift must be positive and finite, got {far_drift}",
                                 parameter="far_drift")
        if isinstance(far_budget, bool) or not isinstance(far_budget, (int, np.integer)) \
                or far_budget < 0:
            raise ParameterError(f"far_budget must be a non-negative integer, got "
                                 f"{far_budget}", parameter="far_budget")
        self.influence = influence
        self.far_field = far_field
        self.far_drift = float(far_drift)
        self.far_budget = int(far_budget)
        self._far: np.ndarray = np.zeros(0, dtype=bool)  # the broad phase's skipped pairs
        self.robot = robot
        self.link_geoms = robot.link_geometry_ids()
        for j, ids in zip(robot.link_joint, self.link_geoms, strict=True):
            if not ids:
                raise ParameterError(f"whole-arm distance: no collision geometry on joint "
                                     f"'{robot.model.names[j]}'")
        self.L = len(self.link_geoms)
        self.data = robot.model.createData()  # for queries at a given q
        self._radii: tuple[float, ...] | None = None
        self._seg_val: np.ndarray | None = None
        self._pad = np.zeros(0)
        self._seg: tuple[float, ...] | None = None
        self._half = np.zeros(0)

    def geometry(self, radii: np.ndarray, segments: np.ndarray | None = None
                 ) -> tuple[pin.GeometryModel, pin.GeometryData, list[pin.GeometryObject]]:
        """The geometry model, its data and the obstacle objects for these radii (and
        capsule half-axes)."""
        self._ensure(np.asarray(radii, float), segments)
        return self.gmodel, self.gdata, self.obstacle_objects

    def query(self, obstacles: np.ndarray, radii: np.ndarray, q: np.ndarray | None = None,
              gradient: bool = True, segments: np.ndarray | None = None) -> Clearances:
        """Clearances, witness points, normals and ``dc/dq`` for obstacles ``(K, 3)``.

        ``segments`` ``(K, 3)`` [m] (None: all spheres) is each obstacle's half-axis: a
        non-zero row makes that obstacle a capsule about its centre.

        With ``q`` the kinematics are computed in the query's own data. Without it the
        robot's ``data`` must hold this instant's kinematics and joint Jacobians
        (:meth:`Robot.kinematics`), as in the control step. ``gradient=False`` skips the
        Jacobians (the result's gradient is then empty).

        Raises:
            ParameterError: obstacles, radii and segments do not match, or are not finite.
        """
        if not isinstance(radii, np.ndarray):
            radii = np.asarray(radii, float)
        K = len(radii)
        obstacles = self._checked_obstacles(obstacles, K)
        model = self.robot.model
        if q is None:
            data = self.robot.data
        else:
            q = self._checked_q(q)
            data = self.data
            if gradient:
                pin.computeJointJacobians(model, data, q)
            else:
                pin.forwardKinematics(model, data, q)
        self._ensure(radii, segments)
        gd = self.gdata
        for o in range(K):
            self.obstacle_objects[o].placement.translation = obstacles[o]
        pin.updateGeometryPlacements(model, data, self.gmodel, gd)
        far: np.ndarray | None = None
        lb = centre = _NONE  # read only where far is set
        if self.influence is not None and K:
            far, lb, centre = self._broad_phase(obstacles)
        elif self.far_field is not None and K:
            return self._query_far_field(obstacles, radii, data, gradient)
        pin.computeDistances(self.gmodel, gd)  # the (active) link-obstacle pairs, coal
        results = gd.distanceResults
        L = self.L
        P = len(self.pair_geom)
        multi = self._multi
        cand = self._cand  # (K, L, M) each link's pairs, padded with P
        if multi:  # the nearest of a link's objects: coal's distance, or the lower bound
            dist = np.full(P + 1, np.inf)
            if far is not None:
                dist[:P] = lb
            for p_ in (range(P) if far is None else np.flatnonzero(~far).tolist()):
                dist[p_] = results[p_].min_distance
            pk = np.take_along_axis(cand, dist[cand].argmin(axis=2)[..., None], axis=2)[..., 0]
        else:
            pk = cand[..., 0]
        if far is None:  # every chosen pair from coal (the control step's case)
            A, g6 = self._rows(results, pk.ravel().tolist())
            return self._result(A.reshape(K, L, 7), g6.reshape(K, L, 6) if gradient else None,
                                pk, data)
        # the influence broad phase: the pairs beyond it are not computed by coal
        A = np.empty((K, L, 7))  # per obstacle and link: c, the link's witness w, normal n
        g6 = np.zeros((K, L, 6))  # and the 6-vector of dc/dq
        skipped = far[pk]
        if skipped.any():  # not computed by coal: the bounding spheres, a zero gradient
            pf = pk[skipped]
            w = centre[pf]
            nv = obstacles[np.nonzero(skipped)[0]] - w
            nv = nv / np.maximum(np.linalg.norm(nv, axis=1), 1e-12)[:, None]
            A[skipped] = np.column_stack([lb[pf], w + self._bs_r[self._pair_gi[pf]][:, None] * nv,
                                          nv])
        where = np.nonzero(~skipped)
        todo = pk[where].tolist()
        if todo:
            A[where], g6[where] = self._rows(results, todo)
        return self._result(A, g6 if gradient else None, pk, data)

    @staticmethod
    def _rows(results, pairs: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """coal's results of ``pairs``: rows (c, the link's witness w, normal n) ``(M, 7)``
        and the 6-vectors of dc/dq ``(M, 6)``."""
        rows = []
        grads = []
        for p_ in pairs:
            res = results[p_]
            wx, wy, wz = res.getNearestPoint1().tolist()  # witness point on the link
            nx, ny, nz = res.normal.tolist()  # unit normal, link -> obstacle
            rows.append((res.min_distance, wx, wy, wz, nx, ny, nz))
            # dc/dq = -n^T J_p(w), J_p = J_v - [w]x J_w, so n^T J_p = [n, w x n] . J
            grads.append((-nx, -ny, -nz, wz * ny - wy * nz, wx * nz - wz * nx,
                          wy * nx - wx * ny))
        return np.array(rows, float), np.array(grads, float)

    def _result(self, A: np.ndarray, g6: np.ndarray | None, pk: np.ndarray,
                data: pin.Data) -> Clearances:
        """The frozen result from each obstacle's and link's chosen pair ``pk`` ``(K, L)``,
        its row ``A`` (c, the link's witness w, normal n) and its 6-vector ``g6`` of dc/dq
        (None: no gradient)."""
        K, L = pk.shape
        cmin = float("nan") if K == 0 else float(A[:, :, 0].min())
        A.flags.writeable = False  # and so the views of it in the result
        if g6 is not None:
            # data.J holds every joint's WORLD Jacobian column; a joint's Jacobian keeps its
            # supporting columns (the mask).
            mask = self._masks[self._pair_mask_arr[pk]] if self._multi else self._mask_K
            de = (g6 @ data.J) * mask
        else:
            de = np.empty((K, L, 0))
        de.flags.writeable = False
        if self._multi:  # links with several objects: which one is the nearest
            nearest = self._pair_geom_arr[pk]
            nearest.flags.writeable = False
        else:  # shared between results: read-only
            nearest = self._geom_first
        return Clearances(A[:, :, 0], A[:, :, 1:4], A[:, :, 4:7], de, nearest, cmin)

    def _checked_obstacles(self, obstacles: np.ndarray, K: int) -> np.ndarray:
        """The obstacle centres as a finite ``(K, 3)`` array, or a ParameterError."""
        obstacles = np.asarray(obstacles, float)
        if obstacles.shape != (K, 3) or not all(map(math.isfinite, obstacles.flat)):
            raise ParameterError(f"obstacles must be {K} finite points (K, 3) to match the "
                                 f"{K} radii, got shape {obstacles.shape}")
        return obstacles

    def _checked_q(self, q: np.ndarray) -> np.ndarray:
        """q as a finite ``(nq,)`` array, or a ParameterError."""
        nq = self.robot.model.nq
        q = np.asarray(q, float)
        if q.shape != (nq,) or not np.isfinite(q).all():
            raise ParameterError(f"q must be {nq} finite values, got shape {q.shape}")
        return q

    def min_clearance(self, obstacles: np.ndarray, radii: np.ndarray, q: np.ndarray,
                      offset: np.ndarray | None = None, bound: float = math.inf,
                      segments: np.ndarray | None = None) -> float:
        """``min(bound, min_ki (c_ki + offset_k))`` [m] at q: the smallest clearance alone,
        the same value as from :meth:`query` (bit for bit with spheres; with capsules to
        GJK's tolerance, as GJK starts from its last guess), found by computing the pairs
        in the order of
        their bounding spheres' distance (+ offset) and stopping at the first whose bound
        is no smaller than the smallest found (nor than ``bound``). The broad phases do not
        act here; the query's own data holds q's kinematics afterwards.

        Raises:
            ParameterError: obstacles, radii, offsets and segments do not match, or are not
                finite.
        """
        radii = np.asarray(radii, float)
        K = len(radii)
        obstacles = self._checked_obstacles(obstacles, K)
        off = np.zeros(K) if offset is None else np.asarray(offset, float)
        if off.shape != (K,) or not np.isfinite(off).all():
            raise ParameterError(f"offset must be {K} finite values, got shape {off.shape}",
                                 parameter="offset")
        model = self.robot.model
        q = self._checked_q(q)
        best = float(bound)
        if K == 0:
            return best
        self._ensure(radii, segments)
        for o in range(K):
            self.obstacle_objects[o].placement.translation = obstacles[o]
        pin.forwardKinematics(model, self.data, q)
        gm, gd = self.gmodel, self.gdata
        pin.updateGeometryPlacements(model, self.data, gm, gd)
        po = self._pair_obst
        lb = self._bounds(obstacles, *self._placements())[0] + off[po]
        order = np.argsort(lb, kind="stable")
        for p_, b in zip(order.tolist(), lb[order].tolist(), strict=True):
            if b >= best:
                break  # this pair and every later one are no nearer
            c = pin.computeDistance(gm, gd, p_).min_distance + off[po[p_]]
            if c < best:
                best = float(c)
        return best

    def clearances(self, obstacles: np.ndarray, radii: np.ndarray, q: np.ndarray,
                   segments: np.ndarray | None = None) -> np.ndarray:
        """The clearances ``(..., K, L)`` [m] at postures q ``(..., nq)`` with obstacles
        ``(..., K, 3)`` (one set per posture): :meth:`query`'s ``clearance`` (every pair
        computed by coal, the nearest of a link's objects, the same values), without its
        witness points, normals and gradient, for the metrics' pass over a run. The inputs
        are checked once. The broad phases do not act here; the query's own data holds the
        last posture's kinematics afterwards.

        Raises:
            ParameterError: q, obstacles, radii and segments do not match, or are not finite.
        """
        radii = np.asarray(radii, float)
        K, nq = len(radii), self.robot.model.nq
        q = np.asarray(q, float)
        obstacles = np.asarray(obstacles, float)
        batch = q.shape[:-1]
        if q.shape[-1:] != (nq,) or not np.isfinite(q).all():
            raise ParameterError(f"q must be finite postures (..., {nq}), got shape {q.shape}")
        if obstacles.shape != batch + (K, 3) or not np.isfinite(obstacles).all():
            raise ParameterError(f"obstacles must be finite points {batch + (K, 3)} to match "
                                 f"q and the {K} radii, got shape {obstacles.shape}")
        self._ensure(radii, segments)
        N = math.prod(batch)
        out = np.empty((N, K, self.L))
        if K == 0 or N == 0:
            return out.reshape(batch + (K, self.L))
        if self._far.any():  # every pair, exactly
            self._deactivate(np.zeros(len(self._far), bool))
        model, data, gm, gd = self.robot.model, self.data, self.gmodel, self.gdata
        objs = self.obstacle_objects
        results = gd.distanceResults
        cand = self._cand if self._multi else self._cand[..., 0]
        dist = np.empty(len(self.pair_geom) + 1)
        dist[-1] = np.inf  # the padding of _cand
        qf, of = q.reshape(N, nq), obstacles.reshape(N, K, 3)
        for k in range(N):
            for o in range(K):
                objs[o].placement.translation = of[k, o]
            pin.forwardKinematics(model, data, qf[k])
            pin.updateGeometryPlacements(model, data, gm, gd)
            pin.computeDistances(gm, gd)
            dist[:-1] = [res.min_distance for res in results]
            out[k] = dist[cand].min(axis=2) if self._multi else dist[cand]
        return out.reshape(batch + (K, self.L))

    def _query_far_field(self, obstacles: np.ndarray, radii: np.ndarray, data: pin.Data,
                         gradient: bool) -> Clearances:
        """:meth:`query` with the ``far_field`` broad phase (placements already updated)."""
        gd = self.gdata
        Rp, tp = self._placements()
        lb, _ = self._bounds(obstacles, Rp, tp)
        po = self._pair_obst
        xo = obstacles[po]
        # the obstacle in each pair's link-object frame (a capsule: its centre and half-axis)
        y = np.einsum("pji,pj->pi", Rp, xo - tp)
        dy = y - self._y0
        drift = np.sqrt(np.einsum("pa,pa->p", dy, dy))
        if self._seg is not None:
            hl = np.einsum("pji,pj->pi", Rp, self._seg_arr[po])
            dh = hl - self._h0
            drift += np.sqrt(np.einsum("pa,pa->p", dh, dh))  # bounds both ends' drift
        held = (lb > self.far_field) & self._cached  # pairs read from their witness point
        stale = np.flatnonzero(held & (drift > self.far_drift))
        if len(stale) > self.far_budget:  # the most moved first
            stale = stale[np.argsort(-drift[stale], kind="stable")[:self.far_budget]]
        held[stale] = False
        P = len(lb)
        self._deactivate(held)
        self._far_lb = lb
        pin.computeDistances(self.gmodel, gd)  # the active pairs, coal
        # Every pair from its held witness point w: c = |x - w| - r, x the obstacle's point
        # nearest w (its centre, or on a capsule's axis); then the active pairs from coal.
        Ap = np.empty((P + 1, 7))  # per pair: c, the link's witness w, normal n; P: padding
        Ap[P] = (np.inf, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
        w = np.einsum("pij,pj->pi", Rp, self._witness) + tp
        if self._seg is not None:
            h = self._seg_arr[po]
            hh = np.einsum("pa,pa->p", h, h)
            s_ = np.clip(np.einsum("pa,pa->p", w - xo, h) / np.where(hh > 0, hh, 1.0),
                         -1.0, 1.0)
            xo = xo + s_[:, None] * h
        d = xo - w
        dn = np.sqrt(np.einsum("pa,pa->p", d, d))
        Ap[:P, 0] = dn - radii[po]
        Ap[:P, 1:4] = w
        Ap[:P, 4:7] = d / np.maximum(dn, 1e-12)[:, None]
        act = np.flatnonzero(~held)
        results = gd.distanceResults
        rows = []
        for p_ in act.tolist():
            res = results[p_]
            rows.append((res.min_distance, *res.getNearestPoint1().tolist(),
                         *res.normal.tolist()))
        if rows:
            Ap[act] = rows
        # the active pairs' witness points, held on their link objects, and where the
        # obstacle was then
        self._witness[act] = np.einsum("pji,pj->pi", Rp[act], Ap[act, 1:4] - tp[act])
        self._y0[act] = y[act]
        if self._seg is not None:
            self._h0[act] = hl[act]
        self._cached[act] = True
        cand = self._cand
        if self._multi:  # the nearest of a link's objects
            ki, li = self._kl_index
            pk = cand[ki, li, Ap[:, 0][cand].argmin(axis=2)]
        else:
            pk = cand[..., 0]
        A = Ap[pk]  # (K, L, 7)
        g6 = None
        if gradient:  # dc/dq = -n^T J_p(w) = -[n, w x n] . J, as in query
            wx, wy, wz, nx, ny, nz = (A[:, :, j] for j in range(1, 7))
            g6 = np.empty(A.shape[:2] + (6,))
            g6[:, :, :3] = -A[:, :, 4:7]
            g6[:, :, 3] = wz * ny - wy * nz
            g6[:, :, 4] = wx * nz - wz * nx
            g6[:, :, 5] = wy * nx - wx * ny
        return self._result(A, g6, pk, data)

    def _placements(self) -> tuple[np.ndarray, np.ndarray]:
        """Each pair's link-object placement in the world (from the geometry data): its
        rotation ``(P, 3, 3)`` and translation ``(P, 3)``."""
        oMg = self.gdata.oMg
        H = np.array([oMg[g].homogeneous for g in self._bs_geom])[self._pair_gi]
        return H[:, :3, :3], H[:, :3, 3]

    def _bounds(self, obstacles: np.ndarray, Rp: np.ndarray,
                tp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each pair's bounding spheres' distance ``(P,)`` [m] (the link object's, from its
        local AABB, and the obstacle's): a lower bound of its clearance; and the link
        object's bounding-sphere centre ``(P, 3)``."""
        centre = np.einsum("pij,pj->pi", Rp, self._pair_c) + tp
        d = obstacles[self._pair_obst] - centre
        return np.sqrt(np.einsum("pa,pa->p", d, d)) - self._pad, centre

    def _broad_phase(self, obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Which pairs are beyond ``influence`` (then deactivated for coal), the bounding
        spheres' distance of each pair, and the link object's bounding-sphere centre."""
        lb, centre = self._bounds(obstacles, *self._placements())
        far = lb > self.influence
        self._deactivate(far)
        return far, lb, centre

    def _deactivate(self, skipped: np.ndarray) -> None:
        """Deactivate for coal the pairs ``skipped`` ``(P,)`` and activate the others,
        toggling only those that change (:attr:`_far` holds the state)."""
        gd = self.gdata
        for k in np.nonzero(skipped != self._far)[0].tolist():
            if skipped[k]:
                gd.deactivateCollisionPair(k)
            else:
                gd.activateCollisionPair(k)
        self._far = skipped

    def _ensure(self, radii: np.ndarray, segments: np.ndarray | None = None) -> None:
        """A geometry model with one sphere or capsule per obstacle and a pair per link
        geometry. Radii are compared by value at every query (a caller may change its
        array in place, as an inflated estimate does); new radii with the same obstacles
        and half-axes are set on the shapes, other changes rebuild the model."""
        key = tuple(float(x) for x in radii)
        held = self._seg_val
        if key == self._radii and (segments is None if held is None
                                   else segments is not None
                                   and np.array_equal(segments, held)):
            return
        if segments is None:
            seg_key: tuple[float, ...] | None = None
        else:
            seg = np.asarray(segments, float)
            if seg.shape != (len(key), 3) or not np.all(np.isfinite(seg)):
                raise ParameterError(f"segments must be {len(key)} finite half-axes (K, 3) "
                                     f"to match the radii, got shape {seg.shape}",
                                     parameter="segments")
            seg_key = tuple(seg.ravel().tolist()) if np.any(seg != 0) else None
        if not all(np.isfinite(r) and r >= 0 for r in key):
            raise ParameterError(f"obstacle radii must be finite and non-negative, got {key}")
        self._seg_val = None if segments is None else np.array(segments, float)
        if key == self._radii and seg_key == self._seg:
            return
        if self._radii is not None and len(key) == len(self._radii) and seg_key == self._seg:
            self._set_radii(key)  # the same obstacles: the model stays
            return
        half = np.zeros(len(key)) if seg_key is None else \
            np.linalg.norm(np.reshape(seg_key, (-1, 3)), axis=1)
        gm = self.robot.collision_model.copy()
        # Only link-obstacle pairs: a model may come with self-collision pairs (an SRDF's),
        # which would shift the pair indices and cost a query each.
        gm.removeAllCollisionPairs()
        obs_ids: list[int] = []
        self.pairs: list[list[list[int]]] = []
        for k, r in enumerate(key):
            if half[k] > 0:  # coal's capsule lies along its local z
                assert seg_key is not None
                h = np.asarray(seg_key[3 * k:3 * k + 3]) / half[k]
                rot = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), h).matrix()
                obj = pin.GeometryObject(f"obstacle_{k}", 0, pin.SE3(rot, np.zeros(3)),
                                         coal.Capsule(r, 2.0 * half[k]))
            else:
                obj = pin.GeometryObject(f"obstacle_{k}", 0, pin.SE3.Identity(),
                                         coal.Sphere(r))
            obs_ids.append(gm.addGeometryObject(obj))
        for oid in obs_ids:
            per_link = []
            for ids in self.link_geoms:  # links on the same joint share their pairs
                idx = []
                for gid in ids:
                    cp = pin.CollisionPair(gid, oid)
                    gm.addCollisionPair(cp)
                    idx.append(int(gm.findCollisionPair(cp)))
                per_link.append(idx)
            self.pairs.append(per_link)
        #: the link's collision object of each pair
        self.pair_geom = [int(cp.first) for cp in gm.collisionPairs]
        pair_joint = [gm.geometryObjects[g].parentJoint for g in self.pair_geom]
        self.gmodel, self.gdata = gm, pin.GeometryData(gm)
        for req in self.gdata.distanceRequests:
            req.enable_signed_distance = True
        self._radii = key
        self._seg, self._half = seg_key, half
        self.obstacle_objects = [gm.geometryObjects[i] for i in obs_ids]
        model = self.robot.model
        # Support mask of each joint: which columns of data.J act on a point of that joint.
        joints = sorted(set(pair_joint))
        self._masks = np.zeros((len(joints), model.nv))
        for row, j in enumerate(joints):
            for s_ in model.supports[j]:
                if s_ > 0:
                    jm = model.joints[s_]
                    self._masks[row, jm.idx_v : jm.idx_v + jm.nv] = 1.0
        self._pair_mask = [joints.index(j) for j in pair_joint]
        K = len(key)
        self._mask_idx = np.array([[self._pair_mask[pl[0]] for pl in po] for po in self.pairs],
                                  dtype=int).reshape(K, self.L)
        self._mask_K = self._masks[self._mask_idx]
        self._geom_first = np.array([[self.pair_geom[pl[0]] for pl in po] for po in self.pairs],
                                    dtype=np.intp).reshape(K, self.L)
        self._geom_first.flags.writeable = False
        self._multi = any(len(pl) > 1 for po in self.pairs for pl in po)
        # each obstacle's and link's pairs (K, L, M), padded with the index P (distance inf)
        M = max((len(pl) for po in self.pairs for pl in po), default=1)
        P = len(self.pair_geom)
        self._cand = np.full((K, self.L, M), P, dtype=np.intp)
        for o, po in enumerate(self.pairs):
            for i, pl in enumerate(po):
                self._cand[o, i, :len(pl)] = pl
        self._pair_mask_arr = np.array(self._pair_mask + [0], dtype=np.intp)
        self._pair_geom_arr = np.array(self.pair_geom + [-1], dtype=np.intp)
        # The broad phase's bounding spheres: each link object's, from its local AABB.
        self._bs_geom = sorted(set(self.pair_geom))
        cs, rs = [], []
        for g in self._bs_geom:
            geo = gm.geometryObjects[g].geometry
            geo.computeLocalAABB()
            cs.append(np.array(geo.aabb_center, float))
            rs.append(float(geo.aabb_radius))
        self._bs_r = np.array(rs)
        self._pair_gi = np.array([self._bs_geom.index(g) for g in self.pair_geom], dtype=int)
        # each pair's link object's bounding-sphere centre, in that object's frame
        self._pair_c = np.array(cs, float).reshape(-1, 3)[self._pair_gi]
        self._pair_obst = np.empty(len(self.pair_geom), dtype=int)
        for o, po in enumerate(self.pairs):
            for pl in po:
                self._pair_obst[pl] = o
        self._far = np.zeros(len(self.pair_geom), dtype=bool)  # all pairs active
        # The far field's state: each pair's held witness point (link object frame).
        self._seg_arr = np.zeros((K, 3)) if seg_key is None else np.reshape(seg_key, (K, 3))
        self._witness = np.zeros((len(self.pair_geom), 3))
        self._cached = np.zeros(len(self.pair_geom), dtype=bool)
        self._y0 = np.zeros((len(self.pair_geom), 3))
        self._h0 = np.zeros((len(self.pair_geom), 3))
        self._kl_index = np.ogrid[:K, :self.L]
        self._set_pad()

    def _set_radii(self, key: tuple[float, ...]) -> None:
        """New radii on the obstacles' shapes (a sphere's or a capsule's radius), the model
        and its pairs unchanged."""
        for obj, r in zip(self.obstacle_objects, key, strict=True):
            obj.geometry.radius = r
        self._radii = key
        self._set_pad()

    def _set_pad(self) -> None:
        """Each pair's bounding spheres' radii summed: the link object's, the obstacle's
        and its half-axis (:meth:`_bounds`)."""
        po = self._pair_obst
        self._pad = self._bs_r[self._pair_gi] + np.asarray(self._radii)[po] + self._half[po]
