"""The everyday command line: --set, --version, shipped scenarios by name, plot, compare,
export, and the "install extra" messages."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from ftoc import Result, __version__, load_scenario
from ftoc._optional import MissingExtra
from ftoc.catalog import find, shipped
from ftoc.cli import EXIT_INPUT, EXIT_OK, EXIT_USAGE, build_parser, main

PAPER = find("paper_reproduction")
SHORT = {"duration = 30.0": "duration = 0.05", "rms_window = [0.1, \"end\"]":
         "rms_window = [0.0, \"end\"]", "hold = 0.1": "hold = 0.05"}


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    # a cold numba cache adds the first run's notice (tests/test_cli_compile.py): not a message
    err = "".join(line for line in err.splitlines(keepends=True)
                  if not line.startswith("compiling the simulation kernels"))
    return code, out, err


def _text(edits: dict) -> str:
    text = PAPER.read_text()
    for old, new in {**SHORT, **edits}.items():
        assert old in text, old
        text = text.replace(old, new)
    return text


@pytest.fixture
def short_file(tmp_path):
    p = tmp_path / "short.toml"
    p.write_text(_text({}))
    return p


def _fake_run(folder: Path, n: int, controller: str = "Proposed", scale: float = 1.0) -> Path:
    """A saved run with ``n`` joints and plausible signals (no simulation: fast)."""
    from ftoc.record import SIGNALS

    t = np.linspace(0.0, 10.0, 401)
    bound = 0.8 * np.exp(-0.4 * t)[:, None] + 5e-3 + np.zeros((1, n))
    sig = {"t": t}
    for name in SIGNALS:
        sig[name] = np.zeros((len(t), n))
    ph = np.arange(n)[None, :]
    sig["e"] = scale * 2e-3 * np.sin(3 * t[:, None] + ph) + 0.3 * np.exp(-5 * t)[:, None]
    sig["eu"], sig["el"] = bound, -bound
    sig["u_cmd"] = 10 * np.sin(t[:, None] + ph)
    sig["tau"] = 0.8 * sig["u_cmd"]
    sig["q"] = np.sin(t[:, None] + ph)
    sig["xd"] = sig["q"] - sig["e"]
    sig["xhat2"] = np.cos(t[:, None] + ph) + 1e-3
    sig["qd"] = np.cos(t[:, None] + ph)
    metrics = {"controller": controller, "status": "ok", "status_code": 0,
               "rms": [1e-3 * (j + 1) for j in range(n)], "peak_u": [10.0] * n,
               "violation_time": [0.0] * n}
    Result(sig, metrics, {"name": f"fake{n}"}).save(folder)
    return folder


# --- --set ---------------------------------------------------------------------------------
def _arrays(folder):
    with np.load(folder / "signals.npz") as z:
        return {k: z[k] for k in z.files}


def _metrics(folder):
    m = json.loads((folder / "metrics.json").read_text())["metrics"]
    for k in ("loop_time_s", "provenance", "run_id"):  # run-specific: when, how, which save
        m.pop(k, None)
    return m


def test_set_gives_the_run_of_the_edited_file(short_file, tmp_path, capsys):
    edited = tmp_path / "edited.toml"
    edited.write_text(_text({"gamma = 500.0": "gamma = 800.0",
                             "payload = 0.25": "payload = 0.5"}))
    a, b = tmp_path / "a", tmp_path / "b"
    assert run(capsys, "simulate", short_file, "--out", a, "--set",
               "controller.observer.gamma=800", "--set", "plant.robot.payload=0.5")[0] == 0
    assert run(capsys, "simulate", edited, "--out", b)[0] == 0
    sa, sb = _arrays(a), _arrays(b)
    assert sa.keys() == sb.keys()
    for k in sa:  # (the ideal actuator's chamber pressures are NaN in both)
        assert np.array_equal(sa[k], sb[k], equal_nan=True), k
    ma, mb = _metrics(a), _metrics(b)
    assert ma == mb
    sca = json.loads((a / "metrics.json").read_text())["scenario"]
    scb = json.loads((b / "metrics.json").read_text())["scenario"]
    assert sca["controller"]["observer"]["gamma"] == 800.0
    assert sca == scb


def test_set_switches_the_controller_type(short_file, tmp_path, capsys):
    code, out, _ = run(capsys, "simulate", short_file, "--out", tmp_path / "f", "--set",
                       "controller.type=fbcst", "--set", "controller.observer=null")
    assert code == EXIT_OK and "controller FBCST" in out


@pytest.mark.parametrize("key,value,edit", [
    ("plant.frictoin.b", "1", ("[plant.friction]", "[plant.frictoin]")),
    ("sim.duration", '"long"', ("duration = 0.05", 'duration = "long"')),
    ("controller.K20", "[1, 2]", ("K20 = 15.0", "K20 = [1, 2]")),
])
def test_set_errors_are_those_of_the_file(short_file, tmp_path, capsys, key, value, edit,
                                          forbid_run):
    bad = tmp_path / "bad.toml"
    bad.write_text(short_file.read_text().replace(*edit))
    code_f, _, err_f = run(capsys, "simulate", bad, "--out", tmp_path / "x")
    code_s, _, err_s = run(capsys, "simulate", short_file, "--out", tmp_path / "y",
                           "--set", f"{key}={value}")
    assert code_f == code_s == EXIT_INPUT
    named_f = err_f.strip().split("bad.toml: ", 1)[1]
    assert err_s.strip().endswith(named_f), (err_f, err_s)
    assert f"--set {key}=" in err_s


def test_set_usage_errors(short_file, tmp_path, capsys):
    code, _, err = run(capsys, "simulate", short_file, "--out", tmp_path / "x", "--set",
                       "sim.duration.x=1")
    assert code == EXIT_INPUT and "'sim.duration' is a value, not a table" in err
    code, _, err = run(capsys, "simulate", short_file, "--out", tmp_path / "x", "--set", "gamma")
    assert code == EXIT_INPUT and "--set takes KEY=VALUE" in err


# --- --version, shipped scenarios ------------------------------------------------------------
def test_version_on_every_command(capsys):
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for argv in ([], *([name] for name in sub.choices)):
        with pytest.raises(SystemExit) as exc:
            main([*argv, "--version"])
        assert exc.value.code == 0
        assert capsys.readouterr().out.startswith(f"ftoc {__version__} (Python ")


def test_scenarios_lists_and_runs_by_name(tmp_path, capsys, monkeypatch):
    code, out, _ = run(capsys, "scenarios")
    assert code == 0
    for name in ("paper_reproduction", "paper_sim", "panda"):
        assert name in shipped() and name in out
    assert "pip install 'ftoc[urdf]'" in out  # panda needs the extra
    code, out, _ = run(capsys, "scenarios", "--print", "paper_reproduction")
    assert code == 0 and out == PAPER.read_text()
    assert run(capsys, "scenarios", "--print", "nope")[0] == EXIT_INPUT
    monkeypatch.chdir(tmp_path)  # by name from a folder without any scenario file
    assert load_scenario("paper_reproduction").name == "paper_reproduction"
    code, out, _ = run(capsys, "simulate", "paper_reproduction", "--duration", "0.2",
                       "--set", "sim.rms_window=[0, \"end\"]", "--out", "r")
    assert code == 0 and (tmp_path / "r" / "metrics.json").is_file()
    code, _, err = run(capsys, "simulate", "paper_reproductoin", "--out", "r")
    assert code == EXIT_INPUT and "no shipped scenario of that name" in err
    assert "paper_reproduction" in err


def test_shipped_studies_by_name_from_any_folder(tmp_path, capsys, monkeypatch):
    from ftoc.catalog import find_study, shipped_studies
    from ftoc.studies.spec import StudyError
    from ftoc.studies.study import load_study

    assert {"quick", "robustness", "robustness_reduced"} <= set(shipped_studies())
    code, out, _ = run(capsys, "scenarios")
    assert code == 0 and all(name in out for name in shipped_studies())
    code, out, _ = run(capsys, "scenarios", "--print", "quick")
    assert code == 0 and out == find_study("quick").read_text()
    monkeypatch.chdir(tmp_path)  # no study or scenario file here
    spec = load_study("quick")
    assert spec.name == "quick" and Path(spec.source) == find_study("quick")
    assert spec.base_doc["name"] == "paper_reproduction"
    with pytest.raises(StudyError, match="no shipped study of that name.*quick"):
        load_study("quikc")
    parser = build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args(["study", "run", "--help"])
    assert "quick" in capsys.readouterr().out


def test_missing_pinocchio_names_the_extra(monkeypatch, capsys, tmp_path, forbid_run):
    monkeypatch.setitem(sys.modules, "pinocchio", None)
    with pytest.raises(MissingExtra, match=r"pip install 'ftoc\[urdf\]'"):
        load_scenario("panda")
    code, _, err = run(capsys, "simulate", "panda", "--out", tmp_path / "p")
    assert code == EXIT_INPUT
    assert err.startswith("ftoc: error: robot.type = 'urdf' needs the optional package "
                          "'pinocchio'") and "pip install 'ftoc[urdf]'" in err


# --- plot, compare, export ------------------------------------------------------------------
def _nonempty(path: Path, kind: bytes) -> None:
    assert path.is_file() and path.stat().st_size > 2000, path
    assert path.read_bytes()[:8].startswith(kind), path


@pytest.mark.parametrize("n", [3, 7])
def test_plot_and_compare_write_png_and_pdf(tmp_path, capsys, n):
    a = _fake_run(tmp_path / "a", n, "BC", 3.0)
    b = _fake_run(tmp_path / "b", n, "Proposed")
    code, out, _ = run(capsys, "plot", a, "--out", tmp_path / "figs")
    assert code == 0
    for stem in ("errors", "positions", "torques", "observer"):  # PNG only by default
        _nonempty(tmp_path / "figs" / f"{stem}.png", b"\x89PNG")
        assert not (tmp_path / "figs" / f"{stem}.pdf").exists()
    code, out, _ = run(capsys, "plot", a, "--out", tmp_path / "figs", "--pdf")
    assert code == 0
    for stem in ("errors", "positions", "torques", "observer"):
        _nonempty(tmp_path / "figs" / f"{stem}.pdf", b"%PDF")
    from PIL import Image  # a dependency of matplotlib

    with Image.open(tmp_path / "figs" / "errors.png") as im:
        assert min(im.info["dpi"]) >= 199
    code, out, _ = run(capsys, "compare", a, b, "--out", tmp_path / "cmp.png", "--label", "A",
                       *(["--svg"] if n == 3 else []))
    assert code == 0
    _nonempty(tmp_path / "cmp.png", b"\x89PNG")
    assert n == 7 or (tmp_path / "cmp.svg").read_text().lstrip().startswith("<?xml")
    _nonempty(tmp_path / "cmp.pdf", b"%PDF")
    table = (tmp_path / "cmp_metrics.txt").read_text()
    assert table.splitlines()[0].split() == ["A", "b"]
    assert f"rms (rad), joint {n}" in out and "peak commanded |u| (N.m)" in out


def test_compare_refuses_different_joint_counts(tmp_path, capsys):
    a = _fake_run(tmp_path / "three", 3)
    b = _fake_run(tmp_path / "seven", 7)
    code, _, err = run(capsys, "compare", a, b, "--out", tmp_path / "c")
    assert code == EXIT_INPUT
    assert "cannot compare runs with different numbers of joints" in err
    assert "three has 3" in err and "seven has 7" in err
    assert not (tmp_path / "c.png").exists()


def test_plot_and_export_of_a_non_run(tmp_path, capsys):
    code, _, err = run(capsys, "plot", tmp_path)
    assert code == EXIT_INPUT and "not a run folder (missing metrics.json" in err
    code, _, err = run(capsys, "export", tmp_path, "--format", "csv")
    assert code == EXIT_INPUT and "not a run folder" in err


def test_export_formats(tmp_path, capsys):
    pytest.importorskip("pandas")
    a = _fake_run(tmp_path / "a", 3)
    for fmt, suffix in (("csv", ".csv"), ("netcdf", ".nc"), ("parquet", ".parquet")):
        code, out, _ = run(capsys, "export", a, "--format", fmt)
        assert code == 0 and (a / f"signals{suffix}").stat().st_size > 0
    code, _, _ = run(capsys, "export", a, "--format", "csv", "--long", "--out", tmp_path / "l.csv")
    assert code == 0 and (tmp_path / "l.csv").read_text().startswith("t,joint,q,")
    with pytest.raises(SystemExit) as exc:
        main(["export", str(a), "--format", "xlsx"])
    assert exc.value.code == EXIT_USAGE
    assert "invalid choice: 'xlsx'" in capsys.readouterr().err


def test_bare_import_error_of_an_optional_module_names_the_extra(monkeypatch, capsys, tmp_path):
    """A library path that imports MuJoCo directly still ends in the one-line message."""
    monkeypatch.setitem(sys.modules, "mujoco", None)
    code, _, err = run(capsys, "simulate", "paper_reproduction", "--duration", "0.2", "--set",
                       "plant.engine=mujoco", "--out", tmp_path / "m")
    assert code == EXIT_INPUT
    assert "Traceback" not in err and "pip install 'ftoc[mujoco]'" in err


def test_warmup_compiles_the_shipped_combinations_in_a_pool(capsys):
    """The suite's integer kinds (FTOC_STATIC_KINDS=0) make every shipped scenario one
    combination of the fixed-step loop: one pool process, then the check that it loads."""
    code, out, err = run(capsys, "warmup", "--jobs", "2")
    assert code == EXIT_OK
    assert "kernels compiled and cached" in out and "(1 combinations" in out
    assert err.startswith("1 kind combinations, compiling on 1 processes")
    assert "reproduce BC" in err and "compiled again" not in err


def test_set_on_a_run_folder(short_file, tmp_path, capsys):
    """A run's metrics.json is a scenario too: --set applies to its scenario entry."""
    a = tmp_path / "a"
    assert run(capsys, "simulate", short_file, "--out", a)[0] == 0
    code, out, _ = run(capsys, "simulate", a, "--out", tmp_path / "b", "--set",
                       "controller.observer.gamma=900")
    assert code == 0
    doc = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert doc["scenario"]["controller"]["observer"]["gamma"] == 900.0
    assert doc["metrics"]["provenance"]["command_line"][-1] == "controller.observer.gamma=900"


