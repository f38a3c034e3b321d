"""The recommended flow's parts, compared on the first counted scenarios of a suite.

Each variant is the gradient flow with the given overrides; the success rule is the suite's
(`wholearm.suite.report.verdict`). The README's "candidates, compared" table is

    python benchmarks/suite_ablation.py suite-seed1 --first 40     # about 30 min on 2 cores

with the suite made by `wholearm suite generate --seed 1 --count 200 --out suite-seed1`.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from wholearm.suite.report import verdict
from wholearm.suite.runner import apply_overrides, parse_overrides, read_index

GF = "controller.gradient_flow"
VARIANTS = {
    'first-order flow (`preset = "gradient"`)': [f'{GF}.preset="gradient"'],
    "first-order flow with null-space damping (b = 20 1/s, `self_motion = 0`)":
        [f'{GF}.flow="gradient"', f"{GF}.null_space_damping=20.0", f"{GF}.tau_o_leak=5.0",
         f"{GF}.gamma=20.0", f"{GF}.self_motion=0.0"],
    "LM step, null-space damping, trust region, no scan (`self_motion = 0`)":
        [f"{GF}.self_motion=0.0"],
    "LM step and scan, no null-space damping (`null_space_damping = 0`)":
        [f"{GF}.null_space_damping=0.0"],
    "LM step, damping and scan, no trust region (`lm_step_max = 100`)":
        [f"{GF}.lm_step_max=100.0"],
    "**recommended**: LM step, damping, trust region and scan": [],
}


def _one(job) -> bool:
    import tomllib

    from wholearm.scenario import build, resolve

    path, method, ov = job
    raw = apply_overrides(tomllib.loads(Path(path).read_text()), method, ov)
    try:
        metrics = build(resolve(raw)).run().metrics
    except Exception:  # a variant that cannot run counts as a failure
        return False
    return verdict(metrics)[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("suite")
    ap.add_argument("--first", type=int, default=40, help="counted scenarios to run (40)")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    rows = [r for r in read_index(args.suite) if r["counted"]][: args.first]
    files = [str(Path(args.suite) / f"{r['scenario']}.toml") for r in rows]
    variants = {**VARIANTS, "potential field (null space)": None}
    print("| variant | success |\n|---|---|")
    with ProcessPoolExecutor(args.jobs) as ex:
        for label, sets in variants.items():
            method = "potential-field" if sets is None else "gradient-flow"
            ov = parse_overrides(sets or [])
            ok = sum(ex.map(_one, [(f, method, ov) for f in files]))
            print(f"| {label} | {ok} of {len(files)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
