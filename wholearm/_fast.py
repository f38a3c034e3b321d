"""Optional compiled kernels for the avoiding controller's hot loop (extra ``fast``: numba).

The numpy code in :mod:`wholearm.closed_loop`, :mod:`wholearm.sensitivity` and
:mod:`wholearm.avoidance.gradient_flow` is the reference implementation. When numba is
installed, these kernels do the same arithmetic in compiled calls, which removes the
Python overhead of some sixty small numpy operations per control step: the loop's Jacobians
(13), the sensitivity step (14), one kernel per term of the objective (20) (each term hands
its kernel and arguments over, :meth:`wholearm.objective.Term.kernel`) and the flow's step
(10). The Pinocchio and coal calls are the same either way. Each controller chooses its
backend (``backend="numba"`` or ``"numpy"``); ``tests/test_fast.py`` checks that both agree
to round-off. Set ``WHOLEARM_NO_NUMBA=1`` to make numpy the default.
"""

from __future__ import annotations

import os

import numpy as np

try:
    if os.environ.get("WHOLEARM_NO_NUMBA"):
        raise ImportError("disabled by WHOLEARM_NO_NUMBA")
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised when numba is absent
    numba = None
    AVAILABLE = False


def njit(cache: bool = True):
    """numba.njit with an on-disk cache, without it where the package folder is read-only."""

    def wrap(f):
        if not AVAILABLE:
            return f
        try:
            return numba.njit(cache=cache)(f)
        except RuntimeError:  # "cannot cache function": no writable __pycache__
            return numba.njit(cache=False)(f)

    return wrap

#: The default backend of the classes that take one: the compiled kernels when numba is
#: installed. A controller chooses its own with ``backend=``; this is only the default.
enabled = AVAILABLE

#: The backends: "numba" (these kernels) and "numpy" (the reference).
BACKENDS = ("numba", "numpy")


def backend(name: str | None = None) -> str:
    """The backend ``name`` checked, or the default one (``enabled``) for None.

    Raises:
        ParameterError: an unknown name, or "numba" when numba is not installed.
    """
    if name is None:
        return "numba" if enabled else "numpy"
    if name not in BACKENDS:
        from .exceptions import ParameterError

        raise ParameterError(f"unknown backend {name!r}; choices: {', '.join(BACKENDS)}",
                             parameter="backend")
    if name == "numba" and not AVAILABLE:
        from .exceptions import ParameterError

        raise ParameterError("backend 'numba' needs numba (the extra 'fast'), which is not "
                             "installed (or WHOLEARM_NO_NUMBA is set); use 'numpy'",
                             parameter="backend")
    return name


@njit(cache=True)
def loop_jacobians(J, T, F, v, Kp, Kd, Ki, dG, use_dG, ddq_dq, ddq_dv, Minv, unsat, fric,
                   Dv, anti_windup, A, B):  # pragma: no cover - compiled
    """Fill A (k, k) and B (k, n) of (13); returns whether q_I integrates. See ClosedLoop.

    ``Dv`` ``(n, n)`` is the damping of the command, d(tau_cmd)/dv = -J^T Kd J - Dv.
    """
    m, n = J.shape
    C = np.zeros((n, 2 * n + m))
    dJv = np.zeros((m, n))
    for a in range(m):
        for j in range(n):
            vj = v[j]
            for l in range(n):
                dJv[a, l] += vj * T[a, j, l]
    for j in range(n):
        for l in range(n):
            acc = 0.0
            accv = 0.0
            for a in range(m):
                acc += F[a] * T[a, j, l] - J[a, j] * (Kp[a] * J[a, l] + Kd[a] * dJv[a, l])
                accv -= J[a, j] * Kd[a] * J[a, l]
            if use_dG:
                acc += dG[j, l]
            accv -= Dv[j, l]
            C[j, l] = acc
            C[j, n + l] = accv
        for a in range(m):
            C[j, 2 * n + a] = J[a, j] * Ki[a]
    allun = True
    for j in range(n):
        if not unsat[j]:
            allun = False
    k = 2 * n + m
    for i in range(n):
        for c in range(k):
            acc = 0.0
            for j in range(n):
                if unsat[j]:
                    acc += Minv[i, j] * C[j, c]
            A[n + i, c] = acc
        for c in range(n):
            A[n + i, c] += ddq_dq[i, c]
            A[n + i, n + c] += ddq_dv[i, c] - Minv[i, c] * fric[c]
            B[n + i, c] = Minv[i, c] if unsat[c] else 0.0
    integrating = (not anti_windup) or allun
    for a in range(m):
        for l in range(n):
            A[2 * n + a, l] = -J[a, l] if integrating else 0.0
    return integrating


