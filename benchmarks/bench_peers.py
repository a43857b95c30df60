"""Time to accuracy, side by side: ftoc's integrators against scipy and python-control.

    python benchmarks/bench_peers.py [--quick] [--out FILE] [--budget S] [--rows SPEC]

Rows: BC, FBCST and the proposed controller on Section IV
(``ftoc.paper.reproduction_scenario``), each in continuous timing and sampled (zero-order
hold) at 0.1 ms and at 1 ms.  Columns: ftoc's ``rk4``, ``dopri5`` and ``rodas4``; scipy's
``solve_ivp`` (RK45, DOP853, LSODA, BDF, Radau) on the same closed loop written in plain
numpy (``peers_twin.py``, checked against ftoc before anything is timed); python-control's
``nlsys`` + ``input_output_response`` with the method that was fastest for scipy in that row.

Accuracy is matched: the reference of a row is ftoc RK4 at dt = 1e-6 s; an entry is the
fastest setting of a small ladder (dt for rk4, rtol for the others, atol = 1e-2 rtol) whose
per-joint RMS error over 0.1 s to the end is within 1 % of the reference's.  The ladder is
walked from the cheapest setting up; the first that matches is the entry.

How the peers run (what a careful user does):

* continuous timing: the noise is piecewise constant (held 0.1 s) and the force switches at
  15 s, so each peer restarts its solver at every hold boundary (0.1 s; 15 s is one);
* sampled timing: neither scipy nor python-control has a zero-order hold: the peer restarts
  at every sample, holds the command over the sample interval and steps the NESO by forward
  Euler in Python between samples (``ftoc`` does the same inside its compiled loop).

Timing: wall clock of the whole call (``ftoc.simulate`` including its preparation; the
peer's loop of solver calls), after one warm-up run of ftoc (JIT compilation excluded).  An
entry under ``REPEAT_BELOW`` s is the median of 3 runs, a longer one a single run.  A peer
run that exceeds ``--budget`` s is stopped; its entry is then an estimate (elapsed time
scaled by the simulated fraction), marked ``~``, with no accuracy check.  The machine is
shared: figures are noisy.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from peers_twin import (  # noqa: E402
    HOLD,
    OMEGA,
    XD_AMP,
    XD_OFF,
    XD_PH,
    Diverged,
    Loop,
    bounds,
    reference,
)

CONTROLLERS = ("BC", "FBCST", "Proposed")
#: (timing, sample period) of the rows
TIMINGS = (("continuous", None), ("sampled", 1e-4), ("sampled", 1e-3))
FTOC_METHODS = ("rk4", "dopri5", "rodas4")
SCIPY_METHODS = ("RK45", "DOP853", "LSODA", "BDF", "Radau")
RK4_LADDER = (1e-3, 5e-4, 2e-4, 1e-4, 5e-5, 2e-5, 1e-5)
RTOL_LADDER = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
REF_DT = 1e-6
TOL = 0.01  # relative RMS agreement per joint
REPEAT_BELOW = 5.0
RMS_T0 = 0.1
PEER_GRID = 1e-4  # continuous peers: RMS on this grid (ftoc RK4 uses its step grid)


@dataclass
class Entry:
    """One cell of the table: the fastest matching setting of a column in a row."""

    column: str
    setting: str = ""
    wall: float = math.nan
    evals: int = 0
    rms: list = field(default_factory=list)
    status: str = "ok"  # ok | no match | diverged | timeout
    note: str = ""
    tried: list = field(default_factory=list)


def scenario(controller, timing, period, duration, **sim):
    """Section IV with one controller, timing and integrator settings."""
    from ftoc.config import SimConfig
    from ftoc.paper import reproduction_scenario

    cfg = SimConfig(duration=duration, timing=timing, sample_period=period,
                    rms_window=(RMS_T0 if duration > RMS_T0 else 0.0, None), **sim)
    return reproduction_scenario(controller, sim=cfg)


def noise_table(duration):
    """ftoc's measurement-noise samples of the reproduction (the twin uses the same)."""
    from ftoc.paper import reproduction_scenario

    return reproduction_scenario("BC").plant.noise.table(3, duration)


