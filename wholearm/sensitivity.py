"""The sensitivity system (14): S = d(xi)/d(tau_o), integrated on-line.

    S' = A S + B                                                            (14)

with A = df/dxi and B = df/dtau_o from :class:`~wholearm.closed_loop.ClosedLoop`.

Two facts of the paper's setting shape the discretization (paper notes 7 and 8):

* (14) is stiff: A has the closed loop's fast poles (about -2050 1/s with Table I alone, so
  explicit Euler at the 2 ms control period diverges; -856 1/s with the default 1e-3 kg m^2
  armature, inside explicit Euler's limit). Implicit (backward) Euler is A-stable:
  ``S+ = (I - T A)^-1 (S + T B)``.
* Proposition 1 does not hold for a redundant arm: the Cartesian PID gives no stiffness in
  the n - m null-space directions, so A has eigenvalues at or near zero and S would grow
  without bound. A forgetting factor lambda (a leak) is added:
  ``S' = (A - lambda I) S + B``, which bounds S by about ``|B| / lambda`` there and weights
  the past with ``exp(-lambda t)``: the gradient then measures the effect of tau_o over the
  last ``1 / lambda`` seconds, which is what an on-line method can act on.
"""

from __future__ import annotations

import numpy as np

from . import _fast
from .exceptions import ParameterError

try:  # LAPACK's gesv without np.linalg.solve's Python-level checks (3x faster for 8 x 8)
    from numpy.linalg import _umath_linalg as _ul

    def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return _ul.solve(a, b, signature="dd->d")

    _solve(np.eye(2), np.ones((2, 1)))
except Exception:  # pragma: no cover - other numpy layouts
    _solve = np.linalg.solve


class SensitivitySystem:
    """Integrates (14) with implicit Euler and a forgetting factor.

    ``backend``: "numba" (compiled, :mod:`wholearm._fast`) or "numpy" (the reference) for
    the implicit step; None for the default.
    """

    def __init__(self, k: int, n: int, forgetting: float = 1.0, method: str = "implicit-euler",
                 backend: str | None = None):
        self.backend = _fast.backend(backend)
        if not (forgetting >= 0 and np.isfinite(forgetting)):
            raise ParameterError(f"forgetting must be non-negative, got {forgetting}")
        if method not in ("implicit-euler", "explicit-euler"):
            raise ParameterError(
                f"unknown sensitivity method '{method}'; choices: implicit-euler, explicit-euler"
            )
        self.k, self.n = k, n
        self.forgetting = float(forgetting)
        self.method = method
        self.S = np.zeros((k, n))
        self._I = np.eye(k)

    def reset(self) -> None:
        """S = 0 (the loop starts unperturbed)."""
        self.S[:] = 0.0

    def step(self, A: np.ndarray, B: np.ndarray, dt: float) -> np.ndarray:
        """Advance S over dt [s]; returns the new S ``(k, n)``."""
        lam = self.forgetting
        if self.method == "implicit-euler" and self.backend == "numba":
            if not _fast.sensitivity_step(A, B, self.S, dt, lam):
                self.S[:] = np.nan  # singular: the flow's finiteness check stops the run
        elif self.method == "implicit-euler":
            M = (1.0 + dt * lam) * self._I - dt * A
            # A singular M gives NaN here; the flow's finiteness check stops the run then.
            self.S = _solve(M, self.S + dt * B)
        else:  # kept for the stability test: it is not stable for the stiff loop
            self.S = self.S + dt * ((A - lam * self._I) @ self.S + B)
        return self.S