@njit(cache=True)
def _matmul(A, B):  # pragma: no cover - compiled
    """``A @ B`` by loops (numba's ``@`` needs SciPy's BLAS), summed in index order."""
    p, q = A.shape
    r = B.shape[1]
    out = np.zeros((p, r))
    for i in range(p):
        for j in range(r):
            acc = 0.0
            for l in range(q):
                acc += A[i, l] * B[l, j]
            out[i, j] = acc
    return out


@njit(cache=True)
def _solve(M, R):  # pragma: no cover - compiled
    """Solve M X = R by Gaussian elimination with partial pivoting; M, R overwritten.

    Returns X ``(k, r)``, or an empty array if M is singular.
    """
    k = M.shape[0]
    r = R.shape[1]
    for col in range(k):
        p = col
        best = abs(M[col, col])
        for i in range(col + 1, k):
            if abs(M[i, col]) > best:
                best = abs(M[i, col])
                p = i
        if best == 0.0 or not np.isfinite(best):
            return np.empty((0, r))
        if p != col:
            for j in range(k):
                M[col, j], M[p, j] = M[p, j], M[col, j]
            for j in range(r):
                R[col, j], R[p, j] = R[p, j], R[col, j]
        inv = 1.0 / M[col, col]
        for i in range(col + 1, k):
            f = M[i, col] * inv
            if f != 0.0:
                for j in range(col, k):
                    M[i, j] -= f * M[col, j]
                for j in range(r):
                    R[i, j] -= f * R[col, j]
    X = np.empty((k, r))
    for i in range(k - 1, -1, -1):
        for j in range(r):
            acc = R[i, j]
            for c in range(i + 1, k):
                acc -= M[i, c] * X[c, j]
            X[i, j] = acc / M[i, i]
    return X


@njit(cache=True)
def sensitivity_step(A, B, S, dt, lam):  # pragma: no cover - compiled
    """Implicit Euler of (14) with forgetting, in place on S; returns False if singular."""
    k, n = S.shape
    M = np.empty((k, k))
    R = np.empty((k, n))
    c = 1.0 + dt * lam
    for i in range(k):
        for j in range(k):
            M[i, j] = -dt * A[i, j]
        M[i, i] += c
        for j in range(n):
            R[i, j] = S[i, j] + dt * B[i, j]
    X = _solve(M, R)
    if X.shape[0] == 0:
        return False
    S[:, :] = X
    return True


@njit(cache=True)
def _integrate(j, step, tau_o, tau_max, saturated, tau_cmd):  # pragma: no cover - compiled
    """tau_o[j] += step, not pushing a saturated joint further (anti-windup), bounded by
    +-tau_max[j]; returns whether the result is finite. See GradientFlow._integrate."""
    if saturated[j] and step * tau_cmd[j] > 0.0:
        step = 0.0
    t = tau_o[j] + step
    if t > tau_max[j]:
        t = tau_max[j]
    elif t < -tau_max[j]:
        t = -tau_max[j]
    tau_o[j] = t
    return np.isfinite(t)


@njit(cache=True)
def tracking_terms(e, J, w, gq, H, hessian):  # pragma: no cover - compiled
    """TrackingTerm: adds ``-w e^T J`` to ``gq`` and, if ``hessian``, ``w J^T J`` to ``H``;
    returns ``1/2 w e^T e``. See objective.py."""
    m, n = J.shape
    it = 0.0
    for a in range(m):
        it += e[a] * e[a]
        for j in range(n):
            gq[j] -= w * e[a] * J[a, j]
            if hessian:
                for l in range(n):
                    H[j, l] += w * J[a, j] * J[a, l]
    return it * (0.5 * w)


@njit(cache=True)
def potential_terms(eo, de, alpha, rho, linear_inside, gq, H, hessian):  # pragma: no cover
    """ObstacleTerm (19)-(20): ``sum alpha / (e + rho)`` over e_o ``(K, L)`` with de_o/dq
    ``(K, L, n)``, continued linearly below zero if ``linear_inside``; adds dI/dq to ``gq``
    and, if ``hessian``, the Gauss-Newton model to ``H``; returns the value."""
    io = 0.0
    K, L = eo.shape
    n = gq.shape[0]
    for o in range(K):
        for i in range(L):
            x = eo[o, i]
            if linear_inside and x < 0.0:
                den = rho[i]
                io += alpha[i] / rho[i] - alpha[i] / (rho[i] * rho[i]) * x
            else:
                den = x + rho[i]
                io += alpha[i] / den
            coef = -alpha[i] / (den * den)
            curv = 2.0 * alpha[i] / (den * den * den)
            for j in range(n):
                gq[j] += coef * de[o, i, j]
                if hessian:
                    dj = curv * de[o, i, j]
                    for l in range(n):
                        H[j, l] += dj * de[o, i, l]
    return io


