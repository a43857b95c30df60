"""Time and accuracy of ftoc's integrators on Section IV: the table of docs/integrators.md.

    python benchmarks/study_integrators.py [--duration 30] [--controllers BC,FBCST,Proposed]

Per controller (reproduction scenario, continuous timing): the reference is RK4 at
dt = 1e-5 s; each row is an integrator setting with its loop time, steps, right-hand-side
evaluations and the largest relative deviation of its per-joint RMS from the reference.
Prints Markdown.  Times are wall-clock on this machine (2 cores; say whether it was shared).
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from ftoc import SimConfig, simulate
from ftoc.paper import reproduction_scenario

SETTINGS = [("rk4", None), ("dopri5", 1e-6), ("dopri5", 1e-5), ("dopri5", 1e-4),
            ("rodas4", 1e-5), ("rodas4", 1e-4), ("rodas4", 1e-3)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--controllers", default="BC,FBCST,Proposed")
    a = ap.parse_args()
    print("| controller | integrator | rtol | loop (s) | steps | rhs evals | floored | "
          "max rel. RMS error | verdicts |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in a.controllers.split(","):
        sc = reproduction_scenario(name, sim=SimConfig(duration=a.duration))
        ref = simulate(sc.with_(sim=dataclasses.replace(sc.sim, dt=1e-5, log_every=100)))
        rref = np.array(ref.metrics["rms"])
        vref = (np.array(ref.metrics["violation_time"]) > 0).tolist()
        for integ, rtol in SETTINGS:
            sim = sc.sim if integ == "rk4" else dataclasses.replace(
                sc.sim, integrator=integ, rtol=rtol, atol=rtol * 1e-2)
            simulate(sc.with_(sim=dataclasses.replace(sim, duration=0.01,
                                                      rms_window=(0.0, None))))  # warm
            r = simulate(sc.with_(sim=sim), raise_on_failure=False)
            m = r.metrics
            steps = m.get("accepted_steps", m["steps"])
            evals = m.get("rhs_evaluations", 4 * m["steps"])
            rel = np.max(np.abs(np.array(m["rms"]) / rref - 1))
            same = (np.array(m["violation_time"]) > 0).tolist() == vref
            print(f"| {name} | {integ} | {rtol if rtol else 'dt = 1e-4'} | "
                  f"{m['loop_time_s']:.3f} | {steps} | {evals} | {m.get('floored_steps', '')} "
                  f"| {rel:.1e} | {'same' if same else 'DIFFER'} |", flush=True)


if __name__ == "__main__":
    main()
