"""``wholearm compare``: every method on every counted scenario of a suite, side by side.

Each method is run with :func:`wholearm.suite.runner.run` into ``OUT/<method>/`` (so a
stopped comparison resumes where it stopped), with every controller step timed. The
results are gathered into

* ``OUT/compare.csv``: one row per method and scenario, the suite's columns
  (:data:`~wholearm.suite.runner.SUITE_COLUMNS`) plus ``step_mean_us`` and ``step_p99_us``,
  the mean and 99th percentile of the controller's step (:meth:`Controller.step`, which
  includes the previous period's ``advance``) over the run, its first step (which loads
  the compiled kernels) left out;
* ``OUT/compare.md``: per method, the success rate, the failures by cause, the median and
  worst clearance and tracking, the saturation time, the joint margin and the step time;
* with matplotlib (the ``plot`` extra), ``OUT/success_vs_obstacle_speed.png``,
  ``OUT/success_vs_camera_fault.png`` and ``OUT/tracking_vs_clearance.png``.

A method is a registered avoidance name, or ``gradient-flow:PRESET`` for one of the
gradient flow's presets (``gradient-flow`` alone is its default preset).
"""

from __future__ import annotations

import functools
import json
import math
import statistics
import time
from collections.abc import Sequence
from pathlib import Path

from ..exceptions import ScenarioError
from ..schema import finite
from .report import CAUSES
from .runner import STEP_TIME_FILE, SUITE_COLUMNS, SuiteInterrupted, _run_one, check_run, run

#: compare.csv's columns: the suite's, then the step times.
COMPARE_COLUMNS = (*SUITE_COLUMNS, "step_mean_us", "step_p99_us")
#: The methods the README's table compares, in its order.
DEFAULT_METHODS = ("none", "potential-field", "null-space", "cbf-qp", "gradient-flow:paper",
                   "gradient-flow:gradient", "gradient-flow:recommended")
#: Bins of the scenario's largest obstacle speed [m/s] in the figure and the table.
SPEED_BINS = (0.0, 0.02, 0.1, 0.2, math.inf)


def parse_method(text: str) -> tuple[str, list[str]]:
    """``NAME`` or ``gradient-flow:PRESET`` as (avoidance, overrides).

    Raises:
        ScenarioError: an unknown method or preset (``--methods``).
    """
    from ..avoidance import REGISTRY, choices
    from ..avoidance.gradient_flow import PRESETS

    name, _, preset = text.strip().partition(":")
    if name not in REGISTRY:
        raise ScenarioError("--methods", f"unknown method '{name}'; choices: "
                            f"{', '.join(choices())} (gradient-flow:PRESET for a preset)")
    if not preset:
        return name, []
    if name != "gradient-flow":
        raise ScenarioError("--methods", f"'{text}': only gradient-flow has presets")
    if preset not in PRESETS:
        raise ScenarioError("--methods", f"unknown preset '{preset}' of gradient-flow; "
                            f"choices: {', '.join(PRESETS)}")
    return name, [f'controller.gradient_flow.preset="{preset}"']


def parse_methods(methods: str | Sequence[str]) -> list[str]:
    """The list of ``--methods`` (comma-separated text or a sequence), checked, no repeats.

    Raises:
        ScenarioError: empty, repeated or unknown.
    """
    items = methods.split(",") if isinstance(methods, str) else list(methods)
    items = [m.strip() for m in items if m.strip()]
    if not items:
        raise ScenarioError("--methods", "no method given; e.g. none,potential-field,"
                            "gradient-flow:recommended")
    if len(set(items)) != len(items):
        raise ScenarioError("--methods", f"a method is repeated in {','.join(items)}")
    for m in items:
        parse_method(m)
    return items


def _folder(method: str) -> str:
    return method.replace(":", "-")


def _step_times(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / STEP_TIME_FILE).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return {}


def compare(suite_dir: str | Path, out: str | Path, methods: str | Sequence[str],
            jobs: int = 1, progress: bool | None = None,
            first: int | None = None) -> list[dict]:
    """Run every method on the suite's counted scenarios; write compare.csv, .md, figures.

    ``first``: only the first ``first`` counted scenarios (index order).

    Returns:
        the rows of compare.csv (method as given, e.g. ``gradient-flow:paper``).

    Raises:
        ScenarioError: a bad method or ``jobs``, or a scenario that does not resolve or
            build with a method (every method is checked before anything runs).
        SuiteError: not a suite folder, a bad index, no counted scenario, or an
            ``OUT/<method>`` of another configuration.
        SuiteInterrupted: Ctrl-C; the methods finished so far are in compare.csv.
    """
    from ..io import prepare_out

    items = parse_methods(methods)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ScenarioError("--jobs", f"must be a positive integer, got {jobs!r}")
    for m in items:  # every method's scenarios, before the first method runs
        name, overrides = parse_method(m)
        check_run(suite_dir, method=name, overrides=overrides, first=first)
    out = prepare_out(out)
    t0 = time.perf_counter()
    rows: list[dict] = []
    timed = functools.partial(_run_one, step_times=True)
    for i, m in enumerate(items):
        name, overrides = parse_method(m)
        d = out / _folder(m)
        try:
            got = run(suite_dir, d, method=name, overrides=overrides, jobs=jobs,
                      progress=progress, job=timed, first=first,
                      label=f"compare {i + 1}/{len(items)} {m}")
        except SuiteInterrupted as exc:
            _write(out, rows, items[:i], suite_dir, time.perf_counter() - t0)
            raise SuiteInterrupted(f"{exc.message}; compare.csv holds the methods before "
                                   f"{m}", rows, exc.terminated) from None
        for r in got:
            r["method"] = m
            r.update({k: _step_times(d / "runs" / str(r["scenario"])).get(k)
                      for k in ("step_mean_us", "step_p99_us")})
            rows.append(r)
    _write(out, rows, items, suite_dir, time.perf_counter() - t0)
    return rows


