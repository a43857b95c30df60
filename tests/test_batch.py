"""Batch sweeps: each grid point equals the direct run; bad points are refused up front."""

import csv
import json

import numpy as np
import pytest

from ftoc import SimConfig, simulate
from ftoc.batch import grid, set_key, sweep
from ftoc.cli import main
from ftoc.paper import paper_scenario


def _short(name="Proposed"):
    return paper_scenario(name, sim=SimConfig(duration=0.5, dt=1e-4, log_every=50))


def test_set_key_and_grid():
    d = {"a": {"b": 1}, "c": 2}
    assert set_key(d, "a.b", 5) == {"a": {"b": 5}, "c": 2} and d["a"]["b"] == 1
    with pytest.raises(ValueError, match="unknown key 'x'"):
        set_key(d, "x.y", 1)
    assert grid({"p": [1, 2], "q": ["u", "v"]}) == [
        {"p": 1, "q": "u"}, {"p": 1, "q": "v"}, {"p": 2, "q": "u"}, {"p": 2, "q": "v"}]
    with pytest.raises(ValueError, match="non-empty list"):
        grid({"p": []})


@pytest.mark.parametrize("workers", [1, 2])
def test_sweep_points_equal_direct_runs(workers, tmp_path):
    sc = _short()
    gammas = [200.0, 800.0]
    table = sweep(sc, {"controller.observer.gamma": gammas, "plant.robot.payload": [0.0, 0.3]},
                  workers=workers)
    assert len(table.metrics) == 4
    from dataclasses import replace

    from ftoc.robots import Arm3

    for point, m in zip(table.points, table.metrics, strict=True):
        direct = sc.with_(
            controller=replace(sc.controller, observer=replace(
                sc.controller.observer, gamma=point["controller.observer.gamma"])),
            plant=replace(sc.plant, robot=Arm3(payload=point["plant.robot.payload"])))
        np.testing.assert_allclose(m["rms"], simulate(direct).metrics["rms"], rtol=1e-12)
    table.save(tmp_path)
    rows = list(csv.DictReader((tmp_path / "sweep.csv").open()))
    assert len(rows) == 4 and "rms_3" in rows[0]
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["params"] == ["controller.observer.gamma", "plant.robot.payload"]


def test_sweep_refuses_bad_points_before_running(monkeypatch):
    import ftoc.batch as batch

    monkeypatch.setattr(batch, "_run_point", lambda doc: pytest.fail("ran a point"))
    with pytest.raises(ValueError, match="gamma"):
        sweep(_short(), {"controller.observer.gamma": [100.0, -1.0]})
    with pytest.raises(ValueError, match="unknown key"):
        sweep(_short(), {"controller.obsrver.gamma": [100.0]})


def test_sweep_records_diverging_points():
    sc = paper_scenario("BC", sim=SimConfig(duration=0.05, dt=1e-4, timing="sampled",
                                            sample_period=1e-4, rms_window=(0.0, None)))
    table = sweep(sc, {"sim.sample_period": [1e-4, 5e-3], "plant.saturation": ["inf"]})
    status = [m["status"] for m in table.metrics]
    assert status[0] == "ok" and status[1] != "ok"


def test_cli_sweep(tmp_path, capsys):
    sc_file = tmp_path / "sc.json"
    sc_file.write_text(json.dumps({"metrics": {}, "scenario": _short("FBCST").to_dict()}))
    code = main(["sweep", str(sc_file), "--set", "controller.K21=[30.0, 60.0]",
                 "--out", str(tmp_path / "out")])
    assert code == 0
    assert "controller.K21=30.0" in capsys.readouterr().out
    assert (tmp_path / "out" / "sweep.csv").is_file()
    assert main(["sweep", str(sc_file), "--set", "controller.K21=30", "--out",
                 str(tmp_path / "o2")]) == 2
