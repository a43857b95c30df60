"""ftoc's compiled loop against hand-written C of the same algorithm: the floor per step.

The Section IV scenario (``ftoc.paper.paper_scenario``: 3-DOF arm, friction, 100 N force
from 15 s, 80 % efficiency, |u| <= 2000 N.m, no noise; continuous timing, RK4 at
dt = 1e-4 s, 30 s = 300,000 steps) with BC and with the proposed controller and its NESO.
``benchmarks/c_floor.c`` is the same loop in C (what it leaves out, and why that does not
change its output, is in its header); this script builds it with gcc (``-O2
-march=native -ffp-contract=off``: the host's vector units, no fused multiply-add, as
numba's default) into a shared library, fed ftoc's own packed parameter vectors, and:

* **checks** the C output against ftoc's: the final state (q, qd and the NESO's states)
  and, per joint, the sum of e^2 over the RMS window, the steps outside the bounds, the
  largest |e| and e / bound;
* **times** the two alternated in one process (``--rounds`` rounds of one 30 s run each:
  ``run_prepared``, the loop with its chunks as ``simulate`` runs it, against the C run),
  wall clock and thread CPU time, with the load average;
* ``--callgrind``: **instructions per step** under ``valgrind --tool=callgrind``
  (repeatable whatever the load).  valgrind does not emulate AVX-512, and numba keys its
  cache on the CPU it compiles for, so both codes are compiled for one instruction set that
  valgrind runs (``--cg-isa``, default haswell: AVX2, no FMA contraction): numba through
  ``NUMBA_CPU_NAME`` / ``NUMBA_CPU_FEATURES`` (its cache warmed by a native child first,
  as valgrind's own CPUID would miss it and recompile), gcc through ``-march``.  A child
  process under valgrind advances each run,
  uninstrumented, to the start of a window, then counts the instructions of ``--cg-steps``
  steps of ftoc's compiled kernel and of the C, the collection switched on around each
  window only (client requests through a small C helper).  Two windows: from step 1,000
  (no force) and from step 200,000 (force on).

    PYTHONPATH=src nice -n 5 python benchmarks/bench_c_floor.py [--rounds 5] [--callgrind]

Targets (docs/performance.md, "The C floor"): BC within 1.3x of its floor, the proposed
controller within 1.5x.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from callgrind_dumps import callgrind_windows  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
C_SOURCE = Path(__file__).resolve().parent / "c_floor.c"
CFLAGS = ["-O2", "-march=native", "-ffp-contract=off", "-fPIC", "-shared"]
CONTROLLERS = ("BC", "Proposed")
WINDOWS = (1_000, 200_000)

TOGGLE_C = r"""
#include <valgrind/callgrind.h>
void bench_start(void) { CALLGRIND_START_INSTRUMENTATION; }
void bench_toggle(void) { CALLGRIND_TOGGLE_COLLECT; }
void bench_dump(const char *name) { CALLGRIND_DUMP_STATS_AT(name); }
"""


class CModel(ctypes.Structure):
    _fields_ = [(name, ctypes.POINTER(ctypes.c_double)) for name in
                ("ref_fp", "fun_fp", "nom_fp", "true_fp", "plant_p", "ctrl_p", "obs_p")] + \
               [("force_t", ctypes.c_double), ("force_v", ctypes.c_double * 3)]


def defines() -> list[str]:
    """The block offsets of ftoc's Layouts, as -D flags for c_floor.c."""
    from ftoc.controllers.bc import BC_PARAMS
    from ftoc.controllers.fbcst import FBCST_PARAMS
    from ftoc.funnel import FUNNEL_PARAMS
    from ftoc.observers import NESO_PARAMS
    from ftoc.plant import PLANT_PARAMS
    from ftoc.reference import SINES_PARAMS

    d = {}
    (d["REF_OFF"],) = SINES_PARAMS.blocks()
    d["REF_NB"] = SINES_PARAMS.nblocks
    d["REF_AMP"], d["REF_OMEGA"], d["REF_PHASE"] = SINES_PARAMS.term_blocks()
    (d["FUN_R0L"], d["FUN_RIL"], d["FUN_RATEL"], d["FUN_R0U"], d["FUN_RIU"],
     d["FUN_RATEU"]) = FUNNEL_PARAMS.blocks()
    d["PL_FB"], d["PL_FC"], d["PL_FPSI"], d["PL_KAPPA"], d["PL_UMAX"] = PLANT_PARAMS.blocks()
    d["PL_ONSET"], d["PL_SIGN"] = PLANT_PARAMS.scalar_index()
    d["PL_NB"] = PLANT_PARAMS.nblocks
    d["BC_K1"], d["BC_K2"] = BC_PARAMS.blocks()
    d["FB_K10"], d["FB_K11"], d["FB_K20"], d["FB_K21"], d["FB_BETA"] = FBCST_PARAMS.blocks()
    d["FB_ZREG"], d["FB_GUARD"], _ = FBCST_PARAMS.scalar_index()
    d["FB_NB"] = FBCST_PARAMS.nblocks
    d["NE_GAMMA"], d["NE_EPS"], d["NE_LAM"] = NESO_PARAMS.blocks()
    return [f"-D{k}={v}" for k, v in d.items()]