def _write(out: Path, rows: list[dict], items: list[str], suite_dir, wall: float) -> None:
    from .table import write_csv

    write_csv(out / "compare.csv", rows, COMPARE_COLUMNS)
    (out / "compare.md").write_text(report(rows, items, str(suite_dir), wall),
                                    encoding="utf-8")
    figures(rows, items, out)


# -- the report -----------------------------------------------------------------------------
def _num(rows: list[dict], col: str) -> list[float]:
    return [float(r[col]) for r in rows if isinstance(r.get(col), int | float)
            and not isinstance(r.get(col), bool) and finite(r[col])]


def _med(x: list[float], scale: float = 1.0, fmt: str = ".1f") -> str:
    return format(scale * statistics.median(x), fmt) if x else "-"


def _worst(x: list[float], low: bool, scale: float = 1.0, fmt: str = ".1f") -> str:
    return format(scale * (min(x) if low else max(x)), fmt) if x else "-"


def summary(rows: list[dict], method: str) -> dict:
    """The figures of one method over its counted rows (what compare.md's table shows)."""
    mine = [r for r in rows if r.get("method") == method and r.get("counted")]
    ok = sum(1 for r in mine if r.get("success"))
    causes = {c: sum(1 for r in mine if r.get("failure") == c) for c in CAUSES}
    return {"method": method, "n": len(mine), "success": ok,
            "rate": ok / len(mine) if mine else math.nan, "causes": causes,
            "clearance": _num(mine, "min_clearance_m"), "rms": _num(mine, "tracking_rms_m"),
            "tmax": _num(mine, "tracking_max_m"), "sat": _num(mine, "saturated_fraction"),
            "margin": _num(mine, "min_joint_margin_rad"), "step": _num(mine, "step_mean_us"),
            "p99": _num(mine, "step_p99_us")}


def _speed_bin(v) -> int | None:
    if not isinstance(v, int | float):
        return None
    for i in range(len(SPEED_BINS) - 1):
        if SPEED_BINS[i] <= v < SPEED_BINS[i + 1]:
            return i
    return None


def _bin_label(i: int) -> str:
    lo, hi = SPEED_BINS[i], SPEED_BINS[i + 1]
    return f">= {lo:g}" if math.isinf(hi) else f"{lo:g}-{hi:g}"


def _rate(rows: list[dict]) -> str:
    return f"{sum(1 for r in rows if r.get('success'))}/{len(rows)}" if rows else "-"


def _table(header: list[str], body: list[list[str]]) -> list[str]:
    """The lines of a Markdown table: the header, its separator, one line per row of cells
    (as many as the header's, even with no column besides the first)."""
    def line(cells: list[str]) -> str:
        return "| " + " | ".join(cells) + " |"

    return [line(header), "|" + "---|" * len(header), *(line(r) for r in body)]


