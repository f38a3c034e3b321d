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


def test_the_floors_distance_model_gives_the_controllers_clearances(planar, rng):
    """The floor times the same coal query the whole-arm term runs: same pairs, same numbers."""
    import pinocchio as pin

    from wholearm.bench import distance_model
    from wholearm.objective import ObjectiveContext, obstacle_term

    radii = np.array([0.02, 0.035])
    gm, gd, spheres = distance_model(planar, radii)
    L = len(planar.link_ids)
    assert len(spheres) == 2 and len(gd.distanceResults) == 2 * L  # one box a link
    term = obstacle_term(planar, 1e-3, 1e-3, "whole-arm")
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, 3)
        obs = np.column_stack([rng.uniform(-0.3, 0.3, (2, 2)), np.zeros(2)])
        kin = planar.kinematics(q, np.zeros(3))
        _, _, clear = term.distances(ObjectiveContext(planar, kin, kin.x, obs, radii))
        for o, sphere in enumerate(spheres):
            sphere.placement.translation = obs[o]
        pin.updateGeometryPlacements(planar.model, planar.data, gm, gd)
        pin.computeDistances(gm, gd)
        floor = np.array([r.min_distance for r in gd.distanceResults]).reshape(2, L)
        assert np.allclose(floor, clear, atol=1e-12)
        assert clear.min() < 0.3  # the obstacles are near the arm, not a trivial case


def test_the_panda_benchmark_state_has_its_spheres_near_the_arm_but_clear_of_it():
    """panda_step_us_1 and _16 time the avoiding step at q0 with 1 and 16 resting spheres:
    every sphere within the potential's reach of the arm, none touching it."""
    from wholearm.bench import PANDA_Q0, panda_scenario
    from wholearm.distance import WholeArmDistance
    from wholearm.scenario import build, resolve

    for k in (1, 16):
        sim = build(resolve(panda_scenario(k)))
        assert len(sim.obstacles) == k and sim.robot.n == 7
        obs = np.array([o.position(0.0) for o in sim.obstacles])
        c = WholeArmDistance(sim.robot).query(obs, np.full(k, 0.04), q=np.array(PANDA_Q0),
                                              gradient=False)
        assert c.clearance.shape == (k, 7)
        assert 0.0 < c.min < 0.5


def test_fixed_step_percentiles_time_each_call():
    """Each call is timed: a call that sleeps 1 ms in one of every 10 calls puts p99 at
    least 1 ms above a p50 of no sleep."""
    import time

    from wholearm.bench import fixed_step_percentiles

    n = [0]

    def step():
        n[0] += 1
        if n[0] % 10 == 0:
            time.sleep(1e-3)

    r = fixed_step_percentiles(step, 200)
    assert n[0] == 200
    assert r["fixed_step_p50_us"] < 500 and r["fixed_step_p99_us"] >= 1000
    assert r["fixed_step_p99_over_p50"] == r["fixed_step_p99_us"] / r["fixed_step_p50_us"]
