"""The writing task: smooth in time, any text, pen-up moves."""

from __future__ import annotations

import numpy as np
import pytest

from wholearm.exceptions import ParameterError
from wholearm.task import text_strokes, waypoint_path, writing_path

DT = 0.002


def test_meca_path_starts_at_master_initial_position_and_is_c2():
    p = writing_path("meca", duration=60.0)
    t = np.arange(0, 60.0 + DT / 2, DT)
    X, V, A, down = p.sample(t)
    assert np.allclose(X[0], [0.25, -0.26, 0.0])
    assert np.allclose(X[: int(3.0 / DT)], X[0])  # held at the start
    # Continuity: finite differences of the sampled path agree with V and A, and the
    # sample-to-sample jumps of V and A are O(dt) (no step in velocity or acceleration).
    assert np.max(np.abs(np.diff(X, axis=0) / DT - 0.5 * (V[1:] + V[:-1]))) < 1e-3
    assert np.max(np.abs(np.diff(V, axis=0))) < 50 * DT * np.max(np.abs(A)) + 1e-9
    jerk = np.abs(np.diff(A, axis=0)) / DT
    assert np.percentile(jerk, 99.9) < 500.0
    assert np.max(np.linalg.norm(V, axis=1)) < 0.2  # a hand's writing speed [m/s]
    # Six pen-down strokes for "meca", pen-up moves lift off the board along z.
    starts = np.count_nonzero(np.diff(down.astype(int)) == 1)
    assert starts == len(text_strokes("meca")) == 6
    assert np.allclose(X[down, 2], 0.0) and X[~down, 2].max() > 0.005


def continuity(path, duration: float) -> dict[str, float]:
    """How far the path is from C2, measured three ways.

    * ``v_fd``, ``a_fd``: largest gap between the analytic velocity (acceleration) and the
      central difference of the sampled position (velocity), at dt = 2 ms, and the ratio
      of that gap to the one at dt = 0.2 ms. A jump of size d gives a gap of about d / 2 at
      every dt (ratio 1); a continuous V, whose derivative A is continuous, gives O(dt^2)
      (ratio 100); a continuous A with a kinked jerk (the B-splines' knots) gives O(dt)
      (ratio 10).
    * ``dx_join``, ``dv_join``, ``da_join``: jumps across every segment join, 1 ns either
      side, and ``v_join``, ``a_join``: the velocity and acceleration there (the quintic
      time law brings each segment to rest at its ends).
    * ``jerk``: the largest sample-to-sample jerk at dt = 0.2 ms, everywhere.
    """
    out = {}
    gaps = {}
    for dt in (2e-3, 2e-4):
        t = np.arange(0.0, duration + dt / 2, dt)
        X, V, A, _ = path.sample(t)
        gaps[dt] = (np.max(np.abs((X[2:] - X[:-2]) / (2 * dt) - V[1:-1])),
                    np.max(np.abs((V[2:] - V[:-2]) / (2 * dt) - A[1:-1])))
    out["jerk"] = np.max(np.abs(np.diff(A, axis=0))) / dt
    out["v_fd"], out["a_fd"] = gaps[2e-3]
    out["v_fd_ratio"] = gaps[2e-3][0] / max(gaps[2e-4][0], 1e-300)
    out["a_fd_ratio"] = gaps[2e-3][1] / max(gaps[2e-4][1], 1e-300)
    joins = np.array(sorted({s.t0 for s in path.segments} | {s.t1 for s in path.segments}))
    Xm, Vm, Am, _ = path.sample(joins - 1e-9)
    Xp, Vp, Ap, _ = path.sample(joins + 1e-9)
    out["dx_join"] = np.max(np.abs(Xp - Xm))
    out["dv_join"] = np.max(np.abs(Vp - Vm))
    out["da_join"] = np.max(np.abs(Ap - Am))
    out["v_join"] = max(np.max(np.abs(Vm)), np.max(np.abs(Vp)))
    out["a_join"] = max(np.max(np.abs(Am)), np.max(np.abs(Ap)))
    return out


