"""Reproducing the paper: the runs of Sec. VI, their figures and a summary table."""

from __future__ import annotations

import copy
from importlib import resources
from pathlib import Path
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from .scenario import build, resolve

if TYPE_CHECKING:
    from .robot import Robot

#: The runs the paper's figures show, when present in a folder of runs.
FIGURE_RUNS = ("no-obstacle", "obstacle-no-avoidance", "obstacle-paper-parameters",
               "obstacle-recommended")
#: The run without obstacle that the replay of a run with one shows as a ghost.
GHOST_RUN = "no-obstacle"

#: Claims of the paper checked for every run (metric, test, wording).
CLAIMS = (
    ("run completed", lambda m: m.get("completed", True)),
    ("no collision", lambda m: not m["collided"]),
    ("tracking rms <= 3 mm", lambda m: m["tracking_rms_m"] is not None
     and m["tracking_rms_m"] <= 3e-3),
    ("tracking max <= 15 mm", lambda m: m["tracking_max_m"] is not None
     and m["tracking_max_m"] <= 15e-3),
    ("joints inside +-q*", lambda m: m["joints_inside_limits"]),
    ("torques inside limits", lambda m: m["torques_inside_limits"]),
    ("finite", lambda m: m["finite"]),
)


def paper_scenario() -> dict:
    """The packaged paper scenario (raw TOML, unresolved)."""
    import tomllib

    text = (resources.files("wholearm") / "scenarios" / "paper-meca.toml").read_text("utf-8")
    return tomllib.loads(text)


def paper_runs() -> dict[str, dict]:
    """The runs of the reproduction: name -> raw scenario."""
    from .avoidance import REGISTRY

    base = paper_scenario()
    runs: dict[str, dict] = {}
    free = copy.deepcopy(base)
    free.pop("obstacle", None)
    free["name"] = "no-obstacle"
    runs["no-obstacle"] = free
    hit = copy.deepcopy(base)
    hit["name"] = "obstacle-no-avoidance"
    runs["obstacle-no-avoidance"] = hit
    if "gradient-flow" in REGISTRY:
        printed = copy.deepcopy(base)
        printed["name"] = "obstacle-paper-parameters"
        printed["controller"]["avoidance"] = "gradient-flow"
        printed["controller"]["gradient_flow"] = {"preset": "paper"}
        runs["obstacle-paper-parameters"] = printed
        rec = copy.deepcopy(base)
        rec["name"] = "obstacle-recommended"
        rec["controller"]["avoidance"] = "gradient-flow"
        runs["obstacle-recommended"] = rec
        recfree = copy.deepcopy(free)
        recfree["name"] = "no-obstacle-recommended"
        recfree["controller"]["avoidance"] = "gradient-flow"
        runs["no-obstacle-recommended"] = recfree
    literal = copy.deepcopy(free)
    literal["name"] = "no-obstacle-literal-5"
    literal["controller"]["gravity_compensation"] = False
    runs["no-obstacle-literal-5"] = literal
    return runs


