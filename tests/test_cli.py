"""The command line end to end: run folders, figures, bench, Ctrl-C and bad input.

Every command runs in a subprocess, the installed ``wholearm`` started from an empty folder
outside the checkout (the ``cli`` fixture), as a user would run it; the in-process tests call
``wholearm.cli.main``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import one_line_error

FIGURES = ("fig2_trajectories.png", "fig3_errors.png", "fig4_configurations.png")




@pytest.fixture(scope="module")
def paper_dir(cli, tmp_path_factory):
    """A small reproduce-paper folder: two 6 s runs."""
    out = tmp_path_factory.mktemp("paper") / "results"
    r = cli("reproduce-paper", "--out", out, "--only", "no-obstacle",
                "obstacle-no-avoidance", "--duration", 6, "--no-progress")
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture
def run_copy(paper_dir, tmp_path):
    """A private copy of one run folder, free to corrupt."""
    d = tmp_path / "run"
    d.mkdir()
    for f in ("scenario.toml", "run.npz", "metrics.json"):
        (d / f).write_bytes((paper_dir / "obstacle-no-avoidance" / f).read_bytes())
    return d


def _assert_figure(path: Path) -> None:
    import matplotlib.image as mpimg

    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200, img.shape
    rgb = img[..., :3].reshape(-1, 3)
    background = np.median(rgb, axis=0)
    drawn = np.mean(np.abs(rgb - background).max(axis=1) > 0.1)
    assert 0.01 < drawn < 0.9, f"{path.name}: {drawn:.4f} of the pixels drawn"
    assert len(np.unique((rgb * 255).round(), axis=0)) > 20, f"{path.name} has few colours"


# -- plot -----------------------------------------------------------------------------------
def test_plot_writes_three_non_blank_figures(cli, paper_dir, tmp_path):
    r = cli("plot", paper_dir / "obstacle-no-avoidance", "--out", tmp_path / "figs")
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(tmp_path / "figs" / f) for f in FIGURES]
    for f in FIGURES:
        _assert_figure(tmp_path / "figs" / f)


def test_plot_of_a_folder_of_runs_draws_them_together(cli, paper_dir, tmp_path):
    r = cli("plot", paper_dir, "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    for f in FIGURES:
        _assert_figure(tmp_path / f)
    # Fig. 3 overlays both runs' errors: its legend names them, so it differs from one run's.
    cli("plot", paper_dir / "no-obstacle", "--out", tmp_path / "one")
    import matplotlib.image as mpimg

    assert not np.array_equal(mpimg.imread(tmp_path / "fig3_errors.png"),
                              mpimg.imread(tmp_path / "one" / "fig3_errors.png"))


def test_plot_run_takes_a_folders_own_figures(paper_dir, tmp_path):
    """plots.plot_run knows no paper run: paper.plot passes paper.figures to it."""
    from wholearm import paper
    from wholearm.plots import plot_run

    seen = {}

    def declined(robot, runs, out):
        seen.update(n=robot.n, runs=sorted(runs), out=out)
        return False

    paths = plot_run(paper_dir, tmp_path / "overlay", figures=declined)
    assert seen == {"n": 3, "runs": ["no-obstacle", "obstacle-no-avoidance"],
                    "out": tmp_path / "overlay"}
    assert paths == [tmp_path / "overlay" / f for f in FIGURES]  # declined: the overlay
    for f in FIGURES:
        _assert_figure(tmp_path / "overlay" / f)
    paper.plot(paper_dir, tmp_path / "paper")
    for f in FIGURES:  # the same figures as reproduce-paper drew from the same runs
        assert (tmp_path / "paper" / f).read_bytes() == (paper_dir / f).read_bytes(), f
    # Fig. 2 of the paper leaves the run without avoidance out; the overlay draws both.
    assert (tmp_path / "paper" / FIGURES[0]).read_bytes() != \
        (tmp_path / "overlay" / FIGURES[0]).read_bytes()
    assert not paper.figures(None, {}, tmp_path / "none")
    assert not paper.figures(object(), {"my-run": {}}, tmp_path)  # no run of the paper
    assert not (tmp_path / "none").exists()


def _garbage_npz(d):
    (d / "run.npz").write_text("not an archive\n")


def _truncated_npz(d):
    data = (d / "run.npz").read_bytes()
    (d / "run.npz").write_bytes(data[: len(data) // 2])


def _npz_without_q(d):
    z = dict(np.load(d / "run.npz"))
    z.pop("q")
    np.savez(d / "run.npz", **z)


def _npz_other_robot(d):
    z = dict(np.load(d / "run.npz"))
    z["q"] = np.zeros((len(z["t"]), 7))
    np.savez(d / "run.npz", **z)


def _npz_bad_segments(d):
    z = dict(np.load(d / "run.npz"))
    z["obstacle_segment"] = np.zeros((len(z["obstacle_radius"]) + 1, 3))  # one too many
    np.savez(d / "run.npz", **z)


def _npz_edit(d, **arrays):
    z = dict(np.load(d / "run.npz"))
    np.savez(d / "run.npz", **{**z, **{k: f(z) for k, f in arrays.items()}})


def _npz_q_2_columns(d):
    _npz_edit(d, q=lambda z: z["q"][:, :2])


def _npz_two_obstacles_of_one(d):
    _npz_edit(d, obstacle_true=lambda z: np.repeat(z["obstacle_true"], 2, axis=1))


def _npz_x_master_3_columns(d):
    _npz_edit(d, x_master=lambda z: np.c_[z["x_master"], np.zeros(len(z["t"]))])


def _npz_q_nan_rows(d):
    _npz_edit(d, q=lambda z: np.where(np.arange(len(z["t"]))[:, None] % 100 == 5, np.nan,
                                      z["q"]))


def _npz_negative_radius(d):
    _npz_edit(d, obstacle_radius=lambda z: -np.ones_like(z["obstacle_radius"]))


def _npz_time_reversed(d):
    _npz_edit(d, t=lambda z: z["t"][::-1].copy())


#: Run folders whose run.npz does not hold a run, and what the refusal names.
BROKEN_ARRAYS = [
    (_npz_other_robot, ["7 columns", "3 joints"]),
    (_npz_q_2_columns, ["run.npz", "'q' has 2 columns", "3 joints"]),
    (_npz_two_obstacles_of_one, ["run.npz", "'obstacle_true'", "of 1 obstacles"]),
    (_npz_x_master_3_columns, ["run.npz", "'x_master' has 3 columns", "2 axes"]),
    (_npz_q_nan_rows, ["run.npz", "'q' is not finite", "the first at t = 0.01 s"]),
    (_npz_negative_radius, ["run.npz", "'obstacle_radius' must be positive", "[-1.0]"]),
    (_npz_time_reversed, ["run.npz", "'t' must increase", "t[1] ="]),
    (_npz_bad_segments, ["run.npz", "obstacle_segment", "half-axes"]),
]


def _bad_metrics(d):
    (d / "metrics.json").write_text('{"collided": fal')


def _bad_toml(d):
    (d / "scenario.toml").write_text('name = "unterminated\n')


def _unknown_robot(d):
    text = (d / "scenario.toml").read_text()
    assert 'model = "planar3r"' in text
    (d / "scenario.toml").write_text(text.replace('model = "planar3r"', 'model = "nosuchbot"'))


def _no_metrics(d):
    (d / "metrics.json").unlink()


@pytest.mark.parametrize("breaker, needles", [
    (_garbage_npz, ["run.npz", "not a .npz archive"]),
    (_truncated_npz, ["run.npz"]),
    (_npz_without_q, ["run.npz", "q"]),
    *BROKEN_ARRAYS,
    (_bad_metrics, ["metrics.json", "not valid JSON"]),
    (_bad_toml, ["scenario.toml", "not valid TOML"]),
    (_unknown_robot, ["scenario.toml", "unknown robot 'nosuchbot'", "planar3r"]),
    (_no_metrics, ["not a run folder", "metrics.json is missing"]),
])
def test_plot_refuses_a_broken_run_folder(cli, run_copy, breaker, needles):
    breaker(run_copy)
    one_line_error(cli("plot", run_copy), *needles)
    assert not any((run_copy / f).exists() for f in FIGURES)


def test_plot_refuses_folders_that_hold_no_run(cli, tmp_path):
    one_line_error(cli("plot", tmp_path), "not a run folder", "scenario.toml is missing")
    one_line_error(cli("plot", tmp_path / "missing"), "run folder not found")


def test_plot_refuses_an_out_that_is_a_file(cli, paper_dir, tmp_path):
    f = tmp_path / "taken"
    f.write_text("keep me")
    one_line_error(cli("plot", paper_dir / "no-obstacle", "--out", f), "existing file")
    one_line_error(cli("plot", paper_dir / "no-obstacle", "--out", f / "sub"),
                   "cannot write to", "Not a directory")
    assert f.read_text() == "keep me"


# -- replay ---------------------------------------------------------------------------------
def test_replay_refuses_an_empty_html_instead_of_serving_the_viewer(cli, paper_dir, tmp_path):
    """``--html ''`` is a usage error, one line and exit 2, at once: it used to be taken for
    no ``--html`` and start the live MeshCat server, which blocks until Ctrl-C."""
    t0 = time.perf_counter()
    r = cli("replay", paper_dir / "no-obstacle", "--html", "", timeout=60)
    one_line_error(r, "argument --html: must name a file, got an empty path")
    assert time.perf_counter() - t0 < 30
    assert r.stdout == ""


# -- simulate and reproduce-paper: bad parameters -------------------------------------------
SHORT = ('name = "short"\nduration = 60.0\n[[obstacle]]\nradius = 0.02\n'
         "waypoints = [[0.0, -0.25, -0.24], [20.0, -0.02, -0.24]]\n")


@pytest.fixture
def scenario(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SHORT)
    return p


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "abc"])
def test_bad_duration_is_refused_before_anything_runs(cli, scenario, tmp_path, value):
    out = tmp_path / "o"
    for cmd in (["simulate", scenario], ["reproduce-paper", "--only", "no-obstacle"]):
        r = cli(*cmd, "--out", out, "--duration", value, "--no-progress")
        one_line_error(r, "--duration", f"'{value}'", "positive")
        assert not out.exists()


def test_duration_shorter_than_the_settling_time_is_refused(cli, scenario, tmp_path):
    r = cli("simulate", scenario, "--out", tmp_path / "o", "--duration", 1.5)
    one_line_error(r, "settle_s", "shorter than duration")
    assert not (tmp_path / "o").exists()


def test_duration_override_is_the_one_simulated_and_written(cli, scenario, tmp_path):
    import tomllib

    out = tmp_path / "o"
    r = cli("simulate", scenario, "--out", out, "--duration", 3, "--no-progress")
    assert r.returncode == 0, r.stderr
    assert len(np.load(out / "run.npz")["t"]) == 1501  # 3 s at 500 Hz, both ends
    assert tomllib.loads((out / "scenario.toml").read_text())["duration"] == 3.0
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is True and m["sim_time_s"] == pytest.approx(3.0)
    printed = json.loads(r.stdout.splitlines()[0])
    assert printed["tracking_rms_m"] == pytest.approx(m["tracking_rms_m"])
    assert not list(out.glob(".*.tmp")), "temporary files left behind"


def test_out_that_is_a_file_is_refused_before_the_run(cli, scenario, tmp_path):
    f = tmp_path / "taken"
    f.write_text("keep me")
    t0 = time.monotonic()
    one_line_error(cli("simulate", scenario, "--out", f, "--no-progress"),
                   str(f), "existing file")
    assert time.monotonic() - t0 < 20  # refused up front, not after the 60 s run
    one_line_error(cli("reproduce-paper", "--out", f, "--only", "no-obstacle",
                           "--no-progress"), "existing file")
    assert f.read_text() == "keep me"


def test_unwritable_out_is_refused(cli, scenario, tmp_path):
    f = tmp_path / "file"
    f.write_text("")
    one_line_error(cli("simulate", scenario, "--out", f / "run", "--no-progress"),
                   "cannot write to", "Not a directory")


@contextlib.contextmanager
def read_only_folder(tmp_path):
    """A folder in which this process may not create anything, also as root (as in CI).

    Permissions do not bind root, so root gets ``/sys``: sysfs lets nobody create a file
    there. Anyone else gets a folder of mode 0o500.
    """
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        try:
            yield ro
        finally:
            ro.chmod(0o700)
        return
    sysfs = Path("/sys")
    assert sysfs.is_dir(), "no /sys: a root test run needs a folder root cannot write"
    with pytest.raises(PermissionError):
        with tempfile.TemporaryFile(dir=sysfs):
            pass
    yield sysfs


def test_read_only_out_is_refused(cli, scenario, tmp_path):
    with read_only_folder(tmp_path) as ro:
        t0 = time.monotonic()
        one_line_error(cli("simulate", scenario, "--out", ro, "--no-progress"),
                       "cannot write to", str(ro), "Permission denied")
        one_line_error(cli("reproduce-paper", "--out", ro, "--only", "no-obstacle",
                               "--no-progress"), "cannot write to", "Permission denied")
        assert time.monotonic() - t0 < 30  # refused up front, not after the 60 s runs
        # A folder to create inside it: refused the same way (sysfs says EPERM to root).
        why = "Permission denied" if os.geteuid() != 0 else "Operation not permitted"
        one_line_error(cli("simulate", scenario, "--out", ro / "run", "--no-progress"),
                       "cannot write to", why)
        assert not (ro / "run").exists()


@pytest.mark.parametrize("args", [
    ["simulate", "s.toml", "--no-progress"],
    ["reproduce-paper", "--only", "no-obstacle", "--no-progress"],
    ["faults"],
    ["plot", "run"],
    ["suite", "generate", "--seed", "1", "--count", "1"],
    ["suite", "run", "suite", "--method", "none"],
    ["compare", "--suite", "suite"],
    ["sweep", "spec.toml"],
])
def test_an_empty_out_is_refused_and_nothing_is_written(cli, scenario, tmp_path, args):
    cwd = tmp_path / "cwd"  # an empty --out would be this folder
    cwd.mkdir()
    args = [str(scenario) if a == "s.toml" else a for a in args]
    r = subprocess.run([*cli.cmd, *args, "--out", ""], capture_output=True, text=True,
                       timeout=120, cwd=cwd)
    one_line_error(r, "argument --out: must name a folder, got an empty path")
    assert not list(cwd.iterdir())


def test_prepare_out_refuses_an_empty_path(tmp_path, monkeypatch):
    from wholearm.io import RunFolderError, prepare_out

    monkeypatch.chdir(tmp_path)
    with pytest.raises(RunFolderError, match="the output folder is an empty path"):
        prepare_out("")
    assert prepare_out(".") == Path(".")  # the current folder named as such is fine


def test_a_urdf_of_negative_mass_is_refused_before_the_run(cli, tmp_path):
    from wholearm.robot import urdf_dir

    text = (urdf_dir() / "planar3r.urdf").read_text()
    assert text.count('<mass value="0.6"/>') == 1
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(text.replace('<mass value="0.6"/>', '<mass value="-0.6"/>'))
    sc = tmp_path / "s.toml"
    sc.write_text(SHORT + f'[robot]\nmodel = "{urdf}"\ntip_frame = "tip"\n'
                  'link_frames = ["link1_end", "link2_end", "link3_end"]\ntask_axes = [0, 1]\n')
    out = tmp_path / "run"
    one_line_error(cli("simulate", sc, "--out", out, "--no-progress"),
                   "robot.model: robot 'arm': the link 'link2' (joint 'joint2') has mass -0.6 kg")
    assert not out.exists()


def test_a_malformed_urdf_is_one_line_with_the_parsers_reason(cli, tmp_path):
    from test_robot import broken_urdf

    urdf = broken_urdf(tmp_path)
    sc = tmp_path / "s.toml"
    sc.write_text(SHORT + f'[robot]\nmodel = "{urdf}"\n')
    r = cli("simulate", sc, "--out", tmp_path / "run", "--no-progress")
    line = one_line_error(r, f"robot.model: cannot load URDF '{urdf}'")
    assert line.endswith(": XML_ERROR_PARSING_ATTRIBUTE at line 82, element origin"), line


LINK2_COLLISION = ('    <collision>\n      <origin xyz="0 -0.065 0" rpy="0 0 0"/>\n'
                   '      <geometry><box size="0.025 0.130 0.009525"/></geometry>\n'
                   '    </collision>\n')
ROBOT_TABLE = ('[robot]\nmodel = "{}"\ntip_frame = "tip"\n'
               'link_frames = ["link1_end", "link2_end", "link3_end"]\ntask_axes = [0, 1]\n')


@pytest.mark.parametrize("avoidance", ["none", "gradient-flow"])
def test_a_link_without_collision_geometry_names_what_needs_it_before_the_run(
        cli, tmp_path, avoidance):
    from wholearm.robot import urdf_dir

    text = (urdf_dir() / "planar3r.urdf").read_text()
    assert text.count(LINK2_COLLISION) == 1
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(text.replace(LINK2_COLLISION, ""))
    sc = tmp_path / "s.toml"
    sc.write_text(SHORT + ROBOT_TABLE.format(urdf)
                  + f'[controller]\navoidance = "{avoidance}"\n')
    out = tmp_path / "run"
    t0 = time.monotonic()
    one_line_error(cli("simulate", sc, "--out", out, "--no-progress"),
                   "robot.model: robot 'arm': the link 'link2' (joint 'joint2') has no "
                   "collision geometry", "the metrics' clearances to the obstacles",
                   "add a <collision> element to that link in the URDF",
                   "or simulate without [[obstacle]]")
    assert time.monotonic() - t0 < 30 and not out.exists()  # refused before the 60 s run
    from wholearm.exceptions import ModelError
    from wholearm.metrics import clearances
    from wholearm.robot import load_robot

    arm = load_robot(str(urdf), tip_frame="tip", task_axes=(0, 1),
                     link_frames=["link1_end", "link2_end", "link3_end"])
    with pytest.raises(ModelError, match="add a <collision> element to that link"):
        clearances(arm, np.zeros((1, 3)), np.zeros((1, 1, 3)), np.array([0.02]))
    # Without an obstacle no clearance is measured: the same arm runs.
    sc.write_text('name = "free"\nduration = 3.0\n' + ROBOT_TABLE.format(urdf))
    r = cli("simulate", sc, "--out", out, "--no-progress")
    assert r.returncode == 0, r.stderr


def test_unknown_run_name_is_refused_with_the_valid_names(cli, tmp_path):
    from wholearm.paper import paper_runs

    out = tmp_path / "o"
    line = one_line_error(cli("reproduce-paper", "--out", out, "--only", "no-obstacle",
                                  "bogus-run", "--no-progress"), "--only", "'bogus-run'")
    for name in paper_runs():
        assert name in line
    assert not out.exists()
    one_line_error(cli("reproduce-paper", "--out", out, "--only", "--no-progress"),
                   "--only", "at least one")
    assert not out.exists()


def test_usage_errors_are_one_line(cli):
    one_line_error(cli("simulate"), "required", "scenario", "--out")
    one_line_error(cli("no-such-command"), "invalid choice", "simulate")


# -- bench ----------------------------------------------------------------------------------
def test_bench_json_quick_prints_one_object_of_positive_numbers(cli):
    r = cli("bench", "--json", "--quick", timeout=300)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 1, r.stdout
    res = json.loads(lines[0])
    assert isinstance(res, dict)
    for k in ("plant_step_us", "controller_step_us", "realtime_factor",
              "jacobians_analytic_us", "jacobians_fd_us", "jacobians_speedup",
              "jacobians_fd_forward_us", "jacobians_speedup_forward",
              "pinocchio_floor_us", "step_over_floor", "step_p50_us", "step_p99_us",
              "step_latency_p50_us", "step_latency_p99_us", "advance_p50_us", "advance_p99_us",
              "self_motion_scan_us", "self_motion_plan_us", "fixed_step_p50_us",
              "fixed_step_p99_us", "fixed_step_p99_over_p50"):
        v = res[k]
        assert isinstance(v, int | float) and not isinstance(v, bool), (k, v)
        assert math.isfinite(v) and v > 0, (k, v)
    assert res["quick"] is True
    # The per-call figures come from driving the controller with a recorded run, which it
    # reproduces exactly; a percentile of 10 000 calls, p99 at least p50.
    assert res["step_replay_exact"] is True and res["step_calls"] == 10_000
    assert res["step_p99_us"] >= res["step_p50_us"]
    assert res["fixed_step_p99_us"] >= res["fixed_step_p50_us"]
    assert res["fixed_step_p99_over_p50"] == pytest.approx(
        res["fixed_step_p99_us"] / res["fixed_step_p50_us"], rel=1e-3)
    # The evaluation counts (22 central, 12 forward) are counted in test_bench.py; their
    # timing ratio is a benchmark figure, not asserted here (it follows the machine's load).
    assert res["jacobians_speedup_forward"] == pytest.approx(
        res["jacobians_fd_forward_us"] / res["jacobians_analytic_us"], rel=1e-3)
    assert res["jacobians_speedup_forward"] < res["jacobians_speedup"]


# -- Ctrl-C ---------------------------------------------------------------------------------
SLOW = SHORT + ('[controller]\navoidance = "gradient-flow"\n'
                "[simulation]\nplant_substeps = 16\n")


def _stop_half_way(cli, tmp_path, sig: int):
    """Start the 60 s run, send ``sig`` after 5 s; its exit code, stderr and folder."""
    sc = tmp_path / "slow.toml"
    sc.write_text(SLOW)
    out = tmp_path / "run"
    proc = cli.popen("simulate", sc, "--out", out, "--no-progress")
    try:
        time.sleep(5.0)
        assert proc.poll() is None, f"the 60 s run ended before signal {sig}"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, err, out


def test_ctrl_c_half_way_keeps_the_partial_run(cli, tmp_path):
    code, err, out = _stop_half_way(cli, tmp_path, signal.SIGINT)
    assert code == 130, err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "interrupted" in lines[0] and str(out) in lines[0], err
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is False and m["error"] == "interrupted" and m["partial"] is True
    with np.load(out / "run.npz") as z:
        n = len(z["t"])
        assert 0 < n < 30001
        assert z["q"].shape == (n, 3) and np.all(np.isfinite(z["q"]))
    assert m["control_steps"] == n and 0 < m["sim_time_s"] < 60.0
    r = cli("plot", out)  # the partial run is a run folder like any other
    assert r.returncode == 0, r.stderr


def test_sigterm_half_way_keeps_the_partial_run(cli, tmp_path):
    """SIGTERM (a service manager stopping the process) is taken like Ctrl-C: the loop
    stops, the samples so far are written atomically, metrics.json says partial, the exit
    code is 143 (128 + SIGTERM)."""
    from wholearm.io import read_run

    code, err, out = _stop_half_way(cli, tmp_path, signal.SIGTERM)
    assert code == 143, err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "terminated (SIGTERM)" in lines[0] and str(out) in lines[0]
    _, arrays, m = read_run(out)  # readable: every file whole
    assert m["partial"] is True and m["completed"] is False and m["error"] == "terminated"
    n = len(arrays["t"])
    assert 0 < n < 30001 and m["control_steps"] == n
    assert arrays["tau"].shape == (n, 3) and np.all(np.isfinite(arrays["tau"]))
    assert not list(out.glob(".*.tmp"))  # no temporary file left behind


def test_each_run_file_is_fsynced_before_its_rename_and_a_failed_write_keeps_the_old(
        tmp_path, monkeypatch):
    import os
    from types import SimpleNamespace

    import wholearm.io as io

    n = 4
    arrays = {"t": np.arange(n) * 0.002, "q": np.zeros((n, 3)), "x_master": np.zeros((n, 2)),
              "x_slave": np.ones((n, 2))}
    res = SimpleNamespace(arrays=arrays, diagnostics={}, metrics={"completed": True})
    calls: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        calls.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    def replace(a, b):
        calls.append(("replace", str(b)))
        return real_replace(a, b)

    monkeypatch.setattr(io.os, "fsync", fsync)
    monkeypatch.setattr(io.os, "replace", replace)
    out = io.write_run(tmp_path / "run", {"name": "x"}, res)
    for name in io.RUN_FILES:
        target = str(out / name)
        i = calls.index(("replace", target))
        assert calls[i - 1][0] == "fsync" and calls[i - 1][1].endswith(".tmp")  # the data
        assert calls[i + 1] == ("fsync", str(out))  # then the folder's entry
    monkeypatch.undo()
    before = (out / "run.npz").read_bytes()

    def broken(*_a, **_k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(io.np, "savez_compressed", broken)
    arrays2 = {**arrays, "q": np.ones((n, 3))}
    with pytest.raises(io.RunFolderError, match="No space left"):
        io.write_run(out, {"name": "x"}, SimpleNamespace(arrays=arrays2, diagnostics={},
                                                         metrics={}))
    assert (out / "run.npz").read_bytes() == before  # the old file, whole
    assert not list(out.glob(".*.tmp"))


# -- run folders in process -----------------------------------------------------------------
def test_write_run_writes_strict_json_and_read_run_checks_shapes(tmp_path):
    from types import SimpleNamespace

    from wholearm.io import RunFolderError, read_run, write_run

    n = 5
    arrays = {"t": np.arange(n) * 0.002, "q": np.zeros((n, 3)), "x_master": np.zeros((n, 2)),
              "x_slave": np.ones((n, 2))}
    res = SimpleNamespace(arrays=arrays, diagnostics={"cost": np.arange(n)},
                          metrics={"a": math.nan, "b": np.float64(2.5), "c": [math.inf, 1]})
    d = write_run(tmp_path / "r", {"name": "x", "robot": {"model": "planar3r"}}, res)
    text = (d / "metrics.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    sc, a, m = read_run(d)
    assert m == {"a": None, "b": 2.5, "c": [None, 1]} and sc["name"] == "x"
    assert np.array_equal(a["diag_cost"], np.arange(n)) and np.all(a["x_slave"] == 1)
    np.savez(d / "run.npz", **{**arrays, "q": np.zeros((n + 1, 3))})
    with pytest.raises(RunFolderError, match="'q' must be numbers with one row per sample"):
        read_run(d)


def _simulate_short(tmp_path):
    """``wholearm simulate`` of SHORT for 3 s in this process: (exit code, run folder)."""
    from wholearm.cli import main

    sc = tmp_path / "s.toml"
    sc.write_text(SHORT)
    out = tmp_path / "run"
    return main(["simulate", str(sc), "--out", str(out), "--duration", "3",
                 "--no-progress"]), out


def test_a_run_that_fails_half_way_says_so_and_keeps_its_data(tmp_path, monkeypatch, capsys):
    # (A non-finite measurement no longer stops a run, the guards take it; a plant whose
    # state becomes non-finite still does.)
    import wholearm.sim as simmod

    orig = simmod.Plant.step
    calls = {"n": 0}

    def diverges_at_1s(self, q, v, tau, dt):
        calls["n"] += 1
        q, v = orig(self, q, v, tau, dt)
        return (q * np.nan, v) if calls["n"] >= 500 else (q, v)

    monkeypatch.setattr(simmod.Plant, "step", diverges_at_1s)
    code, out = _simulate_short(tmp_path)
    assert code == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wholearm: error: "), lines
    assert "non-finite at t = 1.000 s" in lines[0] and str(out) in lines[0]
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is False and "non-finite" in m["error"] and m["partial"] is True
    assert len(np.load(out / "run.npz")["t"]) == 500  # the samples before t = 1 s


def _fails(where: str, t_fail: float):
    """A ``GradientFlow`` method that raises an unforeseen error from ``t_fail`` on."""
    from wholearm.avoidance.gradient_flow import GradientFlow

    orig = getattr(GradientFlow, where)

    def failing(self, *args):
        t = args[0].t if where == "advance" else 0.0  # advance(u, out, dt); reset(...)
        if t >= t_fail:
            raise RuntimeError("planted failure\nover two lines")
        return orig(self, *args)

    return failing


@pytest.mark.parametrize(("where", "t_fail", "samples"), [
    ("advance", 1.0, 501),  # half way: the step at t = 1 s is recorded, then advance fails
    ("reset", 0.0, 0),  # at the start of the run, after build has accepted the scenario
])
def test_any_failure_after_the_start_keeps_a_partial_run_folder(tmp_path, monkeypatch, capsys,
                                                               where, t_fail, samples):
    """Not only SimulationError and MeasurementError: every failure once the run has started
    leaves the folder with completed: false, the one-line reason, and exit code 1."""
    from wholearm.avoidance.gradient_flow import GradientFlow
    from wholearm.cli import main
    from wholearm.scenario import build as real_build

    if where == "reset":  # build's own reset must pass: fail only inside the run
        import wholearm.scenario as scmod

        def build_then_break(s):
            sim = real_build(s)
            monkeypatch.setattr(GradientFlow, "reset", _fails("reset", 0.0))
            return sim

        monkeypatch.setattr(scmod, "build", build_then_break)
    else:
        monkeypatch.setattr(GradientFlow, where, _fails(where, t_fail))
    sc = tmp_path / "s.toml"
    sc.write_text(SHORT + '[controller]\navoidance = "gradient-flow"\n')
    out = tmp_path / "run"
    assert main(["simulate", str(sc), "--out", str(out), "--duration", "3",
                 "--no-progress"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("wholearm: error: the run stopped "), err
    assert "RuntimeError: planted failure over two lines" in err[0] and str(out) in err[0]
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is False
    assert m["error"] == "RuntimeError: planted failure over two lines"
    assert m["control_steps"] == samples
    with np.load(out / "run.npz") as z:
        assert len(z["t"]) == samples and np.all(np.isfinite(z["q"]))
    # An unforeseen error is a bug: where it came from is kept beside the data.
    assert "RuntimeError: planted failure" in (out / "traceback.txt").read_text()
    if samples:
        from wholearm.io import read_run

        read_run(out)  # a run folder like any other


def test_a_folder_written_again_drops_an_old_traceback(tmp_path, scenario):
    from wholearm.cli import main

    out = tmp_path / "run"
    out.mkdir()
    (out / "traceback.txt").write_text("from an older run\n")
    assert main(["simulate", str(scenario), "--out", str(out), "--duration", "2.5",
                 "--no-progress"]) == 0
    assert not (out / "traceback.txt").exists()


# -- the installed package ------------------------------------------------------------------
def _installed_editable() -> bool:
    """Whether wholearm is installed in editable mode (then it *is* the source tree)."""
    from importlib import metadata

    text = metadata.distribution("wholearm").read_text("direct_url.json")
    return bool(text) and bool(json.loads(text).get("dir_info", {}).get("editable"))


def _python_in(cwd: Path, code: str, env: dict | None = None) -> str:
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, cwd=cwd, env=env)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


PACKAGED = """
import json, sys
from importlib import resources
import wholearm
from wholearm.paper import paper_scenario
from wholearm.robot import load_robot, urdf_dir
robot = load_robot("planar3r")
print(json.dumps({"module": wholearm.__file__, "urdf": str(urdf_dir()),
                  "scenario": str(resources.files("wholearm") / "scenarios" / "paper-meca.toml"),
                  "n": robot.n, "name": paper_scenario()["name"]}))
