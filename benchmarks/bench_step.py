"""Time per ``SteppingController.step()`` call: p50, p99 and max over 1e5 calls.

For a real-time loop the worst case matters, not the mean: a 1 kHz controller needs every
call well under 1 ms.  Each call is timed alone with ``time.perf_counter_ns`` and
``time.thread_time_ns`` (the Python call, argument checks, the compiled sample, the
observer step, the delay queue, the returned array), after 1000 warm-up calls; Python's
garbage collector is left on, as a user's loop would have it.  The measured position fed in
is the reference plus a small offset, so that the law does real work (no early exits).

Two ways of calling are measured, alternated in rounds within each case:

* ``step()``: returns a new array per call (the default);
* ``step(out=buf)``: writes into the caller's buffer (the allocation-free loop);

and, with ``--before REV``, the ``SteppingController`` of that git revision (its
``src/ftoc/stepping.py`` loaded beside today's, on today's kernels) as a third, so that a
change is compared with the code before it in one run, on one machine load.  The load
average and the process's CPU time are printed: on a shared machine the wall-clock tails
are other processes' time slices, the thread's CPU time is the controller's.

``--callgrind`` runs the same calls under ``valgrind --tool=callgrind`` and prints the
instructions per call (repeatable whatever the load): collection is switched on around
each block of calls only (a client request through a small C helper compiled with gcc),
and the instructions of the bare loop (the same indexing, no call) are subtracted.

    PYTHONPATH=src nice -n 5 python benchmarks/bench_step.py [--calls 100000] [--before main]
    PYTHONPATH=src nice -n 5 python benchmarks/bench_step.py --callgrind [--before main]

Robots: the paper's 3-DOF arm (``scenarios/paper_reproduction.toml``) and the Panda
(``scenarios/panda.toml``, needs the ``urdf`` extra).
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ftoc.scenario import controller_for, load_scenario
from ftoc.sensors import Encoder
from ftoc.stepping import SteppingController

sys.path.insert(0, str(Path(__file__).resolve().parent))
from callgrind_dumps import callgrind_windows  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TS = 1e-3
WARM = 1000

#: (label, controller type, observer discretisation, rate, delay, encoder)
CASES = (
    ("FBCST", "fbcst", None, 1, 0, False),
    ("proposed, euler", "proposed", "euler", 1, 0, False),
    ("proposed, zoh, encoder, delay 1", "proposed", "zoh", 1, 1, True),
    ("proposed, rk4 m = 4", "proposed", "rk4", 4, 0, False),
)
ROBOTS = (("3-DOF arm", ROOT / "scenarios" / "paper_reproduction.toml"),
          ("Panda (7)", ROOT / "scenarios" / "panda.toml"))


def stepping_class_of(rev: str):
    """``SteppingController`` as it was at git revision ``rev`` (its module loaded under
    another name; it imports today's kernels, which the step API does not change)."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:src/ftoc/stepping.py"],
                         check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp(prefix="bench_step_")) / "stepping_before.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("ftoc_stepping_before", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.SteppingController


class Variant:
    """One way of calling step() on its own controller, resumable block by block."""

    def __init__(self, name, cls, sc, c, case, calls, use_out):
        _, _, _, _, delay, encoder = case
        n = sc.robot.n
        umax = np.broadcast_to(np.asarray(sc.plant.saturation, dtype=float), (n,)).copy()
        self.name = name
        self.ctrl = cls(c, sc.robot, sc.reference, sc.funnel, sample_period=TS,
                        saturation=umax, delay=delay, encoder=Encoder() if encoder else None)
        total = WARM + calls
        self.ts = np.arange(total) * TS
        # the measurement: the reference plus 1 mrad (computed before, untimed)
        self.qs = np.ascontiguousarray(sc.reference.evaluate(self.ts)[:, 0, :] + 1e-3)
        self.qd = np.zeros(n)
        self.out = np.empty(n) if use_out else None
        self.ctrl.reset(self.qs[0])
        self.k = 0
        self.wall = np.empty(calls)
        self.cpu = np.empty(calls)
        self.run(WARM, timed=False)

    def run(self, count: int, timed: bool = True) -> None:
        """``count`` more calls, each timed alone (wall clock and this thread's CPU)."""
        pc, tc = time.perf_counter_ns, time.thread_time_ns
        step, ts, qs, qd, out = self.ctrl.step, self.ts, self.qs, self.qd, self.out
        wall, cpu = self.wall, self.cpu
        k0 = self.k
        if out is None:
            for k in range(k0, k0 + count):
                t, q = ts[k], qs[k]
                c0 = tc()
                t0 = pc()
                step(t, q, qd)
                t1 = pc()
                c1 = tc()
                if timed:
                    wall[k - WARM] = t1 - t0
                    cpu[k - WARM] = c1 - c0
        else:
            for k in range(k0, k0 + count):
                t, q = ts[k], qs[k]
                c0 = tc()
                t0 = pc()
                step(t, q, qd, out=out)
                t1 = pc()
                c1 = tc()
                if timed:
                    wall[k - WARM] = t1 - t0
                    cpu[k - WARM] = c1 - c0
        self.k += count

    def loop(self, count: int, call: bool) -> None:
        """``count`` calls without the clocks (for callgrind); ``call=False``: the bare loop."""
        step, ts, qs, qd, out = self.ctrl.step, self.ts, self.qs, self.qd, self.out
        k0 = self.k
        if not call:  # (the same rows again: the controller's state does not move)
            for k in range(WARM, WARM + count):
                t, q = ts[k], qs[k]
        elif out is None:
            for k in range(k0, k0 + count):
                t, q = ts[k], qs[k]
                step(t, q, qd)
        else:
            for k in range(k0, k0 + count):
                t, q = ts[k], qs[k]
                step(t, q, qd, out=out)
        if call:
            self.k += count


