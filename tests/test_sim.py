"""The 500 Hz PID loop on the paper's scenario: tracking, limits, collisions, run folders."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wholearm.paper import paper_runs
from wholearm.scenario import build, resolve


@pytest.fixture(scope="module")
def pid_runs():
    runs = paper_runs()
    out = {}
    for name in ("no-obstacle", "obstacle-no-avoidance"):
        sc = resolve(runs[name])
        out[name] = build(sc).run()
    return out


def test_pid_tracks_meca_without_obstacle(pid_runs, planar):
    res = pid_runs["no-obstacle"]
    m = res.metrics
    assert m["completed"] and m["finite"]
    assert m["tracking_rms_m"] < 2e-3
    assert m["tracking_max_m"] < 10e-3
    tau = res.arrays["tau"]
    assert np.all(np.abs(tau) <= planar.effort_limit + 1e-12)
    q = res.arrays["q"]
    assert np.all(q < planar.upper) and np.all(q > planar.lower)
    assert m["control_steps"] == 30001 and abs(m["sim_time_s"] - 60.0) < 1e-9
    # The start is a saturated transient (paper note 6): the torque hits its limit.
    assert np.any(res.arrays["saturated"][:250])


def test_paper_obstacle_hits_link_two_without_avoidance(pid_runs):
    m = pid_runs["obstacle-no-avoidance"].metrics
    assert m["collided"]
    assert 2 in m["collided_links"]
    assert m["min_clearance_per_link_m"][1] < 0.0
    assert m["min_clearance_per_link_m"][0] > 0.0


def test_the_loop_is_sampled_at_500_hz(pid_runs):
    a = pid_runs["no-obstacle"].arrays
    assert np.allclose(np.diff(a["t"]), 0.002)
    # Camera at 10 Hz: the measured obstacle changes at most every 50 control steps.
    a = pid_runs["obstacle-no-avoidance"].arrays
    changes = np.nonzero(np.any(np.diff(a["obstacle_measured"][:, 0], axis=0) != 0, axis=1))[0]
    assert np.all(np.diff(changes) % 50 == 0)


def test_interrupted_run_keeps_what_it_computed(monkeypatch):
    sim = build(resolve({"duration": 5.0}))
    calls = {"n": 0}
    orig = sim.plant.step

    def step(*args):
        calls["n"] += 1
        if calls["n"] == 600:
            raise KeyboardInterrupt
        return orig(*args)

    monkeypatch.setattr(sim.plant, "step", step)
    res = sim.run()
    assert not res.completed and res.error == "interrupted"
    assert len(res.arrays["t"]) == 600 and res.metrics["control_steps"] == 600
    assert np.all(np.isfinite(res.arrays["q"]))


def test_cli_simulate_writes_a_run_folder(cli, tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text(
        'name = "short"\nduration = 3.0\n[[obstacle]]\nradius = 0.02\n'
        "waypoints = [[0.0, -0.25, -0.24], [20.0, -0.02, -0.24]]\n"
    )
    out = tmp_path / "run"
    p = cli("simulate", sc, "--out", out)
    assert p.returncode == 0, p.stderr
    z = np.load(out / "run.npz")
    N = 1501
    shapes = {"t": (N,), "q": (N, 3), "v": (N, 3), "tau": (N, 3), "tau_o": (N, 3),
              "x_master": (N, 2), "x_slave": (N, 2), "obstacle_true": (N, 1, 3),
              "obstacle_measured": (N, 1, 3)}
    for k, s in shapes.items():
        assert z[k].shape == s, k
    m = json.loads((out / "metrics.json").read_text())
    for k in ("collided", "min_clearance_m", "min_clearance_per_link_m", "tracking_rms_m",
              "tracking_max_m", "min_joint_margin_rad", "max_abs_torque_nm",
              "torque_limits_nm", "saturated_fraction", "finite", "sim_time_s",
              "wall_time_s", "control_steps"):
        assert k in m, k
    assert len(m["min_clearance_per_link_m"]) == 3
    assert (out / "scenario.toml").read_text().count("[controller]") == 1


def test_non_finite_measurements_are_dropped_and_the_run_goes_on(monkeypatch):
    """From t = 1 s on the camera gives NaN: the run is not ended (it was, with a
    MeasurementError, before the guards) and does not fall back; the NaN frames are
    dropped like lost frames, the last sane centre held, and the metrics say when and
    why; the run is the one whose camera stops at t = 1 s."""
    import wholearm.sim as simmod

    orig = simmod.CameraStream.step
    scene = {"duration": 1.5, "settle_s": 1.0, "controller": {"avoidance": "gradient-flow"},
             "obstacle": [{"radius": 0.02, "waypoints": [[0.0, -0.2, -0.24]]}]}
    runs = {}
    for fault in ("nan", "frozen"):
        held = {}

        def step(self, t, centers, radii, fault=fault, held=held):
            out = orig(self, t, centers, radii)
            if t < 1.0:
                held["last"] = out.copy()
                return out
            return out * np.nan if fault == "nan" else held["last"]

        monkeypatch.setattr(simmod.CameraStream, "step", step)
        runs[fault] = build(resolve(scene)).run()
    res = runs["nan"]
    a, m = res.arrays, res.metrics
    assert res.completed and len(a["t"]) == 751
    assert not a["fallback"].any() and m["fallbacks"] == 0
    assert m["rejected_measurements"] == [{"t": 1.0, "why": "not finite"}]
    assert np.isnan(a["obstacle_measured"][500:]).all()
    assert np.all(np.isfinite(a["tau"])) and m["torques_inside_limits"]
    b = runs["frozen"].arrays
    assert runs["frozen"].metrics["rejected_measurements"] == []
    for k in ("tau", "tau_o", "q"):
        assert np.array_equal(a[k], b[k]), k


def test_camera_ignores_an_obstacle_it_cannot_see():
    from wholearm.camera import Camera

    cam = Camera()
    img = cam.render(np.array([[np.nan, 0.0, 0.0], [0.0, -0.25, 0.0]]), np.array([0.02, 0.02]))
    assert 0 < img.sum() < 1000


def test_gradient_flow_refuses_a_non_finite_measurement(planar):
    from wholearm.controller import ControlInput
    from wholearm.exceptions import MeasurementError

    sim = build(resolve({"duration": 3.0, "controller": {"avoidance": "gradient-flow"},
                         "obstacle": [{"radius": 0.02, "waypoints": [[0.0, -0.2, -0.24]]}]}))
    av = sim.avoidance
    sim.controller.reset()
    kin = sim.robot.kinematics(np.zeros(3), np.zeros(3))
    u = ControlInput(0.5, kin, np.array([0.0, -0.452]), np.zeros(2), np.zeros(2),
                     np.array([[np.inf, 0.0, 0.0]]), np.array([0.02]))
    out = sim.controller.slave.compute(u, av.command(u))
    with pytest.raises(MeasurementError, match="not finite"):
        av.advance(u, out, 0.002)
