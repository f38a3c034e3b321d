"""The suite runner and the failure classification.

Run folders, suite.csv and suite.md, re-runs, bad input and Ctrl-C through the command line;
the classes of a collision on synthetic runs.
"""

from __future__ import annotations

import os
import re
import signal
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import one_line_error, terminated_line

from wholearm.exceptions import ScenarioError, SuiteError
from wholearm.suite import SUITE_COLUMNS, generate, run
from wholearm.suite.report import classify, collision_class, collision_features, verdict
from wholearm.suite.runner import parse_overrides
from wholearm.suite.table import read_csv

REQUIRED = ("scenario", "method", "feasible", "trivial", "collided", "min_clearance_m",
            "tracking_rms_m", "tracking_max_m", "min_joint_margin_rad",
            "torques_inside_limits", "success", "failure")






@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Three short scenarios (paths of 3-4 s, runs of about 8 s)."""
    d = tmp_path_factory.mktemp("tiny") / "suite"
    rows = generate(d, seed=11, count=3, path_time_s=(3.0, 4.0), progress=False)
    return d, rows


@pytest.fixture(scope="module")
def none_run(cli, tiny, tmp_path_factory):
    """``suite run --method none --all --jobs 2`` on the tiny suite."""
    d, _ = tiny
    out = tmp_path_factory.mktemp("none") / "out"
    r = cli("suite", "run", d, "--method", "none", "--all", "--jobs", 2, "--out", out,
                "--no-progress")
    assert r.returncode == 0, r.stderr
    return out, r


def _copy_suite(tiny, dest):
    """A copy of the tiny suite's scenario files and index.csv in ``dest``."""
    import shutil

    shutil.copytree(tiny[0], dest)
    return dest


def test_run_writes_folders_csv_and_md(tiny, none_run):
    d, index = tiny
    out, r = none_run
    rows = read_csv(out / "suite.csv")
    assert [x["scenario"] for x in rows] == [x["scenario"] for x in index]
    header = (out / "suite.csv").read_text().splitlines()[0].split(",")
    assert header == list(SUITE_COLUMNS) and set(REQUIRED) <= set(header)
    for x, i in zip(rows, index, strict=True):
        assert (out / "runs" / x["scenario"] / "metrics.json").is_file()
        assert x["method"] == "none" and x["completed"]
        for k in ("feasible", "trivial", "counted", "path_kind", "n_obstacles", "camera_fault"):
            assert x[k] == i[k], k
        # Without avoidance a non-trivial scenario collides: stuck, since tau_o is zero.
        assert x["collided"] == (not i["trivial"])
        if x["collided"]:
            assert not x["success"] and x["failure"] == "collision"
            assert x["collision_class"] == "stuck" and x["pre_drive"] == 0.0
    md = (out / "suite.md").read_text()
    counted = [x for x in rows if x["counted"]]
    ok = sum(x["success"] for x in counted)
    assert f"**Success: {ok} of {len(counted)} counted scenarios" in md
    n_coll = sum(1 for x in counted if x["failure"] == "collision")
    assert f"| collision | {n_coll} |" in md and f"| - stuck | {n_coll} |" in md
    assert "| tracking burst |" in md and "| joint limit |" in md and "| error |" in md
    assert "## Rules" in md and "*unstable*" in md
    assert r.stdout.startswith(f"success: {ok} of {len(counted)} counted scenarios")


def test_a_second_run_reads_the_complete_folders(cli, tiny, none_run):
    d, _ = tiny
    out, _ = none_run
    before = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/run.npz")}
    t0 = time.perf_counter()
    r = cli("suite", "run", d, "--method", "none", "--all", "--out", out, "--no-progress")
    assert r.returncode == 0, r.stderr
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert "3 of them read from earlier complete runs" in (out / "suite.md").read_text()
    assert time.perf_counter() - t0 < 60


def test_another_method_into_the_same_out_is_refused(cli, tiny, none_run):
    d, _ = tiny
    out, _ = none_run
    one_line_error(cli("suite", "run", d, "--method", "potential-field", "--all",
                           "--out", out), "another configuration", "--force")


