"""The shape of the house: no import cycles in ``ftoc``, optional dependencies in one place.

The imports of every module of the package, at module level and inside functions, are read
from its source (``ast``), so that a lazy import cannot hide a cycle.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

import ftoc

PKG = Path(ftoc.__file__).parent

#: optional dependencies (import names) and the one module allowed to import each (through
#: ftoc._optional.require); the extras of pyproject.toml bring them
OPTIONAL = {"mujoco": ["ftoc.engines.mujoco_model"], "pinocchio": ["ftoc.robots.urdf"],
            "distributed": ["ftoc.studies.execute"], "cma": ["ftoc.studies.search"],
            "pandas": ["ftoc.export"], "pyarrow": ["ftoc.export"], "xarray": ["ftoc.export"],
            "rich": ["ftoc.studies.progress"], "optuna": ["ftoc.tuning.search"],
            "bokeh": ["ftoc.studies.execute"]}  # (the dashboard: checked, never imported)
#: the required dependencies (pyproject.toml's [project] dependencies), importable anywhere
REQUIRED = {"numpy", "scipy", "matplotlib", "numba", "llvmlite"}

#: the layers of docs/design.md ("Who may import whom"), lowest first: a module may import a
#: module of its own rank or below, never above (inside a function neither)
LAYERS = [
    # 1. foundations
    ["ftoc", "ftoc._jit", "ftoc._optional", "ftoc.layout", "ftoc.checks", "ftoc.errors",
     "ftoc._files", "ftoc._format", "ftoc.catalog", "ftoc.provenance", "ftoc.schema"],
    # 2. robots: kernels -> dispatch -> interface -> classes
    ["ftoc.robots.elbow", "ftoc.robots.tree"], ["ftoc.robots.model"], ["ftoc.robots.base"],
    ["ftoc.robots.arm3", "ftoc.robots.urdf"], ["ftoc.robots"],
    # 3. the plant's parts, then the NESO's discretisation
    ["ftoc.plant", "ftoc.reference", "ftoc.funnel", "ftoc.observers", "ftoc.sensors",
     "ftoc.actuators"], ["ftoc.discrete"],
    # 4. controllers: each law, then the registry
    ["ftoc.controllers.common", "ftoc.controllers.bc", "ftoc.controllers.fbcst",
     "ftoc.controllers.ppc", "ftoc.controllers.proposed"], ["ftoc.controllers.dispatch"],
    ["ftoc.controllers"],
    # 5.-6.
    ["ftoc.config", "ftoc.record"], ["ftoc.loop"],
    # 7. the engines (siblings, tested below) and the stepping API
    ["ftoc.stepping", "ftoc.engines", "ftoc.engines.stage", "ftoc.engines.adaptive",
     "ftoc.engines.native", "ftoc.engines.mujoco_model", "ftoc.engines.mujoco"],
    # 8. the record of a run, then "run one scenario"
    ["ftoc.export"], ["ftoc.plots"], ["ftoc.result"], ["ftoc.run"],
    # 9.
    ["ftoc.scenario", "ftoc.paper", "ftoc.analysis", "ftoc.reproduce", "ftoc.overrides"],
    # generated C: the emitter (and its kernels' fingerprints), the compiler, the folder and
    # the checks against the kernels
    ["ftoc.codegen.emit", "ftoc.codegen.mirrors"], ["ftoc.codegen.build"],
    ["ftoc.codegen.folder", "ftoc.codegen.check"], ["ftoc.codegen"],
    # 10. studies, tuning, the command line
    ["ftoc.studies.spec"], ["ftoc.studies.points"], ["ftoc.studies.study"],
    ["ftoc.studies.store"], ["ftoc.studies.search"], ["ftoc.studies.execute"],
    ["ftoc.studies.report", "ftoc.studies"], ["ftoc.studies.plot", "ftoc.studies.progress"],
    ["ftoc.tuning.spec"], ["ftoc.tuning.evaluate"], ["ftoc.tuning.report"],
    ["ftoc.tuning.search"], ["ftoc.tuning"],
    # 11. the command line: one module per command, then the assembly
    ["ftoc.cli.*"], ["ftoc.cli"],
]


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


#: ``from ftoc import name`` imports the module that defines ``name`` (ftoc/__init__.py)
EXPORTS = dict(ftoc._EXPORTS)


def _call_name(node: ast.Call) -> str | None:
    """``f`` for ``f(...)`` and ``m.f(...)``."""
    f = node.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None


def _imports(path: Path, name: str | None = None) -> tuple[set[str], set[str]]:
    """(ftoc modules imported, top-level external names imported) by one source file (of the
    module ``name``, by default the module at ``path``)."""
    name = name or _module_name(path)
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
            if mod == "ftoc":  # the package's lazy public names (PEP 562): their modules
                targets += [EXPORTS[a.name] for a in node.names if a.name in EXPORTS]
        elif (isinstance(node, ast.Call) and _call_name(node) in ("require", "import_module")
              and node.args and isinstance(node.args[0], ast.Constant)):
            target = str(node.args[0].value)
            if target.split(".")[0] == "ftoc":  # importlib.import_module("ftoc.reproduce")
                targets = [target]
            else:
                external.add(target.split(".")[0])
        for t in targets:
            if t.split(".")[0] == "ftoc":
                internal.add(t)
            elif t:
                external.add(t.split(".")[0])
    return internal, external


@functools.cache
def _graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    files = {_module_name(p): p for p in PKG.rglob("*.py")}
    graph, ext = {}, {}
    for mod, path in files.items():
        internal, external = _imports(path)
        # keep the names that are modules ("from ftoc.x import y" names module x, or x.y)
        graph[mod] = {t for t in internal if t in files and t != mod}
        ext[mod] = external
    # the engine registry imports its engines by name (importlib, on first use)
    from ftoc.engines import ENGINES

    graph["ftoc.engines"] |= set(ENGINES.values())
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


def test_lazy_imports_are_seen(tmp_path):
    """Imports inside functions, ``from ftoc import name`` (PEP 562 exports) and
    ``importlib.import_module("ftoc.x")`` are edges of the graph."""
    src = tmp_path / "mod.py"
    src.write_text("def f():\n    from ftoc import simulate\n    import importlib\n"
                   "    importlib.import_module('ftoc.reproduce')\n"
                   "    return require('pandas', 'data')\n")
    internal, external = _imports(src, "ftoc.mod")
    assert {"ftoc.run", "ftoc.reproduce"} <= internal
    assert "pandas" in external
    assert EXPORTS["simulate"] == "ftoc.run"
    graph, _ = _graph()
    assert {"ftoc.engines.native", "ftoc.engines.mujoco"} <= graph["ftoc.engines"]


def _rank(mod: str) -> int | None:
    for r, names in enumerate(LAYERS):
        for nm in names:
            if mod == nm or (nm.endswith(".*") and mod.startswith(nm[:-1])):
                return r
    return None


def test_every_module_has_a_layer():
    graph, _ = _graph()
    assert sorted(m for m in graph if _rank(m) is None) == []


def _upward(graph: dict[str, set[str]]) -> list[str]:
    """The imports of a module from a higher layer (its own parent packages excepted)."""
    return sorted(f"{u} -> {v}" for u, vs in graph.items() for v in vs
                  if v not in _parents(u) and _rank(v) > _rank(u))


def test_layers_only_depend_downwards():
    graph, _ = _graph()
    assert _upward(graph) == []


def test_layer_check_can_fail():
    """An upward import (a robot reaching up into the loop) is found; sideways is allowed."""
    assert _upward({"ftoc.robots.base": {"ftoc.loop", "ftoc.robots.model"}}) == [
        "ftoc.robots.base -> ftoc.loop"]
    assert _upward({"ftoc.cli.simulate": {"ftoc.cli.common", "ftoc.tuning"}}) == []


def test_optional_dependencies_have_one_module_each():
    assert all(len(users) == 1 for users in OPTIONAL.values())


@pytest.mark.parametrize("dep", sorted(OPTIONAL))
def test_optional_dependency_imported_in_one_module(dep):
    _, ext = _graph()
    users = sorted(m for m, names in ext.items() if dep in names)
    assert users == OPTIONAL[dep]


def test_every_external_import_is_known():
    """Only the standard library, the required dependencies and the optional ones of OPTIONAL
    (each in its one module): a new optional import (dask, say) must be added there."""
    import sys

    _, ext = _graph()
    allowed = set(sys.stdlib_module_names) | REQUIRED | set(OPTIONAL)
    unknown = sorted(f"{m}: {d}" for m, names in ext.items() for d in names
                     if d not in allowed)
    assert unknown == []


def test_optional_table_covers_the_extras():
    """Every package of pyproject.toml's extras that ftoc imports is in OPTIONAL."""
    import re
    import tomllib

    pyproject = PKG.parents[1] / "pyproject.toml"
    if not pyproject.is_file():
        pytest.skip("installed package: no pyproject.toml beside it")
    extras = tomllib.loads(pyproject.read_text())["project"]["optional-dependencies"]
    names = {re.split(r"[<>=\[ ]", req)[0] for reqs in extras.values() for req in reqs}
    # distribution -> import name; not imported by ftoc: test, lint, docs and data-only packages
    imported = {"pin": "pinocchio"}
    not_imported = {"ftoc", "example-robot-data", "control", "pytest", "pytest-xdist", "ruff",
                    "hypothesis", "mkdocs", "mkdocs-material", "mkdocstrings", "mypy"}
    assert {imported.get(d, d) for d in names - not_imported} == set(OPTIONAL)


