"""Time per ``SteppingController.step()`` call: p50, p99 and max over 1e5 calls.

For a real-time loop the worst case matters, not the mean: a 1 kHz controller needs every
call well under 1 ms.  Each call is timed alone with ``time.perf_counter_ns`` (the Python
call, argument checks, the compiled sample, the observer step, the delay queue), after 1000
warm-up calls; Python's garbage collector is left on, as a user's loop would have it.  The
measured position fed in is the reference plus a small offset, so that the law does real
work (no early exits).

    PYTHONPATH=src nice -n 5 python benchmarks/bench_step.py [--calls 100000]

Robots: the paper's 3-DOF arm (``scenarios/paper_reproduction.toml``) and the Panda
(``scenarios/panda.toml``, needs the ``urdf`` extra).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ftoc.scenario import controller_for, load_scenario
from ftoc.sensors import Encoder
from ftoc.stepping import SteppingController

ROOT = Path(__file__).resolve().parent.parent
TS = 1e-3

#: (label, controller type, observer discretisation, rate, delay, encoder)
CASES = (
    ("FBCST", "fbcst", None, 1, 0, False),
    ("proposed, euler", "proposed", "euler", 1, 0, False),
    ("proposed, zoh, encoder, delay 1", "proposed", "zoh", 1, 1, True),
    ("proposed, rk4 m = 4", "proposed", "rk4", 4, 0, False),
)


def measure_case(sc, ctrl_type, disc, rate, delay, encoder, calls) -> np.ndarray:
    c = controller_for(ctrl_type, sc.controller, n=sc.robot.n)
    if disc is not None:
        c = replace(c, observer=replace(c.observer, discretisation=disc, rate=rate))
    n = sc.robot.n
    umax = np.broadcast_to(np.asarray(sc.plant.saturation, dtype=float), (n,)).copy()
    st = SteppingController(c, sc.robot, sc.reference, sc.funnel, sample_period=TS,
                            saturation=umax, delay=delay,
                            encoder=Encoder() if encoder else None)
    warm = 1000
    total = warm + calls
    ts = np.arange(total) * TS
    # the measurement: the reference plus 1 mrad (computed before, untimed)
    qs = np.ascontiguousarray(sc.reference.evaluate(ts)[:, 0, :] + 1e-3)
    qd = np.zeros(n)
    st.reset(qs[0])
    out = np.empty((2, calls))
    pc = time.perf_counter_ns
    tc = time.thread_time_ns
    step = st.step
    for k in range(total):
        q = qs[k]
        c0 = tc()
        t0 = pc()
        step(ts[k], q, qd)
        t1 = pc()
        c1 = tc()
        if k >= warm:
            out[0, k - warm] = t1 - t0
            out[1, k - warm] = c1 - c0
    return out * 1e-3  # us: wall clock, and this thread's CPU time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=100_000)
    a = ap.parse_args()
    robots = [("3-DOF arm", ROOT / "scenarios" / "paper_reproduction.toml"),
              ("Panda (7)", ROOT / "scenarios" / "panda.toml")]
    print(f"{a.calls} calls per case, Ts = {TS * 1e3:g} ms; us per step() call: wall clock "
          f"(perf_counter) and, in brackets, the thread's CPU time (thread_time: without the "
          f"time the OS gave to other processes; it includes the two clock reads)\n")
    print("| robot | controller | p50 | p99 | max | mean |")
    print("|---|---|---|---|---|---|")
    for rname, path in robots:
        try:
            sc = load_scenario(path)
        except Exception as err:  # the urdf extra missing: say so, go on
            print(f"| {rname} | skipped: {err} | | | | |")
            continue
        for label, typ, disc, rate, delay, enc in CASES:
            w, c = measure_case(sc, typ, disc, rate, delay, enc, a.calls)
            cells = []
            for f in (lambda x: np.percentile(x, 50), lambda x: np.percentile(x, 99), np.max,
                      np.mean):
                cells.append(f"{f(w):.1f} ({f(c):.1f})")
            print(f"| {rname} | {label} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
