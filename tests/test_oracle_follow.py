"""benchmarks/oracle_follow.py: the preset's flow driven by a plan made with the true
future. On an obstacle that sets off at 0.4 m/s across link 1 (which the causal oracle
says no controller that waits for it to move can clear) the plan keeps clear of it within
the speed bound (2 rad/s: at 1.5 rad/s the task later carries the arm within 3 mm of where
the obstacle stopped, whatever the path), and the preset's drive carries the arm along it
without a collision."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from wholearm.planar import PlanarArm
from wholearm.robot import load_robot
from wholearm.scenario import resolve
from wholearm.suite.oracle import nominal_run

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def follow():
    spec = importlib.util.spec_from_file_location("oracle_follow",
                                                  ROOT / "benchmarks" / "oracle_follow.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _dash():
    """The causal oracle's test scenario (tests/test_self_motion_planner.py)."""
    base = {"name": "dash", "duration": 12.0,
            "robot": {"model": "planar3r", "armature": 1e-3}, "master": {"text": "meca"}}
    nom = nominal_run(resolve({**base, "obstacle": []}))
    arm = PlanarArm.from_robot(load_robot("planar3r"))
    o = arm.joint_origins(nom.q[int(np.searchsorted(nom.t, 8.0))])
    mid = 0.5 * (o[1] + o[2])
    speed, dist = 0.4, 0.30
    t0 = 8.0 - dist / speed
    return {**base, "obstacle": [{"radius": 0.02, "start": [float(mid[0]),
                                                            float(mid[1] - dist)],
                                  "velocity": [0.0, speed], "t0": t0,
                                  "t1": t0 + (dist - 0.03) / speed}]}


def test_the_offline_plan_reaches_the_reference_within_the_bound_and_keeps_clear(follow):
    s = resolve(_dash())
    t, path, clear, nom = follow.offline_plan(s, speed=2.0)
    assert len(t) == len(path) == len(clear) and t[0] == pytest.approx(s["settle_s"])
    arm = PlanarArm.from_robot(load_robot("planar3r"))
    k = np.clip(np.searchsorted(nom.t, t - 1e-9), 0, len(nom.t) - 1)
    assert np.abs(arm.joint_origins(path)[:, -1] - nom.x_ref[k]).max() < 1e-9
    d = np.diff(path, axis=0)
    d -= 2 * math.pi * np.rint(d / (2 * math.pi))
    assert np.abs(d).max() <= 2.0 * (t[1] - t[0]) + 1e-9  # the joint speed bound
    assert clear.min() > 0.05
    assert follow.offline_plan(s, speed=1.5)[2].min() < 0.0


def test_the_preset_drive_carries_the_arm_along_a_perfect_choice(follow, tmp_path):
    """Without collision; the drive at 1.5 rad/s behind a 2 rad/s path costs a tracking
    burst (27 mm, over the 15 mm a success allows): the speed the oracle grants is more
    than the preset's execution gives without leaving the task."""
    path = tmp_path / "dash.toml"
    path.write_text(tomli_w.dumps(_dash()))
    row = follow.one((str(path), 2.0, 0.5, 0.0, False))
    assert row["min_clearance_mm"] > 40.0 and row["failure"] != "collision", row
