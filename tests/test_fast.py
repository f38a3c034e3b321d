"""The compiled kernels (extra ``fast``) against the numpy reference path."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm import _fast
from wholearm.closed_loop import ClosedLoop
from wholearm.controller import PIDGains
from wholearm.robot import load_robot
from wholearm.sensitivity import SensitivitySystem

pytestmark = pytest.mark.skipif(not _fast.AVAILABLE, reason="numba is not installed")


@pytest.mark.parametrize("spec", ["planar3r", "erd:panda"])
def test_loop_jacobians_agree(spec, rng):
    robot = load_robot(spec, armature=1e-3)
    # Small limits on the Panda too, so that some states saturate.
    limit = robot.effort_limit * (1.0 if robot.n == 3 else 0.02)
    gains = PIDGains.make(1000, 60, 50, robot.m)
    loop = ClosedLoop.from_gains(robot, gains, limit, True, backend="numba")
    numpy_loop = ClosedLoop.from_gains(robot, gains, limit, True, backend="numpy")
    seen_sat = 0
    for _ in range(20):
        n, m = robot.n, robot.m
        q = rng.uniform(-1.5, 1.5, n)
        xi = np.concatenate([q, rng.uniform(-1, 1, n), rng.uniform(-0.01, 0.01, m)])
        xr = robot.tip_position(q) + rng.normal(0, 0.003, m)
        xdr, to = rng.normal(0, 0.05, m), rng.normal(0, 0.2, n)
        fast = loop.jacobians_at(xi, to, xr, xdr)
        A1, B1, int1 = fast.A.copy(), fast.B.copy(), fast.integrating
        seen_sat += int(not fast.unsaturated.all())
        ref = numpy_loop.jacobians_at(xi, to, xr, xdr)
        assert int1 == ref.integrating
        assert np.allclose(A1, ref.A, rtol=1e-12, atol=1e-9)
        assert np.allclose(B1, ref.B, rtol=1e-12, atol=1e-12)
    assert seen_sat > 0


def test_sensitivity_step_agrees(rng):
    k, n = 8, 3
    fast = SensitivitySystem(k, n, 2.0, backend="numba")
    ref = SensitivitySystem(k, n, 2.0, backend="numpy")
    for _ in range(50):
        A = rng.normal(size=(k, k)) * 50
        B = rng.normal(size=(k, n))
        fast.step(A, B, 0.002)
        ref.step(A, B, 0.002)
        assert np.allclose(fast.S, ref.S, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("distance", ["whole-arm", "link-ends"])
def test_flow_steps_agree(distance):
    """One step of (10)-(14) from the same state, S and tau_o, along a run, on both paths.

    (A whole run is chaotic at round-off level: saturation and anti-windup switch on exact
    comparisons, so the two paths are compared step by step, not trajectory against
    trajectory.)
    """
    from wholearm.paper import paper_runs
    from wholearm.scenario import build, resolve

    raw = paper_runs()["obstacle-recommended"]
    raw["duration"] = 14.0  # through the avoidance manoeuvre
    raw["controller"]["gradient_flow"] = {"distance": distance}
    sim = build(resolve(raw))
    res = sim.run()
    a = res.arrays
    assert np.max(np.abs(a["tau_o"])) > 0.05
    from wholearm.controller import ControlInput

    flows = [build(resolve(raw)), build(resolve(raw))]
    flows[1].avoidance.backend = "numpy"  # the reference; flows[0] compiled
    assert flows[0].avoidance.backend == "numba"
    for f in flows:
        f.controller.reset()
    assert flows[1].avoidance.loop.backend == flows[1].avoidance.sens.backend == "numpy"
    rng = np.random.default_rng(0)
    for k in range(600, len(a["t"]) - 1, 350):
        S = rng.normal(size=(8, 3))
        tau_o = a["tau_o"][k].copy()
        outs = []
        for f in flows:
            av = f.avoidance
            av.sens.S = S.copy()
            av.tau_o = tau_o.copy()
            kin = f.robot.kinematics(a["q"][k].copy(), a["v"][k].copy())
            u = ControlInput(a["t"][k], kin, a["x_master"][k], np.zeros(2), a["q_int"][k],
                             a["obstacle_measured"][k], a["obstacle_radius"])
            out = f.controller.slave.compute(u, av.command(u))
            av.advance(u, out, 0.002)
            outs.append((av.sens.S.copy(), av.tau_o.copy(), av.diagnostics()["I"]))
        assert np.allclose(outs[0][0], outs[1][0], rtol=1e-9, atol=1e-12)
        # tau_o's step solves S^T H S, whose conditioning carries round-off up: the paths
        # agree to 1e-8 of the step, not to 1e-9 of each component (measured on an AMD EPYC:
        # 6e-10 of the step at t = 9.6 s with link-ends, 2e-9 of its smallest component)
        step = float(np.abs(outs[1][1] - tau_o).max())
        assert np.allclose(outs[0][1], outs[1][1], rtol=1e-9, atol=max(1e-12, 1e-8 * step))
        assert np.isclose(outs[0][2], outs[1][2], rtol=1e-9)


def test_the_backend_is_chosen_per_controller(planar):
    """Two flows in one process, one on each backend; a bad name is refused."""
    from wholearm.avoidance.gradient_flow import GradientFlow
    from wholearm.controller import SlaveController
    from wholearm.exceptions import ParameterError
    from wholearm.runtime import ControllerConfig

    default = _fast.enabled
    flows = {b: GradientFlow(planar.n, backend=b) for b in ("numba", "numpy")}
    ctl = ControllerConfig().slave_controller(planar)
    assert isinstance(ctl, SlaveController)
    for name, f in flows.items():
        f.reset(planar, ctl, 0.002)
        assert f.backend == f.loop.backend == f.sens.backend == name
    flows["numba"].backend = "numpy"  # switched after reset: the loop and S follow
    assert flows["numba"].loop.backend == flows["numba"].sens.backend == "numpy"
    assert _fast.enabled == default  # no process-wide switch was touched
    cfg = ControllerConfig(avoidance="gradient-flow", options={"backend": "numpy"})
    assert cfg.avoidance_method(planar.n).backend == "numpy"
    with pytest.raises(ParameterError) as err:
        GradientFlow(planar.n, backend="cuda")
    assert (err.value.parameter, str(err.value)) == (
        "backend", "backend: unknown value 'cuda'; choices: auto, numba, numpy")
    with pytest.raises(ParameterError, match="unknown backend"):
        SensitivitySystem(8, 3, backend="fortran")


def test_planar_clearance_is_the_same_bit_for_bit(planar, rng):
    """The compiled planar clearance (the self-motion scan's) equals numpy's exactly, for a
    single posture, batches, and obstacles broadcast per batch row (the planner's)."""
    from wholearm.planar import PlanarArm

    arm = PlanarArm.from_robot(planar)
    for trial in range(80):
        K = int(rng.integers(1, 6))
        shape = [(3,), (7, 3), (2, 45, 3), (1, 20, 3)][trial % 4]
        q = rng.uniform(-4, 4, shape)
        centers = rng.uniform(-0.6, 0.6, (4, 1, K, 3) if trial % 4 == 3 else (K, 3))
        radii = rng.uniform(0.005, 0.05, K)
        want = arm.clearance(q, centers, radii)
        got = arm.clearance(q, centers, radii, backend="numba")
        assert got.shape == want.shape
        assert np.array_equal(got, want)
    # a sphere inside a link: the negative branch
    q = np.zeros(3)
    c = arm.joint_origins(q)[1:3].mean(axis=0)
    inside = np.array([[c[0], c[1], 0.0]])
    got = arm.clearance(q, inside, np.array([0.01]), backend="numba")
    assert got.min() < 0 and np.array_equal(got, arm.clearance(q, inside, np.array([0.01])))


def test_the_scan_follows_the_flow_backend(planar):
    """The planar scan's clearances take the flow's backend, also when it is switched."""
    from wholearm.avoidance.gradient_flow import GradientFlow
    from wholearm.objective import SelfMotionTerm
    from wholearm.runtime import ControllerConfig

    ctl = ControllerConfig().slave_controller(planar)
    for name in ("numba", "numpy"):
        f = GradientFlow(planar.n, backend=name)
        f.reset(planar, ctl, 0.002)
        (scan,) = [t for t in f.extra if isinstance(t, SelfMotionTerm)]
        assert scan.scanner.backend == name
        f.backend = "numpy" if name == "numba" else "numba"
        assert scan.scanner.backend == f.backend


@pytest.mark.parametrize("spec", ["planar3r", "erd:panda"])
def test_plant_step_is_the_same_bit_for_bit(spec, rng):
    """The plant's compiled RK4 stages give numpy's states exactly, over many steps."""
    from wholearm.plant import Plant

    robot = load_robot(spec)
    a, b = Plant(robot, 4, "numpy"), Plant(robot, 4, "numba")
    q = rng.uniform(-1, 1, robot.n)
    v = rng.uniform(-2, 2, robot.n)
    qa, va, qb, vb = q, v, q.copy(), v.copy()
    for _ in range(200):
        tau = rng.uniform(-5, 5, robot.n)
        qa, va = a.step(qa, va, tau, 0.002)
        qb, vb = b.step(qb, vb, tau, 0.002)
    assert np.array_equal(qa, qb) and np.array_equal(va, vb)
    assert not np.array_equal(qa, q)  # it moved


def test_the_backend_is_a_scenario_option_and_both_give_the_same_torque():
    """``[controller.gradient_flow] backend``: "auto" is the default backend, "numba" and
    "numpy" are what they say, and the two give the same torques along a run (the last
    step to ~1e-12 N m); an unknown name, or numba where it is not installed, names the
    key."""
    from wholearm.exceptions import ScenarioError
    from wholearm.paper import paper_runs
    from wholearm.scenario import build, resolve

    raw = paper_runs()["obstacle-recommended"]
    raw["duration"] = 3.0  # past start_s: the flow and the null-space damping act
    taus = {}
    for name in ("auto", "numba", "numpy"):
        r = {**raw, "controller": {**raw["controller"],
                                   "gradient_flow": {**raw["controller"].get("gradient_flow", {}),
                                                     "backend": name}}}
        s = resolve(r)
        assert s["controller"]["gradient_flow"]["backend"] == name
        sim = build(s)
        want = name if name != "auto" else ("numba" if _fast.enabled else "numpy")
        assert sim.controller.avoidance.backend == want
        a = sim.run().arrays
        assert np.max(np.abs(a["tau_o"])) > 0.05  # the flow acted
        taus[name] = a["tau"]
        if name == "numba":
            states = a
    assert np.array_equal(taus["auto"], taus["numba"])
    # Closed through the plant, round-off grows along the run; replayed on the same
    # measured states, the numpy controller gives the numba run's torques to a few 1e-12
    # of the torque's size.
    assert np.allclose(taus["numba"], taus["numpy"], rtol=0, atol=1e-9)
    ctl = build(resolve({**raw, "controller": {**raw["controller"], "gradient_flow": {
        **raw["controller"].get("gradient_flow", {}), "backend": "numpy"}}})).controller
    ctl.reset()
    worst = 0.0
    for k in range(len(states["t"])):
        r = ctl.step(states["q"][k], states["v"][k], states["x_master"][k],
                     states["obstacle_measured"][k], stamps=states["obstacle_stamp"][k])
        worst = max(worst, float(np.max(np.abs(r.tau - taus["numba"][k]))))
    scale = float(np.max(np.abs(taus["numba"])))  # a few N m
    assert 0.0 < worst < 1e-11 * scale  # relative to the torque: a few 1e-12
    with pytest.raises(ScenarioError) as err:
        resolve({"controller": {"avoidance": "gradient-flow",
                                "gradient_flow": {"backend": "cuda"}}})
    assert str(err.value) == ("controller.gradient_flow.backend: unknown value 'cuda'; "
                              "choices: auto, numba, numpy")


def test_backend_numba_without_numba_names_the_key(monkeypatch):
    from wholearm.exceptions import ScenarioError
    from wholearm.scenario import build, resolve

    monkeypatch.setattr(_fast, "AVAILABLE", False)
    s = resolve({"controller": {"avoidance": "gradient-flow",
                                "gradient_flow": {"backend": "numba"}}})
    with pytest.raises(ScenarioError) as err:
        build(s)
    assert err.value.key == "controller.gradient_flow.backend"
    assert "needs numba (the extra 'fast')" in str(err.value)
