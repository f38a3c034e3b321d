"""The hand-written held-out set (tests/scenarios/handwritten/), every method: a table.

    python benchmarks/handwritten.py                      # none, potential-field, gradient-flow
    python benchmarks/handwritten.py gradient-flow null-space

For each scenario and method: whether it succeeds by the suite's rule (no collision,
tracking rms <= 3 mm and maximum <= 15 mm after settle_s, joints and torques inside their
limits, a completed run), the smallest clearance and the tracking. Prints a Markdown table
and the success count per method.
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

from wholearm.scenario import build, resolve

HERE = Path(__file__).resolve().parent.parent / "tests" / "scenarios" / "handwritten"


def success(m: dict) -> bool:
    return bool(m["completed"] and not m["collided"] and m["tracking_rms_m"] <= 3e-3
                and m["tracking_max_m"] <= 15e-3 and m["joints_inside_limits"]
                and m["torques_inside_limits"])


def main(methods: list[str]) -> None:
    methods = methods or ["none", "potential-field", "gradient-flow"]
    wins = dict.fromkeys(methods, 0)
    names = sorted(p.stem for p in HERE.glob("*.toml"))
    print("| scenario | " + " | ".join(methods) + " |")
    print("|---|" + "---|" * len(methods))
    for name in names:
        cells = []
        for method in methods:
            raw = tomllib.loads((HERE / f"{name}.toml").read_text())
            raw["controller"] = {**raw.get("controller", {}), "avoidance": method}
            m = build(resolve(raw)).run().metrics
            ok = success(m)
            wins[method] += ok
            cells.append(f"{'ok' if ok else '**lost**'}: {1e3 * m['min_clearance_m']:.1f} mm, "
                         f"{1e3 * m['tracking_rms_m']:.2f} / {1e3 * m['tracking_max_m']:.1f} mm")
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)
    print("\n" + ", ".join(f"{k}: {v} of {len(names)}" for k, v in wins.items()))


if __name__ == "__main__":
    main(sys.argv[1:])
