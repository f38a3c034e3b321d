"""wholearm: teleoperation of redundant arms with whole-arm obstacle avoidance.

The controller of "Whole-Arm obstacle avoidance for non similar redundant teleoperated
robots" (AMCA 2009): a Cartesian PID mapped by J^T (5)-(8) plus a torque tau_o from an
on-line gradient flow (10) over closed-loop state sensitivities (11)-(14), on Pinocchio.

``Robot``, ``Kinematics`` and ``load_robot`` are loaded on first use, so that importing the
package (as the command line does) does not load Pinocchio yet.
"""

from .exceptions import (
    InvalidFrame,
    MeasurementError,
    ModelError,
    ParameterError,
    RunFolderError,
    ScenarioError,
    SimulationError,
    SuiteError,
    WholearmError,
)

__version__ = "0.1.0"

_LAZY = {"Kinematics", "Robot", "load_robot"}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        from . import robot

        return getattr(robot, name)
    raise AttributeError(f"module 'wholearm' has no attribute {name!r}")


__all__ = [
    "InvalidFrame",
    "Kinematics",
    "MeasurementError",
    "ModelError",
    "ParameterError",
    "Robot",
    "RunFolderError",
    "ScenarioError",
    "SimulationError",
    "SuiteError",
    "WholearmError",
    "load_robot",
]