@njit(cache=True)
def barrier_terms(q, qs2, q_in, c1, c2, gq, H, hessian):  # pragma: no cover - compiled
    """JointLimitBarrier of (20) at q (measured from the centre), evaluated inside +-q_in:
    adds its gradient to ``gq`` (it enters no Hessian model); returns the value."""
    n = q.shape[0]
    ib = 0.0
    for j in range(n):
        qj = q[j]
        if qj > q_in[j]:
            qj = q_in[j]
        elif qj < -q_in[j]:
            qj = -q_in[j]
        den = qs2[j] - qj * qj
        ib += c1[j] / den
        gq[j] += c2[j] * qj / (den * den)
    return ib


@njit(cache=True)
def flow_update(gq, S, gamma, leak, tau_o, tau_max, saturated, tau_cmd,
                dt):  # pragma: no cover - compiled
    """One step of (10) with the full gradient (11) ``gq S_q``, in place on tau_o; returns
    False if non-finite."""
    n = tau_o.shape[0]
    ok = True
    for j in range(n):
        g = 0.0
        for i in range(n):
            g += gq[i] * S[i, j]
        step = -dt * (gamma[j] * g + leak[j] * tau_o[j])
        if not _integrate(j, step, tau_o, tau_max, saturated, tau_cmd):
            ok = False
    return ok


@njit(cache=True)
def null_space_damping(Mu, J, b, eps, D):  # pragma: no cover - compiled
    """``D = b (M - J^T Lambda J)`` in place, M from its upper triangle ``Mu`` (crba).

    Lambda = (J M^-1 J^T + eps tr I)^-1. Returns False if M is singular. See
    GradientFlow.null_space_damping_matrix.
    """
    m, n = J.shape
    M = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            M[i, j] = Mu[i, j] if j >= i else Mu[j, i]
    Mc = M.copy()
    JT = np.empty((n, m))
    for i in range(n):
        for a in range(m):
            JT[i, a] = J[a, i]
    MiJT = _solve(Mc, JT)
    if MiJT.shape[0] == 0:
        return False
    Lam = _matmul(J, MiJT)
    tr = 0.0
    for a in range(m):
        tr += Lam[a, a]
    for a in range(m):
        Lam[a, a] += eps * tr
    X = _solve(Lam, J.copy())  # Lambda J (m, n)
    if X.shape[0] == 0:
        return False
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for a in range(m):
                acc += J[a, i] * X[a, j]
            D[i, j] = b * (M[i, j] - acc)
    return True


@njit(cache=True)
def lm_update(gq, H, S, mu, step_max, gamma, kappa, leak, tau_o, tau_max, saturated, tau_cmd,
              dt):  # pragma: no cover - compiled
    """The Levenberg-Marquardt step of the flow and one step of it, in place on tau_o.

    The same arithmetic as GradientFlow.lm_step and _advance_lm, from the summed gradient
    ``gq`` ``(n,)`` of the terms and their Gauss-Newton Hessian ``H`` ``(n, n)`` (in place:
    mu is added to its diagonal): ``dtau = -(S_q^T (H + mu I) S_q)^-1 S_q^T g``,
    ``tau_o += dt (gamma (dtau - kappa tau_o) - leak tau_o)``, bounded, with anti-windup.
    Returns False if non-finite.
    """
    n = tau_o.shape[0]
    for j in range(n):
        H[j, j] += mu
    # Mt = S_q^T H S_q, r = S_q^T g
    HS = _matmul(H, S[:n])
    Mt = np.zeros((n, n))
    r = np.zeros((n, 1))
    tr = 0.0
    for i in range(n):
        acc = 0.0
        for l in range(n):
            acc += S[l, i] * gq[l]
        r[i, 0] = -acc
        for j in range(n):
            acc = 0.0
            for l in range(n):
                acc += S[l, i] * HS[l, j]
            Mt[i, j] = acc
        tr += Mt[i, i]
    for i in range(n):
        Mt[i, i] += 1e-12 * tr + 1e-300
    X = _solve(Mt, r)
    if X.shape[0] == 0:
        return False
    pred = 0.0  # the joint motion the step predicts, |S_q dtau|_inf (trust region)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += S[i, j] * X[j, 0]
        if abs(acc) > pred:
            pred = abs(acc)
    if pred > step_max:
        for j in range(n):
            X[j, 0] *= step_max / pred
    ok = True
    for j in range(n):
        step = dt * (gamma[j] * (X[j, 0] - kappa * tau_o[j]) - leak[j] * tau_o[j])
        if not _integrate(j, step, tau_o, tau_max, saturated, tau_cmd):
            ok = False
    return ok


