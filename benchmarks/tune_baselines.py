"""Fair tuning of the baselines: one procedure, the same budget for each method.

For every method, ``--budget`` candidate settings (the first points of its list below,
in order) are run on the same tuning subset: the first
``--first`` counted scenarios of the tuning suite. Each candidate is scored by the suite's
success rule (``wholearm.suite.report.verdict``): the number of successes, ties broken by
the smaller median tracking maximum. The winner of each method is printed as the
``--set`` options to run it with, and as the preset ``wholearm compare`` uses (README,
"Against the alternatives").

    nice -n 10 python benchmarks/tune_baselines.py /work/suite-seed1 --first 24 --budget 4 \\
        --jobs 2 --out tune

Every run folder is kept under ``OUT/<method>-<i>/``; running the command again reads the
finished ones (``wholearm suite run``'s resumption). The gradient flow's presets are not
tuned here: "paper" is the printed parameters, "gradient" the first release's, and
"recommended" was tuned on the same suite (seed 1) with a far larger budget (README).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from wholearm.suite.runner import read_index, run
from wholearm.suite.table import write_csv

#: Candidate settings per method, in the order they are tried; the winner of each is its
#: default (README, "Tuning, the same for every baseline").
CANDIDATES: dict[str, list[dict[str, float]]] = {
    "potential-field": [
        {"eta": 2e-4, "influence": 0.10},
        {"eta": 1e-3, "influence": 0.10},
        {"eta": 5e-5, "influence": 0.10},
        {"eta": 2e-4, "influence": 0.20},
        {"eta": 1e-3, "influence": 0.20},
    ],
    "null-space": [
        {"gain": 1.0, "damping": 20.0},
        {"gain": 3.0, "damping": 20.0},
        {"gain": 10.0, "damping": 20.0},
        {"gain": 3.0, "damping": 5.0},
        {"gain": 30.0, "damping": 20.0},
    ],
    "cbf-qp": [
        {"a1": 10.0, "a2": 10.0, "margin": 0.01},
        {"a1": 5.0, "a2": 5.0, "margin": 0.01},
        {"a1": 20.0, "a2": 20.0, "margin": 0.01},
        {"a1": 10.0, "a2": 10.0, "margin": 0.03},
        {"a1": 3.0, "a2": 3.0, "margin": 0.02},
    ],
}


def subset(suite: Path, first: int, out: Path) -> Path:
    """A suite folder holding the first ``first`` counted scenarios of ``suite``."""
    rows = [r for r in read_index(suite) if r.get("counted")][:first]
    d = out / "subset"
    d.mkdir(parents=True, exist_ok=True)
    for r in rows:
        name = f"{r['scenario']}.toml"
        (d / name).write_text((suite / name).read_text(encoding="utf-8"), encoding="utf-8")
    write_csv(d / "index.csv", rows, list(rows[0]))
    return d


def overrides(method: str, values: dict[str, float]) -> list[str]:
    table = method.replace("-", "_")
    return [f"controller.{table}.{k}={v!r}" for k, v in values.items()]


def score(rows: list[dict]) -> tuple[int, float]:
    ok = sum(1 for r in rows if r.get("success"))
    track = [r["tracking_max_m"] for r in rows if r.get("tracking_max_m") is not None]
    return ok, statistics.median(track) if track else float("inf")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("suite", type=Path)
    ap.add_argument("--first", type=int, default=24)
    ap.add_argument("--budget", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--methods", default=",".join(CANDIDATES))
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    methods = a.methods.split(",")
    for m in methods:
        if m not in CANDIDATES:
            print(f"tune_baselines: error: unknown method '{m}'; choices: "
                  f"{', '.join(CANDIDATES)}", file=sys.stderr)
            return 2
        if a.budget > len(CANDIDATES[m]):
            print(f"tune_baselines: error: --budget {a.budget} exceeds the {len(CANDIDATES[m])}"
                  f" candidates of {m}", file=sys.stderr)
            return 2
    sub = subset(a.suite, a.first, a.out)
    n = len(read_index(sub))
    print(f"tuning subset: the first {n} counted scenarios of {a.suite}; budget {a.budget} "
          "settings per method\n")
    print("| method | setting | success | median tracking max [mm] |")
    print("|---|---|---|---|")
    best: dict[str, tuple[tuple[int, float], dict[str, float]]] = {}
    for m in methods:
        for i, values in enumerate(CANDIDATES[m][: a.budget]):
            rows = run(sub, a.out / f"{m}-{i}", method=m, overrides=overrides(m, values),
                       jobs=a.jobs, progress=False)
            s = score(rows)
            text = ", ".join(f"{k} = {v:g}" for k, v in values.items())
            print(f"| {m} | {text} | {s[0]} of {n} | {1e3 * s[1]:.1f} |", flush=True)
            if m not in best or (s[0], -s[1]) > (best[m][0][0], -best[m][0][1]):
                best[m] = (s, values)
    print("\nchosen:")
    for m, (s, values) in best.items():
        print(f"  {m}: {' '.join('--set ' + o for o in overrides(m, values))}  "
              f"({s[0]} of {n})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
