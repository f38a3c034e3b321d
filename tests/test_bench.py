"""The benchmark's references: the finite-difference A, B the analytic ones are timed against."""

from __future__ import annotations

import numpy as np

from wholearm.bench import jacobians_forward
from wholearm.closed_loop import ClosedLoop
from wholearm.controller import PIDGains


def test_forward_differences_take_n_plus_k_plus_1_evaluations_and_match(planar, rng):
    loop = ClosedLoop.from_gains(planar, PIDGains.make(1000, 60, 50, 2), planar.effort_limit * 50, True)
    calls = {"n": 0}
    f = loop.f

    def counted(*args):
        calls["n"] += 1
        return f(*args)

    loop.f = counted
    q = rng.uniform(-1.5, 1.5, 3)
    xi = np.concatenate([q, rng.uniform(-1, 1, 3), rng.uniform(-0.01, 0.01, 2)])
    xr, xdr, to = planar.tip_position(q) + 0.002, np.zeros(2), rng.normal(0, 0.2, 3)
    A, B = jacobians_forward(loop, xi, to, xr, xdr)
    assert calls["n"] == loop.n + loop.k + 1 == 12  # the cheapest a user would write
    calls["n"] = 0
    loop.jacobians_fd(xi, to, xr, xdr)
    assert calls["n"] == 2 * (loop.n + loop.k) == 22  # central differences
    lj = loop.jacobians_at(xi, to, xr, xdr)
    # First-order accurate: h = 1e-7 leaves about 1e-6 of each matrix's scale.
    assert np.max(np.abs(A - lj.A)) < 1e-5 * np.max(np.abs(lj.A))
    assert np.max(np.abs(B - lj.B)) < 1e-5 * np.max(np.abs(lj.B))