def test_overrides_reach_every_run_and_the_rows(tiny, tmp_path):
    d, index = tiny
    name = index[0]["scenario"]
    rows = run(d, tmp_path / "gf", method="gradient-flow", include_all=True, jobs=1,
               overrides=["controller.gradient_flow.preset=paper",
                          "controller.gradient_flow.gamma=5", "duration=3.0"],
               progress=False)
    assert rows == read_csv(tmp_path / "gf" / "suite.csv")
    sc = tomllib.loads((tmp_path / "gf" / "runs" / name / "scenario.toml").read_text())
    gf = sc["controller"]["gradient_flow"]
    assert gf["preset"] == "paper" and gf["gamma"] == 5.0 and sc["duration"] == 3.0
    assert rows[0]["overrides"] == ("controller.gradient_flow.preset=paper;"
                                    "controller.gradient_flow.gamma=5;duration=3.0")
    assert all(x["method"] == "gradient-flow" for x in rows)


def test_by_default_only_counted_scenarios_run(tiny, tmp_path):
    d, index = tiny
    rows = run(d, tmp_path / "c", method="none", overrides={"duration": 2.5}, progress=False)
    assert [x["scenario"] for x in rows] == [x["scenario"] for x in index if x["counted"]]


@pytest.mark.parametrize("args, needles", [
    (("--set", "controller.gradient_flow.gamm=5"), ("controller.gradient_flow.gamm",
                                                     "unknown key", "valid keys")),
    (("--set", "gamma"), ("--set", "key=value")),
    (("--set", "controller.gradient_flow.gamma=[1"), ("controller.gradient_flow.gamma",)),
    (("--set", "controller.avoidance=none"), ("--method",)),
    (("--set", "obstacle.radius=0.1"), ("obstacle",)),
])
def test_bad_set_is_one_line_and_runs_nothing(cli, tiny, tmp_path, args, needles):
    d, _ = tiny
    r = cli("suite", "run", d, "--method", "gradient-flow", "--all", "--out",
                tmp_path / "o", *args)
    one_line_error(r, *needles)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("value, needles", [
    ("controller.kp=[1,2,3,4]", ("controller.kp", "2 values (one per task axis)", "got 4")),
    ('robot.model="nosuch"', ("robot.model: unknown robot 'nosuch'",)),
    ('robot.tip_frame="bogus"', ("robot.tip_frame: unknown frame 'bogus'",)),
    ("robot.q0=[0.1,0.2]", ("robot.q0", "3 values (one per joint)", "got 2")),
])
def test_a_set_that_only_the_build_refuses_is_one_line_and_runs_nothing(cli, tiny, tmp_path,
                                                                        value, needles):
    d, index = tiny
    first = next(r["scenario"] for r in index if r["counted"])
    r = cli("suite", "run", d, "--method", "none", "--set", value, "--jobs", 1, "--out",
            tmp_path / "o", "--no-progress")
    one_line_error(r, f"scenario {first}", *needles)
    assert not (tmp_path / "o").exists()


def test_a_suite_file_that_does_not_build_is_one_line_and_runs_nothing(cli, tiny, tmp_path):
    d = _copy_suite(tiny, tmp_path / "suite")
    first = next(r["scenario"] for r in tiny[1] if r["counted"])
    f = d / f"{first}.toml"
    f.write_text(f.read_text().replace('model = "planar3r"', 'model = "nosuch"'))
    for args in (("suite", "run", d, "--method", "none"),
                 ("compare", "--suite", d, "--methods", "none,gradient-flow:paper")):
        one_line_error(cli(*args, "--out", tmp_path / "o", "--no-progress"),
                       f"scenario {first}", "unknown robot 'nosuch'")
        assert not (tmp_path / "o").exists()


