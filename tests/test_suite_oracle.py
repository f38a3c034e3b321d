"""The planar geometry and the feasibility oracle.

The geometry is exact against Pinocchio and coal; the oracle is right on hand-made feasible
and infeasible scenarios.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wholearm.distance import WholeArmDistance
from wholearm.exceptions import ModelError, ParameterError
from wholearm.scenario import load, resolve
from wholearm.planar import PlanarArm
from wholearm.suite.oracle import OracleOptions, check, feasibility, nominal_run

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def arm(planar):
    return PlanarArm.from_robot(planar)


def test_forward_kinematics_match_pinocchio(planar, arm, rng):
    for q in rng.uniform(-2.6, 2.6, (50, 3)):
        assert np.allclose(arm.joint_origins(q), planar.link_points(q)[:, :2], atol=1e-12)


def test_clearance_matches_coal_outside_and_inside(planar, arm, rng):
    cm = WholeArmDistance(planar)
    for q in rng.uniform(-2.6, 2.6, (60, 3)):
        link = int(rng.integers(3))
        near = np.r_[arm.link_point(q, link, rng.uniform()) + rng.normal(0, 0.015, 2), 0.0]
        far = np.r_[rng.uniform(-0.45, 0.45, 2), rng.uniform(-0.01, 0.01)]
        for c in (near, far):  # near: often inside a box (penetration depths compared)
            r = rng.uniform(0.01, 0.035)
            got = arm.clearance(q, c[None], np.array([r]))[0]
            want = cm.query(c[None], np.array([r]), q=q, gradient=False).clearance[0]
            assert np.allclose(got, want, atol=1e-12)


def test_self_motion_reaches_the_reference_on_both_elbows(arm):
    x = np.array([[0.1, -0.3], [-0.2, -0.15], [0.0, -0.44]])
    phi = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    q, reached = arm.self_motion(x, phi)
    assert q.shape == (3, 2, 360, 3) and reached.any(axis=(1, 2)).all()
    tip = arm.joint_origins(q)[..., 3, :]
    assert np.abs(tip - x[:, None, None, :])[reached].max() < 1e-12
    th = arm.angles(q)[..., 2]  # the last link's absolute angle is phi
    assert np.allclose(np.angle(np.exp(1j * (th - phi)))[reached], 0.0, atol=1e-12)
    e = arm.elbow(q)
    assert np.all(e[:, 0][reached[:, 0]] >= -1e-12) and np.all(e[:, 1][reached[:, 1]] <= 1e-12)


def test_a_robot_that_is_not_planar_3r_is_refused(panda):
    with pytest.raises(ModelError, match="planar 3R"):
        PlanarArm.from_robot(panda)


@pytest.mark.parametrize("kw", [{"n_phi": 4}, {"rate_hz": 0.0}, {"max_joint_speed": -1.0},
                                {"clearance_m": float("nan")}])
def test_bad_oracle_options_are_refused(kw):
    with pytest.raises(ParameterError):
        OracleOptions(**kw)


def _meca(duration: float, obstacles: list) -> dict:
    return {"name": "t", "duration": duration, "robot": {"model": "planar3r", "armature": 1e-3},
            "master": {"text": "meca"}, "obstacle": obstacles}


@pytest.fixture(scope="module")
def meca20():
    """The paper's task in 20 s, PID-only."""
    return nominal_run(resolve(_meca(20.0, [])))


def test_an_obstacle_parked_on_the_tips_path_is_infeasible(meca20):
    k = int(np.searchsorted(meca20.t, 12.0))
    x, y = (float(v) for v in meca20.x_ref[k])
    sc = _meca(20.0, [{"radius": 0.015,
                       "waypoints": [[0.0, -0.45, -0.05], [6.0, -0.45, -0.05], [9.0, x, y]]}])
    f = check(sc, meca20)
    assert not f.feasible
    assert f.blocked_at_s is not None and f.blocked_at_s <= 12.0 + 0.05
    assert f.min_clearance_m < 0.01 and "blocked" in f.reason


def test_an_obstacle_sweeping_between_base_and_tip_is_infeasible_from_any_start(meca20):
    # A line between the base (y = 0) and the word (y ~ -0.3) crossed end to end: every
    # posture path is cut, whatever the start.
    sc = _meca(20.0, [{"radius": 0.015, "start": [-0.45, -0.1], "velocity": [0.06, 0.0],
                       "t0": 3.0}])
    for start in ("nominal", "any"):
        f = check(sc, meca20, start=start)
        assert not f.feasible and f.blocked_at_s > 3.0, (start, f.reason)


