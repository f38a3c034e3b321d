"""The sampled self-motion scan of a spatial arm (wholearm.spatial_motion) on the Panda.

It samples postures that keep the tip where the reference is, scores them by whole-arm
clearance and joint margin, and the drive moves the arm toward the best one in the null
space of the tip Jacobian.
"""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.exceptions import ParameterError
from wholearm.spatial_motion import SpatialScan

Q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


@pytest.fixture(scope="module")
def scan(panda):
    return SpatialScan(panda)


def near_elbow(robot, q, offset):
    """A 40 mm sphere beside the Panda's elbow (the end of its fourth link)."""
    return np.array([robot.link_points(q)[4] + offset]), np.array([0.04])


def test_projected_samples_keep_the_tip(scan, panda):
    x, _ = scan.tip(Q0)
    rng = np.random.default_rng(0)
    _, J = scan.tip(Q0)
    N = scan.null_basis(J)
    np.testing.assert_allclose(J @ N, 0.0, atol=1e-10)
    np.testing.assert_allclose(N.T @ N, np.eye(panda.n - panda.m), atol=1e-10)
    for _ in range(10):
        u = N @ rng.normal(size=N.shape[1])
        u /= np.linalg.norm(u)
        q, err = scan.project(Q0 + 0.7 * u, x)
        assert err < 1e-4  # 0.7 rad along the null space: back on the tip within 0.1 mm
        np.testing.assert_allclose(scan.tip(q)[0], x, atol=1e-4)


def test_the_scan_finds_a_posture_farther_from_an_obstacle_at_the_elbow(scan, panda):
    x, _ = scan.tip(Q0)
    obs, radii = near_elbow(panda, Q0, [0.0, 0.05, 0.0])
    r = scan.scan(Q0, x, obs, radii)
    assert r.target is not None
    assert r.score >= r.current + scan.margin
    # the target keeps the tip, lies inside the limits, and is as clear as its score says
    np.testing.assert_allclose(scan.tip(r.target)[0], x, atol=scan.tol)
    assert np.all(r.target > panda.lower) and np.all(r.target < panda.upper)
    got = scan.distance.query(obs, radii, q=r.target, gradient=False).min
    assert min(got, scan.cap) >= r.score - 1e-12
    # and the scan is deterministic
    again = scan.scan(Q0, x, obs, radii)
    np.testing.assert_array_equal(again.target, r.target)


def test_far_from_obstacles_the_scan_stays(scan, panda):
    x, _ = scan.tip(Q0)
    r = scan.scan(Q0, x, np.array([[2.0, 2.0, 2.0]]), np.array([0.04]))
    assert r.target is None and r.current == pytest.approx(scan.cap)


def test_the_drive_moves_in_the_null_space_at_its_speed(scan, panda):
    x, J = scan.tip(Q0)
    obs, radii = near_elbow(panda, Q0, [0.0, 0.05, 0.0])
    r = scan.scan(Q0, x, obs, radii)
    v = scan.velocity(Q0, J, r.target, speed=1.5, lead=0.5)
    np.testing.assert_allclose(J @ v, 0.0, atol=1e-9)  # the tip is not moved
    assert np.linalg.norm(v) <= 1.5 + 1e-12
    assert v @ (r.target - Q0) > 0  # toward the target
    np.testing.assert_array_equal(scan.velocity(Q0, J, Q0, 1.5, 0.5), np.zeros(panda.n))


def test_foresight_ranks_against_the_predicted_obstacle(panda):
    """A sphere beyond the cap from the arm, moving toward the elbow at 0.15 m/s: now the
    arm is clear (the scan stays), 1 s ahead it is not (the scan with foresight moves)."""
    plain = SpatialScan(panda)
    ahead = SpatialScan(panda, foresight_s=1.0)
    x, _ = plain.tip(Q0)
    obs, radii = near_elbow(panda, Q0, [0.0, 0.34, 0.0])
    v = np.array([[0.0, -0.15, 0.0]])
    assert plain.score(Q0, obs, radii) >= plain.cap
    assert plain.scan(Q0, x, obs, radii, v).target is None
    r = ahead.scan(Q0, x, obs, radii, v)
    assert r.current < plain.cap and r.target is not None


