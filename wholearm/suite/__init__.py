"""Generated scenario suites: the generator, the feasibility oracle, the runner, the report.

``wholearm.suite.generate(out, seed=..., count=...)`` writes a suite (scenario files and
``index.csv``); ``wholearm.suite.run(suite_dir, out, method=...)`` runs it and returns one
row per scenario; ``wholearm.suite.check(scenario)`` is the oracle on one scenario;
``wholearm.suite.generate_spatial(out, seed=..., count=..., arm="panda")`` writes a
spatial suite. The
submodules load on first use (Pinocchio is not imported with the package).
"""

from __future__ import annotations

_LAZY = {
    "generate": "generator", "generate_one": "generator", "label": "generator",
    "INDEX_COLUMNS": "generator",
    "check": "oracle", "feasibility": "oracle", "nominal_run": "oracle",
    "Feasibility": "oracle", "OracleOptions": "oracle",
    "run": "runner", "read_index": "runner", "parse_overrides": "runner",
    "SUITE_COLUMNS": "runner",
    "classify": "report", "write_report": "report",
    "PlanarArm": "geometry",
    "generate_spatial": "spatial",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'wholearm.suite' has no attribute {name!r}")


__all__ = sorted(_LAZY)
