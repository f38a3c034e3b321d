"""Master devices: kinematic models of the operator's side.

The loop reads master joint samples at the control rate and applies only the master's
direct kinematics (3), as the paper does. The inverse kinematics here exists to turn an
operator's pen path into those joint samples.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from .exceptions import ParameterError
from .guards import as_input
from .schema import finite


class MasterDevice(ABC):
    """A master arm: direct kinematics and the inverse used to script an operator."""

    #: Joint configuration at t = 0.
    q0: np.ndarray

    @abstractmethod
    def dk(self, qm: np.ndarray) -> np.ndarray:
        """End-effector position X_m ``(3,)`` [m] in the master frame, (3)."""

    @abstractmethod
    def ik(self, x: np.ndarray, q_guess: np.ndarray) -> np.ndarray:
        """Joint configuration reaching ``x``, on the branch of ``q_guess``."""

    def joint_samples(self, X: np.ndarray) -> np.ndarray:
        """Joint samples ``(N, 3)`` for a Cartesian path ``X`` ``(N, 3)``, branch-continuous."""
        out = np.empty((len(X), len(self.q0)))
        q = self.q0.copy()
        for k, x in enumerate(X):
            q = self.ik(x, q)
            out[k] = q
        return out


class ParallelMaster3(MasterDevice):
    """The paper's 3-DOF parallel master, direct kinematics (22).

    ``form="consistent"`` (default): a parallelogram linkage driven by the absolute angles
    q2, q3 and rotated about x by q1::

        x = l2 cos q2 + l3 cos q3,  r = l2 sin q2 + l3 sin q3,  y = r cos q1,  z = r sin q1

    which gives the stated initial position (0.25, -0.26, 0) at q = (0, 0, -pi/2).
    ``form="printed"``: (22) exactly as printed, which gives (0, -0.01, 0) there; see
    "Deviations from the paper" in the README (paper note 2).
    """

    def __init__(self, l2: float = 0.25, l3: float = 0.26, form: str = "consistent"):
        if not (l2 > 0 and l3 > 0 and finite(l2) and finite(l3)):
            raise ParameterError(f"master link lengths must be positive, got {l2}, {l3}",
                                 parameter="lengths")
        if form not in ("consistent", "printed"):
            raise ParameterError(f"unknown form '{form}'; choices: consistent, printed",
                                 parameter="form")
        self.l2, self.l3, self.form = float(l2), float(l3), form
        self.q0 = np.array([0.0, 0.0, -math.pi / 2])

    def dk(self, qm: np.ndarray) -> np.ndarray:
        """Direct kinematics (22) in the selected form. A NaN in qm gives NaN in X_m (the
        reference the controller's guards then refuse, :mod:`wholearm.guards`).

        Raises:
            ParameterError: qm not three real numbers.
        """
        q1, q2, q3 = as_input(qm, (3,), "qm")
        l2, l3 = self.l2, self.l3
        if self.form == "consistent":
            x = l2 * math.cos(q2) + l3 * math.cos(q3)
            r = l2 * math.sin(q2) + l3 * math.sin(q3)
            return np.array([x, r * math.cos(q1), r * math.sin(q1)])
        x = l2 * math.sin(q2) + l3 * math.cos(q3)
        y = (l2 * math.cos(q2) + l3 * math.sin(q3)) * math.cos(q1)
        z = (l2 * math.cos(q2) + l3 * math.cos(q3)) * math.sin(q1)
        return np.array([x, y, z])

    def reachable(self, x: np.ndarray) -> bool:
        """Whether the consistent-form linkage reaches ``x``."""
        d = math.hypot(x[0], math.hypot(x[1], x[2]))
        return abs(self.l2 - self.l3) + 1e-9 <= d <= self.l2 + self.l3 - 1e-9

    def ik(self, x: np.ndarray, q_guess: np.ndarray) -> np.ndarray:
        """Inverse of (22): closed form for the consistent form, Newton for the printed one."""
        if self.form == "printed":
            return self._ik_newton(np.asarray(x, float), np.asarray(q_guess, float))
        l2, l3 = self.l2, self.l3
        rr = math.hypot(x[1], x[2])
        # The stated initial pose has r < 0 (arm below the x axis): keep that branch.
        r = -rr
        q1 = math.atan2(-x[2], -x[1]) if rr > 1e-12 else float(q_guess[0])
        d = math.hypot(x[0], r)
        if not self.reachable(x):
            raise ParameterError(f"master cannot reach {np.round(x, 4).tolist()} "
                                 f"(|x| = {d:.3f} m)", parameter="position")
        phi = math.atan2(r, x[0])
        beta = math.acos(max(-1.0, min(1.0, (l2 * l2 + d * d - l3 * l3) / (2 * l2 * d))))
        q2 = phi + beta
        q3 = math.atan2(r - l2 * math.sin(q2), x[0] - l2 * math.cos(q2))
        q = np.array([q1, q2, q3])
        # Unwrap onto the guess so that samples are continuous.
        return q_guess + (q - q_guess + math.pi) % (2 * math.pi) - math.pi

    def _ik_newton(self, x: np.ndarray, q: np.ndarray) -> np.ndarray:
        q = q.copy()
        for _ in range(50):
            err = x - self.dk(q)
            if np.linalg.norm(err) < 1e-13:
                return q
            J = np.empty((3, 3))
            h = 1e-7
            for j in range(3):
                dq = np.zeros(3)
                dq[j] = h
                J[:, j] = (self.dk(q + dq) - self.dk(q - dq)) / (2 * h)
            q = q + np.linalg.lstsq(J, err, rcond=None)[0]
        if np.linalg.norm(x - self.dk(q)) > 1e-9:
            raise ParameterError(f"printed-form master cannot reach {np.round(x, 4).tolist()}",
                                 parameter="position")
        return q
