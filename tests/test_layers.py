"""The import structure: no module imports itself back through others (a circle), and the
packages use each other only in the directions docs/ARCHITECTURE.md ("Layers") allows. Every
import counts, the ones inside functions too: a lazy import still ties two modules together."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("kernel", "campaign", "analysis", "view", "bench")
CAMPAIGN_RUNNING = {"run", "manager", "worker", "comm", "tags", "cli", "calibrate", "plan",
                    "dataset", "progress", "__main__"}
"""campaign's modules that run campaigns (MPI, scheduling, the command line), as opposed to
those that describe one (schema, store, grid, history, target, costs, adaptive, ...)."""


def modules() -> dict[str, Path]:
    return {f"{pkg}.{p.stem}": p for pkg in PACKAGES for p in sorted((ROOT / pkg).glob("*.py"))
            if p.stem != "__init__"}


def imports(name: str, path: Path, known) -> set[str]:
    """The project modules ``name`` imports, anywhere in its source."""
    package = name.split(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = (package if node.level == 1 else "") if node.level else ""
            module = (f"{base}.{node.module}" if base else node.module) if node.module else base
            found.add(module)
            found.update(f"{module}.{a.name}" for a in node.names)
    return {m for m in found if m in known and m != name}


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(name, path, known) for name, path in known.items()}


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_the_circle_finder_finds_a_circle():
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert circles(edges) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_itself_back():
    found = circles(graph())
    assert not found, ("import circles (cut them: docs/ARCHITECTURE.md, 'Layers'): "
                       + "; ".join(" ↔ ".join(c) for c in found))


@pytest.mark.parametrize("package, allowed", [
    ("kernel", set()),
    ("analysis", {"kernel", "campaign", "view"}),
    ("view", {"kernel", "campaign"}),
])
def test_packages_import_only_the_layers_below(package, allowed):
    bad = [f"{m} -> {d}" for m, deps in graph().items() if m.startswith(package + ".")
           for d in deps if d.split(".")[0] not in allowed | {package}]
    assert not bad, bad


@pytest.mark.parametrize("package", ["analysis", "view"])
def test_analysis_and_view_read_campaigns_but_do_not_run_them(package):
    bad = [f"{m} -> {d}" for m, deps in graph().items() if m.startswith(package + ".")
           for d in deps if d.startswith("campaign.")
           and d.split(".")[1] in CAMPAIGN_RUNNING]
    assert not bad, bad


def test_only_the_command_line_reaches_into_bench():
    bad = [f"{m} -> {d}" for m, deps in graph().items() if not m.startswith("bench.")
           for d in deps if d.startswith("bench.") and m != "campaign.cli"]
    assert not bad, bad
