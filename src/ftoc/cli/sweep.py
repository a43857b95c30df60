"""``ftoc sweep``: a scenario over a grid of parameter values."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ftoc.cli.common import EXIT_OK, EXIT_USAGE, Failure


def register(sub) -> None:
    """Add the ``sweep`` command to the subparsers ``sub``."""
    w = sub.add_parser("sweep", help="run a scenario over a grid of parameter values",
                       description="Run SCENARIO at every combination of the --set values "
                       "(dotted keys of docs/scenarios.md, as metrics.json writes them) and "
                       "save sweep.csv and sweep.json to --out.")
    w.add_argument("scenario", metavar="SCENARIO", help="scenario file (.toml or .json)")
    w.add_argument("--set", action="append", required=True, metavar="KEY=[V1,...]",
                   help="a parameter and its values as a JSON list, e.g. "
                   "controller.observer.gamma=[100,500]; repeat for a grid")
    w.add_argument("--workers", type=int, default=1, help="processes to run points in")
    w.add_argument("--out", required=True, metavar="DIR", help="output folder")
    w.set_defaults(func=_cmd_sweep)



def _parse_set(text: str) -> tuple[str, list]:
    key, sep, values = text.partition("=")
    if not sep or not key:
        raise Failure(f"--set takes KEY=[V1, V2, ...], got {text!r}", EXIT_USAGE)
    try:
        vals = json.loads(values)
    except json.JSONDecodeError:
        raise Failure(f"--set {key}: the values must be a JSON list, e.g. [100, 500], got "
                       f"{values!r}", EXIT_USAGE) from None
    if not isinstance(vals, list) or not vals:
        raise Failure(f"--set {key}: the values must be a non-empty JSON list, got {values!r}",
                       EXIT_USAGE)
    return key.strip(), vals


def _cmd_sweep(args) -> int:
    from ftoc.batch import sweep
    from ftoc.scenario import load_scenario

    sc = load_scenario(args.scenario)
    params = dict(_parse_set(t) for t in args.set)

    def progress(done, total, point):
        print(f"[{done}/{total}] " + ", ".join(f"{k}={v}" for k, v in point.items()),
              file=sys.stderr, flush=True)

    table = sweep(sc, params, workers=args.workers, progress=progress)
    table.save(args.out)
    print(table.format())
    print(f"saved to {Path(args.out) / 'sweep.csv'} and sweep.json")
    return EXIT_OK
