"""``wholearm sweep``: the same 16 points give identical rows on the local pool and on a
two-worker Dask cluster; finished points survive an interruption and --resume runs the
rest; bad specs are one line."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from conftest import one_line_error, terminated_line

from wholearm.exceptions import ScenarioError, SuiteError
from wholearm.suite import sweep as sweep_mod
from wholearm.suite.sweep import load_spec, nan_equal, sweep
from wholearm.suite.table import read_csv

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
