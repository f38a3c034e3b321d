"""The recommended flow's parts, compared on the first counted scenarios of a suite.

Each variant is the gradient flow with the given overrides; the success rule is the suite's
(`wholearm.suite.report.verdict`). The README's "candidates, compared" table is

    python benchmarks/suite_ablation.py suite-seed1 --first 40     # about 30 min on 2 cores

and its table of the self-motion's choice and drive (scan or plan; the flow's pull or the
null-space damping) is

    python benchmarks/suite_ablation.py suite-seed1 --first 40 --group self-motion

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
#: How the self-motion is chosen (scan or plan) and driven (the flow's pull, or the
#: null-space damping tracking a velocity toward the chosen posture).
SELF_MOTION = {
    "**recommended**: scan, the flow's pull": [],
    "scan, damping drive (1.5 rad/s, lead 0.5 s)": [f'{GF}.self_motion_drive="damping"'],
    "plan, the flow's pull": [f'{GF}.self_motion_mode="plan"'],
    "plan, damping drive (1.5 rad/s, lead 0.5 s)":
        [f'{GF}.self_motion_mode="plan"', f'{GF}.self_motion_drive="damping"'],
    "plan, damping drive (2.5 rad/s, lead 0.3 s; plans at 2.5 rad/s)":
        [f'{GF}.self_motion_mode="plan"', f'{GF}.self_motion_drive="damping"',
         f"{GF}.drive_speed=2.5", f"{GF}.drive_lead_s=0.3", f"{GF}.plan_joint_speed=2.5"],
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
    ap.add_argument("--group", choices=("flow", "self-motion"), default="flow",
                    help="the flow's parts (default) or the self-motion's choice and drive")
    args = ap.parse_args(argv)
    rows = [r for r in read_index(args.suite) if r["counted"]][: args.first]
    files = [str(Path(args.suite) / f"{r['scenario']}.toml") for r in rows]
    variants = ({**VARIANTS, "potential field (null space)": None} if args.group == "flow"
                else SELF_MOTION)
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
