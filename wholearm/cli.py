"""The ``wholearm`` command line.

Errors from bad input print one line, ``wholearm: error: ...``, and exit with code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .exceptions import WholearmError


def _simulate(args) -> int:
    from .io import write_run
    from .scenario import build, load

    sc = load(args.scenario)
    if args.duration is not None:
        sc["duration"] = args.duration
    sim = build(sc)
    res = sim.run(progress=args.progress, label=sc["name"])
    write_run(args.out, sc, res)
    _print_metrics(res.metrics, args.out)
    if not res.completed:
        print(f"wholearm: run stopped early ({res.error}); partial results in {args.out}",
              file=sys.stderr)
        return 1
    return 0


def _print_metrics(m: dict, out) -> None:
    keys = ("collided", "min_clearance_m", "tracking_rms_m", "tracking_max_m",
            "min_joint_margin_rad", "saturated_fraction", "realtime_factor")
    print(json.dumps({k: m.get(k) for k in keys}))
    print(f"results in {out}")


def _reproduce(args) -> int:
    from .paper import reproduce

    results = reproduce(args.out, progress=args.progress, only=args.only,
                        duration=args.duration)
    print((Path(args.out) / "summary.md").read_text(encoding="utf-8"))
    return 0 if all(m.get("completed", True) for m in results.values()) else 1


def _bench(args) -> int:
    from .bench import run_bench

    res = run_bench(quick=args.quick)
    print(json.dumps(res) if args.json else json.dumps(res, indent=2))
    return 0


def _plot(args) -> int:
    from .plots import plot_run

    for p in plot_run(args.run_dir, args.out):
        print(p)
    return 0


def _replay(args) -> int:
    from . import viz

    return viz.replay_cli(args)


def parser() -> argparse.ArgumentParser:
    """The argument parser (also used to document the commands)."""
    p = argparse.ArgumentParser(prog="wholearm", description=__doc__.splitlines()[0])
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
    s.add_argument("--duration", type=float, default=None, help="override the duration [s]")
    progress_flags(s)
    s.set_defaults(func=_simulate)

    r = sub.add_parser("reproduce-paper", help="run the paper's experiment and its figures")
    r.add_argument("--out", default="paper-results")
    r.add_argument("--only", nargs="*", default=None, help="run names to keep")
    r.add_argument("--duration", type=float, default=None, help="override the duration [s]")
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


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