def test_bad_method_and_folders_are_one_line(cli, tiny, tmp_path):
    d, _ = tiny
    one_line_error(cli("suite", "run", d, "--method", "nope", "--out", tmp_path / "o"),
                   "controller.avoidance", "gradient-flow", "potential-field")
    one_line_error(cli("suite", "run", tmp_path, "--method", "none", "--out",
                           tmp_path / "o"), "not a suite folder", "index.csv")
    one_line_error(cli("suite", "run", d, "--method", "none", "--jobs", "0", "--out",
                           tmp_path / "o"), "--jobs")
    (tmp_path / "file").write_text("")
    one_line_error(cli("suite", "run", d, "--method", "none", "--out", tmp_path / "file"),
                   "existing file")


def test_python_api_errors():
    with pytest.raises(ScenarioError, match="key=value"):
        parse_overrides(["x"])
    assert parse_overrides(["a.b=5", "c=paper", "d=[1, 2]", "e=true"]) == {
        "a.b": 5, "c": "paper", "d": [1, 2], "e": True}
    with pytest.raises(SuiteError, match="not found"):
        run("/nonexistent/suite", "/tmp/never", method="none")


@pytest.mark.parametrize("text, needles", [
    ("", ("lacks the columns scenario, feasible, trivial, counted", "the file is empty")),
    ("garbage, ,\"unterminated\n", ("lacks the columns scenario, feasible, trivial, counted",)),
    ("a,b\n", ("lacks the columns scenario, feasible, trivial, counted",)),
    (None, ("lists no scenario",)),  # the generator's header and no row
])
def test_an_index_without_scenario_rows_is_one_line(cli, tiny, tmp_path, text, needles):
    d = _copy_suite(tiny, tmp_path / "suite")
    header = (d / "index.csv").read_text().splitlines()[0] + "\n"
    (d / "index.csv").write_text(header if text is None else text)
    for args in (("suite", "run", d, "--method", "none", "--all"),
                 ("compare", "--suite", d, "--methods", "none")):
        one_line_error(cli(*args, "--out", tmp_path / "o"), "index.csv", *needles)
        assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("column, value", [("feasible", "maybe"), ("counted", "yes"),
                                           ("trivial", "1"), ("counted", "")])
def test_an_index_label_that_is_not_a_boolean_is_one_line(cli, tiny, tmp_path, column, value):
    from wholearm.suite.table import write_csv

    d = _copy_suite(tiny, tmp_path / "suite")
    rows = read_csv(d / "index.csv")
    columns = (d / "index.csv").read_text().splitlines()[0].split(",")
    rows[-1][column] = value
    write_csv(d / "index.csv", rows, columns)
    name = rows[-1]["scenario"]
    for args in (("suite", "run", d, "--method", "none", "--all"),
                 ("compare", "--suite", d, "--methods", "none")):
        one_line_error(cli(*args, "--out", tmp_path / "o"),
                       f"row {len(rows)} (scenario {name})", f"{column} must be true or false",
                       f"got '{value}'")
        assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("change", [lambda r: r[:-1], lambda r: [*r, "extra"]],
                         ids=["missing field", "extra field"])
def test_an_index_row_of_the_wrong_length_is_one_line(cli, tiny, tmp_path, change):
    """A row of fewer or more fields than the header (a hand-edited index.csv) is one
    line naming the file and the row, for ``suite run``, ``compare`` and read_index."""
    import csv

    from wholearm.suite.runner import read_index

    d = _copy_suite(tiny, tmp_path / "suite")
    with open(d / "index.csv", newline="") as f:
        header, *rows = list(csv.reader(f))
    rows[1] = change(rows[1])
    with open(d / "index.csv", "w", newline="") as f:
        csv.writer(f).writerows([header, *rows])
    n = f"{len(rows[1])} fields where the header has {len(header)}"
    with pytest.raises(SuiteError, match=f"index.csv, row 2 \\(line 3\\): {n}"):
        read_index(d)
    for args in (("suite", "run", d, "--method", "none", "--all"),
                 ("compare", "--suite", d, "--methods", "none")):
        one_line_error(cli(*args, "--out", tmp_path / "o"), f"{d / 'index.csv'}, row 2", n)
        assert not (tmp_path / "o").exists()


