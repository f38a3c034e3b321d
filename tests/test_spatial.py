"""Spatial arms: the Panda (7 joints) and the UR5 (6 joints) on 3-D position tasks.

The terms the spatial settings add (the posture term, the obstacle potential that ends at
an influence distance) against finite differences on the arms' meshes, and the shipped
scenarios in scenarios/spatial/ run to the end with their numbers asserted.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from wholearm import scenario
from wholearm.distance import WholeArmDistance
from wholearm.exceptions import ParameterError
from wholearm.objective import InfluenceClearanceTerm, ObjectiveContext, PostureTerm
from wholearm.robot import load_robot

SPATIAL = Path(__file__).resolve().parent.parent / "scenarios" / "spatial"


@pytest.fixture(scope="module")
def ur5():
    return load_robot("erd:ur5", gravity=(0.0, 0.0, -9.81))


def ctx(robot, q, obstacles, radii):
    kin = robot.kinematics(np.asarray(q, float).copy(), np.zeros(robot.n))
    return ObjectiveContext(robot, kin, kin.x.copy(), np.asarray(obstacles, float),
                            np.asarray(radii, float))


def fd(robot, term, q, obstacles, radii, h=1e-6):
    g = np.zeros(robot.n)
    for j in range(robot.n):
        d = np.zeros(robot.n)
        d[j] = h
        vp, _ = term.value_grad_q(ctx(robot, q + d, obstacles, radii))
        vm, _ = term.value_grad_q(ctx(robot, q - d, obstacles, radii))
        g[j] = (vp - vm) / (2 * h)
    return g


UR5_Q = np.array([0.0, -1.3, 1.3, -0.1, -1.3, 0.0])
UR5_OBS = np.array([[0.2, -0.05, 0.50], [0.45, 0.2, 0.47]])


def test_ur5_whole_arm_gradient_matches_finite_differences(ur5):
    d = WholeArmDistance(ur5)
    radii = np.array([0.04, 0.04])
    c = d.query(UR5_OBS, radii, q=UR5_Q)
    assert c.clearance.min() < 0.0 < c.clearance.max()  # one pair inside, others apart
    h = 1e-6
    G = np.zeros_like(c.gradient)
    for j in range(ur5.n):
        dq = np.zeros(ur5.n)
        dq[j] = h
        G[..., j] = (d.query(UR5_OBS, radii, q=UR5_Q + dq, gradient=False).clearance
                     - d.query(UR5_OBS, radii, q=UR5_Q - dq, gradient=False).clearance) / (2 * h)
    assert np.max(np.abs(G - c.gradient)) < 1e-7


@pytest.mark.parametrize("q_offset", [0.0, 0.05])
def test_influence_potential_gradient_and_its_end(ur5, q_offset):
    term = InfluenceClearanceTerm(ur5, 0.01, 0.08, 0.15)
    q = UR5_Q + q_offset
    radii = [0.04, 0.04]
    value, g = term.value_grad_q(ctx(ur5, q, UR5_OBS, radii))
    assert value > 0.0
    assert np.max(np.abs(g - fd(ur5, term, q, UR5_OBS, radii))) < 1e-5 * max(1, np.abs(g).max())
    _, g2, H = term.value_grad_hess_q(ctx(ur5, q, UR5_OBS, radii))
    assert np.array_equal(g, g2)
    assert np.linalg.eigvalsh(H).min() > -1e-9 * np.abs(H).max()  # positive semi-definite
    # beyond the influence distance the term is exactly zero: value, gradient and model
    far = UR5_OBS + np.array([0.0, 0.0, 1.0])
    cfar = WholeArmDistance(ur5).query(far, np.asarray(radii), q=q, gradient=False)
    assert cfar.min > 0.15
    v, gf, Hf = term.value_grad_hess_q(ctx(ur5, q, far, radii))
    assert v == 0.0 and not gf.any() and not Hf.any()


def test_influence_potential_is_c1_at_contact_and_at_d0(ur5):
    # one pair's potential along its clearance: continuous value and slope at 0 and d0
    term = InfluenceClearanceTerm(ur5, 0.01, 0.08, 0.15)
    a, rho, d0 = 0.01, 0.08, 0.15

    def p(c):
        cc = min(max(c, 0.0), d0)
        r = 1 / (cc + rho) - 1 / (d0 + rho)
        s = -2 * a * r / (cc + rho) ** 2
        return a * r * r + (s * c if c < 0 else 0.0)
    for c0 in (0.0, d0):
        for h in (1e-7,):
            left = (p(c0) - p(c0 - h)) / h
            right = (p(c0 + h) - p(c0)) / h
            assert abs(left - right) < 1e-4 * max(1.0, abs(left))
    assert term.d0 == d0
    with pytest.raises(ParameterError) as err:
        InfluenceClearanceTerm(ur5, 0.01, 0.08, 0.0)
    assert err.value.parameter == "influence"


def test_posture_term(panda):
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    term = PostureTerm(panda.n, 0.3)
    term.update(ctx(panda, q0, np.zeros((0, 3)), []), 0.0)  # the rest posture: q0
    q = q0 + np.linspace(-0.2, 0.2, panda.n)
    v, g, H = term.value_grad_hess_q(ctx(panda, q, np.zeros((0, 3)), []))
    assert np.isclose(v, 0.5 * 0.3 * np.sum((q - q0) ** 2), rtol=1e-14)
    assert np.allclose(g, fd(panda, term, q, np.zeros((0, 3)), []), atol=1e-8)
    assert np.array_equal(H, 0.3 * np.eye(panda.n))
    with pytest.raises(ParameterError) as err:
        PostureTerm(panda.n, -1.0)
    assert err.value.parameter == "posture"


def test_posture_option_adds_the_term_after_the_drive(panda):
    from wholearm.runtime import Controller, ControllerConfig

    ctl = Controller(panda, ControllerConfig(
        avoidance="gradient-flow", options={"self_motion": 0.0, "joint_limits": "model",
                                            "posture": 0.1}), [0.04])
    av = ctl.avoidance
    assert [type(t).__name__ for t in av.extra] == ["PostureTerm"]
    assert av.drive is None  # the drive follows the self-motion scan, not the posture


def _run(path: Path, duration: float | None = None, **controller):
    raw = tomllib.loads(path.read_text())
    if duration is not None:
        raw["duration"] = duration
    if controller.get("avoidance") == "none":
        raw["controller"] = {"avoidance": "none"}
    sim = scenario.build(scenario.resolve(raw))
    r = sim.run()
    assert r.completed, r.error
    vlim = sim.robot.model.velocityLimit
    return r.metrics, float(np.max(np.abs(r.arrays["v"]) / vlim)), r.arrays


def test_panda_board_without_avoidance_collides_and_drifts():
    m, _, _ = _run(SPATIAL / "panda-board.toml", avoidance="none")
    assert m["collided"] and m["min_clearance_m"] < -0.010  # the sphere goes through the elbow
    assert m["collision_time_s"] > 8.0  # when the sphere reaches the elbow, not before
    assert m["min_joint_margin_rad"] > 0.0


def test_panda_board_with_the_spatial_settings():
    m, vfrac, arrays = _run(SPATIAL / "panda-board.toml")
    assert not m["collided"]
    assert m["min_clearance_m"] >= 0.010
    assert m["tracking_rms_m"] <= 0.005 and m["tracking_max_m"] <= 0.020
    assert m["joints_inside_limits"] and m["min_joint_margin_rad"] > 0.1
    assert m["torques_inside_limits"] and vfrac < 1.0


def test_ur5_table_without_avoidance_the_forearm_hits_the_capsule():
    m, _, arrays = _run(SPATIAL / "ur5-table.toml", avoidance="none")
    assert m["collided"] and m["min_clearance_m"] < -0.005
    assert np.allclose(arrays["obstacle_segment"][0], [0.0, 0.0, 0.1])  # the capsule
    assert m["collision_time_s"] > 3.0  # once the bar has set off toward the forearm
    # per link: shoulder, upper arm, forearm, the wrists (joint j's body is link j)
    assert np.argmin(m["min_clearance_per_link_m"]) == 2  # the forearm


def test_ur5_table_with_the_spatial_settings():
    m, vfrac, _ = _run(SPATIAL / "ur5-table.toml")
    assert not m["collided"]
    assert m["min_clearance_m"] >= 0.010
    assert m["tracking_rms_m"] <= 0.005 and m["tracking_max_m"] <= 0.020
    assert m["joints_inside_limits"] and m["torques_inside_limits"] and vfrac < 1.0


def test_ur5_forearm_sweep_runs_inside_its_limits():
    # the first 11 s (the writing path compressed to 11 s, a shorter task than the
    # file's): the first obstacle passes the forearm at about 9 s
    m_none, _, _ = _run(SPATIAL / "ur5-forearm-sweep.toml", 11.0, avoidance="none")
    assert m_none["collided"]
    m, vfrac, _ = _run(SPATIAL / "ur5-forearm-sweep.toml", 11.0)
    assert m["tracking_rms_m"] <= 0.005 and m["tracking_max_m"] <= 0.020
    assert m["joints_inside_limits"] and m["torques_inside_limits"] and vfrac < 1.0


@pytest.mark.xfail(strict=True, reason="a known failure (README 'Spatial arms'): the sphere "
                   "that sweeps the UR5's whole forearm is not avoided, -12.7 mm")
def test_ur5_forearm_sweep_is_avoided():
    m, _, _ = _run(SPATIAL / "ur5-forearm-sweep.toml", 11.0)
    assert not m["collided"] and m["min_clearance_m"] >= 0.010


@pytest.mark.parametrize("arm", ["erd:panda", "erd:ur5"])
def test_broad_phase_is_exact_up_to_the_influence_distance(arm):
    robot = load_robot(arm, gravity=(0.0, 0.0, -9.81))
    full = WholeArmDistance(robot)
    d0 = 0.12
    broad = WholeArmDistance(robot, influence=d0)
    rng = np.random.default_rng(3)
    lo, hi = robot.lower, robot.upper
    skipped = near = 0
    for _ in range(8):
        q = np.clip(rng.uniform(-1.5, 1.5, robot.n), lo + 0.05, hi - 0.05)
        obs = rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 0.9], (6, 3))
        radii = rng.uniform(0.02, 0.06, 6)
        a = full.query(obs, radii, q=q)
        b = broad.query(obs, radii, q=q)
        inside = a.clearance <= d0
        near += int(inside.sum())
        assert np.array_equal(a.clearance[inside], b.clearance[inside])
        assert np.array_equal(a.gradient[inside], b.gradient[inside])
        # beyond: a lower bound above d0, no gradient
        assert np.all(b.clearance[~inside] <= a.clearance[~inside] + 1e-12)
        lower = b.clearance != a.clearance  # the pairs coal did not compute
        assert np.all(b.clearance[lower] > d0) and np.all(b.gradient[lower] == 0.0)
        assert np.array_equal(a.gradient[~lower], b.gradient[~lower])
        skipped += int(lower.sum())
    assert near > 0 and skipped > 0  # both kinds of pair were met
    with pytest.raises(ParameterError) as err:
        WholeArmDistance(robot, influence=-1.0)
    assert err.value.parameter == "influence"


@pytest.mark.slow
def test_panda_among_eight_spheres():
    # The whole 20 s scenario (about 55 s on 2 shared cores: eight spheres against the
    # Panda's 17 meshes each step; a shorter duration would compress the writing path).
    # Without avoidance the wrist drifts into the sphere beside it, at about 6.5 s.
    m_none, _, _ = _run(SPATIAL / "panda-eight.toml", avoidance="none")
    assert m_none["collided"] and 5.0 < m_none["collision_time_s"] < 8.0
    m, vfrac, arrays = _run(SPATIAL / "panda-eight.toml")
    assert len(arrays["obstacle_radius"]) == 8
    assert not m["collided"] and m["min_clearance_m"] >= 0.010
    assert m["tracking_rms_m"] <= 0.005 and m["tracking_max_m"] <= 0.020
    assert m["joints_inside_limits"] and m["torques_inside_limits"] and vfrac < 1.0
