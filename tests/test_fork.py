"""ftoc._fork.run_shared: a command's independent pieces on every core, the same results as
one process (bit for bit, simulations and figures included), every failure of a child
reported, and nothing left running."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from ftoc._fork import ENV, WorkerError, paused_gc, run_shared, workers


def _pid_task(i):
    return lambda: (i, os.getpid())


def test_results_in_order_and_shared_between_processes():
    tasks = [_pid_task(i) for i in range(5)]
    out = run_shared(tasks, 2)
    assert [i for i, _ in out] == list(range(5))
    here = os.getpid()
    assert [pid == here for _, pid in out] == [True, False, True, False, True]
    assert len({pid for _, pid in out}) == 2
    out3 = run_shared(tasks, 3)
    assert len({pid for _, pid in out3}) == 3
    assert run_shared(tasks, 1) == [(i, here) for i in range(5)]


def _raise():
    raise ValueError("no such joint 7")


def _die():
    os.kill(os.getpid(), signal.SIGKILL)


def test_a_child_error_names_its_cause():
    with pytest.raises(WorkerError, match="no such joint 7"):
        run_shared([lambda: 1, _raise], 2)
    with pytest.raises(WorkerError, match="killed by signal SIGKILL"):
        run_shared([lambda: 1, _die], 2)
    with pytest.raises(WorkerError, match="pickle|results"):
        run_shared([lambda: 1, lambda: threading.Lock()], 2)  # a result that cannot pickle


def _gone(pid: int) -> bool:
    try:
        os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        return True  # reaped: not our child any more
    return False


def test_a_child_past_its_deadline_is_stopped():
    pids = []

    def slow():
        time.sleep(30)

    t0 = time.monotonic()
    with pytest.raises(WorkerError, match="deadline"):
        run_shared([lambda: pids.append(1), lambda: slow()], 2, deadline=0.5)
    assert time.monotonic() - t0 < 10


def test_an_error_here_stops_the_children(tmp_path):
    flag = tmp_path / "child-ran-on"

    def child():
        time.sleep(1)
        flag.write_text("still running")

    with pytest.raises(RuntimeError, match="here"):
        run_shared([lambda: (_ for _ in ()).throw(RuntimeError("here")), child], 2)
    time.sleep(1.5)
    assert not flag.exists()  # the child was stopped, not left to finish


def test_one_process_when_another_thread_runs():
    stop = threading.Event()
    th = threading.Thread(target=stop.wait)
    th.start()
    try:
        out = run_shared([_pid_task(0), _pid_task(1)], 2)
    finally:
        stop.set()
        th.join()
    assert {pid for _, pid in out} == {os.getpid()}


def test_workers_setting(monkeypatch):
    monkeypatch.setenv(ENV, "3")
    assert workers() == 3 and workers(2) == 2
    for bad in ("0", "-1", "two"):
        monkeypatch.setenv(ENV, bad)
        with pytest.raises(ValueError, match=ENV):
            workers()
    monkeypatch.delenv(ENV)
    assert 1 <= workers() <= (os.cpu_count() or 1)


def test_a_forked_simulation_is_bit_identical(short_scenario):
    from ftoc import simulate

    scs = [short_scenario("Proposed", 0.05), short_scenario("BC", 0.05)]
    tasks = [lambda sc=sc: simulate(sc).signals for sc in scs]
    serial = run_shared(tasks, 1)
    shared = run_shared(tasks, 2)
    for a, b in zip(serial, shared, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            assert a[k].tobytes() == b[k].tobytes(), k


def test_figures_drawn_on_two_cores_are_the_same_files(tmp_path, monkeypatch):
    from test_figures import _results

    from ftoc.plots import run_figures

    res = _results(1)["Proposed"]
    monkeypatch.setenv(ENV, "1")
    one = run_figures(res, tmp_path / "one", pdf=False)
    monkeypatch.setenv(ENV, "2")
    two = run_figures(res, tmp_path / "two", pdf=False)
    assert [p.name for p in one] == [p.name for p in two] == [
        "errors.png", "positions.png", "torques.png", "observer.png"]
    for a, b in zip(one, two, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name


def test_ftoc_plot_imports_neither_numba_nor_pyplot(tmp_path, short_scenario):
    """Loading and drawing a saved run needs matplotlib's Agg canvas only: numba, scipy and
    pyplot are most of a second of imports."""
    from ftoc import simulate

    run = tmp_path / "run"
    simulate(short_scenario("Proposed", 0.02)).save(run)
    code = ("import sys; from ftoc.cli import main; rc = main(['plot', sys.argv[1]]); "
            "bad = [m for m in ('numba', 'scipy', 'matplotlib.pyplot') if m in sys.modules]; "
            "print('loaded:', bad); sys.exit(rc or bool(bad))")
    p = subprocess.run([sys.executable, "-c", code, str(run)], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert (run / "errors.png").is_file()
    assert np.all([(run / f"{s}.png").stat().st_size > 10_000
                   for s in ("errors", "positions", "torques")])
    # as the program, which ends as soon as the figures are written: the same files, every
    # line printed
    p = subprocess.run([sys.executable, "-m", "ftoc.cli", "plot", str(run), "--out",
                        str(tmp_path / "again")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stderr == "", p.stdout + p.stderr
    names = ("errors", "positions", "torques", "observer")
    assert p.stdout.splitlines() == [f"wrote {tmp_path / 'again' / n}.png" for n in names]
    for n in names:
        assert (tmp_path / "again" / f"{n}.png").read_bytes() == (run / f"{n}.png").read_bytes()


def test_the_collector_paused_and_restored():
    import gc

    assert gc.isenabled()
    with paused_gc():
        assert not gc.isenabled()
        with paused_gc():
            assert not gc.isenabled()
        assert not gc.isenabled()  # the outer block still holds it
    assert gc.isenabled()
    with pytest.raises(KeyError), paused_gc():
        raise KeyError("x")
    assert gc.isenabled()
    gc.disable()
    try:
        with paused_gc():
            pass
        assert not gc.isenabled()  # off before: left off
    finally:
        gc.enable()


@pytest.mark.slow
def test_reproduce_on_two_cores_writes_what_one_process_writes(tmp_path):
    """The whole `ftoc reproduce`, Section V in a forked process, against the serial path:
    every array of every npz (runs and figure data), every table and every metric but the
    timings and the run ids are the same, bit for bit, and so is the printed text but for
    the times."""
    import json
    import re

    outs = {}
    for w in ("1", "2"):
        out = tmp_path / f"p{w}"
        p = subprocess.run([sys.executable, "-m", "ftoc.cli", "reproduce", "--out", str(out)],
                           capture_output=True, text=True, timeout=3600,
                           env={**os.environ, ENV: w})
        assert p.returncode == 0, p.stderr
        text = p.stdout.replace(str(out), "OUT")
        outs[w] = (out, re.sub(r"[\s(]+[0-9.]+ s\b", " T s", text))
    (a, ta), (b, tb) = outs["1"], outs["2"]
    assert ta == tb
    timing = {"run_id", "loop_time_s", "compile_time_s", "provenance"}  # (when, where)
    files = sorted(f.relative_to(a) for f in a.rglob("*") if f.is_file())
    assert files == sorted(f.relative_to(b) for f in b.rglob("*") if f.is_file())
    for rel in files:
        fa, fb = a / rel, b / rel
        if fa.suffix == ".npz":
            x, y = np.load(fa), np.load(fb)
            assert sorted(x.files) == sorted(y.files), rel
            for k in x.files:
                assert x[k].tobytes() == y[k].tobytes(), (rel, k)
        elif fa.name == "metrics.json":
            da, db = json.loads(fa.read_text()), json.loads(fb.read_text())
            assert da["scenario"] == db["scenario"], rel
            assert ({k: v for k, v in da["metrics"].items() if k not in timing}
                    == {k: v for k, v in db["metrics"].items() if k not in timing}), rel
        elif fa.suffix in (".json", ".txt", ".png"):
            assert fa.read_bytes() == fb.read_bytes(), rel


def test_a_run_without_an_observer_gets_no_observer_figure(tmp_path, short_scenario):
    """BC has no observer: its logged xhat2 is NaN, so there is nothing to draw.  (It used
    to get an empty figure, which, drawn on a reused grid, kept the torques' axis limits.)"""
    from ftoc import simulate
    from ftoc.plots import run_figures

    res = simulate(short_scenario("BC", 0.02))
    assert np.isnan(res.signals["xhat2"]).all()
    paths = run_figures(res, tmp_path / "figs", pdf=False)
    assert [p.name for p in paths] == ["errors.png", "positions.png", "torques.png"]
