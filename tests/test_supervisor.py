"""Estimation at the controller level and the staleness limit (wholearm.supervisor)."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.camera import CameraStream
from wholearm.exceptions import ScenarioError
from wholearm.scenario import build, resolve

MOVING = [{"radius": 0.02, "start": [-0.25, -0.24], "velocity": [0.05, 0.0]}]


def scene(camera=None, **controller):
    return resolve({"duration": 3.0, "settle_s": 0.5, "camera": camera or {},
                    "controller": {"avoidance": "gradient-flow", **controller},
                    "obstacle": MOVING})


def hand_loop(sim):
    """The README's loop; returns the step results and the master's reference."""
    ctl, plant = sim.controller, sim.plant
    cam = CameraStream(sim.camera, np.array([o.position(0.0) for o in sim.obstacles]))
    q, v = sim.q0.copy(), np.zeros(ctl.n)
    rows, xm, qs = [], [], []
    ctl.reset()
    for k in range(sim.steps):
        t = k * ctl.dt
        x_ref = sim.mapping(sim.master.dk(sim.qm[k]))
        seen = cam.step(t, np.array([o.position(t) for o in sim.obstacles]), ctl.radii)
        r = ctl.step(q, v, x_ref, seen, stamps=cam.stamps)
        rows.append(r), xm.append(x_ref), qs.append(np.r_[q, v])
        ctl.advance()
        q, v = plant.step(q, v, r.tau, ctl.dt)
    return rows, np.array(xm), np.array(qs)


def test_the_estimate_compensates_the_latency():
    """0.2 s latency, the obstacle at 5 cm/s: the held sample lags by ~0.25 s (12.5 mm);
    the prediction from the exposure time to the instant removes nearly all of it."""
    res = build(scene({"latency_s": 0.2}, estimation="kalman")).run()
    a = res.arrays
    late = a["t"] >= 1.0
    raw = np.linalg.norm(a["obstacle_measured"] - a["obstacle_true"], axis=2)[late].mean()
    est = np.linalg.norm(a["obstacle_estimate"] - a["obstacle_true"], axis=2)[late].mean()
    assert raw == pytest.approx(0.05 * 0.25, rel=0.1)
    assert est < 0.1 * raw
    r = a["obstacle_radius_seen"][:, 0]
    assert np.all(r > 0.02) and np.all(r <= 0.02 + 0.05)


def test_the_uncertainty_grows_without_frames_and_is_capped():
    res = build(scene({"lost_s": [[1.0, 2.0]]}, estimation="kalman")).run()
    a = res.arrays
    r = a["obstacle_radius_seen"][:, 0]
    i1, i2 = 500, 990  # t = 1.0 s, 1.98 s
    assert r[i2] > r[i1] + 0.01  # 2 sigma after a second: sigma_a t^2 / 2 ~ 0.5 m, capped
    assert r[i2] == pytest.approx(0.07)  # radius + estimation_inflation_max_m
    assert r.max() <= 0.07 + 1e-15
    assert r[1100] < 0.03  # back to a few mm once frames arrive again (t = 2.2 s)


def test_hold_holds_the_estimate_and_inflates_it():
    res = build(scene({"lost_s": [[1.0, 2.5]]}, estimation="kalman", staleness_s=0.3)).run()
    a, m = res.arrays, res.metrics
    stale = a["stale"]
    on = np.flatnonzero(stale)
    # the last frame before the gap is exposed at 0.9 s (the stream's clock: 0.9 - 1e-16):
    # stale once more than 0.3 s have passed, until the frame exposed at 2.5 s arrives
    assert a["t"][on[0]] == pytest.approx(1.2) and a["t"][on[-1]] == pytest.approx(2.498)
    assert len(on) == on[-1] - on[0] + 1
    assert m["stale_events"] == [{"t": pytest.approx(1.2), "behaviour": "hold",
                                  "until": pytest.approx(2.5)}]
    assert m["stale_time_s"] == pytest.approx(len(on) * 0.002)
    est = a["obstacle_estimate"][on]
    assert np.all(est == est[0])  # held, not extrapolated
    r = a["obstacle_radius_seen"][on, 0]
    assert np.all(np.diff(r) >= 0) and r[-1] == pytest.approx(0.07)


def test_slow_scales_the_reference_progress_and_catches_up_after():
    sim = build(scene({"lost_s": [[1.0, 2.0]]}, staleness_s=0.3, stale_behaviour="slow",
                      stale_slow_factor=0.25))
    rows, xm, _ = hand_loop(sim)
    used = np.array([r.e + r.x for r in rows])  # the reference the PID was given
    stale = np.array([r.stale for r in rows])
    on = np.flatnonzero(stale)
    assert len(on) > 300
    dm, du = np.diff(xm, axis=0), np.diff(used, axis=0)
    np.testing.assert_allclose(du[on[1:] - 1], 0.25 * dm[on[1:] - 1], atol=1e-15)
    after = np.arange(on[-1] + 1, len(rows) - 1)
    step = np.linalg.norm(du[after] - dm[after], axis=1)
    assert step.max() <= 0.05 * 0.002 + 1e-12  # catching up at most 5 cm/s faster
    gap = np.linalg.norm(used - xm, axis=1)
    assert gap[on[-1]] > 0.005 and gap[-1] < gap[on[-1]]


def test_stop_freezes_the_reference_at_the_tip_and_the_arm_stops():
    sim = build(scene({"lost_s": [[1.0, 2.5]]}, staleness_s=0.3, stale_behaviour="stop"))
    rows, xm, qv = hand_loop(sim)
    stale = np.array([r.stale for r in rows])
    on = np.flatnonzero(stale)
    used = np.array([r.e + r.x for r in rows])
    assert np.all(used[on] == used[on[0]])  # frozen
    np.testing.assert_allclose(used[on[0]], rows[on[0]].x, atol=1e-15)  # at the tip
    v = np.abs(qv[on, 3:]).max(axis=1)
    tip = np.array([r.x for r in rows])
    assert v[-100:].max() < 0.02  # joints at rest by the end of the stale period [rad/s]
    assert np.linalg.norm(tip[on[-1]] - used[on[0]]) < 2e-3  # held where it stopped


def test_the_options_are_checked_with_their_key():
    with pytest.raises(ScenarioError, match=r"controller.stale_behaviour.*hold"):
        scene(stale_behaviour="run")
    with pytest.raises(ScenarioError, match="controller.staleness_s"):
        scene(staleness_s=-1.0)
    with pytest.raises(ScenarioError, match=r"camera.lost_s\[0\]"):
        scene({"lost_s": [[2.0, 1.0]]})


def test_with_the_estimate_a_nan_measurement_is_a_lost_frame_not_a_fallback():
    res = build(scene({"nan_s": [[1.0, 1.5]]}, estimation="kalman")).run()
    m = res.metrics
    assert res.completed and m["fallbacks"] == 0
    assert m["rejected_measurements"] == [{"t": pytest.approx(1.0), "why": "not finite"}]
    a = res.arrays
    on = (a["t"] >= 1.0) & (a["t"] < 1.5)
    assert np.isnan(a["obstacle_measured"][on]).all()
    err = np.linalg.norm(a["obstacle_estimate"] - a["obstacle_true"], axis=2)[on]
    assert err.max() < 0.005  # predicted on at the estimated velocity
