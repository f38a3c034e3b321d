"""``wholearm sweep``: the same 16 points give identical rows on the local pool and on a
two-worker Dask cluster; finished points survive an interruption and --resume runs the
rest; bad specs are one line."""

from __future__ import annotations

import json
import os
import shutil
import signal
import time
from pathlib import Path

import pytest
from conftest import one_line_error, terminated_line

from wholearm.exceptions import ScenarioError, SuiteError
from wholearm.suite import sweep as sweep_mod
from wholearm.suite.sweep import load_spec, sweep
from wholearm.suite.table import nan_equal, read_csv

HERE = Path(__file__).parent / "scenarios"

SPEC = """
scenario = "base.toml"
method = ["none", "null-space"]
sample = "grid"

[parameters]
"controller.kp" = [800.0, 1000.0, 1200.0, 1400.0]
"controller.kd" = [40.0, 60.0]
"""


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    d = tmp_path_factory.mktemp("spec")
    text = (HERE / "link3.toml").read_text().replace("duration = 60.0",
                                                     "duration = 1.5\nsettle_s = 0.5")
    (d / "base.toml").write_text(text)
    (d / "sweep.toml").write_text(SPEC)
    return d / "sweep.toml"


@pytest.fixture(scope="module")
def pool_run(spec, tmp_path_factory):
    out = tmp_path_factory.mktemp("pool") / "out"
    return out, sweep(spec, out, jobs=2, progress=False)


