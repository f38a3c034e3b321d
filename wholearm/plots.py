"""Figures in the style of the paper's Fig. 2-4 (matplotlib, optional extra ``plot``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .exceptions import WholearmError


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise WholearmError(
            "plotting needs matplotlib: install it with `pip install wholearm[plot]`"
        ) from None
    return plt


def fig2_trajectories(runs: dict[str, dict], path: Path) -> Path:
    """Fig. 2: master and slave Cartesian trajectories, one panel per run."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(runs), figsize=(5.5 * len(runs), 4.2), squeeze=False)
    for ax, (label, a) in zip(axes[0], runs.items(), strict=True):
        ax.plot(a["x_master"][:, 0], a["x_master"][:, 1], "k-", lw=1.0, label="master X_m")
        ax.plot(a["x_slave"][:, 0], a["x_slave"][:, 1], "r--", lw=0.8, label="slave X_s")
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle("Fig. 2: master-slave Cartesian trajectories")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig3_errors(runs: dict[str, dict], path: Path) -> Path:
    """Fig. 3: slave Cartesian errors e_c (7) over time."""
    plt = _plt()
    m = next(iter(runs.values()))["x_master"].shape[1]
    fig, axes = plt.subplots(m, 1, figsize=(9, 2.4 * m), sharex=True, squeeze=False)
    names = "xyz"
    for label, a in runs.items():
        e = a["x_master"] - a["x_slave"]
        for i in range(m):
            axes[i, 0].plot(a["t"], 1000 * e[:, i], lw=0.8, label=label)
    for i in range(m):
        axes[i, 0].set_ylabel(f"e_{names[i]} [mm]")
        axes[i, 0].grid(alpha=0.3)
        axes[i, 0].set_ylim(-15, 15)
    axes[-1, 0].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    fig.suptitle("Fig. 3: slave Cartesian errors (first 2 s: initial transient, clipped)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig4_configurations(robot, runs: dict[str, dict], path: Path, n_snap: int = 8) -> Path:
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
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title("Fig. 4: slave configurations (darker = later) and obstacle (grey)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_run(run_dir: str | Path, out: str | Path | None = None) -> list[Path]:
    """Fig. 2-4 for one run folder (and its sibling runs, if a comparison folder)."""
    from .io import read_run
    from .robot import load_robot

    d = Path(run_dir)
    sc, arrays, _ = read_run(d)
    r = sc["robot"]
    robot = load_robot(r["model"], gravity=r["gravity"], armature=r["armature"],
                       tip_frame=r.get("tip_frame"), link_frames=r.get("link_frames"),
                       task_axes=r.get("task_axes"))
    out = Path(out) if out else d
    out.mkdir(parents=True, exist_ok=True)
    runs = {sc.get("name", d.name): arrays}
    return [
        fig2_trajectories(runs, out / "fig2_trajectories.png"),
        fig3_errors(runs, out / "fig3_errors.png"),
        fig4_configurations(robot, runs, out / "fig4_configurations.png"),
    ]
