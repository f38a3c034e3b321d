"""Local stability of the sampled loop along a run: the one-period map and its spectrum.

The loop that :class:`~wholearm.sim.Simulation` runs is a discrete-time system. Over one
control period T, with the exogenous inputs of instant k held (the reference x_ref and its
backward difference xd_ref, the camera's held obstacle measurement), it maps

    z_k = [q, v, q_I, s]  ->  z_{k+1} = Phi_k(z_k)

where s is the avoidance method's state (:meth:`Avoidance.get_state`; for the gradient flow
tau_o of (10) and S of (14)). Phi_k is the loop exactly as it runs: kinematics, the PID
(6)-(8) with its integral and anti-windup, the saturation of (5), the avoidance method's own
update (for the flow: (14) by implicit Euler with its forgetting factor, then (10) with its
leak, bound and conditional integration) and the plant (1) by RK4 substeps
(:meth:`Plant.step`).

:meth:`LoopMap.linearize` differentiates Phi_k by central finite differences about a
recorded state; :func:`local_stability` reads its spectrum: the spectral radius rho, the
equivalent continuous-time growth rate log(rho) / T, the dominant mode's frequency, and
which part of the loop carries it.

Three things to keep in mind when reading the numbers:

* **Piecewise smooth.** The torque saturation, the anti-windup switches of q_I and of
  tau_o, the bound on tau_o and the barrier's clipping make Phi_k piecewise smooth. The
  finite-difference Jacobian is that of the current switch pattern; the step is kept small
  (1e-6 of each block's scale) and every column is checked: where the forward and backward
  differences disagree, the column straddles a switch, and :attr:`LocalStability.kinked`
  counts such columns.
* **Held states.** A state whose update is ``x+ = x`` exactly (q_I while a torque
  saturates, tau_o before the flow starts) is a pure integrator with no feedback: its row of
  dPhi is a unit row, so it contributes an exact eigenvalue 1. Such states are found from
  the rows, reported by name in :attr:`LocalStability.held`, and left out of rho (the
  spectrum of the rest is unchanged by removing them).
* **Frozen time.** rho(dPhi_k) is the growth of a perturbation if the loop stayed at
  instant k. Along a moving trajectory it is an indicator, not a proof: it is meaningful when
  the state changes slowly compared with the mode's own time scale.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from .avoidance.base import Avoidance
from .controller import ControlInput
from .exceptions import ParameterError
from .plant import Plant
from .schema import finite
from .sim import Simulation, StepSnapshot

#: Default block scales used for the finite-difference steps and the mode shares:
#: q [rad], v [rad/s], q_I [m s], tau_o [N m]. The rows of S take the scale of the
#: state they differentiate over the scale of tau_o (``s_xi / s_tau``).
SCALES = {"q": 1.0, "v": 1.0, "q_I": 1e-3, "tau_o": 1.0}


def state_blocks(avoidance: Avoidance, n: int, m: int) -> list[tuple[str, int]]:
    """Names and sizes of the blocks of z = [q, v, q_I, avoidance state].

    The avoidance part comes from :meth:`Avoidance.state_layout`; for the gradient flow,
    whose layout is documented in :meth:`GradientFlow.get_state`, it is tau_o (n), S (k n)
    and, if the state is longer, the rest as ``"other"``.
    """
    from .avoidance.gradient_flow import GradientFlow

    size = avoidance.get_state().size
    own = type(avoidance).state_layout is not Avoidance.state_layout
    if isinstance(avoidance, GradientFlow) and not own:
        k = 2 * n + m
        av = [("tau_o", n), ("S", k * n)]
        if size > n + k * n:
            av.append(("other", size - n - k * n))
    else:
        av = list(avoidance.state_layout())
    if sum(s for _, s in av) != size:
        raise ParameterError(f"avoidance '{avoidance.name}': state_layout() does not add up to "
                             f"get_state()'s {size} values")
    return [("q", n), ("v", n), ("q_I", m), *av]


@dataclass(frozen=True)
class Linearization:
    """dPhi_k at one state, in scaled coordinates ``zeta = z / scale``.

    ``jacobian`` is ``diag(scale)^-1 dPhi diag(scale)`` ``(N, N)`` (the same eigenvalues
    as dPhi); ``dphi`` is dPhi itself in the state's units. ``kinked`` ``(N,)`` flags the
    columns whose forward and backward differences disagree (a switch within the step).
    """

    t: float
    z: np.ndarray  # (N,)
    z_next: np.ndarray  # (N,) Phi(z)
    jacobian: np.ndarray  # (N, N) scaled
    dphi: np.ndarray  # (N, N)
    scale: np.ndarray  # (N,)
    kinked: np.ndarray  # (N,) bool
    blocks: tuple[tuple[str, slice], ...]
    saturated: np.ndarray  # (n,) bool, at z
    integrating: bool  # q_I integrates at z
    J: np.ndarray  # (m, n) task Jacobian at z


@dataclass(frozen=True)
class Mode:
    """One eigenvalue of dPhi_k and where its eigenvector lives.

    Attributes:
        eigenvalue: lambda (of a complex pair, the one with positive imaginary part).
        modulus: |lambda|.
        growth_rate: log|lambda| / T [1/s], the equivalent continuous-time rate.
        frequency_hz: angle(lambda) / (2 pi T).
        damping: the damping ratio of s = log(lambda) / T, ``-Re s / |s|``.
        block_share: share of each block (q, v, q_I, tau_o, S, ...) in the eigenvector, in
            scaled coordinates (:data:`SCALES`); the shares add up to one.
        null_share: for the q and v blocks, the share of the block's part that lies in the
            task Jacobian's null space (Euclidean, joint units); the rest is in the task
            directions. NaN for a block with no part in the mode.
        participation: the mode's participation factor in each block,
            ``sum_i |l_i r_i|`` over the block's states (l, r the left and right
            eigenvectors, ``l^T r = 1``), normalized to add up to one. Unlike the
            eigenvector share it does not depend on the units: it says which states the
            mode's growth depends on.
    """

    eigenvalue: complex
    modulus: float
    growth_rate: float
    frequency_hz: float
    damping: float
    block_share: dict[str, float]
    null_share: dict[str, float]
    participation: dict[str, float]

    @property
    def carrier(self) -> str:
        """The block with the largest participation."""
        return max(self.participation, key=self.participation.__getitem__)


@dataclass(frozen=True)
class LocalStability:
    """The spectrum of dPhi_k at one instant and its leading modes.

    Attributes:
        t: the instant [s].
        rho: spectral radius of dPhi_k with the held states left out.
        growth_rate: log(rho) / T [1/s].
        dominant: the mode of largest modulus.
        oscillatory: the mode of largest modulus among those oscillating faster than
            ``min_hz`` (None if there is none): the flow's null-space oscillation, which the
            slow integral and self-motion modes (real, just inside 1) hide from rho.
        held: names of the held states (exact eigenvalue 1, left out of rho).
        block_rho: spectral radius of each diagonal block of dPhi alone, held states left
            out: ``"plant"`` is the q, v, q_I block (the sampled PID loop with the avoidance
            state held: for the flow, tau_o and S frozen), then each avoidance block (for
            the flow, ``"tau_o"``: its leak, and ``"S"``: the update of (14) alone, an
            implicit-Euler copy of the loop's A with the forgetting factor). When rho > 1
            but every block's is below one, the couplings between the blocks (the flow's
            feedback through the arm) make the mode.
        rho_all: spectral radius with the held states in (at least 1 if any is held).
        kinked: number of finite-difference columns that straddle a switch.
        kinked_states: their names (``"tau_o[2]"``, ...).
        saturated: joints whose torque saturates at this state.
        eigenvalues: the spectrum, held states left out, by decreasing modulus.
    """

    t: float
    rho: float
    growth_rate: float
    dominant: Mode
    oscillatory: Mode | None
    held: tuple[str, ...]
    block_rho: dict[str, float]
    rho_all: float
    kinked: int
    kinked_states: tuple[str, ...]
    saturated: tuple[int, ...]
    eigenvalues: np.ndarray


class LoopMap:
    """The one-period map Phi_k of a :class:`~wholearm.sim.Simulation`'s loop.

    It uses the simulation's robot, controller and avoidance method (whose state it
    overwrites: build it after the run) and a plant with its own Pinocchio data. The
    exogenous inputs come from a :class:`~wholearm.sim.StepSnapshot`. The gradient flow's
    self-motion scan is taken whole in the map (``GradientFlow.scan_whole``): its decision,
    made at the first evaluation, is held fixed, as a scan in parts would otherwise move on
    at each evaluation of the same period.

    Args:
        sim: the simulation whose loop is mapped.
        rel_step: finite-difference step, relative to each entry's scale (or magnitude, if
            larger).
        scales: block scales overriding :data:`SCALES`.
    """

    def __init__(self, sim: Simulation, rel_step: float = 1e-6,
                 scales: dict[str, float] | None = None):
        if not (0 < rel_step < 1e-2):
            raise ParameterError(f"rel_step must be in (0, 1e-2), got {rel_step}")
        self.sim = sim
        self.robot = sim.robot
        self.controller = sim.controller.slave
        self.avoidance = sim.avoidance
        sim.controller.reset()
        # Every evaluation of the map is the same period: the self-motion scan, which may be
        # spread over periods, is taken whole, its decision held after the first evaluation.
        scan_whole = getattr(self.avoidance, "scan_whole", None)
        if scan_whole is not None:
            scan_whole()
        self.plant = Plant(sim.robot, sim.plant.substeps)
        self.dt = sim.dt
        self.radii = sim.controller.radii
        self.rel_step = float(rel_step)
        n, m = self.robot.n, self.robot.m
        self.n, self.m = n, m
        named = state_blocks(self.avoidance, n, m)
        blocks, i = [], 0
        for name, size in named:
            blocks.append((name, slice(i, i + size)))
            i += size
        self.blocks = tuple(blocks)
        self.size = i
        sc = {**SCALES, **(scales or {})}
        for key, val in sc.items():
            if not (val > 0 and finite(val)):
                raise ParameterError(f"scale of block '{key}' must be positive, got {val}")
        s_xi = np.concatenate([np.full(n, sc["q"]), np.full(n, sc["v"]), np.full(m, sc["q_I"])])
        scale = np.ones(self.size)
        for name, sl in self.blocks:
            if name == "S":  # row i of S: d xi_i / d tau_o, scale s_xi,i / s_tau
                scale[sl] = np.repeat(s_xi / sc["tau_o"], n)
            else:
                scale[sl] = sc.get(name, 1.0)
        self.scale = scale

    # -- the map --------------------------------------------------------------------------
    def state(self, snap: StepSnapshot) -> np.ndarray:
        """z = [q, v, q_I, avoidance state] of a snapshot ``(N,)``."""
        z = np.concatenate([snap.q, snap.v, snap.q_int, snap.avoidance_state])
        if z.size != self.size:
            raise ParameterError(f"the snapshot's state has {z.size} values, the loop "
                                 f"{self.size} (was it recorded with another avoidance method?)")
        return z

    def step(self, z: np.ndarray, snap: StepSnapshot):
        """Phi_k(z) ``(N,)`` with the inputs of ``snap`` held, and the controller's output."""
        n, m, dt = self.n, self.m, self.dt
        q, v, q_int = z[:n].copy(), z[n : 2 * n].copy(), z[2 * n : 2 * n + m].copy()
        av = self.avoidance
        av.set_state(z[2 * n + m :])
        kin = self.robot.kinematics(q, v)
        u = ControlInput(snap.t, kin, snap.x_ref, snap.xd_ref, q_int, snap.obstacles,
                         self.radii)
        tau_o = av.command(u)
        out = self.controller.compute(u, tau_o)
        av.advance(u, out, dt)
        q_int_next = q_int + dt * self.controller.integral_rate(out)
        q_next, v_next = self.plant.step(q, v, out.tau, dt)
        return np.concatenate([q_next, v_next, q_int_next, av.get_state()]), out

    def __call__(self, z: np.ndarray, snap: StepSnapshot) -> np.ndarray:
        """Phi_k(z)."""
        return self.step(z, snap)[0]

    def linearize(self, snap: StepSnapshot, z: np.ndarray | None = None,
                  kink_tol: float = 1e-3) -> Linearization:
        """dPhi_k by central differences about ``z`` (default: the snapshot's state).

        The step of entry i is ``rel_step * max(scale_i, |z_i|)``. A column is flagged as
        kinked when its forward and backward differences differ by more than ``kink_tol``
        (scaled, relative to the column's size plus one).
        """
        z = self.state(snap) if z is None else np.asarray(z, float)
        f0, out = self.step(z, snap)
        J_task = self.robot.kinematics(z[: self.n].copy(), z[self.n : 2 * self.n].copy()).J.copy()
        N, sc = self.size, self.scale
        jac = np.empty((N, N))
        kinked = np.zeros(N, bool)
        for i in range(N):
            h = self.rel_step * max(sc[i], abs(z[i]))
            zp, zm = z.copy(), z.copy()
            zp[i] += h
            zm[i] -= h
            hp, hm = zp[i] - z[i], z[i] - zm[i]  # the steps actually taken (round-off)
            fp, fm = self(zp, snap), self(zm, snap)
            fwd = (fp - f0) / hp * (sc[i] / sc)
            bwd = (f0 - fm) / hm * (sc[i] / sc)
            jac[:, i] = (fp - fm) / (hp + hm) * (sc[i] / sc)
            kinked[i] = np.abs(fwd - bwd).max() > kink_tol * (1.0 + np.abs(jac[:, i]).max())
        self.avoidance.set_state(z[2 * self.n + self.m :])  # leave the method at z
        dphi = jac * sc[:, None] / sc[None, :]
        integrating = self.controller.integrating(out)
        return Linearization(snap.t, z, f0, jac, dphi, sc.copy(), kinked, self.blocks,
                             out.saturated.copy(), integrating, J_task)


