"""Numerical guards (wholearm.guards): a bad value never reaches the motors.

Each test drives the planar arm in closed loop, breaks one input or the avoidance state
for a while, and checks the torque (finite, inside the effort limits), the fallback's
bookkeeping (which steps, what, why), tau_o's exponential decay, and the recovery.
"""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.exceptions import ParameterError
from wholearm.guards import Guard, GuardLimits
from wholearm.runtime import STATE_CHECK_EVERY, Controller, ControllerConfig
from wholearm.scenario import build, resolve

SCENE = {"duration": 2.5, "settle_s": 0.5, "controller": {"avoidance": "gradient-flow"},
         "obstacle": [{"radius": 0.02, "waypoints": [[0.0, -0.2, -0.24]]}]}


def _loop(sim, corrupt=lambda k, q, v, seen: (q, v, seen), after_step=None):
    """The README's hand-written loop, with a hook that corrupts what the step is given."""
    from wholearm.camera import CameraStream

    ctl, plant = sim.controller, sim.plant
    camera = CameraStream(sim.camera, np.array([o.position(0.0) for o in sim.obstacles]))
    q, v = sim.q0.copy(), np.zeros(ctl.n)
    rows = []
    ctl.reset()
    for k in range(sim.steps):
        t = k * ctl.dt
        x_ref = sim.mapping(sim.master.dk(sim.qm[k]))
        seen = camera.step(t, np.array([o.position(t) for o in sim.obstacles]), ctl.radii)
        qm, vm, sm = corrupt(k, q.copy(), v.copy(), seen.copy())
        r = ctl.step(qm, vm, x_ref, sm, stamps=None if sm is None else camera.stamps)
        rows.append(r)
        ctl.advance()
        if after_step is not None:
            after_step(k, ctl)
        q, v = plant.step(q, v, r.tau, ctl.dt)
    return rows


def _check_safe(rows, limit):
    tau = np.array([r.tau for r in rows])
    assert np.all(np.isfinite(tau))
    assert np.all(np.abs(tau) <= limit)


@pytest.fixture(scope="module")
def clean():
    sim = build(resolve(SCENE))
    rows = _loop(sim)
    return np.array([r.tau_o for r in rows]), np.array([r.e for r in rows])


def test_a_nan_burst_on_the_obstacle_is_dropped_like_lost_frames(clean):
    """Half a second of NaN centres: no fallback; the last sane centres are held and the
    flow goes on, bit for bit as when those frames are lost (no measurement given)."""
    sim = build(resolve(SCENE))
    k0, k1 = 500, 750  # t in [1.0, 1.5) s

    def corrupt(k, q, v, seen):
        return q, v, seen * np.nan if k0 <= k < k1 else seen

    rows = _loop(sim, corrupt)
    _check_safe(rows, sim.robot.effort_limit)
    assert not any(r.fallback for r in rows) and sim.controller.fallbacks == []
    assert sim.controller.rejected_measurements == [(1.0, "not finite")]
    assert sim.controller.guard.rejected == k1 - k0
    tau_o = np.array([r.tau_o for r in rows])
    # Up to the burst the run is the clean run, bit for bit (the guard is neutral).
    assert np.array_equal(tau_o[:k0], clean[0][:k0])
    assert np.linalg.norm(tau_o[k0 - 1]) > 0.05  # the flow is acting when the camera breaks
    lost = build(resolve(SCENE))
    rows_lost = _loop(lost, lambda k, q, v, seen: (q, v, None if k0 <= k < k1 else seen))
    assert np.array_equal(tau_o, np.array([r.tau_o for r in rows_lost]))
    assert np.array_equal(np.array([r.tau for r in rows]), np.array([r.tau for r in rows_lost]))
    # The obstacle rests, so the held centres are its centres: nothing is lost, the run is
    # the clean run (a fallback there left the arm to the PID alone for 0.5 s).
    assert np.array_equal(tau_o, clean[0])
    assert lost.controller.rejected_measurements == []


