"""Speed of the compiled loop and of the stepping API. Prints figures; asserts nothing.

    python benchmarks/bench_simulate.py [--runs 5] [--no-cold]

* warm: median wall time of the loop over ``--runs`` 30 s runs of the Section IV scenario at
  dt = 1e-4 s (300,000 RK4 steps), per controller, and microseconds per step;
* cold: a fresh interpreter with an empty numba cache (NUMBA_CACHE_DIR set to a new temporary
  folder) running one simulation (``--cold BC``, repeatable), JIT compilation included: wall
  time and CPU time (user + sys of the child: on a loaded machine the wall time measures the
  load), and the compile time the run's metrics report (``compile_time_s``);
* ``--profile CONTROLLER``: where a cold start goes, every numba compilation with its time
  (nested compilations indented, their time included in their parent's);
* stepping: microseconds per ``SteppingController.step`` call from Python, 3-DOF arm.
Targets (issues 2-4, 10): BC <= 1.5 us/step, proposed <= 2 us/step, cold <= 12 s for one
controller, step <= 10 us.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

COLD_SNIPPET = """
import resource, sys, time
t0 = time.perf_counter()
from ftoc.paper import paper_scenario
from ftoc import simulate
res = simulate(paper_scenario(sys.argv[1]))
ru = resource.getrusage(resource.RUSAGE_SELF)
print(time.perf_counter() - t0, ru.ru_utime + ru.ru_stime, res.metrics["compile_time_s"])
"""

PROFILE_SNIPPET = """
import sys, time
from numba.core import event
found = []
class L(event.Listener):
    def on_start(self, ev):
        f = ev.data["dispatcher"].py_func
        found.append(["s", time.perf_counter(), f"{f.__module__}.{f.__qualname__}"])
    def on_end(self, ev):
        found.append(["e", time.perf_counter(), None])
event.register("numba:compile", L())
from ftoc.paper import paper_scenario
from ftoc import simulate
t0 = time.perf_counter()
simulate(paper_scenario(sys.argv[1]))
stack, rows = [], []
for kind, t, name in found:
    if kind == "s":
        stack.append((name, t, len(stack)))
    else:
        name, ts, depth = stack.pop()
        rows.append((ts, depth, name, t - ts))
for ts, depth, name, dur in sorted(rows):
    if dur >= 0.05:
        print(f"  {ts - t0:7.2f} s  {'  ' * depth}{name}  {dur:.2f} s")
print(f"  total {time.perf_counter() - t0:.1f} s")
"""


def warm(name: str, runs: int) -> tuple[float, int]:
    from ftoc.engines.native import run_prepared
    from ftoc.loop import prepare
    from ftoc.paper import paper_scenario

    pr = prepare(paper_scenario(name))
    run_prepared(pr)  # compile or load from cache
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        run_prepared(pr)  # the whole loop in its chunks, buffers allocated
        times.append(time.perf_counter() - t0)
    return statistics.median(times), pr.nsteps


def cold(name: str) -> tuple[float, float, float]:
    """Wall and CPU time (s) of a fresh interpreter with an empty cache running ``name``, and
    the compile time its metrics report."""
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", COLD_SNIPPET, name], check=True, env=env,
                              capture_output=True, text=True)
        wall = time.perf_counter() - t0
        inner, cpu, comp = map(float, proc.stdout.split()[-3:])
        return wall, cpu, comp


def profile(name: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        subprocess.run([sys.executable, "-c", PROFILE_SNIPPET, name], check=True, env=env)


def stepping(calls: int = 20000) -> dict[str, float]:
    from ftoc.paper import paper_scenario
    from ftoc.stepping import SteppingController

    out = {}
    for name in ("FBCST", "Proposed"):
        sc = paper_scenario(name)
        ctrl = SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel,
                                  sample_period=1e-3, saturation=2000.0)
        # measurements: the reference itself (a frozen arm under saturated torque would
        # drive the NESO's quadratic velocity term to a finite escape, which step() reports)
        xd = sc.reference.evaluate(np.arange(calls + 1) * 1e-3)
        ctrl.reset(xd[0, 0])
        ctrl.step(0.0, xd[0, 0], xd[0, 1])
        t0 = time.perf_counter()
        for k in range(1, calls + 1):
            ctrl.step(k * 1e-3, xd[k, 0], xd[k, 1])
        out[name] = (time.perf_counter() - t0) / calls * 1e6
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--no-cold", action="store_true")
    ap.add_argument("--cold", action="append", metavar="CONTROLLER",
                    help="controller of the cold start (repeatable; default BC)")
    ap.add_argument("--profile", metavar="CONTROLLER",
                    help="only print where a cold start of CONTROLLER goes")
    a = ap.parse_args()
    if a.profile:
        print(f"cold start of {a.profile}: numba compilations (s since the start, duration)")
        profile(a.profile)
        return
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores")
    print("Section IV scenario, 30 s at dt = 1e-4 s, continuous controller")
    for name in ("BC", "FBCST", "Proposed"):
        t, steps = warm(name, a.runs)
        print(f"  {name:8s} warm median {t:6.3f} s over {a.runs} runs = "
              f"{t / steps * 1e6:5.2f} us/step ({steps} steps)")
    if not a.no_cold:
        for name in a.cold or ["BC"]:
            wall, cpu, comp = cold(name)
            print(f"  cold (empty numba cache, new interpreter, {name}, JIT included): "
                  f"{wall:6.1f} s wall, {cpu:6.1f} s CPU, compile_time_s {comp:5.1f}")
    for name, us in stepping().items():
        print(f"  SteppingController.step ({name}, 3-DOF, from Python): {us:5.2f} us/call")


if __name__ == "__main__":
    main()
