"""The controller without the simulator (wholearm.runtime): one call per control period."""

from __future__ import annotations

import re
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from wholearm.exceptions import MeasurementError, ParameterError
from wholearm.paper import paper_runs
from wholearm.plant import Plant
from wholearm.runtime import Controller, ControllerConfig
from wholearm.scenario import build, resolve

README = Path(__file__).resolve().parent.parent / "README.md"


def readme_loop() -> str:
    """The README's hand-written loop: the fenced block after ``<!-- readme-loop -->``."""
    text = README.read_text(encoding="utf-8")
    m = re.search(r"<!-- readme-loop -->\s*```python\n(.*?)```", text, re.S)
    assert m, "the README's loop example (marker <!-- readme-loop -->) is missing"
    return m.group(1)


def test_the_readme_loop_gives_simulation_run_bit_for_bit():
    """The README's loop, run as written, against Simulation.run on the paper's scenario
    with avoidance on: the same torque at every one of the 2001 control instants."""
    ns: dict = {}
    exec(compile(readme_loop(), str(README), "exec"), ns)  # noqa: S102 - the README's code
    taus = np.array(ns["taus"])
    sim = ns["sim"]
    res = build(resolve({**paper_runs()["obstacle-recommended"], "duration": 4.0})).run()
    assert res.completed and sim.steps == len(res.arrays["t"]) == 2001
    assert sim.avoidance.name == "gradient-flow"
    a = res.arrays
    assert np.array_equal(taus, a["tau"])
    # The avoidance part is acting over these seconds, not idle.
    assert np.max(np.abs(a["tau_o"])) > 0.05
    # The state the loop ended in is the run's last recorded one, advanced by the plant.
    q, v = Plant(sim.robot).step(a["q"][-2], a["v"][-2], a["tau"][-2], sim.dt)
    assert np.array_equal(q, a["q"][-1]) and np.array_equal(v, a["v"][-1])


@pytest.fixture(scope="module")
def paper_arrays():
    sim = build(resolve({**paper_runs()["obstacle-recommended"], "duration": 3.0}))
    return sim, sim.run().arrays


def _drive(ctl: Controller, a: dict, steps: range, split: bool = False):
    out = []
    for k in steps:
        r = ctl.step(a["q"][k], a["v"][k], a["x_master"][k], a["obstacle_measured"][k],
                     stamps=a["obstacle_stamp"][k])
        if split:
            ctl.advance()
        out.append(r)
    return out


def test_a_recorded_run_replays_exactly_and_advance_may_be_called_apart(paper_arrays):
    """Driven with a run's measured states, the controller gives the run's torques; calling
    advance() after each step (out of the torque's path) changes nothing; reset() starts
    again from k = 0 with the same results."""
    sim, a = paper_arrays
    ctl = sim.controller
    ctl.reset()
    one = _drive(ctl, a, range(len(a["t"])))
    assert np.array_equal(np.array([r.tau for r in one]), a["tau"])
    assert np.array_equal(np.array([r.tau_o for r in one]), a["tau_o"])
    assert np.array_equal(np.array([r.q_int for r in one]), a["q_int"])
    assert np.array_equal(np.array([r.x for r in one]), a["x_slave"])
    ctl.reset()
    two = _drive(ctl, a, range(len(a["t"])), split=True)
    assert all(np.array_equal(r.tau, s.tau) for r, s in zip(one, two, strict=True))
    assert [r.k for r in two] == list(range(len(a["t"])))
    assert np.allclose([r.t for r in two], a["t"], rtol=0, atol=1e-12)


def test_the_record_is_the_period_of_5(paper_arrays):
    """tau = sat(tau_cmd) at the effort limits, saturated marks the clipped joints, q_I
    integrates e (6)-(7) except while saturated (anti-windup), and records stay as they
    were when later steps run."""
    sim, a = paper_arrays
    ctl = sim.controller
    ctl.reset()
    limit = sim.robot.effort_limit
    rs = _drive(ctl, a, range(0, 1200))
    assert any(r.saturated.any() for r in rs[:250])  # the saturated start (paper note 6)
    for r in rs:
        assert np.array_equal(r.tau, np.clip(r.tau_cmd, -limit, limit))
        assert np.array_equal(r.saturated, r.tau != r.tau_cmd)
        assert r.integrating == (not r.saturated.any())
        assert np.array_equal(r.e, a["x_master"][r.k] - r.x)  # (7)
    for r, nxt in zip(rs[:-1], rs[1:], strict=True):
        step = ctl.dt * r.e if r.integrating else 0.0
        assert np.array_equal(nxt.q_int, r.q_int + step)
    first = rs[0].tau.copy()
    with pytest.raises(ValueError):
        rs[0].tau[0] = 1.0  # read-only
    assert np.array_equal(rs[0].tau, first)


def test_none_keeps_the_last_measurement_and_xd_ref_defaults_to_the_backward_difference(
        paper_arrays):
    sim, a = paper_arrays
    cfg = sim.controller.config
    ref, held = (Controller(sim.robot, cfg, sim.controller.radii) for _ in range(2))
    dt = ref.dt
    for k in range(900, 1400):  # across the start of the flow (start_s = 1 s) and frames
        obs = a["obstacle_measured"][k]
        xd = np.zeros(2) if k == 900 else (a["x_master"][k] - a["x_master"][k - 1]) / dt
        r1 = ref.step(a["q"][k], a["v"][k], a["x_master"][k], obs, xd_ref=xd)
        same = k > 900 and np.array_equal(obs, a["obstacle_measured"][k - 1])
        r2 = held.step(a["q"][k], a["v"][k], a["x_master"][k], None if same else obs)
        assert np.array_equal(r1.tau, r2.tau) and np.array_equal(r1.tau_o, r2.tau_o)