def test_a_bad_first_obstacle_measurement_falls_back_with_nothing_to_hold():
    sim = build(resolve(SCENE))
    ctl = sim.controller
    q, x = sim.q0.copy(), np.array([0.0, -0.45])
    ob = np.array([[-0.2, -0.24, 0.0]])
    r = ctl.step(q, np.zeros(3), x, ob * np.nan)
    assert r.fallback and [(e.what, e.why) for e in ctl.fallbacks] == [("obstacles",
                                                                         "not finite")]
    assert np.all(np.isfinite(r.tau)) and ctl.rejected_measurements == []
    r = ctl.step(q, np.zeros(3), x, ob)  # the first sane one ends it
    assert not r.fallback and ctl.fallbacks[0].until == pytest.approx(0.002)
    r = ctl.step(q, np.zeros(3), x, np.full_like(ob, np.inf))  # now there is one to hold
    assert not r.fallback and ctl.rejected_measurements == [(pytest.approx(0.004),
                                                             "not finite")]
    np.testing.assert_array_equal(ctl.obstacles_seen()[0], ob)


def test_an_inf_in_v_holds_the_last_sane_velocity_and_freezes_q_int(clean):
    sim = build(resolve(SCENE))
    bad = range(300, 311)  # 11 steps, t in [0.6, 0.62]

    def corrupt(k, q, v, seen):
        if k in bad:
            v[1] = np.inf
        return q, v, seen

    rows = _loop(sim, corrupt)
    _check_safe(rows, sim.robot.effort_limit)
    fb = np.array([r.fallback for r in rows])
    assert np.flatnonzero(fb).tolist() == list(bad)
    ev = sim.controller.fallbacks
    assert [(e.what, e.why, e.steps) for e in ev] == [("v", "not finite", 11)]
    assert ev[0].t == pytest.approx(0.6) and ev[0].until == pytest.approx(0.622)
    q_int = np.array([r.q_int for r in rows])
    # q_I is frozen while v is held: the q_I that step 311 uses is that of step 300
    assert np.array_equal(q_int[311], q_int[300])
    assert not np.array_equal(q_int[300], q_int[299])
    e = np.array([r.e for r in rows])
    # tracks again after the recovery: at the end (the start's transient not yet over, 2.5 s
    # into the run) as close as the clean run, within 1 mm, and within 10 mm
    assert np.linalg.norm(e[-1]) < min(np.linalg.norm(clean[1][-1]) + 1e-3, 1e-2)


def test_a_corrupt_avoidance_state_is_caught_and_the_flow_restarted():
    sim = build(resolve(SCENE))

    def after(k, ctl):
        if k == 400:
            ctl.avoidance.sens.S[0, 0] = np.nan  # a sensitivity gone bad

    rows = _loop(sim, after_step=after)
    _check_safe(rows, sim.robot.effort_limit)
    ev = sim.controller.fallbacks
    # S is broken after step 400's advance(). The whole state is checked every
    # STATE_CHECK_EVERY = 10 periods, in the advance() of step 409 (run by step 410):
    # step 410 is the fallback, 411 restarts the flow. Until then the broken S had not
    # reached tau_o (checked every period): the motors never saw it.
    assert STATE_CHECK_EVERY == 10
    assert [(e.what, e.why, e.steps) for e in ev] == [("avoidance_state", "not finite", 1)]
    assert ev[0].t == pytest.approx(0.82) and ev[0].until == pytest.approx(0.822)
    fb = np.array([r.fallback for r in rows])
    assert np.flatnonzero(fb).tolist() == [410]
    assert np.all(np.isfinite(sim.controller.avoidance.get_state()))


