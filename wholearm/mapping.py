"""Master-to-slave workspace map (paper note 3: the paper gives none, so identity by default)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .exceptions import ParameterError
from .schema import finite

#: The board's orientations: the master's axes in the slave's frame before ``rpy``.
BOARDS = {
    "flat": np.eye(3),
    "vertical": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),  # R_x(90 deg)
}


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """``R_z(yaw) R_y(pitch) R_x(roll)`` ``(3, 3)``: rotations about the fixed x, y, z axes."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


@dataclass(frozen=True)
class WorkspaceMap:
    """Map a master position X_m to the slave's task reference.

    ``x_ref = offset + scale * R @ X_m[axes]``. On a planar task R is the rotation by
    ``rotation`` about the normal of the task plane. On a spatial task (m = 3)
    ``R = R_rpy(rpy) @ R_board``: ``board = "flat"`` keeps the master's board (its x-y plane,
    the pen lifting along +z) parallel to the slave's x-y plane (``R_board = I``);
    ``"vertical"`` stands it up (``R_board = R_x(90 deg)``: master y goes to slave z, the
    pen lifts along slave -y); ``rpy`` (roll, pitch, yaw about the slave's fixed x, y, z
    axes, ``R_rpy = R_z(yaw) R_y(pitch) R_x(roll)``) then orients the board in the slave's
    workspace.

    Attributes:
        axes: master axes read into the task ``(m,)``.
        scale: uniform scale [-].
        rotation: in-plane rotation [rad] (planar tasks only).
        offset: translation ``(m,)`` [m].
        board: ``"flat"`` or ``"vertical"`` (spatial tasks only).
        rpy: roll, pitch, yaw [rad] (spatial tasks only).
    """

    axes: tuple[int, ...] = (0, 1)
    scale: float = 1.0
    rotation: float = 0.0
    offset: tuple[float, ...] = (0.0, 0.0)
    board: str = "flat"
    rpy: tuple[float, ...] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        m = len(self.axes)
        if len(set(self.axes)) != m:
            raise ParameterError(f"axes must be distinct master axes, got {list(self.axes)}: "
                                 "one master coordinate cannot drive two task axes",
                                 parameter="axes")
        if not (finite(self.scale) and self.scale > 0):
            raise ParameterError(f"scale must be positive and finite, got {self.scale}",
                                 parameter="scale")
        if len(self.offset) != m or not all(finite(o) for o in self.offset):
            raise ParameterError(f"offset must be {m} finite values, got {self.offset}",
                                 parameter="offset")
        if not finite(self.rotation) or (m != 2 and self.rotation != 0.0):
            raise ParameterError("rotation must be finite, and 0 for a spatial task",
                                 parameter="rotation")
        if self.board not in BOARDS:
            raise ParameterError(f"board must be one of {', '.join(BOARDS)}, got "
                                 f"{self.board!r}", parameter="board")
        if len(self.rpy) != 3 or not all(finite(a) for a in self.rpy):
            raise ParameterError(f"rpy must be 3 finite angles, got {self.rpy}",
                                 parameter="rpy")
        if m != 3 and (self.board != "flat" or any(self.rpy)):
            raise ParameterError("a board orientation needs a spatial task (3 task axes)",
                                 parameter="board" if self.board != "flat" else "rpy")

    @property
    def matrix(self) -> np.ndarray:
        """The linear part ``scale * R`` ``(m, m)``."""
        m = len(self.axes)
        if m == 2:
            c, s = math.cos(self.rotation), math.sin(self.rotation)
            return self.scale * np.array([[c, -s], [s, c]])
        if m != 3:
            return self.scale * np.eye(m)
        return self.scale * rpy_matrix(*self.rpy) @ BOARDS[self.board]

    def __call__(self, X_m: np.ndarray) -> np.ndarray:
        """Reference for the slave, for one ``(3,)`` or many ``(N, 3)`` master positions.

        Raises:
            ParameterError: positions that are not ``(3,)`` or ``(N, 3)`` real numbers.
        """
        try:
            X = np.asarray(X_m, dtype=float)
        except (TypeError, ValueError, OverflowError):
            X = np.empty(0)
        if X.ndim not in (1, 2) or X.shape[-1] != 3:
            try:
                got = str(np.shape(X_m))
            except ValueError:
                got = "a ragged sequence"
            raise ParameterError(f"master positions must have shape (3,) or (N, 3), got "
                                 f"{got}", parameter="X_m")
        X = X[..., list(self.axes)]
        return np.asarray(self.offset) + X @ self.matrix.T
