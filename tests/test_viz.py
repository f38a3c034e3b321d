"""The MeshCat replay: the static page as drawn by headless Chromium, the live server, errors.

The run folders come from ``wholearm reproduce-paper`` (two short runs, built once).
"""

from __future__ import annotations

import asyncio
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import one_line_error
from test_cli import BROKEN_ARRAYS

pytest.importorskip("meshcat")

from wholearm import io, paper, viz  # noqa: E402
from wholearm.exceptions import ParameterError, ScenarioError  # noqa: E402

DURATION = 6.0  # [s] the shortest run the paper scenario allows (3 s + 2 s holds)
SHOT_T = 4.0  # [s] run time shown in the screenshot: arm and obstacle well apart
SIZE = (800, 600)


def _chromium() -> str | None:
    found = shutil.which("chromium")
    if found:
        return found
    return "/usr/bin/chromium" if os.access("/usr/bin/chromium", os.X_OK) else None


@pytest.fixture(scope="session")
def runs(cli, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("paper")
    r = cli("reproduce-paper", "--only", "no-obstacle", "obstacle-no-avoidance",
            "--duration", DURATION, "--no-progress", "--out", out, timeout=300)
    assert r.returncode == 0, r.stderr
    return out


# -- the Python API -------------------------------------------------------------------------
def test_import_does_not_load_meshcat(cli):
    code = "import sys, wholearm, wholearm.cli, wholearm.viz; print('meshcat' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=cli.cwd)  # the installed package, not the checkout
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_missing_meshcat_names_the_extra(runs, monkeypatch):
    monkeypatch.setitem(sys.modules, "meshcat", None)
    with pytest.raises(viz.WholearmError, match=re.escape('pip install "wholearm[viz]"')):
        viz.Replay(runs / "obstacle-no-avoidance")


def test_ghost_is_the_sibling_without_obstacle(runs):
    run = runs / "obstacle-no-avoidance"
    assert paper.ghost_run(run) == runs / "no-obstacle"
    assert paper.ghost_run(runs / "no-obstacle") is None  # no ghost of itself
    assert paper.ghost_run(runs / "no-such-run") is None
    rp = viz.load_replay(run, ghost=paper.ghost_run(run))
    assert rp.ghost_dir is not None and rp.ghost_dir.name == "no-obstacle"
    _, ghost, _ = io.read_run(runs / "no-obstacle")
    assert rp.ghost_q is not None and rp.ghost_q.shape == (len(rp.times), rp.robot.n)
    k = _nearest_sample(ghost["t"], rp.times[-1])
    assert np.array_equal(rp.ghost_q[-1], ghost["q"][k])  # the ghost's own samples
    assert viz.Replay(run).ghost_dir is None  # the viewer alone draws no ghost
    assert viz.Replay(run).ghost_q is None


def _nearest_sample(t: np.ndarray, time: float) -> int:
    return int(np.argmin(np.abs(t - time)))


def test_a_ghost_that_is_not_a_run_is_refused(runs, tmp_path):
    with pytest.raises(viz.WholearmError, match="run folder not found"):
        viz.Replay(runs / "obstacle-no-avoidance", ghost=tmp_path / "nothing")
    with pytest.raises(viz.WholearmError, match="not a run folder"):
        viz.Replay(runs / "obstacle-no-avoidance", ghost=tmp_path)


def test_a_run_of_an_unknown_robot_names_the_file_and_key(runs, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    for f in ("scenario.toml", "run.npz", "metrics.json"):
        (run / f).write_bytes((runs / "no-obstacle" / f).read_bytes())
    text = (run / "scenario.toml").read_text()
    (run / "scenario.toml").write_text(text.replace('model = "planar3r"', 'model = "nosuchbot"'))
    with pytest.raises(ScenarioError, match="unknown robot 'nosuchbot'") as info:
        viz.Replay(run)
    assert info.value.key == "robot.model"
    assert str(run / "scenario.toml") in str(info.value)


def test_frames_follow_speed_range_and_fps(runs):
    rp = viz.Replay(runs / "obstacle-no-avoidance", speed=2.0, start=1.0, end=5.0, fps=10.0)
    assert rp.times[0] == pytest.approx(1.0)
    assert rp.times[-1] == pytest.approx(5.0)
    assert np.allclose(np.diff(rp.times), 0.2)  # speed / fps run seconds a frame
    assert np.allclose(rp.arrays["t"][rp.index], rp.times, atol=1e-3)
    with pytest.raises(viz.WholearmError, match="empty time range"):
        viz.Replay(runs / "obstacle-no-avoidance", start=4.0, end=3.0)
    with pytest.raises(viz.WholearmError, match="speed"):
        viz.Replay(runs / "obstacle-no-avoidance", speed=0.0)


@pytest.mark.parametrize("kwargs, text", [
    ({"speed": "x"}, "speed must be a positive number, got 'x'"),
    ({"fps": None}, "fps must be a positive number, got None"),
    ({"start": "a"}, "start must be a finite time [s], got 'a'"),
    ({"end": math.nan}, "end must be a finite time [s], got nan"),
    ({"ghost": 5}, "ghost must be the path of a run folder, got 5"),
])
def test_parameters_of_the_wrong_type_raise_parameter_error(runs, kwargs, text):
    with pytest.raises(ParameterError) as err:
        viz.Replay(runs / "obstacle-no-avoidance", **kwargs)
    assert text in str(err.value)
    with pytest.raises(ParameterError, match="run_dir must be the path of a run folder, got "
                       "None"):
        viz.Replay(None)  # type: ignore[arg-type]


def test_static_page_is_self_contained(runs):
    html = viz.Replay(runs / "obstacle-no-avoidance").static_html()
    assert "new MeshCat.Viewer" in html and "handle_command_bytearray" in html
    assert re.findall(r"<script[^>]*>", html) == ["<script>", "<script>"]  # inline only
    outside = re.sub(r"<script>.*?</script>", "", html, flags=re.S)
    assert not re.search(r"(src|href)\s*=", outside, re.I), outside


# -- the static page in a browser -----------------------------------------------------------
def _screenshot(chromium: str, url: str, png: Path, size=SIZE) -> None:
    with tempfile.TemporaryDirectory() as profile:
        cmd = [
            chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
            "--no-first-run", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", f"--user-data-dir={profile}",
            "--use-angle=swiftshader", "--enable-unsafe-swiftshader",  # WebGL on the CPU
            "--hide-scrollbars", f"--window-size={size[0]},{size[1]}",
            "--virtual-time-budget=5000", f"--screenshot={png}", url,
        ]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert png.is_file(), f"chromium wrote no screenshot (exit {r.returncode}): {r.stderr[-2000:]}"


def _is_arm(img: np.ndarray) -> np.ndarray:
    return np.max(np.abs(img - np.array(viz.ARM_RGBA[:3])), axis=-1) < 0.15


def _is_obstacle(img: np.ndarray) -> np.ndarray:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r > 0.45) & (g < 0.2) & (b < 0.2)


def _window(mask: np.ndarray, uv, half: int = 2) -> np.ndarray:
    u, v = int(round(uv[0])), int(round(uv[1]))
    return mask[max(v - half, 0):v + half + 1, max(u - half, 0):u + half + 1]


@pytest.mark.browser
def test_html_export_draws_arm_and_obstacle_where_they_are(cli, runs, tmp_path):
    """The exported page, paused at SHOT_T, draws the arm and the obstacle in place.

    The blue arm and the red obstacle are at the pixels their world positions project to.
    """
    import matplotlib.image as mpimg
    import pinocchio as pin

    chromium = _chromium()
    if chromium is None:
        pytest.skip("no chromium: neither `chromium` on PATH nor /usr/bin/chromium")
    run = runs / "obstacle-no-avoidance"
    page = tmp_path / "replay.html"
    r = cli("replay", run, "--html", page)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(page) and page.stat().st_size > 100_000
    png = tmp_path / "shot.png"
    _screenshot(chromium, f"{page.resolve().as_uri()}#t={SHOT_T}", png)
    img = mpimg.imread(str(png))[..., :3].astype(float)
    H, W = img.shape[:2]
    assert (W, H) == SIZE
    arm, red = _is_arm(img), _is_obstacle(img)

    rp = viz.Replay(run, ghost=paper.ghost_run(run))  # as the command has it: the same view
    k = int(np.argmin(np.abs(rp.arrays["t"] - SHOT_T)))
    q = rp.arrays["q"][k]
    model, vmodel = rp.robot.model, rp.robot.visual_model
    data, vdata = model.createData(), pin.GeometryData(vmodel)
    pin.forwardKinematics(model, data, q)
    pin.updateGeometryPlacements(model, data, vmodel, vdata)

    # Each link: points along its box's long axis, on the face towards the camera.
    n_links, arm_area = 0, 0.0
    for i, go in enumerate(vmodel.geometryObjects):
        if go.parentJoint == 0:
            continue
        half = np.asarray(go.geometry.halfSide)
        M = vdata.oMg[i]
        pts = [M.act(np.array([0.0, f * half[1], half[2]])) for f in (-0.6, -0.3, 0, 0.3, 0.6)]
        for uv in rp.project(np.array(pts), W, H):
            assert 0 <= uv[0] < W and 0 <= uv[1] < H
            assert _window(arm, uv).mean() > 0.5, f"{go.name}: no arm colour at {uv}"
        ends = rp.project(np.array([M.act(np.array([0, s * half[1], 0])) for s in (-1, 1)]),
                          W, H)
        px_per_m = np.linalg.norm(ends[1] - ends[0]) / (2 * half[1])
        arm_area += (2 * half[0] * px_per_m) * (2 * half[1] * px_per_m)
        n_links += 1
    assert n_links == 3
    assert 0.6 * arm_area < arm.sum() < 1.5 * arm_area

    # The obstacle: a red disc of its radius around its projected centre.
    c, radius = rp.arrays["obstacle_true"][k, 0], float(rp.arrays["obstacle_radius"][0])
    uc = rp.project(c, W, H)[0]
    r_px = np.linalg.norm(rp.project(c + [radius, 0, 0], W, H)[0] - uc)
    for a in np.linspace(0, 2 * np.pi, 8, endpoint=False):
        p = c + 0.6 * radius * np.array([np.cos(a), np.sin(a), 0.8])  # on the sphere
        assert _window(red, rp.project(p, W, H)[0], 1).mean() > 0.5, f"no obstacle at {a:.2f}"
    vs, us = np.nonzero(red)
    assert len(us) > 0.6 * math.pi * r_px**2
    assert np.hypot(us.mean() - uc[0], vs.mean() - uc[1]) < 3
    assert np.max(np.hypot(us - uc[0], vs - uc[1])) < r_px + 4
    # ... and the two colours in distinct places: no arm colour on the obstacle's disc.
    va, ua = np.nonzero(arm)
    assert np.min(np.hypot(ua - uc[0], va - uc[1])) > r_px


# -- the live server ------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> list[str]:
    """Bound addresses (hex, as in /proc/net/tcp*) of the sockets listening on ``port``."""
    found = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.rsplit(":", 1)
            if state == "0A" and int(p, 16) == port:
                found.append(addr)
    return found


def _read_line(proc: subprocess.Popen, timeout: float) -> str:
    import selectors

    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    if not sel.select(timeout):
        raise AssertionError("the replay server printed nothing")
    return proc.stdout.readline()


async def _scene_messages(port: int, limit: int = 5000) -> list[str]:
    """Connect as the viewer page does; the commands received until both the animation
    and an object of the slave arm have come.

    The command prints the address before it loads the scene, so a viewer that connects
    early gets part of the scene at once (in the server's order, which may put the
    animation first) and the rest as it is sent.
    """
    import tornado.websocket
    import umsgpack

    ws = await tornado.websocket.websocket_connect(f"ws://127.0.0.1:{port}/",
                                                   max_message_size=64 << 20)
    types: list[str] = []
    try:
        while len(types) < limit:
            msg = await asyncio.wait_for(ws.read_message(), 10)
            if msg is None:
                break
            cmd = umsgpack.unpackb(msg)
            types.append(f"{cmd['type']} {cmd.get('path', '')}")
            if any(t.startswith("set_animation") for t in types) and any(
                    "/meshcat/wholearm/slave/" in t for t in types):
                break
    finally:
        ws.close()
    return types


def test_replay_server_is_local_only_and_stops_on_ctrl_c(cli, runs):
    port = _free_port()
    proc = cli.popen("replay", runs / "obstacle-no-avoidance", "--port", port)
    try:
        url = _read_line(proc, 60).strip()
        assert url == f"http://127.0.0.1:{port}/static/"
        with urllib.request.urlopen(url, timeout=10) as resp:
            assert resp.status == 200 and b"MeshCat" in resp.read()
        # Bound to the loopback address only: no socket on the wildcard or another address
        # (so none of the machine's other addresses answers), and 127.0.0.2, another local
        # address, is refused.
        bound = _listening(port)
        if bound:
            assert bound == ["0100007F"], bound
        with socket.socket() as s, pytest.raises(OSError):
            s.settimeout(3)
            s.connect(("127.0.0.2", port))
        # A viewer that connects gets the scene: the animation and the arm.
        types = asyncio.run(_scene_messages(port))
        assert any(t.startswith("set_animation") for t in types), types
        assert any("/meshcat/wholearm/slave/" in t for t in types), types
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
        assert time.monotonic() - t0 < 5
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode in (0, 130), err
    assert "Traceback" not in err, err
    assert "viewer stopped" in err


def test_no_wait_exits_at_once(cli, runs):
    r = cli("replay", runs / "no-obstacle", "--port", _free_port(), "--no-wait", timeout=60)
    assert r.returncode == 0, r.stderr
    assert re.fullmatch(r"http://127\.0\.0\.1:\d+/static/", r.stdout.strip())


# -- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize("extra", [[], ["--html", "out.html"]])
def test_missing_run_folder_is_a_one_line_error(cli, tmp_path, extra):
    # Started in tmp_path itself: the relative out.html would land there.
    r = subprocess.run([*cli.cmd, "replay", str(tmp_path / "no-such-run"), *extra],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wholearm: error:"), r.stderr
    assert "no-such-run" in lines[0]
    assert not (tmp_path / "out.html").exists()


def test_empty_time_range_is_a_one_line_error(cli, runs):
    r = cli("replay", runs / "no-obstacle", "--start", 50, "--html", os.devnull, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()]
    assert "empty time range" in r.stderr


@pytest.mark.parametrize("breaker, needles", BROKEN_ARRAYS)
def test_arrays_that_are_not_a_run_are_refused_as_plot_refuses_them(cli, runs, tmp_path,
                                                                     breaker, needles):
    run = tmp_path / "run"
    run.mkdir()
    for f in ("scenario.toml", "run.npz", "metrics.json"):
        (run / f).write_bytes((runs / "obstacle-no-avoidance" / f).read_bytes())
    breaker(run)
    with pytest.raises(io.RunFolderError) as info:
        viz.Replay(run)
    for n in needles:
        assert n in str(info.value), (n, str(info.value))
    page = tmp_path / "out.html"
    one_line_error(cli("replay", run, "--html", page, timeout=60), *needles)
    assert not page.exists()
