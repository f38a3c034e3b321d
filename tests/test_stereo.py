"""The stereo pair (wholearm.stereo): triangulation within 2 mm of the truth over the
working volume at zero noise, the noise it passes on, merged and clipped blobs, the frame
schedule of the one camera, and the configuration's errors."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import one_obstacle_scenario

from wholearm.camera import Camera, CameraConfig, CameraStream
from wholearm.exceptions import ParameterError, ScenarioError
from wholearm.obstacle import Obstacle, WaypointMotion
from wholearm.stereo import PinholeView, StereoCamera, make_camera, triangulate

#: The pair of the spatial scenarios: 3.5 m above (0.3, 0, 0.3), 1.4 m apart.
PAIR = dict(center=(0.3, 0.0, 0.3), distance=3.5, baseline=1.4)


def test_a_view_projects_and_casts_rays_consistently():
    v = PinholeView([0.3, -0.2, 2.0], [0.4, 0.1, 0.2], [0, 1, 0], 900.0, 640, 480)
    assert np.allclose(v.R @ v.R.T, np.eye(3))
    assert np.linalg.det(v.R) == pytest.approx(1.0)
    uv, z = v.project(np.array([[0.4, 0.1, 0.2]]))
    assert np.allclose(uv, [[v.cx, v.cy]]) and z[0] > 0  # the target is on the axis
    rng = np.random.default_rng(1)
    p = rng.uniform([-0.2, -0.4, 0.0], [0.8, 0.5, 0.6], (50, 3))
    uv, z = v.project(p)
    d = v.rays(uv)
    back = v.eye + d * (np.linalg.norm(p - v.eye, axis=1))[:, None]
    assert np.abs(back - p).max() < 1e-9


def test_triangulation_of_exact_rays_is_exact_and_parallel_rays_are_nan():
    rng = np.random.default_rng(2)
    p = rng.normal(size=(20, 3))
    o1, o2 = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    d1 = (p - o1) / np.linalg.norm(p - o1, axis=1, keepdims=True)
    d2 = (p - o2) / np.linalg.norm(p - o2, axis=1, keepdims=True)
    assert np.abs(triangulate(o1, d1, o2, d2) - p).max() < 1e-9
    assert np.isnan(triangulate(o1[:1], d1[:1], o1[:1] + 1.0, d1[:1])).all()


def test_within_2_mm_of_the_truth_over_the_working_volume():
    """Every sphere (radius 20-50 mm) wholly inside both images, on a grid over the
    workspace, is triangulated within 2 mm at zero noise."""
    cam = StereoCamera(CameraConfig(**PAIR))
    xs, ys, zs = np.linspace(-0.1, 0.9, 6), np.linspace(-0.5, 0.5, 6), np.linspace(0.0, 0.9, 5)
    pts = np.array(np.meshgrid(xs, ys, zs)).reshape(3, -1).T
    radii = np.resize([0.02, 0.035, 0.05], len(pts))
    seen = cam.in_view(pts, radii)
    assert seen.sum() > 0.8 * len(pts)  # the grid is the working volume, nearly all seen
    err = []
    for p, r in zip(pts[seen], radii[seen], strict=True):
        m = cam.measure(cam.render(p[None], np.array([r])), p[None])[0]
        err.append(np.linalg.norm(m - p))
    assert max(err) < 2e-3, max(err)
    # z is measured, not taken from the truth: an error in z would show on a sphere off
    # the plane, and the overhead camera back-projects on the true height instead
    assert np.median(err) < 1e-3


def test_noise_in_the_images_shows_in_the_triangulated_centre():
    quiet = StereoCamera(CameraConfig(**PAIR))
    noisy = StereoCamera(CameraConfig(**PAIR, noise_px=1.0, seed=3))
    p, r = np.array([[0.4, 0.1, 0.4]]), np.array([0.04])
    imgs = quiet.render(p, r)
    base = quiet.measure(imgs, p)[0]
    spread = np.array([noisy.measure(imgs, p)[0] - base for _ in range(200)])
    sd = spread.std(axis=0)
    mpp = (3.5 - 0.1) / 1000.0  # [m/px] at the sphere's depth
    assert 0.4 * mpp < sd[0] < 1.5 * mpp  # across the baseline: about a pixel
    assert sd[2] > 2 * sd[0]  # depth is the weak direction of a stereo pair


def test_two_obstacles_are_told_apart_and_a_clipped_one_is_not_seen():
    cam = StereoCamera(CameraConfig(**PAIR))
    p = np.array([[0.2, -0.2, 0.3], [0.6, 0.2, 0.5]])
    r = np.array([0.03, 0.04])
    m = cam.measure(cam.render(p, r), p + 0.01)  # guesses off by 1 cm
    assert np.abs(m - p).max() < 2e-3
    # the second sphere at the edge of the left image: not seen, the first still is
    u_edge = cam.views[0].rays(np.array([[639.0, 240.0]]))[0]
    q = p.copy()
    q[1] = cam.views[0].eye + u_edge * 3.3
    assert not cam.in_view(q, r)[1]
    m = cam.measure(cam.render(q, r), q)
    assert np.isnan(m[1]).all() and np.abs(m[0] - p[0]).max() < 2e-3


def test_the_stream_schedules_the_pair_as_one_camera():
    """10 Hz frames, the latency's delay, a 3-D path measured in z as well."""
    cam = make_camera(CameraConfig(**PAIR, latency_s=0.05))
    assert isinstance(cam, StereoCamera)
    ob = Obstacle(0.04, WaypointMotion([[0.0, 0.3, 0.0, 0.2], [2.0, 0.5, 0.1, 0.7]]))
    stream = CameraStream(cam, np.array([ob.position(0.0)]))
    ts = np.arange(0.0, 2.0, 0.002)
    meas = np.array([stream.step(t, np.array([ob.position(t)]), np.array([0.04]))[0]
                     for t in ts])
    z = meas[:, 2]
    # the initial value, then one new value per frame (exposed at 0.0 ... 1.9 s)
    assert len(np.unique(z)) == 21
    k = np.searchsorted(ts, 1.25 - 1e-9)  # the frame of 1.2 s has arrived at 1.25 s
    assert abs(meas[k, 2] - ob.position(1.2)[2]) < 2e-3
    assert abs(meas[k - 1, 2] - ob.position(1.1)[2]) < 2e-3