def report(rows: list[dict], items: list[str], suite: str, wall_s: float) -> str:
    """compare.md: the per-method table, the failures by cause, success by condition."""
    S = [summary(rows, m) for m in items]
    n = max((s["n"] for s in S), default=0)
    lines = [f"# Comparison on {suite}", "",
             f"{n} counted scenarios, {len(items)} methods; `wholearm compare` "
             f"(this call: {wall_s / 60:.0f} min; finished runs are read, not run again). "
             "Success: the suite's rule (README, \"Running a "
             "suite\"). Clearance: the smallest over the run; tracking: after settle_s; "
             "saturation: the fraction of the run with a joint at its effort limit; joint "
             "margin: the smallest distance to a joint limit; step: the controller's "
             "`Controller.step` (mean over each run, then the median over runs; p99: the "
             "largest of the runs' 99th percentiles), wall-clock time, so a busy machine "
             "inflates it.", "",
             "| method | success | median / worst clearance [mm] | median / worst tracking "
             "rms [mm] | median / worst tracking max [mm] | median / worst saturated [%] | "
             "median / worst joint margin [rad] | step mean / p99 [us] |",
             "|---|---|---|---|---|---|---|---|"]
    best = max((s["success"] for s in S), default=0)
    for s in S:
        rate = f"{s['success']} of {s['n']} ({100 * s['rate']:.1f} %)" if s["n"] else "-"
        if s["n"] and s["success"] == best:
            rate = f"**{rate}**"
        lines.append(
            f"| {s['method']} | {rate} | {_med(s['clearance'], 1e3)} / "
            f"{_worst(s['clearance'], True, 1e3)} | {_med(s['rms'], 1e3, '.2f')} / "
            f"{_worst(s['rms'], False, 1e3, '.2f')} | {_med(s['tmax'], 1e3)} / "
            f"{_worst(s['tmax'], False, 1e3)} | {_med(s['sat'], 100)} / "
            f"{_worst(s['sat'], False, 100)} | {_med(s['margin'], 1, '.2f')} / "
            f"{_worst(s['margin'], True, 1, '.2f')} | {_med(s['step'], 1, '.0f')} / "
            f"{_worst(s['p99'], False, 1, '.0f')} |")
    lines += ["", "## Failures by cause (the first that applies)", "",
              "| method | " + " | ".join(CAUSES) + " |", "|---|" + "---|" * len(CAUSES)]
    for s in S:
        lines.append(f"| {s['method']} | " + " | ".join(str(s["causes"][c]) for c in CAUSES)
                     + " |")
    counted = [r for r in rows if r.get("counted")]
    bins = [i for i in range(len(SPEED_BINS) - 1)
            if any(_speed_bin(r.get("max_obstacle_speed_mps")) == i for r in counted)]
    faults = sorted({str(r.get("camera_fault")) for r in counted})
    lines += ["", "## Success by the largest obstacle speed [m/s]", "",
              *_table(["method", *(_bin_label(i) for i in bins)],
                      [[m, *(_rate([r for r in counted if r.get("method") == m
                                    and _speed_bin(r.get("max_obstacle_speed_mps")) == i])
                             for i in bins)] for m in items])]
    lines += ["", "## Success by camera fault", "",
              *_table(["method", *faults],
                      [[m, *(_rate([r for r in counted if r.get("method") == m
                                    and str(r.get("camera_fault")) == f]) for f in faults)]
                       for m in items])]
    # Where a method beats the paper's printed parameters and the recommended preset.
    by = {s["method"]: s for s in S}
    for ref in ("gradient-flow:recommended", "gradient-flow:paper"):
        if ref in by:
            better = [s["method"] for s in S if s["method"] != ref
                      and s["success"] > by[ref]["success"]]
            lines += ["", f"Methods with more successes than {ref}: "
                      f"{', '.join(better) if better else 'none'}."]
    return "\n".join(lines) + "\n"


# -- the figures ----------------------------------------------------------------------------
def figures(rows: list[dict], items: list[str], out: Path) -> list[Path]:
    """The three figures (nothing without matplotlib); returns the files written."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    counted = [r for r in rows if r.get("counted")]
    if not counted:
        return []
    written = []
    bins = list(range(len(SPEED_BINS) - 1))
    faults = sorted({str(r.get("camera_fault")) for r in counted})
    width = 0.8 / max(len(items), 1)
    for fname, groups, label, key in (
            ("success_vs_obstacle_speed.png", bins, "largest obstacle speed [m/s]",
             lambda r, g: _speed_bin(r.get("max_obstacle_speed_mps")) == g),
            ("success_vs_camera_fault.png", faults, "camera fault",
             lambda r, g: str(r.get("camera_fault")) == g)):
        fig, ax = plt.subplots(figsize=(9, 4))
        for j, m in enumerate(items):
            mine = [r for r in counted if r.get("method") == m]
            vals = []
            for g in groups:
                sel = [r for r in mine if key(r, g)]
                vals.append(100 * sum(1 for r in sel if r.get("success")) / len(sel)
                            if sel else math.nan)
            ax.bar([i + (j - len(items) / 2 + 0.5) * width for i in range(len(groups))],
                   vals, width, label=m)
        ax.set_xticks(range(len(groups)))
        ax.set_xticklabels([_bin_label(g) if isinstance(g, int) else g for g in groups])
        ax.set_xlabel(label)
        ax.set_ylabel("success [%]")
        ax.set_ylim(0, 100)
        ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        fig.savefig(out / fname, dpi=110)
        plt.close(fig)
        written.append(out / fname)
    fig, ax = plt.subplots(figsize=(7, 5))
    for m in items:
        mine = [r for r in counted if r.get("method") == m
                and isinstance(r.get("min_clearance_m"), float)
                and isinstance(r.get("tracking_rms_m"), float)]
        ax.scatter([1e3 * r["min_clearance_m"] for r in mine],
                   [1e3 * r["tracking_rms_m"] for r in mine], s=12, label=m)
    ax.set_xlabel("smallest clearance [mm]")
    ax.set_ylabel("tracking rms [mm]")
    ax.set_yscale("log")
    ax.axvline(0.0, color="k", lw=0.5)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "tracking_vs_clearance.png", dpi=110)
    plt.close(fig)
    written.append(out / "tracking_vs_clearance.png")
    return written
