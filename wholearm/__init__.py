"""wholearm: teleoperation of redundant arms with whole-arm obstacle avoidance.

The controller of "Whole-Arm obstacle avoidance for non similar redundant teleoperated
robots" (AMCA 2009): a Cartesian PID mapped by J^T (5)-(8) plus a torque tau_o from an
on-line gradient flow (10) over closed-loop state sensitivities (11)-(14), on Pinocchio.
"""

from .exceptions import (
    InvalidFrame,
    MeasurementError,
    ModelError,
    ParameterError,
    ScenarioError,
    SimulationError,
    WholearmError,
)
from .robot import Kinematics, Robot, load_robot

__version__ = "0.1.0"

__all__ = [
    "InvalidFrame",
    "Kinematics",
    "MeasurementError",
    "ModelError",
    "ParameterError",
    "Robot",
    "ScenarioError",
    "SimulationError",
    "WholearmError",
    "load_robot",
]