def variants(sc, case, calls, before):
    label, typ, disc, rate, _, _ = case
    c = controller_for(typ, sc.controller, n=sc.robot.n)
    if disc is not None:
        c = replace(c, observer=replace(c.observer, discretisation=disc, rate=rate))
    vs = []
    if before is not None:
        vs.append(Variant("before: step()", before, sc, c, case, calls, False))
    vs.append(Variant("step()", SteppingController, sc, c, case, calls, False))
    vs.append(Variant("step(out=)", SteppingController, sc, c, case, calls, True))
    return vs


def load_robots(only_arm: bool):
    for rname, path in ROBOTS[:1] if only_arm else ROBOTS:
        try:
            yield rname, load_scenario(path)
        except Exception as err:  # the urdf extra missing: say so, go on
            print(f"| {rname} | skipped: {err} | | | | | |")


def timing(a, before) -> None:
    print(f"{a.calls} calls per case and way of calling, alternated in {a.rounds} rounds, "
          f"Ts = {TS * 1e3:g} ms; us per step() call: wall clock (perf_counter) and, in "
          f"brackets, the thread's CPU time (thread_time: without the time the OS gave to "
          f"other processes; it includes the two clock reads)")
    print(f"load average at the start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}\n")
    print("| robot | controller | call | p50 | p99 | max | mean |")
    print("|---|---|---|---|---|---|---|")
    block = a.calls // a.rounds
    for rname, sc in load_robots(a.arm_only):
        for case in CASES:
            vs = variants(sc, case, block * a.rounds, before)
            for r in range(a.rounds):  # alternated, the order rotated from round to round
                for v in vs[r % len(vs):] + vs[:r % len(vs)]:
                    v.run(block)
            for v in vs:
                w, c = v.wall * 1e-3, v.cpu * 1e-3
                cells = [f"{f(w):.2f} ({f(c):.2f})" for f in
                         (lambda x: np.percentile(x, 50), lambda x: np.percentile(x, 99),
                          np.max, np.mean)]
                print(f"| {rname} | {case[0]} | {v.name} | " + " | ".join(cells) + " |",
                      flush=True)
    t = os.times()
    print(f"\nload average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"this process's CPU time: user {t.user:.1f} s + sys {t.system:.1f} s")


# --- instruction counts under callgrind -------------------------------------------------
TOGGLE_C = r"""
#include <valgrind/callgrind.h>
void bench_start(void) { CALLGRIND_START_INSTRUMENTATION; }
void bench_toggle(void) { CALLGRIND_TOGGLE_COLLECT; }
void bench_dump(const char *name) { CALLGRIND_DUMP_STATS_AT(name); }
"""


def callgrind_parent(a) -> None:
    """Run this script under callgrind (child mode) and print instructions per call."""
    tmp = Path(tempfile.mkdtemp(prefix="bench_step_cg_"))
    (tmp / "toggle.c").write_text(TOGGLE_C)
    subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-o", str(tmp / "toggle.so"),
                    str(tmp / "toggle.c")], check=True)
    cmd = ["valgrind", "--tool=callgrind", "--instr-atstart=no", "--collect-atstart=no",
           f"--callgrind-out-file={tmp}/cg.out", sys.executable, __file__, "--cg-child",
           str(tmp / "toggle.so"), "--cg-calls", str(a.cg_calls), "--rounds", str(a.rounds)]
    if a.before:
        cmd += ["--before", a.before]
    if a.arm_only:
        cmd += ["--arm-only"]
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    child = subprocess.run(cmd, capture_output=True, text=True,
                           env=dict(os.environ, PYTHONPATH=str(ROOT / "src")))
    if child.returncode != 0:
        sys.exit(f"valgrind failed:\n{child.stdout}\n{child.stderr[-3000:]}")
    report_callgrind(tmp, a, time.perf_counter() - t0, load0)