def rms_ok(rms, ref):
    """Whether every joint's RMS is within ``TOL`` of the reference's."""
    return (len(rms) == len(ref) and all(math.isfinite(r) for r in rms)
            and all(abs(r - q) <= TOL * q for r, q in zip(rms, ref, strict=True)))


# --- agreement of the numpy twin with ftoc --------------------------------------------------
def check_derivatives(count=20, seed=3):
    """Largest relative difference of the twin's f(t, x) from ftoc's stage at random states.

    Returns
    -------
    dict controller -> (max relative difference, max absolute difference)
    """
    from ftoc.engines.native import start
    from ftoc.engines.stage import stage
    from ftoc.loop import prepare
    from ftoc.plant import force_at

    out = {}
    rng = np.random.default_rng(seed)
    noise = noise_table(30.0)
    for name in CONTROLLERS:
        pr = prepare(scenario(name, "continuous", None, 30.0, dt=1e-4))
        loop = Loop(name, noise)
        worst_rel = worst_abs = 0.0
        for _ in range(count):
            t = float(rng.uniform(0.0, 30.0))
            # the error inside the funnel at t, away from its edge; the state in ftoc's order
            # [q, qd, x^1, x^2, x^3], which the twin shares
            x = pr.x0.copy()
            x[0:3] = reference(t)[0] + rng.uniform(-0.6, 0.6, 3) * bounds(t)[0]
            x[3:6] = rng.uniform(-2.0, 2.0, 3)
            if name == "Proposed":
                x[6:9] = x[0:3] + rng.uniform(-1e-3, 1e-3, 3)
                x[9:12] = x[3:6] + rng.uniform(-0.1, 0.1, 3)
                x[12:15] = rng.uniform(-50.0, 50.0, 3)
            d, _log, _stats = start(pr)
            K = np.zeros((4, x.shape[0]))
            nrow = int(math.floor(t / HOLD + 1e-9))
            force_at(pr.model.force_t, pr.model.force_v, t, d.f)  # inputs read at t
            st, _g, _b = stage(t, int(round(2 * t / pr.dt)), t, x, K, 0, nrow,
                               pr.model, d)
            if st != 0:
                raise RuntimeError(f"ftoc's stage failed with status {st}")
            diff = np.abs(K[0] - loop.rhs(t, x.copy(), loop.row(t), t >= 15.0))
            worst_abs = max(worst_abs, float(diff.max()))
            worst_rel = max(worst_rel, float((diff / np.maximum(np.abs(K[0]), 1e-8)).max()))
        out[name] = (worst_rel, worst_abs)
    return out


def check_trajectories(duration=0.05):
    """Final-state difference of a DOP853 run (rtol 1e-12) of the twin and ftoc RK4 at 1e-6."""
    import ftoc

    out = {}
    noise = noise_table(30.0)
    for name in CONTROLLERS:
        res = ftoc.simulate(scenario(name, "continuous", None, duration, dt=1e-6,
                                     log_every=1000))
        q_ftoc = np.array([res.signals["q"][-1]]).ravel()
        loop = Loop(name, noise)
        sol = run_scipy_cont(loop, "DOP853", 1e-12, 1e-14, duration, grid=None)
        q_tw = sol["x_end"][0:3]
        out[name] = float(np.abs(q_tw - q_ftoc).max())
    return out


# --- the peers --------------------------------------------------------------------------
def _segments(duration, step):
    """Interval ends: every ``step`` s (a multiple of it is 15 s) up to ``duration``."""
    n = int(round(duration / step))
    return [k * step for k in range(n + 1)]


