"""CPU time and error of each integrator per controller: the table behind ``integrator = "auto"``.

    PYTHONPATH=src nice -n 10 python benchmarks/study_auto_integrator.py [--duration 10]
        [--controllers BC,FBCST,PPC,Proposed] [--timings continuous]

Per controller (the reproduction scenario, ``ftoc.paper.reproduction_scenario``), the
reference is RK4 at dt = 1e-5 s.  Each row is one integrator setting (RK4 at dt = 1e-4, dopri5
and rodas4 at rtol 1e-6 .. 1e-3 with atol = rtol / 100, and ``auto`` at the default and at
rtol 1e-4), with: the CPU time of the run (user + sys of this process, ``time.process_time``
around ``simulate``, the compiled loop warmed first), the steps, the largest deviation of q
from the reference on the common logged grid (rad), the largest relative deviation of the
per-joint RMS, and whether the inside/outside verdict per joint is the reference's.  Prints
Markdown with the load average.  The machine is shared: CPU time, not wall time, is the
figure to compare.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np

from ftoc import SimConfig, simulate
from ftoc.paper import reproduction_scenario

SETTINGS = [("rk4", None), ("dopri5", 1e-5), ("dopri5", 1e-4), ("dopri5", 1e-3),
            ("rodas4", 1e-6), ("rodas4", 1e-5), ("rodas4", 1e-4), ("rodas4", 1e-3),
            ("auto", None), ("auto", 1e-4)]


def _sim(sc, integ, rtol):
    if integ == "rk4":
        return sc.sim
    kw = {"integrator": integ}
    if rtol is not None:
        kw.update(rtol=rtol, atol=rtol * 1e-2)
    return dataclasses.replace(sc.sim, **kw)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--controllers", default="BC,FBCST,PPC,Proposed")
    ap.add_argument("--timings", default="continuous")
    ap.add_argument("--settings", default="", help="comma list like rk4,rodas4:1e-4,auto")
    a = ap.parse_args()
    settings = SETTINGS
    if a.settings:
        settings = [(s.split(":")[0], float(s.split(":")[1]) if ":" in s else None)
                    for s in a.settings.split(",")]
    print(f"duration {a.duration} s; load average at start {os.getloadavg()}")
    print("| controller | timing | integrator (ran) | rtol | CPU (s) | steps | max abs q error "
          "(rad) | max rel. RMS error | verdicts |")
    print("|---|---|---|---|---|---|---|---|---|")
    for timing in a.timings.split(","):
        for name in a.controllers.split(","):
            sc = reproduction_scenario(name, sim=SimConfig(duration=a.duration))
            if timing == "sampled":
                sc = sc.with_(sim=dataclasses.replace(sc.sim, timing="sampled",
                                                      sample_period=1e-4))
            ref = simulate(sc.with_(sim=dataclasses.replace(sc.sim, dt=1e-5, log_every=100)))
            qref = np.asarray(ref.signals["q"])
            rref = np.array(ref.metrics["rms"])
            vref = (np.array(ref.metrics["violation_time"]) > 0).tolist()
            for integ, rtol in settings:
                sim = _sim(sc, integ, rtol)
                try:
                    simulate(sc.with_(sim=dataclasses.replace(
                        sim, duration=0.01, rms_window=(0.0, None))))  # warm the compiled loop
                except ValueError as err:
                    print(f"| {name} | {timing} | {integ} | {rtol} | refused: {err} |||||")
                    continue
                c0 = time.process_time()
                r = simulate(sc.with_(sim=sim), raise_on_failure=False)
                cpu = time.process_time() - c0
                m = r.metrics
                steps = m.get("accepted_steps", m["steps"])
                q = np.asarray(r.signals["q"])
                k = min(q.shape[0], qref.shape[0])
                qerr = float(np.max(np.abs(q[:k] - qref[:k])))
                rel = float(np.max(np.abs(np.array(m["rms"]) / rref - 1)))
                same = (np.array(m["violation_time"]) > 0).tolist() == vref
                ran = m.get("integrator", integ)
                shown = f"{integ} ({ran})" if integ == "auto" else integ
                tol = rtol if rtol else ("dt = 1e-4" if integ == "rk4" else
                                         f"{sim.rtol:g} (default)")
                print(f"| {name} | {timing} | {shown} | {tol} | {cpu:.3f} | {steps} | "
                      f"{qerr:.1e} | {rel:.1e} | {'same' if same else 'DIFFER'} |", flush=True)
    print(f"load average at end {os.getloadavg()}")


if __name__ == "__main__":
    main()
