"""Figures in the style of the paper's Fig. 2-4 (matplotlib, optional extra ``plot``)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .exceptions import WholearmError
from .io import (
    RunFolderError,
    check_arrays,
    is_run_folder,
    prepare_out,
    read_run,
    run_folders,
    run_robot,
)

if TYPE_CHECKING:
    from .mapping import WorkspaceMap
    from .robot import Robot

#: Runs to draw: run name -> its arrays (as :func:`wholearm.io.read_run` gives them).
Runs = dict[str, dict[str, np.ndarray]]
#: A folder's own figures: ``(robot, runs, out) -> drew them``; see :func:`plot_run`.
FolderFigures = Callable[["Robot", Runs, Path], bool]


def _plt() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise WholearmError(
            "plotting needs matplotlib: install it with `pip install wholearm[plot]`"
        ) from None
    return plt


def _plane(ax: Any, adjustable: str) -> None:
    """Axes of the workspace plane: x, y in metres, equal scale, light grid."""
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable=adjustable)
    ax.grid(alpha=0.3)


def _save(plt: Any, fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig2_trajectories(runs: Runs, path: Path) -> Path:
    """Fig. 2: master and slave Cartesian trajectories, one panel per run."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(runs), figsize=(5.5 * len(runs), 4.2), squeeze=False)
    for ax, (label, a) in zip(axes[0], runs.items(), strict=True):
        ax.plot(a["x_master"][:, 0], a["x_master"][:, 1], "k-", lw=1.0, label="master X_m")
        ax.plot(a["x_slave"][:, 0], a["x_slave"][:, 1], "r--", lw=0.8, label="slave X_s")
        ax.set_title(label, fontsize=9)
        _plane(ax, "datalim")
        ax.legend(fontsize=8, loc="best")
    fig.suptitle("Fig. 2: master-slave Cartesian trajectories")
    return _save(plt, fig, path)


def fig3_errors(runs: Runs, path: Path) -> Path:
    """Fig. 3: slave Cartesian errors e_c (7) over time."""
    plt = _plt()
    m = next(iter(runs.values()))["x_master"].shape[1]
    fig, axes = plt.subplots(m, 1, figsize=(9, 2.4 * m), sharex=True, squeeze=False)
    names = "xyz"
    for label, a in runs.items():
        e = a["x_master"] - a["x_slave"]
        for i in range(m):
            axes[i, 0].plot(a["t"], 1000 * e[:, i], lw=0.8, label=label)
    # Limits from the errors after the 2 s start-up (the start itself is clipped).
    peak = 1.0
    for a in runs.values():
        after = a["t"] >= 2.0
        if after.any():
            peak = max(peak, 1000 * float(np.max(np.abs((a["x_master"] - a["x_slave"])[after]))))
    lim = 1.25 * peak
    for i in range(m):
        axes[i, 0].set_ylabel(f"e_{names[i]} [mm]")
        axes[i, 0].grid(alpha=0.3)
        axes[i, 0].set_ylim(-lim, lim)
    axes[-1, 0].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    fig.suptitle("Fig. 3: slave Cartesian errors (the start-up transient is clipped)")
    return _save(plt, fig, path)