def test_engines_do_not_import_each_other_or_the_result():
    from ftoc.engines import ENGINES

    graph, _ = _graph()
    engines = set(ENGINES.values())
    for e in engines:
        assert not (graph[e] & (engines - {e})), e
        assert "ftoc.result" not in graph[e] and "ftoc.run" not in graph[e], e
    for low in ("ftoc.record", "ftoc.loop", "ftoc.config", "ftoc.result"):
        assert not any(m.startswith("ftoc.engines") for m in graph[low]), low


def _private_imports(path: Path, name: str | None = None) -> list[str]:
    """``module: name`` for each private name (``_x``) the module at ``path`` imports from a
    module of another package: a private name is its package's own (``ftoc._files`` is the
    package ``ftoc``'s, usable by every ftoc module; ``ftoc.studies.execute._Runner`` is
    ``ftoc.studies``'s only)."""
    name = name or _module_name(path)
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and not node.level and node.module:
            mod = node.module
            pairs = [(mod, a.name) for a in node.names]
        elif isinstance(node, ast.Import):
            pairs = [(a.name.rpartition(".")[0], a.name.rpartition(".")[2])
                     for a in node.names]
        else:
            continue
        for mod, attr in pairs:
            if mod.split(".")[0] != "ftoc":
                continue
            parts = mod.split(".")
            for i, part in enumerate([*parts, attr]):
                if part.startswith("_") and not part.startswith("__"):
                    owner = ".".join(parts[:i]) if i <= len(parts) else mod
                    # the owner package: the private name's parent (a module's package)
                    pkg = owner if i < len(parts) else owner.rpartition(".")[0] or owner
                    if not (name == pkg or name.startswith(pkg + ".")):
                        found.append(f"{name}: {mod}.{attr}" if i == len(parts)
                                     else f"{name}: {'.'.join(parts[:i + 1])}")
                    break
    return found


def test_no_module_imports_a_private_name_of_another_package():
    """A private name (``_x``) belongs to its package: the studies' runner that tuning needs is
    public (``ftoc.studies.execute.Runner``), not ``_Runner``."""
    bad = sorted(x for p in PKG.rglob("*.py") for x in _private_imports(p))
    assert bad == []


def test_private_import_check_can_fail(tmp_path):
    src = tmp_path / "mod.py"
    src.write_text("from ftoc.studies.execute import _Runner, run_study\n"
                   "from ftoc._files import atomic_write\n"
                   "from ftoc.robots.base import _check_positive\n")
    assert _private_imports(src, "ftoc.tuning.search") == [
        "ftoc.tuning.search: ftoc.studies.execute._Runner",
        "ftoc.tuning.search: ftoc.robots.base._check_positive"]
    assert _private_imports(src, "ftoc.studies.report") == [
        "ftoc.studies.report: ftoc.robots.base._check_positive"]
    assert _private_imports(src, "ftoc.robots.arm3") == [
        "ftoc.robots.arm3: ftoc.studies.execute._Runner"]