def _null_basis(J: np.ndarray) -> np.ndarray:
    """Orthonormal basis ``(n, n - r)`` of the null space of J ``(m, n)``."""
    _, s, vt = np.linalg.svd(J)
    r = int(np.sum(s > 1e-9 * max(s.max(), 1e-300)))
    return vt[r:].T


def _mode(lam: complex, vec: np.ndarray, left: np.ndarray, lin: Linearization,
          Nb: np.ndarray, dt: float) -> Mode:
    p = np.abs(vec) ** 2
    total = float(p.sum()) or 1.0
    share = {name: float(p[sl].sum() / total) for name, sl in lin.blocks}
    pf = np.abs(left * vec)
    ptot = float(pf.sum()) or 1.0
    part = {name: float(pf[sl].sum() / ptot) for name, sl in lin.blocks}
    null = {}
    for name, sl in lin.blocks:
        if name in ("q", "v"):
            x = vec[sl] * lin.scale[sl]  # back to joint units
            nx = float(np.linalg.norm(x) ** 2)
            null[name] = float(np.linalg.norm(Nb.T @ x) ** 2 / nx) if nx > 1e-30 else math.nan
    mod = abs(lam)
    s_ct = complex(np.log(lam)) / dt if mod > 0 else complex(-math.inf)
    damping = -s_ct.real / abs(s_ct) if mod > 0 and abs(s_ct) > 0 else math.nan
    return Mode(lam, float(mod), math.log(mod) / dt if mod > 0 else -math.inf,
                abs(math.atan2(lam.imag, lam.real)) / (2 * math.pi * dt), float(damping),
                share, null, part)


