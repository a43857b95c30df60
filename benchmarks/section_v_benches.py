"""Section V on the two simulated benches: verdicts and implementability at every sample.

The benches: the valve-only one (``scenarios/paper_experiment.toml``: the controller's
torque command becomes volts through its assumed linear map, the valves are flow sources)
and the one with the inner force loop (``scenarios/paper_experiment_force_loop.toml``: a
load-pressure loop per joint makes the controller's command a torque).  For each bench,
controller (BC, the proposed one) and gain set (``paper``: Section IV's gains;
``bench``: the bench's own, the scenario file's for the proposed controller and
:data:`ftoc.paper.EXPERIMENT_BC` for BC), a run of ``--duration``
s logged at every plant step (log_every = 1), and per joint:

* inside (the true error never on or beyond a bound), max |e| / bound, time outside (s);
* RMS (deg, the scenario's window) and the steady-state error (max |e| over the last 2 s,
  deg; the paper reports 1.9 deg for the proposed controller);
* ``at10V``: the fraction of plant steps from 1 s on whose valve command is at +-10 V;
* ``jump``: the fraction of samples (1 ms) from 1 s on at which the valve command moves by
  10 V or more from the previous sample (rail-to-rail switching at the sample rate);
* ``sat``: the fraction of samples from 1 s on at which the controller's command exceeds
  its saturation (plant.saturation);
* ``ujump``: the fraction of samples from 1 s on at which the saturated command moves by
  its limit or more (half of rail to rail) from the previous sample;
* the chamber pressures' range (bar).

``--leak C`` sets the internal leakage C_i of joints 1-2 (m^3/s/Pa; the bench's is 1e-13).

    PYTHONPATH=src python benchmarks/section_v_benches.py --duration 20 [--leak 4e-12]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from ftoc import simulate
from ftoc.paper import EXPERIMENT_BC, PAPER_STEADY_STATE_DEG, STEADY_WINDOW_S, paper_controller
from ftoc.record import SimulationError
from ftoc.scenario import load_scenario

BENCHES = {"valve": "scenarios/paper_experiment.toml",
           "force": "scenarios/paper_experiment_force_loop.toml"}


def with_leak(sc, ci: float | None):
    """The bench with internal leakage ``ci`` on its rotary joints (1-2)."""
    if ci is None:
        return sc
    act = sc.plant.actuator
    joints = tuple(dataclasses.replace(j, leak_internal=ci) if j.type == "rotary" else j
                   for j in act.joints)
    return sc.with_(plant=dataclasses.replace(sc.plant,
                                              actuator=dataclasses.replace(act, joints=joints)))


def controller(sc, name: str, gains: str):
    """The controller ``name`` with the ``gains`` set: the paper's (Section IV), or the
    bench's (the proposed controller: the scenario file's; BC: ftoc.paper.EXPERIMENT_BC)."""
    if gains == "paper":
        return paper_controller("Proposed" if name == "proposed" else "BC")
    return sc.controller if name == "proposed" else EXPERIMENT_BC[sc.name]


def measure(bench: str, name: str, gains: str, duration: float, leak: float | None,
            overrides: dict | None = None) -> dict:
    sc = with_leak(load_scenario(BENCHES[bench]), leak)
    c = controller(sc, name, gains)
    if overrides:
        c = dataclasses.replace(c, **overrides)
    sim = dataclasses.replace(sc.sim, duration=duration, log_every=1)
    run = sc.with_(controller=c, sim=sim)
    try:
        res = simulate(run)
    except SimulationError as err:  # a diverging run: its partial result
        res = err.result
    cpu = res.metrics.get("loop_time_s", np.nan)
    s, m = res.signals, res.metrics
    t, e = s["t"], s["e"]
    out = (e <= s["el"]) | (e >= s["eu"])
    ratio = np.where(e >= 0, e / s["eu"], e / s["el"])
    late = t >= t[-1] - STEADY_WINDOW_S - 1e-9
    after = t >= 1.0
    sub = int(round(sc.sim.sample_period / sc.sim.dt))
    samp = np.arange(t.shape[0]) % sub == 0
    v = s["volts"]
    vs = v[samp]
    ts = t[samp]
    jump = (np.abs(np.diff(vs, axis=0)) >= 10.0)[ts[1:] >= 1.0]
    umax = np.broadcast_to(np.asarray(sc.plant.saturation, float), (3,))
    sat = (np.abs(s["u_cmd"][samp]) > umax)[ts >= 1.0]
    ujump = (np.abs(np.diff(s["u_sat"][samp], axis=0)) >= umax)[ts[1:] >= 1.0]
    p = np.concatenate([s["p1"], s["p2"]], axis=1) / 1e5
    return {
        "bench": bench, "controller": name, "gains": gains, "leak": leak,
        "overrides": overrides, "status": m["status"], "end_s": float(t[-1]),
        "cpu_s": cpu,
        "inside": (~out.any(axis=0)).tolist(),
        "max_ratio": ratio.max(axis=0).tolist(),
        "outside_s": (out.sum(axis=0) * sc.sim.dt).tolist(),
        "e_at_end_deg": np.degrees(np.abs(e[-1])).tolist(),
        "rms_deg": list(m["rms_deg"]),
        "steady_deg": np.degrees(np.abs(e[late]).max(axis=0)).tolist(),
        "at10V": (np.abs(v[after]) >= 10.0 - 1e-9).mean(axis=0).tolist() if after.any()
        else [np.nan] * 3,
        "jump": jump.mean(axis=0).tolist() if jump.size else [np.nan] * 3,
        "sat": sat.mean(axis=0).tolist() if sat.size else [np.nan] * 3,
        "ujump": ujump.mean(axis=0).tolist() if ujump.size else [np.nan] * 3,
        "p_bar": [float(np.nanmin(p)), float(np.nanmax(p))],
        "peak_tau": np.abs(s["tau"]).max(axis=0).tolist(),
    }


def fmt(r: dict) -> str:
    def f(key, spec):
        return " ".join(format(x, spec) for x in r[key])
    ins = "".join("y" if x else "N" for x in r["inside"])
    st = r["status"] if r["status"] == "ok" else f"x{r['end_s']:.2f}s"
    return (f"{r['bench']:5s} {r['controller']:8s} {r['gains']:5s} "
            f"{'' if r['leak'] is None else format(r['leak'], '.0e'):6s} {st:>6s} {ins:>3s} "
            f"| {f('max_ratio', '5.2f')} | {f('rms_deg', '5.2f')} | {f('steady_deg', '5.2f')} "
            f"| {f('at10V', '4.2f')} | {f('jump', '4.2f')} | {f('sat', '4.2f')} "
            f"| {f('ujump', '4.2f')} "
            f"| {r['p_bar'][0]:5.1f} {r['p_bar'][1]:5.1f} | {r['cpu_s']:5.0f}")


HEADER = (f"{'bench':5s} {'ctrl':8s} {'gains':5s} {'C_i':6s} {'status':>6s} {'in':>3s} "
          f"| {'max|e|/bound':17s} | {'RMS deg':17s} | {'steady deg':17s} "
          f"| {'at +-10 V':14s} | {'10 V jumps':14s} | {'saturated':14s} "
          f"| {'u_sat jumps':14s} | {'p bar':11s} | {'loop s':6s}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--benches", nargs="+", default=["valve", "force"], choices=BENCHES)
    ap.add_argument("--controllers", nargs="+", default=["bc", "proposed"])
    ap.add_argument("--gains", nargs="+", default=["paper", "bench"])
    ap.add_argument("--leak", type=float, nargs="+", default=[0.0],
                    help="internal leakage of joints 1-2 (0: the bench's)")
    ap.add_argument("--set", default="{}", help="JSON of controller fields to override")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", default=None, help="write the rows here")
    a = ap.parse_args()
    over = json.loads(a.set) or None
    if over and "observer" in over:
        raise SystemExit("--set: the observer is not a plain field")
    points = list(itertools.product(a.benches, a.controllers, a.gains, a.leak))
    print(f"Section V benches, {a.duration:g} s, log_every = 1; paper's steady state "
          f"{PAPER_STEADY_STATE_DEG} deg")
    print(HEADER)
    rows = []
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        futs = [ex.submit(measure, b, c, g, a.duration, lk or None, over)
                for b, c, g, lk in points]
        for fu in futs:
            r = fu.result()
            rows.append(r)
            print(fmt(r), flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
