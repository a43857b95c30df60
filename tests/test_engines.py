"""The engine contract: the native loop in chunks is one run, signals reach Python promptly,
engines are picked by name."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from ftoc import SimConfig, simulate
from ftoc.engines import ENGINES, engine, native
from ftoc.loop import prepare
from ftoc.paper import paper_scenario, reproduction_scenario


@pytest.mark.parametrize("name,timing", [("BC", "continuous"), ("Proposed", "continuous"),
                                         ("Proposed", "sampled"), ("FBCST", "sampled")])
def test_chunks_give_the_run_of_one_call_bit_for_bit(name, timing):
    sim = SimConfig(duration=0.5, dt=1e-4, timing=timing,
                    sample_period=2e-4 if timing == "sampled" else None, log_every=7)
    pr = prepare(reproduction_scenario(name, sim=sim))
    runs = []
    for chunk in (pr.nsteps + 1, 1, 37, 1000):
        d, log, stats = native.start(pr)
        while native.advance(pr, d, log, stats, chunk):
            pass
        runs.append((log.copy(), stats.copy(), d.X.copy()))
    for log, stats, X in runs[1:]:
        np.testing.assert_array_equal(log, runs[0][0])
        np.testing.assert_array_equal(stats, runs[0][1])
        np.testing.assert_array_equal(X, runs[0][2])


def test_a_failing_run_stops_in_its_chunk_with_the_same_record():
    sc = paper_scenario("BC", sim=SimConfig(duration=1.0, dt=1e-4, timing="sampled",
                                            sample_period=5e-3))
    import dataclasses
    import math

    sc = sc.with_(plant=dataclasses.replace(sc.plant, saturation=math.inf))
    pr = prepare(sc)
    out = []
    for chunk in (pr.nsteps + 1, 13):
        d, log, stats = native.start(pr)
        while native.advance(pr, d, log, stats, chunk):
            pass
        out.append((stats.copy(), int(d.prog[1])))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    assert out[0][1] == out[1][1]
    res = simulate(sc, raise_on_failure=False)
    assert not res.ok and 0 < res.metrics["failure"]["time"] < 1.0


@pytest.fixture
def python_sigint():
    """Python's own SIGINT handler during the test, the previous disposition after it."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_sigint_reaches_python_within_half_a_second(python_sigint):
    """The compiled loop returns to the interpreter between chunks, so Ctrl-C interrupts a
    long run promptly (issue 11's contract for the command line).

    Python's own SIGINT handler is installed for the test: a process started in the
    background by a non-interactive shell (``make test &``, ``nohup``) inherits SIGINT
    ignored, and Python then keeps it ignored (found so: the run ended with the handler
    SIG_IGN)."""
    sc = reproduction_scenario("Proposed", sim=SimConfig(duration=60.0))
    simulate(paper_scenario("Proposed", sim=SimConfig(duration=0.01, rms_window=(0, None))))
    sent = {}

    def fire():
        sent["t"] = time.perf_counter()
        os.kill(os.getpid(), signal.SIGINT)

    timer = threading.Timer(0.5, fire)
    timer.start()
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        res = simulate(sc)
        raise AssertionError(f"no interrupt: the run ended after {time.perf_counter() - t0:.3f}"
                             f" s, status {res.metrics['status']}, signal sent: {sent}, "
                             f"handler {signal.getsignal(signal.SIGINT)!r}")
    latency = time.perf_counter() - sent["t"]
    timer.join()
    assert latency < 0.5, f"the interrupt took {latency:.3f} s to reach Python"


def test_engine_registry():
    assert set(ENGINES) == {"ftoc", "mujoco"}
    assert engine("ftoc") is native
    with pytest.raises(ValueError, match="plant.engine must be one of"):
        engine("bullet")
