"""The fault table: the recommended method under camera and measurement faults.

``wholearm faults --out DIR`` runs one scene, the planar arm writing while an obstacle
moves at 5 cm/s across its links' path (closest at t ~ 1.9 s: it collides without
avoidance, the recommended gradient flow keeps 17 mm), under each fault of :data:`FAULTS`, twice: without estimation
(the raw held sample, the paper's camera) and with it (:data:`WITH_ESTIMATION`: the
controller's Kalman estimate with its inflated radius, a 0.3 s staleness limit that holds
the estimate, and the camera's gated association). Each run is a run folder
``DIR/<fault>-<variant>``; ``DIR/faults.md`` is the README's table and ``DIR/faults.json``
its rows.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

#: The scene every fault is applied to (the planar arm, the recommended preset).
BASE: dict[str, Any] = {
    "name": "faults", "duration": 6.0, "settle_s": 1.0,
    "controller": {"avoidance": "gradient-flow", "gradient_flow": {"preset": "recommended"}},
    "obstacle": [{"radius": 0.02, "start": [-0.25, -0.24], "velocity": [0.05, 0.0]}],
}

#: What "with estimation" sets.
WITH_ESTIMATION: dict[str, Any] = {
    "controller": {"estimation": "kalman", "staleness_s": 0.3, "stale_behaviour": "hold"},
    "camera": {"association": "gated"},
}

#: Each fault: a description and the scenario keys it sets.
FAULTS: dict[str, tuple[str, dict[str, Any]]] = {
    "none": ("no fault", {}),
    "lost-1s": ("1 s of lost frames while the obstacle approaches (t in [1, 2) s)",
                {"camera": {"lost_s": [[1.0, 2.0]]}}),
    "latency": ("200 ms latency", {"camera": {"latency_s": 0.2}}),
    "reflection": ("a spurious blob (reflection, 15 mm) 4 cm beside the obstacle's path",
                   {"camera": {"reflections": [[-0.15, -0.20, 0.015]]}}),
    "nan-0.5s": ("NaN measurements for 0.5 s (t in [1.5, 2) s)",
                 {"camera": {"nan_s": [[1.5, 2.0]]}}),
    "leaves-image": ("the obstacle leaves the image (edge at x = -0.17 m) and comes back "
                     "as it approaches",
                     {"camera": {"center": [0.31, -0.25, 0.0]},
                      "obstacle": [{"radius": 0.02, "waypoints": [
                          [0.0, -0.12, -0.24], [0.8, -0.24, -0.24], [1.9, -0.155, -0.24],
                          [6.0, 0.05, -0.24]]}]}),
    "merged-blobs": ("a second obstacle crossing the first's path: their blobs merge "
                     "(t ~ 1.6 s)",
                     {"obstacle": [
                         {"radius": 0.02, "start": [-0.25, -0.24], "velocity": [0.05, 0.0]},
                         {"radius": 0.02, "start": [-0.17, -0.16], "velocity": [0.0, -0.05]}]}),
}


def _merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(a)
    for k, v in b.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def scenario(fault: str, estimation: bool) -> dict[str, Any]:
    """The raw scenario of one row of the table."""
    sc = _merge(BASE, FAULTS[fault][1])
    if estimation:
        sc = _merge(sc, WITH_ESTIMATION)
    sc["name"] = f"{fault}-{'estimation' if estimation else 'raw'}"
    return sc


def behaviour(m: dict[str, Any], estimation: bool = True) -> str:
    """What took over in a run, from its metrics (``estimation``: the run had the
    controller's estimate, which predicts on through dropped measurements; without it the
    last sane centres are held)."""
    parts = []
    stale = m.get("stale_events") or []
    if stale:
        parts.append(f"{stale[0]['behaviour']} (stale {m['stale_time_s']:.2f} s)")
    if m.get("fallbacks"):
        parts.append(f"PID fallback ({m['fallback_time_s']:.2f} s)")
    if m.get("rejected_measurements"):
        parts.append("NaN dropped, estimate" if estimation else "NaN dropped, held")
    blobs = m.get("camera_blobs") or {}
    if blobs.get("rejected"):
        parts.append(f"gate rejected {blobs['rejected']} blobs")
    if blobs.get("clipped"):
        parts.append(f"{blobs['clipped']} clipped blobs dropped")
    if blobs.get("merged"):
        parts.append(f"{blobs['merged']} merged blobs split")
    return "; ".join(parts) or "-"


def row(fault: str, estimation: bool, m: dict[str, Any]) -> dict[str, Any]:
    """One row of the table from a run's metrics."""
    return {"fault": fault, "estimation": estimation,
            "min_clearance_m": m.get("min_clearance_m"), "collided": m.get("collided"),
            "fallbacks": m.get("fallbacks"), "behaviour": behaviour(m, estimation),
            "completed": m.get("completed")}


def markdown(rows: list[dict[str, Any]]) -> str:
    """The table, one line per fault, the two variants side by side."""
    by = {(r["fault"], r["estimation"]): r for r in rows}
    lines = ["| fault | without estimation: min clearance, collided, fallbacks | with "
             "estimation: min clearance, collided, fallbacks | what took over (with "
             "estimation) |", "|---|---|---|---|"]

    def cell(r: dict[str, Any] | None) -> str:
        if r is None:
            return "-"
        c = r["min_clearance_m"]
        cl = f"{1000 * c:.1f} mm" if isinstance(c, int | float) else "-"
        return f"{cl}, {'**yes**' if r['collided'] else 'no'}, {r['fallbacks']}"

    for f, (desc, _) in FAULTS.items():
        if (f, False) not in by and (f, True) not in by:
            continue
        raw, est = by.get((f, False)), by.get((f, True))
        took = est["behaviour"] if est else "-"
        if raw and raw["behaviour"] != "-":
            took += f" (without: {raw['behaviour']})"
        lines.append(f"| {desc} | {cell(raw)} | {cell(est)} | {took} |")
    return "\n".join(lines) + "\n"


def run_faults(out: str | Path, only: list[str] | None = None,
               duration: float | None = None) -> list[dict[str, Any]]:
    """Run the table's scenarios, write their folders, ``faults.md`` and ``faults.json``.

    Raises:
        ScenarioError: an unknown fault name in ``only``.
    """
    from .exceptions import ScenarioError
    from .io import prepare_out, to_json, write_run, write_text
    from .scenario import build, resolve

    for f in only or ():
        if f not in FAULTS:
            raise ScenarioError("--only", f"unknown fault '{f}'; faults: {', '.join(FAULTS)}")
    out = prepare_out(out)
    rows = []
    for f in FAULTS:
        if only and f not in only:
            continue
        for est in (False, True):
            raw = scenario(f, est)
            if duration is not None:
                raw["duration"] = duration
            sc = resolve(raw)
            res = build(sc).run()
            write_run(out / sc["name"], sc, res)
            rows.append(row(f, est, res.metrics))
            write_text(out / "faults.md", markdown(rows))
            write_text(out / "faults.json", to_json(rows, indent=2) + "\n")
            if not res.completed:
                raise ScenarioError("", f"the run {sc['name']} stopped: {res.error}")
    return rows
