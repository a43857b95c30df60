"""The Panda scenario (scenarios/panda.toml): the claims recorded in docs/panda.md."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from ftoc import simulate  # noqa: E402
from ftoc.scenario import controller_for, load_scenario  # noqa: E402

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "panda.toml"


@pytest.fixture(scope="module")
def base():
    return load_scenario(SCENARIO)


def _runs(sc):
    return {name: simulate(sc.with_(controller=controller_for(name, sc.controller, n=7)))
            for name in ("bc", "fbcst", "proposed")}


def test_panda_loads_as_seven_joint_urdf(base):
    assert base.robot.n == 7
    assert base.plant.robot.payload == 1.0 and base.robot.payload == 0.0
    assert base.robot.joint_names[0] == "panda_joint1"


def test_panda_noise_free_ranking_and_bounds(base):
    quiet = base.with_(plant=replace(base.plant, noise=replace(base.plant.noise, power=0.0)))
    runs = _runs(quiet)
    rms = {k: np.array(v.metrics["rms"]) for k, v in runs.items()}
    assert np.all(rms["proposed"] < rms["fbcst"])
    assert np.all(rms["fbcst"] < rms["bc"])
    for name in ("fbcst", "proposed"):
        assert max(runs[name].metrics["violation_time"]) == 0.0
    assert runs["bc"].metrics["violation_time"][3] > 10.0  # joint 4 leaves its bounds


def test_panda_with_noise_inside_bounds_and_floor(base):
    runs = _runs(base)
    for name in ("fbcst", "proposed"):
        assert max(runs[name].metrics["violation_time"]) == 0.0
    pr = np.array(runs["proposed"].metrics["rms"])
    fb = np.array(runs["fbcst"].metrics["rms"])
    sigma = base.plant.noise.sigma_rad
    # the proposed controller sits at the measurement-noise floor on every joint ...
    assert np.all(pr < 1.2 * sigma)
    # ... and beats FBCST wherever FBCST is above that floor
    above = fb > 1.2 * sigma
    assert above.sum() >= 4 and np.all(pr[above] < fb[above])
