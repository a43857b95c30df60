"""The shipped payload designs' claims (docs/design-tuning.md), checked on tuning/payload.toml's
50 samples: scenarios/tuned_payload.toml holds all 50 with an implementable command under
the default limits, and jumps by over 800 N.m in one sample on every one;
scenarios/tuned_payload_chattering.toml (the gains tuned before the implementability
constraints) keeps every sample inside its bounds
for the whole 30 s run and chatters on every one; the base design does not hold them all.

Slow: 150 runs of 30 s (about 5-9 min on 2 workers).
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
def test_chattering_design_holds_every_sample_and_the_base_does_not(tmp_path):
    tune = load_tuning(ROOT / "tuning" / "payload.toml")
    study = tune.study.to_dict()
    doc, tuned = _design_doc("tuned_payload_chattering")
    assert tuned.sim.timing == "sampled" and tuned.sim.sample_period == pytest.approx(1e-4)
    assert tuned.plant.robot.payload == pytest.approx(1.0)
    # the design on the same samples: its own controller, the study's draws
    g = _groups(doc, tuned.to_dict(), tmp_path / "chatter")
    assert (g.inside, g.implementable, g.n) == (50, 0, 50)
    inside, n = _inside(doc | {"set": study.get("set", {})}, study["base_scenario"],
                        tmp_path / "base")
    assert n == 50 and inside < 50


@pytest.mark.slow
def test_shipped_payload_design_holds_every_sample_and_is_implementable(tmp_path):
    doc, sc = _design_doc("tuned_payload")
    assert sc.sim.timing == "sampled" and sc.plant.robot.payload == pytest.approx(1.0)
    g = _groups(doc, sc.to_dict(), tmp_path / "impl")
    assert (g.inside, g.implementable, g.n) == (50, 50, 50)
    du = [max(r["metrics"]["command_change_rms"]) for r in g.rows]
    assert max(du) < 20.0  # N.m per sample, every sample (measured: 15.1 to 18.0)
    assert max(max(r["metrics"]["saturation_after_startup"]) for r in g.rows) == 0.0
    # its spikes (docs/design-tuning.md, "Spikes"): the largest change in one sample after
    # the start-up is far above 100 N.m on every sample (measured: 845 to 849 N.m)
    big = [max(r["metrics"]["command_change_max"]) for r in g.rows]
    assert min(big) > 800.0 and max(big) < 900.0