def test_a_suite_file_that_does_not_resolve_names_the_scenario(cli, tiny, tmp_path):
    """A scenario file whose value is refused by resolve (not only by the build) is named
    in the line, as a build's error is: ``scenario NAME: key: ...``."""
    d = _copy_suite(tiny, tmp_path / "suite")
    first = next(r["scenario"] for r in tiny[1] if r["counted"])
    last = tiny[1][-1]["scenario"]
    for name in (first, last):
        f = d / f"{name}.toml"
        f.write_text(re.sub(r"(?m)^duration = .*$", "duration = 'abc'", f.read_text()))
    needles = ("duration: expected a number, got 'abc'",)
    for args in (("suite", "run", d, "--method", "none"),
                 ("compare", "--suite", d, "--methods", "none,gradient-flow:paper")):
        one_line_error(cli(*args, "--out", tmp_path / "o", "--no-progress"),
                       f"scenario {first}: duration", *needles)
        assert not (tmp_path / "o").exists()
    (d / f"{first}.toml").write_text((tiny[0] / f"{first}.toml").read_text())
    one_line_error(cli("suite", "run", d, "--method", "none", "--all", "--out",  # not the first
                       tmp_path / "o", "--no-progress"), f"scenario {last}: duration", *needles)
    with pytest.raises(ScenarioError) as e:
        run(d, tmp_path / "o", method="none", include_all=True, progress=False)
    assert e.value.key == "duration" and str(e.value).startswith(f"scenario {last}: duration")
    assert not (tmp_path / "o").exists()


def test_a_suite_where_no_scenario_counts_is_refused_unless_all(tiny, tmp_path):
    from wholearm.suite.table import write_csv

    d = _copy_suite(tiny, tmp_path / "suite")
    rows = read_csv(d / "index.csv")
    columns = (d / "index.csv").read_text().splitlines()[0].split(",")
    write_csv(d / "index.csv", [{**r, "counted": False} for r in rows], columns)
    with pytest.raises(SuiteError, match="nothing to run.*--all"):
        run(d, tmp_path / "o", method="none", progress=False)
    assert not (tmp_path / "o").exists()


def _started_run(cli, d, out):
    """``suite run --jobs 2`` on suite d, once its first run folder is complete."""
    p = cli.popen("suite", "run", d, "--method", "gradient-flow", "--all", "--jobs", 2,
                  "--out", out, "--no-progress")
    t0 = time.time()
    while time.time() - t0 < 120 and not list((out / "runs").glob("*/metrics.json")):
        time.sleep(0.1)
    return p


def test_ctrl_c_keeps_the_finished_rows_and_a_rerun_completes(cli, tiny, tmp_path):
    d, index = tiny
    out = tmp_path / "out"
    p = _started_run(cli, d, out)
    os.kill(p.pid, signal.SIGINT)  # the parent only: it stops its workers itself
    err = p.communicate(timeout=120)[1]
    assert p.returncode == 130, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wholearm: interrupted; "), err
    rows = read_csv(out / "suite.csv")
    assert f"{len(rows)} of {len(index)} scenarios finished" in lines[0]
    assert all(x["completed"] for x in rows)
    assert "this table is partial" in (out / "suite.md").read_text()
    r = cli("suite", "run", d, "--method", "gradient-flow", "--all", "--jobs", 2,
                "--out", out, "--no-progress")
    assert r.returncode == 0, r.stderr
    again = read_csv(out / "suite.csv")
    assert len(again) == len(index)
    # every finished row is read back; the count may exceed it only by a run whose folder
    # was completed as the pool stopped (test_a_ctrl_c_while_a_result_is_handed_over_keeps_it
    # closes the known way of it, a result being taken when the Ctrl-C came)
    m = re.search(r"(\d+) of them read from earlier complete runs", (out / "suite.md").read_text())
    assert m and len(rows) <= int(m.group(1)) <= len(index), m
    assert {x["scenario"]: x["success"] for x in rows} == {
        x["scenario"]: x["success"] for x in again if x["scenario"] in {y["scenario"] for y in rows}}