def summary_table(results: dict[str, dict]) -> str:
    """Markdown table: runs x metrics, and which of the paper's claims each run meets."""
    def mm(x: float | None) -> str:
        return "-" if x is None else f"{1000 * x:.2f}"

    lines = [
        "| run | collided | min clearance [mm] | per link [mm] | rms [mm] | max [mm] | "
        "min joint margin [rad] | max abs tau [N m] | saturated | realtime x | claims met |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, m in results.items():
        met = [c for c, f in CLAIMS if f(m)]
        missed = [c for c, f in CLAIMS if not f(m)]
        claims = "all" if not missed else "misses: " + ", ".join(missed)
        per = ", ".join(mm(x) for x in m.get("min_clearance_per_link_m", [])) or "-"
        lines.append(
            f"| {name} | {m['collided']} | {mm(m.get('min_clearance_m'))} | {per} | "
            f"{mm(m['tracking_rms_m'])} | {mm(m['tracking_max_m'])} | "
            f"{m['min_joint_margin_rad']:.3f} | "
            f"{', '.join(f'{x:.2f}' for x in m['max_abs_torque_nm'])} | "
            f"{100 * m['saturated_fraction']:.1f}% | {m['realtime_factor']:.1f} | {claims} |"
        )
        _ = met
    return "\n".join(lines) + "\n"


def reproduce(out: str | Path, progress: Callable[[str, int], Any] | None = None,
              only: list[str] | None = None,
              duration: float | None = None) -> dict[str, dict]:
    """Run the reproduction into ``out``; returns name -> metrics.

    ``progress(label, steps)``, if given, returns the ``on_step`` callback of each run.

    A run interrupted with Ctrl-C or failing half way keeps its folder; the summary and the
    figures are still written for the runs done.
    """
    from .exceptions import ScenarioError
    from .io import prepare_out, to_json, write_run, write_text

    runs = paper_runs()
    if only is not None:
        if not only:
            raise ScenarioError("only", f"give at least one run; runs: {', '.join(runs)}")
        for name in only:
            if name not in runs:
                raise ScenarioError("only", f"unknown run '{name}'; runs: {', '.join(runs)}")
    out = prepare_out(out)
    results: dict[str, dict] = {}
    arrays: dict[str, dict] = {}
    robot = None
    for name, raw in runs.items():
        if only and name not in only:
            continue
        if duration is not None:
            raw["duration"] = duration
        try:
            sc = resolve(raw)
            sim = build(sc)
        except KeyboardInterrupt:
            break
        robot = sim.robot
        res = sim.run(on_step=progress(f"{name:>26s}", sim.steps) if progress else None)
        write_run(out / name, sc, res)
        results[name] = res.metrics
        arrays[name] = res.arrays
        write_text(out / "summary.md", _summary_md(results))
        if not res.completed:
            break
    write_text(out / "metrics.json", to_json(results, indent=2) + "\n")
    try:
        figures(robot, arrays, out)
    except Exception as exc:  # plotting is optional; the numbers are already written
        (out / "figures-error.txt").write_text(str(exc) + "\n", encoding="utf-8")
    return results


def _summary_md(results: dict[str, dict]) -> str:
    head = (
        "# Reproduction of AMCA 2009, Sec. VI\n\n"
        "Scenario: the master writes \"meca\" for 60 s; an obstacle (radius 20 mm) approaches "
        "the second link. Clearances are obstacle surface to link surface (coal, link boxes "
        "25 mm x 9.525 mm); tracking after 2 s.\n\n"
        "The paper's claims: no collision, small Cartesian errors (here: rms <= 3 mm, "
        "max <= 15 mm), joints inside +-q*, torques inside their limits.\n\n"
    )
    return head + summary_table(results)


def figures(robot: Robot | None, arrays: dict[str, dict[str, np.ndarray]], out: Path) -> bool:
    """Fig. 2-4 of the reproduction from its runs' arrays (name -> arrays).

    Draws them when ``arrays`` holds at least one of :data:`FIGURE_RUNS`; returns whether
    it did. :func:`wholearm.plots.plot_run` takes this function as its ``figures``.
    """
    from .plots import fig2_trajectories, fig3_errors, fig4_configurations

    pick = {k: v for k, v in arrays.items() if k in FIGURE_RUNS}
    if not pick or robot is None:
        return False
    fig2_trajectories({k: v for k, v in pick.items() if k != "obstacle-no-avoidance"}
                      or pick, out / "fig2_trajectories.png")
    fig3_errors(pick, out / "fig3_errors.png")
    four = {k: v for k, v in pick.items() if k in ("no-obstacle", "obstacle-recommended",
                                                   "obstacle-no-avoidance")}
    fig4_configurations(robot, four or pick, out / "fig4_configurations.png")
    return True


def plot(run_dir: str | Path, out: str | Path | None = None) -> list[Path]:
    """Fig. 2-4 as ``wholearm plot`` draws them: the paper's for a :func:`reproduce` folder.

    :func:`wholearm.plots.plot_run` with :func:`figures` as its ``figures``.
    """
    from .plots import plot_run

    return plot_run(run_dir, out, figures=figures)


def ghost_run(run_dir: str | Path) -> Path | None:
    """The run to draw as a ghost in the replay of ``run_dir``, or ``None``.

    For a run of a reproduction folder that has an obstacle: its sibling
    :data:`GHOST_RUN`, the same task without the obstacle, when that folder holds a run.
    """
    import tomllib

    d = Path(run_dir)
    ghost = d.parent / GHOST_RUN
    if not (ghost / "run.npz").is_file() or not d.is_dir() or ghost.resolve() == d.resolve():
        return None
    try:
        scenario = tomllib.loads((d / "scenario.toml").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None  # not a run folder: the replay itself says so
    return ghost if scenario.get("obstacle") else None
