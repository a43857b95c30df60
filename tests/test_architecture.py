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
            "distributed": ["ftoc.studies.cluster"], "cma": ["ftoc.studies.search"],
            "dask": ["ftoc.studies.cluster"],  # (distributed's own: its config, dask.config)
            "pandas": ["ftoc.export"], "pyarrow": ["ftoc.export"], "xarray": ["ftoc.export"],
            "rich": ["ftoc.studies.progress"], "optuna": ["ftoc.tuning.search"],
            "bokeh": ["ftoc.studies.cluster"]}  # (the dashboard: checked, never imported)
#: the required dependencies (pyproject.toml's [project] dependencies), importable anywhere
REQUIRED = {"numpy", "scipy", "matplotlib", "numba", "llvmlite"}

#: the layers of docs/design.md ("Who may import whom"), lowest first: a module may import a
#: module of its own rank or below, never above (inside a function neither)
LAYERS = [
    # 1. foundations
    ["ftoc", "ftoc._critical", "ftoc._fork", "ftoc._jit", "ftoc._optional", "ftoc.layout",
     "ftoc.checks", "ftoc.errors", "ftoc._files", "ftoc._format", "ftoc.catalog",
     "ftoc.provenance", "ftoc.schema"],
    # 2. robots: kernels -> dispatch -> interface -> classes
    ["ftoc.robots.elbow", "ftoc.robots.tree"], ["ftoc.robots.model"], ["ftoc.robots.base"],
    ["ftoc.robots.arm3", "ftoc.robots.urdf"], ["ftoc.robots"],
    # 3. the plant's parts, then the NESO's discretisation
    # (the actuators: kernels and checked parameters -> the inner force loop -> the models
    # -> the package)
    ["ftoc.actuators.kernels", "ftoc.actuators.common"], ["ftoc.actuators.force_loop"],
    ["ftoc.actuators.simple", "ftoc.actuators.hydraulic"], ["ftoc.actuators"],
    ["ftoc.plant", "ftoc.reference", "ftoc.funnel", "ftoc.observers", "ftoc.sensors"],
    ["ftoc.discrete"],
    # 4. controllers: each law, then the registry
    ["ftoc.controllers.common", "ftoc.controllers.bc", "ftoc.controllers.fbcst",
     "ftoc.controllers.ppc", "ftoc.controllers.proposed"], ["ftoc.controllers.dispatch"],
    ["ftoc.controllers"],
    # 5.-6.
    ["ftoc.implementable"], ["ftoc.config", "ftoc.record", "ftoc.diagnosis"], ["ftoc.loop"],
    # 7. the engines (siblings, tested below) and the stepping API
    ["ftoc.stepping", "ftoc.engines", "ftoc.engines.stage", "ftoc.engines.adaptive",
     "ftoc.engines.native", "ftoc.engines.mujoco_model", "ftoc.engines.mujoco"],
    # 8. the record of a run (data out, figures, the metrics.json schema, the run folder, the
    # Result), then "run one scenario"
    ["ftoc.export"], ["ftoc.envelopes"], ["ftoc.figure_files"], ["ftoc.plots"],
    ["ftoc.metrics_schema", "ftoc.run_folder"],
    ["ftoc.result"], ["ftoc.run"],
    # 9.
    ["ftoc.scenario", "ftoc.paper", "ftoc.analysis", "ftoc.overrides"],
    # `ftoc reproduce`: the figures' helpers, Figs. 3-7 -> Section IV, Section V -> main
    ["ftoc.reproduce.drawing"], ["ftoc.reproduce.section_iv", "ftoc.reproduce.benches"],
    ["ftoc.reproduce"],
    # generated C: the emitter (and its kernels' fingerprints), the compiler, the folder and
    # the checks against the kernels
    ["ftoc.codegen.emit", "ftoc.codegen.mirrors"], ["ftoc.codegen.build"],
    ["ftoc.codegen.folder", "ftoc.codegen.check"], ["ftoc.codegen"],
    # 10. studies, tuning, the command line
    ["ftoc.studies.spec"], ["ftoc.studies.points"], ["ftoc.studies.study"],
    ["ftoc.studies.store"], ["ftoc.studies.search"],
    # running a study: signals, the cluster and its bounded waits, the shutdown, one point's
    # run, the warm-up, the public runner, the worst-case phase, the study's phases
    ["ftoc.studies.signals"], ["ftoc.studies.cluster"], ["ftoc.studies.shutdown"],
    ["ftoc.studies.outcome"], ["ftoc.studies.warmup"], ["ftoc.studies.runner"],
    ["ftoc.studies.worst_case"], ["ftoc.studies.execute"],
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
    public (``ftoc.studies.runner.Runner``), not ``_Runner``."""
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


# --- size: one module per idea, functions that fit on a screen --------------------------------
MAX_MODULE_LINES = 800
MAX_FUNCTION_LINES = 120

#: the functions allowed over MAX_FUNCTION_LINES: compiled kernels only, each with its reason
LONG_KERNELS = {
    "ftoc.robots.tree._tree_mcg": "M(q), C(q, qd) and G(q) of a kinematic tree in one "
    "allocation-free recursive pass over the links (the URDF robots' hot kernel): split "
    "into calls, numba passes the work arrays between them (about 700 instructions a step "
    "for each bundle passed, measured for the record's call in docs/metrics.md)",
    "ftoc.engines.native._driver.drive": "the one loop driver (rk4, dopri5, rodas4): the "
    "sample, delay, log and statistics flow around the step kernels, compiled as one "
    "function per step kernel so that the state stays in registers and the stage is "
    "inlined once (split into calls, numba passes the model and data bundles between "
    "them, about 700 instructions a step for each bundle passed)",
}


#: functions over the limit that are not kernels, each a target not yet met and the reason:
#: the list may only shrink
NOT_YET_SPLIT: dict[str, str] = {}


def _own_lines(node: ast.AST) -> int:
    """A function's lines less those of the functions and classes defined inside it (a
    nested function is a function of its own, counted on its own)."""
    def nested(n):
        for ch in ast.iter_child_nodes(n):
            if isinstance(ch, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                yield ch
            else:
                yield from nested(ch)

    return (node.end_lineno - node.lineno + 1
            - sum(c.end_lineno - c.lineno + 1 for c in nested(node)))


def _long_functions(path: Path, name: str | None = None,
                    limit: int = MAX_FUNCTION_LINES) -> dict[str, tuple[int, bool]]:
    """``module.qualname -> (own lines, compiled)`` for each function over ``limit`` lines;
    compiled: decorated by one of ftoc._jit's kernel decorators."""
    name = name or _module_name(path)
    out = {}

    def visit(node, prefix):
        for ch in ast.iter_child_nodes(node):
            if isinstance(ch, ast.ClassDef):
                visit(ch, f"{prefix}{ch.name}.")
            elif isinstance(ch, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = _own_lines(ch)
                if lines > limit:
                    decos = {ast.unparse(d).split("(")[0] for d in ch.decorator_list}
                    out[f"{name}.{prefix}{ch.name}"] = (
                        lines, bool(decos & {"kernel", "kernel_inline", "static_kind"}))
                visit(ch, f"{prefix}{ch.name}.")

    visit(ast.parse(path.read_text(), filename=str(path)), "")
    return out


#: modules over the limit, each a target not yet met and the reason: the list may only shrink
MODULES_NOT_YET_SPLIT: dict[str, str] = {}


def test_no_module_over_800_lines():
    long = {_module_name(p) for p in PKG.rglob("*.py")
            if len(p.read_text().splitlines()) > MAX_MODULE_LINES}
    assert sorted(long - set(MODULES_NOT_YET_SPLIT)) == []
    assert sorted(set(MODULES_NOT_YET_SPLIT) - long) == []  # split: remove it from the list


def test_no_function_over_120_lines_but_the_listed_kernels():
    found = {k: v for p in PKG.rglob("*.py") for k, v in _long_functions(p).items()}
    assert sorted(k for k in found if k not in LONG_KERNELS | NOT_YET_SPLIT) == []
    # the list holds compiled kernels only, each still long (else it leaves the list)
    assert {k: v[1] for k, v in found.items() if k not in NOT_YET_SPLIT} == dict.fromkeys(
        LONG_KERNELS, True)
    assert sorted(k for k in NOT_YET_SPLIT if k not in found) == []  # split: remove it


def test_size_checks_can_fail(tmp_path):
    body = "".join(f"    x{i} = {i}\n" for i in range(130))
    src = tmp_path / "mod.py"
    src.write_text("from ftoc._jit import kernel\n\n\n@kernel\ndef k():\n" + body
                   + "\n\ndef f():\n    def inner():\n" + "    " + body.replace("\n", "\n    ")
                   + "\n    return inner\n\n\nclass C:\n    def m(self):\n"
                   + body.replace("    ", "        "))
    found = _long_functions(src, "ftoc.mod")
    assert found == {"ftoc.mod.k": (131, True), "ftoc.mod.f.inner": (131, False),
                     "ftoc.mod.C.m": (131, False)}


# --- one implementation of each mechanism ----------------------------------------------------
def _renames(path: Path, name: str | None = None) -> list[str]:
    """The functions of a module that rename a file or folder into place (``os.replace``,
    ``os.rename``, ``shutil.move``): what an atomic write is made of."""
    name = name or _module_name(path)
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for fn in ast.walk(tree):
        if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            calls = {ast.unparse(c.func) for c in ast.walk(fn) if isinstance(c, ast.Call)}
            if calls & {"os.replace", "os.rename", "shutil.move"}:
                found.append(f"{name}.{fn.name}")
    return found


def test_atomic_writing_has_one_implementation():
    """Every file ftoc writes goes through ftoc._files: one rename into place for a file
    (``temporary_beside``, under ``atomic_write``) and one for a folder written as one unit
    (``_rename_into_place``, under ``new_folder``: a saved run); no other module renames."""
    renames = sorted(r for p in PKG.rglob("*.py") for r in _renames(p))
    assert renames == ["ftoc._files._rename_into_place", "ftoc._files.temporary_beside"]


def test_atomic_writer_check_can_fail(tmp_path):
    src = tmp_path / "mod.py"
    src.write_text("import os, tempfile\n\n\ndef save(p, data):\n"
                   "    fd, tmp = tempfile.mkstemp(dir='.')\n    os.write(fd, data)\n"
                   "    os.replace(tmp, p)\n\n\ndef text(s):\n    return s.replace('a', 'b')\n")
    assert _renames(src, "ftoc.mod") == ["ftoc.mod.save"]
