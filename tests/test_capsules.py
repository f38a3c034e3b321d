"""Capsule obstacles: the whole-arm distance to a capsule (against a chain of spheres and
finite differences, on the UR5's and the Panda's meshes), the stereo pair's triangulated
centre of a capsule, the scenario keys and their errors, and the viewer's drawing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import one_obstacle_scenario

from wholearm import scenario
from wholearm.camera import CameraConfig
from wholearm.distance import WholeArmDistance
from wholearm.exceptions import ParameterError, ScenarioError
from wholearm.obstacle import Obstacle, WaypointMotion, segments
from wholearm.robot import load_robot
from wholearm.stereo import StereoCamera

#: The pair of the spatial scenarios: 3.5 m above (0.3, 0, 0.3), 1.4 m apart.
PAIR = dict(center=(0.3, 0.0, 0.3), distance=3.5, baseline=1.4)
H = 1e-6
UR5_TABLE = Path(__file__).resolve().parents[1] / "scenarios" / "spatial" / "ur5-table.toml"


def _states(robot, rng, count: int):
    """Postures, and capsules (centre, radius, half-axis) placed about the arm's links."""
    out = []
    for _ in range(count):
        q = rng.uniform(np.maximum(robot.lower, -2.5), np.minimum(robot.upper, 2.5))
        robot.kinematics(q, np.zeros(robot.n))
        pts = np.array([robot.data.oMi[j].translation for j in robot.link_joint])
        c = pts[rng.integers(len(pts), size=2)] + rng.normal(0.0, 0.12, (2, 3))
        a = rng.normal(size=(2, 3))
        h = a / np.linalg.norm(a, axis=1, keepdims=True) * rng.uniform(0.03, 0.12, (2, 1))
        out.append((q, c, rng.uniform(0.02, 0.05, 2), h))
    return out


def _segment_distance(p: np.ndarray, c: np.ndarray, h: np.ndarray) -> float:
    t = np.clip((p - c) @ h / (h @ h), -1.0, 1.0)
    return float(np.linalg.norm(p - c - t * h))


@pytest.mark.parametrize("spec", ["erd:ur5", "erd:panda"])
def test_a_capsule_is_its_chain_of_spheres_and_its_gradient_its_differences(spec, rng):
    robot = load_robot(spec, gravity=(0.0, 0.0, -9.81))
    query = WholeArmDistance(robot)
    checked = 0
    for q, c, r, h in _states(robot, rng, 6):
        res = query.query(c, r, q=q, segments=h)
        # the capsule is the union of its spheres: its clearance is the chain's smallest
        # (a chain 1/400 of the segment apart overestimates by at most ~r (1/800)^2 / 2)
        chain = np.min([query.query(c + s * h, r, q=q, gradient=False).clearance
                        for s in np.linspace(-1.0, 1.0, 401)], axis=0)
        pos = res.clearance > 0.005  # coal's penetration depth on meshes is approximate
        assert np.abs(res.clearance - chain)[pos].max() < 2e-5
        # the obstacle's witness point lies on the capsule's surface
        for k in range(2):
            for i in np.flatnonzero(pos[k]):
                assert _segment_distance(res.witness_obstacle[k, i], c[k], h[k]) == \
                    pytest.approx(r[k], abs=1e-9)
        # dc/dq against central differences
        fd = np.zeros_like(res.gradient)
        for j in range(robot.n):
            d = np.zeros(robot.n)
            d[j] = H
            fd[:, :, j] = (query.query(c, r, q=q + d, gradient=False, segments=h).clearance
                           - query.query(c, r, q=q - d, gradient=False, segments=h).clearance
                           ) / (2 * H)
        err = np.abs(fd - res.gradient)[pos]
        assert err.max() <= 1e-6, err.max()
        checked += int(pos.sum())
    assert checked > 20
    # a capsule is not its centre's sphere: the two differ where the segment reaches
    q, c, r, h = _states(robot, rng, 1)[0]
    assert np.abs(query.query(c, r, q=q, segments=h).clearance
                  - query.query(c, r, q=q).clearance).max() > 1e-3


