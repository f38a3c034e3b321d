"""Shared fixtures."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.robot import load_robot


@pytest.fixture(scope="session")
def planar():
    """The paper's slave, Table I, with the scenario's armature and vertical gravity."""
    return load_robot("planar3r", armature=1e-3)


@pytest.fixture(scope="session")
def panda():
    """A spatial 7-DOF arm from example-robot-data."""
    return load_robot("erd:panda")


@pytest.fixture
def rng():
    """A seeded generator."""
    return np.random.default_rng(12345)
