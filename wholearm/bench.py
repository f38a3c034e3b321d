"""``wholearm bench``: the loop's costs, measured side by side in one process.

Every figure is a mean over repeated calls on the paper's scenario. Ratios (speed-up of the
analytic Jacobians over central and over forward finite differences, controller step over
the bare Pinocchio floor) come from the same run, so machine noise largely cancels.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from .avoidance.gradient_flow import GradientFlow
from .closed_loop import ClosedLoop
from .controller import ControlInput, ControlOutput
from .distance import WholeArmDistance
from .exceptions import WholearmError
from .paper import paper_runs
from .scenario import build, resolve

if TYPE_CHECKING:
    from .robot import Robot


def _mean_us(fn: Callable[[], object], reps: int) -> float:
    fn()  # warm up
    best = np.inf
    for _ in range(3):  # best of three blocks: robust to a busy machine
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        best = min(best, (time.perf_counter() - t0) / reps)
    return 1e6 * best


def _side_by_side_us(fns: dict[str, tuple[Callable[[], object], int]],
                     rounds: int = 7) -> dict[str, float]:
    """Mean cost [us] of each ``name: (function, reps)``, in interleaved blocks, best block.

    Interleaving puts every function through the same moments of a noisy machine, so that
    their ratios hold even when the absolute figures drift.
    """
    for fn, _ in fns.values():
        fn()  # warm up
    best = dict.fromkeys(fns, np.inf)
    for _ in range(rounds):
        for name, (fn, reps) in fns.items():
            t0 = time.perf_counter()
            for _ in range(reps):
                fn()
            best[name] = min(best[name], (time.perf_counter() - t0) / reps)
    return {k: 1e6 * v for k, v in best.items()}


def jacobians_forward(loop: ClosedLoop, xi: np.ndarray, tau_o: np.ndarray, x_ref: np.ndarray,
                      xd_ref: np.ndarray, h: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """A and B by forward differences of ``loop.f``: n + k + 1 evaluations of f.

    The cheapest finite-difference Jacobian a user would write, the other reference of the
    speed-up (``ClosedLoop.jacobians_fd``, central differences, takes 2 (k + n)).
    """
    k, n = loop.k, loop.n
    f0 = loop.f(xi, tau_o, x_ref, xd_ref)
    A = np.empty((k, k))
    B = np.empty((k, n))
    for i in range(k):
        d = np.zeros(k)
        d[i] = h
        A[:, i] = (loop.f(xi + d, tau_o, x_ref, xd_ref) - f0) / h
    for i in range(n):
        d = np.zeros(n)
        d[i] = h
        B[:, i] = (loop.f(xi, tau_o + d, x_ref, xd_ref) - f0) / h
    return A, B


def distance_model(robot: Robot, radii: np.ndarray) -> tuple[Any, Any, list[Any]]:
    """The geometry of a whole-arm distance query, as the avoiding controller builds it.

    The arm's collision model, one sphere per obstacle radius and one signed-distance pair
    per link geometry and obstacle (:meth:`wholearm.distance.WholeArmDistance.geometry`).
    Returns the ``pin.GeometryModel``, its ``pin.GeometryData`` and the spheres'
    ``pin.GeometryObject`` (to place them).
    """
    return WholeArmDistance(robot).geometry(np.asarray(radii, float))


def step_percentiles(calls: int = 100_000, duration: float = 60.0) -> dict[str, float | bool]:
    """Per-call cost of :meth:`Controller.step` along the paper's run [us], percentiles.

    One run of the recommended preset records the states; its controller is then driven
    with them call by call (reset at the end of the run and driven again until ``calls``
    calls), each call timed. The replay gives the run's torques bit for bit
    (``step_replay_exact``). ``step_*`` time the one-call API (the step integrates the
    previous period first) with ``perf_counter_ns``; ``step_cpu_*`` time the same calls
    with the thread's CPU clock, which a busy machine's preemptions do not reach;
    ``step_latency_*`` time the step alone when :meth:`Controller.advance` is called after
    it, out of the torque's path, and ``advance_*`` that call.
    """
    sim = build(resolve({**paper_runs()["obstacle-recommended"], "duration": duration}))
    a = sim.run().arrays
    ctl = sim.controller
    N = len(a["t"])
    rows = [(a["q"][k], a["v"][k], a["x_master"][k], a["obstacle_measured"][k],
             a["obstacle_stamp"][k]) for k in range(N)]
    exact = True

    def drive(clock: Callable[[], int], split: bool) -> tuple[np.ndarray, np.ndarray]:
        nonlocal exact
        took, adv = np.empty(calls, np.int64), np.empty(calls, np.int64)
        i = 0
        while i < calls:
            ctl.reset()
            for k, (q, v, x, o, st) in enumerate(rows[: calls - i]):
                t0 = clock()
                r = ctl.step(q, v, x, o, stamps=st)
                t1 = clock()
                if split:
                    ctl.advance()
                    adv[i + k] = clock() - t1
                took[i + k] = t1 - t0
                if i == 0:
                    exact = exact and bool(np.array_equal(r.tau, a["tau"][k]))
            i += min(N, calls - i)
        return took, adv

    step, _ = drive(time.perf_counter_ns, False)
    cpu, _ = drive(time.thread_time_ns, False)
    alone, adv = drive(time.perf_counter_ns, True)
    res = {}
    for key, x in (("step", step), ("step_cpu", cpu), ("step_latency", alone),
                   ("advance", adv)):
        p50, p99 = np.percentile(x, [50, 99]) / 1e3
        res[f"{key}_p50_us"], res[f"{key}_p99_us"] = float(p50), float(p99)
    res["step_p99_over_p50"] = res["step_p99_us"] / res["step_p50_us"]
    res["step_calls"] = int(calls)
    res["step_replay_exact"] = exact
    return res


def bench_state(raw: dict[str, Any]) -> tuple[np.ndarray, ...]:
    """The benchmark's state (q, v, q_I, x_ref, obstacle centres, radii): the last instant
    of a 12 s run of scenario ``raw``, mid-run of the paper's writing."""
    r0 = build(resolve({**raw, "duration": 12.0})).run()
    k = len(r0.arrays["t"]) - 1
    a = r0.arrays
    return (a["q"][k].copy(), a["v"][k].copy(), a["q_int"][k].copy(),
            a["x_master"][k].copy(), a["obstacle_true"][k].copy(), a["obstacle_radius"])


