"""The master (22) and the workspace map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wholearm.exceptions import ParameterError
from wholearm.mapping import WorkspaceMap
from wholearm.master import ParallelMaster3


def test_stated_initial_position_with_consistent_form():
    m = ParallelMaster3()
    assert np.allclose(m.dk(m.q0), [0.25, -0.26, 0.0], atol=1e-15)


def test_printed_form_contradicts_the_text():
    m = ParallelMaster3(form="printed")
    assert np.allclose(m.dk(m.q0), [0.0, -0.01, 0.0], atol=1e-15)


@pytest.mark.parametrize("form", ["consistent", "printed"])
def test_ik_round_trip(form, rng):
    m = ParallelMaster3(form=form)
    q = m.q0.copy()
    for _ in range(50):
        x = m.dk(q + rng.normal(0, 0.05, 3))
        q = m.ik(x, q)
        assert np.max(np.abs(m.dk(q) - x)) < 1e-9


def test_ik_branch_is_continuous_along_a_path():
    m = ParallelMaster3()
    t = np.linspace(0, 1, 200)
    X = np.column_stack([0.25 - 0.2 * t, -0.26 - 0.05 * np.sin(6 * t), 0.01 * t])
    Q = m.joint_samples(X)
    assert np.max(np.abs(np.diff(Q, axis=0))) < 0.05
    assert np.allclose([m.dk(q) for q in Q], X, atol=1e-12)


def test_unreachable_and_bad_parameters():
    m = ParallelMaster3()
    with pytest.raises(ParameterError, match="cannot reach"):
        m.ik(np.array([0.6, 0.0, 0.0]), m.q0)
    with pytest.raises(ParameterError):
        ParallelMaster3(l2=-1)
    with pytest.raises(ParameterError, match="consistent, printed") as err:
        ParallelMaster3(form="other")
    assert err.value.parameter == "form"  # the library names its parameter, not a TOML key


def test_workspace_map():
    ident = WorkspaceMap()
    assert np.allclose(ident(np.array([0.25, -0.26, 0.01])), [0.25, -0.26])
    mp = WorkspaceMap(scale=0.5, rotation=math.pi / 2, offset=(0.1, 0.0))
    assert np.allclose(mp(np.array([0.2, 0.0, 0.0])), [0.1, 0.1])
    X = np.random.default_rng(0).normal(size=(5, 3))
    assert mp(X).shape == (5, 2)
    with pytest.raises(ParameterError):
        WorkspaceMap(scale=0.0)
    with pytest.raises(ParameterError):
        WorkspaceMap(offset=(0.0,))


def test_the_master_and_the_map_refuse_wrong_sizes():
    """master.dk(np.zeros(5)) raised 'too many values to unpack'; the map silently took the
    first coordinates of a 5-vector."""
    with pytest.raises(ParameterError, match=r"qm must have shape \(3,\)"):
        ParallelMaster3().dk(np.zeros(5))
    wm = WorkspaceMap((0, 1), 1.0, 0.0, (0.0, 0.0))
    for bad in (np.zeros(5), np.zeros((4, 2)), "abc"):
        with pytest.raises(ParameterError, match="master positions"):
            wm(bad)
    assert wm(np.zeros((4, 3))).shape == (4, 2) and wm([0.1, 0.2, 0.3]).shape == (2,)
