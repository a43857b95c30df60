"""The shape of the house: no import cycles in ``ftoc``, optional dependencies in one place.

The imports of every module of the package, at module level and inside functions, are read
from its source (``ast``), so that a lazy import cannot hide a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import ftoc

PKG = Path(ftoc.__file__).parent

#: optional dependencies and the one module allowed to import each (through ftoc._optional)
OPTIONAL = {"mujoco": ["ftoc.engines.mujoco", "ftoc.engines.mujoco_model"],
            "pinocchio": ["ftoc.robots.urdf"],
            "distributed": ["ftoc.studies.execute"], "cma": ["ftoc.studies.search"],
            "pandas": ["ftoc.export", "ftoc.studies.report"],
            "pyarrow": ["ftoc.export", "ftoc.studies.report"],
            "rich": ["ftoc.studies.progress"], "optuna": ["ftoc.tuning"]}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> tuple[set[str], set[str]]:
    """(ftoc modules imported, top-level external names imported) by one source file."""
    name = _module_name(path)
    is_pkg = path.name == "__init__.py"
    tree = ast.parse(path.read_text(), filename=str(path))
    internal: set[str] = set()
    external: set[str] = set()
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative import
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        elif (isinstance(node, ast.Call) and getattr(node.func, "id", None) == "require"
              and node.args and isinstance(node.args[0], ast.Constant)):
            external.add(str(node.args[0].value).split(".")[0])
        for t in targets:
            if t.split(".")[0] == "ftoc":
                internal.add(t)
            elif t:
                external.add(t.split(".")[0])
    return internal, external


def _graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    files = {_module_name(p): p for p in PKG.rglob("*.py")}
    graph, ext = {}, {}
    for mod, path in files.items():
        internal, external = _imports(path)
        # keep the names that are modules ("from ftoc.x import y" names module x, or x.y)
        graph[mod] = {t for t in internal if t in files and t != mod}
        ext[mod] = external
    return graph, ext


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every elementary cycle found by a depth-first search (one per back edge)."""
    found, state, stack = [], {}, []

    def visit(u):
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                found.append(stack[stack.index(v):] + [v])
            elif v not in state:
                visit(v)
        stack.pop()
        state[u] = 2

    for u in sorted(graph):
        if u not in state:
            visit(u)
    return found


def _parents(mod: str) -> set[str]:
    """Packages whose __init__ runs on importing ``mod`` (they may import it back)."""
    parts = mod.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))}


def test_no_import_cycles():
    graph, _ = _graph()
    # importing a package runs its __init__, which re-exports its submodules: an edge from a
    # submodule up to its own package is not a cycle of the code, so it is not followed
    pruned = {u: {v for v in vs if v not in _parents(u)} for u, vs in graph.items()}
    assert _cycles(pruned) == []


def test_cycle_finder_finds_a_planted_cycle():
    """The test above can fail: a planted cycle, and the robots circle of issue 12, are found."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    old = {"ftoc.robots.base": {"ftoc.robots.model"}, "ftoc.robots.model": {"ftoc.robots.arm3"},
           "ftoc.robots.arm3": {"ftoc.robots.base"}}
    assert len(_cycles(old)) == 1


def test_function_level_imports_are_seen():
    internal, _ = _imports(PKG / "run.py")
    assert "ftoc.engines" in internal
    graph, _ = _graph()
    assert "ftoc.robots.model" in graph["ftoc.robots.base"]


@pytest.mark.parametrize("dep", sorted(OPTIONAL))
def test_optional_dependency_imported_in_one_module(dep):
    _, ext = _graph()
    users = sorted(m for m, names in ext.items() if dep in names)
    assert users == OPTIONAL[dep]


def test_engines_do_not_import_each_other_or_the_result():
    from ftoc.engines import ENGINES

    graph, _ = _graph()
    engines = set(ENGINES.values())
    for e in engines:
        assert not (graph[e] & (engines - {e})), e
        assert "ftoc.result" not in graph[e] and "ftoc.run" not in graph[e], e
    for low in ("ftoc.record", "ftoc.loop", "ftoc.config", "ftoc.result"):
        assert not any(m.startswith("ftoc.engines") for m in graph[low]), low