def test_shipped_tuning_by_name_from_any_folder(tmp_path, capsys, monkeypatch):
    """Tuning files ship in the package and run by name, as studies do."""
    from ftoc.catalog import find_tuning, shipped_tunings
    from ftoc.tuning import TuneError, load_tuning

    assert {"payload", "sample_period", "section_v"} <= set(shipped_tunings())
    code, out, _ = run(capsys, "scenarios")
    assert code == 0 and "tuning (ftoc tune NAME" in out
    assert all(name in out for name in shipped_tunings())
    code, out, _ = run(capsys, "scenarios", "--print", "payload")
    assert code == 0 and out == find_tuning("payload").read_text()
    monkeypatch.chdir(tmp_path)  # no tuning file here
    spec = load_tuning("payload")
    assert spec.name == "payload" and Path(spec.source) == find_tuning("payload")
    with pytest.raises(TuneError, match="no shipped tuning of that name.*payload"):
        load_tuning("paylaod")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["tune", "--help"])
    assert "payload" in capsys.readouterr().out


def test_help_lists_every_option_and_current_summaries(capsys):
    parser = build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args(["reproduce", "--help"])
    out = capsys.readouterr().out
    assert all(opt in out for opt in ("--out", "--svg", "--section", "--scenario"))
    with pytest.raises(SystemExit):
        parser.parse_args(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "Figures 9-10 (Section V)" in out and "tuning files" in out


def test_errors_say_what_is_wrong_in_the_users_terms(tmp_path, capsys, forbid_run):
    """A scenario given to `study run` (or `tune`), a `--duration` shorter than the RMS
    window's start, and a run folder that does not exist."""
    from ftoc.catalog import find_study

    code, _, err = run(capsys, "study", "run", PAPER, "--out", tmp_path / "s")
    assert code == EXIT_INPUT and "this is a scenario file, not a study" in err
    assert "unknown table" not in err and str(PAPER) in err
    code, _, err = run(capsys, "tune", PAPER, "--out", tmp_path / "t")
    assert code == EXIT_INPUT and "this is a scenario file, not a tuning file" in err
    code, _, err = run(capsys, "tune", find_study("quick"), "--out", tmp_path / "t")
    assert code == EXIT_INPUT and "this is a study file, not a tuning file" in err
    code, _, err = run(capsys, "simulate", PAPER, "--out", tmp_path / "r", "--duration",
                       "0.05")
    assert code == EXIT_INPUT and err.count("\n") == 1
    assert "--duration 0.05 s ends the run before its RMS window starts" in err
    assert "sim.rms_window starts at 0.1 s (the default)" in err
    assert "got (0.1, None)" not in err
    code, _, err = run(capsys, "show", tmp_path / "nothere")
    assert code == EXIT_INPUT
    assert err == f"ftoc: error: {tmp_path / 'nothere'}: no such run folder or metrics.json " \
                  f"(ftoc simulate --out DIR writes one)\n"
