"""The README is a front door: short, every link inside the repository, every extra named, no
dates, load averages or issue numbers (nor in code comments).  Its code blocks are run by
tests/test_snippets.py."""

from __future__ import annotations

import io
import re
import tokenize
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_LINES = 150
#: link targets that land with work merged separately (remove an entry once its file exists)
PENDING: set[str] = set()

#: what a README line or a code comment must not carry (docs/*.md may date a measurement)
DATED = {
    "a date": re.compile(r"\b(?:19|20)\d\d-\d\d(?:-\d\d)?\b"),
    "a load average": re.compile(r"\bload(?: average)? (?:of )?\d", re.I),
    "an issue number": re.compile(r"\bissues? #?\d+|(?<![\w&])#\d+\b", re.I),
}

_LINK = re.compile(r"!?\[(?:[^\]]|\][^(])*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
_REF = re.compile(r"^\s*\[[^\]]+\]:\s*(\S+)", re.M)
_HTML = re.compile(r"""(?:href|src)\s*=\s*["']([^"']+)["']""", re.I)


def links(text: str) -> list[str]:
    """Every link target of a markdown text: inline, reference-style, and HTML."""
    return [*_LINK.findall(text), *_REF.findall(text), *_HTML.findall(text)]


def test_readme_is_at_most_150_lines():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= MAX_LINES, (f"README.md has {n} lines (at most {MAX_LINES}): move detail to "
                            "docs/ and link it")


def test_readme_links_stay_inside_the_repository():
    text = README.read_text(encoding="utf-8")
    found = links(text)
    assert "docs/decisions.md" in found and "docs/img/fig4_errors.png" in found  # the parser
    for target in found:
        assert not re.match(r"[a-z][a-z0-9+.-]*:", target, re.I), (
            f"README.md links outside the repository: {target}")
        path = target.split("#", 1)[0]
        if not path:
            continue
        resolved = (ROOT / path).resolve()
        assert resolved.is_relative_to(ROOT), f"README.md links outside the repository: {target}"
        if path not in PENDING:
            assert resolved.exists(), f"README.md links to {target}, which does not exist"


def test_the_link_check_catches_what_it_must():
    bad = "see [notes](../shared/paper/notes.md), [x](https://example.org) and ![f](img.png)"
    assert links(bad) == ["../shared/paper/notes.md", "https://example.org", "img.png"]
    assert not (ROOT / "../shared/paper/notes.md").resolve().is_relative_to(ROOT)


def test_readme_names_every_extra():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    text = README.read_text(encoding="utf-8")
    missing = [e for e in extras["project"]["optional-dependencies"] if f".[{e}]" not in text]
    assert not missing, f"README.md's install list omits the extras {missing}"


def _hits(text: str) -> list[str]:
    return [what for what, rx in DATED.items() if rx.search(text)]


def test_the_patterns_catch_dates_loads_and_issue_numbers():
    assert _hits("measured 2026-12-15") == ["a date"]
    assert _hits("at a load average of 11.4") == ["a load average"]
    assert _hits("(load 4-6)") == ["a load average"]
    assert _hits("the refactor of issue 12") == ["an issue number"]
    assert _hits("see #20") == ["an issue number"]
    assert _hits("RMS 4.78e-5 rad over 0.1 to 30 s at 1e-4 s; 0.25 kg; IEEE Access 10 (2022)") == []


def test_readme_has_no_dates_load_averages_or_issue_numbers():
    for i, line in enumerate(README.read_text(encoding="utf-8").splitlines(), 1):
        assert not _hits(line), f"README.md:{i} carries {_hits(line)}: {line.strip()}"


def test_code_comments_have_no_dates_load_averages_or_issue_numbers():
    bad = []
    files = [f for d in ("src", "tests", "benchmarks", "examples", "docs")
             for f in sorted((ROOT / d).rglob("*.py"))]
    for f in files:
        if f == Path(__file__).resolve():
            continue  # this file's examples of what is caught
        src = f.read_text(encoding="utf-8")
        if not _hits(src):
            continue  # nothing anywhere in the file: no need to find its comments
        for tok in tokenize.generate_tokens(io.StringIO(src).readline):
            if tok.type == tokenize.COMMENT and _hits(tok.string):
                bad.append(f"{f.relative_to(ROOT)}:{tok.start[0]}: {tok.string.strip()}")
    assert not bad, "code comments carrying a date, a load average or an issue number:\n" + \
        "\n".join(bad)
