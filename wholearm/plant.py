"""The continuous plant (1), integrated between control instants.

M(q) q'' + C(q, q') q' + F q' + G(q) = tau, with the forward dynamics from Pinocchio's ABA
(armature included) and viscous friction F q' applied on the torque side. Between two
control instants the torque is held (zero-order hold) and the state is advanced by
``substeps`` classical Runge-Kutta 4 steps; ``tests/test_plant.py`` shows that halving the
step changes the trajectory by far less than the tracking tolerances.
"""

from __future__ import annotations

import math
import numbers

import numpy as np
import pinocchio as pin

from .exceptions import ParameterError
from .guards import as_input
from .robot import Robot
from .schema import count, finite


class Plant:
    """Rigid-body plant (1) for a :class:`~wholearm.robot.Robot`."""

    def __init__(self, robot: Robot, substeps: int = 4, backend: str | None = None):
        from . import _fast

        substeps = count("substeps", substeps, 1, 1000, "plant substeps")
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.friction = robot.damping
        self.substeps = int(substeps)
        #: "numba" (the stages' arithmetic in two compiled calls, :func:`wholearm._fast.
        #: rk4_stage`) or "numpy": the same operations either way, the same states bit for
        #: bit (``tests/test_fast.py``); the ABA calls are Pinocchio's in both.
        self.backend = _fast.backend(backend)
        self._buf = np.zeros((10, robot.n))  # the compiled path's stage states and torques

    def acceleration(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q'' of (1), (12): ABA with the viscous friction F q' moved to the torque side."""
        return pin.aba(self.model, self.data, q, v, tau - self.friction * v)

    def step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float):
        """Advance (q, v) over ``dt`` [s] with the torque held; returns the new (q, v).

        Raises:
            ParameterError: q, v or tau not of shape ``(n,)`` or not real numbers, or dt
                not a positive finite number of seconds.
        """
        n = self.robot.n
        q, v, tau = as_input(q, (n,), "q"), as_input(v, (n,), "v"), as_input(tau, (n,), "tau")
        if not (type(dt) is float and 0 < dt < math.inf) and (
                isinstance(dt, bool) or not isinstance(dt, numbers.Real)
                or not (finite(dt) and dt > 0)):
            raise ParameterError(f"plant step dt must be a positive number of seconds, got "
                                 f"{dt!r}", parameter="dt")
        if self.backend == "numba":
            return self._step_compiled(q, v, tau, dt)
        h = dt / self.substeps
        acc = self.acceleration
        for _ in range(self.substeps):
            a1 = acc(q, v, tau)
            q2, v2 = q + 0.5 * h * v, v + 0.5 * h * a1
            a2 = acc(q2, v2, tau)
            q3, v3 = q + 0.5 * h * v2, v + 0.5 * h * a2
            a3 = acc(q3, v3, tau)
            q4, v4 = q + h * v3, v + h * a3
            a4 = acc(q4, v4, tau)
            q = q + (h / 6.0) * (v + 2 * v2 + 2 * v3 + v4)
            v = v + (h / 6.0) * (a1 + 2 * a2 + 2 * a3 + a4)
        return q, v

    def _step_compiled(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float):
        """:meth:`step` with each stage's vector arithmetic in one compiled call."""
        from . import _fast

        h = dt / self.substeps
        half, sixth = 0.5 * h, h / 6.0
        model, data, F = self.model, self.data, self.friction
        q = np.array(q, float)
        v = np.array(v, float)
        tau = np.asarray(tau, float)
        q2, v2, q3, v3, q4, v4, t1, t2, t3, t4 = self._buf[:10]
        np.subtract(tau, F * v, out=t1)
        for _ in range(self.substeps):
            a1 = pin.aba(model, data, q, v, t1)
            _fast.rk4_stage(q, v, v, a1, half, tau, F, q2, v2, t2)
            a2 = pin.aba(model, data, q2, v2, t2)
            _fast.rk4_stage(q, v, v2, a2, half, tau, F, q3, v3, t3)
            a3 = pin.aba(model, data, q3, v3, t3)
            _fast.rk4_stage(q, v, v3, a3, h, tau, F, q4, v4, t4)
            a4 = pin.aba(model, data, q4, v4, t4)
            _fast.rk4_combine(q, v, v2, v3, v4, a1, a2, a3, a4, sixth, tau, F, t1)
        return q, v