def test_absurd_values_start_a_fallback_with_their_size_in_the_reason():
    sim = build(resolve(SCENE))
    ctl = sim.controller
    q, x = np.zeros(3), np.array([0.0, -0.45])
    ob = np.array([[-0.2, -0.24, 0.0]])
    ctl.step(q, q, x, ob)
    r = ctl.step(q, q, x, ob * 1e9)  # an absurd centre is a lost frame (one is held)
    assert not r.fallback and ctl.fallbacks == []
    assert ctl.rejected_measurements[0][1].startswith("absurd")
    r = ctl.step(q, q, x * 1e6, ob)
    assert r.fallback and np.all(np.abs(r.tau) <= sim.robot.effort_limit)
    assert ctl.guard.active  # the reference is still absurd: the same fallback goes on
    r = ctl.step(q, q, x, ob)
    assert not r.fallback and len(ctl.fallbacks) == 1
    assert Guard(np.ones(3)).tau_o(np.array([0.0, 101.0, 0.0])).startswith("absurd")
    assert Guard(np.ones(3), limits=GuardLimits(tau_o_ratio=200)).tau_o(
        np.array([0.0, 101.0, 0.0])) is None


def test_wrong_shapes_and_non_numbers_still_raise_parameter_errors():
    ctl = Controller(build(resolve(SCENE)).robot, ControllerConfig(), obstacle_radii=[0.02])
    q, x, ob = np.zeros(3), np.zeros(2), np.zeros((1, 3))
    with pytest.raises(ParameterError, match=r"v must have shape \(3,\)") as err:
        ctl.step(q, np.zeros(4), x, ob)
    assert err.value.parameter == "v"
    with pytest.raises(ParameterError, match="q must hold numbers"):
        ctl.step(np.array(["a", "b", "c"]), q, x, ob)
    with pytest.raises(ParameterError, match=r"stamps must have shape \(1,\)"):
        ctl.step(q, q, x, ob, stamps=np.zeros(2))
    assert ctl.k == 0  # nothing was applied


@pytest.mark.parametrize("what, bad", [
    ("q", np.array([0.3, 0.5, 0.4]) + 1j),  # numpy would drop the imaginary part
    ("v", np.zeros(3, complex)),
    ("x_ref", np.zeros(2, complex)),
    ("obstacles", np.zeros((1, 3), complex)),
    ("q", np.array(["1", "2", "3"])),  # numpy would parse the text
    ("v", np.array([True, False, True])),
])
def test_complex_text_and_booleans_are_refused_not_cast(what, bad):
    import warnings

    ctl = Controller(build(resolve(SCENE)).robot, ControllerConfig(), obstacle_radii=[0.02])
    args = {"q": np.zeros(3), "v": np.zeros(3), "x_ref": np.zeros(2),
            "obstacles": np.zeros((1, 3))}
    args[what] = bad
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning: refused before any cast
        with pytest.raises(ParameterError, match=f"{what} must hold numbers \\(real ones: "
                           "not complex, boolean or text\\)") as err:
            ctl.step(**args)
    assert err.value.parameter == what
    assert ctl.k == 0
    ctl.step(q=np.array([0, 1, 0]), v=[0.0, 0.0, 0.0], x_ref=np.zeros(2, np.float32),
             obstacles=np.zeros((1, 3)))  # integers, lists, float32: numbers still
    assert ctl.k == 1
    with pytest.raises(ParameterError, match="fallback_decay_s"):
        Controller(ctl.robot, ControllerConfig(fallback_decay_s=0.0))


def test_no_sane_reference_yet_holds_the_tip_where_it_is():
    """A NaN reference from the first step on: the controller has no sane reference to
    hold, so it holds the measured tip (the torque of a reference at the tip), not the
    buffer's zeros; the arm stays put over 0.5 s, and the first sane reference is taken."""
    sim = build(resolve({"duration": 1.0, "settle_s": 0.5, "robot": {"q0": [0.3, 0.5, 0.4]},
                         "controller": {"avoidance": "none"}}))
    ctl = sim.controller
    q0 = sim.q0.copy()
    ctl.reset()
    kin = ctl.robot.kinematics(q0.copy(), np.zeros(ctl.n))
    tip = np.array(kin.x, float)
    bad = np.array([np.nan, 0.0])
    first = ctl.step(q0, np.zeros(ctl.n), bad)
    ref = Controller(ctl.robot, ControllerConfig(avoidance="none"))
    want = ref.step(q0, np.zeros(ctl.n), tip)
    assert first.fallback
    assert np.allclose(first.tau, want.tau, atol=1e-12)
    q, v = q0.copy(), np.zeros(ctl.n)
    ctl.reset()
    for _ in range(250):  # 0.5 s of NaN references, in closed loop
        r = ctl.step(q, v, bad)
        ctl.advance()
        q, v = sim.plant.step(q, v, r.tau, ctl.dt)
    assert np.linalg.norm(ctl.robot.kinematics(q, v).x - tip) < 2e-3  # held near the tip
    moved = ctl.step(q, v, tip + np.array([0.01, 0.0]))
    assert not moved.fallback and not np.allclose(moved.tau, r.tau)