def fig4_configurations(robot: Robot, runs: Runs, path: Path, n_snap: int = 8) -> Path:
    """Fig. 4: slave configurations with and without the obstacle, and the obstacle path."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 6))
    styles = ["-", "--", ":", "-."]
    colors = ["0.2", "tab:red", "tab:blue", "tab:green"]
    ref = next(iter(runs.values()))
    t = ref["t"]
    snaps = np.linspace(0, len(t) - 1, n_snap).astype(int)
    for j, (label, a) in enumerate(runs.items()):
        for s, k in enumerate(snaps):
            if k >= len(a["q"]):
                continue
            pts = robot.link_points(a["q"][k])
            ax.plot(pts[:, 0], pts[:, 1], styles[j % 4], color=colors[j % 4], lw=1.2,
                    marker="o", ms=2.5, alpha=0.35 + 0.65 * s / max(n_snap - 1, 1),
                    label=label if s == n_snap - 1 else None)
    for a in runs.values():
        ob = a["obstacle_true"]
        if ob.size:
            for o in range(ob.shape[1]):
                ax.plot(ob[:, o, 0], ob[:, o, 1], "k:", lw=1.0)
                r = float(a["obstacle_radius"][o])
                for k in snaps:
                    if k < len(ob):
                        ax.add_patch(plt.Circle(ob[k, o, :2], r, color="0.5", alpha=0.15))
                ax.add_patch(plt.Circle(ob[-1, o, :2], r, fill=False, color="k", lw=1.0))
            break
    ax.plot(ref["x_master"][:, 0], ref["x_master"][:, 1], color="tab:orange", lw=0.6,
            label="master X_m")
    _plane(ax, "box")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title("Fig. 4: slave configurations (darker = later) and obstacle (grey)")
    return _save(plt, fig, path)


def plot_run(run_dir: str | Path, out: str | Path | None = None,
             figures: FolderFigures | None = None) -> list[Path]:
    """Fig. 2-4 for one run folder, or for all the runs of a folder of runs (overlaid).

    The figures go to ``out`` (default: the folder itself); returns their paths.

    Args:
        run_dir: a run folder, or a folder of run folders.
        out: where the figures go.
        figures: for a folder of runs, draws the figures in its own way when it returns
            true: ``figures(robot, runs, out)`` with ``runs`` the arrays by run name.
            ``wholearm plot`` passes :func:`wholearm.paper.figures`, so that a folder
            written by ``wholearm reproduce-paper`` gets the same figures as that command
            draws (useful when matplotlib was missing then).

    Raises:
        RunFolderError: not a run folder, a corrupt file, or arrays that do not fit the robot.
        ScenarioError: the run's scenario.toml names an unknown robot or an invalid setting.
    """
    _plt()  # refuse at once, before any folder is made, when matplotlib is missing
    d = Path(run_dir)
    many = not is_run_folder(d) and bool(run_folders(d))
    dirs = run_folders(d) if many else [d]
    runs: Runs = {}
    robot: Robot | None = None
    first: tuple[Path, object, dict] = (d, None, {})
    for r in dirs:
        sc, arrays, _ = read_run(r)
        if robot is None:
            robot, first = run_robot(r, sc), (r, sc.get("robot"), sc)
        elif sc.get("robot") != first[1]:
            raise RunFolderError(f"{r} and {first[0]} simulate different robots; plot "
                                 "them one at a time")
        check_arrays(r, arrays, robot)
        runs[r.name if many else str(sc.get("name", r.name))] = arrays
    assert robot is not None  # dirs is never empty
    out = prepare_out(out if out else d)
    names = ("fig2_trajectories.png", "fig3_errors.png", "fig4_configurations.png")
    if robot.m == 3:  # a spatial task: the board's plane, 3-D postures, clearance in time
        from .scenario import build_mapping, resolve

        board = build_mapping(resolve(first[2]), robot)
        fig2_board(runs, board, out / names[0])
        fig3_errors(runs, out / names[1])
        fig4_spatial(robot, runs, out / names[2])
        fig_clearance(robot, runs, out / "clearance.png")
        return [out / n for n in (*names, "clearance.png")]
    if not (many and figures is not None and figures(robot, runs, out)):
        fig2_trajectories(runs, out / names[0])
        fig3_errors(runs, out / names[1])
        fig4_configurations(robot, runs, out / names[2])
    return [out / n for n in names]


# -- spatial runs --------------------------------------------------------------------------
def board_coordinates(x: np.ndarray, board: WorkspaceMap) -> np.ndarray:
    """Points ``(N, 3)`` of the slave's workspace in the board's frame ``(N, 3)`` [m]: along
    the master's x and y axes as the map lays them in the slave's workspace, and the pen's
    lift off the board (the map's offset is the board's origin)."""
    R = board.matrix / board.scale  # orthonormal: the board's axes in the slave's frame
    return (np.asarray(x, float) - np.asarray(board.offset)) @ R


def fig2_board(runs: Runs, board: WorkspaceMap, path: Path) -> Path:
    """Fig. 2 of a spatial run: the master's and the slave's paths in the board's plane."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(runs), figsize=(5.5 * len(runs), 4.2), squeeze=False)
    for ax, (label, a) in zip(axes[0], runs.items(), strict=True):
        m, s = board_coordinates(a["x_master"], board), board_coordinates(a["x_slave"], board)
        ax.plot(m[:, 0], m[:, 1], "k-", lw=1.0, label="master X_m")
        ax.plot(s[:, 0], s[:, 1], "r--", lw=0.8, label="slave X_s")
        ax.set_title(f"{label} ({board.board} board)", fontsize=9)
        ax.set_xlabel("board u [m]")
        ax.set_ylabel("board v [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle("Fig. 2: master-slave paths in the board's plane")
    return _save(plt, fig, path)


def fig4_spatial(robot: Robot, runs: Runs, path: Path, n_snap: int = 8) -> Path:
    """Fig. 4 of a spatial run: the arm's link frames at ``n_snap`` instants in 3-D
    (darker = later), the tip's path, and the obstacles' paths and last positions."""
    plt = _plt()
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    colors = ["0.2", "tab:red", "tab:blue", "tab:green"]
    pts_all = []
    for j, (label, a) in enumerate(runs.items()):
        snaps = np.linspace(0, len(a["q"]) - 1, n_snap).astype(int)
        for s, k in enumerate(snaps):
            p = robot.link_points(a["q"][k])
            pts_all.append(p)
            ax.plot(p[:, 0], p[:, 1], p[:, 2], "-o", color=colors[j % 4], ms=2, lw=1.2,
                    alpha=0.35 + 0.65 * s / max(n_snap - 1, 1),
                    label=label if s == n_snap - 1 else None)
        x = a["x_slave"]
        ax.plot(x[:, 0], x[:, 1], x[:, 2], color="tab:orange", lw=0.6)
        ob, rad = a["obstacle_true"], a["obstacle_radius"]
        seg = a.get("obstacle_segment")
        for o in range(ob.shape[1]):
            ax.plot(ob[:, o, 0], ob[:, o, 1], ob[:, o, 2], "k:", lw=0.8)
            dia = 72 * 6 * float(rad[o])  # [pt] a marker about the obstacle's size
            if seg is not None and np.any(seg[o] != 0):  # a capsule: its axis, as thick
                ends = ob[-1, o] + np.outer((-1.0, 1.0), seg[o])
                ax.plot(*ends.T, color="0.5", alpha=0.4, solid_capstyle="round", lw=dia)
                pts_all.append(ends)
            else:
                ax.scatter(*ob[-1, o], s=dia ** 2, color="0.5", alpha=0.4)
            pts_all.append(ob[:, o])
    P = np.concatenate(pts_all)
    lo, hi = P.min(axis=0), P.max(axis=0)
    c, h = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 0.05)
    ax.set_xlim(c[0] - h, c[0] + h)
    ax.set_ylim(c[1] - h, c[1] + h)
    ax.set_zlim(c[2] - h, c[2] + h)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title("Fig. 4: the arm (darker = later), tip path (orange), obstacles (grey)")
    return _save(plt, fig, path)


def clearance_curve(robot: Robot, a: dict[str, np.ndarray],
                    samples: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """A run's instants (up to ``samples`` of them) and its smallest clearance there [m]:
    the metrics' query, on the recorded obstacles (capsules with their half-axes)."""
    from .metrics import clearances

    every = max(1, len(a["t"]) // samples)
    c = clearances(robot, a["q"], a["obstacle_true"], a["obstacle_radius"], every=every,
                   segments=a.get("obstacle_segment"))
    k = np.arange(0, len(a["t"]), every)
    return a["t"][k], c[k].min(axis=(1, 2))


def fig_clearance(robot: Robot, runs: Runs, path: Path, samples: int = 400) -> Path:
    """Each run's smallest clearance over time (coal's, the metrics' query), on up to
    ``samples`` instants, with zero (contact) marked."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 3.2))
    for label, a in runs.items():
        if not a["obstacle_radius"].size:
            continue
        t, c = clearance_curve(robot, a, samples)
        ax.plot(t, 1000 * c, lw=0.9, label=label)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("min clearance [mm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title("Clearance: the nearest link to the nearest obstacle")
    return _save(plt, fig, path)
