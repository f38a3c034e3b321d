"""The sensitivity system (14): stiff, needs an A-stable step; bounded with forgetting."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.closed_loop import ClosedLoop
from wholearm.controller import PIDGains
from wholearm.robot import load_robot
from wholearm.sensitivity import SensitivitySystem


def loop_at_rest(planar):
    """The closed loop's Jacobians at rest on the reference."""
    loop = ClosedLoop.from_gains(planar, PIDGains.make(1000, 60, 50, 2), planar.effort_limit, True)
    q = np.array([0.3, 0.8, 0.7])
    xi = np.concatenate([q, np.zeros(3), np.zeros(2)])
    lj = loop.jacobians_at(xi, np.zeros(3), planar.tip_position(q), np.zeros(2))
    return loop, lj


def test_the_loop_is_stiff_and_has_a_null_space_mode(planar):
    _, lj = loop_at_rest(planar)
    ev = np.linalg.eigvals(lj.A)
    # Fast closed-loop pole: -856 1/s with the 1e-3 kg m^2 armature, -2055 1/s with
    # Table I alone (paper note 7).
    assert ev.real.min() < -500.0
    _, lj0 = loop_at_rest(load_robot("planar3r", armature=0.0))
    assert np.linalg.eigvals(lj0.A).real.min() < -1500.0
    # Redundancy: an eigenvalue at (or near) zero, Proposition 1 fails (paper note 8).
    assert np.min(np.abs(ev)) < 1.0


def explicit_step_radius(lj, dt=0.002, lam=2.0) -> float:
    """Spectral radius of explicit Euler's step matrix I + dt (A - lambda I) for (14)."""
    return float(np.max(np.abs(np.linalg.eigvals(np.eye(len(lj.A)) + dt * (lj.A - lam * np.eye(
        len(lj.A)))))))


def test_explicit_euler_at_2ms_diverges_implicit_does_not():
    # Table I alone (armature 0): the fast pole, -2055 1/s at this state, times 2 ms is
    # beyond explicit Euler's stability limit 2 (README, "Sensitivities (14)").
    _, lj = loop_at_rest(load_robot("planar3r", armature=0.0))
    pole = np.linalg.eigvals(lj.A).real.min()
    assert -2150.0 < pole < -1950.0 and -pole * 0.002 > 2.0
    assert explicit_step_radius(lj) > 3.0
    exp = SensitivitySystem(8, 3, forgetting=2.0, method="explicit-euler")
    imp = SensitivitySystem(8, 3, forgetting=2.0)
    for _ in range(500):  # 1 s
        exp.step(lj.A, lj.B, 0.002)
        imp.step(lj.A, lj.B, 0.002)
    assert not np.all(np.isfinite(exp.S)) or np.abs(exp.S).max() > 1e6
    assert np.abs(imp.S).max() < 100.0


def test_with_the_default_armature_explicit_euler_is_stable_at_that_state(planar):
    """With the 1e-3 kg m^2 armature of every scenario the fast pole is -856 1/s: 2 ms times
    it is 1.71, inside explicit Euler's limit 2, and explicit Euler converges at the state
    where it diverges with armature 0, to the same S as implicit Euler."""
    _, lj = loop_at_rest(planar)
    pole = np.linalg.eigvals(lj.A).real.min()
    assert -900.0 < pole < -800.0 and 1.6 < -pole * 0.002 < 1.8
    # The step's spectral radius is set by the forgetting factor: 1 - 2 ms x 2 1/s.
    assert explicit_step_radius(lj) == pytest.approx(0.996, abs=1e-6)
    exp = SensitivitySystem(8, 3, forgetting=2.0, method="explicit-euler")
    imp = SensitivitySystem(8, 3, forgetting=2.0)
    for _ in range(5000):  # 10 s
        exp.step(lj.A, lj.B, 0.002)
        imp.step(lj.A, lj.B, 0.002)
    S_inf = np.linalg.solve(2.0 * np.eye(8) - lj.A, lj.B)
    assert np.allclose(exp.S, S_inf, rtol=1e-6, atol=1e-6 * np.abs(S_inf).max())
    assert np.allclose(imp.S, S_inf, rtol=1e-6, atol=1e-6 * np.abs(S_inf).max())


def test_explicit_euler_with_the_default_armature_runs_the_paper_scenario():
    """The README's claim: explicit Euler also holds the paper's 60 s run at the default
    armature, and meets the same claims as implicit Euler there."""
    from wholearm.paper import paper_runs
    from wholearm.scenario import build, resolve

    raw = paper_runs()["obstacle-recommended"]
    assert "armature" not in raw["robot"] or raw["robot"]["armature"] == 1e-3
    raw["controller"]["gradient_flow"] = {"sensitivity": "explicit-euler"}
    sim = build(resolve(raw))
    assert sim.avoidance.sens.method == "explicit-euler"
    assert np.all(sim.robot.model.armature == 1e-3)
    res = sim.run()
    m = res.metrics
    assert m["completed"] and m["finite"] and not m["collided"]
    assert min(m["min_clearance_per_link_m"]) >= 0.010
    assert m["tracking_rms_m"] <= 3e-3 and m["tracking_max_m"] <= 15e-3
    assert np.all(np.isfinite(res.diagnostics["S_norm"]))
    assert res.diagnostics["S_norm"].max() < 50.0


def test_forgetting_keeps_s_bounded_without_it_s_grows(planar):
    _, lj = loop_at_rest(planar)
    leak = SensitivitySystem(8, 3, forgetting=2.0)
    none = SensitivitySystem(8, 3, forgetting=0.0)
    peaks_leak, peaks_none = [], []
    for k in range(30000):  # 60 s, frozen state: the worst case for the null space
        leak.step(lj.A, lj.B, 0.002)
        none.step(lj.A, lj.B, 0.002)
        if k % 5000 == 4999:
            peaks_leak.append(np.abs(leak.S).max())
            peaks_none.append(np.abs(none.S).max())
    # With the leak S converges to the fixed point of (A - lambda I) S + B = 0.
    S_inf = np.linalg.solve(2.0 * np.eye(8) - lj.A, lj.B)
    assert np.allclose(leak.S, S_inf, rtol=1e-6, atol=1e-9)
    assert abs(peaks_leak[-1] - peaks_leak[-2]) < 1e-6 * peaks_leak[-1]
    # Without it the null-space sensitivity keeps growing (about linearly).
    assert peaks_none[-1] > 5 * peaks_leak[-1]
    assert peaks_none[-1] > 1.5 * peaks_none[2]


def test_s_stays_bounded_in_a_full_run():
    from wholearm.paper import paper_runs
    from wholearm.scenario import build, resolve

    raw = paper_runs()["obstacle-recommended"]
    raw["duration"] = 20.0
    res = build(resolve(raw)).run()
    S = res.diagnostics["S_norm"]
    assert np.all(np.isfinite(S))
    # Bounded over the run (it follows the configuration, it does not accumulate).
    assert S.max() < 50.0
