"""Choosing the Section V gains: a small documented grid on the simulated hydraulic bench.

The paper gives no gains for its experiment.  This script runs the proposed controller on
``scenarios/paper_experiment.toml`` (hydraulic actuators, controller sampled at 1 ms) for a
grid of (scale of all four gains K10, K11, K20, K21 of Section IV; NESO bandwidth gamma) and
prints, per point: status, RMS per joint (deg, 0.1 s to the end), max |e| / bound, the
fraction of samples after 1 s at the +-10 V limit, and the *chatter*: the fraction of
samples after 5 s at which the command reverses direction (sign of its increment changes),
about 0.5 for a smooth command's small noise and near 1 for a period-2 oscillation.

    PYTHONPATH=src python benchmarks/section_v_gains.py [--duration 20] [--ts 1e-3]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import time

import numpy as np

from ftoc import simulate
from ftoc.actuators import volts_sent
from ftoc.record import SimulationError
from ftoc.scenario import load_scenario


def with_ktv(sc, ktv: float | None):
    """The bench with the controller's assumed map k_tv (N.m/V) and its 10 V limit."""
    if ktv is None:
        return sc
    ktv = np.broadcast_to(np.asarray(ktv, dtype=float), (3,))
    act = dataclasses.replace(sc.plant.actuator, torque_per_volt=tuple(ktv))
    return sc.with_(plant=dataclasses.replace(sc.plant, actuator=act,
                                              saturation=tuple(10.0 * ktv)))


#: Section IV's gains (eqs. 33-34), the base every scale multiplies
K10, K11, K20, K21 = np.array([15.0, 25.0, 20.0]), np.array([30.0, 50.0, 40.0]), 15.0, 60.0


def measure(sc, scale: float, gamma: float, duration: float, ts: float,
            ktv: float | None = None, k2_scale: float | None = None,
            beta: float | None = None) -> dict:
    """One point: K10, K11 = ``scale`` x Section IV's, K20, K21 = ``k2_scale`` (default
    ``scale``) x Section IV's, the NESO's gamma, the fractional power beta (default the
    file's)."""
    sc = with_ktv(sc, ktv)
    c = sc.controller
    s2 = scale if k2_scale is None else k2_scale
    c = dataclasses.replace(c, K10=K10 * scale, K11=K11 * scale, K20=K20 * s2, K21=K21 * s2,
                            beta=c.beta if beta is None else beta,
                            observer=dataclasses.replace(c.observer, gamma=gamma))
    sim = dataclasses.replace(sc.sim, duration=duration, sample_period=ts,
                              log_every=int(round(ts / sc.sim.dt)))
    run = sc.with_(controller=c, sim=sim)
    try:
        res = simulate(run)
    except SimulationError as err:  # a diverging point: its partial result
        res = err.result
    s = res.signals
    m = res.metrics
    t = s["t"]
    v = volts_sent(run.plant.actuator, s["u_sat"])
    late = t >= 5.0
    dv = np.diff(v[late], axis=0)
    rev = (np.sign(dv[1:]) * np.sign(dv[:-1]) < 0).mean(axis=0)
    status = m["status"] if m["status"] == "ok" else f"x{t[-1]:.2f}s"
    return {"status": status, "rms_deg": np.asarray(m["rms_deg"]),
            "ratio": np.asarray(m["max_error_over_bound"]),
            "at_limit": (np.abs(v[t >= 1.0]) >= 10.0 - 1e-9).mean(axis=0), "chatter": rev}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--ts", type=float, default=1e-3)
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 0.3, 0.1])
    ap.add_argument("--gammas", type=float, nargs="+", default=[180.0, 60.0, 20.0])
    ap.add_argument("--ktvs", type=float, nargs="+", default=[0.0],
                    help="the controller's assumed N.m/V (0: the file's)")
    ap.add_argument("--k2-scales", type=float, nargs="+", default=[0.0],
                    help="scales of K20, K21 (0: the same as --scales)")
    ap.add_argument("--betas", type=float, nargs="+", default=[0.0],
                    help="fractional power beta (0: the file's)")
    ap.add_argument("--ktv-joints", type=float, nargs=3, default=None,
                    help="per-joint k_tv, multiplied by each of --ktvs")
    a = ap.parse_args()
    sc = load_scenario("scenarios/paper_experiment.toml")
    print(f"proposed controller on the hydraulic bench, Ts = {a.ts:g} s, {a.duration:g} s")
    print(f"{'beta':>5s} {'k_tv':>5s} {'K1 x':>5s} {'K2 x':>5s} {'gamma':>6s} {'status':>6s} "
          f"{'RMS deg':>20s} {'max|e|/bound':>20s} "
          f"{'at 10 V (t>1s)':>20s} {'chatter (t>5s)':>20s} {'wall':>5s}")
    for beta, ktv, scale, s2, gamma in itertools.product(a.betas, a.ktvs, a.scales,
                                                          a.k2_scales, a.gammas):
        t0 = time.perf_counter()
        k = (None if not ktv else ktv if a.ktv_joints is None
             else ktv * np.asarray(a.ktv_joints))
        r = measure(sc, scale, gamma, a.duration, a.ts, k, s2 or None, beta or None)
        f = " ".join
        print(f"{beta:5.2f} {ktv:5.1f} {scale:5.2f} {s2 or scale:5.2f} {gamma:6.0f} "
              f"{r['status']:>6s} "
              f"{f(f'{x:6.2f}' for x in r['rms_deg']):>20s} "
              f"{f(f'{x:6.2f}' for x in r['ratio']):>20s} "
              f"{f(f'{x:6.2f}' for x in r['at_limit']):>20s} "
              f"{f(f'{x:6.2f}' for x in r['chatter']):>20s} {time.perf_counter() - t0:5.1f}",
              flush=True)


if __name__ == "__main__":
    main()
