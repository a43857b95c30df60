"""The shipped tuning example's claim (docs/design-tuning.md), checked on its 50 samples:
scenarios/tuned_payload.toml (the tuned gains) keeps every sample of tuning/payload.toml's
uncertainty set inside its bounds for the whole 30 s run, and chatters on every one; the base
design does not hold them all; scenarios/tuned_payload_implementable.toml holds 39 of the 50
with an implementable command on each of those 39.

Slow: 100 runs of 30 s (about 3-6 min on 2 workers).
"""

from pathlib import Path

import pytest

from ftoc.scenario import load_scenario
from ftoc.studies.execute import run_study
from ftoc.studies.report import open_store, summarise
from ftoc.studies.study import study_from_dict
from ftoc.tuning import load_tuning

ROOT = Path(__file__).resolve().parents[1]


def _groups(spec_doc, base_doc, out):
    spec = study_from_dict(spec_doc, base_doc=base_doc)
    run_study(spec, out, workers=2)
    with open_store(out) as store:
        (g,) = summarise(store)
    return g


def _inside(spec_doc, base_doc, out):
    g = _groups(spec_doc, base_doc, out)
    return g.inside, g.n


def _design_doc(name):
    """payload.toml's uncertainty set around the shipped scenario ``name``'s own design."""
    tune = load_tuning(ROOT / "tuning" / "payload.toml")
    study = tune.study.to_dict()
    sc = load_scenario(ROOT / "src" / "ftoc" / "scenarios" / f"{name}.toml")
    doc = {k: v for k, v in study.items() if k != "base_scenario"}
    doc["set"] = {k: v for k, v in doc.get("set", {}).items() if not k.startswith("controller")}
    return doc, sc


@pytest.mark.slow
def test_tuned_payload_holds_every_sample_and_the_base_does_not(tmp_path):
    tune = load_tuning(ROOT / "tuning" / "payload.toml")
    study = tune.study.to_dict()
    tuned = load_scenario(ROOT / "src" / "ftoc" / "scenarios" / "tuned_payload.toml")
    assert tuned.sim.timing == "sampled" and tuned.sim.sample_period == pytest.approx(1e-4)
    assert tuned.plant.robot.payload == pytest.approx(1.0)
    # the tuned design on the same samples: its own controller, the study's draws
    doc = {k: v for k, v in study.items() if k != "base_scenario"}
    doc["set"] = {k: v for k, v in doc.get("set", {}).items() if not k.startswith("controller")}
    inside, n = _inside(doc, tuned.to_dict(), tmp_path / "tuned")
    assert (inside, n) == (50, 50)
    inside, n = _inside(doc | {"set": study.get("set", {})}, study["base_scenario"],
                        tmp_path / "base")
    assert n == 50 and inside < 50


@pytest.mark.slow
def test_implementable_trade_off_on_the_payload_samples(tmp_path):
    doc, sc = _design_doc("tuned_payload_implementable")
    assert sc.sim.timing == "sampled" and sc.plant.robot.payload == pytest.approx(1.0)
    g = _groups(doc, sc.to_dict(), tmp_path / "impl")
    assert (g.inside, g.implementable, g.n) == (39, 39, 50)
    worst = max(max(r["metrics"]["command_change_rms"]) for r in g.rows
                if max(r["metrics"]["violation_time"]) == 0.0)
    assert worst < 2.0  # N.m per sample on the samples it holds (measured: 1.22)
    doc, sc = _design_doc("tuned_payload")
    g = _groups(doc, sc.to_dict(), tmp_path / "chatter")
    assert (g.inside, g.implementable) == (50, 0)
