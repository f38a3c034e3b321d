"""The spatial scenarios (scenarios/spatial/) and the variants of their settings.

    python benchmarks/spatial.py            # about 7 min on 2 shared cores
    python benchmarks/spatial.py FILE ...   # those scenarios only
    python benchmarks/spatial.py --step     # the 16-sphere Panda step, with and without
                                            # the broad phase (about 30 s)

Prints one Markdown row per scenario and variant: collision, minimum clearance, tracking
after settling, the largest joint motion from q0 (the drift of what the task leaves free),
the smallest joint-limit margin, the largest |v| / velocity limit and the torque check.
"""

from __future__ import annotations

import copy
import sys
import tomllib
from pathlib import Path

import numpy as np

from wholearm import scenario

ROOT = Path(__file__).resolve().parent.parent / "scenarios" / "spatial"

VARIANTS = [
    ("PID only (avoidance = none)", None),
    ("shipped settings", {}),
    ("posture = 0", {"posture": 0.0}),
    ("posture = 0.2", {"posture": 0.2}),
    ("null_space_damping = 0", {"null_space_damping": 0.0}),
    ("relative_leak = 0.5 (the planar preset's)", {"relative_leak": 0.5}),
    ("whole_arm_form = influence, alpha = 0.01", {"whole_arm_form": "influence",
                                                  "alpha": 0.01}),
]


def row(name: str, raw: dict) -> str:
    sim = scenario.build(scenario.resolve(raw))
    r = sim.run()
    m = r.metrics
    q = r.arrays["q"]
    vfrac = float(np.max(np.abs(r.arrays["v"]) / sim.robot.model.velocityLimit))
    clr = m["min_clearance_m"]
    return (f"| {name} | {'yes' if m['collided'] else 'no'} | "
            f"{'-' if clr is None else f'{1e3 * clr:.1f}'} | {1e3 * m['tracking_rms_m']:.2f} | "
            f"{1e3 * m['tracking_max_m']:.2f} | {np.abs(q - q[0]).max():.2f} | "
            f"{m['min_joint_margin_rad']:.2f} | {vfrac:.2f} | "
            f"{'yes' if m['torques_inside_limits'] else 'no'} |")


def main(files: list[str]) -> None:
    print("| scenario, variant | collided | min clearance [mm] | rms [mm] | max [mm] | "
          "drift [rad] | min joint margin [rad] | max \\|v\\|/limit | torques inside |")
    print("|---|---|---|---|---|---|---|---|---|")
    for f in files:
        base = tomllib.loads(Path(f).read_text())
        for label, over in VARIANTS:
            raw = copy.deepcopy(base)
            if over is None:
                raw["controller"] = {"avoidance": "none"}
            else:
                raw["controller"]["gradient_flow"].update(over)
            print(row(f"{base['name']}: {label}", raw), flush=True)


def step_costs() -> None:
    """The Panda's 16-sphere avoiding step [us], the linear potential (every pair computed)
    against the influence form (the broad phase skips pairs beyond d0 = 0.1 m), side by
    side in the same blocks."""
    from wholearm.bench import PANDA_Q0, _avoiding_step, _side_by_side_us, panda_scenario

    fns = {}
    for form, over in (("linear", {}), ("influence", {"whole_arm_form": "influence",
                                                      "alpha": 0.01})):
        raw = panda_scenario(16)
        raw["controller"]["gradient_flow"].update(over)
        sim = scenario.build(scenario.resolve(raw))
        sim.controller.reset()
        obs = np.array([o.position(0.0) for o in sim.obstacles])
        radii = np.array([o.radius for o in sim.obstacles])
        fns[f"panda_step_us_16_{form}"] = (_avoiding_step(
            sim.robot, sim.controller.slave, sim.avoidance, np.array(PANDA_Q0), obs, radii,
            sim.dt), 300)
    print({k: round(v, 1) for k, v in _side_by_side_us(fns, rounds=5).items()})


if __name__ == "__main__":
    if sys.argv[1:] == ["--step"]:
        step_costs()
        sys.exit(0)
    main(sys.argv[1:] or [str(ROOT / n) for n in ("panda-board.toml", "ur5-table.toml",
                                                   "panda-eight.toml")])