def run_scipy_cont(loop, method, rtol, atol, duration, grid=PEER_GRID):
    """Continuous timing with ``solve_ivp``, restarted at every noise hold (and at 15 s)."""
    from scipy.integrate import solve_ivp

    edges = _segments(duration, HOLD)
    if edges[-1] < duration - 1e-12:
        edges.append(duration)
    x = loop.x0()
    ts, qs = [], []
    t_done = 0.0
    for k in range(len(edges) - 1):
        a, b = edges[k], edges[k + 1]
        row, force_on = loop.row(a + 1e-12), a >= 15.0 - 1e-12
        t_eval = None
        if grid is not None:  # the output grid, with both ends of the interval
            i0 = int(math.ceil(a / grid - 1e-9))
            i1 = int(math.floor(b / grid + 1e-9))
            t_eval = np.arange(i0, i1 + 1) * grid
            t_eval[0], t_eval[-1] = a, b
        try:
            sol = solve_ivp(loop.rhs, (a, b), x, method=method, rtol=rtol, atol=atol,
                            t_eval=t_eval, args=(row, force_on))
        except Diverged as exc:
            return {"status": "timeout" if "budget" in str(exc) else "diverged",
                    "t_reached": a, "x_end": x}
        if sol.status != 0 or not np.all(np.isfinite(sol.y)):
            return {"status": "diverged", "t_reached": a, "x_end": x}
        x = sol.y[:, -1]
        if t_eval is not None:
            ts.append(sol.t)
            qs.append(sol.y[0:3].T)
        t_done = b
    return {"status": "ok", "t_reached": t_done, "x_end": x, "t": ts, "q": qs}


def rms_of(ts, qs, duration, t0=RMS_T0):
    """Per-joint RMS of the true error on the peer's output grid within [t0, duration]."""
    t = np.concatenate(ts)
    q = np.concatenate(qs)
    keep = (t >= t0 - 1e-9) & (t <= duration + 1e-9)
    t, q = t[keep], q[keep]
    # drop the duplicates at the segment joints
    t, idx = np.unique(np.round(t, 9), return_index=True)
    q = q[idx]
    xd = XD_OFF + XD_AMP * np.sin(OMEGA * t[:, None] + XD_PH)
    return np.sqrt(np.mean((q - xd) ** 2, axis=0)).tolist()


def run_scipy_sampled(loop, method, rtol, atol, duration, period, use_control=False):
    """Sampled timing: restart at every sample with the command held, NESO Euler in Python."""
    if use_control:
        import control as ct

        def upd(t, x, u, params):
            return loop.plant_rhs(t, x, u, params["force"])

        plant = ct.nlsys(upd, None, inputs=3, states=6, outputs=6, name="arm")
    else:
        from scipy.integrate import solve_ivp
    nsamp = int(round(duration / period))
    x = loop.x0()
    xp = x[0:6].copy()
    xh = x[6:].copy() if loop.nx == 15 else None
    ts = np.arange(nsamp + 1) * period
    qs = np.empty((nsamp + 1, 3))
    qs[0] = xp[0:3]
    for k in range(nsamp):
        a = ts[k]
        b = ts[k + 1]
        row = loop.row(a)
        y = xp[0:3] + loop.noise[row]
        try:
            usat, dxh = loop.control(a, y, xp[3:6], xh)
            force_on = a >= 15.0 - 1e-12
            if use_control:
                resp = ct.input_output_response(
                    plant, timepts=[a, b], inputs=np.repeat(usat[:, None], 2, axis=1),
                    initial_state=xp, params={"force": force_on},
                    solve_ivp_method=method, solve_ivp_kwargs={"rtol": rtol, "atol": atol})
                xp = np.asarray(resp.states)[:, -1]
            else:
                sol = solve_ivp(loop.plant_rhs, (a, b), xp, method=method, rtol=rtol,
                                atol=atol, args=(usat, force_on))
                if sol.status != 0:
                    raise Diverged(sol.message)
                xp = sol.y[:, -1]
        except Diverged as exc:
            return {"status": "timeout" if "budget" in str(exc) else "diverged",
                    "t_reached": a}
        except (ValueError, np.linalg.LinAlgError):
            return {"status": "diverged", "t_reached": a}
        if not np.all(np.isfinite(xp)):
            return {"status": "diverged", "t_reached": a}
        if xh is not None:
            xh = xh + period * dxh
        qs[k + 1] = xp[0:3]
    return {"status": "ok", "t_reached": duration, "t": [ts], "q": [qs]}


