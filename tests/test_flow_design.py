"""The recommended flow's parts: null-space damping, the LM step, the self-motion scan,
and the obstacle estimator (docs/flow-design.md)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from wholearm import _fast
from wholearm.controller import ControlInput
from wholearm.estimation import ObstacleEstimator
from wholearm.exceptions import ParameterError, ScenarioError
from wholearm.objective import ObjectiveContext
from wholearm.planar import PlanarArm
from wholearm.robot import load_robot
from wholearm.scenario import build, resolve
from wholearm.self_motion import SelfMotionScan

NEAR = {
    "duration": 2.0, "settle_s": 1.0,
    "master": {"waypoints": [[0.0, 0.25, -0.26], [2.0, 0.22, -0.28]]},
    "obstacle": [{"radius": 0.02, "waypoints": [[0.0, -0.06, -0.24]]}],
    "controller": {"avoidance": "gradient-flow"},
}


@pytest.fixture(scope="module")
def flow():
    sim = build(resolve(NEAR))
    return sim, sim.avoidance


def _state(rng, n):
    return rng.uniform(-1.5, 1.5, n), rng.uniform(-1.0, 1.0, n)


def test_null_space_damping_leaves_the_tip_alone_and_only_dissipates(flow, rng):
    sim, av = flow
    robot = sim.robot
    for _ in range(20):
        q, v = _state(rng, robot.n)
        kin = robot.kinematics(q, v)
        D = av.null_space_damping_matrix(kin).copy()
        tau = -D @ v
        M = pin.crba(robot.model, robot.model.createData(), q)
        M = np.triu(M) + np.triu(M, 1).T
        tip_acc = kin.J @ np.linalg.solve(M, tau)  # J M^-1 tau: no tip acceleration
        # (up to the 1e-6 tr damping of Lambda, which matters near singular postures)
        assert np.abs(tip_acc).max() <= 1e-3 * np.abs(np.linalg.solve(M, tau)).max() + 1e-12
        assert v @ D @ v >= -1e-12  # dissipative
        # b M N v: the self-motion part of v decays at the rate b
        Jbar = np.linalg.solve(M, kin.J.T) @ np.linalg.inv(kin.J @ np.linalg.solve(M, kin.J.T))
        vn = v - Jbar @ (kin.J @ v)
        assert np.allclose(np.linalg.solve(M, D @ vn), av.nsd * vn,
                           atol=1e-3 * av.nsd * np.abs(vn).max())


def test_null_space_damping_enters_the_v_columns_of_A(flow, rng):
    """A's v columns match finite differences of f with the damping held as a feedback."""
    sim, av = flow
    robot, loop = sim.robot, av.loop
    n, m = robot.n, robot.m
    checked = 0
    for _ in range(8):
        q = rng.uniform(-1.5, 1.5, n)
        v = rng.uniform(-0.05, 0.05, n)  # slow enough that the PID does not saturate
        qI = rng.uniform(-1e-3, 1e-3, m)
        x_ref = robot.tip_position(q) + rng.uniform(-1e-3, 1e-3, m)
        xd = np.zeros(m)
        kin = robot.kinematics(q, v)
        D = av.null_space_damping_matrix(kin).copy()

        def f(xi, _D=D, _x=x_ref, _xd=xd):
            return loop.f(xi, -_D @ xi[n:2 * n], _x, _xd)

        xi = np.concatenate([q, v, qI])
        out = loop.controller.compute(ControlInput(0.0, robot.kinematics(q, v), x_ref, xd, qI,
                                                   np.zeros((0, 3)), np.zeros(0)), -D @ v)
        if out.saturated.any():
            continue
        lj = loop.jacobians(robot.kinematics(q, v), out.e, out.ed, out.force, out.tau,
                            out.tau_cmd, D)
        h = 1e-6
        for i in range(n, 2 * n):  # the v columns: exact, the damping held at D
            d = np.zeros(len(xi))
            d[i] = h
            col = (f(xi + d) - f(xi - d)) / (2 * h)
            scale = np.abs(lj.A[n:2 * n, n:2 * n]).max()
            assert np.abs(col - lj.A[:, i]).max() <= 1e-5 * scale
        checked += 1
    assert checked >= 4


