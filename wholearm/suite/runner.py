"""Running a suite: every (counted) scenario with one avoidance method, on a process pool.

Each scenario's run folder goes to ``OUT/runs/<scenario>/`` (:func:`wholearm.io.write_run`);
its row of ``OUT/suite.csv`` is computed from that folder (:func:`wholearm.io.read_run`) by
:func:`wholearm.suite.report.classify`. ``suite.csv`` grows as runs finish and is rewritten
in scenario order at the end, or on Ctrl-C with the rows finished so far, together with
``suite.md``. A run folder that already holds a completed run of the same resolved scenario
is read, not run again (unless ``force``); one that holds a run of another configuration is
refused, so that two methods never mix in one ``OUT``.
"""

from __future__ import annotations

import copy
import math
import re
import time
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path

from ..exceptions import ScenarioError, SuiteError, Terminated, WholearmError
from .generator import INDEX_COLUMNS
from .report import VERDICT_COLUMNS, classify

#: Index columns repeated in suite.csv (besides the labels).
DESCRIPTIVE = tuple(c for c in INDEX_COLUMNS if c not in ("scenario", "feasible", "trivial",
                                                           "counted"))
#: suite.csv columns, in order.
SUITE_COLUMNS = (
    "scenario", "method", "overrides", "feasible", "trivial", "counted", "completed",
    "collided", "collision_time_s", "collided_links", "min_clearance_m", "tracking_rms_m",
    "tracking_max_m", "min_joint_margin_rad", "joints_inside_limits",
    "torques_inside_limits", "saturated_fraction", *VERDICT_COLUMNS, "error", "wall_time_s",
    *DESCRIPTIVE,
)
_METRIC_COLUMNS = ("completed", "collided", "collision_time_s", "min_clearance_m",
                   "tracking_rms_m", "tracking_max_m", "min_joint_margin_rad",
                   "joints_inside_limits", "torques_inside_limits", "saturated_fraction",
                   "wall_time_s")
#: The label columns of index.csv: booleans, written ``true`` or ``false``.
_LABELS = ("feasible", "trivial", "counted")
_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_-]*(\.[A-Za-z_][A-Za-z0-9_-]*)*$")


class SuiteInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM: ``terminated``) during a suite run, after its finished rows were
    written."""

    def __init__(self, message: str, rows: list[dict], terminated: bool = False):
        super().__init__(message)
        self.message = message
        self.rows = rows
        self.terminated = terminated

    @classmethod
    def after(cls, exc: BaseException, what: str, rows: list[dict]) -> SuiteInterrupted:
        """The stop that ``exc`` (Ctrl-C, or SIGTERM as :class:`Terminated`) caused:
        ``interrupted; WHAT`` or ``terminated (SIGTERM); WHAT``."""
        term = isinstance(exc, Terminated)
        return cls(f"{'terminated (SIGTERM)' if term else 'interrupted'}; {what}", rows, term)


# -- inputs -------------------------------------------------------------------------------
#: A scenario's name in index.csv: a file name without a folder.
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]*")


def read_index(suite_dir: str | Path) -> list[dict]:
    """The rows of a suite's ``index.csv``.

    Raises:
        SuiteError: not a suite folder; an index without the columns of one (an empty
            file included), without a scenario row, with a row of fewer or more fields than
            its header, or whose ``feasible``, ``trivial`` or ``counted`` is not ``true`` or
            ``false``; a scenario name that is not a plain file name, or one listed twice.
    """
    from .table import read_columns, read_csv

    d = Path(suite_dir)
    if not d.is_dir():
        raise SuiteError(f"suite folder not found: {d}")
    f = d / "index.csv"
    if not f.is_file():
        hint = (" (index.csv.partial is there: its generation was interrupted; run it again)"
                if (d / "index.csv.partial").is_file() else "")
        raise SuiteError(f"{d} is not a suite folder: index.csv is missing{hint}; make one "
                         "with `wholearm suite generate --seed S --count N --out DIR`")
    columns = read_columns(f)
    need = ("scenario", "feasible", "trivial", "counted")
    missing = [c for c in need if c not in columns]
    if missing:
        empty = "" if columns else " (the file is empty)"
        raise SuiteError(f"{f} lacks the columns {', '.join(missing)}{empty}; it is not a "
                         "suite's index (`wholearm suite generate` writes one)")
    rows = read_csv(f)  # a row of fewer or more fields than the header: its row number
    if not rows:
        raise SuiteError(f"{f} lists no scenario (a header and no row): there is nothing to "
                         "run; make a suite with `wholearm suite generate --seed S --count N "
                         "--out DIR`")
    seen: set[str] = set()
    for i, r in enumerate(rows, 1):
        name = r["scenario"]
        # a scenario is a file of the suite (name.toml) and a run folder of OUT/runs/: a
        # plain name, so that neither can be outside its folder
        if not isinstance(name, str) or not _NAME.fullmatch(name):
            raise SuiteError(f"{f}, row {i}: scenario {name!r} is not a plain name (letters, "
                             "digits, '.', '_' and '-', no folder)")
        if name in seen:
            raise SuiteError(f"{f}, row {i}: scenario {name} is listed twice")
        seen.add(name)
        for c in _LABELS:
            if not isinstance(r[c], bool):
                got = "" if r[c] is None else r[c]
                raise SuiteError(f"{f}, row {i} (scenario {r['scenario']}): {c} must be true "
                                 f"or false, got '{got}'")
    return rows


def parse_overrides(overrides: Sequence[str] | Mapping | None) -> dict:
    """``["a.b=5", ...]`` (values as TOML values, else as text) or a mapping, as a dict.

    Raises:
        ScenarioError: not ``key=value``, a malformed key, or ``controller.avoidance`` (which
            ``method`` sets).
    """
    if not overrides:
        return {}
    if isinstance(overrides, Mapping):
        items = list(overrides.items())
    else:
        items = []
        for text in overrides:
            if not isinstance(text, str) or "=" not in text:
                raise ScenarioError("--set", f"expected key=value, got {text!r}")
            k, v = text.split("=", 1)
            k, v = k.strip(), v.strip()
            if not v:
                raise ScenarioError("--set", f"no value given for '{k}' (expected key=value)")
            try:
                value = tomllib.loads(f"v = {v}")["v"]
            except tomllib.TOMLDecodeError:
                value = v  # a bare word: text (preset=paper)
            items.append((k, value))
    out = {}
    for k, v in items:
        if not isinstance(k, str) or not _KEY.match(k):
            raise ScenarioError("--set", f"malformed key {k!r}; expected dotted names such as "
                                "controller.gradient_flow.gamma")
        if k == "controller.avoidance":
            raise ScenarioError("--set", "controller.avoidance is set by --method")
        out[k] = v
    return out


def overrides_text(ov: dict) -> str:
    """``a.b=5;c=x`` (suite.csv's ``overrides`` column)."""
    return ";".join(f"{k}={v}" for k, v in ov.items())


def apply_overrides(raw: dict, method: str, ov: dict) -> dict:
    """A copy of a raw scenario with ``controller.avoidance = method`` and the overrides.

    The scenario's option tables of other avoidance methods are dropped first (a spatial
    suite's files carry ``[controller.gradient_flow] preset = "spatial"``, which does not
    apply to ``--method none``); an override of such a table is still refused.
    """
    from ..avoidance import choices
    from ..config import option_table_name

    s = copy.deepcopy(raw)
    ctl = s.setdefault("controller", {})
    if not isinstance(ctl, dict):
        raise ScenarioError("controller", "expected a table")
    for other in choices():
        if other != method:
            ctl.pop(option_table_name(other), None)
    ctl["avoidance"] = method
    for key, value in ov.items():
        parts = key.split(".")
        node = s
        for i, p in enumerate(parts[:-1]):
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ScenarioError(key, f"'{'.'.join(parts[:i + 1])}' is not a table; "
                                    "--set reaches keys of tables only")
            node = nxt
        node[parts[-1]] = value
    return s


def _load_raw(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SuiteError(f"scenario file missing from the suite: {path}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError("", f"{path}: not valid TOML: {exc}") from None


def build_check(s: dict, where: str) -> None:
    """Build a resolved scenario as its run will (robot, controller, simulation), then drop it.

    What only the build finds (a per-axis or per-joint list of the wrong length, an unknown
    robot or frame, a reference out of reach) is refused here, before any run starts,
    instead of failing every run on the pool. Another kind of exception (a method that
    breaks) is left to the runs, whose rows say why.

    Raises:
        ScenarioError: the build's error, its message prefixed with ``where`` (the scenario
            or the point) and its key kept in ``.key``.
    """
    from ..scenario import build

    try:
        build(s)
    except WholearmError as exc:
        err = ScenarioError("", f"{where}: {' '.join(str(exc).split())}")
        err.key = getattr(exc, "key", "")
        raise err from None
    except Exception:  # noqa: BLE001 - a method that breaks fails its runs, as before
        pass


# -- rows ---------------------------------------------------------------------------------
def row_from_run(run_dir: str | Path, index_row: dict, method: str, ov_text: str) -> dict:
    """The suite.csv row of one run folder (metrics and verdicts from the folder)."""
    from ..io import read_run

    scenario, arrays, metrics = read_run(run_dir)
    row = {c: index_row.get(c) for c in ("scenario", "feasible", "trivial", "counted",
                                          *DESCRIPTIVE)}
    row.update(method=method, overrides=ov_text)
    for c in _METRIC_COLUMNS:
        row[c] = metrics.get(c)
    row["collided_links"] = "+".join(str(x) for x in metrics.get("collided_links") or []) or None
    row["error"] = metrics.get("error")
    row.update(classify(scenario, arrays, metrics))
    return row


def _error_row(index_row: dict, method: str, ov_text: str, message: str) -> dict:
    row = {c: index_row.get(c) for c in ("scenario", "feasible", "trivial", "counted",
                                          *DESCRIPTIVE)}
    row.update(method=method, overrides=ov_text, completed=False, success=False,
               failure="error", failures="error", error=" ".join(str(message).split()))
    return row


#: The file a timed run (``wholearm compare``) writes beside the run folder's others.
STEP_TIME_FILE = "step_time.json"


def _timed(ctl) -> list[int]:
    """Time every ``ctl.step`` call (perf_counter_ns); returns the list that fills up."""
    inner, times = ctl.step, []

    def step(*args, **kwargs):
        t0 = time.perf_counter_ns()
        r = inner(*args, **kwargs)
        times.append(time.perf_counter_ns() - t0)
        return r

    ctl.step = step
    return times


def step_time_stats(times_ns) -> dict:
    """Mean and 99th percentile [us] of the controller's step times, and their count.

    The first step is left out: it loads the compiled kernels (seconds, once a process).
    """
    import numpy as np

    t = np.asarray(times_ns[1:], dtype=float) / 1e3
    if not len(t):
        return {"step_mean_us": None, "step_p99_us": None, "steps": 0}
    return {"step_mean_us": float(t.mean()), "step_p99_us": float(np.percentile(t, 99)),
            "steps": int(len(t))}


def _run_one(job, step_times: bool = False) -> dict:
    """Run one scenario, write its folder and return its row (in a worker or here).

    With ``step_times``, every ``Controller.step`` (the whole control period: the
    previous period's ``advance`` and this one's torque) is timed, and the mean and 99th
    percentile go to :data:`STEP_TIME_FILE` in the run folder and to the row.
    """
    from ..io import write_run
    from ..scenario import build

    name, s, run_dir, index_row, method, ov_text = job
    try:
        sim = build(s)
        times = _timed(sim.controller) if step_times else None
        res = sim.run()
    except KeyboardInterrupt as exc:  # the words of RunResult.error, as below
        return {"scenario": name,
                "_interrupted": "terminated" if isinstance(exc, Terminated) else "interrupted"}
    except WholearmError as exc:
        return _error_row(index_row, method, ov_text, exc)
    except Exception as exc:  # noqa: BLE001 - a method that breaks fails its scenario only
        return _error_row(index_row, method, ov_text, f"{type(exc).__name__}: {exc}")
    from .pool import deferred_sigint

    with deferred_sigint() as stop:  # once the run is done, its folder and row are kept
        write_run(run_dir, s, res)
        if res.error in ("interrupted", "terminated"):  # Ctrl-C or SIGTERM in the run
            return {"scenario": name, "_interrupted": res.error}
        row = row_from_run(run_dir, index_row, method, ov_text)
        if times is not None:
            import json

            stats = step_time_stats(times)
            (Path(run_dir) / STEP_TIME_FILE).write_text(json.dumps(stats), encoding="utf-8")
            row.update(stats)
    if stop.hit:
        row["_stop"] = True
    return row


def _same_scenario(run_dir: Path, s: dict) -> bool:
    import tomli_w

    from ..io import _clean, _drop_none

    try:
        stored = tomllib.loads((run_dir / "scenario.toml").read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return False
    return stored == tomllib.loads(tomli_w.dumps(_drop_none(_clean(s))))


def _completed(run_dir: Path) -> bool:
    import json

    try:
        m = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return False
    return isinstance(m, dict) and m.get("completed") is True


# -- the run ------------------------------------------------------------------------------
def check_run(suite_dir: str | Path, *, method: str,
              overrides: Sequence[str] | Mapping | None = None, include_all: bool = False,
              first: int | None = None) -> tuple[list[dict], list[tuple[dict, str, dict]]]:
    """Check a suite run before anything runs: the index, the method, the overrides.

    Every selected scenario is resolved with ``method`` and the overrides; the first is
    also built (:func:`build_check`), once per call, that is once per method and set of
    overrides: building every scenario would load the robot again for each (about 1 s for
    a spatial arm), while the errors the build alone finds come from the method and the
    overrides, the same in every scenario (the generator built and ran each file).

    Returns:
        the index rows, and ``(index row, name, resolved scenario)`` of each selected one.

    Raises:
        ScenarioError: a bad method or override, or a scenario that does not resolve or (the
            first) build.
        SuiteError: not a suite folder, a bad index, or no scenario selected.
    """
    from ..scenario import resolve

    if not isinstance(method, str):
        raise ScenarioError("--method", f"expected a name, got {method!r}")
    suite_dir = Path(suite_dir)
    index = read_index(suite_dir)
    ov = parse_overrides(overrides)
    resolve(apply_overrides({}, method, ov))  # the method and keys, even with no scenario
    if first is not None and (isinstance(first, bool) or not isinstance(first, int)
                              or first < 1):
        raise ScenarioError("--first", f"must be a positive integer, got {first!r}")
    selected = index if include_all else [r for r in index if r.get("counted")]
    if not selected:
        raise SuiteError(f"none of the {len(index)} scenarios of {suite_dir} counts (feasible "
                         "and not trivial): nothing to run; `wholearm suite run --all` runs "
                         "every one")
    selected = selected[:first]
    resolved = []
    for r in selected:  # every scenario is checked before anything runs
        name = str(r["scenario"])
        raw = _load_raw(suite_dir / f"{name}.toml")
        try:
            s = resolve(apply_overrides(raw, method, ov))
        except ScenarioError as exc:  # named as build_check names a build's error
            err = ScenarioError("", f"scenario {name}: {' '.join(str(exc).split())}")
            err.key = exc.key
            raise err from None
        resolved.append((r, name, s))
    build_check(resolved[0][2], f"scenario {resolved[0][1]}")
    return index, resolved


def run(suite_dir: str | Path, out: str | Path, *, method: str,
        overrides: Sequence[str] | Mapping | None = None, jobs: int = 1,
        include_all: bool = False, force: bool = False,
        progress: bool | None = None, job=None, label: str | None = None,
        first: int | None = None) -> list[dict]:
    """Run a suite with one avoidance method; returns the rows of ``OUT/suite.csv``.

    Args:
        suite_dir: a folder made by :func:`wholearm.suite.generate`.
        out: where ``runs/``, ``suite.csv`` and ``suite.md`` go.
        method: ``controller.avoidance`` for every scenario (``gradient-flow``, ...).
        overrides: ``["controller.gradient_flow.gamma=5", ...]`` or ``{key: value}``: keys
            of the scenario schema set in every scenario (values as TOML values).
        jobs: worker processes.
        include_all: run every scenario, not only the counted ones.
        force: run again scenarios whose folder already holds a completed run.
        progress: show the progress bar (default: on a terminal).
        job: the module-level function that runs one scenario (default: the runner's own;
            ``wholearm compare`` passes one that also times the controller's steps).
        label: the progress bar's label (default ``suite METHOD``).
        first: run only the first ``first`` scenarios of the selection (index order).

    Raises:
        ScenarioError: a bad method or override (checked on every scenario before any run,
            :func:`check_run`).
        SuiteError: not a suite folder, a bad index or nothing to run; ``out`` holds runs of
            another configuration.
        SuiteInterrupted: Ctrl-C, after the finished rows and suite.md were written.
    """
    from ..io import prepare_out
    from .pool import run_pool
    from .report import write_report
    from .table import CsvWriter, read_csv, write_csv

    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ScenarioError("--jobs", f"must be a positive integer, got {jobs!r}")
    t_start = time.perf_counter()
    suite_dir = Path(suite_dir)
    index, resolved = check_run(suite_dir, method=method, overrides=overrides,
                                include_all=include_all, first=first)
    selected = [r for r, _, _ in resolved]
    ov_text = overrides_text(parse_overrides(overrides))
    out = prepare_out(out)
    runs = out / "runs"
    jobs_todo, done_rows = [], []
    for r, name, s in resolved:
        d = runs / name
        if d.exists() and (d / "scenario.toml").is_file() and not force:
            if not _same_scenario(d, s):
                raise SuiteError(f"{d} holds a run of another configuration (another method, "
                                 "other overrides or other defaults); pass --force to replace "
                                 "it or choose another --out")
            if _completed(d):
                done_rows.append(row_from_run(d, r, method, ov_text))
                continue
        jobs_todo.append((name, s, d, r, method, ov_text))
    rows: dict[str, dict] = {str(x["scenario"]): x for x in done_rows}
    interrupted: list[str] = []
    meta = {"suite": str(suite_dir), "method": method, "overrides": ov_text,
            "selection": "all" if include_all else "counted", "skipped": len(done_rows)}

    def finish(note_interrupted: int) -> list[dict]:
        ordered = [rows[n] for n in sorted(rows)]
        write_csv(out / "suite.csv", ordered, SUITE_COLUMNS)
        ordered = read_csv(out / "suite.csv")  # the rows as the file holds them
        write_report(out / "suite.md", ordered, index,
                     {**meta, "interrupted": note_interrupted,
                      "wall_s": time.perf_counter() - t_start})
        return ordered

    with CsvWriter(out / "suite.csv", SUITE_COLUMNS) as w:
        for x in done_rows:
            w.write(x)

        def done(row: dict) -> None:
            if row.get("_interrupted"):
                interrupted.append(row["scenario"])
                raise Terminated if row["_interrupted"] == "terminated" else KeyboardInterrupt
            stop = row.pop("_stop", False)
            rows[str(row["scenario"])] = row
            w.write(row)
            if stop:  # Ctrl-C came while this job kept its row: stop after it
                raise KeyboardInterrupt

        try:
            run_pool(job or _run_one, jobs_todo, jobs, done, progress=progress,
                     label=label or f"suite {method}")
        except KeyboardInterrupt as exc:
            missing = len(selected) - len(rows)
            ordered = finish(missing)
            raise SuiteInterrupted.after(
                exc, f"{len(rows)} of {len(selected)} scenarios finished, their rows in "
                f"{out / 'suite.csv'}", ordered) from None
    return finish(0)


def success_rate(rows: list[dict]) -> float:
    """Successes over counted rows (NaN without one)."""
    counted = [r for r in rows if r.get("counted")]
    return sum(1 for r in counted if r.get("success")) / len(counted) if counted else math.nan
