"""Run folders: scenario.toml, run.npz and metrics.json."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .exceptions import WholearmError


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def write_run(out: str | Path, scenario: dict, result) -> Path:
    """Write a run folder; returns its path. Works for a run that stopped early."""
    import tomli_w

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sc = {k: v for k, v in _clean(scenario).items()}
    (out / "scenario.toml").write_text(tomli_w.dumps(_drop_none(sc)), encoding="utf-8")
    arrays = dict(result.arrays)
    for k, v in result.diagnostics.items():
        arrays[f"diag_{k}"] = v
    np.savez_compressed(out / "run.npz", **arrays)
    (out / "metrics.json").write_text(json.dumps(_clean(result.metrics), indent=2) + "\n",
                                      encoding="utf-8")
    return out


def _drop_none(d):
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    if isinstance(d, list):
        return [_drop_none(v) for v in d]
    return d


def read_run(run_dir: str | Path) -> tuple[dict, dict[str, np.ndarray], dict]:
    """Read a run folder: (scenario, arrays, metrics)."""
    import tomllib

    d = Path(run_dir)
    for f in ("scenario.toml", "run.npz", "metrics.json"):
        if not (d / f).is_file():
            raise WholearmError(f"{d} is not a run folder: {f} is missing")
    scenario = tomllib.loads((d / "scenario.toml").read_text(encoding="utf-8"))
    with np.load(d / "run.npz") as z:
        arrays = {k: z[k] for k in z.files}
    metrics = json.loads((d / "metrics.json").read_text(encoding="utf-8"))
    return scenario, arrays, metrics