def build(tmp: Path, isa: str = "native") -> Path:
    """Compile c_floor.c for ``-march=isa`` into a shared library in ``tmp``."""
    lib = tmp / f"c_floor_{isa}.so"
    flags = [f if f != "-march=native" else f"-march={isa}" for f in CFLAGS]
    subprocess.run(["gcc", *flags, *defines(), "-o", str(lib), str(C_SOURCE), "-lm"],
                   check=True)
    return lib


class Case:
    """One controller's prepared ftoc run and its C twin."""

    def __init__(self, name: str, lib: ctypes.CDLL, scenario=None):
        from ftoc.engines.native import entry, start
        from ftoc.loop import prepare
        from ftoc.paper import paper_scenario

        self.name = name
        self.pr = pr = prepare(scenario if scenario is not None else paper_scenario(name))
        m = pr.model
        assert m.ref_ip[-1] == 1 and m.force_t.shape == (1,), "one sine term, one force step"
        assert not np.any(m.noise), "the floor has no measurement noise"
        assert np.all(m.act_p[:pr.n] == 1.0) and np.all(np.isinf(m.act_p[pr.n:2 * pr.n])), \
            "the floor's actuator is the identity (k_tv = 1, no voltage limit)"
        self._keep = [np.ascontiguousarray(a, dtype=np.float64) for a in
                      (m.ref_fp, m.fun_fp, m.nom_fp, m.true_fp, m.plant_p, m.ctrl_p, m.obs_p)]
        ptrs = [a.ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for a in self._keep]
        self.cm = CModel(*ptrs, float(m.force_t[0]),
                         (ctypes.c_double * 3)(*map(float, m.force_v[0])))
        self.cfun = getattr(lib, "bc_run" if name == "BC" else "proposed_run")
        self.cfun.restype = ctypes.c_long
        self.cfun.argtypes = [ctypes.POINTER(CModel), ctypes.c_void_p, ctypes.c_long,
                              ctypes.c_long, ctypes.c_long, ctypes.c_double, ctypes.c_long,
                              ctypes.c_long, ctypes.c_void_p]
        self.nx = m.act_off
        d, log, stats = start(pr)
        self.X0 = d.X[:self.nx].copy()
        self.kernel = entry(pr, d, log, stats)

    # -- ftoc
    def ftoc_start(self):
        from ftoc.engines.native import start
        return start(self.pr)

    def ftoc_advance(self, state, steps: int) -> None:
        from ftoc.engines.native import advance
        advance(self.pr, *state, steps, self.kernel)

    # -- C
    def c_start(self):
        return [self.X0.copy(), np.zeros(4 * 3 + 1), 0]

    def c_advance(self, state, steps: int) -> None:
        X, st, k0 = state
        pr = self.pr
        k1 = min(k0 + steps, pr.nsteps + 1)
        r = self.cfun(ctypes.byref(self.cm), X.ctypes.data, k0, k1, pr.nsteps, pr.dt,
                      pr.rms_k0, pr.rms_k1, st.ctypes.data)
        if r < 0:
            raise RuntimeError(f"{self.name}: the C floor failed at step {-r - 1}")
        state[2] = r


def ulps(a: float, b: float) -> int:
    """Distance in units in the last place between two finite doubles."""
    ia, ib = (int(np.float64(x).view(np.int64)) for x in (a, b))
    ia = ia if ia >= 0 else -(ia & 0x7FFFFFFFFFFFFFFF)
    ib = ib if ib >= 0 else -(ib & 0x7FFFFFFFFFFFFFFF)
    return abs(ia - ib)


