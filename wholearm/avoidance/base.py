"""The avoidance interface: what the loop asks of the tau_o part of (5)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from ..schema import Options
from ..controller import ControlInput, ControlOutput, SlaveController
from ..exceptions import ParameterError
from ..robot import Robot


class Avoidance(ABC):
    """Produces tau_o each control step and advances its own state afterwards.

    The loop calls :meth:`command` with what the controller knows at the instant, applies
    ``J^T F_PID + tau_o`` (saturated), then calls :meth:`advance` with the controller's
    output so that the method can integrate its internal dynamics over the control period.
    """

    name: str = ""
    #: The method's options, their defaults and checks (:class:`wholearm.config.Options`);
    #: the scenario's ``[controller.<name>]`` table is validated with it. None: no options.
    option_table: ClassVar[type[Options] | None] = None

    def __init__(self, n: int, **options):
        """For an arm of n joints: the options resolved by :attr:`option_table` (its
        defaults and checks), and tau_o starting at zero.

        Raises:
            ParameterError: an unknown or invalid option.
        """
        if self.option_table is None:
            if options:
                raise ParameterError(f"avoidance '{self.name}' takes no options, got "
                                     f"{', '.join(sorted(options))}")
            self.options: dict = {}
        else:
            self.options = self.option_table.resolve(options)
        self.n = n
        self.tau_o = np.zeros(n)

    def reset(self, robot: Robot, controller: SlaveController,  # noqa: B027 - optional hook
              dt: float) -> None:
        """Called before the first control period (and on every restart at k = 0).

        Args:
            robot: the slave's model.
            controller: the slave controller (5) that applies ``J^T F_PID + tau_o``, its
                gains and effort limits.
            dt: the control period T [s].
        """

    @abstractmethod
    def command(self, u: ControlInput) -> np.ndarray:
        """tau_o ``(n,)`` [N m] to apply at this instant."""

    def advance(self, u: ControlInput, out: ControlOutput, dt: float) -> None:  # noqa: B027
        """Update internal state over the control period ``dt`` [s]."""

    def takes_capsules(self) -> bool:
        """Whether the distances this method uses (after :meth:`reset`) are defined for
        capsule obstacles: the whole-arm clearance is, the link-end distance (18) and the
        planar 3R's closed-form self-motion scan are not."""
        return True

    def diagnostics(self) -> dict[str, float]:
        """Scalars worth recording each step (objective value, sensitivity norm, ...)."""
        return {}

    # -- state, for restarting the loop at an instant and for linearizing it ------------
    def get_state(self) -> np.ndarray:
        """A flat copy ``(s,)`` of every internal state that evolves over control periods.

        Together with the plant's (q, v) and the PID integral q_I this is what the loop
        needs to continue from an instant (:mod:`wholearm.stability` perturbs it).
        Subclasses with internal dynamics override this and :meth:`set_state`, and
        document the layout. Default: no state, an empty array.
        """
        return np.zeros(0)

    def set_state(self, x: np.ndarray) -> None:
        """Restore a state returned by :meth:`get_state` (the array is copied).

        Raises:
            ParameterError: ``x`` has the wrong size or is not finite.
        """
        if np.asarray(x).size != 0:
            raise ParameterError(
                f"avoidance '{self.name}' has no internal state; expected an empty array, "
                f"got {np.asarray(x).size} values")

    def state_layout(self) -> tuple[tuple[str, int], ...]:
        """Names and sizes of the consecutive blocks of :meth:`get_state` (for reports).

        Default: one block named ``"avoidance"``, or none if there is no state.
        """
        size = self.get_state().size
        return (("avoidance", size),) if size else ()


class NoAvoidance(Avoidance):
    """tau_o = 0: the PID part of (5) alone."""

    name = "none"

    def __init__(self, n: int, **_):
        self.zero = np.zeros(n)

    def command(self, u: ControlInput) -> np.ndarray:
        """Zero torque."""
        return self.zero
