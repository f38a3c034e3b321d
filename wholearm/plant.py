"""The continuous plant (1), integrated between control instants.

M(q) q'' + C(q, q') q' + F q' + G(q) = tau, with the forward dynamics from Pinocchio's ABA
(armature included) and viscous friction F q' applied on the torque side. Between two
control instants the torque is held (zero-order hold) and the state is advanced by
``substeps`` classical Runge-Kutta 4 steps; ``tests/test_plant.py`` shows that halving the
step changes the trajectory by far less than the tracking tolerances.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .robot import Robot


class Plant:
    """Rigid-body plant (1) for a :class:`~wholearm.robot.Robot`."""

    def __init__(self, robot: Robot, substeps: int = 4):
        if int(substeps) < 1:
            from .exceptions import ParameterError

            raise ParameterError(f"plant substeps must be >= 1, got {substeps}",
                                 parameter="substeps")
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.friction = robot.damping
        self.substeps = int(substeps)

    def acceleration(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q'' of (1), (12): ABA with the viscous friction F q' moved to the torque side."""
        return pin.aba(self.model, self.data, q, v, tau - self.friction * v)

    def step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float):
        """Advance (q, v) over ``dt`` [s] with the torque held; returns the new (q, v)."""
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
