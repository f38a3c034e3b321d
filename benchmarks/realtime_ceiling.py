"""How fast the paper's run can go before the avoidance costs anything.

    python benchmarks/realtime_ceiling.py            # 3 rounds of 20 s runs
    python benchmarks/realtime_ceiling.py 5 60       # 5 rounds of 60 s runs

Runs ``obstacle-no-avoidance`` (the PID alone, with the camera, the recording and the
metrics) with the plant's 4 RK4 substeps (the default) and with 1, alternately, and prints
each run's wall-clock microseconds per control step and real-time factor, then the
smallest of each (a busy or throttled machine only adds time). The avoiding run can be no
faster than the faster of the two.
"""

from __future__ import annotations

import sys
import time

from wholearm.paper import paper_runs
from wholearm.scenario import build, resolve


def main(argv: list[str]) -> None:
    rounds = int(argv[0]) if argv else 3
    dur = float(argv[1]) if len(argv) > 1 else 20.0
    name = "obstacle-no-avoidance"
    best: dict[int, float] = {}
    for _ in range(rounds):
        for sub in (4, 1):
            raw = {**paper_runs()[name], "duration": dur,
                   "simulation": {"plant_substeps": sub}}
            sim = build(resolve(raw))
            w0 = time.perf_counter()
            res = sim.run()
            us = 1e6 * (time.perf_counter() - w0) / res.metrics["control_steps"]
            best[sub] = min(best.get(sub, us), us)
            print(f"{name}, {dur:g} s, plant_substeps {sub}: {us:.0f} us/step "
                  f"({2000 / us:.1f} x real time)")
    for sub, us in best.items():
        print(f"smallest, plant_substeps {sub}: {us:.0f} us/step ({2000 / us:.1f} x real time)")
    print(f"1 substep over 4: {best[1] / best[4]:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