def _proc_stat(pid: int) -> tuple[str, int] | None:
    """The state letter and the parent pid of process ``pid`` (Linux /proc), or None when
    there is no such process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    return fields[0], int(fields[1])


def _running(pid: int) -> bool:
    """Process ``pid`` exists and has not exited (a zombie has: its parent may not reap
    it)."""
    st = _proc_stat(pid)
    return st is not None and st[0] != "Z"


def _children(pid: int) -> list[int]:
    """The running processes whose parent is ``pid``."""
    out = []
    for d in Path("/proc").iterdir():
        st = _proc_stat(int(d.name)) if d.name.isdigit() else None
        if st is not None and st[1] == pid and st[0] != "Z":
            out.append(int(d.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_sigterm_stops_the_workers_keeps_the_finished_rows_and_exits_143(cli, tiny, tmp_path):
    """SIGTERM to the parent (a service manager, ``kill``) is taken like Ctrl-C: the
    running jobs stop, the finished rows are kept, one line says so, the exit code is 143,
    and no worker runs on after the parent."""
    d, index = tiny
    out = tmp_path / "out"
    p = _started_run(cli, d, out)
    workers = _children(p.pid)
    assert workers, "the pool's workers should be running"
    os.kill(p.pid, signal.SIGTERM)
    line = terminated_line(p)
    rows = read_csv(out / "suite.csv")
    assert rows and f"{len(rows)} of {len(index)} scenarios finished" in line
    assert all(x["completed"] for x in rows)
    t0 = time.time()
    while time.time() - t0 < 10 and any(_running(w) for w in workers):
        time.sleep(0.1)
    assert not [w for w in workers if _running(w)], "workers left running"


def test_sigterm_between_two_jobs_of_a_one_process_pool_stops_it_as_terminated(tmp_path):
    """With ``jobs == 1``, SIGTERM that comes while ``done`` keeps a result (between two
    jobs, outside the jobs' own guard) raises Terminated, so that the command keeps what it
    computed and says so, instead of the process dying with no line and no table."""
    import subprocess
    import sys

    script = tmp_path / "pool.py"
    script.write_text(
        "import os, signal\n"
        "from wholearm.exceptions import Terminated\n"
        "from wholearm.suite.pool import run_pool\n"
        "got = []\n"
        "def done(x):\n"
        "    got.append(x)\n"
        "    if x == 1:\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "try:\n"
        "    run_pool(abs, [1, 2, 3], 1, done, progress=False)\n"
        "except Terminated:\n"
        "    print('terminated after', got)\n")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path)
    assert r.returncode == 0, (r.returncode, r.stderr)
    assert r.stdout.strip() == "terminated after [1]"


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_ctrl_c_while_a_result_is_handed_over_keeps_it(tmp_path, jobs):
    """Ctrl-C that comes while ``done`` is taking a result (its run folder is already
    written) is raised once ``done`` has kept it: the interrupted table holds every run
    whose folder is complete (CI once saw a finished run missing from it)."""
    import subprocess
    import sys

    script = tmp_path / "pool.py"
    script.write_text(
        "import os, signal\n"
        "from wholearm.suite.pool import run_pool\n"
        "got = []\n"
        "def done(x):\n"
        "    if x == 1:\n"
        "        os.kill(os.getpid(), signal.SIGINT)\n"
        "        for _ in range(1000):\n"  # the handler runs here, before the result is kept
        "            pass\n"
        "    got.append(x)\n"
        "if __name__ == '__main__':\n"
        "    try:\n"
        f"        run_pool(abs, [1, 2, 3], {jobs}, done, progress=False)\n"
        "    except KeyboardInterrupt:\n"
        "        print('interrupted after', sorted(got))\n")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)
    assert r.returncode == 0, (r.returncode, r.stderr)
    assert r.stdout.startswith("interrupted after ["), r.stdout
    got = [int(x) for x in r.stdout.split("[")[1].rstrip().rstrip("]").split(",")]
    assert 1 in got
    if jobs == 1:
        assert got == [1]  # nothing after it started


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_a_worker_whose_parent_dies_exits():
    """A pool worker adopted by another process (its parent killed outright) exits."""
    import subprocess
    import sys

    code = ("import os, sys, time\n"
            "from wholearm.suite import pool\n"
            "pool.ORPHAN_POLL_S = 0.05\n"
            "parent = os.getpid()\n"
            "pid = os.fork()\n"
            "if pid == 0:\n"
            "    os.close(1); os.close(2)\n"  # the test reads the parent's output only
            "    pool._exit_when_orphaned(parent)\n"
            "    os._exit(0)\n"  # not reached: _exit_when_orphaned exits with 1
            "print(pid, flush=True)\n"
            "os._exit(0)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60)
    child = int(r.stdout.split()[0])
    t0 = time.time()
    while time.time() - t0 < 10 and _running(child):
        time.sleep(0.05)
    assert not _running(child)


# -- classification on synthetic runs ------------------------------------------------------
def _arrays(T=10.0, v=None, tau=None):
    t = np.arange(0.0, T, 0.002)
    return {"t": t, "v": np.zeros((len(t), 3)) if v is None else v(t),
            "tau_o": np.zeros((len(t), 3)) if tau is None else tau(t)}


LIM = np.array([4.0, 3.5, 3.0])


def _clearance(t):  # falls from 0.1 m at 5 s to 0 at 8 s
    return np.clip(0.1 - 0.1 * (t - 5.0) / 3.0, 0.0, 0.1)


def test_no_response_is_stuck():
    a = _arrays()
    f = collision_features(a, 8.0, _clearance(a["t"]), LIM, 5.0)
    assert f["pre_drive"] == 0.0 and collision_class(f) == "stuck"


def test_a_steady_flow_at_a_local_minimum_is_stuck_through_the_leak():
    # tau_o held where leak * tau_o = -gamma grad ... = 0: decaying as the leak makes it.
    a = _arrays(tau=lambda t: np.outer(np.exp(-5.0 * t), [1.0, 0.5, 0.2]))
    f = collision_features(a, 8.0, _clearance(a["t"]), LIM, 5.0)
    assert f["pre_drive"] < 0.01 and collision_class(f) == "stuck"
    assert collision_class(collision_features(a, 8.0, _clearance(a["t"]), LIM, 0.0)) == "stuck"


def test_a_growing_oscillation_is_unstable():
    def v(t):
        amp = 0.1 * np.exp(np.clip(t - 5.0, 0, None) * 1.5)
        return np.outer(amp * np.sin(2 * np.pi * 2.0 * t), [1.0, -1.0, 0.5])

    a = _arrays(v=v)
    f = collision_features(a, 8.0, _clearance(a["t"]), LIM, 5.0)
    assert f["pre_v_rms_late"] > 1.0 and f["pre_v_reversals"] >= 4
    assert collision_class(f) == "unstable"


def test_a_steady_large_swing_is_too_slow_not_unstable():
    # One smooth evasive swing: tau_o ramps, v rises once, no reversal.
    def tau(t):
        return np.outer(np.clip((t - 5.0) / 2.0, 0, 1), [2.0, -1.0, 0.5])

    def v(t):
        return np.outer(2.0 * np.exp(-((t - 7.0) ** 2)), [1.0, 0.5, 0.2])

    a = _arrays(v=v, tau=tau)
    f = collision_features(a, 8.0, _clearance(a["t"]), LIM, 0.0)
    assert f["pre_drive"] > 0.1 and f["pre_v_reversals"] < 4
    assert collision_class(f) == "too slow"


def test_verdict_order_and_success():
    good = {"completed": True, "collided": False, "tracking_rms_m": 0.001,
            "tracking_max_m": 0.01, "joints_inside_limits": True, "torques_inside_limits": True}
    assert verdict(good) == (True, [])
    assert verdict({**good, "tracking_max_m": 0.016}) == (False, ["tracking burst"])
    assert verdict({**good, "tracking_rms_m": 0.0031}) == (False, ["tracking burst"])
    assert verdict({**good, "collided": True, "joints_inside_limits": False}) == (
        False, ["collision", "joint limit"])
    assert verdict({**good, "torques_inside_limits": False})[1] == ["torque limit"]
    assert verdict({**good, "completed": False, "collided": True}) == (False, ["error"])
    row = classify({}, {}, {**good, "completed": False})
    assert row["failure"] == "error" and row["collision_class"] is None


@pytest.mark.parametrize("leak", [0.5, [0.5, 0.5, 0.5]])
def test_a_tau_o_that_only_leaks_away_is_stuck_whether_the_leak_is_one_number_or_per_joint(
        leak):
    """tau_o decays by the method's own leak, with no drive: "stuck". A per-joint
    tau_o_leak (the schema allows one) was read as 0, and the decay taken for a drive."""
    from wholearm.robot import load_robot
    from wholearm.suite.report import classify

    robot = load_robot("planar3r")
    t = np.arange(0.0, 6.0, 0.002)
    n = len(t)
    arrays = {"t": t, "q": np.tile([0.3, 0.8, 0.7], (n, 1)), "v": np.zeros((n, 3)),
              "tau_o": 0.5 * robot.effort_limit * np.exp(-0.5 * t)[:, None],
              # 8-27 mm from the links: below 50 mm over the whole 5 s window
              "obstacle_true": np.tile([[[0.1096, -0.1517, 0.0]]], (n, 1, 1)),
              "obstacle_radius": np.array([0.02])}
    metrics = {"completed": True, "collided": True, "collision_time_s": 5.9,
               "tracking_rms_m": 0.001, "tracking_max_m": 0.002,
               "joints_inside_limits": True, "torques_inside_limits": True}
    scen = {"robot": {"model": "planar3r"},
            "controller": {"avoidance": "gradient-flow",
                           "gradient_flow": {"flow": "gradient", "tau_o_leak": leak}}}
    row = classify(scen, arrays, metrics)
    assert row["pre_drive"] < 0.05 and row["collision_class"] == "stuck"


def test_the_lm_flows_leak_counts_as_leak_not_drive():
    """The Levenberg-Marquardt flow's tau_o decays at relative_leak * gamma with no
    drive (tau_o' = gamma (dtau - kappa tau_o)): "stuck". Its leak was read as 0, and the
    decay taken for a drive."""
    from wholearm.robot import load_robot
    from wholearm.suite.report import classify, flow_leak

    robot = load_robot("planar3r")
    t = np.arange(0.0, 6.0, 0.002)
    n = len(t)
    gamma, kappa = 2.0, 0.25  # a leak of 0.5 1/s
    arrays = {"t": t, "q": np.tile([0.3, 0.8, 0.7], (n, 1)), "v": np.zeros((n, 3)),
              "tau_o": 0.5 * robot.effort_limit * np.exp(-gamma * kappa * t)[:, None],
              "obstacle_true": np.tile([[[0.1096, -0.1517, 0.0]]], (n, 1, 1)),
              "obstacle_radius": np.array([0.02])}
    metrics = {"completed": True, "collided": True, "collision_time_s": 5.9,
               "tracking_rms_m": 0.001, "tracking_max_m": 0.002,
               "joints_inside_limits": True, "torques_inside_limits": True}

    def scen(flow):
        return {"robot": {"model": "planar3r"},
                "controller": {"avoidance": "gradient-flow", "gradient_flow": {
                    "flow": flow, "gamma": gamma, "relative_leak": kappa,
                    "tau_o_leak": 0.0}}}

    row = classify(scen("levenberg-marquardt"), arrays, metrics)
    assert row["pre_drive"] < 0.05 and row["collision_class"] == "stuck"
    # the first-order flow has no relative leak: the same decay is a drive there
    assert classify(scen("gradient"), arrays, metrics)["pre_drive"] > 0.1
    np.testing.assert_allclose(flow_leak({"flow": "levenberg-marquardt", "gamma": [1, 2, 4],
                                          "relative_leak": 0.5, "tau_o_leak": 1.0}, (3,)),
                               [1.5, 2.0, 3.0])
    assert (flow_leak("not a table", (3,)) == 0).all()