def same_rows(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            assert nan_equal(x[k], y[k]), (x["point"], k, x[k], y[k])


def test_the_grid_has_sixteen_points_and_every_one_ran(spec, pool_run):
    _, points = load_spec(spec)
    assert len(points) == 16
    assert {(p["method"], p["controller.kp"], p["controller.kd"]) for p in points} == {
        (m, kp, kd) for m in ("none", "null-space") for kp in (800.0, 1000.0, 1200.0, 1400.0)
        for kd in (40.0, 60.0)}
    out, rows = pool_run
    assert [r["point"] for r in rows] == [f"{i:04d}" for i in range(16)]
    assert all(r["completed"] for r in rows)
    csv = read_csv(out / "sweep.csv")
    assert len(csv) == 16 and csv[3]["controller.kp"] == rows[3]["controller.kp"]
    # the gains reach the runs: the tracking differs between kp = 800 and 1400
    by = {(r["method"], r["controller.kp"], r["controller.kd"]): r for r in rows}
    assert by[("none", 800.0, 60.0)]["tracking_rms_m"] != by[("none", 1400.0, 60.0)][
        "tracking_rms_m"]


def test_a_two_worker_dask_cluster_gives_identical_rows(spec, pool_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        rows = sweep(spec, tmp_path / "dask", cluster=cluster.scheduler_address,
                     progress=False)
    same_rows(rows, pool_run[1])
    assert (tmp_path / "dask" / "sweep.csv").read_text() == (
        pool_run[0] / "sweep.csv").read_text()


def test_an_interrupted_sweep_keeps_its_points_and_resumes(spec, pool_run, tmp_path,
                                                           monkeypatch):
    out = tmp_path / "out"
    calls = []
    real = sweep_mod.run_point

    def dies_at_the_fifth(job):
        calls.append(job[0])
        if len(calls) == 5:
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(sweep_mod, "run_point", dies_at_the_fifth)
    with pytest.raises(KeyboardInterrupt):
        sweep(spec, out, jobs=1, progress=False)
    kept = sorted(p.stem for p in (out / "points").glob("*.json"))
    assert kept == ["0000", "0001", "0002", "0003"]
    assert len(read_csv(out / "sweep.csv")) == 4
    with pytest.raises(SuiteError, match="--resume"):
        sweep(spec, out, jobs=1, progress=False)
    calls.clear()
    monkeypatch.setattr(sweep_mod, "run_point", lambda job: (calls.append(job[0]),
                                                             real(job))[1])
    rows = sweep(spec, out, jobs=1, resume=True, progress=False)
    assert calls == [f"{i:04d}" for i in range(4, 16)]  # only the points not finished
    same_rows(rows, pool_run[1])


def test_resume_refuses_the_points_of_another_sweep(spec, pool_run, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(pool_run[0], out)
    other = spec.parent / "other.toml"
    other.write_text(SPEC.replace("800.0", "900.0"))
    with pytest.raises(SuiteError, match="another sweep"):
        sweep(other, out, resume=True, progress=False)


def test_resume_refuses_a_folder_with_points_the_spec_does_not_have(spec, pool_run, tmp_path):
    """A smaller grid whose points are the first of the finished sweep's: its own points
    match, but the larger sweep's others would stay in points/ and not in sweep.csv."""
    out = tmp_path / "out"
    shutil.copytree(pool_run[0], out)
    smaller = spec.parent / "smaller.toml"  # the same first 8 points: method "none" first
    smaller.write_text(SPEC.replace('method = ["none", "null-space"]', 'method = ["none"]'))
    _, points = load_spec(smaller)
    assert [p for p in points] == [p for p in load_spec(spec)[1][:8]]
    before = sorted(p.name for p in (out / "points").glob("*.json"))
    for resume in (True, False):
        with pytest.raises(SuiteError, match=r"8 point\(s\) this sweep does not have "
                                             r"\(0008.json"):
            sweep(smaller, out, resume=resume, progress=False)
    assert sorted(p.name for p in (out / "points").glob("*.json")) == before


@pytest.mark.parametrize("what", ["fewer parameters", "another base scenario"])
def test_resume_refuses_points_whose_fingerprint_differs(spec, pool_run, tmp_path, what):
    out = tmp_path / "out"
    shutil.copytree(pool_run[0], out)
    other = spec.parent / "other-fp.toml"
    if what == "fewer parameters":  # point 0000 is {"method": "none"}: a subset of the old
        other.write_text('scenario = "base.toml"\nmethod = ["none", "null-space"]\n')
    else:
        base = spec.parent / "base-longer.toml"
        base.write_text((spec.parent / "base.toml").read_text().replace(
            "duration = 1.5", "duration = 1.6"))
        other.write_text(SPEC.replace('"base.toml"', '"base-longer.toml"'))
    before = {p.name: p.read_text() for p in (out / "points").glob("*.json")}
    with pytest.raises(SuiteError, match="another sweep"):
        sweep(other, out, resume=True, progress=False)
    assert {p.name: p.read_text() for p in (out / "points").glob("*.json")} == before
    assert all('"fingerprint": ' in text for text in before.values())
    assert all("fingerprint" not in r for r in pool_run[1])  # the rows do not carry it


def test_a_random_sample_is_drawn_from_its_seed(tmp_path, spec):
    s = tmp_path / "random.toml"
    s.write_text(f'scenario = "{spec.parent / "base.toml"}"\nmethod = "none"\n'
                 'sample = "random"\ncount = 5\nseed = 3\n'
                 '[parameters]\n"controller.kp" = [500.0, 1500.0]\n')
    _, a = load_spec(s)
    _, b = load_spec(s)
    assert a == b and len(a) == 5
    assert all(500.0 <= p["controller.kp"] <= 1500.0 for p in a)
    assert len({p["controller.kp"] for p in a}) == 5


@pytest.mark.parametrize("text, key", [
    ('scenario = "base.toml"\nbogus = 1\n', "bogus"),
    ('scenario = "base.toml"\nsample = "sobol"\n', "sample"),
    ('scenario = "base.toml"\nsample = "random"\ncount = 0\n', "count"),
    ('scenario = "base.toml"\n[parameters]\n"controller.kp" = 5.0\n', "parameters.controller.kp"),
    ('scenario = "base.toml"\n[parameters]\n"controller.kp" = [-1.0]\n', "controller.kp"),
    ('scenario = "missing.toml"\n', "scenario"),
    ('scenario = "base.toml"\n[parameters]\n"controller.avoidance" = ["none"]\n',
     "parameters.controller.avoidance: the method is not a parameter: set it with the "
     "spec's top-level key `method`"),
    ('scenario = "base.toml"\n[parameters]\n"controller..kp" = [1.0]\n',
     "parameters.controller..kp: malformed key"),
])
def test_bad_specs_are_refused_before_anything_runs(spec, tmp_path, text, key):
    s = spec.parent / "bad.toml"
    s.write_text(text)
    with pytest.raises(ScenarioError) as e:
        sweep(s, tmp_path / "o", progress=False)
    assert key in str(e.value)
    assert "--set" not in str(e.value) and "--method" not in str(e.value)  # sweep has neither
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("method, parameter, values, needles", [
    ("none", "controller.kp", "[[1.0, 2.0, 3.0, 4.0]]",
     ("point 0000 (method=none, controller.kp=[1.0, 2.0, 3.0, 4.0])", "controller.kp",
      "2 values (one per task axis), got 4")),
    ("none", "robot.tip_frame", '["tip", "bogus"]',
     ("point 0001 (method=none, robot.tip_frame=bogus)", "unknown frame 'bogus'")),
    ("gradient-flow", "controller.gradient_flow.alpha", "[[0.1, 0.2]]",
     ("point 0000", "controller.gradient_flow.alpha", "3 values (one per link frame)")),
])
def test_a_point_that_only_the_build_refuses_is_refused_before_anything_runs(
        cli, spec, tmp_path, method, parameter, values, needles):
    s = spec.parent / "unbuildable.toml"
    s.write_text(f'scenario = "base.toml"\nmethod = "{method}"\n'
                 f'[parameters]\n"{parameter}" = {values}\n')
    with pytest.raises(ScenarioError) as e:
        sweep(s, tmp_path / "o", progress=False)
    assert all(n in str(e.value) for n in needles), str(e.value)
    assert not (tmp_path / "o").exists()
    one_line_error(cli("sweep", s, "--out", tmp_path / "o", "--no-progress"), *needles)
    assert not (tmp_path / "o").exists()


def test_the_command_line_gives_one_line_for_a_bad_spec(cli, spec, tmp_path):
    s = spec.parent / "bad-cli.toml"
    s.write_text('scenario = "base.toml"\nsample = "sobol"\n')
    one_line_error(cli("sweep", s, "--out", tmp_path / "o"), "sample", "grid, random")


def test_a_cluster_that_is_not_an_address_is_one_line_and_makes_no_out(cli, spec, tmp_path):
    pytest.importorskip("distributed")
    with pytest.raises(ScenarioError, match="--cluster: not a scheduler address"):
        sweep(spec, tmp_path / "o", cluster="notanaddress", progress=False)
    assert not (tmp_path / "o").exists()
    one_line_error(cli("sweep", spec, "--out", tmp_path / "o", "--cluster", "notanaddress",
                       "--no-progress"),
                   "--cluster", "'notanaddress'", "missing port", "tcp://HOST:PORT")
    assert not (tmp_path / "o").exists()


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="signals a subprocess")
def test_sigterm_to_a_cluster_sweep_keeps_its_points_and_exits_143(cli, spec, pool_run,
                                                                  tmp_path):
    """SIGTERM to ``wholearm sweep --cluster`` is taken like Ctrl-C: the points not finished
    are cancelled on the cluster, the finished ones are kept (sweep.csv too), one line says
    so, the exit code is 143, and --resume runs the rest to the same rows."""
    import os
    import signal
    import time

    distributed = pytest.importorskip("distributed")
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        addr = cluster.scheduler_address
        p = cli.popen("sweep", spec, "--out", out, "--cluster", addr, "--no-progress")
        t0 = time.time()
        while time.time() - t0 < 120 and not list((out / "points").glob("*.json")):
            time.sleep(0.05)
        os.kill(p.pid, signal.SIGTERM)
        line = terminated_line(p)
        kept = sorted(q.stem for q in (out / "points").glob("*.json"))
        assert 1 <= len(kept) < 16
        assert f"{len(kept)} of 16 points finished" in line and "--resume" in line
        assert [int(r["point"]) for r in read_csv(out / "sweep.csv")] == [int(k) for k in kept]
        rows = sweep(spec, out, cluster=addr, resume=True, progress=False)
    same_rows(rows, pool_run[1])


# -- Ctrl-C and SIGTERM on the local pool ---------------------------------------------------
@pytest.fixture(scope="module")
def long_spec(tmp_path_factory):
    """Three points of a 15 s run each (seconds of wall time: long enough to be cut)."""
    d = tmp_path_factory.mktemp("long")
    text = (HERE / "link3.toml").read_text().replace("duration = 60.0", "duration = 15.0")
    (d / "base.toml").write_text(text)
    (d / "sweep.toml").write_text('scenario = "base.toml"\nmethod = "none"\n[parameters]\n'
                                  '"controller.kp" = [900.0, 1000.0, 1100.0]\n')
    return d / "sweep.toml"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="signals a subprocess")
@pytest.mark.parametrize("jobs", [1, 2])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_a_pool_sweep_without_keeping_the_cut_point(cli, long_spec, tmp_path,
                                                                   jobs, sig):
    """Ctrl-C or SIGTERM to ``wholearm sweep`` on the local pool while a point runs: the
    point cut short is not kept as finished (no ``"error": "interrupted"`` point), the sweep
    stops there, sweep.csv holds the finished points, one line says how many, the exit code
    is 130 or 143, and ``--resume`` runs the cut point and the rest to complete rows."""
    out = tmp_path / "out"
    p = cli.popen("sweep", long_spec, "--out", out, "--jobs", jobs, "--no-progress")
    t0 = time.time()
    while time.time() - t0 < 120 and not list((out / "points").glob("*.json")):
        time.sleep(0.05)
    time.sleep(1.0)  # past the next point's build (0.2 s), inside its run (2-3 s)
    assert p.poll() is None, "the sweep ended before the signal"
    os.kill(p.pid, sig)  # the parent only: it stops its workers itself
    if sig == signal.SIGTERM:
        line = terminated_line(p)
    else:
        err = p.communicate(timeout=120)[1]
        assert p.returncode == 130, err
        assert "Traceback" not in err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("wholearm: interrupted; "), err
        line = lines[0]
    kept = sorted(q.stem for q in (out / "points").glob("*.json"))
    assert 1 <= len(kept) < 3, kept
    assert f"{len(kept)} of 3 points finished" in line and "--resume runs the rest" in line
    for k in kept:  # finished points only: none of them the one that was cut
        stored = json.loads((out / "points" / f"{k}.json").read_text())
        assert stored["completed"] is True and stored["error"] is None, stored
    rows = read_csv(out / "sweep.csv")
    assert [int(r["point"]) for r in rows] == [int(k) for k in kept]
    assert all(r["completed"] is True for r in rows)
    r = cli("sweep", long_spec, "--out", out, "--jobs", jobs, "--resume", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("3 points, "), r.stdout
    rows = read_csv(out / "sweep.csv")
    assert [int(x["point"]) for x in rows] == [0, 1, 2]
    assert [x["controller.kp"] for x in rows] == [900.0, 1000.0, 1100.0]
    assert all(x["completed"] is True and x["error"] is None for x in rows), rows


def test_a_signal_after_a_points_last_step_keeps_it_and_stops(spec, tmp_path, monkeypatch):
    """Ctrl-C that lands after a point's last step (``RunResult.stopped``): the point is
    complete and kept, and the sweep stops after it instead of running on."""
    import dataclasses

    import wholearm.scenario as scenario_mod
    from wholearm.suite.runner import SuiteInterrupted

    real = scenario_mod.build

    def build(s):
        sim = real(s)
        run = sim.run
        if (s["controller"]["kp"], s["controller"]["kd"]) == (1000.0, 40.0):  # point 0002
            sim.run = lambda **kw: dataclasses.replace(run(**kw), stopped="interrupted")
        return sim

    monkeypatch.setattr(scenario_mod, "build", build)
    out = tmp_path / "out"
    with pytest.raises(SuiteInterrupted, match="3 of 16 points finished") as e:
        sweep(spec, out, jobs=1, progress=False)
    assert not e.value.terminated
    assert sorted(q.stem for q in (out / "points").glob("*.json")) == ["0000", "0001", "0002"]
    rows = read_csv(out / "sweep.csv")
    assert [(r["controller.kp"], r["controller.kd"]) for r in rows] == [
        (800.0, 40.0), (800.0, 60.0), (1000.0, 40.0)]
    assert all(r["completed"] is True for r in rows)


# -- specs too large, unbounded, or an empty --cluster --------------------------------------
GRID_OF_1E7 = "[parameters]\n" + "".join(
    f'"{k}" = [{", ".join(str(float(v)) for v in range(1, 11))}]\n'
    for k in ("controller.kp", "controller.kd", "controller.ki", "controller.rate_hz", "seed",
              "camera.noise_px", "controller.stop_kq"))


@pytest.mark.parametrize("text, needles", [
    ('sample = "random"\ncount = 1\n[parameters]\n"controller.kp" = [0.0, inf]\n',
     ("parameters.controller.kp", "[0.0, inf]", "finite")),
    ('sample = "random"\ncount = 1\n[parameters]\n"controller.kp" = [-inf, inf]\n',
     ("parameters.controller.kp", "finite")),
    ('sample = "random"\ncount = 1\n[parameters]\n"controller.kp" = [-1e308, 1e308]\n',
     ("parameters.controller.kp", "finite difference")),
    ('sample = "random"\ncount = 100000000\n[parameters]\n"controller.kp" = [1.0, 2.0]\n',
     ("count", "100000000 points", "maximum of 100000")),
    (GRID_OF_1E7, ("parameters", "10000000 points", "1 method(s) x 10 x 10",
                   "maximum of 100000")),
], ids=["inf", "both-inf", "overflowing-difference", "count", "grid"])
def test_an_unbounded_or_huge_spec_is_refused_at_once(cli, spec, tmp_path, text, needles):
    s = spec.parent / "huge.toml"
    s.write_text('scenario = "base.toml"\nmethod = "none"\n' + text)
    t0 = time.perf_counter()
    with pytest.raises(ScenarioError) as e:
        load_spec(s)
    assert time.perf_counter() - t0 < 5.0  # no point drawn nor listed
    assert all(n in str(e.value) for n in needles), str(e.value)
    one_line_error(cli("sweep", s, "--out", tmp_path / "o", "--no-progress"), *needles)
    assert not (tmp_path / "o").exists()


def test_the_largest_sweep_is_max_points(spec):
    s = spec.parent / "largest.toml"
    random = ('scenario = "base.toml"\nmethod = "none"\nsample = "random"\ncount = {}\n'
              '[parameters]\n"controller.kp" = [1.0, 2.0]\n')
    s.write_text(random.format(sweep_mod.MAX_POINTS))
    assert len(load_spec(s)[1]) == sweep_mod.MAX_POINTS == 100_000
    s.write_text(random.format(sweep_mod.MAX_POINTS + 1))
    with pytest.raises(ScenarioError, match="count: 100001 points"):
        load_spec(s)
    values = ", ".join(str(float(v)) for v in range(1, 11))  # 2 x 10^5 = 200000 points
    s.write_text(f'scenario = "base.toml"\nmethod = ["none", "null-space"]\n[parameters]\n'
                 + "".join(f'"controller.{k}" = [{values}]\n'
                           for k in ("kp", "kd", "ki", "rate_hz", "stop_kq")))
    with pytest.raises(ScenarioError, match="parameters: the grid has 200000 points "
                       r"\(2 method\(s\) x 10 x 10 x 10 x 10 x 10 values\)"):
        load_spec(s)


def test_an_empty_cluster_is_refused_and_makes_no_out(cli, spec, tmp_path):
    one_line_error(cli("sweep", spec, "--out", tmp_path / "o", "--cluster", "",
                       "--no-progress"),
                   "argument --cluster: must be a scheduler address", "got an empty one")
    assert not (tmp_path / "o").exists()
    with pytest.raises(ScenarioError, match="--cluster: expected a scheduler address"):
        sweep(spec, tmp_path / "o", cluster="", progress=False)
    assert not (tmp_path / "o").exists()