def test_lm_step_numpy_and_compiled_agree(flow):
    if not _fast.AVAILABLE:
        pytest.skip("numba is not installed")
    sim, _ = flow
    runs = {}
    for enabled in (True, False):
        sim = build(resolve(NEAR))
        sim.avoidance.backend = "numba" if enabled else "numpy"
        runs[enabled] = sim.run().arrays
    for k in ("q", "v", "tau_o"):
        assert np.abs(runs[True][k] - runs[False][k]).max() <= 1e-9


def test_trust_region_bounds_the_predicted_self_motion(flow):
    sim, av = flow
    robot = sim.robot
    q = np.array([0.3, 0.8, 1.0])
    kin = robot.kinematics(q, np.zeros(3))
    obs = np.array([[kin.p[0] - 0.05, kin.p[1], 0.0]])
    ctx = ObjectiveContext(robot, kin, kin.x.copy(), obs, np.array([0.02]))
    S = np.zeros((av.loop.k, robot.n))
    S[:3] = np.eye(3) * 2.0
    av._t = 10.0
    dtau, _ = av.lm_step(ctx, S)
    assert np.abs(S[:3] @ dtau).max() <= av.lm_step_max + 1e-12
    assert np.abs(S[:3] @ dtau).max() > 0.0


def test_flow_is_stable_for_any_gain_at_a_state_near_the_obstacle():
    """The loop's one-period map (wholearm.stability) near the obstacle: with the LM flow
    the spectral radius stays at the PID loop's own floor from gamma 2.5 to 640, while the
    first-order flow grows for a large gamma at the same kind of state."""
    from wholearm import stability as st

    def rho(gf: dict | None) -> float:
        c = ({"avoidance": "none"} if gf is None
             else {"avoidance": "gradient-flow", "gradient_flow": gf})
        sim = build(resolve({**NEAR, "controller": c}))
        _, snaps = st.record(sim, [int(1.8 * 500)])
        lin = st.LoopMap(sim).linearize(snaps[0])
        return st.local_stability(lin, sim.dt).rho

    floor = rho(None)  # the PID loop alone: its self-motion has no stiffness (rho ~ 1)
    # the flow with the scan's pull (the design docs/flow-design.md analyses)
    lm = [rho({"gamma": g, "self_motion_drive": "flow"}) for g in (2.5, 40.0, 640.0)]
    assert max(lm) < max(floor, 1.0) + 5e-4
    assert rho({"preset": "gradient", "gamma": 2000.0}) > max(floor, 1.0) + 1e-3


def test_with_the_damping_drive_the_loop_has_no_oscillating_or_fast_mode():
    """With the preset's damping drive the arm reaches another state by 1.8 s; there the
    loop's largest mode is a slow real one, mostly in the sensitivities S (growth below
    5 1/s; docs/flow-design.md, section 3), and no mode oscillates and grows."""
    from wholearm import stability as st

    for g in (2.5, 40.0, 640.0):
        sim = build(resolve({**NEAR, "controller": {"avoidance": "gradient-flow",
                                                    "gradient_flow": {"gamma": g}}}))
        _, snaps = st.record(sim, [int(1.8 * 500)])
        ls = st.local_stability(st.LoopMap(sim).linearize(snaps[0]), sim.dt)
        assert ls.growth_rate < 5.0, (g, ls.growth_rate)
        if ls.rho > 1.0:
            assert ls.dominant.frequency_hz == 0.0 and ls.dominant.block_share["S"] > 0.5
        assert ls.oscillatory is None or ls.oscillatory.modulus < 1.0 + 1e-4, g


def test_scenario_refuses_the_lm_flow_with_the_decoupled_gradient():
    raw = {**NEAR, "controller": {"avoidance": "gradient-flow",
                                  "gradient_flow": {"gradient": "paper"}}}
    with pytest.raises(ScenarioError, match="levenberg-marquardt"):
        build(resolve(raw))


# -- the self-motion scan ------------------------------------------------------------------
@pytest.fixture(scope="module")
def arm():
    return PlanarArm.from_robot(load_robot("planar3r"))


def test_scan_postures_reach_the_reference(arm):
    sc = SelfMotionScan(arm, q_limit=2.618)
    x = np.array([0.1, -0.3])
    Q, reached, V = sc.scores(x, np.zeros((0, 3)), np.zeros(0))
    tips = arm.joint_origins(Q[reached])[:, -1]
    assert np.abs(tips - x).max() < 1e-9
    assert np.all(V[reached] <= sc.cap + 1e-12)


