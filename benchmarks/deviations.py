"""Measure the effect of each deviation from the paper (README, "Deviations from the paper").

Runs the paper's scenario (and the "stops against the arm" scenario of the tests) with each
design choice switched back towards the paper, and prints one markdown table.

    python benchmarks/deviations.py            # about 3 minutes on 2 cores
"""

from __future__ import annotations

import copy
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from wholearm.paper import paper_runs
from wholearm.scenario import build, resolve

STOP = Path(__file__).resolve().parent.parent / "tests" / "scenarios" / "stop.toml"


def variants() -> list[tuple[str, str, dict]]:
    """(group, label, raw scenario)."""
    runs = paper_runs()
    free, hit = runs["no-obstacle"], runs["obstacle-no-avoidance"]
    out = []

    def pid(label, **ctl_robot):
        raw = copy.deepcopy(free)
        for k, v in ctl_robot.items():
            sect, key = k.split("__")
            raw.setdefault(sect, {})[key] = v
        out.append(("PID only, no obstacle", label, raw))

    pid("project defaults (armature 1e-3 kg m^2, G(q) feed-forward)")
    pid("literal (5): no G(q) feed-forward", controller__gravity_compensation=False)
    pid("Table I alone: armature 0", robot__armature=0.0)
    pid("Table I alone and literal (5)", robot__armature=0.0,
        controller__gravity_compensation=False)

    stop = tomllib.loads(STOP.read_text())
    for scen_name, base in (("paper scenario", hit), ("stops against the arm", stop)):
        def gf(label, controller=None, **opts):
            raw = copy.deepcopy(base)
            raw.setdefault("controller", {})["avoidance"] = "gradient-flow"
            raw["controller"].update(controller or {})
            # The first release's flow: these rows measure its deviations (README).
            raw["controller"]["gradient_flow"] = {"preset": "gradient", **opts}
            out.append((f"gradient flow, {scen_name}", label, raw))

        gf("first-order flow (preset gradient)")
        gf("printed parameters (preset = paper)", preset="paper")
        gf("e_o squared as in (18) (whole_arm_form = squared)", whole_arm_form="squared")
        gf("link-end distances (18) (distance = link-ends)", distance="link-ends")
        gf("decoupled gradient (21) (gradient = paper)", gradient="paper")
        gf("no forgetting in (14) (forgetting = 0)", forgetting=0.0)
        gf("no leak on tau_o (tau_o_leak = 0)", tau_o_leak=0.0)
        gf("tracking weight 1 (tracking_weight = 1)", tracking_weight=1.0)
        for g in (15.0, 25.0, 30.0, 40.0):
            gf(f"gamma = {g:g}", gamma=g)
        gf("joint damping 0.3 N m s/rad (controller.joint_damping)",
           controller={"joint_damping": 0.3})
        gf("joint damping 0.3 and gamma = 80", controller={"joint_damping": 0.3}, gamma=80.0)

        raw = copy.deepcopy(base)
        raw.setdefault("controller", {})["avoidance"] = "potential-field"
        out.append((f"gradient flow, {scen_name}",
                    "classic alternative: potential field in the null space", raw))
    fast = copy.deepcopy(hit)
    fast["duration"] = 20.0  # the same text written 3x faster, the same obstacle
    for label, ctl, opts in (("first-order flow (preset gradient)", {}, {}),
                             ("gamma = 25", {}, {"gamma": 25.0}),
                             ("joint damping 0.3 and gamma = 25", {"joint_damping": 0.3},
                              {"gamma": 25.0}),
                             ("joint damping 0.3 and gamma = 40", {"joint_damping": 0.3},
                              {"gamma": 40.0})):
        raw = copy.deepcopy(fast)
        raw["controller"] = {**raw["controller"], "avoidance": "gradient-flow", **ctl}
        raw["controller"]["gradient_flow"] = {"preset": "gradient", **opts}
        out.append(("gradient flow, paper scenario 3x faster (20 s)", label, raw))
    return out


def run_one(item):
    group, label, raw = item
    res = build(resolve(raw)).run()
    return group, label, res.metrics


def fmt(m: dict) -> str:
    def mm(x):
        return "-" if x is None else f"{1000 * x:.2f}"

    per = ", ".join(f"{1000 * c:.1f}" for c in m.get("min_clearance_per_link_m", [])) or "-"
    return (f"{'yes' if m['collided'] else 'no'} | {per} | {mm(m['tracking_rms_m'])} | "
            f"{mm(m['tracking_max_m'])} | {m['min_joint_margin_rad']:.3f} | "
            f"{100 * m['saturated_fraction']:.1f}% | {'yes' if m['finite'] else 'NO'}")


def main() -> int:
    items = variants()
    print("| case | variant | collided | min clearance per link [mm] | rms [mm] | max [mm] | "
          "min joint margin [rad] | saturated | finite |")
    print("|---|---|---|---|---|---|---|---|---|")
    with ProcessPoolExecutor(2) as ex:
        for group, label, m in ex.map(run_one, items):
            print(f"| {group} | {label} | {fmt(m)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
