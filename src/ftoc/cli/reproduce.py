"""``ftoc reproduce``: the paper's Section IV."""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path

from ftoc.cli.common import EXIT_OK, EXIT_USAGE, Failure, compile_notice


def register(sub) -> None:
    """Add the ``reproduce`` command to the subparsers ``sub``."""
    r = sub.add_parser("reproduce", help="reproduce the paper's Table 1 and Figures 3-7",
                       description="Run BC, FBCST and the proposed controller on the paper's "
                       "Section IV scenario (30 s each), print Table 1 beside the paper's and "
                       "the constraint verdicts, and write to DIR the figures (PNG at 200 dpi "
                       "and PDF; add --svg for SVG), the data behind them and each run. "
                       "--scenario NAME_OR_FILE runs the three controllers on another scenario "
                       "(any robot) instead.")
    r.add_argument("--out", required=True, metavar="DIR", help="output folder")
    r.set_defaults(func=_cmd_reproduce)


def _cmd_reproduce(args) -> int:
    try:
        mod = importlib.import_module("ftoc.reproduce")  # lazily: it is the heavy part
    except ModuleNotFoundError as err:
        if err.name != "ftoc.reproduce":  # a dependency of the module is missing
            raise Failure(f"ftoc reproduce needs the module {err.name!r}: {err}") from None
        raise Failure("ftoc reproduce is not available: the module ftoc.reproduce is "
                       "missing") from None
    kwargs = {}
    if args.args:
        if "argv" not in inspect.signature(mod.main).parameters:
            raise Failure(f"ftoc reproduce takes no extra arguments, got {args.args}",
                           EXIT_USAGE)
        kwargs["argv"] = list(args.args)
    with compile_notice():
        rv = mod.main(Path(args.out), **kwargs)
    return int(rv) if isinstance(rv, int) else EXIT_OK
