"""The stability boundary of the digital controller: the longest stable sample period Ts_max.

For BC, FBCST and the proposed controller with the paper's gains on the Section IV run
(``scenarios/paper_reproduction.toml``: 30 s, noise, the unknown payload, the force and the
fault), sampled with a zero-order hold, this bisects the longest sample period Ts (a
multiple of the plant step dt) at which the run is *stable*:

1. the 30 s run completes (no non-finite state or command, no failed Cholesky);
2. FBCST and the proposed controller (which promise it): the true error never touches a
   bound (``violation_time`` = 0); BC promises nothing and is not held to the bounds;
3. no saturation after the first second: no step with t >= 1 s at which the commanded
   torque exceeds the limit (2000 N.m), counted exactly by the loop's own statistics (the
   saturated steps after 1 s are the run's total minus those of the first second).

The grid: Ts = s dt, s = 1, 2, ...; first s = 1, 2, 4, ... until a run is unstable, then
bisection between the last stable and the first unstable s.  This assumes that stability
is monotone in Ts below the first unstable power of two (not checked).  The resolution is
dt.  Combinations: BC and FBCST (no observer) with delay 0 and 1 sample; the proposed
controller with gamma 180, 500, 1000, each discretisation (euler, rk4, zoh), rate m = 1
and 4, delay 0 and 1.

    PYTHONPATH=src nice -n 5 python benchmarks/study_digital.py --dt 5e-5 --jobs 2 \\
        --out results/study_digital.json

prints the markdown table of docs/digital.md and writes every run's verdict to ``--out``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from ftoc.engines import native
from ftoc.loop import PROG_NEXT, PROG_STATUS, prepare
from ftoc.record import STATS
from ftoc.scenario import controller_for, load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "paper_reproduction.toml"
T_SAT = 1.0  # no saturation from this time on


def scenario(ctrl: str, gamma: float | None, disc: str, rate: int, delay: int, sub: int,
             dt: float):
    base = load_scenario(SCENARIO)
    c = controller_for(ctrl, base.controller)
    if ctrl == "proposed":
        c = replace(c, observer=replace(c.observer, gamma=gamma, discretisation=disc,
                                        rate=rate))
    sim = replace(base.sim, dt=dt, timing="sampled", sample_period=sub * dt, delay=delay,
                  log_every=1000)
    return base.with_(controller=c, sim=sim)


def run_point(args) -> dict:
    """One run: its verdict and the criteria it was judged on."""
    ctrl, gamma, disc, rate, delay, sub, dt = args
    sc = scenario(ctrl, gamma, disc, rate, delay, sub, dt)
    pr = prepare(sc)
    n = pr.n
    d, log, stats = native.start(pr)
    k_sat = int(round(T_SAT / dt))  # steps 0 .. k_sat - 1 are the first second
    t0 = time.perf_counter()
    going = native.advance(pr, d, log, stats, k_sat)
    sl = STATS.slices(n)
    sat_first = stats[sl["sat_steps"]].copy()
    while going:
        going = native.advance(pr, d, log, stats, 200_000)
    wall = time.perf_counter() - t0
    completed = int(d.prog[PROG_STATUS]) == 0 and int(d.prog[PROG_NEXT]) == pr.nsteps + 1
    sat_after = float(np.sum(stats[sl["sat_steps"]] - sat_first)) if completed else math.nan
    viol = float(np.sum(stats[sl["viol_steps"]])) * dt
    promises = ctrl != "bc"
    stable = completed and sat_after == 0 and (viol == 0 or not promises)
    return {"controller": ctrl, "gamma": gamma, "discretisation": disc, "rate": rate,
            "delay": delay, "sub": sub, "Ts": sub * dt, "dt": dt, "completed": completed,
            "status": int(d.prog[PROG_STATUS]), "saturated_steps_after_1s": sat_after,
            "violation_time": viol, "max_abs_e": stats[sl["max_abs_e"]].tolist(),
            "stable": bool(stable), "wall": wall}


def boundary(pool, combo, dt, s_max) -> tuple[int, list[dict]]:
    """The largest stable s (0: not even s = 1) for one combination, and every run."""
    runs: list[dict] = []

    def stable(s):
        r = pool.submit(run_point, (*combo, s, dt)).result()
        runs.append(r)
        return r["stable"]

    lo, hi = 0, None
    s = 1
    while s <= s_max:
        if stable(s):
            lo = s
            s *= 2
        else:
            hi = s
            break
    if hi is None:
        return lo, runs  # stable up to s_max (reported as ">=")
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return lo, runs


def combinations(gammas, discs, rates, delays):
    out = [("bc", None, "euler", 1, dl) for dl in delays]
    out += [("fbcst", None, "euler", 1, dl) for dl in delays]
    out += [("proposed", g, dc, m, dl)
            for g, dc, m, dl in itertools.product(gammas, discs, rates, delays)]
    return out


def _linear_ts(base, c, ctrl, t, delay, dt, s_lim):
    """The largest s with a stable linearised loop at time t (xd(t), the bounds at t)."""
    from scipy.linalg import expm

    from ftoc.funnel import transform

    n = base.robot.n
    xd = base.reference.evaluate(t)[0, 0]
    M = base.plant.robot.mass(xd)
    M0 = base.robot.mass(xd)
    b = base.funnel.bounds(t, n)[0]
    phi = np.array([transform(0.0, b[0, i], b[3, i], b[1, i], b[4, i])[1] for i in range(n)])
    if ctrl == "bc":
        K1, K2 = np.broadcast_to(c.K1, (n,)), np.broadcast_to(c.K2, (n,))
        Kp = np.diag(K2 * K1 + 1.0)
        Kd = np.diag(K2) + M0 @ np.diag(K1)
    else:
        K10, K20 = np.broadcast_to(c.K10, (n,)), np.broadcast_to(c.K20, (n,))
        Kp = np.diag(phi ** 2 + K20 * K10)
        Kd = np.diag(K20) + M0 @ np.diag(K10)
    K = np.hstack([Kp, Kd])
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    B = np.vstack([np.zeros((n, n)), np.linalg.inv(M)])
    best = 0
    for s in range(1, s_lim + 1):
        aug = np.zeros((3 * n, 3 * n))
        aug[:2 * n, :2 * n] = A * s * dt
        aug[:2 * n, 2 * n:] = B * s * dt
        E = expm(aug)
        Ad, Bd = E[:2 * n, :2 * n], E[:2 * n, 2 * n:]
        F = Ad - Bd @ K if delay == 0 else np.block([[Ad, Bd], [-K, np.zeros((n, n))]])
        if np.max(np.abs(np.linalg.eigvals(F))) >= 1.0:
            break
        best = s
    return best, phi


def linear_prediction(dt: float, s_max: int) -> str:
    """Ts_max of the linearised BC and FBCST loops near the final bound (no fractional terms).

    Near e = 0 at the final bound rho_inf (t = 30 s), FBCST's z = T(e) ~ Phi e with
    Phi = 1 / rho_inf (``ftoc.funnel.transform``), and its law linearises to
    u = -Kp e - Kd e' with Kp = Phi^2 + K20 K10 (the -Phi e_z term is -Phi^2 e: the
    *Phi-loop*) and Kd = K20 + M0 K10; BC's to Kp = K2 K1 + 1, Kd = K2 + M0 K1.  The true arm
    (with the payload) at xd(30 s): M e'' = u, the command held over Ts (exact ZOH of the
    double integrator), optionally one more sample of delay.  Returns a table of the largest
    s (Ts = s dt) with spectral radius < 1.
    """
    base = load_scenario(SCENARIO)
    lines = ["| controller | Phi at rho_inf (1/rad) | linear Ts_max (ms), delay 0 | delay 1 |",
             "|---|---|---|---|"]
    for ctrl in ("bc", "fbcst"):
        c = controller_for(ctrl, base.controller)
        cells = []
        for delay in (0, 1):
            worst = None
            for t in np.linspace(1.0, 30.0, 30):  # the arm's configuration along xd
                s_t, phi = _linear_ts(base, c, ctrl, t, delay, dt, 20 * s_max)
                worst = s_t if worst is None else min(worst, s_t)
                if t == 30.0:
                    phi30 = phi
            cells.append(f"{worst * dt * 1e3:.3g}")
        ph = ", ".join(f"{p:.0f}" for p in phi30) if ctrl != "bc" else "-"
        lines.append(f"| {ctrl} | {ph} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dt", type=float, default=5e-5, help="plant step = Ts resolution (s)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--s-max", type=int, default=64, help="largest Ts / dt tried")
    ap.add_argument("--gammas", type=float, nargs="+", default=[180.0, 500.0, 1000.0])
    ap.add_argument("--discretisations", nargs="+", default=["euler", "rk4", "zoh"])
    ap.add_argument("--rates", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--delays", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--linear", action="store_true",
                    help="only the linearised prediction for BC and FBCST (no runs)")
    a = ap.parse_args()
    if a.linear:
        print(linear_prediction(a.dt, a.s_max))
        return
    combos = combinations(a.gammas, a.discretisations, a.rates, a.delays)
    t0 = time.time()
    results = []
    # the runs go to ``jobs`` processes; as many bisections (each one sequential) at a time
    with ProcessPoolExecutor(max_workers=a.jobs) as pool:
        with ThreadPoolExecutor(max_workers=a.jobs) as th:
            futs = [th.submit(boundary, pool, c, a.dt, a.s_max) for c in combos]
            for c, f in zip(combos, futs, strict=True):
                s, runs = f.result()
                results.append({"combo": c, "s_max_stable": s, "runs": runs})
                print(f"{c}: Ts_max = {s * a.dt * 1e3:.3g} ms ({len(runs)} runs)",
                      flush=True)
    cpu = sum(r["wall"] for res in results for r in res["runs"])
    print(f"\n{sum(len(r['runs']) for r in results)} runs, {cpu:.0f} s of run time, "
          f"{time.time() - t0:.0f} s wall, dt = {a.dt:g} s, s_max = {a.s_max}\n")
    print(table(results, a.dt, a.s_max))
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"dt": a.dt, "s_max": a.s_max, "results": results,
                                     "pid": os.getpid()}, indent=1))


def _fmt(s: int, dt: float, s_max: int) -> str:
    if s == 0:
        return f"< {dt * 1e3:.3g}"
    return (">= " if s >= s_max else "") + f"{s * dt * 1e3:.3g}"


def table(results, dt, s_max) -> str:
    """Ts_max in ms: one row per controller / gamma / discretisation / rate, delay 0 | 1."""
    rows: dict = {}
    for r in results:
        ctrl, g, dc, m, dl = r["combo"]
        rows.setdefault((ctrl, g, dc, m), {})[dl] = r["s_max_stable"]
    delays = sorted({r["combo"][4] for r in results})
    head = ("| controller | gamma | NESO | m | "
            + " | ".join(f"Ts_max (ms), delay {dl}" for dl in delays) + " |")
    lines = [head, "|" + "---|" * (4 + len(delays))]
    for (ctrl, g, dc, m), v in rows.items():
        gs = "-" if g is None else f"{g:g}"
        ds = "-" if ctrl != "proposed" else dc
        ms = "-" if ctrl != "proposed" else str(m)
        cells = " | ".join(_fmt(v[dl], dt, s_max) if dl in v else "" for dl in delays)
        lines.append(f"| {ctrl} | {gs} | {ds} | {ms} | {cells} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