def local_stability(lin: Linearization, dt: float, held_tol: float = 1e-8,
                    min_hz: float = 0.2) -> LocalStability:
    """The spectrum of a :class:`Linearization` and its leading modes.

    Held states (a unit row of dPhi: ``x+ = x`` with no feedback) are found with
    ``held_tol`` and left out of rho; their exact eigenvalue 1 is reported by name.
    """
    A = lin.jacobian
    N = len(A)
    eye = np.eye(N)
    held = np.array([np.abs(A[i] - eye[i]).max() < held_tol for i in range(N)])
    names, kinked = [], []
    for name, sl in lin.blocks:
        names += [f"{name}[{j}]" for j in np.nonzero(held[sl])[0]]
        kinked += [f"{name}[{j}]" for j in np.nonzero(lin.kinked[sl])[0]]
    keep = np.nonzero(~held)[0]
    w, V = np.linalg.eig(A[np.ix_(keep, keep)])
    # By decreasing modulus; of a pair, the eigenvalue with positive imaginary part first.
    order = np.lexsort((-w.imag, -np.round(np.abs(w), 12)))
    w, V = w[order], V[:, order]
    W = np.linalg.inv(V)  # rows: left eigenvectors, W V = I
    full = np.zeros((N, len(w)), complex)
    full[keep] = V
    left = np.zeros((len(w), N), complex)
    left[:, keep] = W
    Nb = _null_basis(lin.J)
    dominant = _mode(complex(w[0]), full[:, 0], left[0], lin, Nb, dt)
    freq = np.abs(np.angle(w)) / (2 * math.pi * dt)
    osc = np.nonzero((freq > min_hz) & (w.imag > 0))[0]
    oscillatory = (_mode(complex(w[osc[0]]), full[:, osc[0]], left[osc[0]], lin, Nb, dt)
                   if len(osc) else None)
    rho = dominant.modulus
    groups: dict[str, list[int]] = {}
    for name, sl in lin.blocks:
        g = "plant" if name in ("q", "v", "q_I") else name
        groups.setdefault(g, []).extend(i for i in range(sl.start, sl.stop) if not held[i])
    block_rho = {g: (float(np.abs(np.linalg.eigvals(A[np.ix_(ix, ix)])).max()) if ix else 1.0)
                 for g, ix in groups.items()}
    return LocalStability(
        t=lin.t, rho=rho, growth_rate=dominant.growth_rate, dominant=dominant,
        oscillatory=oscillatory, held=tuple(names), block_rho=block_rho,
        rho_all=max(rho, 1.0) if held.any() else rho, kinked=int(lin.kinked.sum()),
        kinked_states=tuple(kinked),
        saturated=tuple(int(j) for j in np.nonzero(lin.saturated)[0]), eigenvalues=w)


