"""The loop driver's cost: warm instructions per step (callgrind) and a cold compile's CPU time.

    nice -n 10 python benchmarks/bench_driver.py --src /tmp/main/src --src src [--callgrind]
        [--cases "rk4,dopri5"] [--cold [--cold-case rk4|error-controlled] [--events]]
        [--kinds 1|plant|0] [--rounds 2]

Each ``--src`` is the ``src`` folder of one version of ftoc (default: this tree's); the
versions are measured alternated, round by round, so that they see the same machine.
``--kinds`` is the children's ``FTOC_STATIC_KINDS`` (default ``1``; ``robot`` is the users'
default, ``plant`` one loop per plant, ``0`` the test suite's generic loop).

``--callgrind``: a child process under ``valgrind --tool=callgrind`` advances each case,
uninstrumented, into its run, then counts the instructions of a window of ``--steps`` steps
(RK4) or accepted steps (dopri5, rodas4) of the compiled loop, the collection switched on
around the window only.  The count is repeatable whatever the load.  As in
``bench_c_floor.py``, numba compiles for one instruction set valgrind runs (``--isa``,
default haswell), its cache warmed by a native child first; every version has its own fresh
numba cache.  Cases (:data:`CASES`, ``--cases`` filters them by name): the Section IV
scenario (``ftoc.paper.paper_scenario``) with BC, the proposed controller and FBCST, each
with RK4 in sampled timing (0.5 ms) and in continuous timing, with dopri5 and with rodas4.
The first, native child of each version compiles them into its fresh cache: its CPU time
(user + sys) is printed.

``--cold``: the CPU time (user + sys) of a child that prepares and runs one kind combination
with ``NUMBA_CACHE_DIR`` at a fresh empty folder, what a first run compiles
(:data:`COLD`): ``rk4``, the proposed controller, continuous, 0.2 s; ``error-controlled``,
BC with dopri5, 0.01 s (the loop that ``tests/_precompile.py`` compiles, with
``--kinds 0``); ``--events`` lists each compiled kernel's own CPU time in the child.

Prints figures; asserts nothing.  The figures of docs/design.md ("One loop driver") come from
this script.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from callgrind_dumps import callgrind_windows  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TOGGLE_C = r"""
#include <valgrind/callgrind.h>
void bench_start(void) { CALLGRIND_START_INSTRUMENTATION; }
void bench_toggle(void) { CALLGRIND_TOGGLE_COLLECT; }
void bench_dump(const char *name) { CALLGRIND_DUMP_STATS_AT(name); }
"""
#: name -> (controller, sim changes, steps into the run before the window): each controller
#: with RK4 in sampled timing (0.5 ms) and in continuous timing, dopri5 and rodas4
CASES = {
    f"{ctrl} {name}": (ctrl, changes, lead)
    for ctrl in ("BC", "Proposed", "FBCST")
    for name, changes, lead in (
        ("rk4 sampled", {"timing": "sampled", "sample_period": 5e-4}, 2_000),
        ("rk4", {}, 2_000),
        ("dopri5", {"integrator": "dopri5"}, 200),
        ("rodas4", {"integrator": "rodas4"}, 100))
}
#: ``--cold`` cases: name -> (controller, sim changes); 0.2 s, or 0.01 s for the
#: error-controlled loop (as tests/_precompile.py compiles it)
COLD = {
    "rk4": ("Proposed", {"duration": 0.2}),
    "error-controlled": ("BC", {"duration": 0.01, "integrator": "dopri5"}),
}


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


# ------------------------------------------------------------------------------ the child
class Runner:
    """One case's prepared run and a function advancing it, with whichever API the version
    of ftoc on the path has (one driver, or main's two kernels)."""

    def __init__(self, name: str):
        from ftoc.engines import native
        from ftoc.loop import prepare
        from ftoc.paper import paper_scenario

        ctrl, changes, self.lead = CASES[name]
        sc = paper_scenario(ctrl)
        sc = sc.with_(sim=replace(sc.sim, duration=2.0, **changes))
        self.pr = pr = prepare(sc)
        self.native = native
        self.old = hasattr(native, "integrate_adaptive")  # main's two drivers
        if self.old and pr.integrator != "rk4":
            self.adaptive_args = native.adaptive_args(pr)

    def start(self):
        from ftoc._jit import entry_point

        pr, nat = self.pr, self.native
        d, log, stats = nat.start(pr)
        if not self.old:
            kern = nat.entry(pr, d, log, stats)
            return lambda steps: nat.advance(pr, d, log, stats, steps, kern)
        if pr.integrator == "rk4":
            kern = entry_point(nat.integrate, (0, 1, pr.nsteps, pr.dt, pr.sub, pr.log_every,
                                               pr.hold_steps, pr.rms_k0, pr.rms_k1, pr.model,
                                               d, log, stats))
            return lambda steps: nat.advance(pr, d, log, stats, steps, kern)
        from ftoc.engines.adaptive import integrate_adaptive

        (method, nsteps, dt, sub, log_every, rtol, atol, max_step, min_step, rms_t0, rms_t1,
         bp_t, bp_row, bp_sample) = self.adaptive_args
        d.fprog[1] = min(dt, max_step)
        args = (method, 1, nsteps, dt, sub, log_every, rtol, atol, max_step, min_step, rms_t0,
                rms_t1, bp_t, bp_row, bp_sample, pr.model, d, log, stats)
        kern = entry_point(integrate_adaptive, args)
        return lambda steps: kern(method, steps, *args[2:])


def child(a) -> None:
    tg = ctypes.CDLL(a.toggle) if a.toggle else None
    runners = {name: Runner(name) for name in _cases(a.cases)}
    ready = {}
    for name, r in runners.items():  # uninstrumented: compile or load, then into the run
        adv = r.start()
        adv(r.lead)
        r.start()(10)  # every path touched once
        ready[name] = adv
    if tg is None:
        return
    tg.bench_dump.argtypes = [ctypes.c_char_p]
    tg.bench_start()
    tg.bench_dump(b"startup")
    for name, adv in ready.items():
        steps = a.steps if runners[name].pr.integrator == "rk4" else a.steps // 10
        tg.bench_toggle()
        adv(steps)
        tg.bench_toggle()
        tg.bench_dump(f"{name}|{steps}".encode())


def _cases(pattern: str | None) -> list[str]:
    """The cases whose name contains one of the comma-separated ``pattern`` (all: None)."""
    if not pattern:
        return list(CASES)
    return [c for c in CASES if any(p.strip() in c for p in pattern.split(","))]


# ------------------------------------------------------------------------------ the parent
def callgrind(srcs: list[str], rounds: int, steps: int, isa: str, tmp: Path,
              reuse: list[str], kinds: str = "1", cases: str | None = None) -> None:
    (tmp / "toggle.c").write_text(TOGGLE_C)
    subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-o", str(tmp / "toggle.so"),
                    str(tmp / "toggle.c")], check=True)
    res: dict[tuple[str, str], list[float]] = {}
    for rnd in range(rounds):
        for si, src in enumerate(srcs):
            cache = tmp / f"cache{si}"
            if src in reuse:  # a version that does not change: its cache is kept
                cache = Path(tempfile.gettempdir()) / "bench_driver_cache" / \
                    re.sub(r"[^A-Za-z0-9]+", "_", f"{src}_{isa}")
            env = dict(os.environ, PYTHONPATH=src, NUMBA_CPU_NAME=isa, NUMBA_CPU_FEATURES="",
                       NUMBA_CACHE_DIR=str(cache), FTOC_STATIC_KINDS=kinds,
                       PYTHONDONTWRITEBYTECODE="1")
            cmd = [sys.executable, __file__, "--child", "--steps", str(steps)]
            if cases:
                cmd += ["--cases", cases]
            if rnd == 0:
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                load0 = _load()
                t0 = time.perf_counter()
                subprocess.run(cmd, check=True, env=env)  # numba's cache for the ISA
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
                print(f"({src}: loops compiled or loaded for {isa}: {cpu:.1f} s CPU, "
                      f"{time.perf_counter() - t0:.0f} s wall, load before {load0}, after "
                      f"{_load()})", flush=True)
            out = tmp / f"cg_{rnd}_{si}"
            out.mkdir()
            load0 = _load()
            t0 = time.perf_counter()
            run = subprocess.run(["valgrind", "--tool=callgrind", "--instr-atstart=no",
                                  "--collect-atstart=no",
                                  f"--callgrind-out-file={out}/cg.out", *cmd, "--toggle",
                                  str(tmp / "toggle.so")], capture_output=True, text=True,
                                 env=env)
            if run.returncode != 0:
                sys.exit(f"valgrind failed:\n{run.stdout}\n{run.stderr[-3000:]}")
            print(f"round {rnd + 1}, {src}: valgrind {time.perf_counter() - t0:.0f} s, load "
                  f"before {load0}", flush=True)
            for (name, n), count in callgrind_windows(f"{out}/cg.out*"):
                res.setdefault((name, src), []).append(count / int(n))
    print(f"\nInstructions per step (callgrind, -march={isa}, FTOC_STATIC_KINDS={kinds}; "
          f"{rounds} alternated rounds)")
    print("| case | " + " | ".join(srcs) + " | ratio (last / first) |")
    print("|---|" + "---|" * (len(srcs) + 1))
    for name in _cases(cases):
        vals = [res[(name, s)] for s in srcs]
        cells = " | ".join("/".join(f"{v:.0f}" for v in vs) for vs in vals)
        print(f"| {name} | {cells} | {min(vals[-1]) / min(vals[0]):.4f} |")