def assert_c2(c: dict, v_fd=1e-4, a_fd=0.05, jerk=100.0) -> dict[str, float]:
    """Check that the measures ``c`` of :func:`continuity` say C2.

    The orders and the joins, and gaps and jerk under the given bounds (defaults: the
    paper's "meca" in 60 s, writing at 0.05 m/s, up to 1.5 m/s^2).
    """
    assert c["v_fd_ratio"] > 50, c  # O(dt^2): no jump in V, nor in A
    assert c["a_fd_ratio"] > 5, c  # O(dt) at least: no jump in A
    assert c["dx_join"] < 1e-12 and c["dv_join"] < 1e-9 and c["da_join"] < 1e-6, c
    assert c["v_join"] < 1e-9 and c["a_join"] < 1e-6, c
    assert c["v_fd"] < v_fd and c["a_fd"] < a_fd, c  # [m/s], [m/s^2]
    assert c["jerk"] < jerk, c  # [m/s^3], the largest anywhere, not a percentile
    return c


@pytest.mark.parametrize(("make", "duration", "bounds"), [
    (lambda: writing_path("meca", duration=60.0), 60.0, {}),
    # 16 characters in 30 s: up to 50 m/s^2 and 1.1e4 m/s^3, but just as continuous.
    (lambda: writing_path("Hello, World 42!", duration=30.0, origin=(0.0, -0.35),
                          height=0.03), 30.0, {"v_fd": 0.02, "a_fd": 20.0, "jerk": 3e4}),
    (lambda: waypoint_path([[0, 0.25, -0.26], [2, 0.2, -0.3], [5, 0.1, -0.3]]), 6.0,
     {"v_fd": 1e-6, "a_fd": 1e-3, "jerk": 1.0}),
], ids=["meca", "hello-world", "waypoints"])
def test_velocity_and_acceleration_are_continuous_everywhere(make, duration, bounds):
    path = make()
    assert len(path.segments) >= 2
    assert_c2(continuity(path, duration), **bounds)


def test_the_continuity_check_catches_a_jump(monkeypatch):
    """Planted defects fail the check that the real path passes.

    A cubic time law (the acceleration jumps at every join) and a linear one (the velocity
    jumps).
    """
    import wholearm.task as task

    def cubic(tau):
        t = np.clip(tau, 0.0, 1.0)
        return t * t * (3 - 2 * t), 6 * t * (1 - t), 6 - 12 * t

    def linear(tau):
        t = np.clip(tau, 0.0, 1.0)
        return t, np.ones_like(t), np.zeros_like(t)

    for law, broken in ((cubic, "a_fd_ratio"), (linear, "v_fd_ratio")):
        monkeypatch.setattr(task, "_smoothstep", law)
        c = continuity(writing_path("meca", duration=60.0), 60.0)
        assert c[broken] < 2.0, (law.__name__, c)  # the gap does not shrink with dt
        with pytest.raises(AssertionError):
            assert_c2(c)


def test_any_text_and_bounds():
    p = writing_path("Hello, World 42!", duration=30.0, origin=(0.0, -0.35), height=0.03)
    X, _, _, down = p.sample(np.arange(0, 30, DT))
    w = X[down]
    assert w[:, 1].min() >= -0.35 - 1e-6 and w[:, 1].max() <= -0.32 + 1e-6
    with pytest.raises(ParameterError):
        writing_path("   ")
    with pytest.raises(ParameterError, match="font"):
        writing_path("abc", font="nosuchfont")


def test_waypoints_are_reached_on_time():
    p = waypoint_path([[0, 0.25, -0.26], [2, 0.2, -0.3], [5, 0.1, -0.3]])
    X, V, _, _ = p.sample(np.array([0.0, 2.0, 5.0, 9.0]))
    assert np.allclose(X[:, :2], [[0.25, -0.26], [0.2, -0.3], [0.1, -0.3], [0.1, -0.3]])
    assert np.allclose(V, 0.0)
    with pytest.raises(ParameterError):
        waypoint_path([[1, 0, 0], [0.5, 0, 0]])