# -- recording states along a run ----------------------------------------------------------
def sample_steps(sim: Simulation, every: float, start: float = 0.0,
                 end: float | None = None) -> np.ndarray:
    """Control-step indices every ``every`` seconds from ``start`` to ``end`` [s]."""
    if not (every > 0 and finite(every)):
        raise ParameterError(f"every must be a positive number of seconds, got {every}")
    stride = max(1, int(round(every * sim.rate_hz)))
    k0 = int(round(start * sim.rate_hz))
    k1 = sim.steps - 2 if end is None else min(sim.steps - 2, int(round(end * sim.rate_hz)))
    return np.arange(k0, k1 + 1, stride)


def record(sim: Simulation, steps: Iterable[int]):
    """Run ``sim`` and keep the snapshots of the given control steps.

    Returns the :class:`~wholearm.sim.RunResult` and the list of
    :class:`~wholearm.sim.StepSnapshot` (only those the run reached).
    """
    want = set(int(k) for k in steps)
    kept: list[StepSnapshot] = []

    def keep(k: int, snap: StepSnapshot) -> None:
        if k in want:
            kept.append(snap)

    res = sim.run(on_step=keep)
    return res, kept


def replay(sim: Simulation, arrays: dict[str, np.ndarray],
           steps: Iterable[int]) -> list[StepSnapshot]:
    """Snapshots of ``sim``'s avoidance method run along a recorded trajectory.

    The method is driven by the run's recorded q, v, q_I, reference and held measurement
    (``arrays`` from a :class:`~wholearm.sim.RunResult` or a run folder), exactly as the
    loop would drive it at those states: at each step its tau_o enters the controller, the
    controller's output (torque, saturation) goes to its :meth:`Avoidance.advance`. The
    trajectory is not re-simulated: the plant follows the recording, not this method's
    torque. With the run's own method, this reproduces the run's avoidance states.

    This lets the one-period map of one design be evaluated at the states recorded in
    another design's run: the method's state (for the flow, S and tau_o) is then the one it
    would hold after following that trajectory. S of (14) forgets the past within
    ``1 / forgetting`` seconds, so after a few seconds it depends on the trajectory only.
    """
    want = sorted(set(int(k) for k in steps))
    q, v, q_int = arrays["q"], arrays["v"], arrays["q_int"]
    x_ref, meas = arrays["x_master"], arrays["obstacle_measured"]
    stamps = arrays.get("obstacle_stamp")  # the frames' exposure times (estimators use them)
    N = len(q)
    if not want:
        return []
    if want[-1] >= N or want[0] < 0:
        raise ParameterError(f"steps must lie in [0, {N - 1}] (the run's length)")
    av, ctl, robot, dt = sim.avoidance, sim.controller.slave, sim.robot, sim.dt
    radii = sim.controller.radii
    t = np.asarray(arrays["t"], float)
    sim.controller.reset()
    out_snaps, j = [], 0
    m = robot.m
    for k in range(want[-1] + 1):
        xd = np.zeros(m) if k == 0 else (x_ref[k] - x_ref[k - 1]) / dt
        if k == want[j]:
            out_snaps.append(StepSnapshot(k, float(t[k]), q[k].copy(), v[k].copy(),
                                          q_int[k].copy(), av.get_state(), meas[k].copy(),
                                          x_ref[k].copy(), xd))
            j += 1
            if j == len(want):
                break
        kin = robot.kinematics(q[k].copy(), v[k].copy())
        u = ControlInput(t[k], kin, x_ref[k], xd, q_int[k], meas[k], radii,
                         stamps[k] if stamps is not None else None)
        tau_o = av.command(u)
        out = ctl.compute(u, tau_o)
        av.advance(u, out, dt)
    return out_snaps


def along(loop: LoopMap, snaps: Sequence[StepSnapshot]) -> list[LocalStability]:
    """:func:`local_stability` at each snapshot."""
    return [local_stability(loop.linearize(s), loop.dt) for s in snaps]
