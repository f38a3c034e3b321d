"""How many of a suite's counted scenarios can a controller that does not know the future
solve? The causal oracle (``wholearm.suite.oracle.check(start="causal")``) labels each
counted scenario; the success of suite runs is then counted over both sets.

    python benchmarks/causal_oracle.py SUITE_DIR [--jobs 2] [--runs OUT_DIR ...]

Writes SUITE_DIR/causal.csv (once; read back on later calls) and prints one line per run:
its success over the counted scenarios and over the causally feasible ones.
"""

from __future__ import annotations

import argparse
import csv
import os
import tomllib
from concurrent.futures import ProcessPoolExecutor


def label(path: str) -> tuple[str, bool, float]:
    from wholearm.scenario import resolve
    from wholearm.suite.oracle import check, nominal_run

    with open(path, "rb") as f:
        s = resolve(tomllib.load(f))
    f = check(s, nominal_run(s), start="causal")
    return os.path.basename(path)[:-5], f.feasible, f.min_clearance_m


def labels(suite: str, jobs: int) -> dict[str, bool]:
    out = os.path.join(suite, "causal.csv")
    if os.path.exists(out):
        with open(out) as f:
            return {r["scenario"]: r["causal_feasible"] == "True" for r in csv.DictReader(f)}
    with open(os.path.join(suite, "index.csv")) as f:
        rows = [r for r in csv.DictReader(f) if r["counted"] == "true"]
    files = [os.path.join(suite, r["scenario"] + ".toml") for r in rows]
    res = {}
    with ProcessPoolExecutor(jobs) as ex, open(out + ".part", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scenario", "causal_feasible", "causal_min_clearance_m"])
        for name, ok, c in ex.map(label, files):
            w.writerow([name, ok, f"{c:.6f}"])
            res[name] = ok
    os.replace(out + ".part", out)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("suite")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--runs", nargs="*", default=[])
    a = ap.parse_args()
    causal = labels(a.suite, a.jobs)
    n_c = sum(causal.values())
    print(f"{a.suite}: {len(causal)} counted, {n_c} causally feasible "
          f"({100 * n_c / max(len(causal), 1):.1f} %)")
    for run in a.runs:
        with open(os.path.join(run, "suite.csv")) as f:
            rows = {r["scenario"]: r["success"] == "true" for r in csv.DictReader(f)
                    if r["scenario"] in causal}
        s_all = sum(rows.values())
        s_c = sum(v for k, v in rows.items() if causal[k])
        print(f"{run}: {s_all} of {len(rows)} counted ({100 * s_all / max(len(rows), 1):.1f} %); "
              f"{s_c} of {n_c} causally feasible ({100 * s_c / max(n_c, 1):.1f} %)")


if __name__ == "__main__":
    main()
