"""Master-to-slave workspace map (paper note 3: the paper gives none, so identity by default)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .exceptions import ParameterError


@dataclass(frozen=True)
class WorkspaceMap:
    """Map a master position X_m to the slave's task reference.

    ``x_ref = offset + scale * R(rotation) @ X_m[axes]``, with R a rotation about the normal
    of the task plane (planar tasks) or the identity (spatial tasks, ``rotation`` = 0).

    Attributes:
        axes: master axes read into the task ``(m,)``.
        scale: uniform scale [-].
        rotation: in-plane rotation [rad] (planar tasks only).
        offset: translation ``(m,)`` [m].
    """

    axes: tuple[int, ...] = (0, 1)
    scale: float = 1.0
    rotation: float = 0.0
    offset: tuple[float, ...] = (0.0, 0.0)

    def __post_init__(self) -> None:
        m = len(self.axes)
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ParameterError(f"scale must be positive and finite, got {self.scale}",
                                 parameter="scale")
        if len(self.offset) != m or not all(math.isfinite(o) for o in self.offset):
            raise ParameterError(f"offset must be {m} finite values, got {self.offset}",
                                 parameter="offset")
        if not math.isfinite(self.rotation) or (m != 2 and self.rotation != 0.0):
            raise ParameterError("rotation must be finite, and 0 for a spatial task",
                                 parameter="rotation")

    @property
    def matrix(self) -> np.ndarray:
        """The linear part ``scale * R`` ``(m, m)``."""
        m = len(self.axes)
        if m == 2:
            c, s = math.cos(self.rotation), math.sin(self.rotation)
            return self.scale * np.array([[c, -s], [s, c]])
        return self.scale * np.eye(m)

    def __call__(self, X_m: np.ndarray) -> np.ndarray:
        """Reference for the slave, for one ``(3,)`` or many ``(N, 3)`` master positions."""
        X = np.asarray(X_m, dtype=float)[..., list(self.axes)]
        return np.asarray(self.offset) + X @ self.matrix.T
