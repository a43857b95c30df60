"""``ftoc plot``: the standard figures of one saved run."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ftoc.cli.common import EXIT_OK, Failure


def register(sub) -> None:
    """Add the ``plot`` command to the subparsers ``sub``."""
    p = sub.add_parser("plot", help="draw the standard figures of a saved run",
                       description="Draw the figures of one run, for any number of joints: "
                       "tracking errors with their bounds (with a zoom once the bounds have "
                       "closed), joint positions against the references, commanded and "
                       "applied torques, and the observer's velocity error when the "
                       "controller has an observer. Each figure is written as PNG (200 dpi), "
                       "and as PDF with --pdf. The error and the torques are drawn with a "
                       "band from the minimum to the maximum between logged samples, so that "
                       "a command "
                       "that chatters faster than the log shows as a band. A figure already "
                       "drawn from the same run by the same version is not drawn again.")
    p.add_argument("run", metavar="RUN_DIR", help="a run folder written by ftoc simulate")
    p.add_argument("--out", metavar="DIR", help="where to write the figures (default: RUN_DIR)")
    p.add_argument("--svg", action="store_true", help="also write SVG files")
    p.add_argument("--pdf", action="store_true",
                   help="also write PDF files (about twice the drawing time: the fonts are "
                   "embedded in each)")
    p.add_argument("--no-pdf", action="store_true", help=argparse.SUPPRESS)  # the default now
    p.set_defaults(func=_cmd_plot)


def load_run(folder: str | Path):
    """A saved run, or a one-line error naming what is missing."""
    from ftoc.result import Result

    run = Path(folder)
    if not run.is_dir():
        raise Failure(f"{run}: no such run folder")
    missing = [f for f in ("metrics.json", "signals.npz") if not (run / f).is_file()]
    if missing:
        raise Failure(f"{run}: not a run folder (missing {' and '.join(missing)}; "
                      f"ftoc simulate writes them)")
    return Result.load(run)


def _cmd_plot(args) -> int:
    from ftoc._fork import paused_gc

    # the imports (numpy, matplotlib) and the figures make many objects and few cycles: the
    # garbage collector's passes over them cost about 0.1 s of the command's CPU
    with paused_gc():
        from ftoc.plots import run_figures

        res = load_run(args.run)
        out = Path(args.out) if args.out else Path(args.run)
        for p in run_figures(res, out, svg=args.svg, pdf=args.pdf and not args.no_pdf):
            print(f"wrote {p}")
        if getattr(args, "as_program", False):
            _end_program()  # (before the collector is back: its first pass would go over
            # every object made since the pause, 0.05-0.08 s)
    return EXIT_OK


def _end_program() -> None:
    """End the program now that every figure is written and closed: the interpreter's
    teardown (unloading matplotlib and numpy, a last garbage collection over all their
    objects) took 0.1-0.2 s of CPU after the work was done.  Only when ``ftoc plot`` is the
    program (``ftoc.cli.main`` called as a function returns)."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(EXIT_OK)