def test_scan_points_away_from_an_obstacle_in_the_elbow(arm):
    """An obstacle next to the elbow: the scan picks a direction whose posture is clearer,
    and that posture is on the self-motion of the reference."""
    sc = SelfMotionScan(arm, q_limit=2.618)
    x = np.array([0.05, -0.30])
    Q, reached, _ = sc.scores(x, np.zeros((0, 3)), np.zeros(0))
    q = Q[0][reached[0]][len(Q[0][reached[0]]) // 2]
    elbow = arm.joint_origins(q)[2]
    obs = np.array([[elbow[0] + 0.04, elbow[1], 0.0]])
    r = sc.scan(q, x, obs, np.array([0.02]))
    assert r.current < sc.cap
    assert r.direction in (1, -1)
    assert r.score > r.current + sc.margin
    assert 0.0 < r.distance < 4 * math.pi
    # hysteresis: the previous direction is kept while it still improves
    assert r.choose(r.direction, sc.margin)[0] == r.direction


def test_scan_has_nothing_to_do_when_clear(arm):
    sc = SelfMotionScan(arm, q_limit=2.618)
    x = np.array([0.05, -0.30])
    Q, reached, _ = sc.scores(x, np.zeros((0, 3)), np.zeros(0))
    q = Q[0][reached[0]][0]
    r = sc.scan(q, x, np.array([[1.0, 1.0, 0.0]]), np.array([0.02]))
    assert r.direction == 0


def test_scan_refuses_bad_parameters(arm):
    with pytest.raises(ParameterError):
        SelfMotionScan(arm, samples=2)
    with pytest.raises(ParameterError):
        SelfMotionScan(arm, floor=-1.0)


def test_self_motion_option_needs_a_planar_arm():
    raw = {"duration": 0.1, "settle_s": 0.05,
           "robot": {"model": "erd:panda", "gravity": [0, 0, -9.81]},
           "master": {"waypoints": [[0.0, 0.4, 0.0], [0.1, 0.4, 0.0]]},
           "controller": {"avoidance": "gradient-flow"}}
    with pytest.raises(ScenarioError, match="self_motion"):
        build(resolve(raw))


# -- the obstacle estimator ----------------------------------------------------------------
def test_estimator_recovers_a_constant_velocity_and_compensates_latency():
    rng = np.random.default_rng(3)
    p0, vel = np.array([0.1, -0.2, 0.0]), np.array([0.2, -0.1, 0.0])
    est = ObstacleEstimator(p0[None])
    latency = 0.2
    for k in range(40):  # 10 Hz frames, each seen 0.2 s late, 2 mm noise
        t_exp = 0.1 * k
        z = p0 + vel * t_exp + rng.normal(0, 0.002, 3)
        est.step(np.array([t_exp]), z[None])
        now = t_exp + latency
    assert np.allclose(est.v[0], vel, atol=0.05)
    assert np.allclose(est.predict(now)[0], p0 + vel * now, atol=0.01)
    # a held sample would be latency * |v| = 45 mm behind
    err = np.linalg.norm(est.predict(now)[0] - (p0 + vel * now))
    assert err < 0.3 * latency * np.linalg.norm(vel)


def _alpha_beta_velocity_std(sigma_m: float, sigma_a: float, T: float) -> float:
    """The steady velocity error of the constant-velocity Kalman filter on a target of
    truly constant velocity: the filter's steady gains (Riccati recursion) as an alpha-beta
    filter, whose noise-only velocity variance is sigma_m^2 2 beta^2 / (T^2 alpha
    (4 - 2 alpha - beta)) (Kalata 1984)."""
    P = np.diag([sigma_m**2, 1.0])
    F = np.array([[1.0, T], [0.0, 1.0]])
    Q = sigma_a**2 * np.array([[T**4 / 4, T**3 / 2], [T**3 / 2, T**2]])
    for _ in range(2000):
        P = F @ P @ F.T + Q
        K = P[:, 0] / (P[0, 0] + sigma_m**2)
        P = P - np.outer(K, P[0])
    alpha, beta = K[0], K[1] * T
    return math.sqrt(sigma_m**2 * 2 * beta**2 / (T**2 * alpha * (4 - 2 * alpha - beta)))


def test_a_smaller_estimate_acceleration_smooths_the_velocity_as_the_filter_says():
    """``estimate_sigma_a``: on 3 mm centroid noise at 10 Hz (the filter's sigma_m) the
    velocity error of an obstacle at constant velocity is the alpha-beta filter's, about
    40 mm/s at sigma_a = 1 m/s^2 and 17 mm/s at 0.3; the option reaches the flow."""
    rng = np.random.default_rng(11)
    vel = np.array([0.05, 0.02, 0.0])
    for sa in (1.0, 0.3):
        e = []
        for _ in range(100):
            est = ObstacleEstimator(np.zeros((1, 3)), sigma_a=sa)
            for k in range(60):
                t = 0.1 * k
                est.step(np.array([t]), (vel * t + rng.normal(0, 0.003, 3))[None])
            e.append(est.v[0, :2] - vel[:2])
        measured = float(np.sqrt(np.mean(np.square(e))))  # per axis [m/s]
        assert measured == pytest.approx(_alpha_beta_velocity_std(0.003, sa, 0.1), rel=0.15)
    assert _alpha_beta_velocity_std(0.003, 0.3, 0.1) < 0.5 * _alpha_beta_velocity_std(
        0.003, 1.0, 0.1)
    from wholearm.avoidance.gradient_flow import GradientFlow

    assert GradientFlow(3, estimate_sigma_a=0.3).options["estimate_sigma_a"] == 0.3
    with pytest.raises(ParameterError):
        GradientFlow(3, estimate_sigma_a=0.0)


def test_estimator_ignores_old_and_non_finite_frames():
    est = ObstacleEstimator(np.zeros((1, 3)))
    est.update(0, 1.0, np.array([0.1, 0.0, 0.0]))
    p = est.p.copy()
    est.update(0, 0.5, np.array([5.0, 5.0, 5.0]))  # older than the last one
    est.update(0, 2.0, np.array([np.nan, 0.0, 0.0]))
    assert np.array_equal(est.p, p)
    grows = [est.position_std(t)[0] for t in (1.0, 2.0, 3.0)]
    assert grows[0] < grows[1] < grows[2]  # the uncertainty grows while no frame arrives
    with pytest.raises(ParameterError):
        ObstacleEstimator(np.zeros((1, 3)), sigma_m=0.0)


@pytest.mark.parametrize("kw", [{"sigma_m": 1e-170}, {"sigma_a": 1e-300}, {"sigma_v0": 1e200},
                                {"sigma_m": float("nan")}])
def test_an_estimator_whose_variance_would_underflow_or_overflow_is_refused(kw):
    """sigma_m = 1e-170 is positive, but its square is 0: the gain divided by zero and the
    estimate was NaN for the whole run, silently."""
    with pytest.raises(ParameterError, match=r"must lie in \[1e-12, 1e150\]") as err:
        ObstacleEstimator(np.zeros((1, 3)), **kw)
    assert err.value.parameter == next(iter(kw))


#: The scan's walk, node by node: the definition the run-by-run numpy walk must match, and
#: the compiled walk's own source run as Python (the same function without numba).
_walk_reference = getattr(_fast.self_motion_walk, "py_func", _fast.self_motion_walk)


@pytest.mark.parametrize("backend", ["numpy"] + (["numba"] if _fast.AVAILABLE else []))
def test_the_scans_walk_matches_the_node_by_node_definition(arm, rng, backend):
    sc = SelfMotionScan(arm, samples=24, q_limit=2.618, backend=backend)
    masks = [np.ones((2, 24), bool), np.zeros((2, 24), bool)]
    for _ in range(300):
        m = np.zeros((2, 24), bool)
        a, w = rng.integers(0, 24), rng.integers(1, 25)
        m[:, (a + np.arange(w)) % 24] = True  # one arc, as the self-motion's reach is
        if rng.random() < 0.3:
            m[rng.integers(0, 2), rng.integers(0, 24)] ^= True  # and broken ones
        masks.append(m)
    for m in masks:
        for b in range(2):
            for i in np.nonzero(m[b])[0][:6]:
                for step in (1, -1):
                    ref = _walk_reference(b, int(i), step, m)
                    got = sc._walk(b, int(i), step, m)
                    assert got.tolist() == ref.tolist()
