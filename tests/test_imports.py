"""The package's import graph: every module imports in a fresh interpreter, and no cycle.

The graph has an edge from module a to module b for every ``import`` or ``from ... import``
of b in a, at any depth (a function's lazy import counts: it is a dependency all the same),
except under ``if TYPE_CHECKING:``. An import of a module's own package (``from . import
register`` in a registry's plug-in) is no edge: the package is initialised before any of its
modules.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import wholearm

PACKAGE = Path(wholearm.__file__).resolve().parent

#: Cycles known today, as the edge that closes each; none may be added. An entry whose edge
#: is gone fails the test too, so that the list only shrinks.
KNOWN_CYCLE_EDGES = {
    # generator.run's lazy import of runner.SuiteInterrupted (runner imports generator).
    ("wholearm.suite.generator", "wholearm.suite.runner"),
}


def module_names(root: Path = PACKAGE) -> dict[str, Path]:
    """Every module of the package under ``root``: dotted name -> file."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _type_checking(test: ast.expr) -> bool:
    return any(isinstance(n, ast.Name | ast.Attribute)
               and (getattr(n, "id", None) or getattr(n, "attr", None)) == "TYPE_CHECKING"
               for n in ast.walk(test))


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package's modules that module ``name`` (the file ``path``) imports."""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    top = name.split(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _type_checking(child.test):
                for stmt in child.orelse:
                    visit_one(stmt)
                continue
            visit_one(child)

    def visit_one(node: ast.AST) -> None:
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == top)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] == top:
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    found.add(sub if sub in modules else target)
        visit(node)

    visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
    # A module's own packages are initialised before it: no dependency either way.
    return {m for m in found if m in modules and m != name and not name.startswith(m + ".")}


def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    """Module -> the modules it imports, over the package under ``root``."""
    modules = module_names(root)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per back edge of a depth-first search, each as a closed path."""
    state: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def dfs(u: str) -> None:
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                found.append(stack[stack.index(v):] + [v])
            elif v not in state:
                dfs(v)
        stack.pop()
        state[u] = 2

    for u in sorted(graph):
        if u not in state:
            dfs(u)
    return found


def test_every_module_imports_in_a_fresh_interpreter():
    names = sorted(module_names())
    code = ("import importlib, sys\n"
            f"for name in {names!r}:\n"
            "    importlib.import_module(name)\n"
            "print(len(sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert len(names) > 30 and "wholearm.viz.scene" in names and "wholearm.paper" in names


def test_the_import_graph_is_acyclic():
    graph = import_graph()
    assert "wholearm.plots" in graph["wholearm.paper"]  # paper draws with plots ...
    assert not graph["wholearm.plots"] & {"wholearm.paper", "wholearm.viz",
                                          "wholearm.viz.scene"}  # ... which knows neither
    for edge in KNOWN_CYCLE_EDGES:
        assert edge[1] in graph[edge[0]], f"{edge} is gone: remove it from KNOWN_CYCLE_EDGES"
    left = {u: {v for v in vs if (u, v) not in KNOWN_CYCLE_EDGES} for u, vs in graph.items()}
    found = cycles(left)
    assert not found, "import cycles: " + "; ".join(" -> ".join(c) for c in found)


@pytest.mark.parametrize("source, cyclic", [
    ({"a.py": "from . import b\n", "b.py": "def f():\n    from .a import x\n"}, True),
    ({"a.py": "from . import b\n",
      "b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import x\n"},
     False),
    ({"a.py": "import pkg.b\n", "b.py": "import pkg.c\n", "c.py": "from .a import y\n"}, True),
    ({"__init__.py": "from . import a\n", "a.py": "from . import b\n", "b.py": "x = 1\n"},
     False),
])
def test_the_graph_sees_lazy_imports_and_skips_type_checking_ones(tmp_path, source, cyclic):
    root = tmp_path / "pkg"
    root.mkdir()
    (root / "__init__.py").write_text("")
    for name, text in source.items():
        (root / name).write_text(text)
    assert bool(cycles(import_graph(root))) is cyclic
