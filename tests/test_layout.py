"""The package's import graph: no cycles among shfes_opt's modules, and no import hidden inside a function (a
project import there would hide a cycle; any other, a dependency the module's header does not show) except the
optional heavy dependencies named in OPTIONAL."""

from __future__ import annotations

import ast
from pathlib import Path

import shfes_opt

PACKAGE = Path(shfes_opt.__file__).parent
#: Top-level packages a function may import itself: optional extras, not installed by default (the dask extra).
OPTIONAL: frozenset[str] = frozenset({"dask", "distributed"})


def _modules() -> dict[str, Path]:
    out = {}
    for p in PACKAGE.rglob("*.py"):
        parts = p.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(path: Path, modules: dict) -> tuple[set[str], list[tuple[int, str]]]:
    """Project modules ``path`` imports at run time (``if TYPE_CHECKING`` blocks excluded), and the
    (line, module) of every import inside a function but the OPTIONAL ones."""
    tree = ast.parse(path.read_text())
    found: set[str] = set()
    nested: list[tuple[int, str]] = []

    def visit(node, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _type_checking(child):
                for c in child.orelse:
                    visit(c, in_function)
                continue
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                names = []
                if isinstance(child, ast.Import):
                    names = [a.name for a in child.names]
                elif child.module and child.level == 0:
                    names = [child.module] + [f"{child.module}.{a.name}" for a in child.names]
                for n in names:
                    if n in modules:
                        found.add(n)
                if in_function and names and names[0].split(".")[0] not in OPTIONAL:
                    nested.append((child.lineno, names[0]))
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            visit(child, inner)
    visit(tree, False)
    return found, nested


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module, or a module importing itself (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph.get(v, ()):
                out.append(sorted(comp))
    for v in graph:
        if v not in index:
            strong(v)
    return out


def _graph():
    modules = _modules()
    graph, nested = {}, {}
    for name, path in modules.items():
        deps, inner = _imports(path, modules)
        # a package's own __init__ is imported with any of its modules: not an edge of interest
        graph[name] = {d for d in deps if d != name and not name.startswith(d + ".")}
        if inner:
            nested[name] = inner
    return graph, nested


def test_cycle_finder_finds_a_cycle():
    """The finder itself: a two-module cycle and a three-module one are found, a chain is not."""
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_the_graph_sees_the_package():
    """The graph holds the layers and their known edges (so an empty graph cannot pass the next test)."""
    graph, _ = _graph()
    assert len(graph) > 40
    assert "shfes_opt.system.plant" in graph["shfes_opt.system.closedloop"]
    assert "shfes_opt.system.symmetry" in graph["shfes_opt.system.closedloop"]


def test_no_import_cycles():
    graph, _ = _graph()
    assert _cycles(graph) == []


def test_no_imports_inside_functions():
    _, nested = _graph()
    assert nested == {}


def test_nested_imports_are_found(tmp_path):
    """The finder itself: an import inside a function (project or not) is reported, a module-level one and one
    under ``if TYPE_CHECKING`` are not."""
    src = tmp_path / "m.py"
    src.write_text("import os\nfrom typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import shfes_opt.units\n"
                   "def f():\n    import json\n    from shfes_opt.units import RPM\n    return RPM\n")
    found, nested = _imports(src, {"shfes_opt.units": None})
    assert found == {"shfes_opt.units"}
    assert nested == [(6, "json"), (7, "shfes_opt.units")]
