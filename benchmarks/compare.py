"""The paper's controller against a classic alternative, on every scenario of the repo.

Methods: no avoidance; the gradient flow with the recommended preset, with the first
release's first-order flow and with the printed parameters; whole-arm repulsive potentials projected into the null space (Khatib). Prints
one markdown table: per scenario and method, whether a link was hit, the smallest
clearance, and the tracking maximum.

    python benchmarks/compare.py            # about 4 minutes on 2 cores
"""

from __future__ import annotations

import copy
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from wholearm.paper import paper_runs
from wholearm.scenario import build, resolve

SCEN = Path(__file__).resolve().parent.parent / "tests" / "scenarios"
METHODS = {
    "none": {"avoidance": "none"},
    "gradient flow, recommended": {"avoidance": "gradient-flow"},
    "first-order flow (preset gradient)": {"avoidance": "gradient-flow",
                                           "gradient_flow": {"preset": "gradient"}},
    "gradient flow, printed parameters": {"avoidance": "gradient-flow",
                                          "gradient_flow": {"preset": "paper"}},
    "potential field (null space)": {"avoidance": "potential-field"},
}


def scenarios() -> dict[str, dict]:
    """Name -> raw scenario: the paper's, then tests/scenarios/*.toml."""
    out = {"paper": paper_runs()["obstacle-no-avoidance"]}
    for p in sorted(SCEN.glob("*.toml")):
        out[p.stem] = tomllib.loads(p.read_text())
    return out


def run_one(item):
    scen, method, raw = item
    return scen, method, build(resolve(raw)).run().metrics


def main() -> int:
    items = []
    for scen, base in scenarios().items():
        for method, ctl in METHODS.items():
            raw = copy.deepcopy(base)
            raw.setdefault("controller", {}).update(copy.deepcopy(ctl))
            items.append((scen, method, raw))
    rows: dict[str, dict[str, str]] = {}
    with ProcessPoolExecutor(2) as ex:
        for scen, method, m in ex.map(run_one, items):
            clr = 1000 * m["min_clearance_m"]
            cell = (f"{'HIT' if m['collided'] else 'clear'} {clr:.0f} mm, "
                    f"max {1000 * m['tracking_max_m']:.1f} mm")
            rows.setdefault(scen, {})[method] = cell
    print("| scenario | " + " | ".join(METHODS) + " |")
    print("|---|" + "---|" * len(METHODS))
    for scen, cells in rows.items():
        print(f"| {scen} | " + " | ".join(cells[m] for m in METHODS) + " |")
    hits = {m: sum("HIT" in rows[s][m] for s in rows) for m in METHODS}
    print("| **scenarios hit** | " + " | ".join(f"{hits[m]} of {len(rows)}" for m in METHODS)
          + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
