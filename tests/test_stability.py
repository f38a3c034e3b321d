"""The loop's one-period map and its linearization (wholearm.stability).

Also the state interface of the avoidance methods that it rests on.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from wholearm import stability as st
from wholearm.avoidance.base import NoAvoidance
from wholearm.closed_loop import ClosedLoop
from wholearm.exceptions import ParameterError
from wholearm.scenario import build, resolve

#: A short scenario: the master holds still, an obstacle sits 26 mm from link 2.
NEAR = {
    "duration": 3.0, "settle_s": 1.0,
    "master": {"waypoints": [[0.0, 0.25, -0.26], [3.0, 0.22, -0.28]]},
    "obstacle": [{"radius": 0.02, "waypoints": [[0.0, -0.06, -0.24]]}],
    "controller": {"avoidance": "gradient-flow"},
}


def scenario(gamma: float | None = None, avoidance: str = "gradient-flow",
             preset: str = "gradient") -> dict:
    """NEAR with a method; the gradient flow is the first-order flow ("gradient") unless
    ``preset`` says otherwise (its state is exactly the recorded tau_o)."""
    raw = copy.deepcopy(NEAR)
    raw["controller"]["avoidance"] = avoidance
    if avoidance == "none":
        raw.pop("obstacle")
    elif avoidance == "gradient-flow":
        raw["controller"]["gradient_flow"] = {"preset": preset}
        if gamma is not None:
            raw["controller"]["gradient_flow"]["gamma"] = gamma
    return raw


def at(t: float) -> int:
    return int(round(500 * t))


@pytest.fixture(scope="module")
def flow_run():
    """The first-order flow near the obstacle: snapshots at 0.5, 2.5 and 2.5 s + one step."""
    sim = build(resolve(scenario()))
    steps = [at(0.5), at(2.5), at(2.5) + 1]
    res, snaps = st.record(sim, steps)
    return sim, res, {s.k: s for s in snaps}


# -- the state interface -------------------------------------------------------------------
def test_gradient_flow_state_round_trip(flow_run):
    sim, _, snaps = flow_run
    flow = sim.avoidance
    n, k = sim.robot.n, 2 * sim.robot.n + sim.robot.m
    x = snaps[at(2.5)].avoidance_state
    assert x.shape == (n + k * n,) == (27,)  # z = [q, v, q_I, tau_o, S]: 35 entries
    flow.set_state(x)
    y = flow.get_state()
    assert np.array_equal(x, y) and y is not x
    assert np.array_equal(y[:n], flow.tau_o)  # layout: tau_o, then S row-major
    assert np.array_equal(y[n:].reshape(k, n), flow.sens.S)
    y[:] = 0.0  # a copy: the flow is untouched
    assert np.array_equal(flow.get_state(), x)
    with pytest.raises(ParameterError, match="27 finite"):
        flow.set_state(x[:-1])
    with pytest.raises(ParameterError):
        flow.set_state(np.full_like(x, np.nan))


def test_stateless_methods_have_an_empty_state():
    none = NoAvoidance(3)
    assert none.get_state().shape == (0,) and none.state_layout() == ()
    none.set_state(np.zeros(0))
    with pytest.raises(ParameterError, match="no internal state"):
        none.set_state(np.zeros(3))
    pf = build(resolve(scenario(avoidance="potential-field"))).avoidance
    assert pf.get_state().size == 0


def test_on_step_sees_every_step_with_the_recorded_state(flow_run):
    sim, res, snaps = flow_run
    a, n = res.arrays, sim.robot.n
    s = snaps[at(2.5)]
    k = s.k
    assert s.t == pytest.approx(a["t"][k])
    assert np.array_equal(s.q, a["q"][k]) and np.array_equal(s.v, a["v"][k])
    assert np.array_equal(s.q_int, a["q_int"][k])
    assert np.array_equal(s.avoidance_state[:n], a["tau_o"][k])
    assert np.array_equal(s.obstacles, a["obstacle_measured"][k])
    assert np.array_equal(s.x_ref, a["x_master"][k])
    seen = []
    build(resolve(scenario(avoidance="none"))).run(on_step=lambda k, s: seen.append(k))
    assert seen == list(range(1501))


# -- the one-period map --------------------------------------------------------------------
def test_the_map_is_the_loop_step(flow_run):
    """Phi_k(z_k) is the next recorded state, avoidance state included, to round-off."""
    sim, _, snaps = flow_run
    loop = st.LoopMap(sim)
    s0, s1 = snaps[at(2.5)], snaps[at(2.5) + 1]
    np.testing.assert_allclose(loop(loop.state(s0), s0), loop.state(s1), rtol=1e-12,
                               atol=1e-14)


def test_replay_reproduces_the_run_s_own_avoidance_states(flow_run):
    sim, res, snaps = flow_run
    again = st.replay(sim, res.arrays, list(snaps))
    for s in again:
        np.testing.assert_allclose(s.avoidance_state, snaps[s.k].avoidance_state,
                                   rtol=1e-12, atol=1e-14)


def test_the_linearization_predicts_a_small_step(flow_run, rng):
    """dPhi by central differences against the map stepped from a perturbed state."""
    sim, _, snaps = flow_run
    loop = st.LoopMap(sim)
    s = snaps[at(2.5)]
    lin = loop.linearize(s)
    assert not lin.kinked.any()
    z = loop.state(s)
    dz = 1e-5 * loop.scale * rng.standard_normal(z.size)
    pred = lin.dphi @ dz
    real = loop(z + dz, s) - lin.z_next
    assert np.linalg.norm((pred - real) / loop.scale) < 1e-3 * np.linalg.norm(dz / loop.scale)


def test_pid_loop_is_stable_and_close_to_exp_TA():
    """PID only, far from saturation: rho < 1, and the slow eigenvalues are exp(T A)'s.

    A is the analytic closed-loop Jacobian of ClosedLoop at the same state.
    """
    sim = build(resolve(scenario(avoidance="none")))
    _, snaps = st.record(sim, [at(2.5)])
    s = snaps[0]
    loop = st.LoopMap(sim)
    lin = loop.linearize(s)
    res = st.local_stability(lin, loop.dt)
    assert not res.saturated and not res.held and res.rho < 1.0
    cl = ClosedLoop(sim.robot, sim.controller.slave)
    A = cl.jacobians_at(np.concatenate([s.q, s.v, s.q_int]), np.zeros(3), s.x_ref,
                        s.xd_ref).A
    expected = np.exp(loop.dt * np.linalg.eigvals(A))
    for lam in res.eigenvalues[:3]:  # the dominant, slow modes (|T a| << 1)
        assert np.min(np.abs(expected - lam)) < 1e-5
    for lam in res.eigenvalues[3:6]:  # faster ones: the zero-order hold shows, slightly
        assert np.min(np.abs(expected - lam)) < 5e-3


def test_a_very_large_gain_makes_the_loop_unstable(flow_run):
    """At the same state, gamma = 20 is locally stable and gamma = 2000 is not."""
    sim, res, snaps = flow_run
    s = snaps[at(2.5)]
    stable = st.local_stability(st.LoopMap(sim).linearize(s), sim.dt)
    assert stable.rho < 1.0
    big = build(resolve(scenario(gamma=2000.0)))
    loop = st.LoopMap(big)
    bursts = st.local_stability(loop.linearize(s), loop.dt)
    assert bursts.rho > 1.02 and bursts.growth_rate > 10.0
    mode = bursts.dominant
    assert mode.frequency_hz > 2.0  # an oscillation of the flow loop
    assert mode.null_share["q"] > 0.5  # mostly self-motion (at 15 Hz the task moves too)
    assert abs(sum(mode.participation.values()) - 1) < 1e-12
    assert abs(sum(mode.block_share.values()) - 1) < 1e-12
    # The same design run forward along the recorded trajectory gives its own state there.
    replayed = st.replay(big, res.arrays, [s.k])[0]
    assert st.local_stability(loop.linearize(replayed), loop.dt).rho > 1.0


def test_held_states_are_named_and_left_out(flow_run):
    """Before the flow starts (1 s) tau_o is copied unchanged: three exact eigenvalues 1."""
    sim, _, snaps = flow_run
    loop = st.LoopMap(sim)
    res = st.local_stability(loop.linearize(snaps[at(0.5)]), loop.dt)
    assert res.held == ("tau_o[0]", "tau_o[1]", "tau_o[2]")
    assert res.rho_all >= 1.0 and len(res.eigenvalues) == loop.size - 3


def test_bad_input_is_refused(flow_run):
    sim, _, snaps = flow_run
    with pytest.raises(ParameterError, match="rel_step"):
        st.LoopMap(sim, rel_step=0.0)
    with pytest.raises(ParameterError, match="scale"):
        st.LoopMap(sim, scales={"q": -1.0})
    with pytest.raises(ParameterError, match="every"):
        st.sample_steps(sim, 0.0)
    pid = st.LoopMap(build(resolve(scenario(avoidance="none"))))
    with pytest.raises(ParameterError, match="another avoidance"):
        pid.state(snaps[at(2.5)])