def report_callgrind(tmp: Path, a, wall: float, load0) -> None:
    """The table of instructions per call from the dumps of a callgrind child in ``tmp``."""
    # every dump is one block: its name says (robot | case | call | round), its totals Ir
    ir: dict[tuple, list[int]] = {}
    for fields, count in callgrind_windows(f"{tmp}/cg.out*"):
        ir.setdefault(tuple(fields[:3]), []).append(count)
    print(f"instructions per step() call (callgrind, {a.cg_calls} calls per block, "
          f"{a.rounds} alternated rounds, the bare loop's instructions subtracted; the lowest "
          f"and highest round); valgrind's wall time {wall:.0f} s, load "
          f"average before {' '.join(f'{x:.2f}' for x in load0)}\n")
    names = (["before: step()"] if a.before else []) + ["step()", "step(out=)"]
    print("| robot | controller | " + " | ".join(names) + " | the copy: step() - step(out=) |"
          + (" out= against before |" if a.before else ""))
    print("|---|---|" + "---|" * (len(names) + 1 + bool(a.before)))
    cases = list(dict.fromkeys(k[:2] for k in ir))
    for rc in cases:
        bare = np.array(ir[rc + ("bare loop",)]) / a.cg_calls
        per = {v: np.array(ir[rc + (v,)]) / a.cg_calls - bare for v in names}
        cells = [f"{per[v].min():.0f}-{per[v].max():.0f}" if np.ptp(per[v]) >= 1
                 else f"{per[v].min():.0f}" for v in names]
        mean = {v: per[v].mean() for v in names}
        cells.append(f"{mean['step()'] - mean['step(out=)']:+.0f}")
        if a.before:
            b = mean["before: step()"]
            d = mean["step(out=)"] - b
            cells.append(f"{d:+.0f} ({d / b * 100:+.1f} %)")
        print(f"| {rc[0]} | {rc[1]} | " + " | ".join(cells) + " |")


def callgrind_child(a, before) -> None:
    lib = ctypes.CDLL(a.cg_child)
    lib.bench_dump.argtypes = [ctypes.c_char_p]
    n = a.cg_calls
    # every controller built (and its kernel loaded) before the instrumentation starts
    blocks = [(rname, case, variants(sc, case, (n + 10) * a.rounds, before))
              for rname, sc in load_robots(a.arm_only) for case in CASES]
    lib.bench_start()
    for rname, case, vs in blocks:
        for r in range(a.rounds):
            for v in vs[r % len(vs):] + vs[:r % len(vs)] + [None]:
                w = vs[0] if v is None else v
                w.loop(10, call=v is not None)  # (the instrumented code translated)
                lib.bench_toggle()
                w.loop(n, call=v is not None)
                lib.bench_toggle()
                name = "bare loop" if v is None else v.name
                lib.bench_dump(f"{rname}|{case[0]}|{name}|{r}".encode())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=100_000,
                    help="timed calls per case and way of calling")
    ap.add_argument("--rounds", type=int, default=None,
                    help="alternated blocks per case (default 10; 2 under --callgrind)")
    ap.add_argument("--before", default=None, metavar="REV",
                    help="also time the SteppingController of this git revision")
    ap.add_argument("--arm-only", action="store_true", help="the 3-DOF arm only")
    ap.add_argument("--callgrind", action="store_true",
                    help="instructions per call under valgrind's callgrind")
    ap.add_argument("--cg-calls", type=int, default=2000, help="calls per callgrind block")
    ap.add_argument("--cg-child", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.rounds is None:
        a.rounds = 2 if a.callgrind or a.cg_child else 10
    if a.callgrind:
        callgrind_parent(a)
        return
    before = stepping_class_of(a.before) if a.before else None
    if a.cg_child:
        callgrind_child(a, before)
    else:
        timing(a, before)


if __name__ == "__main__":
    main()