def test_zero_half_axes_are_spheres_and_bad_segments_are_refused(rng):
    robot = load_robot("erd:ur5")
    query = WholeArmDistance(robot)
    q, c, r, h = _states(robot, rng, 1)[0]
    sph = query.query(c, r, q=q)
    assert np.array_equal(query.query(c, r, q=q, segments=np.zeros((2, 3))).clearance,
                          sph.clearance)
    with pytest.raises(ParameterError, match="segments"):
        query.query(c, r, q=q, segments=np.zeros((3, 3)))
    with pytest.raises(ParameterError, match="segments"):
        query.query(c, r, q=q, segments=np.full((2, 3), np.nan))


def test_the_stereo_pair_triangulates_a_capsule_within_2_mm(rng):
    """Capsules (r 20-50 mm, 10-30 cm long, any axis) over the working volume at zero
    noise: within 2 mm, because each image's centroid is corrected for the capsule's
    perspective; the raw centroids are not."""
    cam = StereoCamera(CameraConfig(**PAIR))
    err, raw = [], []
    while len(err) < 40:
        c = rng.uniform([-0.1, -0.5, 0.0], [0.9, 0.5, 0.8])
        a = rng.normal(size=3)
        h = a / np.linalg.norm(a) * rng.uniform(0.05, 0.15)
        r = np.array([rng.uniform(0.02, 0.05)])
        if not (cam.in_view((c - h)[None], r)[0] and cam.in_view((c + h)[None], r)[0]):
            continue
        img = cam.render(c[None], r, h[None])
        err.append(np.linalg.norm(cam.measure(img, c[None], r, h[None])[0] - c))
        raw.append(np.linalg.norm(cam.measure(img, c[None])[0] - c))
    assert max(err) < 2e-3, max(err)
    assert max(raw) > 3e-3  # without the correction the centroid is biased
    with pytest.raises(ParameterError, match="radii"):
        cam.measure(img, c[None], None, h[None])


def test_a_capsule_renders_as_its_swept_sphere(rng):
    """The capsule's pixels are the union of its spheres' pixels."""
    view = StereoCamera(CameraConfig(**PAIR)).views[0]
    c, h, r = np.array([0.3, 0.1, 0.4]), np.array([0.06, -0.08, 0.05]), np.array([0.03])
    cap = view.render(c[None], r, h[None])
    union = np.zeros_like(cap)
    for s in np.linspace(-1.0, 1.0, 201):
        union |= view.render((c + s * h)[None], r)
    assert cap.sum() > 1.5 * view.render(c[None], r).sum()
    assert (cap ^ union).sum() <= 0.02 * cap.sum()  # only edge pixels between the spheres


def _ur5_capsule_raw(**controller) -> dict:
    raw = scenario.read_toml(UR5_TABLE)
    raw["duration"], raw["settle_s"] = 1.0, 0.5
    raw["controller"].update(controller)
    return raw


def test_scenario_keys_round_trip_and_their_errors():
    raw = _ur5_capsule_raw()
    s = scenario.resolve(raw)
    cap, sph = s["obstacle"]
    assert cap["shape"] == "capsule" and cap["length"] == 0.2 and cap["axis"] == [0, 0, 1.0]
    assert "shape" not in sph  # a sphere's resolved table is as before
    assert scenario.resolve(s) == s
    obs = scenario.build_obstacles(s)
    assert obs[0].shape == "capsule" and np.allclose(obs[0].segment, [0, 0, 0.1])
    assert np.allclose(segments(obs), [[0, 0, 0.1], [0, 0, 0]])
    assert segments(obs[1:]) is None
    bad = [({"shape": "box"}, "obstacle[0].shape"),
           ({"length": None}, "obstacle[0].length"),
           ({"length": -0.1}, "obstacle[0].length"),
           ({"axis": [0.0, 0.0, 0.0]}, "obstacle[0].axis"),
           ({"axis": [1.0, 0.0]}, "obstacle[0].axis")]
    for change, where in bad:
        r = _ur5_capsule_raw()
        for k, v in change.items():
            if v is None:
                del r["obstacle"][0][k]
            else:
                r["obstacle"][0][k] = v
        with pytest.raises(ScenarioError, match=where.replace("[", r"\[").replace("]", r"\]")):
            scenario.resolve(r)
    r = _ur5_capsule_raw()
    r["obstacle"][1]["length"] = 0.1  # a sphere's table with a capsule's key
    with pytest.raises(ScenarioError, match=r"obstacle\[1\].length"):
        scenario.resolve(r)
    with pytest.raises(ParameterError, match="axis"):
        Obstacle(0.03, WaypointMotion([[0, 0, 0, 0]]), 0.1, (0.0, 0.0, 0.0))


