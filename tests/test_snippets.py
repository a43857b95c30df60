"""Every code block of README.md and docs/*.md is run or checked (docs/docs.md, "Snippets").

* Every fenced block names its language (```python, ```sh, ```toml, ```text, ...).
* A ```python block runs as written, in a fresh interpreter, in an empty temporary folder that
  holds only links to the checkout's ``scenarios/``, ``studies/`` and ``tuning/`` (the files a
  reader of a clone has beside them); simulations are cut to ``FTOC_SNIPPET_DURATION`` seconds
  (0.5 unless set; 0 runs them at full length) by tests/snippet_runner.py.
* A ```sh block: each line that is a command of ours is checked.  An ``ftoc`` line is parsed
  by ftoc's own argument parser (a misspelt command or option fails) and its command's
  ``--help`` runs; ``make`` names targets of the Makefile; ``pip install`` names extras of
  pyproject.toml; ``python SCRIPT.py`` names a file of the checkout whose ``--help`` runs.
  Another command is one of :data:`NOT_OURS`, or the test fails.
* A block preceded by ``<!-- snippet: skip REASON -->`` (an HTML comment: the page does not show
  it) does not run, for a reason the comment gives (a study of minutes, a file the reader
  provides).  A skipped python block is still compiled and each name it imports must exist.
"""

from __future__ import annotations

import ast
import contextlib
import importlib
import io
import os
import re
import shlex
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUNNER = Path(__file__).with_name("snippet_runner.py")
#: the files whose code blocks are run or checked
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
#: checkout folders a snippet may read by relative path (linked into its temporary folder)
DATA_FOLDERS = ("scenarios", "studies", "tuning")
#: the marks a block may carry (docs/docs.md documents each)
MARKS = ("skip",)
#: shell commands that are not ftoc's: not checked
NOT_OURS = {"cd", "git", "dask", "export", "mkdir", "ls", "cat", "cp", "rm", "echo",
            "chromium", "valgrind"}
#: simulated seconds per run in a snippet (docs/docs.md); the variable set by the caller wins
DURATION = "0.5"
#: a snippet's time limit (s): a cold numba cache compiles the loop first
TIMEOUT = 900

_FENCE = re.compile(r"^(?P<indent>\s*)```(?P<lang>[^`\s]*)\s*$")
_MARK = re.compile(r"^\s*<!--\s*snippet:\s*(?P<kind>\S+)\s*(?P<reason>.*?)\s*-->\s*$")