def compare(case: Case) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Run ftoc and the C floor over the whole run: (what, ftoc's, C's) for each output."""
    from ftoc.record import (
        _STB,
        ST_MAX_ABS_E,
        ST_MAX_RATIO,
        ST_RMS_COUNT,
        ST_SUM_E2,
        ST_VIOL_STEPS,
    )

    n = case.pr.n
    f = case.ftoc_start()
    case.ftoc_advance(f, case.pr.nsteps + 1)
    c = case.c_start()
    case.c_advance(c, case.pr.nsteps + 1)
    fs = f[2]

    def blk(b):
        return fs[b * n:b * n + n]

    return [("final state X", f[0].X[:case.nx].copy(), c[0][:case.nx]),
            ("sum e^2 (RMS window)", blk(ST_SUM_E2), c[1][:n]),
            ("steps outside the bounds", blk(ST_VIOL_STEPS), c[1][n:2 * n]),
            ("max |e|", blk(ST_MAX_ABS_E), c[1][2 * n:3 * n]),
            ("max e / bound", blk(ST_MAX_RATIO), c[1][3 * n:4 * n]),
            ("RMS window steps", fs[_STB * n + ST_RMS_COUNT:_STB * n + ST_RMS_COUNT + 1],
             c[1][4 * n:])]


def check(case: Case) -> None:
    """Print the C output against ftoc's, component by component."""
    pairs = compare(case)
    print(f"{case.name}: the C floor against ftoc, {case.pr.nsteps} steps")
    for label, a, b in pairs:
        same = np.array_equal(a, b)
        rel = float(np.max(np.abs(a - b) / np.maximum(np.abs(a), 1e-300)))
        u = max(ulps(x, y) for x, y in zip(a, b, strict=True))
        print(f"  {label:26s} {'bit-identical' if same else 'DIFFERS'}"
              + ("" if same else f" (largest relative difference {rel:.1e}, {u} ulp)"))
    sum_e2, count = pairs[1][1], pairs[5][1][0]
    print(f"  RMS e (rad) {np.array2string(np.sqrt(sum_e2 / count), precision=4)}")


def cpu() -> float:
    return time.thread_time()


def timing(cases: list[Case], rounds: int) -> None:
    """ftoc's run_prepared and the C run alternated, ``rounds`` times per controller."""
    from ftoc.engines.native import run_prepared

    load0 = os.getloadavg()
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    res: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for case in cases:
        run_prepared(case.pr)  # warm
        for _ in range(rounds):
            for who in ("ftoc", "C"):
                w0, c0 = time.perf_counter(), cpu()
                if who == "ftoc":
                    run_prepared(case.pr)
                else:
                    case.c_advance(case.c_start(), case.pr.nsteps + 1)
                res.setdefault((case.name, who), []).append(
                    (time.perf_counter() - w0, cpu() - c0))
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    load1 = os.getloadavg()
    print(f"\nTime per step (us), {rounds} alternated rounds of one 30 s run each; load average "
          f"before {' '.join(f'{x:.2f}' for x in load0)}, after "
          f"{' '.join(f'{x:.2f}' for x in load1)}; process CPU "
          f"{ru1.ru_utime - ru0.ru_utime:.1f} s user + {ru1.ru_stime - ru0.ru_stime:.1f} s sys")
    print("| controller | code | CPU median | CPU min | wall median | CPU median ratio | "
          "CPU min ratio |")
    print("|---|---|---|---|---|---|---|")
    for case in cases:
        steps = case.pr.nsteps
        per = {w: np.array(res[(case.name, w)]) / steps * 1e6 for w in ("ftoc", "C")}
        for w in ("ftoc", "C"):
            wall, cp = per[w][:, 0], per[w][:, 1]
            ratio = (f"{np.median(per['ftoc'][:, 1]) / np.median(cp):.2f} | "
                     f"{per['ftoc'][:, 1].min() / cp.min():.2f}") if w == "C" else " | "
            print(f"| {case.name} | {w} | {np.median(cp):.3f} | {cp.min():.3f} | "
                  f"{np.median(wall):.3f} | {ratio} |")


