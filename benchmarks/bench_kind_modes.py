"""The compile and the warm loop of the kind modes (``FTOC_STATIC_KINDS``, ``kind_mode``).

* ``--cold``: a fresh interpreter per mode with an empty numba cache runs the four Section IV
  controllers (BC, FBCST, Proposed, PPC) for 0.05 s each, one after the other, and prints the
  CPU time (user + sys) of each first run: per-kind tags (``1``) compile a loop per
  controller, ``plant`` one loop for the four.
* ``--callgrind``: ``valgrind --tool=callgrind`` counts the instructions per step of a warm
  run in each mode (a run of 0.2 s and one of 1.2 s, the instrumentation switched on around
  each; their difference, per step), independent of the machine's load.  Each mode's loop
  is first compiled (or loaded) outside valgrind for the CPU that valgrind emulates
  (:func:`valgrind_cpu`), so that valgrind loads it from the cache.  ``--cases``: Section IV's
  controllers, or ``V:BC`` / ``V:Proposed`` on Section V's sampled hydraulic bench.

    PYTHONPATH=src nice -n 10 python benchmarks/bench_kind_modes.py --cold --callgrind
    PYTHONPATH=src python benchmarks/bench_kind_modes.py --callgrind --modes plant robot \
        --cases BC Proposed V:Proposed
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODES = ("1", "plant")
#: the warm cases: Section IV's controllers, and ``V:`` + a controller on Section V's bench
CASES = ("BC", "FBCST", "Proposed", "PPC", "V:BC", "V:Proposed")
CONTROLLERS = ("BC", "FBCST", "Proposed", "PPC")

COLD = r"""
import json, resource, sys
from dataclasses import replace
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
c0 = cpu()
from ftoc.controllers import PPC
from ftoc.paper import reproduction_scenario
from ftoc.run import simulate
out = {"imports": cpu() - c0}
for name in sys.argv[1:]:
    sc = reproduction_scenario("Proposed" if name == "PPC" else name)
    if name == "PPC":
        sc = sc.with_(controller=PPC())
    sc = sc.with_(sim=replace(sc.sim, duration=0.05, rms_window=(0.0, None)))
    c1 = cpu()
    simulate(sc)
    out[name] = cpu() - c1
print(json.dumps(out))
"""

WARM = r"""
import os, subprocess, sys
from dataclasses import replace
from ftoc.controllers import PPC
from ftoc.loop import prepare
from ftoc.engines.native import run_prepared
from ftoc.paper import reproduction_scenario
name = sys.argv[1]
if name.startswith("V:"):  # Section V: the sampled hydraulic bench
    from ftoc.reproduce import section_v_scenarios
    from ftoc.scenario import load_scenario
    sc = section_v_scenarios(load_scenario("paper_experiment"))[name[2:]]
else:
    sc = reproduction_scenario("Proposed" if name == "PPC" else name)
if name == "PPC":
    sc = sc.with_(controller=PPC())
short = prepare(sc.with_(sim=replace(sc.sim, duration=0.2, rms_window=(0.0, None),
                                     metrics_window=None)))
longer = prepare(sc.with_(sim=replace(sc.sim, duration=1.2, rms_window=(0.0, None),
                                      metrics_window=None)))
print(longer.nsteps - short.nsteps)
run_prepared(short)
run_prepared(longer)  # both loaded (or compiled)
if os.environ.get("FTOC_BENCH_FILL"):  # outside valgrind: only fill the cache
    sys.exit(0)
def control(*args):
    subprocess.run(["callgrind_control", *args, str(os.getpid())], check=True,
                   capture_output=True)
