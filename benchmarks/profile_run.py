"""Where a whole run's time goes: the paper's run with avoidance, part by part.

    python benchmarks/profile_run.py                      # obstacle-recommended, 60 s
    python benchmarks/profile_run.py obstacle-no-avoidance 20
    python benchmarks/profile_run.py --numpy              # the reference backends
    python benchmarks/profile_run.py obstacle-no-avoidance 20 --substeps=1  # the plant's

Each part is timed around its own calls inside one ``Simulation.run`` on the thread's CPU
clock (a busy machine's preemptions do not reach it; the wall clock is printed too). The
parts nest: the controller's step holds the avoidance's advance, which holds the objective
(the distance query and the self-motion scan among it). "loop" is the simulation loop's
own work (the master, the obstacles' motion, recording) and the timers' overhead: the run's
CPU time less the parts at the top level. The figures are microseconds per control step
(500 Hz), so the real-time factor is ``2000 / total``.
"""

from __future__ import annotations

import functools
import sys
import time
from collections import Counter

import wholearm.sim as simmod
from wholearm.avoidance.gradient_flow import GradientFlow
from wholearm.camera import CameraStream
from wholearm.closed_loop import ClosedLoop
from wholearm.objective import ClearanceTerm, SelfMotionTerm
from wholearm.paper import paper_runs
from wholearm.plant import Plant
from wholearm.runtime import Controller
from wholearm.scenario import build, resolve
from wholearm.sensitivity import SensitivitySystem

#: (owner, method, label, depth): depth 0 parts add up to the run with "loop"
PARTS = [
    (Plant, "step", "plant (RK4 substeps, ABA)", 0),
    (CameraStream, "step", "camera (10 Hz frames, rasterized)", 0),
    (Controller, "step", "controller step", 0),
    (GradientFlow, "advance", "  avoidance: (14), (10)", 1),
    (ClosedLoop, "jacobians", "    closed-loop Jacobians (13)", 2),
    (SensitivitySystem, "step", "    sensitivity step (14)", 2),
    (ClearanceTerm, "distances", "    whole-arm distance query", 2),
    (SelfMotionTerm, "update", "    self-motion scan (in parts)", 2),
]


def main(argv: list[str]) -> None:
    numpy = "--numpy" in argv
    substeps = [int(a.split("=", 1)[1]) for a in argv if a.startswith("--substeps=")]
    args = [a for a in argv if not a.startswith("--")]
    name = args[0] if args else "obstacle-recommended"
    dur = float(args[1]) if len(args) > 1 else 60.0
    spent: Counter[str] = Counter()
    for owner, meth, label, _ in PARTS:
        f = getattr(owner, meth)

        @functools.wraps(f)
        def timed(*a, _f=f, _label=label, **k):
            c0 = time.thread_time()
            try:
                return _f(*a, **k)
            finally:
                spent[_label] += time.thread_time() - c0

        setattr(owner, meth, timed)
    metrics_f = simmod.compute_metrics

    def timed_metrics(*a, **k):
        c0 = time.thread_time()
        try:
            return metrics_f(*a, **k)
        finally:
            spent["metrics (clearances over the run)"] += time.thread_time() - c0

    simmod.compute_metrics = timed_metrics
    raw = {**paper_runs()[name], "duration": dur}
    if substeps:  # the plant's RK4 substeps per control step (the scenario's default: 4)
        raw["simulation"] = {**raw.get("simulation", {}), "plant_substeps": substeps[-1]}
    if numpy:
        raw["controller"] = {**raw.get("controller", {}),
                             "gradient_flow": {**raw.get("controller", {}).get(
                                 "gradient_flow", {}), "backend": "numpy"}}
    sim = build(resolve(raw))
    if numpy:
        sim.plant.backend = "numpy"
    c0, w0 = time.thread_time(), time.perf_counter()
    res = sim.run()
    cpu, wall = time.thread_time() - c0, time.perf_counter() - w0
    steps = res.metrics["control_steps"]
    top = sum(v for (o, m, lab, d) in PARTS if d == 0 for v in [spent[lab]])
    top += spent["metrics (clearances over the run)"]
    rows = [(lab, spent[lab]) for (_, _, lab, _) in PARTS]
    rows.append(("metrics (clearances over the run)", spent["metrics (clearances over the run)"]))
    rows.append(("loop (master, obstacles, recording, timers)", cpu - top))
    print(f"{name}, {dur:g} s, {steps} steps, backends "
          f"{'numpy' if numpy else 'default'}: CPU {cpu:.2f} s (real-time factor "
          f"{dur / cpu:.2f}), wall {wall:.2f} s ({dur / wall:.2f})")
    print("| part | us/step | share |\n|---|---|---|")
    for lab, v in rows:
        if v > 0 or not lab.startswith(" "):
            print(f"| {lab} | {1e6 * v / steps:.1f} | {100 * v / cpu:.1f} % |")
    print(f"| total | {1e6 * cpu / steps:.1f} | 100 % |")


if __name__ == "__main__":
    main(sys.argv[1:])
