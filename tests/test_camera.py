"""The simulated camera: within one pixel at each frame, latency, noise and dropouts."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.camera import Camera, CameraConfig, CameraStream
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
