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
#: The scan's choice moved by the flow's pull (the preset before the damping drive).
PULL = f'{GF}.self_motion_drive="flow"'
VARIANTS = {
    'first-order flow (`preset = "gradient"`)': [f'{GF}.preset="gradient"'],
    "first-order flow with null-space damping (b = 20 1/s, `self_motion = 0`)":
        [f'{GF}.flow="gradient"', f"{GF}.null_space_damping=20.0", f"{GF}.tau_o_leak=5.0",
         f"{GF}.gamma=20.0", f"{GF}.self_motion=0.0"],
    "LM step, null-space damping, trust region, no scan (`self_motion = 0`)":
        [f"{GF}.self_motion=0.0"],
    "LM step and scan, no null-space damping (`null_space_damping = 0`)":
        [f"{GF}.null_space_damping=0.0", PULL],
    "LM step, damping and scan, no trust region (`lm_step_max = 100`)":
        [f"{GF}.lm_step_max=100.0", PULL],
    "LM step, damping, trust region and scan (the scan's choice driven by the flow's pull)":
        [PULL],
    "**recommended**: the same, the null-space damping driving the self-motion": [],
}
#: How the self-motion is chosen (scan or plan) and driven (the flow's pull, or the
#: null-space damping tracking a velocity toward the chosen posture).
SELF_MOTION = {
    "scan, the flow's pull": [PULL],
    "**recommended**: scan, damping drive (1.5 rad/s, lead 0.5 s)": [],
    "plan, the flow's pull": [f'{GF}.self_motion_mode="plan"', PULL],
    "plan, damping drive (1.5 rad/s, lead 0.5 s)": [f'{GF}.self_motion_mode="plan"'],
    "plan, damping drive (2.5 rad/s, lead 0.3 s; plans at 2.5 rad/s)":
        [f'{GF}.self_motion_mode="plan"', f"{GF}.drive_speed=2.5", f"{GF}.drive_lead_s=0.3",
         f"{GF}.plan_joint_speed=2.5"],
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
    ap.add_argument("--group", choices=("flow", "self-motion", "plan"), default="flow",
                    help="the flow's parts (default), the self-motion's choice and drive, "
                         "or only the plan's rows of the latter")
    args = ap.parse_args(argv)
    rows = [r for r in read_index(args.suite) if r["counted"]][: args.first]
    files = [str(Path(args.suite) / f"{r['scenario']}.toml") for r in rows]
    variants = {"flow": {**VARIANTS, "potential field (null space)": None},
                "self-motion": SELF_MOTION,
                "plan": {k: v for k, v in SELF_MOTION.items() if k.startswith("plan")}
                }[args.group]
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