@dataclass(frozen=True)
class Block:
    """A fenced code block of a page."""

    page: Path
    line: int  # 1-based line of the opening fence
    lang: str
    code: str
    mark: str | None
    reason: str

    @property
    def name(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def blocks(page: Path) -> list[Block]:
    """The fenced blocks of ``page``, with the mark on the line before each (if any)."""
    lines = page.read_text(encoding="utf-8").splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if m is None:
            i += 1
            continue
        indent = m.group("indent")
        j = i + 1
        while j < len(lines) and lines[j].strip() != "```":
            j += 1
        if j == len(lines):
            raise AssertionError(f"{page.relative_to(ROOT)}:{i + 1}: a code block that never "
                                 "closes")
        body = [ln[len(indent):] if ln.startswith(indent) else ln.lstrip()
                for ln in lines[i + 1:j]]
        k = i - 1
        while k >= 0 and not lines[k].strip():
            k -= 1
        mark = _MARK.match(lines[k]) if k >= 0 else None
        out.append(Block(page, i + 1, m.group("lang").lower(), "\n".join(body) + "\n",
                         mark.group("kind") if mark else None,
                         mark.group("reason") if mark else ""))
        i = j + 1
    return out


ALL = [b for page in PAGES for b in blocks(page)]
PYTHON = [b for b in ALL if b.lang in ("python", "py")]
SHELL = [b for b in ALL if b.lang in ("sh", "bash", "shell", "console")]


def _ids(bs):
    return [b.name for b in bs]


def test_pages_have_code_blocks():
    """The collection itself works: the README's examples are found."""
    names = {b.page.name for b in PYTHON}
    assert "README.md" in names and len(PYTHON) >= 3 and len(SHELL) >= 3


def test_every_block_names_its_language():
    bare = [b.name for b in ALL if not b.lang]
    assert not bare, ("code blocks without a language (write ```python, ```sh for commands, "
                      f"```text for other text): {bare}")


def test_marks_are_known_and_give_a_reason():
    documented = (ROOT / "docs" / "docs.md").read_text(encoding="utf-8")
    for b in ALL:
        if b.mark is None:
            continue
        assert b.mark in MARKS, f"{b.name}: unknown mark 'snippet: {b.mark}' (known: {MARKS})"
        assert b.reason, f"{b.name}: 'snippet: {b.mark}' needs a reason after it"
        assert f"snippet: {b.mark}" in documented, f"docs/docs.md must document '{b.mark}'"
    for b in SHELL:
        assert b.mark is None, f"{b.name}: a shell block is always checked (cheaply): no mark"


# --- python blocks ---------------------------------------------------------------------------
def _prepare_folder(tmp: Path) -> None:
    for name in DATA_FOLDERS:
        if (ROOT / name).exists():
            (tmp / name).symlink_to(ROOT / name, target_is_directory=True)


@pytest.mark.parametrize("block", [b for b in PYTHON if b.mark is None],
                         ids=_ids([b for b in PYTHON if b.mark is None]))
def test_python_block_runs(block, tmp_path):
    _prepare_folder(tmp_path)
    script = tmp_path / "snippet.py"
    script.write_text(block.code, encoding="utf-8")
    env = dict(os.environ)
    env.setdefault("FTOC_SNIPPET_DURATION", DURATION)
    env.setdefault("MPLBACKEND", "Agg")
    proc = subprocess.run([sys.executable, str(RUNNER), str(script)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, (f"{block.name} failed (exit {proc.returncode}):\n"
                                  f"{block.code}\n--- stdout\n{proc.stdout[-3000:]}\n"
                                  f"--- stderr\n{proc.stderr[-3000:]}")


def _imports(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for a in node.names:
                yield node.module, a.name


@pytest.mark.parametrize("block", [b for b in PYTHON if b.mark is not None],
                         ids=_ids([b for b in PYTHON if b.mark is not None]))
def test_skipped_python_block_compiles_and_its_imports_exist(block):
    tree = ast.parse(block.code, filename=block.name)
    compile(tree, block.name, "exec")
    for module, name in _imports(tree):
        mod = importlib.import_module(module)
        if name is not None and name != "*":
            assert hasattr(mod, name), f"{block.name}: {module} has no {name!r}"


# --- shell blocks ----------------------------------------------------------------------------
def _commands(code: str):
    """The command lines of a shell block: continuations joined, comments and prompts gone."""
    text = re.sub(r"\\\n", " ", code)
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("$ "):
            line = line[2:]
        words = shlex.split(line, comments=True)
        while words and re.fullmatch(r"[A-Za-z_]\w*=.*", words[0]):  # VAR=value cmd
            words = words[1:]
        if words[:1] == ["nice"]:
            words = words[3:] if words[1:2] == ["-n"] else words[1:]
        if words:
            yield words


def _make_targets() -> set[str]:
    text = (ROOT / "Makefile").read_text(encoding="utf-8")
    return {t for m in re.finditer(r"^([\w.\- ]+):(?!=)", text, re.M) for t in m.group(1).split()}


def _extras() -> set[str]:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    return set(meta["project"]["optional-dependencies"])


def _command_path(parser, words: list[str]) -> list[str]:
    """The subcommands that ``words`` (after ``ftoc``) name, e.g. ``["study", "run"]``."""
    import argparse

    path: list[str] = []
    for w in words:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or w not in subs[0].choices:
            break
        parser = subs[0].choices[w]
        path.append(w)
    return path


def _check_ftoc(words: list[str], where: str) -> None:
    from ftoc.cli import build_parser

    args = [w for w in words if w != "--debug"]
    parser = build_parser()
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            parser.parse_args(args)
    except SystemExit as e:
        if e.code not in (0, None):
            raise AssertionError(f"{where}: `ftoc {shlex.join(words)}` does not parse:\n"
                                 f"{err.getvalue()}") from None
    path = _command_path(parser, args)
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as e:
        build_parser().parse_args([*path, "--help"])  # what `ftoc ... --help` runs
    assert e.value.code in (0, None), f"{where}: `ftoc {' '.join(path)} --help` failed"
    assert out.getvalue().startswith(f"usage: ftoc {' '.join(path)}".rstrip()), out.getvalue()


def _check_python(words: list[str], where: str) -> None:
    rest = words[1:]
    if rest[:2] == ["-m", "ftoc"]:
        return _check_ftoc(rest[2:], where)
    if rest[:1] == ["-m"]:
        assert rest[1] in ("pytest", "ruff", "pip", "venv"), f"{where}: python -m {rest[1]}"
        return None
    script = ROOT / rest[0]
    assert script.is_file(), f"{where}: `python {rest[0]}`: no such file in the checkout"
    proc = subprocess.run([sys.executable, str(script), "--help"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, f"{where}: `python {rest[0]} --help` failed:\n{proc.stderr}"
    return None


@pytest.mark.parametrize("block", SHELL, ids=_ids(SHELL))
def test_shell_block_commands_exist(block):
    targets, extras = _make_targets(), _extras()
    for words in _commands(block.code):
        where = f"{block.name}: {shlex.join(words)}"
        cmd = words[0]
        if cmd == "ftoc":
            _check_ftoc(words[1:], where)
        elif cmd in ("python", "python3") or cmd.endswith("/python"):
            _check_python(words, where)
        elif cmd == "make":
            for t in (w for w in words[1:] if not w.startswith("-")):
                assert t in targets, f"{where}: no target {t!r} in the Makefile"
        elif cmd in ("pip", "pip3") or words[:3] == ["python", "-m", "pip"]:
            for w in words:
                for m in re.finditer(r"(?:^|[./]|ftoc)\[([\w,\-]+)\]", w):
                    for extra in m.group(1).split(","):
                        assert extra in extras, f"{where}: no extra {extra!r} in pyproject.toml"
        elif cmd in ("bash", "sh") and words[1:2] and (ROOT / words[1]).exists():
            continue
        elif (ROOT / cmd).is_file() and os.access(ROOT / cmd, os.X_OK):
            continue
        else:
            assert cmd in NOT_OURS, (f"{where}: unknown command {cmd!r} (a command of ours is "
                                     "checked here; another belongs in NOT_OURS)")
