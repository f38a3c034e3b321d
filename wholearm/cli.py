"""The ``wholearm`` command line.

Errors from bad input print one line, ``wholearm: error: ...``, and exit with code 2.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import warnings
from pathlib import Path

from .exceptions import ScenarioError, Terminated, WholearmError
from .io import to_json
from .schema import finite


class _Progress:
    """Progress bars of simulation runs (``tqdm``) through the loop's step callback.

    ``bars(label, steps)`` returns the ``on_step`` callback of one run, or None when the
    bar is off; ``enabled=None`` shows it on a terminal only.
    """

    def __init__(self, enabled: bool | None):
        self.enabled = sys.stderr.isatty() if enabled is None else bool(enabled)
        self.bar = None

    def __call__(self, label: str, steps: int):
        self.close()
        if not self.enabled:
            return None
        from tqdm import tqdm

        self.bar = bar = tqdm(total=steps, desc=label, unit="step", file=sys.stderr,
                              mininterval=0.25, dynamic_ncols=True)

        def on_step(k: int, _snapshot) -> None:
            bar.update(k + 1 - bar.n)

        return on_step

    def close(self) -> None:
        """End the current bar's line."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self) -> _Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _simulate(args) -> int:
    from .io import held_sigint, prepare_out, write_run
    from .scenario import build, load, resolve

    sc = load(args.scenario)
    if args.duration is not None:
        sc = resolve({**sc, "duration": args.duration})
    sim = build(sc)
    prepare_out(args.out)  # refuse a bad --out before the run, not after it
    with held_sigint(first_raises=True, sigterm=True):  # Ctrl-C, SIGTERM stop the loop
        with _Progress(args.progress) as bars:
            res = sim.run(on_step=bars(sc["name"], sim.steps))
        write_run(args.out, sc, res)
    _print_metrics(res.metrics, args.out)
    if not res.completed:
        return _stopped_early(res.error, res.metrics, sc["duration"], args.out)
    if res.stopped is not None:  # the signal came after the last step: nothing was lost
        what = "terminated (SIGTERM)" if res.stopped == "terminated" else "interrupted"
        print(f"wholearm: {what} after the run's last step; complete results in {args.out}",
              file=sys.stderr)
        return 143 if res.stopped == "terminated" else 130
    return 0


def _stopped_early(error: str | None, metrics: dict, duration, out) -> int:
    """Say on one line that a run stopped early, where its data went; return the exit code.

    130 for Ctrl-C (``wholearm: interrupted ...``), 1 for a run that failed half way
    (``wholearm: error: ...``); the folder holds the samples up to that point.
    """
    t = metrics.get("sim_time_s")
    at = "early"
    if isinstance(t, int | float):
        of = f" of {duration:g} s" if isinstance(duration, int | float) else ""
        at = f"at t = {t:.2f} s{of}"
    where = f"partial results (completed: false) in {out}"
    if error == "interrupted":
        print(f"wholearm: interrupted {at}; {where}", file=sys.stderr)
        return 130
    if error == "terminated":
        print(f"wholearm: terminated (SIGTERM) {at}; {where}", file=sys.stderr)
        return 143
    msg = " ".join(str(error).split())
    print(f"wholearm: error: the run stopped {at}: {msg}; {where}", file=sys.stderr)
    return 1


def _print_metrics(m: dict, out) -> None:
    keys = ("collided", "min_clearance_m", "tracking_rms_m", "tracking_max_m",
            "min_joint_margin_rad", "saturated_fraction", "realtime_factor")
    print(to_json({k: m.get(k) for k in keys}))
    print(f"results in {out}")


def _reproduce(args) -> int:
    from .io import held_sigint, prepare_out
    from .paper import paper_runs, reproduce
    from .scenario import resolve

    runs = paper_runs()
    for name in args.only or ():
        if name not in runs:
            raise ScenarioError("--only", f"unknown run '{name}'; runs: {', '.join(runs)}")
    for name, raw in runs.items():  # refuse a bad --duration before anything runs
        if args.duration is not None and (not args.only or name in args.only):
            resolve({**raw, "duration": args.duration})
    prepare_out(args.out)
    with held_sigint(first_raises=True, sigterm=True), _Progress(args.progress) as bars:
        results = reproduce(args.out, progress=bars, only=args.only, duration=args.duration)
    print((Path(args.out) / "summary.md").read_text(encoding="utf-8"))
    codes = [_stopped_early(m.get("error"), m, args.duration or runs[name].get("duration"),
                            Path(args.out) / name)
             for name, m in results.items() if not m.get("completed", True)]
    return max(codes, default=0)


