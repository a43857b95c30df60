"""The documentation site: `mkdocs build --strict` passes, and its strictness is real.

The full build (user guide and API reference, mkdocs.yml) runs here, so that `make test` and
CI build it as `make docs` does.  Two small sites built with the same validation settings show
that a broken link and a page left out of the nav fail the build, and the griffe extension that
reads ftoc's docstrings (docs/_griffe/ftoc_docstrings.py) is checked against griffe's own numpy
parser.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
mkdocs = pytest.importorskip("mkdocs", reason="the docs extra: pip install -e '.[docs]'")
yaml = pytest.importorskip("yaml")

sys.path.insert(0, str(ROOT / "docs" / "_griffe"))
import ftoc_docstrings  # noqa: E402

ENV = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}


def _build(config: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f",
                           str(config), "--site-dir", str(site)], cwd=config.parent, env=ENV,
                          capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL)


def test_the_site_builds_strict_with_the_api_pages(tmp_path):
    proc = _build(ROOT / "mkdocs.yml", tmp_path / "site")
    assert proc.returncode == 0, proc.stderr[-4000:]
    site = tmp_path / "site"
    assert (site / "index.html").is_file()
    pages = {"api/simulate": ["load_scenario", "raise_on_failure", "SimConfig"],
             "api/result": ["to_pandas", "form"],
             "api/stepping": ["sample_period", "Encoder"],
             "api/studies": ["run_study", "load_study"],
             "api/tuning": ["run_tuning", "load_tuning"],
             "api/analysis": ["settling_time", "stability_conditions"]}
    for page, names in pages.items():
        html = (site / page / "index.html").read_text(encoding="utf-8")
        for name in names:
            assert name in html, f"{page}: {name} is not documented"
    # the extension moved prose out of the Type column: SteppingController's robot parameter
    # is typed by its hint, described by its docstring
    html = (site / "api/stepping/index.html").read_text(encoding="utf-8")
    assert "the nominal model the controller uses" in html


def _mini_site(tmp: Path, pages: dict[str, str], nav: list) -> Path:
    """A two-page site with mkdocs.yml's strictness and validation settings."""
    cfg = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    (tmp / "docs").mkdir(parents=True)
    for name, text in pages.items():
        (tmp / "docs" / name).write_text(text, encoding="utf-8")
    mini = {"site_name": "check", "docs_dir": "docs", "strict": cfg["strict"],
            "validation": cfg["validation"], "nav": nav}
    path = tmp / "mkdocs.yml"
    path.write_text(yaml.safe_dump(mini), encoding="utf-8")
    return path


def test_a_strict_build_fails_on_a_broken_link_a_broken_anchor_and_a_page_off_the_nav(tmp_path):
    pages = {"index.md": "# Home\n\nSee [the guide](guide.md#usage).\n",
             "guide.md": "# Guide\n\n## Usage\n\nText.\n"}
    nav = [{"Home": "index.md"}, {"Guide": "guide.md"}]
    ok = _build(_mini_site(tmp_path / "ok", pages, nav), tmp_path / "ok" / "site")
    assert ok.returncode == 0, ok.stderr  # the site without a fault builds
    faults = {"broken link": ("index.md", "And [a page that is not there](missing.md).\n"),
              "broken anchor": ("index.md", "And [a section](guide.md#nowhere).\n"),
              "page off the nav": ("extra.md", "# A page nobody added to the nav\n")}
    for case, (name, text) in faults.items():
        bad_pages = {**pages, name: pages.get(name, "") + text}
        folder = tmp_path / case.replace(" ", "_")
        bad = _build(_mini_site(folder, bad_pages, nav), folder / "site")
        assert bad.returncode != 0, f"{case}: the strict build passed\n{bad.stderr}"


# --- the docstring reader ----------------------------------------------------------------------
def _parsed(doc: str):
    import griffe

    return griffe.Docstring(doc, lineno=1).parse("numpy")


def test_a_description_on_the_name_line_becomes_the_description():
    doc = ("Run it.\n\nParameters\n----------\nrobot : the nominal model the controller uses.\n"
           "sample_period : the period (s, > 0) at which\n    it is called.\n"
           "values : list of float\n    The objectives.\nflag : bool, optional\n    A flag.\n"
           "\nScenario keys: the table ``[plant.encoder]``.\n")
    before = _parsed(doc)
    params = next(s for s in before if s.kind.value == "parameters").value
    assert params[0].annotation == "the nominal model the controller uses."  # the misreading
    sections = _parsed(ftoc_docstrings.rewrite(doc))
    params = next(s for s in sections if s.kind.value == "parameters").value
    got = {p.name: (p.annotation, p.description) for p in params}
    assert got["robot"] == (None, "the nominal model the controller uses.")
    assert got["sample_period"] == (None, "the period (s, > 0) at which\nit is called.")
    assert got["values"] == ("list of float", "The objectives.")  # a numpydoc type stays
    assert got["flag"][0] in ("bool", "bool, optional")
    assert set(got) == {"robot", "sample_period", "values", "flag"}  # the prose is no parameter
    notes = [s for s in sections if s.kind.value == "admonition"]
    assert notes and "Scenario keys" in notes[0].value.contents


@pytest.mark.parametrize("text, expected", [
    ("float", True), ("list of float", True), ("Encoder | None", True), ("int, optional", True),
    ("dict[str, float]", True), ("BC, FBCST or Proposed configuration.", False),
    ("counts per revolution after decoding, a positive integer per joint", False),
    ("dict of arrays; ``t`` (N,)", False)])
def test_what_reads_as_a_type(text, expected):
    assert ftoc_docstrings.is_type(text) is expected


def test_sphinx_roles_become_code():
    out = ftoc_docstrings.rewrite("See :func:`ftoc.run.simulate` and :class:`~ftoc.result.Result`.")
    assert out == "See ``ftoc.run.simulate`` and ``Result``."
