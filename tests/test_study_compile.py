"""A study says when its workers compile: a worker announces numba compiling on a Dask event
topic, the progress shows "compiling" and leaves that time out of its ETA (a real one-worker
LocalCluster, a real numba compilation)."""

from __future__ import annotations

import io
import time

import pytest

pytest.importorskip("distributed", reason="the studies extra: pip install -e '.[studies]'")


def _compile_in_worker(delay: float) -> float:
    """Runs in a Dask worker: compile a kernel numba has never seen, announced as the study
    runner announces a point's compiling; return the compile time the watch measured."""
    from numba import njit

    from ftoc._jit import watch_compilation
    from ftoc.studies.execute import _announce_compiling

    ns: dict = {}
    exec("def f(x):\n    return x + 1.0\n", ns)
    start, end = _announce_compiling()
    assert start is not None, "not in a worker"
    with watch_compilation(start, end) as w:
        time.sleep(delay)
        njit(ns["f"])(1.0)
    return w.seconds


def test_a_worker_compiling_shows_in_the_progress_and_not_in_its_eta():
    from ftoc.studies.execute import _listen_for_compiling, _stop_listening, open_client, shutdown
    from ftoc.studies.progress import StudyProgress

    buf = io.StringIO()
    prog = StudyProgress(stream=buf, every=0.0)
    prog({"start": True, "total": 2, "skipped": 0, "done": 0, "failed": 0, "in_flight": 0})
    client, cluster = open_client(workers=1)
    try:
        assert _listen_for_compiling(client, prog)
        seconds = client.submit(_compile_in_worker, 0.0, pure=False).result(timeout=120)
        deadline = time.monotonic() + 20  # the events reach the client on its own loop
        while "compiled in" not in buf.getvalue() and time.monotonic() < deadline:
            time.sleep(0.05)
        _stop_listening(client)
    finally:
        shutdown(client, cluster)
    assert seconds > 0
    lines = buf.getvalue().splitlines()
    starts = [ln for ln in lines if "compiling the simulation kernels, about" in ln]
    ends = [ln for ln in lines if "compiled in" in ln]
    assert len(starts) == 1 and len(ends) == 1, lines
    assert starts[0].startswith("[study] worker tcp://127.0.0.1:")
    assert starts[0].endswith("not in the ETA")
    assert prog.compiling == {} and prog.compile_seconds > 0


def test_eta_rates_the_points_without_the_compile(monkeypatch):
    clock = [1000.0]
    monkeypatch.setattr("time.monotonic", lambda: clock[0])
    from ftoc.studies.progress import StudyProgress

    buf = io.StringIO()
    p = StudyProgress(stream=buf, every=0.0)
    p({"start": True, "total": 11, "skipped": 1, "done": 0, "failed": 0, "in_flight": 0})
    p.compile_event({"worker": "w1", "state": "start"})
    clock[0] += 30.0  # 30 s of compiling on w1, of which 20 s also on w2
    p.compile_event({"worker": "w2", "state": "start"})
    assert "compiling on 2 workers" in p.line()
    clock[0] += 20.0
    p.compile_event({"worker": "w1", "state": "end", "seconds": 50.0})
    p.compile_event({"worker": "w2", "state": "end", "seconds": 20.0})
    clock[0] += 10.0  # then 10 s running: 2 points done
    p({"done": 2, "failed": 0, "in_flight": 2})
    assert p.run_seconds() == pytest.approx(10.0)
    assert p.eta() == pytest.approx(10.0 / 2 * 8)  # 8 to go at 5 s a point, not 30 s
    last = buf.getvalue().splitlines()[-1]
    assert last.startswith("[study] 2/10 done") and last.endswith("60 s elapsed, ETA 40 s")
    assert "compiling on" not in last


def test_study_kinds_one_loop_per_kind_without_compiling(monkeypatch):
    """The loops a study compiles, found from the cells' loop models: with the default
    per-kind loops, one per controller and timing; with integer kinds (the suite's), one."""
    from ftoc._jit import watch_compilation
    from ftoc.studies import study_from_dict
    from ftoc.studies.execute import study_kinds

    spec = study_from_dict({
        "study": {"base": "paper_reproduction"},
        "set": {"sim.duration": 0.01, "sim.rms_window": [0.0, None]},
        "grid": {"controller.type": ["bc", "proposed"],
                 "timing": [{"label": "continuous", "sim.timing": "continuous"},
                            {"label": "0.1 ms", "sim.timing": "sampled",
                             "sim.sample_period": 1e-4},
                            {"label": "0.2 ms", "sim.timing": "sampled",
                             "sim.sample_period": 2e-4}]},
        "random": {"samples": 2, "seed": 1,
                   "plant.robot.payload": {"dist": "uniform", "low": 0.0, "high": 1.0}}})
    with watch_compilation() as w:
        monkeypatch.setenv("FTOC_STATIC_KINDS", "1")
        tagged = study_kinds(spec)
        monkeypatch.setenv("FTOC_STATIC_KINDS", "0")
        shared = study_kinds(spec)
    assert w.compiled == []  # nothing compiled to find them
    assert len(tagged) == 4  # bc and proposed, continuous and sampled (two periods: one loop)
    assert len(shared) == 1
    docs = list(tagged.values())
    assert {d["controller"]["type"] for d in docs} == {"bc", "proposed"}
    assert {d["sim"]["timing"] for d in docs} == {"continuous", "sampled"}
    assert all(d["sim"]["duration"] == 10 * d["sim"]["dt"] for d in docs)
