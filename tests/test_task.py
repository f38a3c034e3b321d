"""The writing task: smooth in time, any text, pen-up moves."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.exceptions import ParameterError
from wholearm.task import text_strokes, waypoint_path, writing_path

DT = 0.002


def test_meca_path_starts_at_master_initial_position_and_is_c2():
    p = writing_path("meca", duration=60.0)
    t = np.arange(0, 60.0 + DT / 2, DT)
    X, V, A, down = p.sample(t)
    assert np.allclose(X[0], [0.25, -0.26, 0.0])
    assert np.allclose(X[: int(3.0 / DT)], X[0])  # held at the start
    # Continuity: finite differences of the sampled path agree with V and A, and the
    # sample-to-sample jumps of V and A are O(dt) (no step in velocity or acceleration).
    assert np.max(np.abs(np.diff(X, axis=0) / DT - 0.5 * (V[1:] + V[:-1]))) < 1e-3
    assert np.max(np.abs(np.diff(V, axis=0))) < 50 * DT * np.max(np.abs(A)) + 1e-9
    jerk = np.abs(np.diff(A, axis=0)) / DT
    assert np.percentile(jerk, 99.9) < 500.0
    assert np.max(np.linalg.norm(V, axis=1)) < 0.2  # a hand's writing speed [m/s]
    # Six pen-down strokes for "meca", pen-up moves lift off the board along z.
    starts = np.count_nonzero(np.diff(down.astype(int)) == 1)
    assert starts == len(text_strokes("meca")) == 6
    assert np.allclose(X[down, 2], 0.0) and X[~down, 2].max() > 0.005


def test_any_text_and_bounds():
    p = writing_path("Hello, World 42!", duration=30.0, origin=(0.0, -0.35), height=0.03)
    X, _, _, down = p.sample(np.arange(0, 30, DT))
    w = X[down]
    assert w[:, 1].min() >= -0.35 - 1e-6 and w[:, 1].max() <= -0.32 + 1e-6
    with pytest.raises(ParameterError):
        writing_path("   ")
    with pytest.raises(ParameterError, match="font"):
        writing_path("abc", font="nosuchfont")


def test_waypoints_are_reached_on_time():
    p = waypoint_path([[0, 0.25, -0.26], [2, 0.2, -0.3], [5, 0.1, -0.3]])
    X, V, _, _ = p.sample(np.array([0.0, 2.0, 5.0, 9.0]))
    assert np.allclose(X[:, :2], [[0.25, -0.26], [0.2, -0.3], [0.1, -0.3], [0.1, -0.3]])
    assert np.allclose(V, 0.0)
    with pytest.raises(ParameterError):
        waypoint_path([[1, 0, 0], [0.5, 0, 0]])
