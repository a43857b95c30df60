"""Speed of the compiled loop and of the stepping API. Prints figures; asserts nothing.

    python benchmarks/bench_simulate.py [--runs 5] [--no-cold]

* warm: median wall time of the loop over ``--runs`` 30 s runs of the Section IV scenario at
  dt = 1e-4 s (300,000 RK4 steps), per controller, and microseconds per step;
* cold: a fresh interpreter with an empty numba cache (NUMBA_CACHE_DIR set to a new temporary
  folder) running one BC simulation, JIT compilation included;
* stepping: microseconds per ``SteppingController.step`` call from Python, 3-DOF arm.
Targets (issues 2-4): BC <= 1.5 us/step, proposed <= 2 us/step, cold <= 20 s, step <= 10 us.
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
import time
t0 = time.perf_counter()
from ftoc.paper import paper_scenario
from ftoc import simulate
simulate(paper_scenario("BC"))
print(time.perf_counter() - t0)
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


def cold() -> float:
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", COLD_SNIPPET], check=True, env=env,
                       capture_output=True, text=True)
        return time.perf_counter() - t0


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
    a = ap.parse_args()
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores")
    print("Section IV scenario, 30 s at dt = 1e-4 s, continuous controller")
    for name in ("BC", "FBCST", "Proposed"):
        t, steps = warm(name, a.runs)
        print(f"  {name:8s} warm median {t:6.3f} s over {a.runs} runs = "
              f"{t / steps * 1e6:5.2f} us/step ({steps} steps)")
    if not a.no_cold:
        print(f"  cold (empty numba cache, new interpreter, BC, JIT included): {cold():6.1f} s")
    for name, us in stepping().items():
        print(f"  SteppingController.step ({name}, 3-DOF, from Python): {us:5.2f} us/call")


if __name__ == "__main__":
    main()