control("-i", "on")
run_prepared(short)
control("-d")
run_prepared(longer)
control("-d")
control("-i", "off")
"""


def run(code: str, mode: str, cache: Path, args: list[str], wrap=(), env=None) -> str:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), NUMBA_CACHE_DIR=str(cache),
               FTOC_STATIC_KINDS=mode, **(env or {}))
    res = subprocess.run([*wrap, sys.executable, "-c", code, *args], env=env,
                         capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"mode {mode} failed:\n{res.stderr[-3000:]}")
    return res.stdout


@functools.cache
def valgrind_cpu() -> dict:
    """The CPU that LLVM sees under valgrind (not the host's: valgrind emulates an older
    one), as numba's ``NUMBA_CPU_NAME`` and ``NUMBA_CPU_FEATURES``.  numba's cache is keyed
    on the CPU: with these set, the loop is compiled outside valgrind (fast) for the CPU
    that valgrind runs, and loaded from the cache under valgrind, not compiled there (about
    50 times slower)."""
    code = ("import llvmlite.binding as ll; ll.initialize_native_target(); "
            "print(ll.get_host_cpu_name()); print(ll.get_host_cpu_features().flatten())")
    res = subprocess.run(["valgrind", "--tool=none", "-q", sys.executable, "-c", code],
                         capture_output=True, text=True, check=True)
    name, features = res.stdout.split()[-2:]
    return {"NUMBA_CPU_NAME": name, "NUMBA_CPU_FEATURES": features}


def callgrind_ir(mode: str, cache: Path, name: str, tmp: Path) -> float:
    out = tmp / f"cg-{mode}-{name}"
    cpu = valgrind_cpu()
    run(WARM, mode, cache, [name], env={**cpu, "FTOC_BENCH_FILL": "1"})  # compiled here
    steps = int(run(WARM, mode, cache, [name], env=cpu,
                    wrap=("valgrind", "--tool=callgrind", "--instr-atstart=no",
                          f"--callgrind-out-file={out}")).split()[-1])
    totals = []
    for f in sorted(tmp.glob(out.name + ".*"), key=lambda f: int(f.suffix[1:])):
        totals += [int(line.split()[1]) for line in f.read_text().splitlines()
                   if line.startswith("totals:")]
    if len(totals) != 2:
        raise RuntimeError(f"expected two dumps of {out}, got {totals}")
    return (totals[1] - totals[0]) / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cold", action="store_true", help="the first runs' CPU, empty caches")
    ap.add_argument("--callgrind", action="store_true", help="instructions per warm step")
    ap.add_argument("--modes", nargs="+", default=list(MODES),
                    choices=("1", "plant", "robot", "0"))
    ap.add_argument("--cases", nargs="+", default=["BC", "Proposed"], choices=CASES)
    ap.add_argument("--keep", metavar="DIR", help="keep the caches in DIR (reused if there)")
    args = ap.parse_args()
    tmp = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="ftoc-kind-modes-"))
    tmp.mkdir(parents=True, exist_ok=True)
    print(f"load average {os.getloadavg()[0]:.2f}", flush=True)
    try:
        if args.cold:
            for mode in args.modes:
                cache = tmp / f"cache-{mode}"
                shutil.rmtree(cache, ignore_errors=True)
                cpu = json.loads(run(COLD, mode, cache, list(CONTROLLERS)).splitlines()[-1])
                total = sum(cpu[c] for c in CONTROLLERS)
                print(f"FTOC_STATIC_KINDS={mode:5s} first runs, CPU: "
                      + ", ".join(f"{c} {cpu[c]:.1f} s" for c in CONTROLLERS)
                      + f"; the four {total:.1f} s (imports {cpu['imports']:.1f} s; load "
                      f"{os.getloadavg()[0]:.2f})", flush=True)
        if args.callgrind:
            for name in args.cases:
                ir = {m: callgrind_ir(m, tmp / f"cache-{m}", name, tmp) for m in args.modes}
                ref = ir[args.modes[0]]
                print(f"{name:9s} instructions per step: " + ", ".join(
                    f"{m} {v:8.0f} ({100 * (v / ref - 1):+5.1f} %)" for m, v in ir.items()),
                    flush=True)
        print(f"load average {os.getloadavg()[0]:.2f}")
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
