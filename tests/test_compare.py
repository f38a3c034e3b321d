"""``wholearm compare``: the rows are the suite runner's, the report is computed from them,
the step times are the run's, a second call resumes, bad input is one line."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from conftest import one_line_error

from wholearm.suite.compare import COMPARE_COLUMNS, parse_method, report, summary
from wholearm.suite.table import read_csv, write_csv

HERE = Path(__file__).parent / "scenarios"
METHODS = "none,null-space,gradient-flow:paper"


@pytest.fixture(scope="module")
def mini(tmp_path_factory):
    """A two-scenario suite made by hand: link1 and link3, 6 s each."""
    d = tmp_path_factory.mktemp("mini") / "suite"
    d.mkdir()
    rows = []
    for name, speed, fault in (("link1", 0.011, "none"), ("link3", 0.15, "noise")):
        text = (HERE / f"{name}.toml").read_text()
        raw = tomllib.loads(text)
        assert raw["duration"] == 60.0
        (d / f"{name}.toml").write_text(text.replace("duration = 60.0", "duration = 6.0"))
        rows.append({"scenario": name, "feasible": True, "trivial": False, "counted": True,
                     "max_obstacle_speed_mps": speed, "camera_fault": fault})
    write_csv(d / "index.csv", rows, list(rows[0]))
    return d


@pytest.fixture(scope="module")
def compared(cli, mini, tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "out"
    r = cli("compare", "--suite", mini, "--methods", METHODS, "--out", out, "--no-progress",
            timeout=300)
    assert r.returncode == 0, r.stderr
    return out, r


def test_rows_are_the_suite_runners_with_the_step_times(compared):
    out, r = compared
    rows = read_csv(out / "compare.csv")
    header = (out / "compare.csv").read_text().splitlines()[0].split(",")
    assert header == list(COMPARE_COLUMNS)
    assert [(x["method"], x["scenario"]) for x in rows] == [
        (m, s) for m in METHODS.split(",") for s in ("link1", "link3")]
    for m in METHODS.split(","):
        suite = read_csv(out / m.replace(":", "-") / "suite.csv")
        mine = [x for x in rows if x["method"] == m]
        for a, b in zip(mine, suite, strict=True):
            for c in ("min_clearance_m", "tracking_rms_m", "tracking_max_m", "success",
                      "saturated_fraction", "min_joint_margin_rad"):
                assert a[c] == b[c]
            steps = json.loads((out / m.replace(":", "-") / "runs" / a["scenario"]
                                / "step_time.json").read_text())
            assert steps["steps"] == 6 * 500  # every control step of the 6 s run but the first
            assert a["step_mean_us"] > 0 and a["step_p99_us"] > 0
            assert a["step_mean_us"] == steps["step_mean_us"]
    paper = [x for x in rows if x["method"] == "gradient-flow:paper"]
    assert paper and all(x["overrides"] == "controller.gradient_flow.preset=paper" for x in paper)


def test_report_counts_what_the_rows_hold(compared):
    import statistics

    out, r = compared
    rows = read_csv(out / "compare.csv")
    md = (out / "compare.md").read_text()
    for m in METHODS.split(","):
        mine = [x for x in rows if x["method"] == m]
        ok = sum(1 for x in mine if x["success"])
        s = summary(rows, m)
        assert s["success"] == ok and s["n"] == 2
        med = 1e3 * statistics.median(x["min_clearance_m"] for x in mine)
        worst = 1e3 * min(x["min_clearance_m"] for x in mine)
        line = next(ln for ln in md.splitlines() if ln.startswith(f"| {m} | ")
                    and " of 2 " in ln)
        assert f"{ok} of 2 ({100 * ok / 2:.1f} %)" in line
        assert f"| {med:.1f} / {worst:.1f} |" in line
        assert f"{m}: {ok} of 2 counted scenarios" in r.stdout
    # success by speed bin and by camera fault: one scenario in each
    assert "| method | 0-0.02 | 0.1-0.2 |" in md and "| method | noise | none |" in md
    assert report(rows, METHODS.split(","), "x", 60.0).count("\n| none |") == 4
    pytest.importorskip("matplotlib")
    for f in ("success_vs_obstacle_speed.png", "success_vs_camera_fault.png",
              "tracking_vs_clearance.png"):
        assert (out / f).stat().st_size > 1000


def test_a_second_call_reads_the_finished_runs(cli, mini, compared):
    out, _ = compared
    npz = out / "none" / "runs" / "link1" / "run.npz"
    before = npz.stat().st_mtime_ns
    first = read_csv(out / "compare.csv")
    r = cli("compare", "--suite", mini, "--methods", METHODS, "--out", out, "--no-progress")
    assert r.returncode == 0, r.stderr
    assert npz.stat().st_mtime_ns == before  # not run again
    assert read_csv(out / "compare.csv") == first  # step times read back from the folders


@pytest.mark.parametrize("methods, needles", [
    ("none,bogus", ("--methods", "bogus", "choices")),
    ("none,none", ("--methods", "repeated")),
    ("gradient-flow:fast", ("--methods", "preset", "recommended")),
    ("null-space:paper", ("--methods", "only gradient-flow")),
])
def test_bad_methods_are_one_line(cli, mini, tmp_path, methods, needles):
    r = cli("compare", "--suite", mini, "--methods", methods, "--out", tmp_path / "o")
    one_line_error(r, *needles)
    assert not (tmp_path / "o").exists()


def test_parse_method():
    assert parse_method("cbf-qp") == ("cbf-qp", [])
    assert parse_method("gradient-flow:gradient") == (
        "gradient-flow", ['controller.gradient_flow.preset="gradient"'])


def test_first_takes_the_first_counted_scenarios(cli, mini, compared, tmp_path):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(compared[0], out)  # the finished runs are read, not run again
    r = cli("compare", "--suite", mini, "--methods", "none", "--first", 1, "--out", out,
            "--no-progress")
    assert r.returncode == 0, r.stderr
    assert [x["scenario"] for x in read_csv(out / "compare.csv")] == ["link1"]
    one_line_error(cli("compare", "--suite", mini, "--first", 0, "--out", out), "--first")


def test_the_report_tables_are_well_formed_without_a_counted_row():
    md = report([], ["none", "null-space"], "empty", 0.0)
    tables = [b for b in md.split("\n\n") if b.startswith("|")]
    assert len(tables) == 4
    for t in tables:
        cells = [line.count("|") for line in t.splitlines()]
        assert len(set(cells)) == 1, t  # header, separator and rows: as many cells each
