"""The package type-checks with mypy at the strictness of pyproject.toml's [tool.mypy].

A second run on a copy of the package with planted errors shows that the check fails on
them: the test cannot pass by checking nothing.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mypy")

REPO = Path(__file__).resolve().parent.parent


def _mypy(root: Path, cache: Path) -> subprocess.CompletedProcess:
    """Mypy as configured in ``root``'s pyproject.toml, on ``root``'s package."""
    return subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(root / "pyproject.toml"),
         "--cache-dir", str(cache), "--no-color-output", "--no-error-summary"],
        capture_output=True, text=True, timeout=600, cwd=root)


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("mypy-cache")


def test_the_package_type_checks(cache):
    r = _mypy(REPO, cache)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.strip() == ""


PLANTED = '''

def planted_return() -> int:
    return "not a number"


def planted_unannotated(x):
    return x
'''


def test_a_planted_type_error_fails_the_check(tmp_path, cache):
    root = tmp_path / "checkout"
    shutil.copytree(REPO / "wholearm", root / "wholearm",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy2(REPO / "pyproject.toml", root / "pyproject.toml")
    paper = root / "wholearm" / "paper.py"
    first = len(paper.read_text(encoding="utf-8").splitlines())
    paper.write_text(paper.read_text(encoding="utf-8") + PLANTED, encoding="utf-8")
    r = _mypy(root, cache)
    assert r.returncode == 1, r.stdout + r.stderr
    errors = [ln for ln in r.stdout.splitlines() if ": error: " in ln]
    found = {(int(m.group(1)), m.group(2))
             for m in (re.match(r"wholearm/paper\.py:(\d+): error: .*\[([a-z-]+)\]$", e)
                       for e in errors) if m}
    # The wrong return type, and (at this module's strictness) the unannotated function.
    assert found == {(first + 4, "return-value"), (first + 7, "no-untyped-def")}, errors
    assert len(errors) == 2, errors
