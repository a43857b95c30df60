"""The time of a warm ``ftoc reproduce``, alternated between source trees and process counts.
Prints figures; asserts nothing.

    python benchmarks/bench_reproduce.py [--rev main] [--tree .] [--workers 1 --workers 2]
                                         [--repeat 3] [--redraw] [--make] [--nice 0]

Like ``bench_plot.py``: each ``--rev`` is exported (``git archive``) and each ``--tree`` used
as it is (default: this checkout), all run by this interpreter (``PYTHONPATH=TREE/src``) and
alternated round by round.  A tree's numba cache lives beside its sources: the first round
of an exported revision compiles (about 100 s of CPU; it is reported, marked "cold", and
left out of the summary).  Each measurement is ``python -m ftoc.cli reproduce --out OUT`` in
a fresh interpreter, into one output folder per tree (so that its figures are up to date
from the second round on: the default case of ``make reproduce``, whose figures are skipped
when their digest matches).  ``--redraw`` deletes the figures (PNG, PDF) before every
measurement instead: the case "figures redrawn".  ``--workers N`` (repeatable) sets
``FTOC_PROCESSES`` (1: the serial path; default: one process per core).  ``--make`` also
times ``make reproduce`` in this checkout (warm: its venv check, the same command).

Each line gives the wall time, the CPU time (user + sys of the command and its children,
``RUSAGE_CHILDREN``, which other load does not inflate as it does the wall time) and the load
averages before and after; the summary gives each variant's median and minimum.

Target (docs/performance.md, "Warm make reproduce"): at most 8 s wall on a quiet machine.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_plot import ROOT, _env, _load, _timed, source_variants, summary  # noqa: E402

FIGURE_SUFFIXES = (".png", ".pdf", ".svg")


def _drop_figures(out: Path) -> None:
    for p in out.rglob("*"):
        if p.suffix in FIGURE_SUFFIXES:
            p.unlink()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", action="append", default=[], help="a commit (repeatable)")
    ap.add_argument("--tree", action="append", default=[],
                    help="a source tree as it is (repeatable; default without --rev: this one)")
    ap.add_argument("--workers", type=int, action="append", default=[],
                    help="FTOC_PROCESSES of the commands (repeatable)")
    ap.add_argument("--repeat", type=int, default=3, help="rounds (default 3)")
    ap.add_argument("--redraw", action="store_true", help="delete the figures before each")
    ap.add_argument("--make", action="store_true", help="also time `make reproduce` here")
    ap.add_argument("--nice", type=int, default=0, help="nice level of the commands")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="ftoc-bench-reproduce-"))
    try:
        variants = source_variants(args, tmp)
        kept = "redrawn" if args.redraw else "kept (skipped when up to date)"
        print(f"load {_load()}; figures {kept}", flush=True)
        rows: dict[str, list[dict]] = {label: [] for label, _, _ in variants}
        if args.make:
            rows["make reproduce (this checkout)"] = []
        # a first round warms each output folder (and compiles an exported tree)
        for k in range(args.repeat + 1):
            for label, tree, w in variants:
                out = tmp / f"out-{abs(hash(label))}"
                if args.redraw and out.is_dir():
                    _drop_figures(out)
                r = _timed([sys.executable, "-m", "ftoc.cli", "reproduce", "--out", str(out)],
                           _env(tree, w), args.nice)
                tag = "warm-up" if k == 0 else f"round {k}"
                if k:
                    rows[label].append(r)
                print(f"{tag:8s} {label:36s} wall {r['wall']:6.2f} s  CPU {r['cpu']:6.2f} s"
                      f"  load {r['load']}" + ("" if r["rc"] == 0 else "  FAILED"), flush=True)
            if args.make and k:
                if args.redraw:
                    _drop_figures(ROOT / "results" / "paper")
                r = _timed(["make", "-s", "-C", str(ROOT), "reproduce"], _env(ROOT, None),
                           args.nice)
                rows["make reproduce (this checkout)"].append(r)
                print(f"round {k:<2d} {'make reproduce (this checkout)':36s} wall "
                      f"{r['wall']:6.2f} s  CPU {r['cpu']:6.2f} s  load {r['load']}", flush=True)
        return summary(rows, "command")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
