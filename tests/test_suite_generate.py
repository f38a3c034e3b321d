"""The suite generator: deterministic, labelled consistently, valid scenario files."""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from wholearm.exceptions import ParameterError
from wholearm.scenario import load, resolve
from wholearm.suite import INDEX_COLUMNS, generate
from wholearm.suite.generator import (
    BEHAVIOURS,
    CAMERA_FAULTS,
    HOLD_START_S,
    R_MAX,
    R_MIN,
    RADIUS_M,
    SPEED_MPS,
    generate_one,
    label,
)
from wholearm.suite.oracle import nominal_run
from wholearm.suite.table import read_csv

SHORT = (4.0, 6.0)  # [s] short paths keep the tests quick


@pytest.fixture(scope="module")
def suite5(tmp_path_factory):
    """Five scenarios of seed 5, two worker processes."""
    out = tmp_path_factory.mktemp("suite") / "s5"
    rows = generate(out, seed=5, count=5, jobs=2, path_time_s=SHORT, progress=False)
    return out, rows


def test_same_seed_same_suite_whatever_the_jobs_and_count(suite5, tmp_path):
    out, rows = suite5
    again = generate(tmp_path / "s3", seed=5, count=3, jobs=1, path_time_s=SHORT,
                     progress=False)
    assert again == rows[:3]  # a smaller suite is a prefix of a larger one
    for r in again:
        name = f"{r['scenario']}.toml"
        assert (tmp_path / "s3" / name).read_text() == (out / name).read_text()
    assert read_csv(tmp_path / "s3" / "index.csv") == again
    assert not (out / "index.csv.partial").exists()


def test_index_columns_and_labels_are_consistent(suite5):
    out, rows = suite5
    assert read_csv(out / "index.csv") == rows
    assert list(rows[0]) == list(INDEX_COLUMNS)
    for r in rows:
        assert r["counted"] == (r["feasible"] and not r["trivial"])
        assert r["trivial"] == (r["nominal_min_clearance_m"] > 0)
        assert (r["oracle_min_clearance_m"] is not None
                and r["oracle_min_clearance_m"] >= 0.01) == r["feasible"]
        assert r["feasible"] == (r["oracle_blocked_at_s"] is None)
        assert r["path_kind"] in ("word", "rectangle", "curve")
        assert 1 <= r["n_obstacles"] <= 3
        kinds = r["motion_kinds"].split("+")
        assert len(kinds) == r["n_obstacles"] and set(kinds) <= set(BEHAVIOURS)
        assert r["camera_fault"] in ("none", *CAMERA_FAULTS)
        assert (r["camera_fault"] == "none") == (r["latency_s"] == r["dropout"]
                                                 == r["noise_px"] == 0.0)
        assert 0 <= r["latency_s"] <= 0.2 and 0 <= r["dropout"] <= 0.3
        assert r["max_obstacle_speed_mps"] <= SPEED_MPS[1] + 1e-9


def test_every_file_is_a_valid_scenario_of_the_drawn_ranges(suite5):
    out, rows = suite5
    for r in rows:
        path = out / f"{r['scenario']}.toml"
        assert path.read_text().startswith("# Generated: `wholearm suite generate --seed 5`")
        s = load(path)  # what `wholearm simulate` reads
        assert s["name"] == r["scenario"] and s["duration"] == r["duration_s"]
        assert s["controller"]["avoidance"] == "none"
        assert len(s["obstacle"]) == r["n_obstacles"]
        for o in s["obstacle"]:
            assert RADIUS_M[0] - 1e-9 <= o["radius"] <= RADIUS_M[1] + 1e-9
        q0 = np.array(s["robot"]["q0"])
        assert np.all(np.abs(q0) < 2.618)


def test_the_reference_stays_in_the_drawn_annulus(suite5):
    out, rows = suite5
    from wholearm.scenario import build

    for r in rows[:3]:
        _, ref = build(load(out / f"{r['scenario']}.toml")).reference()
        d = np.hypot(ref[:, 0], ref[:, 1])
        assert d.min() >= R_MIN - 2e-3 and d.max() <= R_MAX + 2e-3


def test_speed_plays_the_same_path_faster_and_re_aims_the_obstacles():
    a = generate_one(5, 1, 1.0, path_time_s=SHORT)
    b = generate_one(5, 1, 2.0, path_time_s=SHORT)
    assert b.row["speed_factor"] == 2.0
    assert b.row["path_speed"] == pytest.approx(2 * a.row["path_speed"], rel=1e-3)
    for k in ("path_kind", "path_detail", "n_obstacles", "motion_kinds", "target_links",
              "radii_m", "camera_fault", "obstacle_set", "obstacle_attempts"):
        assert a.row[k] == b.row[k], k
    ma, mb = a.scenario["master"], b.scenario["master"]
    assert ma["start"] == mb["start"] and a.scenario["robot"] == b.scenario["robot"]
    if "waypoints" in ma:
        wa, wb = np.array(ma["waypoints"]), np.array(mb["waypoints"])
        assert np.allclose(wa[:, 1:], wb[:, 1:])
        assert np.allclose((wb[:, 0] - HOLD_START_S), (wa[:, 0] - HOLD_START_S) / 2, atol=2e-3)
    else:
        assert ma["text"] == mb["text"] and ma["origin"] == mb["origin"]
        assert b.scenario["duration"] < a.scenario["duration"]


