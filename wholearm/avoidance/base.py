"""The avoidance interface: what the loop asks of the tau_o part of (5)."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from ..controller import ControlInput, ControlOutput


class Avoidance(ABC):
    """Produces tau_o each control step and advances its own state afterwards.

    The loop calls :meth:`command` with what the controller knows at the instant, applies
    ``J^T F_PID + tau_o`` (saturated), then calls :meth:`advance` with the controller's
    output so that the method can integrate its internal dynamics over the control period.
    """

    name: str = ""
    #: Options that take a scalar or one value per joint (``per_joint``) or per link frame
    #: (``per_link``); :func:`wholearm.scenario.build` checks their lengths before the run.
    per_joint: tuple[str, ...] = ()
    per_link: tuple[str, ...] = ()

    def reset(self, sim) -> None:  # noqa: B027 - optional hook
        """Called once before the run with the :class:`~wholearm.sim.Simulation`."""

    @abstractmethod
    def command(self, u: ControlInput) -> np.ndarray:
        """tau_o ``(n,)`` [N m] to apply at this instant."""

    def advance(self, u: ControlInput, out: ControlOutput, dt: float) -> None:  # noqa: B027
        """Update internal state over the control period ``dt`` [s]."""

    def diagnostics(self) -> dict[str, float]:
        """Scalars worth recording each step (objective value, sensitivity norm, ...)."""
        return {}


class NoAvoidance(Avoidance):
    """tau_o = 0: the PID part of (5) alone."""

    name = "none"

    def __init__(self, n: int, **_):
        self.zero = np.zeros(n)

    def command(self, u: ControlInput) -> np.ndarray:
        """Zero torque."""
        return self.zero
