"""The controller as one component, with no simulator: what runs on the testbed's PC.

A :class:`Controller` owns the slave's model, the slave controller (5)-(8), the avoidance
part that gives tau_o, the PID integral q_I and the control clock. It is built from a
:class:`~wholearm.robot.Robot` and a :class:`ControllerConfig`. Each control period is one
call of :meth:`Controller.step` with what the sensors give (the measured q and v, the
reference and, when there is one, a new obstacle measurement); it returns a
:class:`StepResult` with the torque to apply and a record of what was done::

    ctl = Controller(robot, ControllerConfig(avoidance="gradient-flow"), obstacle_radii=[0.02])
    while running:                                    # every 1 / rate_hz seconds
        r = ctl.step(q, v, x_ref, obstacles, stamps=stamps)
        send(r.tau)
        ctl.advance()                                 # optional: see below

Within a period the order is the paper's: the kinematics of the instant are computed once,
tau_o comes from the avoidance part, (5) saturates ``J^T F_PID + tau_o`` at the effort
limits and the torque is held for the period. The integration of the internal states over
the period (q_I' = e of (6), the avoidance method's state: for the gradient flow (10) and
(14)) needs only what this period computed; :meth:`Controller.advance` does it, and
:meth:`Controller.step` calls it first if it has not been called since the last step. A
loop that calls ``advance()`` after sending the torque takes that work, the larger part
of the period's computation, out of the torque's latency.

Why a module of its own: :mod:`wholearm.controller` holds the control law (5)-(8), which
the avoidance methods themselves use (:class:`~wholearm.controller.ControlInput`,
:class:`~wholearm.controller.SlaveController`); the object that owns both the law and an
avoidance method must import :mod:`wholearm.avoidance`, which imports that module.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np

from .avoidance import REGISTRY, choices
from .avoidance.base import Avoidance
from .controller import CartesianPID, ControlInput, ControlOutput, PIDGains, SlaveController
from .exceptions import MeasurementError, ParameterError, SimulationError
from .guards import Guard, GuardEvent, as_input
from .robot import Robot
from .schema import finite
from .supervisor import Supervisor, SupervisorConfig

#: The avoidance's whole state (its sensitivity included) is checked every this many
#: control periods (8 us a check for the planar flow); its tau_o is checked every period.
STATE_CHECK_EVERY = 10

#: What a corrupt avoidance state raises inside the method; caught by the guard.
_STATE_ERRORS = (ArithmeticError, np.linalg.LinAlgError, MeasurementError, SimulationError)


def failure_text(exc: BaseException) -> str:
    """One line for an exception: its type and message."""
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__

Gain = float | Sequence[float]


@dataclass(frozen=True)
class ControllerConfig:
    """What the controller is, apart from the robot: gains, options, avoidance method.

    The fields mirror the scenario's ``[controller]`` table (README): ``kp``, ``kd``,
    ``ki`` are the diagonal gains of (6), one value or one per task axis; ``joint_damping``
    D [N m s/rad] and ``gravity_compensation`` are the two documented additions to (5);
    ``anti_windup`` freezes q_I while a joint is saturated; ``avoidance`` names a method
    of :data:`wholearm.avoidance.REGISTRY` and ``options`` are its options (for
    ``gradient-flow``, the ``[controller.gradient_flow]`` table, preset included).

    Raises:
        ParameterError: a rate that is not positive and finite, an unknown method, options
            that are not a mapping, or a supervision that is not a SupervisorConfig.
    """

    kp: Gain = 1000.0  # [N/m]
    kd: Gain = 60.0  # [N s/m]
    ki: Gain = 50.0  # [N/(m s)]
    anti_windup: bool = True
    gravity_compensation: bool = True
    joint_damping: Gain = 0.0  # [N m s/rad]
    rate_hz: float = 500.0  # [Hz]
    avoidance: str = "none"
    options: Mapping[str, Any] = field(default_factory=dict)
    fallback_decay_s: float = 0.05  # [s] tau_o's decay in a fallback (wholearm.guards)
    #: Estimation of the obstacles and the stale behaviour (wholearm.supervisor).
    supervision: SupervisorConfig = SupervisorConfig()

    def __post_init__(self) -> None:
        rate = self.rate_hz
        if isinstance(rate, bool) or not isinstance(rate, int | float) or not rate > 0 \
                or not finite(rate):
            raise ParameterError(f"rate_hz must be a positive, finite number, got {rate!r}"
                                 [:200], parameter="rate_hz")
        if not isinstance(self.avoidance, str) or self.avoidance not in REGISTRY:
            raise ParameterError(f"unknown avoidance method '{self.avoidance}'; choices: "
                                 f"{', '.join(choices())}", parameter="avoidance")
        if not isinstance(self.options, Mapping):
            raise ParameterError(f"options must be a mapping of option names to values (the "
                                 f"method's table), got {self.options!r}", parameter="options")
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))
        if not isinstance(self.supervision, SupervisorConfig):
            raise ParameterError(f"supervision must be a SupervisorConfig, got "
                                 f"{self.supervision!r}", parameter="supervision")

    def pid_gains(self, m: int) -> PIDGains:
        """The gains of (6) for a task of dimension ``m`` (validated)."""
        return PIDGains.make(self.kp, self.kd, self.ki, m)

    def slave_controller(self, robot: Robot) -> SlaveController:
        """The slave controller (5)-(8) of this configuration for ``robot``."""
        return SlaveController(CartesianPID(self.pid_gains(robot.m), self.anti_windup),
                               robot.effort_limit, self.gravity_compensation, robot,
                               self.joint_damping)

    def avoidance_method(self, n: int) -> Avoidance:
        """A new instance of the avoidance method with this configuration's options."""
        make: Callable[..., Avoidance] = REGISTRY[self.avoidance]  # (n, **options)
        return make(n, **self.options)


