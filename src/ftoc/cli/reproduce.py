"""``ftoc reproduce``: the paper's Sections IV and V."""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path

from ftoc.cli.common import EXIT_OK, EXIT_USAGE, Failure, compile_notice


def register(sub) -> None:
    """Add the ``reproduce`` command to the subparsers ``sub``."""
    r = sub.add_parser("reproduce", help="reproduce the paper: Table 1 and Figures 3-7 "
                       "(Section IV), Figures 9-10 (Section V)",
                       description="Run BC, FBCST and the proposed controller on the paper's "
                       "Section IV scenario (30 s each) and the PPC peer beside them, print "
                       "Table 1 beside the paper's and the constraint verdicts, then simulate "
                       "Section V's hydraulic bench; write to DIR the figures (PNG at 200 dpi "
                       "and PDF), the data behind them and each run.")
    r.add_argument("--out", required=True, metavar="DIR", help="output folder")
    r.add_argument("--svg", action="store_true", help="also write the figures as SVG")
    r.add_argument("--section", choices=("all", "iv", "v"), default=None,
                   help="the paper's Section IV (simulations), V (the simulated hydraulic "
                   "bench) or both (default)")
    r.add_argument("--scenario", metavar="SCENARIO",
                   help="run the three controllers on this scenario instead (a file or a "
                   "shipped name, any robot; Section IV's table and figures only)")
    r.set_defaults(func=_cmd_reproduce)


def _argv(args) -> list[str]:
    """The options for :func:`ftoc.reproduce.main` (which parses them), then any others."""
    argv = ["--svg"] if args.svg else []
    if args.section is not None:
        argv += ["--section", args.section]
    if args.scenario is not None:
        argv += ["--scenario", args.scenario]
    return argv + list(args.args)


def _cmd_reproduce(args) -> int:
    try:
        mod = importlib.import_module("ftoc.reproduce")  # lazily: it is the heavy part
    except ModuleNotFoundError as err:
        if err.name != "ftoc.reproduce":  # a dependency of the module is missing
            raise Failure(f"ftoc reproduce needs the module {err.name!r}: {err}") from None
        raise Failure("ftoc reproduce is not available: the module ftoc.reproduce is "
                       "missing") from None
    kwargs = {}
    argv = _argv(args)
    if argv:
        if "argv" not in inspect.signature(mod.main).parameters:
            raise Failure(f"ftoc reproduce takes no extra arguments, got {argv}", EXIT_USAGE)
        kwargs["argv"] = argv
    with compile_notice():
        rv = mod.main(Path(args.out), **kwargs)
    return int(rv) if isinstance(rv, int) else EXIT_OK
