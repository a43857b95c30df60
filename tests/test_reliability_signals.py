"""Interruptions and concurrency, on real processes: ``python -m ftoc.cli simulate`` gets
SIGINT/SIGTERM at random moments (issue 11: at least 30 trials), two runs write to the same
``--out``, a reader loads while a writer replaces, a writer is SIGKILLed.

In every trial the output folder is absent or holds one complete, consistent run (the
metrics' scenario and step count match the signals, the run ids match), and no other file is
left anywhere.  ``-m slow`` runs 200 trials.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
from proc_util import wait_for_handlers

from ftoc.result import RUN_FILES, Result

ROOT = Path(__file__).resolve().parents[1]
PAPER_TOML = ROOT / "scenarios" / "paper_sim.toml"
SRC = ROOT / "src"
DURATION = 1.0  # s of simulated time per trial
TRIALS, SLOW_TRIALS = 30, 200


def scenario_file(folder: Path, duration: float = DURATION, log_every: int = 1) -> Path:
    """The Section IV scenario, short, every step logged (a save of ~4 MB, long enough to be
    hit)."""
    text = PAPER_TOML.read_text().replace("duration = 30.0", f"duration = {duration}")
    text = text.replace("log_every = 10", f"log_every = {log_every}")
    assert f"log_every = {log_every}" in text
    p = folder / f"s{duration:g}.toml"
    p.write_text(text)
    return p


def start(scenario: Path, out: Path, ready: bool = False) -> subprocess.Popen:
    """``python -m ftoc.cli simulate SCENARIO --out OUT``; with ``ready``, return once ftoc's
    signal handlers are installed (before that, Python's start-up: no ftoc code has run)."""
    env = dict(os.environ, PYTHONPATH=str(SRC))
    proc = subprocess.Popen([sys.executable, "-m", "ftoc.cli", "simulate", str(scenario),
                             "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    if ready:
        wait_for_handlers(proc)
    return proc


def check_folder(out: Path, allowed_ids: set, duration_of: dict) -> str | None:
    """The run in ``out`` is complete and consistent; returns its run id (None if absent)."""
    if not out.exists():
        return None
    assert set(os.listdir(out)) <= set(RUN_FILES), os.listdir(out)  # no export, no plot here
    res = Result.load(out)  # run ids and row counts checked
    m, sc = res.metrics, res.scenario
    rid = m["run_id"]
    if allowed_ids:
        assert rid in allowed_ids, (rid, allowed_ids)
    duration = sc["sim"]["duration"]
    if rid in duration_of:
        assert duration == duration_of[rid]
    dt = sc["sim"]["dt"]
    assert m["steps"] == round(duration / dt)
    assert len(res.signals["t"]) == m["rows"] == m["steps"] // sc["sim"]["log_every"] + 1
    assert res.signals["t"][-1] == pytest.approx(duration)
    return rid


def no_stray(parent: Path, expected: set) -> None:
    assert set(os.listdir(parent)) <= expected, sorted(set(os.listdir(parent)) - expected)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """A scenario file and the wall time of a complete warm run (the machine is shared: the
    trials shrink it when a run is faster)."""
    folder = tmp_path_factory.mktemp("bench")
    sc = scenario_file(folder)
    walls = []
    for _ in range(2):  # the first also warms numba's cache; the second replaces a run
        t0 = time.perf_counter()
        proc = start(sc, folder / "warm")
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
        walls.append(time.perf_counter() - t0)
    return sc, max(min(walls[1:]), 0.3), folder / "warm"


def one_trial(sc_file: Path, old_run: Path, parent: Path, rng: random.Random, wall: float,
              replace: bool) -> tuple[str, float | None]:
    """One interrupted run in ``parent``; returns its phase and, if it finished before the
    signal, how long it took."""
    import shutil

    parent.mkdir()
    out = parent / "out"
    old_id = None
    if replace:
        shutil.copytree(old_run, out)
        old_id = Result.load(out).metrics["run_id"]
    sig = rng.choice([signal.SIGINT, signal.SIGTERM])
    # uniform over the run, or within its last 40 % (the save)
    frac = rng.uniform(0.0, 1.0) if rng.random() < 0.5 else rng.uniform(0.6, 1.0)
    proc = start(sc_file, out, ready=True)
    t0 = time.monotonic()
    time.sleep(frac * wall)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=300)
    took = time.monotonic() - t0
    rc = proc.returncode
    if rc != 0:
        assert rc == 128 + sig, (rc, err)
        assert err == f"ftoc: interrupted by {signal.Signals(sig).name}\n", err
    rid = check_folder(out, set(), {})
    no_stray(parent, {"out"})
    if rc == 0:
        assert rid is not None and rid != old_id
        return "finished before the signal", took
    if rid is None:
        assert old_id is None
        return "interrupted, nothing saved", None
    if rid == old_id:
        return "interrupted, old run kept", None
    return "interrupted after the commit", None


def run_trials(bench, tmp_path, n, seed, lanes=2):
    """``n`` trials in ``lanes`` parallel lanes; the delay is drawn from the moment ftoc's
    handlers are in place, over the run's expected length (shrunk whenever a run finishes
    before its signal)."""
    from concurrent.futures import ThreadPoolExecutor

    sc_file, wall0, old_run = bench

    def lane(j):
        rng = random.Random(seed * 100 + j)
        wall = wall0
        phases = Counter()
        for i in range(j, n, lanes):
            phase, took = one_trial(sc_file, old_run, tmp_path / f"t{i}", rng, wall,
                                    replace=bool(i % 2))
            phases[phase] += 1
            if took is not None:
                wall = min(wall, 0.9 * took)
        return phases

    with ThreadPoolExecutor(lanes) as pool:
        return sum(pool.map(lane, range(lanes)), Counter())


def test_random_interrupts(bench, tmp_path):
    phases = run_trials(bench, tmp_path, TRIALS, seed=11)
    print(f"\n{TRIALS} trials: {dict(phases)}")
    assert sum(phases.values()) == TRIALS
    # the trials are worth something: most of them interrupted the run
    assert phases["finished before the signal"] <= TRIALS // 2


@pytest.mark.slow
def test_random_interrupts_slow(bench, tmp_path):
    phases = run_trials(bench, tmp_path, SLOW_TRIALS, seed=1111)
    print(f"\n{SLOW_TRIALS} trials: {dict(phases)}")


def test_two_runs_into_the_same_out(tmp_path):
    """Both finish; the folder holds one of them, whole; nothing else is left."""
    a = scenario_file(tmp_path, duration=0.5)
    b = scenario_file(tmp_path, duration=0.3)
    for i in range(1):
        out = tmp_path / f"same{i}"
        procs = [start(a, out), start(b, out)]
        for p in procs:
            _, err = p.communicate(timeout=300)
            assert p.returncode == 0, err
        res = Result.load(out)
        assert res.scenario["sim"]["duration"] in (0.5, 0.3)
        check_folder(out, set(), {})
    no_stray(tmp_path, {a.name, b.name, "same0"})


def test_reader_never_sees_two_runs_mixed(tmp_path, short_scenario):
    """A reader loading while a writer replaces the run: run A or run B, never a mix."""
    from ftoc import simulate

    ra = simulate(short_scenario("BC", duration=0.02))
    rb = simulate(short_scenario("BC", duration=0.04))
    out = tmp_path / "run"
    ra.save(out)
    rows = {len(ra.signals["t"]), len(rb.signals["t"])}
    stop = threading.Event()
    errors = []

    def writer():
        try:
            for k in range(40):
                res = (ra, rb)[k % 2]
                res.metrics.pop("run_id", None)
                res.save(out)
        except BaseException as err:  # pragma: no cover - reported below
            errors.append(err)
        finally:
            stop.set()

    seen = Counter()
    th = threading.Thread(target=writer)
    th.start()
    while not stop.is_set():
        try:
            res = Result.load(out)
        except FileNotFoundError:  # between "old aside" and "new in place": absent, not mixed
            seen["absent"] += 1
            continue
        assert len(res.signals["t"]) == res.metrics["rows"] in rows
        assert res.metrics["steps"] == round(res.scenario["sim"]["duration"] / 1e-4)
        seen[res.metrics["rows"]] += 1
    th.join()
    assert not errors, errors
    assert sum(seen.values()) > 0
    no_stray(tmp_path, {"run"})


def test_sigkill_leaves_only_obviously_named_leftovers(bench, tmp_path):
    """SIGKILL cannot be handled: killed while saving (as soon as its temporary folder
    appears), a writer leaves only .out.ftoc-tmp-PID-*, which show ignores and the next save
    removes."""
    sc_file, _, old_run = bench
    import shutil

    out = tmp_path / "out"
    shutil.copytree(old_run, out)
    old_id = Result.load(out).metrics["run_id"]
    left = []
    for _ in range(2):
        proc = start(sc_file, out, ready=True)
        while proc.poll() is None and not any(".ftoc-tmp-" in x for x in os.listdir(tmp_path)):
            time.sleep(0.001)
        proc.kill()
        proc.communicate(timeout=60)
        left = [x for x in os.listdir(tmp_path) if x != "out"]
        assert left and all(x.startswith(".out.ftoc-tmp-") for x in left), left
        assert check_folder(out, {old_id}, {}) == old_id  # the old run, whole
        assert main_show(out) == 0
    proc = start(sc_file, out)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    no_stray(tmp_path, {"out"})
    assert check_folder(out, set(), {}) != old_id


def main_show(out: Path) -> int:
    env = dict(os.environ, PYTHONPATH=str(SRC))
    return subprocess.run([sys.executable, "-m", "ftoc.cli", "show", str(out)],
                          capture_output=True, env=env, timeout=120).returncode


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_the_compiled_loop_within_half_a_second(bench, tmp_path, sig):
    """The contract with the engine: the native loop returns to Python between chunks of
    ~0.1 s, so a signal inside a long run stops the process within 0.5 s, with nothing
    written.  (A 300 s run: on a quiet machine a 60 s one ended within the 3 s.)"""
    sc_file = scenario_file(tmp_path, duration=300.0, log_every=100)
    out = tmp_path / "long"
    proc = start(sc_file, out, ready=True)
    time.sleep(3.0)  # well inside the loop (numba's cache is loaded by then)
    assert proc.poll() is None
    t0 = time.perf_counter()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=300)
    stopped = time.perf_counter() - t0
    assert proc.returncode == 128 + sig
    assert err == f"ftoc: interrupted by {signal.Signals(sig).name}\n"
    assert not out.exists()
    no_stray(tmp_path, {sc_file.name})
    assert stopped < 0.5, f"stopped {stopped:.2f} s after the signal"


#: moments after ftoc's handlers are in place, in s: inside ``import numba`` and the other
#: imports (0.3-0.7 s on this machine), then while the cached kernels load, then the loop
START_UP_DELAYS = (0.0, 0.05, 0.15, 0.3, 0.5, 0.8, 1.2, 1.8)


def test_signal_during_start_up_stops_within_half_a_second(bench, tmp_path):
    """Inside an import an exception would leave a module half initialised, so the signal
    used to wait for the import to end: 0.1-0.5 s after it on a warm cache (``import
    numba`` alone), 0.72 s once on a cold one.  ``simulate`` now exits there at once, having
    nothing to clean up yet; the same 0.5 s bound as in the loop holds at every moment."""
    sc_file = scenario_file(tmp_path, duration=60.0, log_every=10)
    took = []
    for i, delay in enumerate(START_UP_DELAYS):
        sig = (signal.SIGINT, signal.SIGTERM)[i % 2]
        out = tmp_path / f"o{i}"
        proc = start(sc_file, out, ready=True)
        time.sleep(delay)
        assert proc.poll() is None
        t0 = time.perf_counter()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=300)
        took.append(time.perf_counter() - t0)
        assert proc.returncode == 128 + sig, err
        assert err == f"ftoc: interrupted by {signal.Signals(sig).name}\n"
        assert not out.exists()
    no_stray(tmp_path, {sc_file.name})
    print(f"\nstop after the signal: {', '.join(f'{t:.3f}' for t in took)} s")
    assert max(took) < 0.5, took


