"""The shipped tuning example's claim (docs/design-tuning.md), checked on its 50 samples:
scenarios/tuned_payload.toml (the tuned gains) keeps every sample of tuning/payload.toml's
uncertainty set inside its bounds for the whole 30 s run; the base design does not.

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


def _inside(spec_doc, base_doc, out):
    spec = study_from_dict(spec_doc, base_doc=base_doc)
    run_study(spec, out, workers=2)
    with open_store(out) as store:
        (g,) = summarise(store)
    return g.inside, g.n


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
