"""``sim.stop_on = "violation"`` and ``sim.integrator = "auto"``: the cheaper runs of
docs/studies.md ("stop_on") and docs/integrators.md ("auto").

Oracles: the stopped run against the same run to its end (same verdict; the stop at the
first step whose logged error, at log_every = 1, is outside the logged bounds); ``auto``
against its documented rule and against a fine RK4 (dt = 1e-5).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ftoc import SimConfig, simulate
from ftoc.cli.common import format_metrics
from ftoc.config import resolve_integrator
from ftoc.errors import ScenarioError
from ftoc.paper import reproduction_scenario
from ftoc.result import TRUNCATED_NAN
from ftoc.scenario import scenario_from_dict
from ftoc.studies import StudyError, study_from_dict
from ftoc.studies.points import set_key

#: an exponential funnel's rate (1/s): 0.4 is the paper's (BC stays inside on 0.5 s), 20
#: narrows the funnel below BC's error before 0.5 s (outside)
RATES = (0.4, 20.0)


def _doc(rate: float, **sim) -> dict:
    sc = reproduction_scenario("BC", sim=SimConfig(duration=0.5, log_every=1,
                                                   rms_window=(0.0, None), **sim))
    d = sc.to_dict()
    for side in ("upper", "lower"):
        d = set_key(d, f"funnel.{side}.rate", rate)
        d = set_key(d, f"funnel.{side}.rho_inf", 1e-3)
    return d


def _first_outside(res) -> float:
    """The first logged time with a joint error on or outside its bounds (log_every = 1)."""
    s = res.signals
    out = np.any((s["e"] <= s["el"]) | (s["e"] >= s["eu"]), axis=1)
    return float(s["t"][np.argmax(out)]) if out.any() else math.nan


@pytest.mark.parametrize("sim", [{}, {"integrator": "rodas4", "rtol": 1e-4, "atol": 1e-6},
                                 {"timing": "sampled", "sample_period": 2e-4}],
                         ids=["rk4", "rodas4", "sampled"])
def test_stop_on_keeps_the_verdict_and_marks_only_stopped_runs(sim):
    seen = set()
    for rate in RATES:
        d = _doc(rate, **sim)
        full = simulate(scenario_from_dict(d), raise_on_failure=False)
        stop = simulate(scenario_from_dict(set_key(d, "sim.stop_on", "violation")),
                        raise_on_failure=False)
        fm, sm = full.metrics, stop.metrics
        assert fm["status_code"] == sm["status_code"] == 0
        assert sm["constraint"] == fm["constraint"]  # the verdict of the whole run
        seen.add(fm["constraint"])
        assert fm["truncated"] is False
        if fm["constraint"] == "inside":  # never stopped: the whole run, bit for bit
            assert sm["truncated"] is False and "stopped_on" not in sm
            for k in ("rms", "max_error_over_bound", "peak_u", "command_change_rms"):
                assert sm[k] == fm[k], k
            assert sm["end_time"] == fm["end_time"] == 0.5
            continue
        assert sm["truncated"] is True and sm["stopped_on"] == "violation"
        assert f"truncated: stopped at t = {sm['end_time']:.4g} s" in format_metrics(sm)
        assert sm["end_time"] < 0.4  # well before the end
        assert max(sm["violation_time"]) > 0 and max(sm["max_error_over_bound"]) >= 1.0
        for k in ("max_abs_error", "violation_time", "max_error_over_bound", "peak_u"):
            assert all(a <= b for a, b in zip(sm[k], fm[k], strict=True)), k  # lower bounds
        for k in TRUNCATED_NAN:
            if k in sm:
                assert all(math.isnan(x) for x in np.atleast_1d(sm[k])), k
        t_first = _first_outside(full)
        if sim.get("integrator") == "rodas4":  # after the accepted step holding it
            assert t_first <= sm["end_time"] <= t_first + 0.01
        else:  # at the step itself (rk4: the error at t_k is checked at t_k)
            assert sm["end_time"] == pytest.approx(t_first, abs=1e-12)
            assert sm["steps"] == round(t_first / 1e-4)
            assert stop.signals["t"][-1] == pytest.approx(t_first, abs=1e-12)
    assert seen == {"inside", "violated"}


def test_bad_stop_on_and_auto_values_are_named():
    for make in (lambda: scenario_from_dict(set_key(_doc(0.4), "sim.stop_on", "sometimes")),
                 lambda: SimConfig(stop_on="sometimes").validate()):
        with pytest.raises(ScenarioError, match=r"sim\.stop_on must be 'end' or 'violation', "
                                                r"got 'sometimes'") as err:
            make()
        assert err.value.key == "sim.stop_on"
    with pytest.raises(ScenarioError, match=r"sim\.integrator must be"):
        scenario_from_dict(set_key(_doc(0.4), "sim.integrator", "fastest"))
    study = {"study": {"base": "paper_reproduction", "stop_on": "sometimes"},
             "set": {"sim.duration": 0.5}}
    with pytest.raises(StudyError, match=r"study\.stop_on must be 'end' or 'violation', "
                                         r"got 'sometimes'"):
        study_from_dict(study)
    spec = study_from_dict({**study, "study": {**study["study"], "stop_on": "violation"}})
    assert spec.stop_on == "violation" and spec.to_dict()["study"]["stop_on"] == "violation"
    # the default leaves the study's fingerprint as it was before the key existed
    plain = study_from_dict({**study, "study": {"base": "paper_reproduction"}})
    assert "stop_on" not in plain.to_dict()["study"]
    assert plain.fingerprint() != spec.fingerprint()


def test_stop_on_with_mujoco_is_refused():
    pytest.importorskip("mujoco")
    d = set_key(set_key(_doc(0.4), "sim.stop_on", "violation"), "plant.engine", "mujoco")
    with pytest.raises(ScenarioError, match=r"sim\.stop_on = 'violation' cannot run with "
                                            r"plant\.engine = 'mujoco'"):
        simulate(scenario_from_dict(d))


def _sc(controller, **sim):
    return reproduction_scenario(controller, sim=SimConfig(duration=0.5, **sim))


@pytest.mark.parametrize("controller, sim, expected", [
    ("BC", {}, "rodas4"),  # the default rtol, 1e-6
    ("BC", {"rtol": 1e-7}, "rk4"),  # tighter than measured
    ("BC", {"rtol": 1e-4, "atol": 1e-6}, "rodas4"),
    ("PPC", {}, "rk4"),
    ("PPC", {"rtol": 1e-5}, "rodas4"),
    ("FBCST", {"rtol": 1e-5}, "rk4"),
    ("FBCST", {"rtol": 1e-4}, "rodas4"),
    ("Proposed", {"rtol": 1e-4}, "rk4"),
    ("Proposed", {"rtol": 1e-3}, "rodas4"),
    ("BC", {"timing": "sampled", "sample_period": 1e-4}, "rk4"),
])
def test_auto_follows_its_documented_rule(controller, sim, expected):
    sc = _sc(controller, integrator="auto", **sim)
    assert resolve_integrator(sc) == expected
    assert resolve_integrator(dataclasses.replace(sc, sim=dataclasses.replace(
        sc.sim, integrator="dopri5"))) == "dopri5"  # a named integrator is kept
    # the MuJoCo engine integrates with its own RK4
    mj = sc.with_(plant=dataclasses.replace(sc.plant, engine="mujoco"))
    assert resolve_integrator(mj) == "rk4"


def test_auto_runs_its_choice_says_so_and_meets_a_fine_rk4():
    sc = _sc("BC", integrator="auto", rtol=1e-4, atol=1e-6, rms_window=(0.0, None))
    res = simulate(sc)
    m = res.metrics
    assert m["integrator"] == "rodas4" and m["integrator_requested"] == "auto"
    assert "rodas4 (sim.integrator = 'auto') steps" in format_metrics(m)  # ftoc show
    named = simulate(sc.with_(sim=dataclasses.replace(sc.sim, integrator="rodas4")))
    assert named.metrics["rms"] == m["rms"]  # the same run as naming rodas4
    assert "integrator_requested" not in named.metrics
    ref = simulate(sc.with_(sim=dataclasses.replace(sc.sim, integrator="rk4", dt=1e-5,
                                                    log_every=100)))
    rel = np.abs(np.array(m["rms"]) / np.array(ref.metrics["rms"]) - 1)
    assert rel.max() < 1e-3, rel  # docs/integrators.md: rtol 1e-4 keeps the RMS within 1e-4
    q, qref = np.asarray(res.signals["q"]), np.asarray(ref.signals["q"])
    assert np.max(np.abs(q - qref)) < 1e-5
    # sampled timing: auto is rk4, the same run as naming it
    sd = _sc("BC", integrator="auto", timing="sampled", sample_period=2e-4)
    a = simulate(sd).metrics
    b = simulate(sd.with_(sim=dataclasses.replace(sd.sim, integrator="rk4"))).metrics
    assert a["integrator"] == "rk4" and a["integrator_requested"] == "auto"
    assert a["rms"] == b["rms"]