def _faults(args) -> int:
    from .faults import run_faults

    run_faults(args.out, only=args.only, duration=args.duration)
    print((Path(args.out) / "faults.md").read_text(encoding="utf-8"), end="")
    return 0


def _bench(args) -> int:
    from .bench import run_bench

    res = run_bench(quick=args.quick)
    print(to_json(res) if args.json else to_json(res, indent=2))
    return 0


def _plot(args) -> int:
    from .paper import plot

    for p in plot(args.run_dir, args.out):
        print(p)
    return 0


def _replay(args) -> int:
    """``wholearm replay``: serve the animation until Ctrl-C, or write it as HTML."""
    from . import viz
    from .paper import ghost_run

    rp = viz.Replay(args.run_dir, ghost=ghost_run(args.run_dir), speed=args.speed,
                    start=args.start, end=args.end, fps=args.fps)
    if args.html is not None:
        print(rp.to_html(args.html))
        return 0
    viz.run_viewer(rp.show, port=args.port, wait=not args.no_wait)
    return 0


def _suite_generate(args) -> int:
    import time

    from .suite.generator import generate

    t0 = time.perf_counter()
    if args.arm == "planar":
        rows = generate(args.out, seed=args.seed, count=args.count, speed=args.speed,
                        jobs=args.jobs, progress=args.progress,
                        path_time_s=tuple(args.path_time))
    else:
        if args.speed != 1.0:
            raise ScenarioError("--speed", "a spatial suite is drawn at speed 1 only")
        from .suite.spatial import generate as spatial

        rows = spatial(args.out, seed=args.seed, count=args.count, arm=args.arm,
                       jobs=args.jobs, progress=args.progress,
                       path_time_s=tuple(args.path_time))
    counted = sum(1 for r in rows if r["counted"])
    trivial = sum(1 for r in rows if r["trivial"])
    infeasible = sum(1 for r in rows if not r["feasible"])
    print(f"{len(rows)} scenarios in {args.out}: {counted} counted, {trivial} trivial, "
          f"{infeasible} infeasible ({time.perf_counter() - t0:.0f} s)")
    return 0


def _suite_run(args) -> int:
    from .suite.runner import run

    rows = run(args.suite_dir, args.out, method=args.method, overrides=args.set,
               jobs=args.jobs, include_all=args.all, force=args.force, progress=args.progress)
    counted = [r for r in rows if r.get("counted")]
    ok = sum(1 for r in counted if r.get("success"))
    rate = f" ({100.0 * ok / len(counted):.1f} %)" if counted else ""
    print(f"success: {ok} of {len(counted)} counted scenarios{rate}")
    print(f"results in {Path(args.out) / 'suite.csv'} and {Path(args.out) / 'suite.md'}")
    return 0


def _suite_diff(args) -> int:
    from .io import write_text
    from .suite.diff import diff

    text = diff(args.run_a, args.run_b).markdown()
    if args.out is not None:  # an OSError is main()'s one line
        write_text(args.out, text)
    print(text, end="")
    return 0


def _compare(args) -> int:
    from .suite.compare import compare, summary

    rows = compare(args.suite, args.out, args.methods, jobs=args.jobs,
                   progress=args.progress, first=args.first)
    for m in dict.fromkeys(r["method"] for r in rows):
        s = summary(rows, m)
        print(f"{m}: {s['success']} of {s['n']} counted scenarios")
    out = Path(args.out)
    print(f"results in {out / 'compare.csv'} and {out / 'compare.md'}")
    return 0


def _sweep(args) -> int:
    from .suite.sweep import sweep

    rows = sweep(args.spec, args.out, jobs=args.jobs, cluster=args.cluster,
                 resume=args.resume, progress=args.progress)
    ok = sum(1 for r in rows if r.get("success"))
    print(f"{len(rows)} points, {ok} successes; results in {Path(args.out) / 'sweep.csv'}")
    return 0


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line, ``wholearm: error: ...``."""

    def error(self, message: str):
        """Print one line naming the help to read and exit with code 2."""
        msg = " ".join(message.split())
        self.exit(2, f"wholearm: error: {msg} (see `{self.prog} --help`)\n")


def _duration(text: str) -> float:
    """A ``--duration`` value: a positive, finite number of seconds."""
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (finite(v) and v > 0):
        raise argparse.ArgumentTypeError(
            f"must be a positive, finite number of seconds, got '{text}'")
    return v


def _folder(text: str) -> str:
    """An ``--out`` folder: a path that is not empty (an empty one would write into the
    current folder)."""
    if not text:
        raise argparse.ArgumentTypeError("must name a folder, got an empty path")
    return text


def _html_file(text: str) -> str:
    """A ``--html`` file: a path that is not empty (an empty one would mean no ``--html``,
    and start the blocking live viewer instead)."""
    if not text:
        raise argparse.ArgumentTypeError("must name a file, got an empty path")
    return text


def _address(text: str) -> str:
    """A ``--cluster`` address: not empty (an empty one would run on the local pool)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(
            "must be a scheduler address (tcp://HOST:PORT), got an empty one; leave "
            "--cluster out to run on the local pool")
    return text


