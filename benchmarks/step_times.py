"""Per-call cost of the controller's step along one run: p50, p99, the largest, and how
many calls exceed the 2 ms period.

    python benchmarks/step_times.py scenarios/spatial/panda-board.toml
    python benchmarks/step_times.py scenarios/spatial/panda-board.toml sampled_per_step=0

Extra arguments set ``[controller.gradient_flow]`` keys (JSON values); ``DUR`` (seconds,
default 14) shortens or lengthens the run. Each call is timed around ``Controller.step``
inside ``Simulation.run`` (the plant, camera and recording are outside it), on the wall
clock and on the thread's CPU clock (which the preemptions of a busy machine, some 4 ms
each, do not reach). The second line gives the CPU clock's figures.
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
T, C = [], []
def timed(*a, **k):
    t0, c0 = time.perf_counter(), time.thread_time()
    r = orig(*a, **k)
    C.append(time.thread_time() - c0); T.append(time.perf_counter() - t0)
    return r
ctl.step = timed
r = sim.run()
slow = np.flatnonzero(np.array(C[1:]) > 2e-3); print("slow steps (CPU clock) at", (slow[:12] + 1) * sim.dt)
for clock, X in (("wall", T), ("cpu", C)):
    X = np.array(X[1:]) * 1e6
    late = X[int(1.1 / sim.dt):]  # after the one-off first steps (the start, the flow's start)
    print(sets, clock, "p50 %.0f us, p99 %.0f, max %.0f (after 1.1 s: %.0f), steps over 2 ms: "
          "%d of %d (after 1.1 s: %d)" % (np.median(X), np.percentile(X, 99), X.max(),
                                         late.max(), (X > 2000).sum(), len(X),
                                         (late > 2000).sum()),
          "min clearance", round(r.metrics["min_clearance_m"], 4))
