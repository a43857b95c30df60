"""The ``ftoc`` command line.

::

    ftoc simulate SCENARIO --out DIR [--set KEY=VALUE ...] [--controller bc|fbcst|proposed]
                  [--duration S] [--timing continuous|sampled] [--sample-period S] [--plot]
    ftoc show METRICS.json [--scenario]
    ftoc scenarios [--print NAME]
    ftoc plot RUN_DIR [--out DIR] [--svg]
    ftoc compare RUN_DIR RUN_DIR ... --out FIG [--label TEXT ...] [--svg]
    ftoc export RUN_DIR --format parquet|csv|netcdf [--out FILE] [--long]
    ftoc study run|show|export|plot ...   (ftoc.studies.cli, docs/studies.md)
    ftoc sweep SCENARIO --set KEY=[V1,...] --out DIR [--workers N]   (a grid study)
    ftoc reproduce --out DIR [--svg]
    ftoc warmup

SCENARIO is a .toml/.json file, a run folder or the name of a shipped scenario.  Every command
takes ``--version``.

One module per command (``ftoc.cli.simulate``, ``ftoc.cli.plot``, ...; see :data:`COMMANDS`), each
with a ``register(subparsers)`` function; this module assembles them and maps errors to exit
codes.

Exit status: 0 on success, 1 on bad input (a ``ValueError`` from the scenario, a missing
file, a missing optional extra), 2 on a command-line usage error, 3 when a simulation stops
on numerical trouble (its partial result is still saved).  Errors are one line on stderr,
without a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ftoc.cli import compare, export, plot, reproduce, scenarios, simulate, warmup
from ftoc.cli.common import (
    EXIT_INPUT,
    EXIT_OK,
    EXIT_SIMULATION,
    EXIT_USAGE,
    Failure,
    add_version,
    format_metrics,
    missing_extra_message,
)
from ftoc.studies import cli as studies_cli

__all__ = ["EXIT_INPUT", "EXIT_OK", "EXIT_SIMULATION", "EXIT_USAGE", "build_parser",
           "format_metrics", "main"]

#: the command modules, in the order of ``ftoc --help``
COMMANDS = (simulate, scenarios, plot, compare, export, studies_cli, reproduce, warmup)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ftoc``."""
    p = argparse.ArgumentParser(
        prog="ftoc", description="Finite-time output control of manipulators with "
        "time-varying output constraints (Tran et al., IEEE Access 2022).",
        epilog="exit status: 0 ok, 1 bad input, 2 usage error, 3 simulation stopped on "
        "numerical trouble. Scenario keys: docs/scenarios.md.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for mod in COMMANDS:
        mod.register(sub)
    add_version(p, *sub.choices.values())  # --version on ftoc and on every command
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ftoc`` command line; return the exit status."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and args.command != "reproduce":
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.args = extra
    from ftoc._optional import MissingExtra
    from ftoc.provenance import set_command_line
    from ftoc.record import SimulationError

    set_command_line(["ftoc", *(sys.argv[1:] if argv is None else argv)])

    try:
        return args.func(args)
    except Failure as err:
        print(f"ftoc: error: {_one_line(err)}", file=sys.stderr)
        return err.code
    except SimulationError as err:
        print(f"ftoc: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_SIMULATION
    except (ValueError, OSError, MissingExtra) as err:
        print(f"ftoc: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_INPUT
    except ImportError as err:  # an optional module imported without ftoc._optional.require
        msg = missing_extra_message(err)
        if msg is None:
            raise
        print(f"ftoc: error: {msg}", file=sys.stderr)
        return EXIT_INPUT


def _one_line(err: Exception) -> str:
    if isinstance(err, OSError) and err.filename is not None:
        return f"{err.filename}: {err.strerror or err}"
    return " ".join(str(err).split())