class StepResult(NamedTuple):
    """What one control period did (read-only arrays, the caller may keep them).

    ``tau`` is the torque of (5) to apply over the period, after saturation; ``tau_cmd``
    the command before it; ``tau_o`` the avoidance part's torque in it (for the gradient
    flow with null-space damping, tau_o of (10) minus that damping). ``saturated`` flags
    the joints at their effort limit, ``integrating`` says whether q_I integrates e over
    this period (not with anti-windup while a joint is saturated). ``x`` is the tip on the
    task axes, ``e`` the error (7), ``q_int`` the integral q_I used in (6).
    """

    k: int  # control step index since the last reset
    t: float  # [s] controller time, k / rate_hz
    tau: np.ndarray  # (n,) [N m]
    tau_cmd: np.ndarray  # (n,) [N m]
    tau_o: np.ndarray  # (n,) [N m]
    saturated: np.ndarray  # (n,) bool
    integrating: bool
    x: np.ndarray  # (m,) [m]
    e: np.ndarray  # (m,) [m]
    q_int: np.ndarray  # (m,) [m s]
    fallback: bool = False  # the PID alone: an input or the avoidance was not sane
    stale: bool = False  # no valid frame for staleness_s: stale_behaviour acts


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class Controller:
    """The slave's controller: (5)-(8), the avoidance part's tau_o, q_I and the clock.

    Args:
        robot: the slave's model. The controller computes its kinematics in
            ``robot.data``; between a :meth:`step` and the next :meth:`advance`, that data
            must not be used for anything else.
        config: gains, options and the avoidance method.
        obstacle_radii: radius [m] of each obstacle whose centre the measurements give,
            ``(K,)``; empty with no obstacle.
        obstacle_segments: half-axis [m] of each capsule obstacle ``(K, 3)`` (a zero row:
            a sphere); None: every obstacle is a sphere
            (:class:`wholearm.obstacle.Obstacle`).

    Raises:
        ParameterError: an impossible gain, damping or radius, or an avoidance option that
            does not fit the robot; capsules for a method whose distances are for spheres.
    """

    def __init__(self, robot: Robot, config: ControllerConfig,
                 obstacle_radii: Sequence[float] | np.ndarray = (),
                 obstacle_segments: np.ndarray | None = None):
        self.robot = robot
        self.config = config
        self.slave = config.slave_controller(robot)
        self.avoidance = config.avoidance_method(robot.n)
        self.rate_hz = float(config.rate_hz)
        self.dt = 1.0 / self.rate_hz
        try:
            radii = np.asarray(obstacle_radii, dtype=float)
        except (TypeError, ValueError):  # not numbers: refused below
            radii = np.full((0, 0), np.nan)
        if radii.ndim != 1 or not np.all(np.isfinite(radii)) or np.any(radii <= 0):
            raise ParameterError(f"obstacle_radii must be positive, finite radii [m], one per "
                                 f"obstacle, got {obstacle_radii!r}", parameter="obstacle_radii")
        self.radii = _frozen(radii.copy())
        self.segments: np.ndarray | None = None
        if obstacle_segments is not None:
            seg = np.asarray(obstacle_segments, dtype=float)
            if seg.shape != (len(radii), 3) or not np.all(np.isfinite(seg)):
                raise ParameterError(f"obstacle_segments must be {len(radii)} finite half-axes "
                                     f"(K, 3) [m], one per obstacle, got shape {seg.shape}",
                                     parameter="obstacle_segments")
            if np.any(seg != 0):
                self.segments = _frozen(seg.copy())
        n, m, K = robot.n, robot.m, len(radii)
        self.n, self.m, self.n_obstacles = n, m, K
        self._qv = np.zeros(2 * n)  # measured (q, v) of the period
        self._q, self._v = self._qv[:n], self._qv[n:]
        self._x_ref = np.zeros(m)
        self._xd_ref = np.zeros(m)
        self._q_int = np.zeros(m)
        self._obstacles = np.zeros((K, 3))
        self._stamps = np.full(K, -np.inf)
        self._xd_new = np.zeros(m)
        self._zero_n = _frozen(np.zeros(n))
        self.guard = Guard(robot.effort_limit, config.fallback_decay_s)
        self._fresh = False
        self._last_u: ControlInput | None = None
        self.supervisor = Supervisor(config.supervision, self.radii, m, self.dt) \
            if config.supervision.active else None
        self.reset()
        if self.segments is not None and not self.avoidance.takes_capsules():
            raise ParameterError(f"avoidance '{config.avoidance}' with these options measures "
                                 "distances for spheres only; capsule obstacles need the "
                                 "whole-arm distance (distance = 'whole-arm', and for the "
                                 "gradient flow the sampled self-motion scan, preset = "
                                 "'spatial')", parameter="obstacle_segments")

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Start again at k = 0.

        q_I = 0, no reference or measurement yet, the avoidance method rebuilt for this
        robot and slave controller.
        """
        self.avoidance.reset(self.robot, self.slave, self.dt)
        self._k = 0
        self._q_int[:] = 0.0
        self._pending: tuple[ControlInput, ControlOutput] | None = None
        self._have_ref = False
        self._have_obstacles = False
        self._have_stamps = False
        self._ref_held = False
        self._ref_latched = False  # the held reference is the measured tip (no sane one yet)
        self._mode = 0  # 0: normal; 1: fallback; 2: fallback on a held sample (q_I frozen)
        self._fault_next: tuple[str, str] | None = None
        self.guard.reset()
        if self.supervisor is not None:
            self.supervisor.reset()

    @property
    def k(self) -> int:
        """Index of the next control step."""
        return self._k

    @property
    def t(self) -> float:
        """Time of the next control step [s]."""
        return self._k * self.dt

    @property
    def q_int(self) -> np.ndarray:
        """A copy of the PID integral q_I ``(m,)`` [m s].

        After :meth:`advance`, the value the next step uses.
        """
        return self._q_int.copy()

    def reference_rate(self, x_ref: np.ndarray) -> np.ndarray:
        """The reference's velocity ``(m,)`` [m/s] the next step takes when none is given.

        The backward difference from the last step's reference (zero at the first step),
        as the master's velocity is not measured.
        """
        out = np.zeros(self.m)
        if self._have_ref:
            np.subtract(x_ref, self._x_ref, out=out)
            out /= self.dt
        return out

    # -- the control period ----------------------------------------------------------------
    def step(self, q: np.ndarray, v: np.ndarray, x_ref: np.ndarray,
             obstacles: np.ndarray | None = None, *, stamps: np.ndarray | None = None,
             xd_ref: np.ndarray | None = None) -> StepResult:
        """One control period: the torque (5) at the measured state, and its record.

        Args:
            q: measured joint positions ``(n,)`` [rad].
            v: measured joint velocities ``(n,)`` [rad/s].
            x_ref: the reference on the task axes ``(m,)`` [m] (the master's sample through
                its DK (3) and the workspace map).
            obstacles: the latest measured obstacle centres ``(K, 3)`` [m], or None to keep
                the last ones (the camera is slower than the controller). The first step
                needs one when there are obstacles.
            stamps: exposure time [s] of each measurement ``(K,)``, for the methods that
                compensate the camera's latency; None keeps the last ones.
            xd_ref: the reference's velocity ``(m,)`` [m/s]; None takes
                :meth:`reference_rate`.

        A non-finite or absurd input, tau_o or avoidance state does not raise: the step
        falls back to the PID alone with tau_o decaying (:mod:`wholearm.guards`), flags
        it in :attr:`StepResult.fallback` and records it in :attr:`fallbacks`.

        Raises:
            ParameterError: an input of the wrong shape, or not numbers.
            MeasurementError: no obstacle measurement yet (none given at the first step).
        """
        self.advance()
        k, t = self._k, self._k * self.dt
        qa, va = as_input(q, self._q.shape, "q"), as_input(v, self._v.shape, "v")
        xr = as_input(x_ref, self._x_ref.shape, "x_ref")
        xdr = None if xd_ref is None else as_input(xd_ref, self._xd_ref.shape, "xd_ref")
        ob = None if obstacles is None else as_input(obstacles, self._obstacles.shape,
                                                     "obstacles")
        st = None if stamps is None else as_input(stamps, self._stamps.shape, "stamps")
        if ob is None and self.n_obstacles and not self._have_obstacles:
            raise MeasurementError(f"no obstacle measurement yet at t = {t:.3f} s: the first "
                                   f"step needs the {self.n_obstacles} obstacles' centres")
        fault, held = self._screen(t, qa, va, xr, xdr, ob, st)
        kin = self.robot.kinematics(self._q, self._v)
        if not self._have_ref and self._ref_held and not self._ref_latched and self.guard.have_q:
            # No sane reference yet: hold the tip where it is measured, not at the
            # buffer's zeros (which would drive the arm there at full torque).
            self._x_ref[:] = kin.x
            self._ref_latched = True
        obst, radii, xr, xdr = self._obstacles, self.radii, self._x_ref, self._xd_ref
        sup = self.supervisor
        if sup is not None:  # estimation, staleness (wholearm.supervisor)
            obst, radii = sup.obstacles(t, obst, self._stamps if self._have_stamps else None,
                                        self._fresh)
            xr, xdr = sup.reference(xr, xdr, kin.x)
        # With the supervisor's estimate the obstacles are already predicted to t: no
        # stamps, so that a method's own prediction (the flow's obstacles = "kalman")
        # does not compensate the latency a second time.
        stamps_u = self._stamps if self._have_stamps and (sup is None or not sup.kalman) \
            else None
        u = ControlInput(t, kin, xr, xdr, self._q_int, obst, radii, stamps_u, self.segments)
        self._last_u = u
        g = self.guard
        if fault is None and self._fault_next is not None:  # found by the last advance()
            fault = self._fault_next
        self._fault_next = None
        if fault is None and g.restart_avoidance:  # sane again: the method starts afresh
            self.avoidance.reset(self.robot, self.slave, self.dt)
            g.restart_avoidance = False
            g.release(t)
        tau_o: np.ndarray | None = None
        if fault is None:
            tau_o, fault = self._command(u)
        if fault is None:
            assert tau_o is not None
            tau_o = g.blend(t, tau_o)  # after a fallback: faded in, plus the residual
            if sup is not None:  # stale with 'stop': the posture hold, blended in
                tau_o = sup.posture(t, tau_o, kin.q, kin.v)
            g.note(tau_o)
            self._mode = 0
        else:  # the PID alone, with the last sane tau_o decaying (wholearm.guards)
            g.engage(t, *fault)
            res = g.residual(t)
            tau_o = self._zero_n if res is None else res
            self._mode = 2 if held else 1
        out = self.slave.compute(u, tau_o)
        self._pending = (u, out)
        self._k = k + 1
        if fault is not None and not (g.have_q and g.have_v):
            # No sane joint state yet: nothing to hold, no torque is the only safe one.
            z = _frozen(np.zeros(self.n))
            return StepResult(k, t, z, z, z, _frozen(np.zeros(self.n, bool)), False,
                              _frozen(kin.x.copy()), _frozen(out.e.copy()),
                              _frozen(self._q_int.copy()), True,
                              sup is not None and sup.stale)
        # Copies (the originals are still read by advance()), in one read-only buffer whose
        # views the record holds: one allocation instead of six.
        n, m = self.n, self.m
        buf = _frozen(np.concatenate((out.tau, out.tau_cmd, tau_o, kin.x, out.e,
                                      self._q_int)))
        return StepResult(k, t, buf[:n], buf[n:2 * n], buf[2 * n:3 * n],
                          _frozen(out.saturated.copy()), self.slave.integrating(out),
                          buf[3 * n:3 * n + m], buf[3 * n + m:3 * n + 2 * m],
                          buf[3 * n + 2 * m:], fault is not None,
                          sup is not None and sup.stale)

    def advance(self) -> None:
        """Integrate the internal states over the period of the last :meth:`step`.

        The avoidance method advances its own state (for the gradient flow: (14), then (10))
        and q_I takes ``q_I += T e`` (6), or stays while saturated with anti-windup. Does
        nothing if there is no step to integrate; :meth:`step` calls it first. After an
        exception, call :meth:`reset`.
        """
        if self._pending is None:
            return
        u, out = self._pending
        self._pending = None
        if self._mode == 0:
            try:
                self.avoidance.advance(u, out, self.dt)
            except _STATE_ERRORS as exc:
                self._fault_next = ("avoidance", failure_text(exc))
            else:  # the whole state every STATE_CHECK_EVERY periods (tau_o: every one)
                if self._k % STATE_CHECK_EVERY == 0:
                    why = self.guard.state(self.avoidance.get_state())
                    if why is not None:
                        self._fault_next = ("avoidance_state", why)
        if self._mode < 2:  # not with a held sample: q_I would integrate a stale error
            self._q_int += self.dt * self.slave.integral_rate(out)

    def _command(self, u: ControlInput) -> tuple[np.ndarray | None,
                                                 tuple[str, str] | None]:
        """The avoidance's tau_o, or the fault that keeps it from the motors."""
        try:
            tau_o = self.avoidance.command(u)
        except _STATE_ERRORS as exc:
            return None, ("avoidance", failure_text(exc))
        why = self.guard.tau_o(tau_o)
        return (tau_o, None) if why is None else (None, ("tau_o", why))

    def _screen(self, t: float, q: np.ndarray, v: np.ndarray, x_ref: np.ndarray,
                xd_ref: np.ndarray | None, obstacles: np.ndarray | None,
                stamps: np.ndarray | None) -> tuple[tuple[str, str] | None, bool]:
        """Take the sane inputs into the period's buffers, keep the last sane ones for the
        others; return the first fault ``(what, why)`` and whether a sample is held."""
        g = self.guard
        self._fresh = False
        faults: list[tuple[str, str]] = []
        why_q, why_v = g.joint(q, v)
        if why_q is None:
            self._q[:] = q
            g.have_q = True
        else:
            faults.append(("q", why_q))
        if why_v is None:
            self._v[:] = v
            g.have_v = True
        else:
            faults.append(("v", why_v))
        why_x, why_xd = g.reference(x_ref, None)
        if why_x is None:
            xd = self._xd_new
            if xd_ref is not None:
                xd[:] = xd_ref
            elif self._have_ref and not self._ref_held:
                np.subtract(x_ref, self._x_ref, out=xd)
                xd /= self.dt
            else:  # the first reference, or the first after held ones: no difference
                xd[:] = 0.0
            why_xd = g.velocity(xd)
        if why_x is None and why_xd is None:
            self._xd_ref[:] = self._xd_new
            self._x_ref[:] = x_ref
            self._have_ref = True
            self._ref_held = False
        else:  # the last sane reference, held still
            faults.append(("x_ref", why_x) if why_x else ("xd_ref", str(why_xd)))
            self._xd_ref[:] = 0.0
            self._ref_held = True
        # A measurement is its centres and their stamps: if either is bad, both are a lost
        # frame, dropped with the last sane ones held (or the estimate going on); no
        # fallback (wholearm.guards). Only with nothing sane to hold yet is it a fault.
        why_o = None if obstacles is None else g.obstacles(obstacles)
        why_s = None if stamps is None else g.stamps(stamps, t, self.dt)
        what, why = ("obstacles", why_o) if why_o is not None else ("stamps", why_s)
        if why is None:
            if obstacles is not None:
                self._obstacles[:] = obstacles
                self._have_obstacles = True
                self._fresh = True
            if stamps is not None:
                self._stamps[:] = stamps
                self._have_stamps = True
        elif self._have_obstacles or (self.supervisor is not None and self.supervisor.kalman):
            g.reject(t, why if what == "obstacles" else f"stamps {why}", self.dt)
        else:  # nothing sane to hold yet
            faults.append((what, why))
        held = any(w in ("q", "v", "x_ref", "xd_ref") for w, _ in faults)
        return (faults[0] if faults else None), held

    def diagnostics(self) -> dict[str, float]:
        """The avoidance method's scalars (:meth:`Avoidance.diagnostics`) at this point."""
        return self.avoidance.diagnostics()

    def obstacles_seen(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the obstacle centres ``(K, 3)`` and radii ``(K,)`` the avoidance was
        given at the last step (the estimate and its inflated radii with a supervisor)."""
        u = self._last_u
        if u is None:
            return self._obstacles.copy(), self.radii.copy()
        return u.obstacles.copy(), u.radii.copy()

    @property
    def fallbacks(self) -> list[GuardEvent]:
        """The fallbacks since the last :meth:`reset` (:mod:`wholearm.guards`)."""
        return list(self.guard.events)

    @property
    def rejected_measurements(self) -> list[tuple[float, str]]:
        """The bursts of bad obstacle measurements dropped like lost frames since the last
        :meth:`reset`: ``(t, why)`` at each burst's start (:meth:`Guard.reject`)."""
        return list(self.guard.rejections)
