"""The hand-written C floor of benchmarks/bench_c_floor.py against ftoc's loop, bit for bit.

The benchmark's ratio of ftoc's time per step to the C's means something only while the
C computes what ftoc computes: both run the same short Section IV run (the force moved to
0.1 s so that the loaded path is crossed), compiled by the real gcc, and their final states
and error statistics must be identical to the last bit.
"""

from __future__ import annotations

import ctypes
import importlib.util
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ftoc.config import SimConfig
from ftoc.paper import paper_scenario
from ftoc.plant import ForceProfile

BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_c_floor.py"

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    spec = importlib.util.spec_from_file_location("bench_c_floor", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    lib = ctypes.CDLL(str(mod.build(tmp_path_factory.mktemp("c_floor"))))
    return mod, lib


@pytest.mark.parametrize("controller", ["BC", "Proposed"])
def test_c_floor_is_ftoc_to_the_bit(bench, controller):
    mod, lib = bench
    sc = paper_scenario(controller, sim=SimConfig(duration=0.3, dt=1e-4))
    sc = sc.with_(plant=replace(sc.plant, force=ForceProfile.step((0.0, 0.0, 100.0),
                                                                   start=0.1)))
    case = mod.Case(controller, lib, sc)
    pairs = mod.compare(case)
    for label, a, b in pairs:
        assert np.array_equal(a, b), (label, a, b)
    assert pairs[5][1][0] > 2000  # the RMS window (0.1 s to the end) was crossed
    assert np.all(pairs[2][1] == 0)  # inside the bounds: the statistics are not trivial
    # and a changed C input does change the output (the comparison can fail)
    case.X0[0] += 1e-9
    assert not np.array_equal(mod.compare(case)[0][2], pairs[0][2])
