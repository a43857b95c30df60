"""``ftoc compare``: overlay saved runs (errors with bounds, torques) and their metrics."""

from __future__ import annotations

import math
from pathlib import Path

from ftoc.cli.common import EXIT_OK, Failure


def register(sub) -> None:
    """Add the ``compare`` command to the subparsers ``sub``."""
    c = sub.add_parser("compare", help="overlay several saved runs in one figure",
                       description="Overlay two or more runs with the same number of joints: "
                       "per joint, the tracking errors with the bounds of the first run (zoomed "
                       "once the bounds have closed) and the applied torques; print their "
                       "metrics side by side. Writes FIG.png (200 dpi), FIG.pdf and "
                       "FIG_metrics.txt.")
    c.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders (ftoc simulate)")
    c.add_argument("--out", required=True, metavar="FIG", help="figure file (any suffix "
                   "is replaced by .png and .pdf)")
    c.add_argument("--label", action="append", default=[], metavar="TEXT",
                   help="legend label of a run, in order (default: the folder's name)")
    c.add_argument("--svg", action="store_true", help="also write FIG.svg")
    c.set_defaults(func=_cmd_compare)


#: metrics of the side-by-side table: key and label; every number is written as ``.3e``, so
#: that each column (one run) has one number format
_ROWS = (("rms", "rms (rad)"), ("max_abs_error", "max |e| (rad)"),
         ("max_error_over_bound", "max |e|/bound"),
         ("violation_time", "violation time (s)"),
         ("peak_u", "peak commanded |u| (N.m)"),
         ("peak_tau", "peak applied |tau| (N.m)"),
         ("saturation_fraction", "saturated fraction"),
         # implementability (docs/metrics.md)
         ("command_change_rms", "change per sample rms (N.m)"),
         ("command_change_max", "largest change (N.m)"),
         ("command_variation_rate", "command variation (N.m/s)"),
         ("command_reversal_fraction", "command reversals"),
         ("command_rms", "command rms (N.m)"),
         ("torque_rms", "torque rms (N.m)"),
         ("mechanical_work", "work |tau qd| (J)"),
         ("saturation_after_startup", "saturated after start-up"))
_FMT = ".3e"


def _f(v, fmt: str) -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    if math.isnan(x) or math.isinf(x):
        return str(x)
    return format(x, fmt)


def metrics_table(runs) -> str:
    """The runs' metrics side by side: one column per run, one row per metric and joint."""
    labels = [lab for lab, _ in runs]
    w = max(12, *(len(lab) + 2 for lab in labels))
    n = runs[0][1].signals["q"].shape[1]
    lw = max(len(r[1]) for r in _ROWS) + 10
    lines = [f"{'':<{lw}}" + "".join(f"{lab:>{w}}" for lab in labels)]
    lines.append(f"{'controller':<{lw}}" + "".join(
        f"{str(res.metrics.get('controller', '?')):>{w}}" for _, res in runs))
    lines.append(f"{'status':<{lw}}" + "".join(
        f"{str(res.metrics.get('status', '?'))[:w - 2]:>{w}}" for _, res in runs))
    for key, label in _ROWS:
        if not any(key in res.metrics for _, res in runs):
            continue
        for j in range(n):
            cells = []
            for _, res in runs:
                vals = res.metrics.get(key)
                cells.append(_f(vals[j], _FMT) if isinstance(vals, list) and j < len(vals)
                             else "-")
            lines.append(f"{label + ', joint ' + str(j + 1):<{lw}}"
                         + "".join(f"{c:>{w}}" for c in cells))
    return "\n".join(lines)


def _cmd_compare(args) -> int:
    from ftoc._files import atomic_write
    from ftoc.cli.plot import load_run
    from ftoc.plots import compare_figure

    if len(args.label) > len(args.runs):
        raise Failure(f"{len(args.label)} --label for {len(args.runs)} runs")
    labels = list(args.label) + [Path(r).resolve().name for r in args.runs[len(args.label):]]
    runs = [(lab, load_run(r)) for lab, r in zip(labels, args.runs, strict=True)]
    ns = {lab: res.signals["q"].shape[1] for lab, res in runs}
    if len(set(ns.values())) > 1:
        detail = ", ".join(f"{r} has {ns[lab]}" for lab, r in zip(labels, args.runs,
                                                                   strict=True))
        raise Failure(f"cannot compare runs with different numbers of joints: {detail}")
    paths = compare_figure(runs, args.out, svg=args.svg)
    table = metrics_table(runs)
    print(table)
    out = Path(args.out)
    base = out.with_suffix("") if out.suffix.lower() in (".png", ".pdf", ".svg") else out
    txt = base.with_name(base.name + "_metrics.txt")
    atomic_write(txt, (table + "\n").encode())
    for p in [*paths, txt]:
        print(f"wrote {p}")
    return EXIT_OK
