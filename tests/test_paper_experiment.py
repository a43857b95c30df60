"""scenarios/paper_experiment.toml: Section V's conditions, read back and run (ideal actuator)."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ftoc import simulate
from ftoc.actuators import HYD_PARAMS, HydraulicActuator
from ftoc.scenario import load_scenario

FILE = Path(__file__).resolve().parents[1] / "scenarios" / "paper_experiment.toml"
T = np.linspace(0.0, 5.0, 41)


@pytest.fixture(scope="module")
def sc():
    return load_scenario(FILE)


def test_references_are_the_papers(sc):
    d = math.pi / 180
    want = np.stack([25 * np.sin(np.pi * T), -20 * np.cos(np.pi * T) + 30,
                     20 * np.sin(np.pi * T) + 40], axis=1) * d
    got = sc.reference.evaluate(T)[:, 0, :]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)


def test_bounds_initial_state_and_timing_are_the_papers(sc):
    d = math.pi / 180
    ebar = (85 * np.exp(-0.9 * T) + 1.1) * d
    b = sc.funnel.bounds(T, 3)
    np.testing.assert_allclose(b[:, 3, :], np.repeat(ebar[:, None], 3, 1), rtol=1e-14)
    np.testing.assert_allclose(b[:, 0, :], -b[:, 3, :], rtol=0, atol=0)
    np.testing.assert_allclose(sc.q0, np.array([-55.0, -17.0, 3.0]) * d, rtol=1e-15)
    np.testing.assert_array_equal(sc.qd0, np.zeros(3))
    assert sc.sim.timing == "sampled" and sc.sim.sample_period == 1e-3


def test_command_limit_is_ten_volts_of_the_hydraulic_map(sc):
    ktv = HYD_PARAMS.unpack(3, HydraulicActuator().compile(3))["ktv"]
    np.testing.assert_allclose(sc.plant.saturation, 10.0 * ktv, rtol=2e-3)


def test_intended_keys_are_commented_out():
    data = tomllib.loads(FILE.read_text())
    assert "actuator" not in data["plant"] and "encoder" not in data["plant"]
    assert "[plant.actuator]" in FILE.read_text()


def test_runs_one_second_with_the_ideal_actuator(sc):
    one = dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, duration=1.0))
    res = simulate(one)
    m = res.metrics
    assert m["status"] == "ok"
    assert m["controller_evaluations"] == 1001  # 1 ms samples over 1 s
    assert max(m["max_error_over_bound"]) < 1.0  # inside the bounds for the first second
