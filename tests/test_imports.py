"""Import structure: every package reads as a stack of modules (no import cycle among the
modules and subpackages of any package), and the import-linter contracts in pyproject.toml
(exhaustive layers, no imports of another package's private modules) hold."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import grimp
import pytest

REPO = Path(__file__).resolve().parents[1]
ROOT = "lightslab"


def _graph() -> grimp.ImportGraph:
    # every import counts, those under TYPE_CHECKING too: a cycle through them still
    # makes the modules impossible to read one after another
    return grimp.build_graph(ROOT, cache_dir=None)


def _child_of(package: str, module: str) -> str | None:
    """The direct child of ``package`` that ``module`` is or lies inside, else None."""
    prefix = package + "."
    if not module.startswith(prefix):
        return None
    return prefix + module[len(prefix):].split(".", 1)[0]


def sibling_cycles(graph: grimp.ImportGraph, package: str) -> list[list[str]]:
    """Cycles among the direct children of ``package`` (each child with everything inside
    it; the package's own ``__init__`` is left out: it may import all of them)."""
    children = sorted(graph.find_children(package))
    edges: dict[str, set[str]] = {c: set() for c in children}
    for child in children:
        for m in (child, *graph.find_descendants(child)):
            for imported in graph.find_modules_directly_imported_by(m):
                target = _child_of(package, imported)
                if target is not None and target != child and target in edges:
                    edges[child].add(target)
    return _cycles(edges)


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a closed path) per strongly connected component of more than one node
    (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(_closed_path(edges, set(comp)))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def _closed_path(edges: dict[str, set[str]], comp: set[str]) -> list[str]:
    """A path ``a -> b -> ... -> a`` inside the component: breadth-first from its least
    member until an edge leads back to it."""
    start = min(comp)
    prev: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(edges[v] & comp):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(prev[path[-1]])
                    return [*reversed(path), start]
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return sorted(comp)  # unreachable for a strongly connected component


def packages(graph: grimp.ImportGraph) -> list[str]:
    return sorted(m for m in graph.modules if graph.find_children(m))


def test_cycle_finder_finds_a_cycle() -> None:
    """The finder itself: a planted cycle among siblings (through a submodule) is reported,
    an acyclic stack is not."""
    g = grimp.ImportGraph()
    for m in ("p", "p.a", "p.b", "p.c", "p.c.inner"):
        g.add_module(m)
    g.add_import(importer="p.a", imported="p.b")
    g.add_import(importer="p.b", imported="p.c.inner")
    assert sibling_cycles(g, "p") == []
    g.add_import(importer="p.c.inner", imported="p.a")
    (cycle,) = sibling_cycles(g, "p")
    assert cycle[0] == cycle[-1] and set(cycle) == {"p.a", "p.b", "p.c"}
    g.add_import(importer="p", imported="p.a")  # the package's __init__ may import anything
    assert len(sibling_cycles(g, "p")) == 1


@pytest.mark.parametrize("package", packages(_graph()))
def test_no_import_cycle_inside_package(package: str) -> None:
    cycles = sibling_cycles(_graph(), package)
    assert not cycles, f"{package}: import cycle(s) among its modules: " + "; ".join(
        " -> ".join(c) for c in cycles)


def test_contracts_are_declared() -> None:
    """Exhaustive layers over every top-level package, and the private-modules contract."""
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]
    by_type = {c["type"]: c for c in cfg["contracts"]}
    layers = by_type["layers"]
    assert layers.get("exhaustive") is True and layers.get("containers") == [ROOT]
    named = {name.strip() for layer in layers["layers"] for name in layer.split("|")}
    top = {m.split(".")[1] for m in _graph().modules if m.count(".") == 1}
    assert top <= named, f"packages missing from the layers contract: {sorted(top - named)}"
    assert "private_modules" in by_type


def test_import_linter_contracts_hold() -> None:
    exe = Path(sys.executable).parent / "lint-imports"
    assert exe.is_file(), f"lint-imports not found beside {sys.executable} (install import-linter)"
    r = subprocess.run([str(exe), "--no-cache"], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    broken = r.stdout[r.stdout.find("Broken contracts"):] if "Broken contracts" in r.stdout else ""
    assert r.returncode == 0, f"lint-imports failed:\n{broken or r.stdout[-3000:]}{r.stderr[-2000:]}"