def test_bad_settings_are_refused(panda, planar):
    with pytest.raises(ParameterError, match="steps"):
        SpatialScan(panda, steps=(0.5, 0.2))
    with pytest.raises(ParameterError, match="floor"):
        SpatialScan(panda, floor=0.0)
    with pytest.raises(ParameterError, match="foresight"):
        SpatialScan(panda, foresight_s=-1.0)
    from wholearm.robot import load_robot

    with pytest.raises(ParameterError, match="redundant"):
        SpatialScan(load_robot("planar3r", task_axes=(0, 1, 2)))


def test_the_flow_with_the_sampled_scan_on_the_panda_board():
    """panda-board with the sampled scan: clear by more than the shipped settings' 39 mm,
    tracking within the spatial acceptance, joints and torques inside their limits."""
    import tomllib
    from pathlib import Path

    from wholearm.scenario import build, resolve

    raw = tomllib.loads((Path(__file__).resolve().parent.parent / "scenarios" / "spatial"
                         / "panda-board.toml").read_text())
    raw["controller"]["gradient_flow"].update(self_motion=0.5, self_motion_space="sampled")
    m = build(resolve(raw)).run().metrics
    assert not m["collided"] and m["min_clearance_m"] > 0.05
    assert m["tracking_rms_m"] < 0.005 and m["tracking_max_m"] < 0.02
    assert m["joints_inside_limits"] and m["torques_inside_limits"]


def test_the_sampled_scan_needs_the_damping_drive():
    import tomllib
    from pathlib import Path

    from wholearm.exceptions import WholearmError
    from wholearm.scenario import build, resolve

    raw = tomllib.loads((Path(__file__).resolve().parent.parent / "scenarios" / "spatial"
                         / "panda-board.toml").read_text())
    raw["controller"]["gradient_flow"].update(self_motion=0.5, self_motion_space="sampled",
                                              self_motion_drive="flow")
    with pytest.raises(WholearmError, match="self_motion"):
        build(resolve(raw))


def test_the_scan_in_parts_is_the_whole_scan(scan, panda):
    """`parts` yields after its setup and after each sample, and returns what `scan`
    returns; the term spreads it over steps and takes the same choice when it ends."""
    from wholearm.objective import ObjectiveContext, SpatialSelfMotionTerm

    x, _ = scan.tip(Q0)
    obs, radii = near_elbow(panda, Q0, [0.0, 0.05, 0.0])
    whole = scan.scan(Q0, x, obs, radii)
    assert whole.target is not None and whole.samples > 10
    gen = scan.parts(Q0, x, obs, radii)
    k = 0
    while True:
        try:
            next(gen)
            k += 1
        except StopIteration as done:
            parted = done.value
            break
    assert k == whole.samples  # a part ends before each sample: samples + 1 parts
    assert np.array_equal(parted.target, whole.target) and parted.score == whole.score

    kin = panda.kinematics(Q0, np.zeros(panda.n))
    ctx = ObjectiveContext(panda, kin, x, obs, radii)
    for per_step in (1, 3):
        term = SpatialSelfMotionTerm(panda, 0.1, per_step=per_step)
        steps = 0
        t = 0.0
        while term.target is None:
            term.update(ctx, t)
            steps += 1
            t += 0.002
            assert steps < 100
        assert steps == -(-(whole.samples + 1) // per_step)  # per_step parts a step
        assert np.array_equal(term.target, whole.target) and term.scans == 1
    # a scan still under way when the next period starts is finished first
    term = SpatialSelfMotionTerm(panda, 0.004, per_step=1)
    term.update(ctx, 0.0)
    term.update(ctx, 0.004)
    assert term.scans == 2 and term.last is not None
    assert np.array_equal(term.last.target, whole.target)
    with pytest.raises(ParameterError, match="per step"):
        SpatialSelfMotionTerm(panda, 0.1, per_step=-1)
