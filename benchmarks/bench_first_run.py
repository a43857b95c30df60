"""A new user's first hour, measured from a fresh clone. Prints figures; asserts nothing.

    python benchmarks/bench_first_run.py [--rev HEAD] [--rev main ...] [--nice 5]
                                         [--skip-study] [--keep DIR]

For each ``--rev`` (default: the checked-out commit), the repository is cloned into a
temporary folder (``git clone``: only committed files, no numba cache, no venv), and then, the
revisions alternated phase by phase so that they see the same load:

1. ``make reproduce`` from the fresh clone: venv, ``pip install -e .`` (pip's own cache is
   used as it is) and ``ftoc reproduce`` with an empty numba cache;
2. ``make reproduce`` again: the warm run;
3. ``ftoc study run quick`` with an empty numba cache (after ``pip install -e '.[studies]'``,
   not timed, and ``make clean-cache``).

Each phase reports its wall time and its CPU time: user + sys of every process it started and
waited for (``RUSAGE_CHILDREN``: pip, the Dask workers and compilers included), which the
load of a shared machine does not inflate as it does the wall time; and the load averages
before and after.  ``--nice`` runs the commands under ``nice -n N`` (do not wrap the script in
another ``nice``: the levels add up).  ``--rev HEAD --rev main`` compares a change with main,
phase by phase.

Targets (docs/performance.md, "First run"): cold ``make reproduce`` <= 100 s of CPU (pip
included) and <= 75 s wall on a quiet machine; warm <= 8 s wall; the quick study from a cold
cache <= 40 s of CPU.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def _timed(cmd: list[str], cwd: Path, nice: int, log: Path) -> dict:
    """Run ``cmd`` in ``cwd`` (stdout and stderr to ``log``); its wall and CPU time."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "VIRTUAL_ENV", "FTOC_STATIC_KINDS", "PYTHONPATH")}
    full = (["nice", "-n", str(nice)] if nice else []) + cmd
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load0 = _load()
    t0 = time.perf_counter()
    with open(log, "ab") as f:
        f.write(f"$ {' '.join(full)}\n".encode())
        f.flush()
        proc = subprocess.run(full, cwd=cwd, env=env, stdout=f, stderr=subprocess.STDOUT,
                              stdin=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall": wall, "cpu": cpu, "rc": proc.returncode, "load": f"{load0} -> {_load()}",
            "rss_mb": after.ru_maxrss / 1024}


def _clone(rev: str, where: Path) -> str:
    subprocess.run(["git", "clone", "-q", "--no-hardlinks", str(ROOT), str(where)], check=True)
    subprocess.run(["git", "-C", str(where), "checkout", "-q", rev], check=True)
    return subprocess.run(["git", "-C", str(where), "rev-parse", "--short", "HEAD"], check=True,
                          capture_output=True, text=True).stdout.strip()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", action="append", help="a commit to measure (repeatable; default "
                    "HEAD)")
    ap.add_argument("--nice", type=int, default=5, help="nice level of the commands (default 5)")
    ap.add_argument("--skip-study", action="store_true", help="leave out the quick study")
    ap.add_argument("--keep", metavar="DIR", help="clone into DIR and keep it (default: a "
                    "temporary folder, removed)")
    args = ap.parse_args(argv)
    revs = args.rev or ["HEAD"]
    # resolve the revisions here (a clone's HEAD is the clone's, "main" a local branch)
    shas = [subprocess.run(["git", "-C", str(ROOT), "rev-parse", r], check=True,
                           capture_output=True, text=True).stdout.strip() for r in revs]
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="ftoc-first-run-"))
    base.mkdir(parents=True, exist_ok=True)
    print(f"cpus {os.cpu_count()}, load {_load()}, clones under {base}", flush=True)
    clones = []
    for i, (r, sha) in enumerate(zip(revs, shas, strict=True)):
        d = base / f"clone{i}"
        short = _clone(sha, d)
        clones.append((f"{r} ({short})", d))
    phases = [("make reproduce, cold (venv + pip + compile)", ["make", "reproduce"], None),
              ("make reproduce, warm", ["make", "reproduce"], None)]
    if not args.skip_study:
        phases.append(("ftoc study run quick, cold cache",
                       [".venv/bin/ftoc", "study", "run", "quick", "--out", "results/quick",
                        "--quiet"], "studies"))
    rows = []
    try:
        for title, cmd, extra in phases:
            for label, d in clones:
                log = d / "bench_first_run.log"
                if extra is not None:  # not timed: the extra's install and an empty cache
                    subprocess.run([".venv/bin/python", "-m", "pip", "install", "-q", "-e",
                                    f".[{extra}]"], cwd=d, check=True,
                                   stdout=subprocess.DEVNULL)
                    subprocess.run(["make", "clean-cache"], cwd=d, check=True,
                                   stdout=subprocess.DEVNULL)
                    shutil.rmtree(d / "results" / "quick", ignore_errors=True)
                r = _timed(cmd, d, args.nice, log)
                rows.append((title, label, r))
                status = "" if r["rc"] == 0 else f"  FAILED (exit {r['rc']}, see {log})"
                print(f"{title:45s} {label:22s} wall {r['wall']:7.1f} s  CPU {r['cpu']:7.1f} s"
                      f"  load {r['load']}  peak {r['rss_mb']:.0f} MB{status}", flush=True)
    finally:
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)
    print()
    print("| phase | revision | wall (s) | CPU user+sys (s) | load before -> after |")
    print("|---|---|---|---|---|")
    for title, label, r in rows:
        print(f"| {title} | {label} | {r['wall']:.1f} | {r['cpu']:.1f} | {r['load']} |")
    return 0 if all(r["rc"] == 0 for _, _, r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
