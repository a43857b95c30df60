"""Tuning: the optimum found is no worse than a grid over the same interval."""

import json

import numpy as np
import pytest

from ftoc import SimConfig
from ftoc._files import json_safe
from ftoc.paper import reproduction_scenario
from ftoc.studies.points import set_key
from ftoc.tuning import _run_point, tune


@pytest.fixture(scope="module")
def noisy():
    # noise read in rad: a real trade-off for the NESO bandwidth
    return reproduction_scenario("Proposed", noise_unit="rad",
                                 sim=SimConfig(duration=3.0, dt=1e-4, log_every=100))


def test_tune_beats_grid(noisy):
    res = tune(noisy, {"controller.observer.gamma": (50.0, 3000.0)})
    assert 50.0 <= res.point["controller.observer.gamma"] <= 3000.0
    base = json.loads(json.dumps(json_safe(noisy.to_dict())))
    grid = [_run_point(set_key(base, "controller.observer.gamma", float(g)))
            for g in np.geomspace(50.0, 3000.0, 7)]
    best_grid = min(max(m["rms"]) for m in grid)
    assert res.value <= best_grid * 1.02
    assert res.value == max(res.metrics["rms"])
    assert res.evaluations == len(res.history) <= 45


def test_tune_two_parameters(noisy):
    res = tune(noisy, {"controller.observer.gamma": (100.0, 2000.0),
                       "controller.K21": (20.0, 120.0)}, objective="sum_rms", maxiter=3)
    assert set(res.point) == {"controller.observer.gamma", "controller.K21"}
    assert res.value == pytest.approx(sum(res.metrics["rms"]))


def test_tune_refuses_bad_input_and_reports_infeasible(noisy, monkeypatch):
    with pytest.raises(ValueError, match="0 < low < high"):
        tune(noisy, {"controller.observer.gamma": (0.0, 10.0)})
    with pytest.raises(ValueError, match="unknown key"):
        tune(noisy, {"controller.obs.gamma": (1.0, 10.0)})
    with pytest.raises(ValueError, match="objective"):
        tune(noisy, {"controller.observer.gamma": (1.0, 10.0)}, objective="mean")
    import ftoc.tuning as tuning

    outside = {"status": "ok", "rms": [1.0, 1.0, 1.0], "violation_time": [0.0, 0.3, 0.0]}
    monkeypatch.setattr(tuning, "_run_point", lambda doc: outside)
    with pytest.raises(ValueError, match="no feasible point"):
        tune(noisy, {"controller.observer.gamma": (100.0, 1000.0)}, maxiter=5)