def test_a_scenario_picks_the_pair_by_its_baseline_and_refuses_what_it_cannot_do():
    from wholearm.scenario import build, resolve

    raw = one_obstacle_scenario([[0.0, 0.2, -0.25, 0.1], [1.0, 0.25, -0.25, 0.2]],
                                {"center": [0.2, -0.25, 0.0], "distance": 2.0,
                                 "baseline": 0.8})
    sim = build(resolve(raw))
    assert isinstance(sim.camera, StereoCamera)
    raw["camera"]["association"] = "gated"
    with pytest.raises(ScenarioError, match="camera"):
        build(resolve(raw))
    raw["camera"]["association"] = "nearest"
    raw["camera"]["baseline"] = -1.0
    with pytest.raises(ScenarioError, match="camera.baseline"):
        build(resolve(raw))
    with pytest.raises(ParameterError, match="baseline"):
        StereoCamera(CameraConfig(center=(0, 0, 0)))


def test_merged_blobs_are_split_by_the_guesses_and_biased_away_from_each_other():
    """Two spheres 5 cm apart along x (radius 40 mm): their blobs overlap in both images.
    Each pixel goes to the nearer guess, so each part loses its disc beyond the bisector:
    both centres stay within a centimetre, each pushed away from the other."""
    cam = StereoCamera(CameraConfig(**PAIR))
    p = np.array([[0.30, 0.0, 0.4], [0.35, 0.0, 0.4]])
    r = np.array([0.04, 0.04])
    imgs = cam.render(p, r)
    ndimage = pytest.importorskip("scipy.ndimage")

    assert all(ndimage.label(img)[1] == 1 for img in imgs)  # one merged blob in each
    # the overhead camera splits the same way (the paper's rule): 20 mm spheres 30 mm apart
    one = Camera(CameraConfig())
    q = np.array([[-0.10, -0.25, 0.0], [-0.07, -0.25, 0.0]])
    e = one.measure(one.render(q, np.array([0.02, 0.02])), q, q[:, 2])[:, 0] - q[:, 0]
    assert -2e-3 < e[0] < -1e-3 and 1e-3 < e[1] < 2e-3
    m = cam.measure(imgs, p)
    assert np.abs(m - p).max() < 0.01
    assert m[0, 0] < p[0, 0] and m[1, 0] > p[1, 0]  # away from each other