#: ``--cold --events``: numba's compile events timed in the child (CPU s), each kernel's own
#: time (its time less that of the kernels compiled inside it), the largest printed
EVENTS = """
import time
from numba.core import event as _ev
_stack, _own = [], {}
class _L(_ev.Listener):
    def on_start(self, e):
        fn = getattr(e.data.get("dispatcher"), "py_func", None) if e.data else None
        _stack.append([f"{fn.__module__}.{fn.__qualname__}" if fn else "?",
                       time.process_time(), 0.0])
    def on_end(self, e):
        name, t0, inner = _stack.pop()
        dt = time.process_time() - t0
        _own[name] = _own.get(name, 0.0) + dt - inner
        if _stack:
            _stack[-1][2] += dt
_ev.register("numba:compile", _L())
"""
EVENTS_END = """
for _name, _s in sorted(_own.items(), key=lambda x: -x[1])[:12]:
    print(f"    {_s:6.2f} s own CPU  {_name}")
"""


def cold(srcs: list[str], rounds: int, tmp: Path, case: str = "rk4", kinds: str = "1",
         events: bool = False) -> None:
    ctrl, changes = COLD[case]
    code = ((EVENTS if events else "") + "from dataclasses import replace\n"
            "from ftoc.paper import paper_scenario\n"
            "from ftoc.loop import prepare\n"
            "from ftoc.engines import native\n"
            f"sc = paper_scenario({ctrl!r})\n"
            f"sc = sc.with_(sim=replace(sc.sim, rms_window=(0.0, None), **{changes!r}))\n"
            "native.run_prepared(prepare(sc))\n" + (EVENTS_END if events else ""))
    print(f"cold compile of the {case} loop ({ctrl}, {changes}), FTOC_STATIC_KINDS={kinds}")
    res: dict[str, list[float]] = {}
    for rnd in range(rounds):
        for si, src in enumerate(srcs):
            cache = tmp / f"cold_{rnd}_{si}"
            cache.mkdir()
            env = dict(os.environ, PYTHONPATH=src, NUMBA_CACHE_DIR=str(cache),
                       FTOC_STATIC_KINDS=kinds, PYTHONDONTWRITEBYTECODE="1")
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            load0 = _load()
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", code], check=True, env=env)
            wall = time.perf_counter() - t0
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
            res.setdefault(src, []).append(cpu)
            print(f"round {rnd + 1}, {src}: cold compile {cpu:.1f} s CPU, {wall:.1f} s wall, "
                  f"load before {load0}, after {_load()}", flush=True)
    print("\n| version | cold compile CPU (s), each round | min |")
    print("|---|---|---|")
    for src in srcs:
        print(f"| {src} | {' / '.join(f'{x:.1f}' for x in res[src])} | {min(res[src]):.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--src", action="append", help="a version's src folder (repeatable)")
    ap.add_argument("--callgrind", action="store_true", help="instructions per step")
    ap.add_argument("--cold", action="store_true", help="a cold compile's CPU time")
    ap.add_argument("--rounds", type=int, default=2, help="alternated rounds")
    ap.add_argument("--steps", type=int, default=5000, help="RK4 steps per window (the "
                    "error-controlled integrators: a tenth of it, accepted steps)")
    ap.add_argument("--isa", default="haswell", help="the instruction set under callgrind")
    ap.add_argument("--reuse-cache", action="append", default=[], metavar="SRC",
                    help="keep the numba cache of this --src between invocations (a version "
                    "that does not change, such as main's)")
    ap.add_argument("--kinds", default="1", choices=("1", "plant", "robot", "0"),
                    help="FTOC_STATIC_KINDS of the children (default 1: one loop per kind; "
                    "robot: the users' default)")
    ap.add_argument("--cases", default=None, help="--callgrind: only the cases whose name "
                    "contains one of these comma-separated strings")
    ap.add_argument("--cold-case", default="rk4", choices=tuple(COLD),
                    help="--cold: the loop compiled")
    ap.add_argument("--events", action="store_true", help="--cold: each compiled kernel's "
                    "own CPU time (numba's compile events), the largest twelve")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--toggle", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        child(a)
        return
    srcs = [str(Path(s).resolve()) for s in (a.src or [str(ROOT / "src")])]
    tmp = Path(tempfile.mkdtemp(prefix="bench_driver_"))
    print(f"load average {_load()}; scratch {tmp}", flush=True)
    if a.callgrind:
        callgrind(srcs, a.rounds, a.steps, a.isa, tmp,
                  [str(Path(s).resolve()) for s in a.reuse_cache], a.kinds, a.cases)
    if a.cold:
        cold(srcs, a.rounds, tmp, a.cold_case, a.kinds, a.events)


if __name__ == "__main__":
    main()
