"""The implementability metrics of the shipped designs (the numbers of docs/metrics.md).

Runs, 30 s each (20 s for the bench), at the scenarios' own ``log_every`` (the metrics come
from every step of the engine, whatever the logging):

* ``tuned_payload_chattering``: the formerly shipped tuned design (gamma 3317, sampled at 0.1 ms);
* the same scenario with the paper's gains (``paper``), without the measurement noise
  (``paper, no noise``), and with the noise drawn at every sample instead of held for 0.1 s
  (``paper, noise per sample``): how the metrics respond to measurement noise;
* ``paper_reproduction`` (Section IV, continuous timing) for BC, FBCST and the proposed
  controller: changes per integration step;
* ``paper_experiment`` (Section V, the simulated hydraulic bench sampled at 1 ms).

It also prints the funnel's gain Phi = (1/(e - el) + 1/(eu - e)) / 2 over the logged rows
after 10 s that are inside the bounds (the loop gain the transformation adds, 1/rho_inf =
200 1/rad on the centre line), and the runs' verdicts.

    PYTHONPATH=src nice -n 5 python benchmarks/metrics_survey.py [--duration 30]
"""

from __future__ import annotations

import argparse
import os
from dataclasses import replace

import numpy as np

from ftoc.paper import paper_controller
from ftoc.run import simulate
from ftoc.scenario import controller_for, load_scenario

KEYS = (("command_change_rms", "dU rms (N.m/sample)", ".3g"),
        ("command_variation_rate", "TV rate (N.m/s)", ".3g"),
        ("command_reversal_fraction", "reversals", ".3f"),
        ("command_rms", "u rms (N.m)", ".3g"),
        ("torque_rms", "tau rms (N.m)", ".3g"),
        ("mechanical_work", "work (J)", ".3g"),
        ("saturation_after_startup", "sat. after start-up", ".3g"))


def cases():
    tp = load_scenario("tuned_payload_chattering")
    paper = tp.with_(controller=paper_controller("Proposed"))
    quiet = paper.with_(plant=replace(paper.plant, noise=replace(paper.plant.noise, power=0.0)))
    fast = paper.with_(plant=replace(paper.plant, noise=replace(paper.plant.noise,
                                                                hold=paper.sim.sample_period)))
    before = (0.1, 15.0)  # before the end-effector force

    def window(sc, w):
        return sc.with_(sim=replace(sc.sim, metrics_window=w))

    yield "tuned_payload_chattering (gamma 3317, Ts 0.1 ms)", tp
    yield "paper gains, same setting", paper
    yield "paper gains, same setting, 0.1-15 s", window(paper, before)
    yield "paper gains, no noise, 0.1-15 s", window(quiet, before)
    yield "paper gains, noise per sample, 0.1-15 s", window(fast, before)
    rep = load_scenario("paper_reproduction")
    for name in ("bc", "fbcst", "proposed"):
        yield f"paper_reproduction, {name} (continuous)", rep.with_(
            controller=controller_for(name, rep.controller, n=3))
    ex = load_scenario("paper_experiment")
    yield "paper_experiment, proposed (bench, Ts 1 ms)", ex
    yield "paper_experiment, bc (bench, Ts 1 ms)", ex.with_(
        controller=controller_for("bc", ex.controller, n=3))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=None,
                    help="shorten every run to this many s (default: the scenarios' own)")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}")
    for label, sc in cases():
        if args.duration is not None:
            sc = sc.with_(sim=replace(sc.sim, duration=args.duration))
        res = simulate(sc, raise_on_failure=False)
        m = res.metrics
        s = res.signals
        late = s["t"] >= min(10.0, 0.5 * s["t"][-1])
        e, el, eu = s["e"][late], s["el"][late], s["eu"][late]
        inside = (e > el) & (e < eu)
        phi = np.where(inside, 0.5 * (1.0 / (e - el) + 1.0 / (eu - e)), np.nan)
        print(f"\n{label}: {m['verdict']} (max |e|/bound "
              f"{', '.join(f'{x:.3g}' for x in m['max_error_over_bound'])}), window "
              f"{m['metrics_window']} s, start-up {m['startup']} s, {m['command_samples']} "
              f"command samples")
        for key, head, fmt in KEYS:
            print(f"  {head:24s}" + "".join(f"{format(v, fmt):>12s}" for v in m[key]))
        print(f"  {'Phi inside, t >= 10 s':24s}" + "".join(
            f"{lo:>6.0f}-{hi:<5.0f}" for lo, hi in zip(np.nanmin(phi, 0), np.nanmax(phi, 0),
                                                        strict=True)))
        print(f"  {'saturated (whole run)':24s}"
              + "".join(f"{v:>12.3g}" for v in m["saturation_fraction"]))


if __name__ == "__main__":
    main()
