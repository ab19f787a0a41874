"""The import graph of ``codegen`` has no cycle: arrows point down only.

Every module's imports are read with :mod:`ast` (module level and inside functions, ``import x``,
``from x import y`` with relative imports resolved, ``importlib.import_module("literal")``), each
resolved to the module of this source tree it loads; a cycle in that graph fails the test and is
printed. (Importing a submodule also runs its package's ``__init__``; that implicit step is not an
arrow of the design and is not counted.)
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "codegen"


def _modules() -> dict[str, Path]:
    out = {}
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _resolve(name: str, mods: dict[str, Path]) -> str | None:
    """The module of the tree that ``import name`` loads last (its deepest existing prefix)."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        cand = ".".join(parts[:k])
        if cand in mods:
            return cand
    return None


def _imports(mod: str, path: Path, mods: dict[str, Path]) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    package = mod if is_pkg else mod.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            for a in node.names:  # `from pkg import sub` loads the submodule when there is one
                targets.append(f"{stem}.{a.name}" if f"{stem}.{a.name}" in mods else stem)
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None))
              == "import_module" and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)):
            targets = [node.args[0].value]
        for t in targets:
            r = _resolve(t, mods)
            if r is not None and r != mod:
                out.add(r)
    return out


def import_graph() -> dict[str, set[str]]:
    mods = _modules()
    return {m: _imports(m, p, mods) for m, p in mods.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (as a closed path) per strongly connected component of more than one module
    (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    comps: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:  # recursion depth <= number of modules (~60)
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    out = []
    for comp in comps:  # a concrete path around the component, for the message
        members = set(comp)
        path = [comp[0]]
        seen = {comp[0]: 0}
        while True:
            nxt = sorted(w for w in graph[path[-1]] if w in members)[0]
            if nxt in seen:
                out.append(path[seen[nxt]:] + [nxt])
                break
            seen[nxt] = len(path)
            path.append(nxt)
    return sorted(out)


def test_the_walker_sees_function_level_and_relative_imports():
    """The graph is built from the real sources: the known arrows are there (a function-level
    relative import, a two-dot relative import, an import_module string)."""
    g = import_graph()
    assert "codegen.designs" in g["codegen.simulate"]               # module level, relative
    assert "codegen.fixedpoint" in g["codegen.emit"]                 # importlib.import_module("...")
    assert "codegen.synthesis" in g["codegen.designs"]               # inside a function
    assert "codegen.errors" in g["codegen.fixedpoint.plan"]          # `from ..errors import`
    assert "codegen.fixedpoint.plan" in g["codegen.fixedpoint.bittrue"]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]


def test_no_import_cycle_in_codegen():
    found = cycles(import_graph())
    assert not found, "import cycles in codegen: " + "; ".join(" -> ".join(c) for c in found)


def test_simulate_does_not_import_the_emitter():
    """The simulator sits below emission: neither it nor anything it imports loads codegen.emit."""
    g = import_graph()
    reach, todo = set(), ["codegen.simulate"]
    while todo:
        for w in g[todo.pop()]:
            if w not in reach:
                reach.add(w)
                todo.append(w)
    assert "codegen.emit" not in reach and "codegen.designs" in reach