def test_an_avoidance_that_fails_at_every_restart_is_one_fallback_decaying(monkeypatch):
    """The inputs are sane, but the avoidance's command raises from t = 0.1 s on: every
    step restarts it and it fails again. One fallback, whose residual decays as
    exp(-(t - t0) / 50 ms) (it was re-armed from the last sane tau_o every period)."""
    from wholearm.avoidance import REGISTRY
    from wholearm.avoidance.base import Avoidance
    from wholearm.exceptions import MeasurementError
    from wholearm.robot import load_robot

    class Flaky(Avoidance):
        name = "flaky"

        def __init__(self, n, **_):
            self.n, self.tau_o = n, np.full(n, 0.5)

        def command(self, u):
            if u.t >= 0.1:
                raise MeasurementError("broken")
            return self.tau_o

    monkeypatch.setitem(REGISTRY, "flaky", Flaky)
    robot = load_robot("planar3r")
    ctl = Controller(robot, ControllerConfig(avoidance="flaky"))
    q, v = np.array([0.3, 0.8, 0.7]), np.zeros(3)
    x = robot.kinematics(q, v).x.copy()
    rows = [ctl.step(q, v, x) for _ in range(500)]
    fb = np.array([r.fallback for r in rows])
    assert not fb[:50].any() and fb[50:].all()
    assert [(e.t, e.what, e.until, e.steps) for e in ctl.fallbacks] == [
        (pytest.approx(0.1), "avoidance", None, 450)]
    s = np.arange(450) * 0.002
    np.testing.assert_allclose([r.tau_o for r in rows[50:]],
                               0.5 * np.exp(-s / 0.05)[:, None] * np.ones(3), rtol=1e-9)


@pytest.mark.parametrize("stamp", [np.nan, np.inf, 1e9, 1e300])
def test_a_bad_stamp_drops_its_frame_and_the_estimate_goes_on(stamp):
    """One bad exposure time (not finite, or later than the control instant) with the
    Kalman estimate: the frame is dropped, no fallback, and the estimate keeps tracking
    (a stamp of 1e9 s once froze the filter's last stamp there: no frame fused after it)."""
    from wholearm.supervisor import SupervisorConfig

    robot = build(resolve(SCENE)).robot
    ctl = Controller(robot, ControllerConfig(avoidance="potential-field", supervision=(
        SupervisorConfig(estimation="kalman"))), obstacle_radii=[0.02])
    q, v = np.array([0.3, 0.8, 0.7]), np.zeros(3)
    x = robot.kinematics(q, v).x.copy()
    for k in range(300):
        t = k * ctl.dt
        ob = np.array([[-0.25 + 0.1 * t, -0.24, 0.0]])  # 0.1 m/s
        r = ctl.step(q, v, x, ob, stamps=np.array([stamp if k == 50 else t]))
        assert not r.fallback
    assert ctl.fallbacks == []
    (t0, why), = ctl.rejected_measurements
    assert t0 == pytest.approx(0.1) and why.startswith("stamps ")
    assert ("absurd" in why) == (stamp > 1.0 and np.isfinite(stamp))
    np.testing.assert_allclose(ctl.obstacles_seen()[0], ob, atol=1e-6)