#: the main thread inside a long call into LLVM (llvmlite's lock held, the GIL released, as
#: while the cached loop loads), its own handler unable to run (the signals are blocked in
#: it, so they reach the other thread: as if the call did not return for 30 s)
_IN_LLVM = """
import signal, sys, time
import ftoc.cli as cli
import ftoc._jit  # the listener of llvmlite's lock (ftoc._critical.compiling)
from ftoc import _critical
from llvmlite.binding import ffi
cli._program[0] = True
cli._command[0] = "simulate"
cli.install_signal_handlers()
cli._start_watcher()
signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
if sys.argv[1] == "llvm":
    with ffi.lib._lock:
        assert _critical.compiling()
        print("ready", flush=True)
        time.sleep(30)
else:  # outside LLVM and imports: the watcher leaves the signal to the main thread
    try:
        print("ready", flush=True)
        time.sleep(1.0)  # its handler runs when this call returns
        time.sleep(30)
    except cli.Interrupted as sig:
        print(f"main thread: {sig.name}", file=sys.stderr)
        sys.exit(3)
"""


@pytest.mark.parametrize("where", ["llvm", "loop"])
def test_watcher_ends_the_process_while_the_main_thread_is_inside_llvm(tmp_path, where):
    """A signal while the main thread is inside one long call into LLVM (its handler cannot
    run until the call returns) ends the process from the watcher thread at once, with the
    status and the line of every interrupt; outside LLVM and imports the watcher does
    nothing and the main thread's handler raises ``Interrupted`` as before."""
    env = dict(os.environ, PYTHONPATH=str(SRC))
    proc = subprocess.Popen([sys.executable, "-c", _IN_LLVM, where], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    assert proc.stdout.readline() == "ready\n"
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    stopped = time.perf_counter() - t0
    if where == "llvm":
        assert (proc.returncode, err) == (143, "ftoc: interrupted by SIGTERM\n")
        assert stopped < 0.5, f"stopped {stopped:.2f} s after the signal"
    else:
        # not the watcher (143, its line): the main thread's handler, once its call returned
        assert (proc.returncode, err) == (3, "main thread: SIGTERM\n")
    assert os.listdir(tmp_path) == []
