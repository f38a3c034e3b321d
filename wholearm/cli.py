"""The ``wholearm`` command line.

Errors from bad input print one line, ``wholearm: error: ...``, and exit with code 2.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .exceptions import ScenarioError, WholearmError
from .io import to_json


def _simulate(args) -> int:
    from .io import held_sigint, prepare_out, write_run
    from .scenario import build, load, resolve

    sc = load(args.scenario)
    if args.duration is not None:
        sc = resolve({**sc, "duration": args.duration})
    sim = build(sc)
    prepare_out(args.out)  # refuse a bad --out before the run, not after it
    with held_sigint(first_raises=True):  # Ctrl-C stops the loop; a second one waits
        res = sim.run(progress=args.progress, label=sc["name"])
        write_run(args.out, sc, res)
    _print_metrics(res.metrics, args.out)
    if not res.completed:
        return _stopped_early(res.error, res.metrics, sc["duration"], args.out)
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
    with held_sigint(first_raises=True):
        results = reproduce(args.out, progress=args.progress, only=args.only,
                            duration=args.duration)
    print((Path(args.out) / "summary.md").read_text(encoding="utf-8"))
    codes = [_stopped_early(m.get("error"), m, args.duration or runs[name].get("duration"),
                            Path(args.out) / name)
             for name, m in results.items() if not m.get("completed", True)]
    return max(codes, default=0)


def _bench(args) -> int:
    from .bench import run_bench

    res = run_bench(quick=args.quick)
    print(to_json(res) if args.json else to_json(res, indent=2))
    return 0


def _plot(args) -> int:
    from .plots import plot_run

    for p in plot_run(args.run_dir, args.out):
        print(p)
    return 0


def _replay(args) -> int:
    from . import viz

    return viz.replay_cli(args)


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
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(
            f"must be a positive, finite number of seconds, got '{text}'")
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
    s.add_argument("--out", required=True, help="run folder to write")
    s.add_argument("--duration", type=_duration, default=None, help="override the duration [s]")
    progress_flags(s)
    s.set_defaults(func=_simulate)

    r = sub.add_parser("reproduce-paper", help="run the paper's experiment and its figures")
    r.add_argument("--out", default="paper-results")
    r.add_argument("--only", nargs="+", default=None, metavar="NAME",
                   help="run names to keep (an unknown name is refused with the list)")
    r.add_argument("--duration", type=_duration, default=None, help="override the duration [s]")
    progress_flags(r)
    r.set_defaults(func=_reproduce)

    b = sub.add_parser("bench", help="time the loop's parts")
    b.add_argument("--json", action="store_true", help="one JSON object on one line")
    b.add_argument("--quick", action="store_true", help="fewer repetitions, 10 s run")
    b.set_defaults(func=_bench)

    pl = sub.add_parser("plot", help="Fig. 2-4 for a run folder")
    pl.add_argument("run_dir")
    pl.add_argument("--out", default=None)
    pl.set_defaults(func=_plot)

    rp = sub.add_parser("replay", help="play a run in MeshCat (or export HTML)")
    rp.add_argument("run_dir")
    rp.add_argument("--port", type=int, default=None, help="MeshCat server port")
    rp.add_argument("--html", default=None, help="write a self-contained HTML page instead")
    rp.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    rp.add_argument("--start", type=float, default=None, help="first time shown [s]")
    rp.add_argument("--end", type=float, default=None, help="last time shown [s]")
    rp.add_argument("--fps", type=float, default=30.0, help="animation frame rate")
    rp.add_argument("--no-wait", action="store_true", help="exit right after loading")
    rp.set_defaults(func=_replay)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``wholearm`` command."""
    args = parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except WholearmError as exc:
        msg = " ".join(str(exc).split())
        print(f"wholearm: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("wholearm: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        print("wholearm: error: out of memory; shorten the run (--duration)", file=sys.stderr)
        return 2
    except OSError as exc:  # a file the user named cannot be read or written
        where = f": {exc.filename}" if exc.filename else ""
        print(f"wholearm: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