def _steps(sim: Any, q: np.ndarray, v: np.ndarray, q_int: np.ndarray, x_ref: np.ndarray,
           obs: np.ndarray, radii: np.ndarray) -> tuple[Callable[[], tuple[ControlOutput,
                                                                         ControlInput]],
                                                         Callable[[], None]]:
    """The controller's torque at a fixed state (kinematics, the avoidance's command, (5)),
    and the whole avoiding step there (the torque, then the avoidance's advance at
    t = 10 s), of simulation ``sim``."""
    robot, ctl, av = sim.robot, sim.controller.slave, sim.avoidance
    xd_ref = np.zeros(robot.m)

    def controller_step() -> tuple[ControlOutput, ControlInput]:
        kin = robot.kinematics(q, v)
        u = ControlInput(0.0, kin, x_ref, xd_ref, q_int, obs, radii)
        return ctl.compute(u, av.command(u)), u

    def full_step() -> None:
        o, uu = controller_step()
        uu.t = 10.0
        av.advance(uu, o, sim.dt)

    return controller_step, full_step


def fixed_step_spread(calls: int = 100_000) -> dict[str, float]:
    """:func:`fixed_step_percentiles` of the paper's recommended avoiding step at the
    benchmark's state, on a simulation of its own (as :func:`run_bench` times it)."""
    raw = paper_runs()["obstacle-recommended"]
    sim = build(resolve(raw))
    sim.controller.reset()
    _, full_step = _steps(sim, *bench_state(raw))
    for _ in range(100):  # the first calls load the kernels and start the scan
        full_step()
    return fixed_step_percentiles(full_step, calls)


def fixed_step_percentiles(step: Callable[[], object], calls: int) -> dict[str, float]:
    """p50 and p99 [us] of ``calls`` calls of ``step``, each timed with
    ``perf_counter_ns`` (``fixed_step_p50_us``, ``fixed_step_p99_us`` and their ratio
    ``fixed_step_p99_over_p50``): for a call whose work is the same every time, the
    spread is the machine's (caches, frequency, interrupts), not the code's."""
    took = np.empty(calls, np.int64)
    clock = time.perf_counter_ns
    for i in range(calls):
        t0 = clock()
        step()
        took[i] = clock() - t0
    p50, p99 = np.percentile(took, [50, 99]) / 1e3
    return {"fixed_step_p50_us": float(p50), "fixed_step_p99_us": float(p99),
            "fixed_step_p99_over_p50": float(p99 / p50)}


