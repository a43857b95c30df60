"""Shared fixtures of the foundation tests (robot model, plant, simulator) and of the
distributed tests (an external Dask cluster)."""

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

# One compiled loop for every robot and controller kind (ftoc.loop.static_kinds): the suite
# runs every kind, and one generic specialisation compiles in a fraction of the time of one
# per kind on CI's cold cache.  tests/test_kinds.py runs the tagged path against it.
# Inherited by the subprocesses and the Dask workers the tests start.
os.environ.setdefault("FTOC_STATIC_KINDS", "0")
# One process per command (ftoc._fork): the suite already runs on every core (pytest-xdist),
# and a test that spies on a figure sees it drawn in its own process.  tests/test_fork.py
# forks explicitly.
os.environ.setdefault("FTOC_PROCESSES", "1")

import pytest

from ftoc import SimConfig
from ftoc.paper import paper_scenario
from ftoc.plant import MeasurementNoise


@pytest.fixture(autouse=True)
def _signal_state_is_restored(request):
    """Every test leaves the process's SIGINT/SIGTERM/SIGALRM handlers, its interval timer
    and the main thread's signal mask as it found them: a test that leaked (a handler, an
    ignored or blocked SIGINT) would make a later test's interrupt silently not arrive.
    A leak is put right and reported as a warning naming the test."""
    import signal
    import warnings

    sigs = (signal.SIGINT, signal.SIGTERM, signal.SIGALRM)
    handlers = {s: signal.getsignal(s) for s in sigs}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    yield
    leaked = []
    for s, h in handlers.items():
        if signal.getsignal(s) is not h:
            leaked.append(f"{signal.Signals(s).name} handler {signal.getsignal(s)!r}")
            signal.signal(s, h if h is not None else signal.SIG_DFL)
    if signal.getitimer(signal.ITIMER_REAL) != (0.0, 0.0):
        leaked.append("an interval timer")
        signal.setitimer(signal.ITIMER_REAL, 0)
    now = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    if now != mask:
        leaked.append(f"signal mask {sorted(now)}")
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    if leaked:
        warnings.warn(f"{request.node.nodeid} left {', '.join(leaked)} (restored)",
                      stacklevel=1)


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


def _subprocess_env() -> dict:
    """The environment of a process the tests start: this checkout's ``src`` first."""
    src = str(Path(__file__).resolve().parent.parent / "src")
    return {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}


@pytest.fixture
def external_cluster(tmp_path):
    """A ``dask scheduler`` and two ``dask worker`` processes (no nanny) on 127.0.0.1."""
    sf = tmp_path / "scheduler.json"
    dask, env = str(Path(sys.executable).parent / "dask"), _subprocess_env()
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sf)],
                              env=env, start_new_session=True, stderr=subprocess.DEVNULL)]
    t0 = time.monotonic()
    while not sf.exists() and time.monotonic() - t0 < 30:
        time.sleep(0.1)
    for name in ("wa", "wb"):
        procs.append(subprocess.Popen(
            [dask, "worker", "--scheduler-file", str(sf), "--nthreads", "1", "--no-nanny",
             "--host", "127.0.0.1", "--no-dashboard", "--name", name],
            env=env, start_new_session=True, stderr=subprocess.DEVNULL))
    addr = json.loads(sf.read_text())["address"]
    from distributed import Client

    with Client(addr, timeout=30) as c:
        c.wait_for_workers(2, timeout=60)
    yield addr, procs
    for group in (procs[1:], procs[:1]):  # the workers, then the scheduler
        for p in group:
            if p.poll() is None:
                p.terminate()
        for p in group:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
