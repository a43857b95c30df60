"""``ftoc export``: a saved run's signals as Parquet, CSV or netCDF."""

from __future__ import annotations

from pathlib import Path

from ftoc.cli.common import EXIT_OK, Failure


def register(sub) -> None:
    """Add the ``export`` command to the subparsers ``sub``."""
    from ftoc.export import FORMATS

    e = sub.add_parser("export", help="write a run's signals as Parquet, CSV or netCDF",
                       description="Write every logged signal of a saved run (time in s, "
                       "angles in rad, torques in N.m) to one file, for pandas, xarray, R, "
                       "MATLAB or a spreadsheet. Parquet and CSV: one column per signal and "
                       "joint (q[1], q[2], ...) or, with --long, one row per time and joint. "
                       "netCDF: variables (time, joint) with units. Parquet needs "
                       "pip install 'ftoc[data]'.")
    e.add_argument("run", metavar="RUN_DIR", help="a run folder written by ftoc simulate")
    e.add_argument("--format", required=True, type=str.lower, choices=tuple(FORMATS),
                   help="file format")
    e.add_argument("--out", metavar="FILE",
                   help="file to write (default: RUN_DIR/signals.parquet|.csv|.nc)")
    e.add_argument("--long", action="store_true",
                   help="one row per time and joint instead of one column per joint")
    e.set_defaults(func=_cmd_export)


def _cmd_export(args) -> int:
    from ftoc.export import FORMATS, export
    from ftoc.result import Result

    run = Path(args.run)
    if not (run / "metrics.json").is_file() or not (run / "signals.npz").is_file():
        raise Failure(f"{run}: not a run folder (needs metrics.json and signals.npz)")
    out = Path(args.out) if args.out else run / f"signals{FORMATS[args.format]}"
    path = export(Result.load(run), out, format=args.format,
                  form="long" if args.long else "wide")
    print(f"wrote {path}")
    return EXIT_OK