def test_capsules_need_the_stereo_pair_and_a_whole_arm_distance():
    # the overhead camera renders spheres only
    raw = one_obstacle_scenario([[0.0, 0.2, -0.25, 0.0], [1.0, 0.25, -0.25, 0.0]])
    raw["obstacle"][0].update(shape="capsule", length=0.1)
    with pytest.raises(ScenarioError, match=r"obstacle\[0\].shape.*baseline"):
        scenario.build(scenario.resolve(raw))
    # the planar arm's recommended preset scans its closed-form curve, for spheres
    raw["camera"] = {"center": [0.2, -0.25, 0.0], "distance": 2.0, "baseline": 0.8}
    raw["controller"] = {"avoidance": "gradient-flow",
                         "gradient_flow": {"preset": "recommended"}}
    with pytest.raises(ScenarioError, match="obstacle.*spheres only"):
        scenario.build(scenario.resolve(raw))
    # the paper's link-end distance (18) is a sphere's
    r = _ur5_capsule_raw()
    r["controller"]["gradient_flow"]["distance"] = "link-ends"
    with pytest.raises(ScenarioError, match="obstacle.*spheres only"):
        scenario.build(scenario.resolve(r))
    # every baseline measures the whole-arm clearance, capsules included
    for method in ("potential-field", "null-space", "cbf-qp", "none"):
        r = _ur5_capsule_raw(avoidance=method)
        del r["controller"]["gradient_flow"]
        sim = scenario.build(scenario.resolve(r))
        assert sim.controller.segments is not None


def test_a_capsule_run_records_its_half_axes_and_the_viewer_draws_it(tmp_path):
    pytest.importorskip("meshcat")
    from wholearm import io, viz

    sim = scenario.build(scenario.resolve(_ur5_capsule_raw()))
    r = sim.run()
    assert r.completed
    assert np.allclose(r.arrays["obstacle_segment"], [[0, 0, 0.1], [0, 0, 0]])
    # the measured capsule centre is the true one (zero noise in the shipped file)
    seen = np.isfinite(r.arrays["obstacle_measured"][:, 0]).all(axis=1) \
        & np.isfinite(r.arrays["obstacle_stamp"][:, 0])
    assert np.abs(r.arrays["obstacle_measured"][seen, 0]
                  - r.arrays["obstacle_true"][seen, 0]).max() < 2e-3
    io.write_run(tmp_path / "run", scenario.resolve(_ur5_capsule_raw()), r)
    cmds = viz.Replay(tmp_path / "run").commands(play=False)
    drawn = {c.path.lower(): c for c in cmds if type(c).__name__ == "SetObject"}
    for part in ("cap0", "cap1", "body"):
        assert any(p.endswith(f"obstacles/0/true/{part}") for p in drawn), part
    body = next(c for p, c in drawn.items() if p.endswith("obstacles/0/true/body"))
    assert type(body.object.geometry).__name__ == "Cylinder"
    assert not any("obstacles/1/true/" in p for p in drawn)  # the sphere stays one sphere
    assert any(p.endswith("obstacles/1/true") for p in drawn)


def test_the_clearance_plot_measures_capsules_as_the_metrics_do(tmp_path):
    """wholearm plot's clearance curve of a capsule run is the metrics' clearance (the
    capsule's, not its centre's sphere's), and the run's figures are drawn."""
    pytest.importorskip("matplotlib")
    from wholearm import io, plots
    from wholearm.metrics import clearances

    raw = _ur5_capsule_raw()
    raw["duration"] = 7.0  # the bar has come to rest against the forearm
    s = scenario.resolve(raw)
    sim = scenario.build(s)
    r = sim.run()
    a = dict(r.arrays)
    t, c = plots.clearance_curve(sim.robot, a, samples=len(a["t"]))
    assert len(t) == len(a["t"])
    assert c.min() == pytest.approx(r.metrics["min_clearance_m"], abs=1e-12)
    sphere = clearances(sim.robot, a["q"], a["obstacle_true"], a["obstacle_radius"])
    assert np.abs(sphere.min(axis=(1, 2)) - c).max() > 0.01  # the centre's sphere is not it
    paths = plots.plot_run(io.write_run(tmp_path / "run", s, r))
    assert [p.name for p in paths][-2:] == ["fig4_configurations.png", "clearance.png"]
