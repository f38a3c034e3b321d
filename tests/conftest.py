"""Shared fixtures."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wholearm.robot import load_robot

REPO = Path(__file__).resolve().parent.parent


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


class Cli:
    """The installed ``wholearm`` command, run as a user runs it.

    It is the console script beside this interpreter (``python -m wholearm.cli`` where there
    is none), started in an empty folder outside the checkout: what it imports is the
    installed package, never the source tree by way of the current folder. Every path
    given to it must be absolute.
    """

    def __init__(self, cwd: Path):
        exe = Path(sys.executable).parent / "wholearm"
        self.cmd = [str(exe)] if exe.is_file() else [sys.executable, "-m", "wholearm.cli"]
        self.cwd = cwd
        assert REPO not in cwd.resolve().parents and cwd.resolve() != REPO

    def __call__(self, *args, timeout: float = 120) -> subprocess.CompletedProcess:
        """Run ``wholearm ARGS`` and wait; stdout and stderr are captured as text."""
        return subprocess.run([*self.cmd, *map(str, args)], capture_output=True, text=True,
                              timeout=timeout, cwd=self.cwd)

    def popen(self, *args) -> subprocess.Popen:
        """Start ``wholearm ARGS`` with piped stdout and stderr."""
        return subprocess.Popen([*self.cmd, *map(str, args)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, cwd=self.cwd)


def one_line_error(r: subprocess.CompletedProcess, *needles) -> str:
    """Assert exit code 2 and a single ``wholearm: error:`` line naming ``needles``."""
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wholearm: error: "), r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def terminated_line(p: subprocess.Popen) -> str:
    """Wait for ``p`` (sent SIGTERM); assert exit code 143 and a single
    ``wholearm: terminated (SIGTERM); ...`` line, and return it."""
    err = p.communicate(timeout=120)[1]
    assert p.returncode == 143, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wholearm: terminated (SIGTERM); "), err
    return lines[0]


@pytest.fixture(scope="session")
def cli(tmp_path_factory) -> Cli:
    """The installed command line, run from an empty folder outside the checkout."""
    return Cli(tmp_path_factory.mktemp("cwd"))


def one_obstacle_scenario(waypoints, camera: dict | None = None) -> dict:
    """A 1 s planar scenario (the master moving 2 cm) with one obstacle of radius 30 mm on
    ``waypoints`` ``[[t, x, y, z], ...]`` and the given ``[camera]`` table."""
    raw = {"duration": 1.0, "settle_s": 0.5,
           "master": {"waypoints": [[0.0, 0.1, -0.3], [1.0, 0.12, -0.3]]},
           "obstacle": [{"radius": 0.03, "waypoints": [list(w) for w in waypoints]}]}
    if camera is not None:
        raw["camera"] = dict(camera)
    return raw