"""


def test_the_command_runs_the_installed_package(cli):
    """The command line imports what is installed: site-packages for a wheel (as CI installs
    it), the checkout only for an editable install, never the current folder."""
    import sysconfig

    import wholearm

    where = Path(_python_in(cli.cwd, "import wholearm; print(wholearm.__file__)")).resolve()
    assert where == Path(wholearm.__file__).resolve()  # the tests check what the CLI runs
    repo = Path(__file__).resolve().parent.parent
    if _installed_editable():
        assert where == repo / "wholearm" / "__init__.py"
    else:
        site = Path(sysconfig.get_paths()["purelib"]).resolve()
        assert site in where.parents and repo not in where.parents, where


@pytest.mark.skipif(_installed_editable(),
                    reason="editable install: the package is the source tree (CI installs a "
                           "wheel; test_the_wheel_holds_what_the_package_loads covers it here)")
def test_packaged_files_load_from_the_installed_package(cli, tmp_path):
    import sysconfig

    site = Path(sysconfig.get_paths()["purelib"]).resolve()
    got = json.loads(_python_in(cli.cwd, PACKAGED))
    for k in ("module", "urdf", "scenario"):
        assert site in Path(got[k]).resolve().parents, (k, got[k])
    assert (Path(got["urdf"]) / "planar3r.urdf").is_file()
    assert got["n"] == 3 and got["name"] == "paper-meca"
    r = cli("simulate", got["scenario"], "--duration", 6, "--out", tmp_path / "o",
            "--no-progress")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["completed"] is True


def test_the_wheel_holds_what_the_package_loads(tmp_path):
    """Build the wheel, unpack it, and run from it alone: a file the package loads but the
    wheel lacks (the URDF, the packaged scenario) fails here, editable install or not."""
    import zipfile

    repo = Path(__file__).resolve().parent.parent
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", str(repo),
                        "-w", str(tmp_path / "dist")], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    (wheel,) = (tmp_path / "dist").glob("wholearm-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        z.extractall(site)
    assert "wholearm/urdf/planar3r.urdf" in names
    assert "wholearm/scenarios/paper-meca.toml" in names
    assert "wholearm/py.typed" in names  # the package's type hints are for its users too
    assert {"wholearm/viz/scene.py", "wholearm/viz/html.py", "wholearm/viz/server.py"} <= set(names)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}  # ahead of the installed package
    got = json.loads(_python_in(cwd, PACKAGED, env))
    for k in ("module", "urdf", "scenario"):
        assert site in Path(got[k]).parents, (k, got[k])
    out = tmp_path / "o"
    code = ("import sys; from wholearm.cli import main; sys.exit(main(['simulate', "
            f"{got['scenario']!r}, '--duration', '6', '--out', {str(out)!r}, '--no-progress']))")
    _python_in(cwd, code, env)
    assert json.loads((out / "metrics.json").read_text())["completed"] is True


# -- progress bar -----------------------------------------------------------------------------
def test_progress_bar_comes_from_the_command_line_through_the_step_callback(tmp_path, capsys,
                                                                           monkeypatch):
    """--progress shows tqdm's bar counting the run's control steps to the end; without a
    terminal, and with --no-progress, stderr stays empty; Simulation.run prints nothing."""
    from wholearm.cli import main
    from wholearm.sim import Simulation

    sc = tmp_path / "s.toml"
    sc.write_text(SHORT)
    seen = []
    run = Simulation.run
    monkeypatch.setattr(Simulation, "run",
                        lambda self, on_step=None: seen.append(on_step) or run(self, on_step))
    assert main(["simulate", str(sc), "--out", str(tmp_path / "a"), "--duration", "2.5",
                 "--progress"]) == 0
    err = capsys.readouterr().err
    assert "short" in err and "1251/1251" in err and "100%" in err, err
    assert main(["simulate", str(sc), "--out", str(tmp_path / "b"), "--duration", "2.5",
                 "--no-progress"]) == 0
    assert main(["simulate", str(sc), "--out", str(tmp_path / "c"), "--duration", "2.5"]) == 0
    assert capsys.readouterr().err == ""  # pytest's stderr is not a terminal
    assert callable(seen[0]) and seen[1:] == [None, None]


def test_sigterm_while_the_metrics_are_computed_keeps_a_complete_run(monkeypatch, tmp_path,
                                                                    capsys):
    """SIGTERM after the last step (in the metrics): the run folder is complete and says so
    (completed, not partial, the stop noted), and the command exits 143 on one line."""
    import wholearm.sim as simmod
    from wholearm.exceptions import Terminated

    orig = simmod.compute_metrics
    calls = {"n": 0}

    def late_sigterm(*args):
        calls["n"] += 1
        if calls["n"] == 1:
            raise Terminated
        return orig(*args)

    monkeypatch.setattr(simmod, "compute_metrics", late_sigterm)
    code, out = _simulate_short(tmp_path)
    assert code == 143
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [f"wholearm: terminated (SIGTERM) after the run's last step; complete "
                     f"results in {out}"]
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is True and m["partial"] is False
    assert m["stopped_after_run"] == "terminated" and "error" not in m
    assert len(np.load(out / "run.npz")["t"]) == 1501  # every step of the 3 s


@pytest.mark.parametrize("extra", ['[[obstacle]]\nradius = 1e300\n'
                                   'waypoints = [[0.0, -0.20, -0.45], [18.0, -0.06, -0.30]]\n',
                                   '[mapping]\nscale = 1e300\n'])
def test_an_absurd_value_is_one_line_without_numpy_warnings(cli, tmp_path, extra):
    """An obstacle of radius 1e300 or a mapping scale of 1e300 is refused by the camera's
    and the reach's checks; numpy's overflow warnings printed lines before that line."""
    f = tmp_path / "absurd.toml"
    f.write_text('duration = 3.0\nsettle_s = 1.0\n[master]\ntext = "a"\n' + extra)
    one_line_error(cli("simulate", f, "--out", tmp_path / "out"))