def _int_at_least(lo: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = lo - 1
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got '{text}'")
        return v

    return parse


def _speed(text: str) -> float:
    """A ``--speed`` factor: a positive, finite number, at most 10."""
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (finite(v) and 0 < v <= 10):
        raise argparse.ArgumentTypeError(f"must be a number in (0, 10], got '{text}'")
    return v


def parser() -> argparse.ArgumentParser:
    """The argument parser (also used to document the commands)."""
    p = _Parser(prog="wholearm", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    def progress_flags(sp):
        g = sp.add_mutually_exclusive_group()
        g.add_argument("--progress", dest="progress", action="store_true", default=None,
                       help="always show the progress bar")
        g.add_argument("--no-progress", dest="progress", action="store_false",
                       help="never show the progress bar")

    s = sub.add_parser("simulate", help="run a scenario TOML file")
    s.add_argument("scenario")
    s.add_argument("--out", type=_folder, required=True, help="run folder to write")
    s.add_argument("--duration", type=_duration, default=None, help="override the duration [s]")
    progress_flags(s)
    s.set_defaults(func=_simulate)

    r = sub.add_parser("reproduce-paper", help="run the paper's experiment and its figures")
    r.add_argument("--out", type=_folder, default="paper-results")
    r.add_argument("--only", nargs="+", default=None, metavar="NAME",
                   help="run names to keep (an unknown name is refused with the list)")
    r.add_argument("--duration", type=_duration, default=None, help="override the duration [s]")
    progress_flags(r)
    r.set_defaults(func=_reproduce)

    f = sub.add_parser("faults", help="the fault table: the recommended method under "
                       "camera and measurement faults, with and without estimation")
    f.add_argument("--out", type=_folder, required=True,
                   help="folder for the runs, faults.md, faults.json")
    f.add_argument("--only", nargs="+", default=None, metavar="FAULT",
                   help="faults to run (an unknown name is refused with the list)")
    f.add_argument("--duration", type=_duration, default=None,
                   help="override the duration [s]")
    f.set_defaults(func=_faults)

    b = sub.add_parser("bench", help="time the loop's parts")
    b.add_argument("--json", action="store_true", help="one JSON object on one line")
    b.add_argument("--quick", action="store_true", help="fewer repetitions, 10 s run")
    b.set_defaults(func=_bench)

    pl = sub.add_parser("plot", help="Fig. 2-4 for a run folder")
    pl.add_argument("run_dir")
    pl.add_argument("--out", type=_folder, default=None)
    pl.set_defaults(func=_plot)

    rp = sub.add_parser("replay", help="play a run in MeshCat (or export HTML)")
    rp.add_argument("run_dir")
    rp.add_argument("--port", type=int, default=None, help="MeshCat server port")
    rp.add_argument("--html", type=_html_file, default=None,
                    help="write a self-contained HTML page instead")
    rp.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    rp.add_argument("--start", type=float, default=None, help="first time shown [s]")
    rp.add_argument("--end", type=float, default=None, help="last time shown [s]")
    rp.add_argument("--fps", type=float, default=30.0, help="animation frame rate")
    rp.add_argument("--no-wait", action="store_true", help="exit right after loading")
    rp.set_defaults(func=_replay)

    su = sub.add_parser("suite", help="generated scenario suites: generate, run, diff")
    ss = su.add_subparsers(dest="suite_command", required=True)
    g = ss.add_parser("generate", help="write N labelled scenarios and index.csv")
    g.add_argument("--seed", type=_int_at_least(0), required=True)
    g.add_argument("--count", type=_int_at_least(1), required=True)
    g.add_argument("--out", type=_folder, required=True, help="suite folder to write")
    g.add_argument("--speed", type=_speed, default=1.0,
                   help="play the master's path this many times faster (same draws)")
    g.add_argument("--jobs", type=_int_at_least(1), default=1, help="worker processes")
    g.add_argument("--path-time", type=_duration, nargs=2, default=(15.0, 35.0),
                   metavar=("MIN", "MAX"), help="range of the path's duration at speed 1 [s]")
    g.add_argument("--arm", choices=("planar", "panda", "ur5"), default="planar",
                   help="the slave: the paper's planar arm, or the Panda or the UR5 writing "
                        "on a random board in 3-D")
    progress_flags(g)
    g.set_defaults(func=_suite_generate)
    sr = ss.add_parser("run", help="run a suite with one avoidance method")
    sr.add_argument("suite_dir")
    sr.add_argument("--method", required=True,
                    help="controller.avoidance: gradient-flow, potential-field, none, ...")
    sr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scenario key for every run, value as TOML "
                    "(controller.gradient_flow.gamma=5); repeatable")
    sr.add_argument("--jobs", type=_int_at_least(1), default=1, help="worker processes")
    sr.add_argument("--out", type=_folder, required=True,
                    help="folder for runs/, suite.csv, suite.md")
    sr.add_argument("--all", action="store_true",
                    help="run every scenario, not only the counted ones")
    sr.add_argument("--force", action="store_true",
                    help="run again scenarios whose run folder is already complete")
    progress_flags(sr)
    sr.set_defaults(func=_suite_run)
    sd = ss.add_parser("diff", help="two runs of one suite: scenarios won and lost, and "
                       "whether the difference is more than chance")
    sd.add_argument("run_a", help="a suite run folder (or its suite.csv): the reference")
    sd.add_argument("run_b", help="another run of the same suite")
    sd.add_argument("--out", help="also write the report to this Markdown file")
    sd.set_defaults(func=_suite_diff)

    c = sub.add_parser("compare", help="every method on every counted scenario of a suite")
    c.add_argument("--suite", required=True, help="a suite folder (wholearm suite generate)")
    c.add_argument("--methods", default="none,potential-field,null-space,cbf-qp,"
                   "gradient-flow:paper,gradient-flow:gradient,gradient-flow:recommended",
                   help="comma-separated avoidance names; gradient-flow:PRESET for a preset")
    c.add_argument("--jobs", type=_int_at_least(1), default=1, help="worker processes")
    c.add_argument("--first", type=_int_at_least(1), default=None, metavar="N",
                   help="only the first N counted scenarios of the suite")
    c.add_argument("--out", type=_folder, required=True,
                   help="folder for compare.csv, compare.md, the figures and one run "
                   "folder per method")
    progress_flags(c)
    c.set_defaults(func=_compare)

    w = sub.add_parser("sweep", help="a grid or random sample over scenario and method "
                       "parameters")
    w.add_argument("spec", help="the sweep's TOML file (README: Sweeps)")
    w.add_argument("--out", type=_folder, required=True, help="folder for points/ and sweep.csv")
    w.add_argument("--jobs", type=_int_at_least(1), default=1,
                   help="worker processes of the local pool")
    w.add_argument("--cluster", type=_address, default=None, metavar="ADDRESS",
                   help="a Dask distributed scheduler (tcp://host:8786) instead of the pool")
    w.add_argument("--resume", action="store_true",
                   help="keep the finished points in OUT and run the others")
    progress_flags(w)
    w.set_defaults(func=_sweep)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``wholearm`` command."""
    args = parser().parse_args(argv)
    # numpy's floating-point warnings (an overflow while an absurd value is checked) would
    # print lines before the one-line error; the checks and the run's guards report every
    # non-finite value themselves. The pools' workers are told so through the environment.
    env = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = "ignore::RuntimeWarning" + (f",{env}" if env else "")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return int(args.func(args) or 0)
    except WholearmError as exc:
        msg = " ".join(str(exc).split())
        print(f"wholearm: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        from .suite.runner import SuiteInterrupted

        if isinstance(exc, SuiteInterrupted):  # a pooled command: what it kept, in its words
            print(f"wholearm: {exc.message}", file=sys.stderr)
            return 143 if exc.terminated else 130
        if isinstance(exc, Terminated):
            print("wholearm: terminated (SIGTERM)", file=sys.stderr)
            return 143
        print("wholearm: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        print("wholearm: error: out of memory; shorten the run (--duration)", file=sys.stderr)
        return 2
    except OSError as exc:  # a file the user named cannot be read or written
        where = f": {exc.filename}" if exc.filename else ""
        print(f"wholearm: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    finally:
        if env is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = env


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
