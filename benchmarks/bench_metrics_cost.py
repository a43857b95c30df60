"""What the implementability metrics and the envelopes cost the warm loop (target: <= 5 %).

Two versions of ftoc run the same scenarios: the working tree (``src/``) and a base revision
without the metrics (default: the merge base with ``main``; ``--base REV``), exported with
``git archive`` into a temporary folder.  Each has its own numba cache, warmed first.

* **CPU time, alternated**: each child process prepares the scenario, runs it once to load
  the compiled loop, then times ``run_prepared`` (the loop alone) ``--reps`` times with
  ``time.thread_time``; the versions alternate child by child, ``--rounds`` times, and the
  median of each version's times is compared.  The machine is shared: the load average is
  printed, and the alternation spreads the load over both versions.
* **Instructions** (``--callgrind``): ``valgrind --tool=callgrind`` counts the instructions
  of a warm run of ``T`` and of ``T + 1`` s (instrumentation switched on around the run
  alone); their difference is the instructions of 10,000 steps (0.1 ms), independent of
  the load.

    PYTHONPATH=src nice -n 5 python benchmarks/bench_metrics_cost.py [--callgrind]
        [--no-timing] [--base REV] [--only 'BC,sampled']
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: (label, scenario, controller override or None): the cheapest loop (BC), the proposed
#: controller in continuous timing, and sampled at 0.1 ms (the shipped tuned design)
CASES = (("BC, continuous", "paper_reproduction", "bc"),
         ("proposed, continuous", "paper_reproduction", None),
         ("proposed, sampled 0.1 ms", "tuned_payload_chattering", None))

CHILD = r"""
import json, os, subprocess, sys, time
from dataclasses import replace
from ftoc.scenario import controller_for, load_scenario
from ftoc.loop import prepare
from ftoc.engines.native import run_prepared
name, ctrl, duration, reps = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
sc = load_scenario(name)
if ctrl != "-":
    sc = sc.with_(controller=controller_for(ctrl, sc.controller, n=sc.robot.n))
pr = prepare(sc.with_(sim=replace(sc.sim, duration=duration)))
run_prepared(pr)  # loads (or compiles) the loop
if reps < 0:  # under callgrind: the instructions of a run of duration and of duration + 1 s
    longer = prepare(sc.with_(sim=replace(sc.sim, duration=duration + 1.0)))
    run_prepared(longer)
    def control(*args):
        subprocess.run(["callgrind_control", *args, str(os.getpid())], check=True,
                       capture_output=True)
    control("-i", "on")
    run_prepared(pr)
    control("-d")
    run_prepared(longer)
    control("-d")
    control("-i", "off")
    reps = 0
out = []
for _ in range(reps):
    t0 = time.thread_time()
    run_prepared(pr)
    out.append(time.thread_time() - t0)
print(json.dumps(out))
"""


def export(rev: str, dest: Path) -> Path:
    """``src/`` of revision ``rev`` in ``dest``."""
    dest.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "src"], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest / "src"


def child(src: Path, cache: Path, case, duration: float, reps: int,
          wrap: list[str] | None = None) -> list[float]:
    env = dict(os.environ, PYTHONPATH=str(src), NUMBA_CACHE_DIR=str(cache))
    _, name, ctrl = case
    cmd = [*(wrap or []), sys.executable, "-c", CHILD, name, ctrl or "-", str(duration),
           str(reps)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{case[0]} with {src} failed:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def callgrind_ir(src: Path, cache: Path, case, duration: float, tmp: Path) -> float:
    """Instructions per step of warm runs under callgrind: one child starts with the
    instrumentation off (the interpreter's start-up under valgrind takes minutes), then
    counts a run of ``duration`` s and one of ``duration + 1`` s (``callgrind_control``
    dumps after each); the difference is 10,000 steps."""
    out = tmp / f"cg.{len(list(tmp.iterdir()))}"
    child(src, cache, case, duration, -1, wrap=["valgrind", "--tool=callgrind",
                                                "--instr-atstart=no",
                                                f"--callgrind-out-file={out}"])
    totals = []
    for f in sorted(tmp.glob(out.name + ".*"), key=lambda f: int(f.suffix[1:])):
        for line in f.read_text().splitlines():
            if line.startswith("totals:"):
                totals.append(int(line.split()[1]))
    if len(totals) != 2:
        raise RuntimeError(f"expected two dumps of {out}, got {totals}")
    return (totals[1] - totals[0]) / 10_000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default=None, help="the revision without the metrics "
                    "(default: git merge-base HEAD main)")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated s per timed run")
    ap.add_argument("--reps", type=int, default=3, help="timed runs per child")
    ap.add_argument("--rounds", type=int, default=4, help="alternations of the versions")
    ap.add_argument("--callgrind", action="store_true", help="also count instructions")
    ap.add_argument("--no-timing", action="store_true", help="skip the CPU-time comparison")
    ap.add_argument("--only", default=None, help="run only the cases whose label contains "
                    "one of these comma-separated texts (e.g. 'BC,sampled')")
    args = ap.parse_args()
    cases = [c for c in CASES if args.only is None
             or any(w in c[0] for w in args.only.split(","))]
    base = args.base or subprocess.run(["git", "-C", str(ROOT), "merge-base", "HEAD", "main"],
                                       check=True, capture_output=True,
                                       text=True).stdout.strip()
    tmp = Path(tempfile.mkdtemp(prefix="ftoc-bench-metrics-"))
    try:
        versions = {"base": (export(base, tmp / "base"), tmp / "cache-base"),
                    "metrics": (ROOT / "src", tmp / "cache-metrics")}
        print(f"base {base[:12]} against the working tree; load average "
              f"{os.getloadavg()[0]:.2f}")
        for case in cases:  # warm both caches (compiles on the first run)
            for src, cache in versions.values():
                child(src, cache, case, 0.2, 0)
        for case in cases if not args.no_timing else ():
            times = {v: [] for v in versions}
            for _ in range(args.rounds):
                for v, (src, cache) in versions.items():
                    times[v] += child(src, cache, case, args.duration, args.reps)
            b, m = statistics.median(times["base"]), statistics.median(times["metrics"])
            steps = args.duration / 1e-4
            print(f"{case[0]:26s} loop CPU per step: base {1e6 * b / steps:6.3f} us, with "
                  f"metrics {1e6 * m / steps:6.3f} us: {100 * (m / b - 1):+5.1f} % "
                  f"(medians of {len(times['base'])} runs of {args.duration:g} s)")
        if args.callgrind:
            if shutil.which("valgrind") is None:
                raise SystemExit("valgrind is not installed")
            for case in cases:
                ir = {v: callgrind_ir(src, cache, case, 0.2, tmp)
                      for v, (src, cache) in versions.items()}
                rel = 100 * (ir["metrics"] / ir["base"] - 1)
                print(f"{case[0]:26s} instructions per step: base {ir['base']:8.0f}, with "
                      f"metrics {ir['metrics']:8.0f}: {rel:+5.1f} %")
        print(f"load average {os.getloadavg()[0]:.2f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
