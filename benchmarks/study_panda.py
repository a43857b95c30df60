"""The Panda scenario (scenarios/panda.toml) under BC, FBCST and the proposed controller.

    python benchmarks/study_panda.py

Prints, per controller and joint, the RMS over the scenario's window (1 to 30 s) and over the
paper's window (0.1 to 30 s), the time outside the bounds and the largest |e|/bound, and a
NESO-bandwidth sweep; the tables in docs/panda.md come from this script.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ftoc import simulate
from ftoc.scenario import controller_for, load_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "panda.toml"


def window_rms(res, t0: float, t1: float = np.inf) -> np.ndarray:
    s = res.signals
    sel = (s["t"] >= t0) & (s["t"] <= t1)
    return np.sqrt(np.mean(s["e"][sel] ** 2, axis=0))


def fmt(v) -> str:
    return " ".join(f"{x:.2e}" for x in v)


def compare(base, label: str) -> None:
    print(f"# {label}")
    runs = {}
    for name in ("bc", "fbcst", "proposed"):
        sc = base.with_(controller=controller_for(name, base.controller, n=base.robot.n))
        runs[sc.controller.name] = res = simulate(sc)
        m = res.metrics
        print(f"## {sc.controller.name}: loop {m['loop_time_s']:.2f} s for {m['steps']} steps")
        print(f"  rms 1-30 s   (rad): {fmt(m['rms'])}")
        print(f"  rms 0.1-30 s (rad): {fmt(window_rms(res, 0.1))}")
        print(f"  outside (s):        {' '.join(f'{x:.2f}' for x in m['violation_time'])}")
        print(f"  max |e|/bound:      {' '.join(f'{x:.3f}' for x in m['max_error_over_bound'])}")
    rms = {k: np.array(v.metrics["rms"]) for k, v in runs.items()}
    print("proposed < FBCST on every joint (1-30 s):",
          bool(np.all(rms["Proposed"] < rms["FBCST"])))
    print("FBCST < BC on every joint (1-30 s):", bool(np.all(rms["FBCST"] < rms["BC"])))


def main() -> None:
    base = load_scenario(SCENARIO)
    compare(base, "scenarios/panda.toml as shipped (noise sigma 4.2e-5 rad)")
    compare(base.with_(plant=replace(base.plant, noise=replace(base.plant.noise, power=0.0))),
            "the same without measurement noise")
    print("\nNESO bandwidth sweep (proposed), rms 1-30 s and 0.1-30 s")
    for g in (100.0, 250.0, 500.0, 1000.0, 2000.0):
        sc = base.with_(controller=replace(base.controller,
                                           observer=replace(base.controller.observer, gamma=g)))
        res = simulate(sc)
        print(f"  gamma {g:6.0f}: {fmt(res.metrics['rms'])} | {fmt(window_rms(res, 0.1))} | "
              f"outside {max(res.metrics['violation_time']):.2f} s")


if __name__ == "__main__":
    main()
