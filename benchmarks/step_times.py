"""Per-call cost of the controller's step along one run: p50, p99, the largest, and how
many calls exceed the 2 ms period.

    python benchmarks/step_times.py scenarios/spatial/panda-board.toml
    python benchmarks/step_times.py scenarios/spatial/panda-board.toml sampled_per_step=0

Extra arguments set ``[controller.gradient_flow]`` keys (JSON values); ``DUR`` (seconds,
default 14) shortens or lengthens the run. Each call is timed around ``Controller.step``
inside ``Simulation.run`` (the plant, camera and recording are outside it).
"""

import sys, time, json, numpy as np
import wholearm.scenario as S
path = sys.argv[1]; sets = sys.argv[2:]
raw = S.read_toml(path); raw["duration"] = float(__import__("os").environ.get("DUR", "14"))
for kv in sets:
    k, v = kv.split("=", 1); raw["controller"]["gradient_flow"][k] = json.loads(v)
sim = S.build(S.resolve(raw))
ctl = sim.controller
orig = ctl.step
T = []
def timed(*a, **k):
    t0 = time.perf_counter(); r = orig(*a, **k); T.append(time.perf_counter() - t0); return r
ctl.step = timed
r = sim.run()
T = np.array(T[1:]) * 1e6
slow = np.flatnonzero(T > 2000); print("slow steps at", (slow[:12] + 1) * sim.dt)
late = T[int(1.1 / sim.dt):]  # after the one-off first steps (the start, the flow's start)
print(sets, "p50 %.0f us, p99 %.0f, max %.0f (after 1.1 s: %.0f), steps over 2 ms: %d of %d"
      % (np.median(T), np.percentile(T, 99), T.max(), late.max(), (T > 2000).sum(), len(T)),
      "min clearance", round(r.metrics["min_clearance_m"], 4))
