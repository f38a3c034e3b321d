"""The README's spatial-suite columns from suite runs' ``suite.csv`` files.

    python benchmarks/suite_stats.py prun-s1/suite.csv prun-s2/suite.csv

For each file, over its counted scenarios: how many, how many succeed, the smallest and the
median minimum clearance [mm], the worst tracking rms and maximum [mm] and the worst joint
margin [rad].
"""

from __future__ import annotations

import csv
import statistics
import sys


def main(files: list[str]) -> None:
    print("| run | counted | success | smallest / median clearance [mm] | worst tracking rms "
          "/ max [mm] | worst joint margin [rad] |")
    print("|---|---|---|---|---|---|")
    for f in files:
        with open(f, newline="") as fh:
            rows = [r for r in csv.DictReader(fh) if r["counted"] == "true"]
        if not rows:
            print(f"| {f} | 0 | - | - | - | - |")
            continue
        c = [float(r["min_clearance_m"]) for r in rows]
        succ = sum(r["success"] == "true" for r in rows)
        rms = max(float(r["tracking_rms_m"]) for r in rows)
        mx = max(float(r["tracking_max_m"]) for r in rows)
        jm = min(float(r["min_joint_margin_rad"]) for r in rows)
        print(f"| {f} | {len(rows)} | {succ} ({100 * succ / len(rows):.1f} %) | "
              f"{1e3 * min(c):.1f} / {1e3 * statistics.median(c):.1f} | "
              f"{1e3 * rms:.2f} / {1e3 * mx:.1f} | {jm:.2f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