def cbf_qp_timing(raw: dict[str, Any], q: np.ndarray, v: np.ndarray, q_int: np.ndarray,
                  x_ref: np.ndarray, xd_ref: np.ndarray, obs: np.ndarray, radii: np.ndarray,
                  reps: int) -> dict[str, tuple[Callable[[], object], int]]:
    """The ``cbf-qp`` filter's whole controller step at the benchmark's state, to be timed
    in the same blocks as the gradient flow's (``cbf_qp_step_us``): kinematics, the PID's
    nominal torque, the distance query, the barriers, the QP and (5). Empty without the
    ``qp`` extra."""
    try:
        import qpsolvers  # noqa: F401
    except ImportError:
        return {}
    ctl_raw = {k: v for k, v in raw["controller"].items() if k != "gradient_flow"}
    sim = build(resolve({**raw, "controller": {**ctl_raw, "avoidance": "cbf-qp"}}))
    robot, slave, filt = sim.robot, sim.controller.slave, sim.avoidance

    def step() -> None:
        kin = robot.kinematics(q, v)
        u = ControlInput(10.0, kin, x_ref, xd_ref, q_int, obs, radii)
        slave.compute(u, filt.command(u))

    step()
    return {"cbf_qp_step_us": (step, reps)}


def run_bench(quick: bool = False) -> dict[str, float | bool]:
    """Measure and return the figures (see the README for each key)."""
    reps = 200 if quick else 2000
    raw = paper_runs()["obstacle-recommended"]
    sim = build(resolve(raw))
    robot, av = sim.robot, sim.avoidance
    if not isinstance(av, GradientFlow):
        raise WholearmError(f"the paper's recommended run avoids with {type(av).__name__}, "
                            "not the gradient flow this benchmark measures")
    sim.controller.reset()
    q, v, q_int, x_ref, obs, radii = bench_state(raw)
    xd_ref = np.zeros(robot.m)
    controller_step, full_step = _steps(sim, q, v, q_int, x_ref, obs, radii)
    tau = controller_step()[0].tau
    # The first-order flow of the first release ("gradient" preset), timed in the same blocks.
    old = build(resolve({**raw, "controller": {**raw["controller"],
                                               "gradient_flow": {"preset": "gradient"}}}))
    old_av = old.avoidance

    def old_step() -> None:
        kin = robot.kinematics(q, v)
        uu = ControlInput(10.0, kin, x_ref, xd_ref, q_int, obs, radii)
        o = old.controller.slave.compute(uu, old_av.command(uu))
        old_av.advance(uu, o, sim.dt)

    # The self-motion scan runs once every self_motion_period, not every step: its cost is
    # measured alone and spread over the steps of one period.
    scans = [t for t in getattr(av, "extra", []) if hasattr(t, "scanner")]

    def scan() -> None:
        scans[0].scanner.scan(q, x_ref, obs, radii)

    # The self-motion plan (self_motion_mode = "plan", an option), at the same state with
    # the obstacles moving at 0.1 m/s toward the base.
    planner = None
    if scans:
        from .self_motion import SelfMotionPlanner

        planner = SelfMotionPlanner(scans[0].scanner.arm, q_limit=av.options["q_star"])
    toward = -0.1 * obs / np.maximum(np.linalg.norm(obs, axis=1, keepdims=True), 1e-9)

    def plan() -> None:
        assert planner is not None
        planner.plan(q, x_ref, obs, toward, radii)

    res = {}
    res["plant_step_us"] = _mean_us(lambda: sim.plant.step(q, v, tau, sim.dt), reps)
    res["controller_step_us"] = _mean_us(controller_step, reps)
    tau_o0 = av.tau_o.copy()
    loop = av.loop
    xi = np.concatenate([q, v, q_int])
    to = np.zeros(robot.n)

    backend = av.backend

    def numpy_path(fn: Callable[[], object]) -> Callable[[], object]:
        """fn with this controller on the numpy reference backend."""
        def run() -> object:
            av.backend = "numpy"
            try:
                return fn()
            finally:
                av.backend = backend
        return run

    # The floor: the bare Pinocchio and coal calls one avoiding controller step makes (the
    # same calls, in the same order, with the same data accessors), and nothing else.
    floor = _floor(robot, av, q, v, obs, radii)

    # Everything whose ratios are reported is timed side by side, in interleaved blocks.
    fns = {
        "avoidance_controller_step_us": (full_step, reps),
        "first_order_flow_step_us": (old_step, reps),
        "pinocchio_floor_us": (floor, reps),
        "jacobians_analytic_us": (lambda: loop.jacobians_at(xi, to, x_ref, xd_ref), reps),
        "jacobians_fd_us": (lambda: loop.jacobians_fd(xi, to, x_ref, xd_ref),
                            max(reps // 20, 10)),
        "jacobians_fd_forward_us": (lambda: jacobians_forward(loop, xi, to, x_ref, xd_ref),
                                    max(reps // 10, 10)),
    }
    if scans:
        fns["self_motion_scan_us"] = (scan, max(reps // 20, 10))
        fns["self_motion_plan_us"] = (plan, max(reps // 100, 5))
    if backend == "numba":  # the numpy reference path, in the same blocks
        fns["avoidance_controller_step_numpy_us"] = (numpy_path(full_step), reps)
        fns["jacobians_analytic_numpy_us"] = (
            numpy_path(lambda: loop.jacobians_at(xi, to, x_ref, xd_ref)), reps)
    fns.update(cbf_qp_timing(raw, q, v, q_int, x_ref, xd_ref, obs, radii, reps))
    res.update(_side_by_side_us(fns))
    av.tau_o = tau_o0.copy()
    res["fast_kernels"] = backend == "numba"
    res["jacobians_speedup"] = res["jacobians_fd_us"] / res["jacobians_analytic_us"]
    res["jacobians_speedup_forward"] = (res["jacobians_fd_forward_us"]
                                        / res["jacobians_analytic_us"])
    res["step_over_floor"] = res["avoidance_controller_step_us"] / res["pinocchio_floor_us"]
    per = (scans[0].period * sim.rate_hz) if scans else math.inf  # steps between scans
    res["avoidance_controller_step_amortized_us"] = (
        res["avoidance_controller_step_us"] + res.get("self_motion_scan_us", 0.0) / per)
    res["step_amortized_over_first_order"] = (res["avoidance_controller_step_amortized_us"]
                                              / res["first_order_flow_step_us"])
    if "avoidance_controller_step_numpy_us" in res:
        res["step_over_floor_numpy"] = (res["avoidance_controller_step_numpy_us"]
                                        / res["pinocchio_floor_us"])
        res["jacobians_speedup_numpy"] = (res["jacobians_fd_us"]
                                          / res["jacobians_analytic_numpy_us"])
        res["jacobians_speedup_forward_numpy"] = (res["jacobians_fd_forward_us"]
                                                  / res["jacobians_analytic_numpy_us"])

    # Whole runs: simulated seconds per wall-clock second.
    dur = 10.0 if quick else 60.0
    for key, name in (("realtime_factor", "obstacle-recommended"),
                      ("realtime_factor_pid_only", "obstacle-no-avoidance")):
        s = build(resolve({**paper_runs()[name], "duration": dur}))
        t0 = time.perf_counter()
        s.run()
        res[key] = dur / (time.perf_counter() - t0)
    res["realtime_run_s"] = dur

    # Convergence of the plant integration: halve the RK4 step over the first 10 s of the
    # paper run (saturated start and writing) and compare the trajectories.
    traj = []
    for sub in (4, 8):
        s = build(resolve({**paper_runs()["obstacle-no-avoidance"], "duration": 10.0,
                           "simulation": {"plant_substeps": sub}}))
        traj.append(s.run().arrays)
    res["plant_halving_tip_diff_m"] = float(np.max(np.abs(traj[0]["x_slave"]
                                                         - traj[1]["x_slave"])))
    res["plant_halving_joint_diff_rad"] = float(np.max(np.abs(traj[0]["q"] - traj[1]["q"])))
    res.update(step_percentiles(10_000 if quick else 100_000, 10.0 if quick else 60.0))
    # The same percentiles of a call whose work never changes: the avoiding step at the
    # benchmark's state (no scan under way), timed call by call. Its p99 over p50 is the
    # machine's own spread for a call of this size, which the run's ratio is read against.
    res.update(fixed_step_percentiles(full_step, 10_000 if quick else 100_000))
    res.update(panda_step_figures(quick))
    res["quick"] = bool(quick)
    return {k: (float(f"{v:.4g}") if isinstance(v, float) else v) for k, v in res.items()}


#: The Panda's ready posture, the initial posture of the spatial scenarios.
PANDA_Q0 = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)


def panda_scenario(k: int) -> dict:
    """A Panda scenario with ``k`` resting spheres around its workspace and the spatial
    settings of scenarios/spatial/panda-board.toml (the benchmark's state)."""
    ang = np.linspace(0.0, 2 * np.pi, k, endpoint=False)
    obstacles = [{"radius": 0.04, "waypoints": [[0.0, 0.45 * math.cos(a), 0.45 * math.sin(a),
                                                 0.35 + 0.3 * (i % 2)]]}
                 for i, a in enumerate(ang)]
    return {
        "name": f"panda-{k}-spheres", "duration": 1.0, "settle_s": 0.5,
        "robot": {"model": "erd:panda", "gravity": [0.0, 0.0, -9.81], "q0": list(PANDA_Q0)},
        "master": {"text": "a", "start": [0.06, -0.283, 0.143]},
        "mapping": {"board": "vertical", "rotation_rpy_deg": [0.0, 0.0, -90.0],
                    "offset": [0.45, 0.06, 0.77]},
        "obstacle": obstacles,
        "camera": {"center": [0.0, 0.0, 0.3], "distance": 3.5, "baseline": 1.4},
        "controller": {"avoidance": "gradient-flow", "gradient_flow": {"preset": "spatial"}},
    }


def panda_step_figures(quick: bool = False) -> dict[str, float]:
    """The Panda's avoiding step [us] with 1 and 16 spheres, and the 1-sphere step over its
    bare Pinocchio/coal floor, timed side by side (``panda_step_us_1``,
    ``panda_step_us_16``, ``panda_step_over_floor``)."""
    reps = 100 if quick else 1000
    fns: dict[str, tuple[Callable[[], object], int]] = {}
    for k in (1, 16):
        sim = build(resolve(panda_scenario(k)))
        av = sim.avoidance
        if not isinstance(av, GradientFlow):  # pragma: no cover - the scenario's method
            raise WholearmError("the Panda benchmark avoids with the gradient flow")
        sim.controller.reset()
        q = np.array(PANDA_Q0)
        obs = np.array([o.position(0.0) for o in sim.obstacles])
        radii = np.array([o.radius for o in sim.obstacles])
        fns[f"panda_step_us_{k}"] = (_avoiding_step(sim.robot, sim.controller.slave, av, q,
                                                    obs, radii, sim.dt), reps)
        if k == 1:
            fns["panda_floor_us"] = (_floor(sim.robot, av, q, np.zeros(7), obs, radii), reps)
    res = _side_by_side_us(fns)
    res["panda_step_over_floor"] = res["panda_step_us_1"] / res["panda_floor_us"]
    return res


def _avoiding_step(robot: Robot, ctl: Any, av: GradientFlow, q: np.ndarray, obs: np.ndarray,
                   radii: np.ndarray, dt: float) -> Callable[[], None]:
    """One avoiding control step at rest at q, reference on the tip: the torque and the
    flow's advance."""
    v = np.zeros(robot.n)
    x_ref = robot.tip_position(q)
    q_int, xd = np.zeros(robot.m), np.zeros(robot.m)

    def step() -> None:
        u = ControlInput(10.0, robot.kinematics(q, v), x_ref, xd, q_int, obs, radii)
        av.advance(u, ctl.compute(u, av.command(u)), dt)

    return step


def _floor(robot: Robot, av: GradientFlow, q: np.ndarray, v: np.ndarray, obs: np.ndarray,
           radii: np.ndarray) -> Callable[[], None]:
    """The bare Pinocchio and coal calls of one avoiding step of ``av`` (the same as the
    planar floor of :func:`run_bench`), on data of its own."""
    model = robot.model
    data, d2, dgc, mdata = (model.createData() for _ in range(4))
    tip, LWA = robot.tip_id, pin.LOCAL_WORLD_ALIGNED
    gm, gd, spheres = distance_model(robot, radii)
    npairs = len(gd.distanceResults)
    tau = np.zeros(robot.n)

    def floor() -> None:
        pin.computeJointJacobians(model, data, q)  # kinematics
        pin.updateFramePlacements(model, data)
        pin.getFrameJacobian(model, data, tip, LWA)
        data.oMf[tip].translation
        pin.computeGeneralizedGravity(model, dgc, q)  # gravity feed-forward
        pin.computeJointKinematicHessians(model, data, q)
        pin.getFrameKinematicHessian(model, data, tip, LWA)
        pin.computeGeneralizedGravityDerivatives(model, d2, q)
        pin.computeABADerivatives(model, d2, q, v, tau)
        if av.nsd > 0:
            pin.crba(model, mdata, q)
        for o, p in zip(spheres, obs, strict=True):
            o.placement.translation = p
        pin.updateGeometryPlacements(model, data, gm, gd)
        pin.computeDistances(gm, gd)
        results = gd.distanceResults
        for k in range(npairs):
            pair = results[k]
            pair.min_distance
            pair.getNearestPoint1()
            pair.normal
        data.J

    return floor