@njit(cache=True)
def box_clearance(c, s, cb, sb, ca, sa, base, offsets, centers, radii, box_link, bc, h,
                  out):  # pragma: no cover - compiled
    """:meth:`wholearm.planar.PlanarArm.clearance` after its sines and cosines (numpy's):
    the joint origins, then the signed distance of each sphere to each link's boxes, into
    ``out`` ``(N, K, L)`` (filled with +inf). c/s ``(N, 3)`` the joints' absolute angles,
    cb/sb ``(N, B)`` the boxes' joint angles, ca/sa ``(N, B)`` the boxes' own angles,
    centers ``(N or 1, K, 3)``. The same operations in the same order as the numpy code,
    element by element: the same result bit for bit (``tests/test_planar.py``)."""
    N, K, B = out.shape[0], radii.shape[0], box_link.shape[0]
    one = centers.shape[0] == 1
    o = np.empty((4, 2))
    for p in range(N):
        pc = 0 if one else p
        o[0, 0], o[0, 1] = base[0], base[1]
        for j in range(3):  # PlanarArm.joint_origins: each link's step, summed from the base
            o[j + 1, 0] = (c[p, j] * offsets[j, 0] - s[p, j] * offsets[j, 1]) + o[j, 0]
            o[j + 1, 1] = (s[p, j] * offsets[j, 0] + c[p, j] * offsets[j, 1]) + o[j, 1]
        for b in range(B):
            li = box_link[b]
            cx = o[li, 0] + (cb[p, b] * bc[b, 0] - sb[p, b] * bc[b, 1])
            cy = o[li, 1] + (sb[p, b] * bc[b, 0] + cb[p, b] * bc[b, 1])
            cab, sab = ca[p, b], sa[p, b]
            for k in range(K):
                rx = centers[pc, k, 0] - cx
                ry = centers[pc, k, 1] - cy
                ax = abs(cab * rx + sab * ry) - h[b, 0]
                ay = abs(cab * ry - sab * rx) - h[b, 1]
                az = abs(centers[pc, k, 2] - bc[b, 2]) - h[b, 2]
                mx, my, mz = max(ax, 0.0), max(ay, 0.0), max(az, 0.0)
                inside = max(max(ax, ay), az)
                val = (np.sqrt(mx * mx + my * my + mz * mz) if inside > 0 else inside) \
                    - radii[k]
                if val < out[p, k, li]:
                    out[p, k, li] = val


@njit(cache=True)
def self_motion_walk(b, i, step, reached):  # pragma: no cover - compiled
    """:meth:`wholearm.self_motion.SelfMotionScan._walk` node by node: from sample i of
    branch b, phi moving by ``step``; past a branch's last reached sample onto the other
    branch (which meets it there), going back; stopping at the end of both arcs, where the
    walk would revisit its start, or after ``2 P`` nodes. ``reached`` ``(2, P)`` bool;
    returns the nodes ``(M, 2)`` (branch, index), the numpy walk's integers exactly."""
    P = reached.shape[1]
    out = np.empty((2 * P, 2), np.int64)
    n = 0
    for _ in range(2 * P):
        j = (i + step) % P
        if reached[b, j]:
            i = j
        else:
            if not reached[1 - b, i]:
                break
            b = 1 - b
            step = -step
        out[n, 0] = b
        out[n, 1] = i
        n += 1
        if n > 2 and out[n - 1, 0] == out[0, 0] and out[n - 1, 1] == out[0, 1]:
            break
    return out[:n].copy()


@njit(cache=True)
def rk4_stage(q, v, vs, a, c, tau, friction, q_out, v_out, tau_out):  # pragma: no cover
    """One stage of :meth:`wholearm.plant.Plant.step`: ``q_out = q + c vs``,
    ``v_out = v + c a`` and the torque the next ABA call takes, ``tau - F v_out``
    (the same operations as the numpy code, element by element)."""
    for i in range(q.shape[0]):
        q_out[i] = q[i] + c * vs[i]
        v_out[i] = v[i] + c * a[i]
        tau_out[i] = tau[i] - friction[i] * v_out[i]


@njit(cache=True)
def rk4_combine(q, v, v2, v3, v4, a1, a2, a3, a4, c, tau, friction, tau_out):  # pragma: no cover
    """The end of an RK4 step, in place: ``q += c (v + 2 v2 + 2 v3 + v4)``,
    ``v += c (a1 + 2 a2 + 2 a3 + a4)``, and ``tau - F v`` for the next step's first call."""
    for i in range(q.shape[0]):
        dq = c * (((v[i] + 2.0 * v2[i]) + 2.0 * v3[i]) + v4[i])
        dv = c * (((a1[i] + 2.0 * a2[i]) + 2.0 * a3[i]) + a4[i])
        q[i] = q[i] + dq
        v[i] = v[i] + dv
        tau_out[i] = tau[i] - friction[i] * v[i]
