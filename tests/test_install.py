"""A fresh virtual environment with ``pip install .`` (no extras) works for the paper's arm,
from any folder, and the optional features say which extra to install.

Slow (it downloads numpy, scipy, numba and matplotlib from PyPI and compiles the kernels once):
marked ``slow`` and ``venv``; ``.ci/run`` runs it after ``make test`` with ``pytest -m venv``.
Set ``FTOC_TEST_VENV`` to an existing folder to keep (and reuse) the environment.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.venv]

ROOT = Path(__file__).resolve().parents[1]


def _run(cmd, cwd, timeout=1800, check=True, env=None):
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=env)
    if check and proc.returncode != 0:
        raise AssertionError(f"{cmd} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    keep = os.environ.get("FTOC_TEST_VENV")
    folder = Path(keep) if keep else tmp_path_factory.mktemp("venv") / "env"
    py = folder / "bin" / "python"
    if not py.exists():
        _run([sys.executable, "-m", "venv", folder], cwd=folder.parent)
        src = tmp_path_factory.mktemp("src") / "ftoc"  # a copy: the build writes no file here
        shutil.copytree(ROOT, src, symlinks=True, ignore=shutil.ignore_patterns(
            ".venv", "results", "__pycache__", "*.egg-info", ".git", "build", "*.nbi", "*.nbc",
            ".pytest_cache", ".ruff_cache"))
        _run([py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", src],
             cwd=src.parent)
    yield folder
    if not keep:
        shutil.rmtree(folder, ignore_errors=True)


def _env(venv: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return env


def test_core_install_runs_the_paper_arm_from_any_folder(venv, tmp_path):
    py, ftoc = venv / "bin" / "python", venv / "bin" / "ftoc"
    env = _env(venv)
    where = _run([py, "-c", "import ftoc; print(ftoc.__file__)"], cwd=tmp_path, env=env)
    assert str(venv) in where.stdout  # the installed copy, not the checkout
    missing = _run([py, "-c", textwrap.dedent("""
        import importlib.util
        print(" ".join(m for m in ("pinocchio", "mujoco", "dask", "distributed", "pandas",
                                   "example_robot_data") if importlib.util.find_spec(m)))
    """)], cwd=tmp_path, env=env)
    assert missing.stdout.strip() == "", f"installed without an extra: {missing.stdout}"
    typed = _run([py, "-c", "import ftoc, pathlib; "
                  "print((pathlib.Path(ftoc.__file__).parent / 'py.typed').is_file())"],
                 cwd=tmp_path, env=env)
    assert typed.stdout.strip() == "True"
    out = _run([ftoc, "scenarios"], cwd=tmp_path, env=env)
    assert "paper_reproduction" in out.stdout and "panda" in out.stdout
    assert "quick" in out.stdout and "robustness" in out.stdout  # the shipped studies
    study = _run([py, "-c", "from ftoc.studies.study import load_study; s = load_study('quick');"
                  " print(s.name, s.source)"], cwd=tmp_path, env=env)
    assert study.stdout.startswith("quick ") and str(venv) in study.stdout
    ver = _run([ftoc, "simulate", "--version"], cwd=tmp_path, env=env)
    assert ver.stdout.startswith("ftoc ")
    run = _run([ftoc, "simulate", "paper_reproduction", "--duration", "1", "--out", "run"],
               cwd=tmp_path, env=env)
    assert "status ok" in run.stdout, run.stdout + run.stderr
    assert (tmp_path / "run" / "metrics.json").is_file()
    plot = _run([ftoc, "plot", "run"], cwd=tmp_path, env=env)
    assert (tmp_path / "run" / "errors.png").stat().st_size > 0, plot.stdout


@pytest.mark.parametrize("argv,extra", [
    (["simulate", "panda", "--out", "p"], "urdf"),
    (["simulate", "paper_reproduction", "--duration", "0.2", "--set", "plant.engine=mujoco",
      "--out", "m"], "mujoco"),
    (["export", "run", "--format", "parquet"], "data"),
    (["study", "run", "quick", "--out", "s"], "studies"),
])
def test_optional_features_name_their_extra(venv, tmp_path, argv, extra):
    env = _env(venv)
    ftoc = venv / "bin" / "ftoc"
    if argv[0] == "export":
        _run([ftoc, "simulate", "paper_sim", "--duration", "0.2", "--set",
              'sim.rms_window=[0, "end"]', "--out", "run"], cwd=tmp_path, env=env)
    proc = _run([ftoc, *argv], cwd=tmp_path, env=env, check=False)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    assert f"pip install 'ftoc[{extra}]'" in proc.stderr, proc.stderr


def test_study_feature_names_its_extra(venv, tmp_path):
    """The study engine (Dask) without the studies extra: the message names the extra."""
    env = _env(venv)
    py = venv / "bin" / "python"
    code = textwrap.dedent("""
        from ftoc._optional import MissingExtra, require
        try:
            require("distributed", "studies", "parallel studies")
        except MissingExtra as err:
            print(err)
    """)
    proc = _run([py, "-c", code], cwd=tmp_path, env=env)
    assert "pip install 'ftoc[studies]'" in proc.stdout