def run_control_cont(loop, method, rtol, atol, duration):
    """Continuous timing with python-control, restarted at every noise hold."""
    import control as ct

    def upd(t, x, u, params):
        return loop.rhs(t, x, params["row"], params["force"])

    sys_ = ct.nlsys(upd, None, inputs=0, states=loop.nx, outputs=loop.nx, name="loop")
    edges = _segments(duration, HOLD)
    x = loop.x0()
    ts, qs = [], []
    for k in range(len(edges) - 1):
        a, b = edges[k], edges[k + 1]
        i0 = int(math.ceil(a / PEER_GRID - 1e-9))
        i1 = int(math.floor(b / PEER_GRID + 1e-9))
        grid = np.arange(i0, i1 + 1) * PEER_GRID
        grid[0], grid[-1] = a, b
        try:
            resp = ct.input_output_response(
                sys_, timepts=grid, initial_state=x,
                params={"row": loop.row(a + 1e-12), "force": a >= 15.0 - 1e-12},
                solve_ivp_method=method, solve_ivp_kwargs={"rtol": rtol, "atol": atol})
        except Diverged as exc:
            return {"status": "timeout" if "budget" in str(exc) else "diverged",
                    "t_reached": a}
        except (ValueError, RuntimeError):
            return {"status": "diverged", "t_reached": a}
        st = np.asarray(resp.states)
        if not np.all(np.isfinite(st)):
            return {"status": "diverged", "t_reached": a}
        x = st[:, -1]
        ts.append(np.asarray(resp.time))
        qs.append(st[0:3].T)
    return {"status": "ok", "t_reached": duration, "t": ts, "q": qs}


def run_peer(kind, method, name, timing, period, rtol, duration, budget, noise):
    """One timed peer run. Returns (wall, evals, rms or None, status, t_reached)."""
    loop = Loop(name, noise)
    t0 = time.perf_counter()
    loop.deadline = t0 + budget
    atol = 1e-2 * rtol
    if timing == "continuous":
        if kind == "scipy":
            out = run_scipy_cont(loop, method, rtol, atol, duration)
        else:
            out = run_control_cont(loop, method, rtol, atol, duration)
    else:
        out = run_scipy_sampled(loop, method, rtol, atol, duration, period,
                                use_control=kind == "control")
    wall = time.perf_counter() - t0
    rms = rms_of(out["t"], out["q"], duration) if out["status"] == "ok" else None
    return wall, loop.evals, rms, out["status"], out["t_reached"]


def run_ftoc(method, name, timing, period, setting, duration):
    """One timed ftoc run. Returns (wall, evals, rms or None, status, t_reached)."""

    if method == "rk4":
        sim = dict(dt=setting)
    else:
        sim = dict(dt=1e-4, integrator=method, rtol=setting, atol=1e-2 * setting)
    sc = scenario(name, timing, period, duration, **sim)
    t0 = time.perf_counter()
    res = _simulate(sc)
    wall = time.perf_counter() - t0
    m = res.metrics
    if method == "rk4":
        evals = 4 * int(m["steps"])
    else:
        evals = int(m.get("rhs_evaluations", 0))
    if not res.ok:
        t_fail = m.get("failure", {}).get("time", math.nan)
        return wall, evals, None, "diverged", t_fail
    return wall, evals, list(m["rms"]), "ok", duration


def _simulate(sc):
    """``ftoc.simulate``, returning the failed run's result instead of raising."""
    import ftoc
    from ftoc.record import SimulationError

    try:
        return ftoc.simulate(sc)
    except SimulationError as exc:
        return exc.result