def test_an_obstacle_at_the_start_posture_before_settling_is_infeasible(planar, meca20):
    # It passes through the elbow of the start posture at 0.5 s and is far away by settling
    # (2 s), so the search from settling alone would call the scenario feasible; the arm,
    # at rest at its start until the avoidance begins, is struck.
    arm = PlanarArm.from_robot(planar)
    k = int(np.searchsorted(meca20.t, 0.5))
    elbow = arm.joint_origins(meca20.q[k])[2]
    v = np.array([0.0, 0.4])  # [m/s] gone 0.6 m by settling
    start = (elbow - 0.5 * v).tolist()
    sc = _meca(20.0, [{"radius": 0.015, "start": start, "velocity": v.tolist(), "t0": 0.0}])
    f = check(sc, meca20)
    assert not f.feasible and "before settling" in f.reason, f.reason
    assert f.blocked_at_s <= 0.5 + 1e-9 and f.min_clearance_m < 0.01
    assert check(sc, meca20, start="causal").feasible is False
    # Sent one metre to the side it never comes near the start, and the search decides.
    far = _meca(20.0, [{"radius": 0.015, "start": [start[0] + 1.0, start[1]],
                        "velocity": v.tolist(), "t0": 0.0}])
    assert "before settling" not in check(far, meca20).reason


@pytest.mark.parametrize("path", ["tests/scenarios/stop.toml",
                                  "wholearm/scenarios/paper-meca.toml"])
def test_the_repos_stop_and_paper_scenarios_are_feasible(planar, path):
    sc = resolve({**load(ROOT / path), "duration": 25.0})  # the obstacles are in place by then
    nom = nominal_run(sc)
    o = OracleOptions()
    f = check(sc, nom, o)
    assert f.feasible and f.min_clearance_m >= 0.01, f.reason
    # The path found is one: the reference reached, limits, speed bound, clearance (coal).
    arm = PlanarArm.from_robot(planar)
    k = np.clip(np.searchsorted(nom.t, f.t - 1e-9), 0, len(nom.t) - 1)
    assert np.abs(arm.joint_origins(f.q)[:, 3] - nom.x_ref[k]).max() < 1e-9
    assert np.all(np.abs(f.q) < o.q_star)
    assert np.abs(np.diff(f.q, axis=0)).max() <= o.max_joint_speed / o.rate_hz + 1e-12
    step = o.max_joint_speed / o.rate_hz
    assert f.start_offset_rad < 0.01  # the posture at settling is admissible here
    assert np.abs(f.q[0] - nom.q_at(sc["settle_s"])).max() <= f.start_offset_rad + step
    from wholearm.scenario import build_obstacles

    obs = build_obstacles(sc)
    cm = WholeArmDistance(planar)
    for i in range(0, len(f.t), 25):
        c = min(cm.query(ob.position(f.t[i])[None], np.array([ob.radius]), q=f.q[i],
                         gradient=False).min for ob in obs)
        assert c >= 0.01 - 1e-9 and c == pytest.approx(f.clearance[i], abs=1e-9)
    # Starting anywhere can only do better.
    assert check(sc, nom, o, start="any").min_clearance_m >= f.min_clearance_m - 1e-12


def test_the_search_itself_on_a_synthetic_corridor(arm):
    # Tip fixed; an obstacle that parks on the start posture's elbow: the arm must move
    # away in time, which a low speed bound forbids.
    x = np.tile([[0.05, -0.3]], (51, 1))
    t = np.linspace(0.0, 2.0, 51)
    q0 = arm.self_motion(x[:1], np.array([0.3]))[0][0, 0, 0]
    elbow = arm.joint_origins(q0)[2]
    c = np.tile(np.r_[elbow, 0.0], (51, 1, 1))
    c[:25] = [0.6, 0.6, 0.0]  # away, then there from t = 1 s
    fast = feasibility(arm, t, x, c, np.array([0.02]), q0, OracleOptions(max_joint_speed=3.0))
    slow = feasibility(arm, t, x, c, np.array([0.02]), q0, OracleOptions(max_joint_speed=0.05))
    assert fast.feasible and not slow.feasible
    assert slow.blocked_at_s == pytest.approx(1.0, abs=0.05)