def test_labels_of_hand_made_scenarios():
    base = {"name": "t", "duration": 8.0, "robot": {"model": "planar3r", "armature": 1e-3},
            "master": {"waypoints": [[3.0, 0.0, -0.3], [6.0, 0.1, -0.3]],
                       "start": [0.0, -0.3]}}
    s = resolve(base)
    nom = nominal_run(s)
    # at rest, far from the arm and inside the camera's image (which ends at y = 0.11 m)
    far = label({**base, "obstacle": [{"radius": 0.02, "waypoints": [[0.0, 0.4, 0.05]]}]},
                nom)
    assert far.trivial and far.feasible and not far.counted
    assert far.nominal_min_clearance_m > 0.1
    k = int(np.searchsorted(nom.t, 5.0))
    x, y = (float(v) for v in nom.x_ref[k])
    wps = [[0.0, 0.4, 0.1], [4.0, 0.4, 0.1], [4.5, x, y]]
    on = label({**base, "obstacle": [{"radius": 0.02, "waypoints": wps}]}, nom)
    assert not on.trivial and not on.feasible and not on.counted
    assert on.nominal_min_clearance_m < 0 and math.isfinite(on.oracle_min_clearance_m)


def test_an_obstacle_the_camera_never_sees_whole_makes_the_scenario_infeasible():
    """A scenario whose obstacle is never wholly inside the camera's image cannot be built
    (wholearm.scenario.build refuses it), so the labels call it infeasible without the
    oracle, and the generator then draws the next obstacle set. Seed 4's scenario 132 kept
    such a set (a circle that leaves the image, the last of its attempts) and was counted,
    and `suite run` reported it as an error; it now keeps a set that builds."""
    from wholearm.exceptions import ScenarioError
    from wholearm.scenario import build

    base = {"name": "t", "duration": 8.0, "robot": {"model": "planar3r", "armature": 1e-3},
            "master": {"waypoints": [[3.0, 0.0, -0.3], [6.0, 0.1, -0.3]],
                       "start": [0.0, -0.3]}}
    nom = nominal_run(resolve(base))
    unseen = {**base, "obstacle": [{"radius": 0.02, "waypoints": [[0.0, 3.0, 3.0]]}]}
    with pytest.raises(ScenarioError, match="never wholly inside the camera's image"):
        build(resolve(unseen))
    lab = label(unseen, nom)
    assert not lab.feasible and not lab.counted and lab.trivial
    assert lab.oracle_reason.startswith("not run (camera: obstacle 1")
    assert math.isnan(lab.oracle_min_clearance_m) and lab.oracle_blocked_at_s is None
    g = generate_one(4, 132)
    assert g.row["obstacle_set"] != 1  # the set it kept before, never seen whole
    build(resolve(g.scenario))  # the kept set is seen: the scenario builds


def test_toml_writer_round_trips(suite5):
    out, rows = suite5
    g = generate_one(5, 0, 1.0, path_time_s=SHORT)
    assert tomllib.loads(g.toml()) == g.scenario
    assert (out / f"{g.name}.toml").read_text() == g.toml()


@pytest.mark.parametrize("kw", [{"seed": -1}, {"count": 0}, {"speed": 0.0}, {"jobs": 0},
                                {"path_time_s": (5.0, 2.0)}, {"seed": 1.5}])
def test_bad_arguments_are_refused(tmp_path, kw):
    args = {"seed": 1, "count": 1, **kw}
    with pytest.raises(ParameterError):
        generate(tmp_path / "x", **args)
    assert not (tmp_path / "x").exists()


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "wholearm.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def test_cli_generate_writes_the_suite_and_says_what_counts(tmp_path):
    r = _cli("suite", "generate", "--seed", 5, "--count", 2, "--out", tmp_path / "s",
             "--path-time", *SHORT, "--no-progress")
    assert r.returncode == 0, r.stderr
    rows = read_csv(tmp_path / "s" / "index.csv")
    counted = sum(x["counted"] for x in rows)
    assert r.stdout.startswith(f"2 scenarios in {tmp_path / 's'}: {counted} counted, ")


@pytest.mark.parametrize("args, needle", [
    (("--seed", "-1", "--count", "2"), "--seed"),
    (("--seed", "1", "--count", "0"), "--count"),
    (("--seed", "1", "--count", "2", "--speed", "nan"), "--speed"),
    (("--seed", "1", "--count", "2", "--jobs", "0"), "--jobs"),
    (("--seed", "1", "--count", "2", "--path-time", "5", "2"), "--path-time"),
    (("--seed", "1"), "--count"),
])
def test_cli_generate_bad_input_is_one_line(tmp_path, args, needle):
    r = _cli("suite", "generate", *args, "--out", tmp_path / "s")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wholearm: error: ") and needle in lines[0]