def fmt_setting(method, s):
    return f"dt={s:g}" if method == "rk4" else f"rtol={s:g}"


def search(column, runner, ladder, ref_rms, budget_note=""):
    """Walk the ladder from the cheapest setting; the first match is the entry."""
    e = Entry(column=column)
    for s in ladder:
        wall, evals, rms, status, t_reached = runner(s)
        e.tried.append({"setting": s, "wall": wall, "evals": evals, "rms": rms,
                        "status": status, "t_reached": t_reached})
        if status == "timeout":
            e.status, e.setting, e.evals = "timeout", s, evals
            frac = max(t_reached, 1e-9) / runner.duration
            e.wall = wall / frac if t_reached > 0 else math.inf
            e.note = f"stopped at t = {t_reached:.3g} s of {runner.duration:g}; time estimated"
            return e
        if ref_rms is None:  # the reference itself diverged: report the first setting's fate
            e.status = "diverged" if status == "diverged" else "ok (reference diverged)"
            e.setting, e.wall, e.evals, e.rms = s, wall, evals, rms or []
            if status == "diverged":
                e.note = f"failed at t = {t_reached:.4g} s"
            return e
        if status == "ok" and rms_ok(rms, ref_rms):
            walls = [wall]
            if wall < REPEAT_BELOW:
                for _ in range(2):
                    walls.append(runner(s)[0])
            e.setting, e.wall, e.evals, e.rms = s, statistics.median(walls), evals, rms
            e.note = f"median of {len(walls)}"
            return e
    last = e.tried[-1]
    e.status = "no match" if last["status"] == "ok" else last["status"]
    e.setting, e.wall, e.evals, e.rms = last["setting"], last["wall"], last["evals"], \
        last["rms"] or []
    return e


class Runner:
    """A callable ``setting -> (wall, evals, rms, status, t_reached)`` with its duration."""

    def __init__(self, fn, duration):
        self.fn = fn
        self.duration = duration

    def __call__(self, s):
        return self.fn(s)


def reference_rms(name, timing, period, duration, cache):
    """The row's reference: ftoc RK4 at ``REF_DT``. None if it diverges."""
    key = f"{name}|{timing}|{period}|{duration}|{REF_DT}"
    if key in cache:
        return cache[key]

    t0 = time.perf_counter()
    res = _simulate(scenario(name, timing, period, duration, dt=REF_DT, log_every=10000))
    wall = time.perf_counter() - t0
    val = {"rms": list(res.metrics["rms"]) if res.ok else None, "wall": wall,
           "status": res.metrics["status"],
           "fail_time": res.metrics.get("failure", {}).get("time")}
    cache[key] = val
    if cache.get("_path"):
        Path(cache["_path"]).write_text(json.dumps(cache, indent=1))
    return val


def bench_row(name, timing, period, duration, budget, cache, rk4_ladder, rtol_ladder,
              noise, log):
    """Every column of one row."""
    ref = reference_rms(name, timing, period, duration, cache)
    ref_rms = ref["rms"]
    entries = []
    for method in FTOC_METHODS:
        if method == "rk4":
            ladder = [d for d in rk4_ladder
                      if period is None or abs(period / d - round(period / d)) < 1e-9]
        else:
            ladder = rtol_ladder
        run = Runner(lambda s, m=method: run_ftoc(m, name, timing, period, s, duration),
                     duration)
        e = search(f"ftoc {method}", run, ladder, ref_rms)
        e.setting = fmt_setting(method, e.setting)
        entries.append(e)
        log(e)
    for method in SCIPY_METHODS:
        run = Runner(lambda s, m=method: run_peer("scipy", m, name, timing, period, s,
                                                  duration, budget, noise), duration)
        e = search(f"scipy {method}", run, rtol_ladder, ref_rms)
        e.setting = fmt_setting(method, e.setting)
        entries.append(e)
        log(e)
    ok_scipy = [e for e in entries if e.column.startswith("scipy") and e.status == "ok"]
    best = min(ok_scipy, key=lambda e: e.wall).column.split()[1] if ok_scipy else "LSODA"
    run = Runner(lambda s: run_peer("control", best, name, timing, period, s, duration,
                                    budget, noise), duration)
    e = search(f"control ({best})", run, rtol_ladder, ref_rms)
    e.setting = fmt_setting(best, e.setting)
    entries.append(e)
    log(e)
    return ref, entries


