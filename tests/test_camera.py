"""The simulated camera: within one pixel at each frame, latency, noise and dropouts."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.camera import Camera, CameraConfig, CameraStream, nearest_groups
from wholearm.exceptions import ParameterError
from wholearm.obstacle import CircularMotion, Obstacle, WaypointMotion


def run_stream(cfg: CameraConfig, obstacles, T=3.0, dt=0.002):
    cam = Camera(cfg)
    radii = np.array([o.radius for o in obstacles])
    stream = CameraStream(cam, np.array([o.position(0.0) for o in obstacles]))
    ts = np.arange(0, T, dt)
    true = np.array([[o.position(t) for o in obstacles] for t in ts])
    meas = np.array([stream.step(t, true[k], radii) for k, t in enumerate(ts)])
    return cam, ts, true, meas


def test_within_one_pixel_at_each_frame():
    obs = [Obstacle(0.02, WaypointMotion([[0, -0.25, -0.24], [3, -0.02, -0.20]]))]
    cam, ts, true, meas = run_stream(CameraConfig(), obs)
    frames = np.isclose(ts % 0.1, 0.0, atol=1e-9) | np.isclose(ts % 0.1, 0.1, atol=1e-9)
    assert frames.sum() == 30
    err_px = np.linalg.norm(meas[frames, 0, :2] - true[frames, 0, :2], axis=1) / \
        cam.config.metres_per_px
    assert err_px.max() < 1.0
    # Between frames the measurement is held (10 Hz in a 500 Hz loop).
    assert np.allclose(meas[1:50], meas[1])


def test_render_is_a_binary_disc_of_the_right_area():
    cam = Camera(CameraConfig())
    img = cam.render(np.array([[0.0, -0.25, 0.0]]), np.array([0.02]))
    rpx = 0.02 / cam.config.metres_per_px
    assert img.dtype == bool
    assert abs(img.sum() - np.pi * rpx**2) / (np.pi * rpx**2) < 0.05


def test_white_pixels_are_nonzero_of_the_whole_image_in_its_order():
    """nearest_groups looks only inside the block of rows and columns holding white
    pixels: the same pixels, in the same order, as nonzero over the whole image."""
    rng = np.random.default_rng(3)
    cam = Camera()
    for trial in range(60):
        if trial % 3 == 0:  # rendered discs, one to three, some at the image's edges
            k = int(rng.integers(1, 4))
            c = np.column_stack([rng.uniform(-0.25, 0.25, k), rng.uniform(-0.2, 0.2, k),
                                 np.zeros(k)])
            img = cam.render(c, rng.uniform(0.005, 0.04, k))
        elif trial % 3 == 1:  # scattered pixels anywhere, or none
            img = rng.random((48, 64)) < rng.choice([0.0, 0.002, 0.05, 0.5])
        else:  # one pixel in a corner or on an edge
            img = np.zeros((48, 64), bool)
            img[rng.choice([0, 47, int(rng.integers(48))]),
                rng.choice([0, 63, int(rng.integers(64))])] = True
        vs, us = np.nonzero(img)
        guesses = rng.uniform(0, 60, (int(rng.integers(1, 4)), 2))
        pix, labels = nearest_groups(img, guesses)
        assert np.array_equal(pix, np.column_stack([us, vs]).astype(float))
        want = np.zeros(len(pix), int) if len(guesses) == 1 or len(pix) == 0 else \
            np.argmin(((pix[:, None, :] - guesses[None]) ** 2).sum(-1), axis=1)
        assert np.array_equal(labels, want)


def test_latency_delays_and_dropout_holds():
    obs = [Obstacle(0.02, CircularMotion([0, -0.25], 0.05, 2.0))]
    _, ts, _, m0 = run_stream(CameraConfig(), obs, T=2.0)
    _, _, _, m1 = run_stream(CameraConfig(latency_s=0.05), obs, T=2.0)
    k = int(0.05 / 0.002)
    assert np.allclose(m1[k + 100 : k + 400], m0[100:400])
    _, _, true, m2 = run_stream(CameraConfig(dropout=0.5, seed=3), obs, T=2.0)
    changes = np.count_nonzero(np.any(np.diff(m2[:, 0], axis=0) != 0, axis=1))
    assert 3 <= changes <= 17  # about half of 20 frames arrive
    assert np.all(np.isfinite(m2))


def test_noise_has_the_stated_size():
    obs = [Obstacle(0.02, WaypointMotion([[0, 0.0, -0.25]]))]
    cam, ts, true, meas = run_stream(CameraConfig(noise_px=2.0, seed=1), obs, T=20.0)
    frames = meas[::50, 0, :2] - true[::50, 0, :2]
    std_px = frames.std(axis=0) / cam.config.metres_per_px
    assert np.all((std_px > 1.5) & (std_px < 2.5))


def test_two_obstacles_are_told_apart():
    obs = [Obstacle(0.02, WaypointMotion([[0, -0.2, -0.2]])),
           Obstacle(0.03, WaypointMotion([[0, 0.1, -0.3]]))]
    cam, _, true, meas = run_stream(CameraConfig(), obs, T=0.5)
    assert np.max(np.abs(meas[-1] - true[-1])) < cam.config.metres_per_px


def test_bad_camera_parameters():
    with pytest.raises(ParameterError, match="rate_hz"):
        CameraConfig(rate_hz=-1.0)
    with pytest.raises(ParameterError, match="dropout"):
        CameraConfig(dropout=1.0)


# -- the harder camera: reflections, the image's edge, lost frames, merged blobs ----------
def _run(camera, obstacles, duration=3.0):
    from wholearm.scenario import build, resolve

    res = build(resolve({"duration": duration, "settle_s": 0.5, "camera": camera,
                         "controller": {"avoidance": "none"}, "obstacle": obstacles})).run()
    a = res.arrays
    return res, np.linalg.norm(a["obstacle_measured"] - a["obstacle_true"], axis=2)


MOVING = [{"radius": 0.02, "start": [-0.25, -0.24], "velocity": [0.05, 0.0]}]


def test_a_reflection_biases_the_nearest_rule_and_the_gate_rejects_it():
    refl = {"reflections": [[-0.12, -0.20, 0.015]]}
    _, e_near = _run(refl, MOVING)
    res, e_gate = _run({**refl, "association": "gated"}, MOVING)
    assert e_near.max() > 0.04  # the centroid of obstacle and reflection together
    # gated: only the held sample's lag is left (5 cm/s x one 0.1 s period)
    assert e_gate.max() < 0.0052
    c = res.metrics["camera_blobs"]
    assert c["rejected"] == 31 and c["clipped"] == 0 and c["merged"] == 0  # one per frame


def test_two_obstacles_whose_blobs_merge_are_split_by_the_prediction():
    two = [{"radius": 0.02, "start": [-0.30, -0.24], "velocity": [0.05, 0.0]},
           {"radius": 0.02, "start": [0.0, -0.24], "velocity": [-0.05, 0.0]}]
    _, e_near = _run({}, two, 4.0)
    res, e_gate = _run({"association": "gated"}, two, 4.0)
    assert e_near.max() > 0.09  # the nearest rule swaps them after they cross
    assert e_gate.max() < 0.03  # biased while they overlap, but no swap
    assert res.metrics["camera_blobs"]["merged"] == 6  # the frames in which they overlap


def test_an_obstacle_leaving_the_image_is_not_seen_until_it_is_whole_again():
    # the image spans x in [-0.48, 0.48] m; the obstacle goes out to -0.55 m and back
    out = [{"radius": 0.02, "waypoints": [[0.0, -0.40, -0.24], [1.5, -0.55, -0.24],
                                          [3.0, -0.40, -0.24]]}]
    res, _ = _run({"association": "gated"}, out, 4.0)
    a = res.arrays
    x = a["obstacle_true"][:, 0, 0]
    inside = x - 0.02 > -0.48 + 0.0015  # wholly in the image (a pixel's margin)
    assert res.metrics["camera_blobs"]["clipped"] > 0
    # a held sample is never of the obstacle partly outside: each is within one period's
    # motion (0.1 m/s x 0.1 s) of a position where the obstacle was whole in the image
    meas = a["obstacle_measured"][:, 0, 0]
    assert np.all(meas - 0.02 > -0.48 - 0.011)
    assert not inside.all()


def test_frames_exposed_in_a_lost_window_never_arrive():
    res, _ = _run({"lost_s": [[1.0, 2.0]]}, MOVING)
    a = res.arrays
    held = a["obstacle_measured"][:, 0, 0]
    t = a["t"]
    window = (t >= 0.9) & (t < 2.0)
    assert np.all(held[window] == held[np.searchsorted(t, 0.9)])  # the frame of 0.9 s held
    assert held[np.searchsorted(t, 2.0)] != held[np.searchsorted(t, 1.99)]


def test_in_view_is_a_sphere_wholly_inside_the_image_and_below_the_camera():
    cam = Camera(CameraConfig())  # the image spans x in [-0.48, 0.48] m on z = 0
    r = np.full(5, 0.02)
    c = np.array([[0.0, -0.25, 0.0],    # under the optical axis
                  [0.47, -0.25, 0.0],   # cut by the image's right edge
                  [0.45, -0.25, 0.0],   # whole, near the edge
                  [0.0, -0.25, 1.6],    # above the optical centre (1.5 m up)
                  [2.0, -0.25, 0.0]])   # far outside
    assert cam.in_view(c, r).tolist() == [True, False, True, False, False]
    # a rendered sphere that in_view accepts is a blob clear of the image's border
    img = cam.render(c[2:3], r[:1])
    assert img.any() and not img[:, -1].any()


def test_a_scenario_whose_obstacle_the_camera_never_sees_is_refused():
    """The default camera looks at the paper's plane: a spatial obstacle out of its image
    for the whole run would be held at its first position, and is refused by name."""
    from conftest import one_obstacle_scenario

    from wholearm.exceptions import ScenarioError
    from wholearm.scenario import build, resolve

    raw = one_obstacle_scenario([[0.0, 0.9, 0.4, 0.0], [1.0, 0.9, 0.3, 0.0]])
    with pytest.raises(ScenarioError, match=r"camera: obstacle 1 .* never wholly inside"):
        build(resolve(raw))
    raw["camera"] = {"center": [0.9, 0.35, 0.0]}  # looked at, it builds
    build(resolve(raw))


def test_a_second_run_of_one_simulation_draws_the_same_noise_and_dropouts():
    """Each run's camera draws start from its seed (they went on from the first run's)."""
    from wholearm.scenario import build, resolve

    sim = build(resolve({"duration": 1.0, "settle_s": 0.5, "seed": 7,
                         "controller": {"avoidance": "potential-field"},
                         "camera": {"noise_px": 2.0, "dropout": 0.3},
                         "obstacle": [{"radius": 0.02, "start": [-0.25, -0.24],
                                       "velocity": [0.05, 0.0]}]}))
    a, b = sim.run().arrays, sim.run().arrays
    assert np.isfinite(a["obstacle_measured"]).all()
    for k in ("obstacle_measured", "tau", "q"):
        assert np.array_equal(a[k], b[k]), k
    other = build(resolve({"duration": 1.0, "settle_s": 0.5, "seed": 8,
                           "camera": {"noise_px": 2.0, "dropout": 0.3},
                           "obstacle": [{"radius": 0.02, "start": [-0.25, -0.24],
                                         "velocity": [0.05, 0.0]}]})).run().arrays
    assert not np.array_equal(a["obstacle_measured"], other["obstacle_measured"])