# ------------------------------------------------------------------------------ callgrind
def callgrind_parent(a, tmp: Path) -> None:
    (tmp / "toggle.c").write_text(TOGGLE_C)
    subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-o", str(tmp / "toggle.so"),
                    str(tmp / "toggle.c")], check=True)
    lib = build(tmp, a.cg_isa)
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), NUMBA_CPU_NAME=a.cg_isa,
               NUMBA_CPU_FEATURES="")
    child = [sys.executable, __file__, "--cg-child", str(tmp / "toggle.so"), "--cg-lib",
             str(lib), "--cg-steps", str(a.cg_steps)]
    t0 = time.perf_counter()
    subprocess.run([*child, "--cg-warm"], check=True, env=env)  # numba's cache for the ISA
    print(f"\n(numba's loops for {a.cg_isa} compiled or loaded natively in "
          f"{time.perf_counter() - t0:.0f} s)")
    cmd = ["valgrind", "--tool=callgrind", "--instr-atstart=no", "--collect-atstart=no",
           f"--callgrind-out-file={tmp}/cg.out", *child]
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    run = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if run.returncode != 0:
        sys.exit(f"valgrind failed:\n{run.stdout}\n{run.stderr[-3000:]}")
    ir: dict[tuple[str, str, str], int] = {}
    for (ctrl, who, win), count in callgrind_windows(f"{tmp}/cg.out*"):
        ir[(ctrl, who, win)] = count
    print(f"\nInstructions per step (callgrind, {a.cg_steps} steps per window, both codes "
          f"for -march={a.cg_isa}; dumps in {tmp}; valgrind's "
          f"wall time {time.perf_counter() - t0:.0f} s, load average before "
          f"{' '.join(f'{x:.2f}' for x in load0)})")
    print("| controller | window from step | ftoc | C floor | ratio |")
    print("|---|---|---|---|---|")
    for ctrl in CONTROLLERS:
        for win in map(str, WINDOWS):
            fi = ir[(ctrl, "ftoc", win)] / a.cg_steps
            ci = ir[(ctrl, "C", win)] / a.cg_steps
            print(f"| {ctrl} | {win} | {fi:.0f} | {ci:.0f} | {fi / ci:.2f} |")


def callgrind_child(a) -> None:
    tg = ctypes.CDLL(a.cg_child)
    tg.bench_dump.argtypes = [ctypes.c_char_p]
    lib = ctypes.CDLL(a.cg_lib)
    cases = [Case(name, lib) for name in CONTROLLERS]
    if a.cg_warm:
        for case in cases:
            case.ftoc_advance(case.ftoc_start(), 10)
        return
    states = {}
    for case in cases:  # uninstrumented: compile/load, then advance to each window
        for win in WINDOWS:
            f = case.ftoc_start()
            case.ftoc_advance(f, win)
            c = case.c_start()
            case.c_advance(c, win)
            case.ftoc_advance(case.ftoc_start(), 10)  # every path touched once
            states[(case.name, win)] = (f, c)
    tg.bench_start()
    tg.bench_dump(b"startup")
    for case in cases:
        for win in WINDOWS:
            f, c = states[(case.name, win)]
            for who in ("ftoc", "C"):
                tg.bench_toggle()
                if who == "ftoc":
                    case.ftoc_advance(f, a.cg_steps)
                else:
                    case.c_advance(c, a.cg_steps)
                tg.bench_toggle()
                tg.bench_dump(f"{case.name}|{who}|{win}".encode())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=5, help="alternated timing rounds")
    ap.add_argument("--no-time", action="store_true", help="skip the timing")
    ap.add_argument("--no-check", action="store_true",
                    help="skip the check against ftoc (and, with --no-time, the native run)")
    ap.add_argument("--callgrind", action="store_true", help="instructions per step")
    ap.add_argument("--cg-steps", type=int, default=5000, help="steps per callgrind window")
    ap.add_argument("--cg-isa", default="haswell",
                    help="the instruction set both codes are compiled for under callgrind")
    ap.add_argument("--cg-child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--cg-warm", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--cg-lib", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.cg_child:
        callgrind_child(a)
        return
    tmp = Path(tempfile.mkdtemp(prefix="bench_c_floor_"))
    lib_path = build(tmp)
    gcc = subprocess.run(["gcc", "--version"], capture_output=True, text=True).stdout
    print(f"C floor: {gcc.splitlines()[0]}, {' '.join(CFLAGS[:3])}")
    lib = ctypes.CDLL(str(lib_path))
    if not (a.no_check and a.no_time):
        cases = [Case(name, lib) for name in CONTROLLERS]
        for case in ([] if a.no_check else cases):
            check(case)
        if not a.no_time:
            timing(cases, a.rounds)
    if a.callgrind:
        callgrind_parent(a, tmp)


if __name__ == "__main__":
    main()
