"""The studies behind docs/reproduction.md: every open decision of the notes, measured.

    python benchmarks/study_reproduction.py [--only NAME ...] [--out docs/reproduction_tables.md]

Each study runs 30 s Section IV simulations (0.1 ms RK4) around the reproduction's defaults
(:func:`ftoc.paper.reproduction_scenario`) and prints a markdown table; the tables are also
written to ``--out``.  Takes a few minutes on the 2-core machine.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

from ftoc import SimConfig, SimulationError, simulate
from ftoc.paper import CONTROLLERS, FORCE_ONSET, REPRO_PAYLOAD, reproduction_scenario
from ftoc.reproduce import violation_split
from ftoc.robots import Arm3


def fmt(x) -> str:
    return "/".join(f"{v:.2e}" for v in x)


def run(sc):
    try:
        return simulate(sc)
    except SimulationError as err:
        return err.result


def verdict(res) -> str:
    if not res.ok:
        return f"diverged at t = {res.metrics['failure']['time']:.3g} s"
    v = res.metrics["violation_time"]
    return "inside" if max(v) == 0 else "outside " + "/".join(f"{x:.2f}" for x in v) + " s"


def table(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def study_gamma() -> str:
    rows = []
    fb = run(reproduction_scenario("FBCST")).metrics["rms"]
    for g in (60, 100, 180, 300, 500, 1000, 2000):
        res = run(reproduction_scenario("Proposed", gamma=float(g)))
        m = res.metrics
        better = all(p < f for p, f in zip(m["rms"], fb, strict=True)) if res.ok else False
        rows.append([f"{g}", fmt(m["rms"]), verdict(res), "yes" if better else "no"])
    return ("NESO bandwidth gamma (proposed controller; FBCST's RMS is " + fmt(fb) + " rad)\n\n"
            + table(["gamma", "RMS j1/j2/j3 (rad)", "constraints", "below FBCST on every joint"],
                    rows))


def study_noise() -> str:
    rows = []
    for label, kw in (("off", dict(noise=False)),
                      ("deg (sigma 4.2e-5 rad)", dict(noise_unit="deg")),
                      ("rad (sigma 2.39e-3 rad)", dict(noise_unit="rad"))):
        for name in CONTROLLERS:
            res = run(reproduction_scenario(name, **kw))
            m = res.metrics
            rows.append([label, name, fmt(m["rms"]), verdict(res),
                         str(m["guarded_evaluations"]), f"{max(m['peak_u']):.3g}"])
    return ("Measurement noise reading (power 57e-8, hold 0.1 s)\n\n"
            + table(["noise unit", "controller", "RMS (rad)", "true error vs bounds",
                     "guarded evaluations", "peak |u_cmd| (N.m)"], rows))


def study_sampling() -> str:
    rows = []
    for name in CONTROLLERS:
        for ts in (None, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3):
            sim = SimConfig(duration=30.0, dt=1e-4) if ts is None else \
                SimConfig(duration=30.0, dt=1e-4, timing="sampled", sample_period=ts)
            res = run(reproduction_scenario(name, sim=sim))
            m = res.metrics
            rms = fmt(m["rms"]) if res.ok else "-"
            rows.append([name, "continuous" if ts is None else f"{ts * 1e3:g} ms", rms,
                         verdict(res), f"{max(m['saturation_fraction']):.3f}"])
    return ("Controller timing: continuous (integrated with the plant) vs zero-order hold\n\n"
            + table(["controller", "timing", "RMS (rad)", "constraints", "max saturation fraction"],
                    rows))


def study_model_error() -> str:
    rows = []
    cases = (("none (true = nominal)", Arm3()), ("payload 0.1 kg", Arm3(payload=0.1)),
             (f"payload {REPRO_PAYLOAD} kg (default)", Arm3(payload=REPRO_PAYLOAD)),
             ("payload 0.5 kg", Arm3(payload=0.5)),
             ("masses x 1.2", Arm3(mass_scale=(1.2, 1.2, 1.2))),
             ("true arm = rods", Arm3(mass_model="rod")))
    for label, arm in cases:
        for name in CONTROLLERS:
            res = run(reproduction_scenario(name, true_robot=arm))
            before, after = violation_split(res, FORCE_ONSET)
            rows.append([label, name, fmt(res.metrics["rms"]), verdict(res),
                         "/".join(f"{x:.2f}" for x in after)])
    return ("Modelling error (the controller's nominal arm: point masses, no payload)\n\n"
            + table(["true arm", "controller", "RMS (rad)", "constraints",
                     "outside after 15 s (s)"], rows))


def study_force_sign() -> str:
    rows = []
    for sign in (1.0, -1.0):
        for name in CONTROLLERS:
            res = run(reproduction_scenario(name, force_sign=sign))
            before, after = violation_split(res, FORCE_ONSET)
            rows.append(["+J^T f on the left (paper)" if sign > 0 else "force applied to the arm",
                         name, fmt(res.metrics["rms"]), verdict(res),
                         "/".join(f"{x:.2f}" for x in after)])
    return ("Sign of the end-effector force (f = [0, 0, 100] N from 15 s)\n\n"
            + table(["convention", "controller", "RMS (rad)", "constraints",
                     "outside after 15 s (s)"], rows))


def study_regularisation() -> str:
    rows = []
    for name in ("FBCST", "Proposed"):
        base = reproduction_scenario(name)
        for zr in (1e-9, 1e-6, 1e-4, 1e-2):
            res = run(base.with_(controller=replace(base.controller, z_reg=zr)))
            rows.append([name, "analytic", f"{zr:g}", fmt(res.metrics["rms"]), verdict(res)])
        res = run(base.with_(controller=replace(base.controller, alpha_dot="backward")))
        rows.append([name, "backward difference", "-", fmt(res.metrics["rms"]), verdict(res)])
    return ("alpha1' and the regularisation of beta |z|^(beta-1) z' "
            "(max(|z|, z_reg)^(beta-1))\n\n"
            + table(["controller", "alpha1'", "z_reg", "RMS (rad)", "constraints"], rows))


def study_mass_model() -> str:
    rows = []
    for label, nominal, true in (("point masses", Arm3(), Arm3(payload=REPRO_PAYLOAD)),
                                 ("rods", Arm3(mass_model="rod"),
                                  Arm3(mass_model="rod", payload=REPRO_PAYLOAD))):
        for name in CONTROLLERS:
            res = run(reproduction_scenario(name, true_robot=true).with_(robot=nominal))
            rows.append([label, name, fmt(res.metrics["rms"]), verdict(res)])
    return ("Mass model of the arm (nominal and true alike; true carries the payload)\n\n"
            + table(["mass model", "controller", "RMS (rad)", "constraints"], rows))


STUDIES = {"gamma": study_gamma, "noise": study_noise, "sampling": study_sampling,
           "model_error": study_model_error, "force_sign": study_force_sign,
           "regularisation": study_regularisation, "mass_model": study_mass_model}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", choices=list(STUDIES))
    ap.add_argument("--out", default="docs/reproduction_tables.md")
    a = ap.parse_args()
    parts = ["# Measured tables behind docs/reproduction.md",
             "", "Generated by `python benchmarks/study_reproduction.py`; 30 s runs, RK4 at "
             "0.1 ms, defaults of `ftoc.paper.reproduction_scenario` unless the row says "
             "otherwise.", ""]
    for name in a.only or STUDIES:
        t0 = time.perf_counter()
        text = STUDIES[name]()
        print(f"## {name}  ({time.perf_counter() - t0:.0f} s)\n\n{text}\n", flush=True)
        parts += [f"## {name}", "", text, ""]
    if not a.only:
        Path(a.out).write_text("\n".join(parts))
        print(f"written {a.out}")


if __name__ == "__main__":
    main()
