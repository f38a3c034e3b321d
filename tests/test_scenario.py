"""Scenario files: the schema, defaults, and bad input refused before the run."""

from __future__ import annotations

import subprocess
import sys
import tomllib

import pytest

from wholearm.exceptions import ScenarioError
from wholearm.paper import paper_scenario
from wholearm.scenario import build, defaults, load, resolve


def test_issue_example_is_accepted(tmp_path):
    text = """
name = "paper-meca"
duration = 60.0
[robot]
model = "planar3r"
gravity = [0.0, -9.81, 0.0]
[master]
text = "meca"
[mapping]
scale = 1.0
offset = [0.0, 0.0]
[[obstacle]]
radius = 0.02
waypoints = [[0.0, -0.25, -0.24], [20.0, -0.02, -0.24]]
[camera]
rate_hz = 10.0
latency_s = 0.0
noise_px = 0.0
dropout = 0.0
[controller]
rate_hz = 500.0
kp = 1000.0
kd = 60.0
ki = 50.0
avoidance = "none"
"""
    p = tmp_path / "s.toml"
    p.write_text(text)
    sc = load(p)
    assert sc["controller"]["kp"] == 1000.0 and sc["obstacle"][0]["radius"] == 0.02
    sim = build(sc)
    assert sim.steps == 30001


def test_defaults_round_trip_through_toml():
    import tomli_w

    sc = resolve(paper_scenario())
    again = resolve(tomllib.loads(tomli_w.dumps(sc)))
    assert again == sc
    assert defaults()["controller"]["kp"] == 1000.0


BAD = [
    ({"duration": "long"}, "duration", "expected a number"),
    ({"robot": {"modle": "planar3r"}}, "robot.modle", "valid keys"),
    ({"obstacle": [{"radius": -0.02, "waypoints": [[0, 0, 0]]}]}, "obstacle[0].radius",
     "positive"),
    ({"camera": {"rate_hz": -10.0}}, "camera.rate_hz", "positive"),
    ({"controller": {"rate_hz": 0.0}}, "controller.rate_hz", "positive"),
    ({"controller": {"avoidance": "magic"}}, "controller.avoidance", "choices"),
    ({"controller": {"kp": float("inf")}}, "controller.kp", "finite"),
    ({"robot": {"gravity": [0.0, float("nan"), 0.0]}}, "robot.gravity[1]", "finite"),
    ({"master": {"dk": "wrong"}}, "master.dk", "consistent, printed"),
    ({"obstacle": [{"radius": 0.02}]}, "obstacle[0]", "exactly one motion"),
    ({"bogus": 1}, "bogus", "valid keys"),
    ({"settle_s": 100.0}, "settle_s", "shorter"),
]


@pytest.mark.parametrize(("raw", "key", "text"), BAD)
def test_bad_values_name_the_key(raw, key, text):
    with pytest.raises(ScenarioError) as err:
        resolve(raw)
    assert err.value.key == key
    assert text in str(err.value)


def test_unknown_robot_and_frame_and_unreachable_text():
    with pytest.raises(ScenarioError, match="choices: planar3r"):
        build(resolve({"robot": {"model": "r2d2"}}))
    with pytest.raises(ScenarioError, match="link3_end"):
        build(resolve({"robot": {"tip_frame": "nope"}}))
    with pytest.raises(ScenarioError, match="reach") as err:
        build(resolve({"master": {"origin": [0.3, -0.3], "height": 0.05}}))
    assert err.value.key == "master.origin"


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "wholearm.cli", *args], capture_output=True,
                          text=True)


@pytest.mark.parametrize(
    "text",
    [
        '[robot]\nmodel = 3\n',
        '[[obstacle]]\nradius = -1.0\nwaypoints = [[0.0, 0.0, 0.0]]\n',
        '[camera]\nrate_hz = nan\n',
        '[master]\norigin = [0.4, -0.1]\n',
        'name = "unterminated\n',
        '[robot]\nmodel = "planar3r"\ntip_frame = "hand"\n',
    ],
)
def test_cli_refuses_bad_scenarios_with_one_line_and_exit_2(tmp_path, text):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    r = run_cli("simulate", str(p), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wholearm: error:"), r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


def test_cli_missing_file():
    r = run_cli("simulate", "/nonexistent.toml", "--out", "/tmp/x")
    assert r.returncode == 2 and "not found" in r.stderr
