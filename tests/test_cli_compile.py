"""The first run: numba's compilations are measured (compile_time_s apart from loop_time_s)
and announced on stderr by the command line only, a spinner on a terminal and one plain line
otherwise."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from ftoc._jit import watch_compilation
from ftoc.cli.common import CompileNotice, compile_notice, format_metrics

SRC = Path(__file__).resolve().parents[1] / "src"


def _fresh_kernel():
    """A kernel numba has never seen (a new function object, no disk cache)."""
    ns: dict = {}
    exec("def f(x):\n    s = 0.0\n    for i in range(x.shape[0]):\n        s += x[i] * x[i]\n"
         "    return s\n", ns)
    return njit(ns["f"])


def test_watch_measures_a_compilation_and_not_a_compiled_call():
    f = _fresh_kernel()
    with watch_compilation() as w:
        assert f(np.arange(3.0)) == 5.0
    assert w.seconds > 0 and len(w.compiled) == 1 and w.compiled[0].endswith(".f")
    with watch_compilation() as again:
        f(np.arange(4.0))  # same types: already compiled
    assert again.seconds == 0.0 and again.compiled == []


def test_watch_callbacks_run_once_per_idle_to_busy_transition():
    calls = []
    f, g = _fresh_kernel(), _fresh_kernel()
    with watch_compilation(lambda: calls.append("start"), lambda: calls.append("end")):
        f(np.ones(2))
        g(np.ones(2))
    assert calls == ["start", "end", "start", "end"]


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_notice_is_one_plain_line_per_burst_on_a_file(monkeypatch):
    import ftoc.cli.common as common

    clock = [100.0]
    monkeypatch.setattr("time.perf_counter", lambda: clock[0])
    s = io.StringIO()
    n = CompileNotice(s, estimate=12)
    n.on_start()
    clock[0] += 5.0
    n.on_end()
    clock[0] += common.NOTICE_GAP_S / 2  # the same run's next kernel: the same notice
    n.on_start()
    n.on_end()
    clock[0] += common.NOTICE_GAP_S + 1.0  # the next run's loop: a notice of its own
    n.on_start()
    n.on_end()
    n.close(9.0)
    msg = ("compiling the simulation kernels, about 12 s of CPU, once per robot and "
           "integrator, for every controller, timing and actuator (cached; `ftoc warmup` "
           "compiles the shipped ones ahead of time)\n")
    assert s.getvalue() == (msg + msg + "compiling the simulation kernels took 9.0 s in all; "
                            "cached: later runs of the same kinds start at once\n")
    assert n.bursts == 2


def test_notice_spins_on_a_terminal_and_ends_with_the_time():
    import time

    s = _Tty()
    n = CompileNotice(s, estimate=12)
    n.on_start()
    time.sleep(0.35)
    n.on_end()
    n.close(2.5)
    text = s.getvalue()
    assert "\r| compiling the simulation kernels, about 12 s" in text or \
        "\r/ compiling the simulation kernels, about 12 s" in text
    assert text.count("\r") >= 3  # at least two spinner frames and the final line
    assert text.endswith("\r\033[Kcompiling the simulation kernels took 2.5 s in all; "
                         "cached: later runs of the same kinds start at once\n")


def test_a_forked_process_notices_on_a_line_of_its_own_named(monkeypatch):
    """Two processes of one command (``ftoc reproduce``'s sections, ftoc._fork) compiling at
    once: the child's notice clears the parent's spinner line and takes a line of its own,
    named, so that neither overwrites the other; the spinner runs in a thread only while a
    compilation runs (the command can fork between compilations)."""
    import threading

    import ftoc._jit as jit

    s = _Tty()
    n = CompileNotice(s, estimate=12)
    n.on_start()
    assert any(t.name == "ftoc-compile-notice" for t in threading.enumerate())
    n.on_end()
    assert not any(t.name == "ftoc-compile-notice" for t in threading.enumerate())
    monkeypatch.setattr(jit, "_LABEL", [])
    jit.compile_label("Section V")
    monkeypatch.setattr("os.getpid", lambda: -1)  # as seen from a forked child
    s.seek(0)
    s.truncate()
    n._end = float("-inf")
    n.on_start()
    n.on_end()
    assert s.getvalue() == ("\r\033[K[Section V] compiling the simulation kernels, about 12 "
                            "s of CPU, once per robot and integrator, for every controller, "
                            "timing and actuator (cached; `ftoc warmup` compiles the shipped "
                            "ones ahead of time)\n")


def test_no_notice_without_compilation():
    s = _Tty()
    with compile_notice(s):
        pass
    assert s.getvalue() == ""


def test_compile_notice_context_reports_a_real_compilation():
    s = io.StringIO()
    f = _fresh_kernel()
    with compile_notice(s):
        f(np.ones(2))
    assert s.getvalue().startswith("compiling the simulation kernels")


def test_metrics_split_compile_and_loop_time(tmp_path):
    from ftoc.cli import main

    code = main(["simulate", "paper_reproduction", "--duration", "0.2", "--out",
                 str(tmp_path / "r")])
    assert code == 0
    doc = json.loads((tmp_path / "r" / "metrics.json").read_text())
    m = doc["metrics"]
    assert "wall_time_s" not in m
    assert m["loop_time_s"] > 0 and m["compile_time_s"] >= 0
    line = format_metrics({**m, "compile_time_s": 12.34})
    assert "steps in" in line and "(+ 12.3 s compiling the kernels)" in line
    assert "compiling" not in format_metrics({**m, "compile_time_s": 0.0})
    # files written before the split: their wall_time_s is the loop time
    old = {k: v for k, v in m.items() if k not in ("loop_time_s", "compile_time_s")}
    old["wall_time_s"] = 0.5
    assert f"{m['steps']} steps in 0.5 s" in format_metrics(old)


@pytest.mark.slow
def test_cold_cache_cli_says_it_compiles_and_library_stays_silent(tmp_path):
    """A new, empty numba cache: `ftoc simulate` prints the notice once and the time it took
    (stderr is a pipe);
    `ftoc.simulate` from a script prints nothing; the second CLI run is silent."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(SRC))
    cli = [sys.executable, "-m", "ftoc.cli", "simulate", "paper_reproduction", "--duration",
           "0.2"]
    first = subprocess.run(cli + ["--out", str(tmp_path / "a")], env=env, capture_output=True,
                           text=True, check=True)
    assert first.stderr.count("compiling the simulation kernels, about") == 1
    assert first.stderr.count("compiling the simulation kernels took") == 1
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())["metrics"]
    assert m["compile_time_s"] > 1.0
    second = subprocess.run(cli + ["--out", str(tmp_path / "b")], env=env,
                            capture_output=True, text=True, check=True)
    assert "compiling" not in second.stderr
    m2 = json.loads((tmp_path / "b" / "metrics.json").read_text())["metrics"]
    assert m2["compile_time_s"] == 0.0
    lib = subprocess.run([sys.executable, "-c", "from ftoc import simulate\n"
                          "from ftoc.paper import paper_scenario\n"
                          "from dataclasses import replace\n"
                          "sc = paper_scenario('FBCST')\n"
                          "simulate(sc.with_(sim=replace(sc.sim, duration=0.05, "
                          "rms_window=(0.0, None))))\n"],
                         env=dict(env, NUMBA_CACHE_DIR=str(tmp_path / "cache2")),
                         capture_output=True, text=True, check=True)
    assert lib.stderr == "" and lib.stdout == ""


def test_performance_doc_gives_the_cold_start_benchmark():
    """The cold-start figure of benchmarks/bench_simulate.py is in docs/performance.md's
    cold-start table."""
    root = Path(__file__).resolve().parents[1]
    text = (root / "docs" / "performance.md").read_text(encoding="utf-8")
    speed = text[text.index("## Cold start"):]
    table = speed[speed.index("| cold start, CPU time |"):]
    lines = table.splitlines()
    rows = lines[2:lines.index("")]  # the table ends at the first blank line
    assert any(r.startswith("| BC") for r in rows) and any(r.startswith("| Proposed")
                                                           for r in rows)
    for row in rows:
        before, now = (float(c.split()[0].split("-")[-1]) for c in row.split("|")[2:4])
        assert 0 < now < before, row  # measured, and the change made it shorter
    assert "bench_simulate.py --cold BC" in speed
    bench = (root / "benchmarks" / "bench_simulate.py").read_text(encoding="utf-8")
    assert '"--cold"' in bench and "compile_time_s" in bench
