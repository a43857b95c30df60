"""The time of ``ftoc plot RUN``, alternated between source trees. Prints figures; asserts
nothing.

    python benchmarks/bench_plot.py [--rev main] [--rev HEAD] [--tree .] [--run DIR]
                                    [--repeat 5] [--nice 0] [--workers N]

Each ``--rev`` is exported (``git archive``, committed files only) into a temporary folder and
``--tree`` names a working tree as it is (default, with no ``--rev``: this checkout's tree).
Every source tree is run by this interpreter (``PYTHONPATH=TREE/src``: the same matplotlib,
numpy and fonts), the trees alternated round by round so that they see the same load.  One
measurement is ``python -m ftoc.cli plot RUN --out OUT`` with its figures deleted first (so
every figure is drawn: the up-to-date check would otherwise skip them), in a fresh
interpreter.  The run (``--run``, default: ``ftoc simulate paper_reproduction``, a 30 s run at
0.1 ms logged every 1 ms: 30 001 rows, into a temporary folder) is the same for all trees.

Each line gives the wall time and the CPU time, user + sys of the process and its children
(``RUSAGE_CHILDREN``, which other load does not inflate as it does the wall time), and the
load averages before and after; the summary gives each tree's median and minimum.
``--workers N`` (repeatable: each tree is measured with each) sets ``FTOC_PROCESSES``, the
processes that share the figures (1 draws them in the command's own process; default: one
per core).

Target (docs/performance.md, "Figures"; the measurements: "Two cores" and "ftoc plot of a 30 s
run: the second pass"): ``ftoc plot`` of the 30 s run in under 2 s wall on a quiet machine.
The quiet-machine measurement: ``python benchmarks/bench_plot.py --rev main --tree . --repeat 8``.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def _env(tree: Path, workers: int | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MPLBACKEND")}
    env["PYTHONPATH"] = str(tree / "src")
    if workers is not None:
        env["FTOC_PROCESSES"] = str(workers)
    return env


def _timed(cmd: list[str], env: dict, nice: int) -> dict:
    full = (["nice", "-n", str(nice)] if nice else []) + cmd
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load0 = _load()
    t0 = time.perf_counter()
    proc = subprocess.run(full, env=env, capture_output=True, text=True,
                          stdin=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode:
        sys.stderr.write(proc.stdout + proc.stderr)
    return {"wall": wall, "cpu": cpu, "rc": proc.returncode, "load": f"{load0} -> {_load()}"}


def _export(rev: str, where: Path) -> Path:
    where.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "src"], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(where)], input=archive, check=True)
    return where


def source_variants(args, tmp: Path) -> list[tuple[str, Path, int | None]]:
    """``(label, source tree, FTOC_PROCESSES)`` for each ``--tree``, each ``--rev`` (exported
    into ``tmp``) and each ``--workers``: the variants both benchmarks alternate."""
    trees = [(f"tree {t}", Path(t).resolve()) for t in args.tree]
    for i, rev in enumerate(args.rev):
        short = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev],
                               check=True, capture_output=True, text=True).stdout.strip()
        trees.append((f"{rev} ({short})", _export(rev, tmp / f"rev{i}")))
    if not trees:
        trees = [("this tree", ROOT)]
    return [(f"{label}, {w} proc." if args.workers else label, tree, w)
            for label, tree in trees for w in (args.workers or [None])]


def summary(rows: dict, what: str) -> int:
    """Print each variant's median and minimum wall and CPU time; 0 when every command
    succeeded (the exit status of both benchmarks)."""
    print()
    print(f"| {what} | wall median (min) s | CPU user+sys median (min) s | rounds |")
    print("|---|---|---|---|")
    for label, rs in rows.items():
        w = [r["wall"] for r in rs]
        c = [r["cpu"] for r in rs]
        print(f"| {label} | {statistics.median(w):.2f} ({min(w):.2f}) | "
              f"{statistics.median(c):.2f} ({min(c):.2f}) | {len(rs)} |")
    return 0 if all(r["rc"] == 0 for rs in rows.values() for r in rs) else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", action="append", default=[],
                    help="a commit to measure (repeatable)")
    ap.add_argument("--tree", action="append", default=[],
                    help="a source tree as it is (repeatable; default without --rev: this one)")
    ap.add_argument("--run", metavar="DIR", help="the run folder to plot (default: simulate "
                    "paper_reproduction into a temporary folder)")
    ap.add_argument("--repeat", type=int, default=5, help="rounds (default 5)")
    ap.add_argument("--nice", type=int, default=0, help="nice level of the commands")
    ap.add_argument("--workers", type=int, action="append", default=[],
                    help="FTOC_PROCESSES of the commands (repeatable)")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="ftoc-bench-plot-"))
    try:
        variants = source_variants(args, tmp)
        run = Path(args.run) if args.run else tmp / "run"
        if not args.run:
            print("simulating paper_reproduction (30 s at 0.1 ms) ...", flush=True)
            subprocess.run([sys.executable, "-m", "ftoc.cli", "simulate", "paper_reproduction",
                            "--out", str(run)], check=True, env=_env(ROOT, None),
                           stdout=subprocess.DEVNULL)
        print(f"cpus {os.cpu_count()}, load {_load()}, run {run}", flush=True)
        rows: dict[str, list[dict]] = {label: [] for label, _, _ in variants}
        for k in range(args.repeat):
            for label, tree, w in variants:
                out = tmp / "figures"
                shutil.rmtree(out, ignore_errors=True)
                r = _timed([sys.executable, "-m", "ftoc.cli", "plot", str(run), "--out",
                            str(out)], _env(tree, w), args.nice)
                rows[label].append(r)
                print(f"round {k + 1}  {label:36s} wall {r['wall']:6.2f} s  CPU {r['cpu']:6.2f} s"
                      f"  load {r['load']}" + ("" if r["rc"] == 0 else "  FAILED"), flush=True)
        return summary(rows, "source")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
