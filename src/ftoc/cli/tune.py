"""``ftoc tune TUNE --out DIR [--workers N | --scheduler ADDR] [--resume] [--quiet]``:
robust, constraint-aware controller design (``ftoc.tuning``, docs/design-tuning.md).

``TUNE`` is a tuning file or the name of a shipped one (``ftoc tune payload``).

Exit status: 0 a feasible design was found (``DIR/best.toml``); 4 the tuning finished but
no candidate was feasible (``report.md`` shows the least infeasible); 1 bad input (named
error before anything runs) or a missing extra; 128 + signal number when interrupted (the
cluster is shut down; ``--resume`` continues).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ftoc.cli.common import EXIT_MEANINGLESS, EXIT_OK
from ftoc.cli.study import cluster_of, cluster_options, study_guard

__all__ = ["register", "cmd_tune"]


@study_guard("runs", end_at_once=True)
def cmd_tune(args) -> int:
    """Run ``ftoc tune``."""
    from ftoc.studies.progress import StudyProgress
    from ftoc.tuning import load_tuning, run_tuning

    with cluster_of(args) as client:
        spec = load_tuning(args.tuning, max_points=args.max_points)  # a file or a shipped name
        print(f"tuning {spec.name}: {len(spec.parameters)} parameters, {spec.trials} "
              f"trials x {spec.n_samples} samples ({spec.sampler}, batches of "
              f"{spec.batch}); store: {Path(args.out)}", file=sys.stderr)
        prog = StudyProgress(live=False if args.quiet else None, label="tune")
        try:
            res = run_tuning(spec, args.out, workers=args.workers, resume=args.resume,
                             point_progress=prog, client=client,
                             group_size=args.group_size)
        finally:
            prog.close()
    n_feas = sum(r["evaluation"]["feasible"] for r in res.trials)
    print(f"{len(res.trials)} trials ({n_feas} feasible), {res.ran} runs in "
          f"{res.elapsed:.0f} s")
    b = res.baseline
    print(f"base design: inside on {b.inside}/{b.n} samples, objective {b.values[0]:.4g}, "
          f"worst max |e|/bound {b.worst_ratio:.4g}")
    for p in res.files:
        print(f"wrote {p}")
    if res.best is None:
        print("no feasible design found (see report.md)", file=sys.stderr)
        return EXIT_MEANINGLESS
    ev = res.best["evaluation"]
    print(f"best: trial {res.best['number']}, objective {ev['values'][0]:.4g}, inside on "
          f"{ev['inside']}/{ev['n']} samples, worst max |e|/bound {ev['worst_ratio']:.4g}: "
          + ", ".join(f"{k} = {v:.5g}" for k, v in res.best["params"].items()))
    return EXIT_OK


def register(sub) -> None:
    """Add the ``tune`` command to the subparsers ``sub``."""
    from ftoc.catalog import shipped_tunings

    t = sub.add_parser(
        "tune", help="robust controller design over an uncertainty set (docs/design-tuning.md)",
        description="Search the parameters of a tuning file (optuna TPE, CMA-ES or random) "
        "for the design with the best objective over the uncertainty samples that keeps "
        "every sample inside its bounds (and meets the optional constraints); candidates "
        "run in parallel on Dask.  Writes DIR/best.toml, DIR/report.md, history/pareto "
        "plots; DIR/optuna.db and DIR/study.sqlite keep every candidate and run.")
    t.add_argument("tuning", metavar="TUNE", help="a tuning file (docs/design-tuning.md) or the "
                   f"name of a shipped one: {', '.join(shipped_tunings())} (`ftoc scenarios` "
                   "lists them)")
    cluster_options(t, out_help="output folder",
                    resume_help="continue the tuning in DIR (stored runs and trials are reused)")
    t.set_defaults(func=cmd_tune)
