"""Which QP solver for the cbf-qp filter: time the candidates on the filter's own problems.

Runs tests/scenarios/link1.toml with ``avoidance = "cbf-qp"``, keeps every QP the filter
built while a link-obstacle barrier was active (up to ``--count``), then solves each one
with every solver through qpsolvers, the same problems in interleaved order, and prints the
mean and 99th percentile time per solve and the largest difference from daqp's solution
(all through qpsolvers, as the filter calls them; "daqp (own API)" is daqp.solve called
directly, to see what qpsolvers' conversions cost). Needs the ``qp`` extra and, for the other
candidates, ``pip install quadprog proxsuite osqp``.

    python benchmarks/qp_solvers.py [--count 400] [--reps 5]
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path

import numpy as np
import qpsolvers

from wholearm.avoidance.cbf_qp import SOLVERS
from wholearm.scenario import build, resolve

ROOT = Path(__file__).resolve().parent.parent


def collect(count: int) -> list[dict]:
    raw = tomllib.loads((ROOT / "tests/scenarios/link1.toml").read_text())
    raw["controller"] = {"avoidance": "cbf-qp"}
    raw["duration"] = 30.0
    sim = build(resolve(raw))
    filt = sim.controller.avoidance
    problems: list[dict] = []
    orig = filt.command

    def spy(u):
        out = orig(u)
        if len(filt.last["b"]) > 2 * filt.n and len(problems) < count:
            problems.append({k: filt.last[k] for k in ("P", "q", "G", "h", "lb", "ub")})
        return out

    filt.command = spy
    sim.run()
    return problems


def daqp_direct(P, q, G, h, lb, ub) -> np.ndarray:
    """daqp.solve on the same problem: simple bounds first, then ``G x <= h``."""
    import daqp

    bupper = np.r_[np.minimum(ub, 1e30), h]
    blower = np.r_[np.maximum(lb, -1e30), np.full(len(h), -1e30)]
    sense = np.zeros(len(bupper), dtype=np.int32)
    x, _, flag, _ = daqp.solve(P, q, np.ascontiguousarray(G), bupper, blower, sense)
    assert flag > 0
    return x


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=400)
    ap.add_argument("--reps", type=int, default=5)
    a = ap.parse_args()
    problems = collect(a.count)
    sizes = [len(p["q"]) for p in problems]
    print(f"{len(problems)} problems, {min(sizes)}-{max(sizes)} variables "
          f"(3 torques + one slack per barrier)")
    solvers = [s for s in SOLVERS if s in qpsolvers.available_solvers]
    solvers.insert(0, "daqp (own API)")
    times: dict[str, list[float]] = {s: [] for s in solvers}
    ref = [qpsolvers.solve_qp(**p, solver="daqp") for p in problems]
    err = dict.fromkeys(solvers, 0.0)
    for _ in range(a.reps):
        for i, p in enumerate(problems):
            for s in solvers:
                t0 = time.perf_counter_ns()
                if s == "daqp (own API)":
                    x = daqp_direct(**p)
                else:
                    x = qpsolvers.solve_qp(**p, solver=s)
                times[s].append((time.perf_counter_ns() - t0) / 1e3)
                err[s] = max(err[s], float(np.max(np.abs(x[:3] - ref[i][:3]))))
    print("| solver | mean [us] | p99 [us] | max torque difference from daqp [N m] |")
    print("|---|---|---|---|")
    for s in solvers:
        t = np.asarray(times[s])
        print(f"| {s} | {t.mean():.1f} | {np.percentile(t, 99):.1f} | {err[s]:.1e} |")


if __name__ == "__main__":
    main()
