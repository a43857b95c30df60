"""The ``ftoc`` command line: simulate, show, reproduce, overrides and error exits."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
import types
from pathlib import Path

import pytest

from ftoc.cli import EXIT_INPUT, EXIT_SIMULATION, EXIT_USAGE, format_metrics, main
from ftoc.scenario import load_scenario, scenario_to_toml

PAPER_TOML = Path(__file__).resolve().parents[1] / "scenarios" / "paper_sim.toml"


@pytest.fixture
def short_toml(tmp_path):
    """The shipped Section IV file, shortened to 0.5 s (a file of its own)."""
    text = PAPER_TOML.read_text().replace("duration = 30.0", "duration = 0.5")
    p = tmp_path / "short.toml"
    p.write_text(text)
    return p


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    # a cold numba cache adds the first run's notice (tests/test_cli_compile.py): not a message
    err = "".join(line for line in err.splitlines(keepends=True)
                  if not line.startswith("compiling the simulation kernels"))
    return code, out, err


def metrics_of(folder: Path) -> dict:
    return json.loads((folder / "metrics.json").read_text())


def test_simulate_writes_files_and_prints_table(short_toml, tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, err = run(capsys, "simulate", short_toml, "--out", out, "--plot")
    assert code == 0, err
    for name in ("metrics.json", "signals.npz", "plot.png"):
        assert (out / name).is_file()
    doc = metrics_of(out)
    assert doc["metrics"]["controller"] == "Proposed" and doc["metrics"]["status"] == "ok"
    assert doc["scenario"]["sim"]["duration"] == 0.5
    for label in ("rms (rad)", "rms (deg)", "max |e| (rad)", "violation time (s)",
                  "peak |u| (N.m)", "saturated fraction", "joint 3"):
        assert label in stdout
    assert f"{doc['metrics']['rms'][0]:.3e}" in stdout
    assert "saved to" in stdout


def test_simulate_repeats_from_metrics_json(short_toml, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert run(capsys, "simulate", short_toml, "--out", a, "--duration", 0.2)[0] == 0
    assert run(capsys, "simulate", a / "metrics.json", "--out", b)[0] == 0
    ma, mb = metrics_of(a), metrics_of(b)
    assert ma["scenario"] == mb["scenario"]
    assert ma["metrics"]["rms"] == mb["metrics"]["rms"]


def test_controller_override_uses_paper_defaults(short_toml, tmp_path, capsys):
    text = short_toml.read_text().replace("K21 = 60.0", "K21 = 70.0")
    short_toml.write_text(text)
    code, _, err = run(capsys, "simulate", short_toml, "--out", tmp_path / "bc",
                       "--controller", "bc", "--duration", 0.2)
    assert code == 0, err
    ctrl = metrics_of(tmp_path / "bc")["scenario"]["controller"]
    assert ctrl == {"type": "bc", "K1": [45.0, 75.0, 60.0], "K2": 75.0}
    assert "paper's parameters" in err
    # FBCST shares its gains with the proposed controller: they are kept
    code, _, err = run(capsys, "simulate", short_toml, "--out", tmp_path / "fb",
                       "--controller", "FBCST", "--duration", 0.2)
    assert code == 0, err
    ctrl = metrics_of(tmp_path / "fb")["scenario"]["controller"]
    assert ctrl["type"] == "fbcst" and ctrl["K21"] == 70.0 and "observer" not in ctrl
    # every registered law is a choice, PPC (not in the paper) included
    code, _, err = run(capsys, "simulate", short_toml, "--out", tmp_path / "ppc",
                       "--controller", "ppc", "--duration", 0.2)
    assert code == 0, err
    assert metrics_of(tmp_path / "ppc")["scenario"]["controller"]["type"] == "ppc"


def test_timing_overrides(short_toml, tmp_path, capsys):
    code, _, err = run(capsys, "simulate", short_toml, "--out", tmp_path / "s",
                       "--sample-period", 1e-4, "--duration", 0.2)
    assert code == 0, err
    sim = metrics_of(tmp_path / "s")["scenario"]["sim"]
    assert sim["timing"] == "sampled" and sim["sample_period"] == 1e-4
    assert sim["duration"] == 0.2
    code, _, err = run(capsys, "simulate", tmp_path / "s", "--out", tmp_path / "c",
                       "--timing", "continuous")
    assert code == 0, err
    sim = metrics_of(tmp_path / "c")["scenario"]["sim"]
    assert sim["timing"] == "continuous" and sim["sample_period"] is None


@pytest.mark.parametrize("extra, match", [
    (["--timing", "sampled"], "needs --sample-period"),
    (["--timing", "continuous", "--sample-period", "1e-3"], "only used with --timing sampled"),
])
def test_timing_usage_errors(short_toml, tmp_path, capsys, extra, match):
    code, out, err = run(capsys, "simulate", short_toml, "--out", tmp_path / "x", *extra)
    assert code == EXIT_USAGE and match in err and not (tmp_path / "x").exists()


def test_bad_scenario_exits_with_one_line(short_toml, tmp_path, capsys):
    short_toml.write_text(short_toml.read_text().replace("[plant.friction]",
                                                         "[plant.frictoin]"))
    code, out, err = run(capsys, "simulate", short_toml, "--out", tmp_path / "x")
    assert code == EXIT_INPUT
    assert err.count("\n") == 1 and err.startswith("ftoc: error: ")
    assert "unknown key 'plant.frictoin'" in err and str(short_toml) in err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("edit, match", [
    (("rho0 = 0.805", "rho0 = -0.8"), "funnel.upper.rho0 must be > 0"),
    (("dt = 1e-4", 'dt = "small"'), "sim.dt must be a number"),
    (("duration = 0.5", "duration = 0.05"), "sim.rms_window must satisfy"),
    (("q0 = [0.0, 22.9, 28.6]", "q0 = [0.0, 100.0, 28.6]"), "initial error of joint 2"),
])
def test_bad_values_exit_1(short_toml, tmp_path, capsys, edit, match):
    short_toml.write_text(short_toml.read_text().replace(*edit))
    code, out, err = run(capsys, "simulate", short_toml, "--out", tmp_path / "x")
    assert code == EXIT_INPUT and match in err and err.count("\n") == 1


def test_missing_file_exits_1(tmp_path, capsys):
    code, _, err = run(capsys, "simulate", tmp_path / "none.toml", "--out", tmp_path / "x")
    assert code == EXIT_INPUT and "none.toml" in err and err.count("\n") == 1


def test_simulation_error_exits_3_and_keeps_partial_result(tmp_path, capsys):
    text = (PAPER_TOML.read_text()
            .replace('type = "proposed"', 'type = "bc"\nK1 = 1e4\nK2 = 1e5')
            .replace("saturation = 2000.0", 'saturation = inf')
            .replace("dt = 1e-4", "dt = 1e-2").replace("duration = 30.0", "duration = 1.0"))
    doc = tomllib.loads(text)
    for key in ("K10", "K11", "K20", "K21", "beta", "z_reg", "guard", "alpha_dot",
                "observer"):
        doc["controller"].pop(key)
    doc["sim"]["log_every"] = 1
    p = tmp_path / "unstable.toml"
    p.write_text(scenario_to_toml(doc))
    code, out, err = run(capsys, "simulate", p, "--out", tmp_path / "x")
    assert code == EXIT_SIMULATION
    assert "simulation stopped" in err and err.count("\n") == 1
    assert metrics_of(tmp_path / "x")["metrics"]["status"] != "ok"


def test_show(short_toml, tmp_path, capsys):
    out = tmp_path / "run"
    _, printed, _ = run(capsys, "simulate", short_toml, "--out", out, "--duration", 0.2)
    code, shown, _ = run(capsys, "show", out / "metrics.json")
    assert code == 0
    assert shown.strip() == printed.replace(f"saved to {out}", "").strip()
    assert run(capsys, "show", out)[2] == ""  # a run folder works too
    code, toml_text, _ = run(capsys, "show", out, "--scenario")
    assert code == 0
    again = tmp_path / "again.toml"
    again.write_text(toml_text)
    assert load_scenario(again).to_dict() == metrics_of(out)["scenario"]


def test_show_errors(tmp_path, capsys):
    bad = tmp_path / "m.json"
    bad.write_text(json.dumps({"rms": [1.0]}))
    code, _, err = run(capsys, "show", bad)
    assert code == EXIT_INPUT and "not a run's metrics.json" in err
    bad.write_text("{")
    assert run(capsys, "show", bad)[0] == EXIT_INPUT
    assert run(capsys, "show", tmp_path / "none.json")[0] == EXIT_INPUT


def test_format_metrics_handles_strings_and_failures():
    m = {"controller": "BC", "status": "the state became non-finite", "rms": ["nan", 1e-3],
         "rms_deg": ["nan", 0.0573], "failure": {"time": 0.5, "step": 50}}
    text = format_metrics(m)
    assert "nan" in text and "FAILED at t = 0.5 s" in text and "joint 2" in text


def test_reproduce_calls_the_module(monkeypatch, tmp_path, capsys):
    calls = []
    fake = types.ModuleType("ftoc.reproduce")

    def fake_main(out_dir, argv=None):
        calls.append((out_dir, argv))
        return {"ok": True}

    fake.main = fake_main
    monkeypatch.setitem(sys.modules, "ftoc.reproduce", fake)
    assert run(capsys, "reproduce", "--out", tmp_path / "r")[0] == 0
    assert run(capsys, "reproduce", "--out", tmp_path / "r", "--quick")[0] == 0
    assert calls == [(tmp_path / "r", None), (tmp_path / "r", ["--quick"])]


def test_reproduce_without_the_module(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ftoc.reproduce", None)
    code, _, err = run(capsys, "reproduce", "--out", tmp_path / "r")
    assert code == EXIT_INPUT and "ftoc.reproduce is missing" in err


def test_usage_error_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "x.toml", "--out", "d", "--controller", "pid"])
    assert exc.value.code == EXIT_USAGE
    err = capsys.readouterr().err
    assert "unknown controller 'pid'" in err and "bc, fbcst, proposed, ppc" in err
    with pytest.raises(SystemExit) as exc:
        main([])
    assert exc.value.code == EXIT_USAGE


def test_console_entry_point_no_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[sim]\ndtt = 1\n")
    proc = subprocess.run([sys.executable, "-m", "ftoc.cli", "simulate", str(bad), "--out",
                           str(tmp_path / "x")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == EXIT_INPUT
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().endswith("unknown key 'sim.dtt' (did you mean 'sim.dt'?)")