def test_built_from_a_robot_and_a_configuration_it_holds_the_arm_on_its_reference(planar):
    """No scenario, no simulator: the planar arm under (5) with gravity compensation
    brings its tip onto a fixed reference (the PID's integral removes the offset)."""
    ctl = Controller(planar, ControllerConfig(avoidance="none"))
    plant = Plant(planar)
    q = np.array([0.3, -0.6, 0.9])
    v = np.zeros(3)
    x_ref = planar.tip_position(q) + np.array([0.01, -0.005])
    for _ in range(1500):  # 3 s
        r = ctl.step(q, v, x_ref)
        q, v = plant.step(q, v, r.tau, ctl.dt)
    assert np.linalg.norm(planar.tip_position(q) - x_ref) < 2e-4
    assert np.all(np.abs(r.tau_o) == 0.0)
    assert ctl.k == 1500 and abs(ctl.t - 3.0) < 1e-12


def test_bad_inputs_raise_the_package_errors(planar):
    with pytest.raises(ParameterError, match="rate_hz"):
        ControllerConfig(rate_hz=0.0)
    with pytest.raises(ParameterError, match="choices: .*gradient-flow"):
        ControllerConfig(avoidance="magic")
    with pytest.raises(ParameterError, match="kp"):
        Controller(planar, ControllerConfig(kp=-1.0))
    with pytest.raises(ParameterError, match="obstacle_radii"):
        Controller(planar, ControllerConfig(), obstacle_radii=[-0.02])
    with pytest.raises(ParameterError, match="obstacle_radii must be positive, finite radii"):
        Controller(planar, ControllerConfig(), obstacle_radii=["a"])
    with pytest.raises(ParameterError, match="kp must be non-negative, scalar or 2 values"):
        Controller(planar, ControllerConfig(kp="x"))
    with pytest.raises(ParameterError, match="joint_damping must be non-negative"):
        Controller(planar, ControllerConfig(joint_damping=[1.0, 2.0]))  # 3 joints
    with pytest.raises(ParameterError, match="options must be a mapping") as err:
        ControllerConfig(avoidance="gradient-flow", options=[1, 2])
    assert err.value.parameter == "options"
    ctl = Controller(planar, ControllerConfig(avoidance="gradient-flow"), obstacle_radii=[0.02])
    q, x = np.zeros(3), np.array([0.0, -0.45])
    with pytest.raises(ParameterError, match=r"q must have shape \(3,\)"):
        ctl.step(np.zeros(2), q, x)
    with pytest.raises(ParameterError, match=r"obstacles must have shape \(1, 3\)"):
        ctl.step(q, q, x, np.zeros(3))
    ctl.step(q, q, x, np.zeros((1, 3)))
    with pytest.raises(ParameterError, match=r"x_ref must have shape \(2,\)"):
        ctl.step(q, q, np.zeros(3))  # after a first step: checked before the difference
    ctl.reset()
    with pytest.raises(MeasurementError, match="no obstacle measurement yet"):
        ctl.step(q, q, x)
    assert ctl.k == 0  # nothing was applied
    # A non-finite measurement is not an error of the caller: the guards take it
    # (tests/test_guards.py). With no sane joint state yet, the torque is zero.
    r = ctl.step(np.array([0.0, np.nan, 0.0]), q, x, np.zeros((1, 3)))
    assert r.fallback and np.array_equal(r.tau, np.zeros(3))
    assert [(e.what, e.why) for e in ctl.fallbacks] == [("q", "not finite")]


def test_the_step_allocates_nothing_that_grows_with_the_run(paper_arrays):
    """tracemalloc over 2000 and over 8000 steps after a warm-up: the same peak, and
    nothing kept step after step, so the step holds nothing of the run's length (the
    self-motion scan every 0.1 s and the camera's frames are inside both windows)."""
    sim, a = paper_arrays
    ctl = Controller(sim.robot, sim.controller.config, sim.controller.radii)
    N = len(a["t"])

    def window(steps: int, k0: int):
        tracemalloc.reset_peak()
        before = tracemalloc.get_traced_memory()[0]
        for i in range(k0, k0 + steps):
            k = 500 + i % (N - 500)  # the run's states after the start, over and over
            ctl.step(a["q"][k], a["v"][k], a["x_master"][k], a["obstacle_measured"][k])
        now, peak = tracemalloc.get_traced_memory()
        return peak - before, now - before

    for k in range(600):  # warm-up: first calls, caches, the flow's start
        ctl.step(a["q"][k], a["v"][k], a["x_master"][k], a["obstacle_measured"][k])
    tracemalloc.start()
    try:
        peak_2k, kept_2k = window(2000, 0)
        peak_8k, kept_8k = window(8000, 2000)
    finally:
        tracemalloc.stop()
    KiB = 1024
    assert peak_2k < 512 * KiB  # one period's temporaries: small matrices, the scan's walk
    assert peak_8k <= peak_2k + 32 * KiB  # four times the steps, the same peak
    # What stays alive is bounded: the last scan's walk (a few hundred nodes) and numpy's
    # cache of small buffers. One (3,) array kept a step would be 800 KiB over 8000 steps.
    assert kept_2k < 64 * KiB and kept_8k < 64 * KiB


def test_the_simulation_refuses_a_controller_for_other_obstacles():
    sim = build(resolve({**paper_runs()["obstacle-recommended"], "duration": 3.0}))
    other = Controller(sim.robot, sim.controller.config, obstacle_radii=[0.05])
    from wholearm.sim import Simulation

    with pytest.raises(ParameterError, match="radii"):
        Simulation(other, sim.master, sim.path, sim.mapping, sim.obstacles, sim.camera)
