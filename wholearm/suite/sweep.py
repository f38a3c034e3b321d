"""``wholearm sweep``: a grid or a random sample over scenario and method parameters.

A sweep is described by a TOML file::

    scenario = "base.toml"        # the scenario every point starts from (path from this file)
    method = "gradient-flow"      # controller.avoidance; a list makes it an axis
    sample = "grid"               # or "random"
    count = 16                    # random: the number of points
    seed = 0                      # random: the draws

    [parameters]                  # dotted scenario keys (as `suite run --set` takes them)
    "controller.kp" = [800.0, 1200.0]                 # grid: the values
    "controller.gradient_flow.gamma" = [10.0, 80.0]   # random: [low, high], uniform

Every point is the base scenario with ``controller.avoidance`` and the point's keys set,
resolved (so that a bad key or value is refused before anything runs), simulated, and
reduced to one row of metrics and the suite's verdict (:func:`wholearm.suite.report.verdict`).
No wall-clock figure enters a row, so the rows are identical whichever backend runs them.
Each finished point is kept at once as ``OUT/points/<point>.json``, with the
:func:`fingerprint` of its resolved scenario; ``OUT/sweep.csv`` holds every finished row in
point order. A sweep that dies keeps its finished points, and ``--resume`` runs only the
others; a finished point whose fingerprint is not the spec's (another spec, or a base
scenario edited since) is refused, and so is a folder holding points the spec does not
have (a larger sweep's, whose extra points sweep.csv would not list).

By default the points run on a local process pool (:func:`wholearm.suite.pool.run_pool`);
``cluster=ADDRESS`` submits them to a running Dask distributed scheduler (the ``cluster``
extra). Why Dask rather than Ray: Dask distributed is pure Python, installs with pip beside
the package (no separate runtime or object store), takes the same picklable function the
local pool does, starts a local cluster inside a test in a few seconds, and streams results
back as they finish (``as_completed``), which is all a sweep of independent simulations
needs.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from pathlib import Path
from typing import Any

from ..exceptions import ScenarioError, SuiteError, Terminated, WholearmError
from ..schema import finite

#: Metric columns of a sweep row (after ``point``, ``method`` and the parameters).
METRICS = ("completed", "collided", "min_clearance_m", "tracking_rms_m", "tracking_max_m",
           "min_joint_margin_rad", "joints_inside_limits", "torques_inside_limits",
           "saturated_fraction", "success", "failure", "error")
_SPEC_KEYS = ("scenario", "method", "sample", "count", "seed", "parameters")
#: The most points a sweep may have (a random ``count``, or a grid's product of its methods
#: and values): every point is resolved and built before anything runs, so a larger spec
#: would take gigabytes and hours only to be checked. Split a larger study into sweeps.
MAX_POINTS = 100_000


# -- the spec -------------------------------------------------------------------------------
def load_spec(path: str | Path) -> tuple[dict, list[dict]]:
    """The base scenario (raw) and the points ``[{"method": ..., key: value, ...}]``.

    Raises:
        ScenarioError: a malformed spec (the message names the key): also a random sample's
            bounds that are not finite or whose difference is not (``[0, inf]``, ``[-1e308,
            1e308]``), and more than :data:`MAX_POINTS` points (``count``, or the grid's
            product: ``parameters``).
    """
    from ..scenario import read_toml
    from .runner import _KEY

    path = Path(path)
    spec = read_toml(path, "SPEC", "sweep file")
    for k in spec:
        if k not in _SPEC_KEYS:
            raise ScenarioError(k, f"unknown key in the sweep file; valid keys: "
                                f"{', '.join(_SPEC_KEYS)}")
    if "scenario" not in spec or not isinstance(spec["scenario"], str):
        raise ScenarioError("scenario", "missing: the base scenario file (a path)")
    base = read_toml((path.parent / spec["scenario"]).resolve(), "scenario", "file")
    ctl = base.get("controller", {})
    if not isinstance(ctl, dict):
        raise ScenarioError("controller", f"expected a table in the base scenario "
                            f"{spec['scenario']}, got {ctl!r}")
    methods = spec.get("method", ctl.get("avoidance", "none"))
    methods = methods if isinstance(methods, list) else [methods]
    if not methods or not all(isinstance(m, str) for m in methods):
        raise ScenarioError("method", "expected a method name or a list of them")
    if len(methods) > MAX_POINTS:
        raise ScenarioError("method", f"{len(methods)} methods is more than a sweep's "
                            f"maximum of {MAX_POINTS} points; split it into several sweeps")
    params = spec.get("parameters", {})
    if not isinstance(params, dict):
        raise ScenarioError("parameters", "expected a table of dotted keys")
    sample = spec.get("sample", "grid")
    if sample not in ("grid", "random"):
        raise ScenarioError("sample", f"unknown value '{sample}'; choices: grid, random")
    for k, v in params.items():
        if k == "controller.avoidance":
            raise ScenarioError("parameters.controller.avoidance", "the method is not a "
                                "parameter: set it with the spec's top-level key `method`, "
                                'whose list is an axis (method = ["none", "gradient-flow"])')
        if not _KEY.match(k):
            raise ScenarioError(f"parameters.{k}", "malformed key; expected a dotted scenario "
                                "key such as controller.gradient_flow.gamma")
        if not isinstance(v, list) or not v:
            raise ScenarioError(f"parameters.{k}", "expected a non-empty list")
        if sample == "random" and (len(v) != 2 or not all(
                isinstance(x, int | float) and not isinstance(x, bool) for x in v)
                or not v[0] <= v[1]):
            raise ScenarioError(f"parameters.{k}", "expected [low, high] numbers for a "
                                "random sample")
        if sample == "random" and not (finite(v[0]) and finite(v[1])
                                       and finite(float(v[1]) - float(v[0]))):
            shown = ", ".join(str(x) if finite(x) else
                              (f"an integer of {len(str(abs(x)))} digits"
                               if isinstance(x, int) else str(x)) for x in v)
            raise ScenarioError(f"parameters.{k}", f"the bounds [{shown}] of a random "
                                "sample must be finite numbers with a finite difference")
    if sample == "grid":
        n = len(methods) * math.prod(len(v) for v in params.values())
        if n > MAX_POINTS:
            raise ScenarioError("parameters", f"the grid has {n} points ({len(methods)} "
                                f"method(s) x {' x '.join(str(len(v)) for v in params.values())}"
                                f" values), more than a sweep's maximum of {MAX_POINTS}; split "
                                "it into several sweeps")
        keys = list(params)
        points = [{"method": m, **dict(zip(keys, combo, strict=True))}
                  for m in methods for combo in itertools.product(*params.values())]
    else:
        import numpy as np

        count = spec.get("count")
        seed = spec.get("seed", 0)
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise ScenarioError("count", f"must be a positive integer, got {count!r}")
        if count > MAX_POINTS:
            raise ScenarioError("count", f"{count} points is more than a sweep's maximum "
                                f"of {MAX_POINTS}; split it into several sweeps")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ScenarioError("seed", f"must be a non-negative integer, got {seed!r}")
        rng = np.random.default_rng(seed)
        points = []
        for _ in range(count):
            p: dict[str, Any] = {"method": methods[int(rng.integers(len(methods)))]}
            for k, (lo, hi) in params.items():
                p[k] = float(rng.uniform(lo, hi))
            points.append(p)
    return base, points


def _jobs(base: dict, points: list[dict]) -> list[tuple[str, dict, dict]]:
    """``(point id, resolved scenario, point)`` for every point; each resolved here."""
    from ..scenario import resolve
    from .runner import apply_overrides, parse_overrides

    out = []
    for i, p in enumerate(points):
        ov = parse_overrides({k: v for k, v in p.items() if k != "method"})
        try:
            s = resolve(apply_overrides(base, p["method"], ov))
        except ScenarioError as exc:  # the point named, as a point that does not build
            where = f"point {i:04d} ({', '.join(f'{k}={v}' for k, v in p.items())})"
            err = ScenarioError("", f"{where}: {exc}")
            err.key = exc.key
            raise err from None
        out.append((f"{i:04d}", s, p))
    return out


def fingerprint(scenario: dict) -> str:
    """The SHA-256 of a point's resolved scenario (canonical JSON): its base scenario, method
    and parameters, defaults filled. A finished point is kept by ``--resume`` only when its
    stored fingerprint is this one."""
    import hashlib

    text = json.dumps(scenario, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


# -- one point ------------------------------------------------------------------------------
def run_point(job: tuple[str, dict, dict]) -> dict:
    """Simulate one point and return its row (on a pool worker or a Dask worker).

    A run that Ctrl-C or SIGTERM cut short is no row: ``{"point": ..., "_interrupted":
    "interrupted" | "terminated"}`` (as :func:`wholearm.suite.runner._run_one` returns), so
    that the sweep stops and keeps it for ``--resume``. A signal that came after the run's
    last step leaves the row complete, marked ``_stop`` with the signal's word.
    """
    from ..scenario import build
    from .report import verdict

    pid, scenario, point = job
    row: dict[str, Any] = {"point": pid, **point}
    try:
        res = build(scenario).run()
    except KeyboardInterrupt as exc:  # the words of RunResult.error, as below
        return {"point": pid,
                "_interrupted": "terminated" if isinstance(exc, Terminated) else "interrupted"}
    except WholearmError as exc:
        metrics = {"completed": False, "error": " ".join(str(exc).split())}
    else:
        if res.error in ("interrupted", "terminated"):  # Ctrl-C or SIGTERM in the run
            return {"point": pid, "_interrupted": res.error}
        metrics = res.metrics
        if res.stopped is not None:  # after the last step: the row is whole, then stop
            row["_stop"] = res.stopped
    ok, causes = verdict(metrics)
    for c in METRICS:
        row[c] = metrics.get(c)
    row["success"], row["failure"] = ok, causes[0] if causes else None
    return row


# -- the sweep ------------------------------------------------------------------------------
def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, sort_keys=True), encoding="utf-8")
    os.replace(tmp, path)


def _connect(address: str) -> Any:
    """A Dask distributed client of the scheduler at ``address``.

    Raises:
        ScenarioError: ``--cluster``: not an address (no port, an unknown scheme).
        SuiteError: Dask distributed is not installed, or the scheduler cannot be reached.
    """
    try:
        from distributed import Client
    except ImportError:
        raise SuiteError("--cluster needs Dask distributed: pip install "
                         "'wholearm[cluster]'") from None
    try:
        return Client(address, timeout="10s")
    except ValueError as exc:  # distributed's parsing of the address
        raise ScenarioError("--cluster", f"not a scheduler address, {address!r}: {exc}; "
                            "expected tcp://HOST:PORT (tcp://127.0.0.1:8786)") from None
    except (OSError, TimeoutError) as exc:
        raise SuiteError(f"cannot reach the Dask scheduler at {address}: {exc}") from None


def _on_cluster(client: Any, todo: list, done, progress: bool | None) -> None:
    """Run the points on the cluster; Ctrl-C or SIGTERM cancels those not finished."""
    from distributed import as_completed

    from ..io import held_sigint
    from .pool import progress_bar

    bar = progress_bar(len(todo), "sweep (cluster)", progress)
    futures = client.map(run_point, todo, pure=False)
    try:
        # SIGTERM stops the sweep as Ctrl-C does (Terminated is a KeyboardInterrupt)
        with held_sigint(first_raises=True, sigterm=True):
            for f in as_completed(futures):
                bar.update(1)
                done(f.result())
    except KeyboardInterrupt:
        with held_sigint():  # the finished points are on disk; cancel the rest once
            client.cancel(futures)
        raise
    finally:
        bar.close()


def sweep(spec: str | Path, out: str | Path, *, jobs: int = 1, cluster: str | None = None,
          resume: bool = False, progress: bool | None = None) -> list[dict]:
    """Run a sweep; returns the rows of ``OUT/sweep.csv`` (every finished point).

    Every point to run is resolved and built (:func:`~wholearm.suite.runner.build_check`)
    before anything runs or ``OUT`` is made.

    Raises:
        ScenarioError: a bad spec, key or value, or a point that does not build (before
            anything runs); an empty ``cluster``.
        SuiteError: ``OUT`` holds another sweep's points, or holds points and ``resume``
            is not given; the cluster cannot be reached.
        SuiteInterrupted: Ctrl-C or SIGTERM (``terminated``), on the local pool or the
            cluster, after the finished points and sweep.csv were written (the points not
            finished are cancelled on the cluster).
    """
    from ..io import prepare_out
    from .pool import run_pool
    from .runner import SuiteInterrupted, build_check
    from .table import write_csv

    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ScenarioError("--jobs", f"must be a positive integer, got {jobs!r}")
    if cluster is not None and (not isinstance(cluster, str) or not cluster.strip()):
        raise ScenarioError("--cluster", f"expected a scheduler address (tcp://HOST:PORT), "
                            f"got {cluster!r}; leave it out to run on the local pool")
    base, points = load_spec(spec)
    jobs_all = _jobs(base, points)
    prints = {pid: fingerprint(scenario) for pid, scenario, _ in jobs_all}
    out = Path(out)
    pdir = out / "points"
    rows: dict[str, dict] = {}
    extra = sorted(set(f.stem for f in pdir.glob("*.json")) - set(prints)) if pdir.is_dir() \
        else []
    if extra:  # kept, they would sit beside a sweep.csv that does not list them
        raise SuiteError(f"{out} holds {len(extra)} point(s) this sweep does not have "
                         f"({extra[0]}.json, of a larger or another sweep); choose another "
                         "--out")
    for pid, _, point in jobs_all:
        f = pdir / f"{pid}.json"
        if not f.is_file():
            continue
        if not resume:
            raise SuiteError(f"{out} holds the points of a sweep; pass --resume to run the "
                             "rest or choose another --out")
        try:
            stored = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise SuiteError(f"cannot read the finished point {f}: {exc}; delete it to run "
                             "the point again") from None
        if not isinstance(stored, dict) or stored.pop("fingerprint", None) != prints[pid]:
            raise SuiteError(f"{f} is a point of another sweep (another base scenario, method "
                             "or parameters, or a point written without a fingerprint); "
                             "choose another --out")
        rows[pid] = stored
    todo = [j for j in jobs_all if j[0] not in rows]
    for pid, scenario, point in todo:  # one build each: a robot load, small beside its run
        build_check(scenario, f"point {pid} ({', '.join(f'{k}={v}' for k, v in point.items())})")
    client = _connect(cluster) if cluster else None  # refused before OUT is made
    try:
        out = prepare_out(out)
        pdir.mkdir(exist_ok=True)
        keys = list(dict.fromkeys(k for p in points for k in p if k != "method"))
        columns = ["point", "method", *keys, *METRICS]

        def done(row: dict) -> None:
            if row.get("_interrupted"):  # a point cut short is not kept: --resume runs it
                raise Terminated if row["_interrupted"] == "terminated" else KeyboardInterrupt
            stop = row.pop("_stop", None)
            _write_json(pdir / f"{row['point']}.json",
                        {**row, "fingerprint": prints[row["point"]]})
            rows[row["point"]] = row
            if stop:  # the signal came after the point's last step: kept, then stop
                raise Terminated if stop == "terminated" else KeyboardInterrupt

        stop: KeyboardInterrupt | None = None
        try:
            if client is not None:
                _on_cluster(client, todo, done, progress)
            else:
                run_pool(run_point, todo, jobs, done, progress=progress, label="sweep")
        except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM (Terminated)
            stop = exc
        finally:
            ordered = [rows[k] for k in sorted(rows)]
            write_csv(out / "sweep.csv", ordered, columns)
        if stop is not None:
            raise SuiteInterrupted.after(
                stop, f"{len(rows)} of {len(jobs_all)} points finished, in "
                f"{out / 'sweep.csv'}; --resume runs the rest", ordered)
    finally:
        if client is not None:
            client.close()
    return ordered
