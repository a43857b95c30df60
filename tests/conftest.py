"""Shared fixtures of the foundation tests (robot model, plant, simulator)."""

import dataclasses

import pytest

from ftoc import SimConfig
from ftoc.paper import paper_scenario
from ftoc.plant import MeasurementNoise


@pytest.fixture
def forbid_run(monkeypatch):
    """Fail if the compiled loop starts: input errors must be raised before the run."""
    import ftoc.engines.native as native

    def boom(*args, **kwargs):
        raise AssertionError("the simulation started although its input was invalid")

    monkeypatch.setattr(native, "integrate", boom)


@pytest.fixture
def short_scenario():
    """Factory: the paper's Section IV scenario, shortened (valid unless changed).

    ``short_scenario(controller, duration, dt, **sim_kw)``; the noise is off with a hold of
    ``duration`` so that any step dividing the duration is accepted; the RMS window is the
    whole run unless given.
    """

    def make(controller="BC", duration=0.02, dt=1e-4, **sim_kw):
        sim_kw.setdefault("rms_window", (0.0, None))
        sc = paper_scenario(controller, sim=SimConfig(duration=duration, dt=dt, **sim_kw))
        return sc.with_(plant=dataclasses.replace(sc.plant,
                                                  noise=MeasurementNoise(hold=duration)))

    return make
