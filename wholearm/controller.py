"""The slave controller (5): Cartesian PID (6)-(8) mapped by J^T, plus tau_o.

The controller is what runs on the testbed's PC: sampled at ``rate_hz`` (500 Hz), it reads
the master reference and the slave state, computes the torque, saturates it at the effort
limits, and holds it until the next sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .exceptions import ParameterError
from .robot import Kinematics


def _gain(value, m: int, what: str) -> np.ndarray:
    try:
        g = np.asarray(value, dtype=float)
    except (TypeError, ValueError):  # not numbers: refused below
        g = np.full(0, np.nan)
    if g.ndim == 0:
        g = np.full(m, float(g))
    if g.shape != (m,) or not np.all(np.isfinite(g)) or np.any(g < 0):
        raise ParameterError(f"{what} must be non-negative, scalar or {m} values", parameter=what)
    return g


@dataclass
class PIDGains:
    """Diagonal Cartesian gains of (6), one value per task axis."""

    kp: np.ndarray  # [N/m]
    kd: np.ndarray  # [N s/m]
    ki: np.ndarray  # [N/(m s)]

    @classmethod
    def make(cls, kp, kd, ki, m: int) -> PIDGains:
        """Gains from scalars or per-axis values, validated."""
        return cls(_gain(kp, m, "kp"), _gain(kd, m, "kd"), _gain(ki, m, "ki"))


@dataclass(slots=True)
class ControlInput:
    """What the controller knows at one control instant (shared with tau_o's computation)."""

    t: float  # [s]
    kin: Kinematics
    x_ref: np.ndarray  # (m,) [m]   X_m mapped to the slave task space
    xd_ref: np.ndarray  # (m,) [m/s]
    q_int: np.ndarray  # (m,) [m s] integral state q_I
    obstacles: np.ndarray  # (K, 3) [m] measured centres
    radii: np.ndarray  # (K,) [m]
    stamps: np.ndarray | None = None  # (K,) [s] exposure time of each measurement
    #: (K, 3) [m] half-axis of each capsule obstacle (zero rows: spheres); None: all spheres
    segments: np.ndarray | None = None


@dataclass(slots=True)
class ControlOutput:
    """Torques and PID quantities of one control instant."""

    tau: np.ndarray  # (n,) [N m] applied, after saturation
    tau_cmd: np.ndarray  # (n,) [N m] before saturation
    tau_pid: np.ndarray  # (n,) [N m] J^T F_PID
    force: np.ndarray  # (m,) [N] F_PID of (6)
    e: np.ndarray  # (m,) [m] e_c of (7)
    ed: np.ndarray  # (m,) [m/s] e_c' of (8)
    saturated: np.ndarray  # (n,) bool


class CartesianPID:
    """Cartesian PID (6) with errors (7), (8) and integral state q_I.

    ``F = Kp e + Kd e' + Ki q_I``, ``q_I' = e`` (with conditional-integration anti-windup:
    q_I is frozen while any joint torque is saturated).
    """

    def __init__(self, gains: PIDGains, anti_windup: bool = True):
        self.gains = gains
        self.anti_windup = anti_windup

    def force(self, e: np.ndarray, ed: np.ndarray, q_int: np.ndarray) -> np.ndarray:
        """F_PID of (6)."""
        g = self.gains
        return g.kp * e + g.kd * ed + g.ki * q_int


class SlaveController:
    """tau_s = sat(J^T F_PID + G(q) - D q' + tau_o): (5), with two optional additions.

    ``gravity_compensation=True`` adds the model's G(q) (Pinocchio's generalized gravity) and
    ``joint_damping`` D adds joint damping, which gives the arm's null space (where the
    Cartesian PID has no stiffness) some damping; both are deviations from (5) documented in
    the README. With neither, the torque is (5) exactly.
    """

    def __init__(self, pid: CartesianPID, effort_limit: np.ndarray,
                 gravity_compensation: bool = False, robot=None, joint_damping=0.0):
        self.pid = pid
        self.limit = np.asarray(effort_limit, float)
        try:
            jd = np.broadcast_to(np.asarray(joint_damping, float), self.limit.shape).copy()
        except (TypeError, ValueError):  # not numbers, or not one per joint
            jd = np.full(self.limit.shape, np.nan)
        if not np.all(np.isfinite(jd)) or np.any(jd < 0):
            raise ParameterError(f"joint_damping must be non-negative, got {joint_damping!r}",
                                 parameter="joint_damping")
        self.joint_damping = jd  # (n,) [N m s/rad]
        self._damped = bool(np.any(jd > 0))
        if np.any(self.limit <= 0) or not np.all(np.isfinite(self.limit)):
            raise ParameterError("effort limits must be positive and finite",
                                 parameter="effort_limit")
        self._neg_limit = -self.limit
        self.gravity_compensation = bool(gravity_compensation)
        if self.gravity_compensation and robot is None:
            raise ParameterError("gravity compensation needs the robot model",
                                 parameter="gravity_compensation")
        self.robot = robot
        if robot is not None:
            self._data = robot.model.createData()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """G(q) of (1) ``(n,)`` [N m], or zeros when compensation is off."""
        if not self.gravity_compensation:
            return np.zeros_like(q)
        return pin.computeGeneralizedGravity(self.robot.model, self._data, q).copy()

    def compute(self, u: ControlInput, tau_o: np.ndarray) -> ControlOutput:
        """Torque (5) for the input ``u`` and the optimal part ``tau_o``."""
        kin = u.kin
        e = u.x_ref - kin.x  # (7)
        ed = u.xd_ref - kin.xd  # (8)
        F = self.pid.force(e, ed, u.q_int)  # (6)
        tau_pid = F @ kin.J  # J^T F, (4)
        cmd = tau_pid + tau_o  # (5)
        if self.gravity_compensation:
            cmd += self.gravity(kin.q)
        if self._damped:
            cmd -= self.joint_damping * kin.v
        tau = np.minimum(np.maximum(cmd, self._neg_limit), self.limit)
        sat = tau != cmd
        return ControlOutput(tau, cmd, tau_pid, F, e, ed, sat)

    def integrating(self, out: ControlOutput) -> bool:
        """Whether q_I integrates e over the period: not while saturated (anti-windup)."""
        return not (self.pid.anti_windup and bool(out.saturated.any()))

    def integral_rate(self, out: ControlOutput) -> np.ndarray:
        """q_I' : the error e, or zero while saturated (anti-windup)."""
        if not self.integrating(out):
            return np.zeros_like(out.e)
        return out.e