def row_label(name, timing, period):
    return f"{name} {timing}" + ("" if period is None else f" {period * 1e3:g} ms")


def markdown(rows):
    """The table as Markdown: one line per row, one cell per column."""
    cols = ["python-control" if e.column.startswith("control") else e.column
            for e in rows[0]["entries"]]
    lines = ["| row | " + " | ".join(cols) + " | best peer / best ftoc |",
             "|" + "---|" * (len(cols) + 2)]
    for r in rows:
        ents = r["entries"]
        ftoc_ok = [e for e in ents if e.column.startswith("ftoc") and e.status == "ok"]
        peer_ok = [e for e in ents if not e.column.startswith("ftoc") and e.status == "ok"]
        bf = min(ftoc_ok, key=lambda e: e.wall) if ftoc_ok else None
        bp = min(peer_ok, key=lambda e: e.wall) if peer_ok else None
        est = ""
        if bp is None:  # every peer timed out: compare with the smallest estimate
            peer_to = [e for e in ents if not e.column.startswith("ftoc")
                       and e.status == "timeout"]
            bp = min(peer_to, key=lambda e: e.wall) if peer_to else None
            est = " (vs estimates)"
        cells = []
        for e in ents:
            setting = e.setting
            if e.column.startswith("control ("):  # the method python-control ran
                setting = e.column[len("control ("):-1] + ", " + setting
            if e.status == "ok":
                c = f"{e.wall:.3g} s, {e.evals:,} f ({setting})"
                if bp is not None:
                    c += f", x{e.wall / bp.wall:.2g}"
                if e is bf:
                    c = f"**{c}** [ftoc best]"
                if e is bp:
                    c = f"**{c}** [peer best]"
            elif e.status == "timeout":
                c = f"~{e.wall:.3g} s (timeout, est.)"
            elif e.status == "diverged":
                c = f"diverged {e.wall:.3g} s ({e.note})"
            else:
                c = f"{e.status} {e.wall:.3g} s ({setting})"
            cells.append(c)
        speed = f"{bp.wall / bf.wall:.3g}{est}" if bf and bp else "n/a"
        ref = r["reference"]
        lab = r["label"] + ("" if ref["rms"] else " (reference diverged)")
        lines.append(f"| {lab} | " + " | ".join(cells) + f" | {speed} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="0.3 s runs of three rows, short ladders, fewer repeats (< 1 min)")
    ap.add_argument("--duration", type=float, default=None, help="override the duration (s)")
    ap.add_argument("--budget", type=float, default=None,
                    help="wall-clock budget per peer run (s); default 120, quick 2")
    ap.add_argument("--rows", default=None,
                    help="comma-separated rows, e.g. 'BC:continuous,FBCST:sampled:1e-4'")
    ap.add_argument("--out", default=None, help="write the table as JSON here")
    ap.add_argument("--ref-cache", default=None, help="JSON file caching reference runs")
    ap.add_argument("--skip-checks", action="store_true")
    ap.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                    help="print the Markdown table of earlier --out files and exit")
    args = ap.parse_args(argv)
    if args.merge:
        merged = []
        for f in args.merge:
            for r in json.loads(Path(f).read_text())["rows"]:
                r["entries"] = [Entry(**e) for e in r["entries"]]
                merged.append(r)
        print(markdown(merged))
        return
    warnings.filterwarnings("ignore", category=RuntimeWarning)  # overflow on diverging trials

    global REPEAT_BELOW
    duration = args.duration or (0.3 if args.quick else 30.0)
    if args.quick:
        REPEAT_BELOW = 0.1
    budget = args.budget or (2.0 if args.quick else 120.0)
    if args.rows:
        rows = []
        for spec in args.rows.split(","):
            parts = spec.split(":")
            rows.append((parts[0], parts[1], float(parts[2]) if len(parts) > 2 else None))
    elif args.quick:
        rows = [("BC", "continuous", None), ("Proposed", "continuous", None),
                ("BC", "sampled", 1e-4)]
    else:
        rows = [(c, t, p) for t, p in TIMINGS for c in CONTROLLERS]
    rk4_ladder = RK4_LADDER
    rtol_ladder = RTOL_LADDER[:3] if args.quick else RTOL_LADDER

    import ftoc

    t_start = time.perf_counter()
    print(f"ftoc {getattr(ftoc, '__version__', '?')}, duration {duration:g} s, peer budget "
          f"{budget:g} s; shared 2-core machine: figures are noisy", flush=True)
    # warm-up: JIT compilation (or cache load) of every ftoc path, outside the timings
    for m in FTOC_METHODS:
        for t, p in TIMINGS[:2]:
            ftoc.simulate(scenario("Proposed", t, p, 0.01, dt=1e-4,
                                   **({} if m == "rk4" else {"integrator": m})))
    checks = {}
    if not args.skip_checks:
        d = check_derivatives()
        print("numpy twin vs ftoc, f(t, x) at 20 random states (max rel / abs difference):")
        for k, (rel, ab) in d.items():
            print(f"  {k:9s} rel {rel:.2e}  abs {ab:.2e}")
        t_chk = 0.01 if args.quick else 0.05
        tr = check_trajectories(t_chk)
        print(f"numpy twin (DOP853 rtol 1e-12) vs ftoc RK4 dt 1e-6, {t_chk:g} s, max |dq| "
              "(rad):")
        for k, v in tr.items():
            print(f"  {k:9s} {v:.2e}")
        checks = {"derivatives": d, "trajectories": tr}
        sys.stdout.flush()

    cache = {}
    if args.ref_cache and Path(args.ref_cache).exists():
        cache = json.loads(Path(args.ref_cache).read_text())
    if args.ref_cache:
        cache["_path"] = args.ref_cache
    noise = noise_table(max(duration, 30.0))
    out_rows = []

    def save():
        if args.out:
            data = {"duration": duration, "budget": budget, "checks": checks,
                    "rows": [{"label": r["label"], "reference": r["reference"],
                              "entries": [e.__dict__ for e in r["entries"]]}
                             for r in out_rows]}
            Path(args.out).write_text(json.dumps(data, indent=1, default=str))
        if args.ref_cache:
            Path(args.ref_cache).write_text(json.dumps(cache, indent=1))

    for name, timing, period in rows:
        label = row_label(name, timing, period)
        print(f"\n== {label}", flush=True)

        def log(e):
            ratio = ""
            print(f"  {e.column:16s} {e.status:9s} {e.wall:9.3g} s {e.evals:>11,} f  "
                  f"{e.setting:12s} {e.note} {ratio}", flush=True)

        ref, entries = bench_row(name, timing, period, duration, budget, cache, rk4_ladder,
                                 rtol_ladder, noise, log)
        print(f"  reference (ftoc rk4 dt={REF_DT:g}): {ref['status']}, rms {ref['rms']}, "
              f"{ref['wall']:.3g} s", flush=True)
        peer_ok = [e for e in entries if not e.column.startswith("ftoc") and e.status == "ok"]
        if peer_ok:
            bp = min(peer_ok, key=lambda e: e.wall)
            for e in entries:
                if e.status == "ok":
                    print(f"  {e.column:16s} x{e.wall / bp.wall:.3g} of the fastest peer "
                          f"({bp.column})")
        out_rows.append({"label": label, "reference": ref, "entries": entries})
        save()
    print("\n" + markdown(out_rows))
    print(f"\nbenchmark wall time {time.perf_counter() - t_start:.0f} s")
    save()


if __name__ == "__main__":
    main()
