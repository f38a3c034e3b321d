"""The run's per-call spread against the machine's: p99 over p50 of ``Controller.step``
along the paper's run, and of a step whose work never changes.

    python benchmarks/step_spread.py          # 3 pairs of 100 000 calls each
    python benchmarks/step_spread.py 5 50000

Each round times :func:`wholearm.bench.step_percentiles` (the recommended preset's
``Controller.step`` replayed along a 20 s paper run, call by call) and then
:func:`wholearm.bench.fixed_step_spread` (the avoiding step at the benchmark's state, the
same work at every call), one after the other, and prints both ratios. Where the two are
alike, the run's spread is the machine's, not the step's varying work.
"""

from __future__ import annotations

import sys

from wholearm.bench import fixed_step_spread, step_percentiles


def main(argv: list[str]) -> None:
    rounds = int(argv[0]) if argv else 3
    calls = int(argv[1]) if len(argv) > 1 else 100_000
    for i in range(rounds):
        run = step_percentiles(calls, 20.0)
        fixed = fixed_step_spread(calls)
        print(f"round {i + 1}: run p50 {run['step_p50_us']:.0f} us, p99 "
              f"{run['step_p99_us']:.0f} us, p99/p50 {run['step_p99_over_p50']:.2f}; "
              f"fixed step p50 {fixed['fixed_step_p50_us']:.0f} us, p99 "
              f"{fixed['fixed_step_p99_us']:.0f} us, p99/p50 "
              f"{fixed['fixed_step_p99_over_p50']:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
