"""One exception hierarchy for the package.

Every error that wholearm raises on bad input derives from :class:`WholearmError`, so a
caller (and the command line) can tell a user mistake from a bug.
"""

from __future__ import annotations

from collections.abc import Iterable


class WholearmError(Exception):
    """Base class of every error raised by wholearm."""


class ModelError(WholearmError):
    """A robot model cannot be loaded or is unusable (malformed URDF, unknown name)."""


class InvalidFrame(ModelError):
    """A frame name does not exist in the model."""

    def __init__(self, name: str, valid: Iterable[str]):
        self.name = name
        self.valid = sorted(valid)
        shown = ", ".join(self.valid[:30]) + (" ..." if len(self.valid) > 30 else "")
        super().__init__(f"unknown frame '{name}'; frames of this model: {shown}")


class ScenarioError(WholearmError):
    """A scenario file or value is invalid. The message names the key and the valid choices."""

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f"{key}: {message}" if key else message)


class ParameterError(WholearmError):
    """An impossible parameter passed through the Python API.

    ``parameter`` names the parameter at fault as the raising class knows it (an option's
    name, ``"kp"``, ``"effort_limit"``), or is None; it is never a scenario's key:
    :func:`wholearm.scenario.build` maps it to one.
    """

    def __init__(self, message: str, parameter: str | None = None):
        self.parameter = parameter
        super().__init__(message)


class MeasurementError(WholearmError):
    """A sensor produced a non-finite or otherwise unusable measurement."""


class SimulationError(WholearmError):
    """The simulation became non-finite or otherwise failed half way."""


class RunFolderError(WholearmError):
    """A run folder cannot be read or written (missing, corrupt, not writable)."""


class SuiteError(WholearmError):
    """A scenario suite cannot be read or run (no index, runs of another configuration)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread where Ctrl-C raises :class:`KeyboardInterrupt`.

    Not a :class:`WholearmError`: like Ctrl-C it stops a run, which keeps its samples
    (``error = "terminated"``) and writes its folder marked partial.
    """
