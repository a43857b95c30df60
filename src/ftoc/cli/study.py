"""``ftoc study`` (``run``, ``show``, ``compare``, ``export``, ``plot``) and ``ftoc sweep``:
studies on Dask (:mod:`ftoc.studies`, docs/studies.md).

::

    ftoc study run STUDY --out DIR [--workers N | --scheduler ADDR] [--dashboard [ADDR]]
                   [--resume]
    ftoc study show DIR
    ftoc study compare DIR [CELL_A CELL_B]
    ftoc study export DIR [--to DEST]
    ftoc study plot DIR [--to DEST]
    ftoc sweep SCENARIO --set KEY=[V1,...] [--set ...] --out DIR [--workers N]

Each command sets ``func`` (taking the parsed arguments, returning the exit status).  Bad
input raises :class:`ValueError` (exit 1), a missing optional dependency names the extra to
install (exit 1), SIGINT/SIGTERM end the run with status 128 + signal number after the
cluster is shut down (:func:`study_guard`, which ``ftoc tune`` shares).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ftoc._format import terminal_safe
from ftoc.cli.common import EXIT_INPUT, add_version

__all__ = ["register", "cmd_run", "cmd_show", "cmd_compare", "cmd_export", "cmd_plot",
           "cmd_sweep", "cluster_options", "open_cluster", "cluster_of", "study_guard",
           "DASHBOARD"]

#: where ``--dashboard`` without an address serves Dask's dashboard (the loopback only)
DASHBOARD = "127.0.0.1:8787"


def study_guard(what: str = "points", end_at_once: bool = False):
    """A command's wrapper mapping a missing extra (exit 1) and an interrupted study
    (``StudyInterrupted``: 128 + the signal, the cluster shut down) to an exit status;
    ``what`` the command keeps of an interrupted run ("points", "runs").

    Run as the program, an interrupted command ends at once (:func:`_exit_now`: its cluster
    is down and its store closed by then, and the interpreter's teardown after
    ``distributed`` and numba takes 1-1.5 s, during which a signal would be ignored); so does
    a signal that comes before the run's session or after it (while the report is printed),
    and, with ``end_at_once`` (the commands that run a cluster), the command that finished."""

    def wrap(func):
        def run(args) -> int:
            from ftoc._optional import MissingExtra
            from ftoc.cli.common import Interrupted
            from ftoc.studies.shutdown import ending_process
            from ftoc.studies.signals import StudyInterrupted

            program = getattr(args, "as_program", False)
            if program:  # a signal ends it at once (below)
                ending_process()
            try:
                code = func(args)
            except MissingExtra as err:
                print(f"ftoc: error: {err}", file=sys.stderr)
                return EXIT_INPUT
            except StudyInterrupted as err:
                print(f"ftoc: {err}; finished {what} are stored, run again with --resume",
                      file=sys.stderr)
                if program:  # the cluster is down, the store closed: skip the slow teardown
                    _exit_now(128 + err.signum)
                return 128 + err.signum
            except Interrupted as err:  # outside the session: every block is closed by now
                if program:
                    print(f"ftoc: interrupted by {err.name}", file=sys.stderr)
                    _exit_now(128 + err.signum)
                raise
            if program and end_at_once:  # the work is done, its files closed
                _exit_now(code)
            return code

        run.__doc__ = func.__doc__
        return run

    return wrap


def open_cluster(args):
    """``(client, cluster)`` for a command's cluster options, or ``(None, None)`` to let the
    runner start its own local cluster: ``--scheduler`` connects first (a clear error within
    seconds) and prints the cluster's own dashboard link; ``--dashboard`` starts the local
    cluster here with Dask's dashboard and prints its URL.  Close with
    :func:`ftoc.studies.shutdown.shutdown`."""
    from ftoc.studies.cluster import open_client

    dashboard = getattr(args, "dashboard", None)
    if args.scheduler is not None:
        client, cluster = open_client(scheduler=args.scheduler)
        try:
            link = client.dashboard_link
        except Exception:  # noqa: BLE001 - a scheduler started with --no-dashboard
            link = None
        print(f"dashboard: {link}" if link else "dashboard: the scheduler has none (it was "
              "started with --no-dashboard)", file=sys.stderr, flush=True)
        return client, cluster
    if dashboard is None:
        return None, None
    client, cluster = open_client(workers=args.workers, dashboard=dashboard)
    print(f"dashboard: {client.dashboard_link} (task stream, worker memory and CPU; open it "
          f"in a browser while the points run)", file=sys.stderr, flush=True)
    return client, cluster


@contextmanager
def cluster_of(args) -> Iterator[Any]:
    """The client of a command's cluster options (:func:`open_cluster`; ``None``: the runner
    starts its own), shut down on the way out: at once after an error or a signal, which
    also cuts a normal close short (``StudyInterrupted`` then)."""
    from ftoc.studies.shutdown import shutdown
    from ftoc.studies.signals import Signals, StudyInterrupted

    client, cluster = open_cluster(args)
    ok = signalled = False
    try:
        yield client
        ok = True
    except KeyboardInterrupt:  # StudyInterrupted: study_guard ends the program
        signalled = True
        raise
    finally:
        if client is not None and not ok:
            shutdown(client, cluster, fast=True, signalled=signalled)
    if client is not None:
        with Signals() as stop:
            stop.closing = True
            if shutdown(client, cluster, stop=stop):
                raise StudyInterrupted(stop.signum or 2)


def _exit_now(code: int) -> None:
    """End the program at once (no interpreter teardown: distributed's exit handlers can
    take seconds after a cluster was killed), after multiprocessing's own exit clean-up
    (the semaphores of the nannies' queues) and the end of its resource tracker."""
    import os

    sys.unraisablehook = lambda unraisable: None  # (a semaphore's finalizer in a thread of
    try:                                          # a cluster still starting, after the stop)
        sys.stdout.flush()
        sys.stderr.flush()
        import multiprocessing.resource_tracker as rt
        import multiprocessing.util as mu

        mu._exit_function()  # type: ignore[attr-defined]
        rt._resource_tracker._stop()  # type: ignore[attr-defined]
    except Exception:  # noqa: BLE001, S110 - best effort: the exit must happen
        pass
    finally:
        os._exit(code)


def _run_spec(load, args) -> int:
    """Open the cluster of the options (:func:`open_cluster`), then ``load()`` the study
    (which checks every point) and run it."""
    from ftoc.studies.execute import run_study
    from ftoc.studies.progress import StudyProgress
    from ftoc.studies.report import format_report, open_store

    with cluster_of(args) as client:
        spec, study_text = load()
        prog = StudyProgress(live=False if args.quiet else None)
        try:
            summary = run_study(spec, args.out, workers=args.workers, resume=args.resume,
                                progress=prog, study_text=study_text, client=client,
                                group_size=args.group_size)
        finally:
            prog.close()
    rate = summary.ran / summary.elapsed if summary.elapsed > 0 else float("nan")
    print(f"ran {summary.ran} points on {summary.workers} worker threads in "
          f"{summary.elapsed:.1f} s ({rate:.2f} points/s); store: "
          f"{Path(args.out) / 'study.sqlite'}")
    with open_store(args.out) as store:
        print(terminal_safe(format_report(store, Path(args.out) / "worst")))
    return 0


@study_guard(end_at_once=True)
def cmd_run(args) -> int:
    """``ftoc study run``."""
    from ftoc.studies.study import load_study

    def load():
        spec = load_study(args.study, max_points=args.max_points)  # a file or a shipped name
        return spec, Path(spec.source).read_text(encoding="utf-8")

    return _run_spec(load, args)


@study_guard()
def cmd_show(args) -> int:
    """``ftoc study show``: the report; the worst points go to DIR/worst/."""
    import os

    from ftoc.studies.report import format_report, open_store

    with open_store(args.dir) as store:
        folder = store.path.parent
        worst = folder / "worst"
        writable = os.access(worst if worst.is_dir() else folder, os.W_OK)
        print(terminal_safe(format_report(store, worst if writable else None)))
    if not writable:
        print(f"ftoc: note: {folder} is read-only: the worst points are not written to "
              f"{worst}", file=sys.stderr)
    return 0


@study_guard()
def cmd_compare(args) -> int:
    """``ftoc study compare``: McNemar's exact test on the paired verdicts of two cells (or
    of every pair)."""
    from ftoc.studies.report import format_compare, open_store

    if len(args.cells) not in (0, 2):
        raise ValueError(f"study compare: give two cell indices or none, got "
                         f"{len(args.cells)}")
    with open_store(args.dir) as store:
        print(format_compare(store, *args.cells))
    return 0


@study_guard()
def cmd_export(args) -> int:
    """``ftoc study export``: points.parquet and points.csv."""
    from ftoc.studies.report import export

    for p in export(args.dir, args.to):
        print(f"wrote {p}")
    return 0


@study_guard()
def cmd_plot(args) -> int:
    """``ftoc study plot``: ECDF and scatter plots (PNG and PDF)."""
    from ftoc.studies.plot import plot_study

    for p in plot_study(args.dir, args.to):
        print(f"wrote {p}")
    return 0


def _parse_set(text: str) -> tuple[str, list]:
    key, sep, values = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"--set takes KEY=[V1, V2, ...], got {text!r}")
    try:
        vals = json.loads(values)
    except json.JSONDecodeError:
        raise argparse.ArgumentTypeError(f"--set {key}: the values must be a JSON list, e.g. "
                                         f"[100, 500], got {values!r}") from None
    if not isinstance(vals, list) or not vals:
        raise argparse.ArgumentTypeError(f"--set {key}: the values must be a non-empty JSON "
                                         f"list, got {values!r}")
    return key.strip(), vals


@study_guard(end_at_once=True)
def cmd_sweep(args) -> int:
    """``ftoc sweep``: a grid study over ``--set`` values of one scenario."""
    from ftoc.studies.study import study_from_dict

    doc = {"study": {"name": Path(args.scenario).stem, "base": str(Path(args.scenario))},
           "grid": dict(args.set)}
    return _run_spec(lambda: (study_from_dict(doc, max_points=args.max_points), None), args)


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n


def cluster_options(p: argparse.ArgumentParser, *,
                    out_help: str = "output folder (study.sqlite)",
                    resume_help: str = "continue the study in DIR: finished points are skipped"
                    ) -> None:
    """``--out``, ``--workers`` | ``--scheduler``, ``--resume``, ``--group-size``,
    ``--max-points``, ``--quiet``: the options of every command that runs points on a Dask
    cluster (``study run``, ``sweep``, ``tune``)."""
    p.add_argument("--out", required=True, metavar="DIR", help=out_help)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=_workers, metavar="N",
                   help="workers of the local Dask cluster (default: the number of cores)")
    g.add_argument("--scheduler", metavar="ADDR",
                   help="address of a running Dask scheduler (tcp://HOST:PORT) instead")
    p.add_argument("--dashboard", nargs="?", const=DASHBOARD, default=None, metavar="ADDR",
                   help="start Dask's dashboard (task stream, worker memory and CPU) at ADDR "
                   f"(default {DASHBOARD}; port 0: any free one) and print its URL; with "
                   "--scheduler, the cluster's own dashboard link is printed")
    p.add_argument("--resume", action="store_true", help=resume_help)
    p.add_argument("--group-size", type=_workers, metavar="N", default=None,
                   help="points per Dask task (default: chosen from the points still to "
                   "run and the cluster's threads, up to 8; the results are the same)")
    p.add_argument("--max-points", type=_workers, metavar="N", default=None,
                   help="the most runs allowed (default 100000; checked before anything "
                   "runs)")
    p.add_argument("--quiet", action="store_true",
                   help="plain progress lines even on a terminal")


def register(subparsers) -> None:
    """Add ``study`` (``run``, ``show``, ``export``, ``plot``) and ``sweep`` to a CLI."""
    st = subparsers.add_parser(
        "study", help="Monte Carlo, grid and worst-case studies on Dask (docs/studies.md)",
        description="Run a study file on a Dask cluster and report on its store.")
    sub = st.add_subparsers(dest="study_command", required=True, metavar="STUDY_COMMAND")

    r = sub.add_parser("run", help="run a study file",
                       description="Run every point of STUDY.toml, each committed to "
                       "DIR/study.sqlite as it finishes; then print the report.")
    from ftoc.catalog import shipped_studies

    r.add_argument("study", metavar="STUDY", help="a study file (docs/studies.md) or the name "
                   f"of a shipped study: {', '.join(shipped_studies())} (`ftoc scenarios` "
                   "lists them)")
    cluster_options(r)
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("show", help="print a study's report",
                       description="Per cell and controller: probabilities of holding the "
                       "bounds and of being implementable (Wilson 95 %), quantiles of RMS, "
                       "max |e|/bound, peak torque, saturation and the implementability "
                       "metrics; the worst points written to DIR/worst/*.toml.")
    s.add_argument("dir", metavar="DIR", help="the study's output folder")
    s.set_defaults(func=cmd_show)

    c = sub.add_parser("compare", help="paired comparison of cells on the same draws",
                       description="McNemar's exact test on the inside and implementable "
                       "verdicts of two cells whose points share their draws (paired by "
                       "sample index); without CELL_A CELL_B, one line per pair of cells.")
    c.add_argument("dir", metavar="DIR", help="the study's output folder")
    c.add_argument("cells", metavar="CELL", type=int, nargs="*",
                   help="two cell indices (as 'study show' numbers them)")
    c.set_defaults(func=cmd_compare)

    e = sub.add_parser("export", help="write points.parquet and points.csv",
                       description="One row per point, one column per parameter, metric "
                       "and joint.")
    e.add_argument("dir", metavar="DIR", help="the study's output folder")
    e.add_argument("--to", metavar="DEST", help="folder to write to (default DIR)")
    e.set_defaults(func=cmd_export)

    pl = sub.add_parser("plot", help="ECDF and scatter plots (PNG and PDF)",
                        description="ECDF of max |e|/bound per cell and controller; "
                        "max |e|/bound against each random key.")
    pl.add_argument("dir", metavar="DIR", help="the study's output folder")
    pl.add_argument("--to", metavar="DEST", help="folder to write to (default DIR)")
    pl.set_defaults(func=cmd_plot)

    w = subparsers.add_parser(
        "sweep", help="run a scenario over a grid of values (a grid study)",
        description="A grid study: run SCENARIO at every combination of the --set values "
        "(dotted keys of docs/scenarios.md, e.g. plant.force.values[0][2]) on Dask, stored "
        "in DIR/study.sqlite; 'ftoc study show/export/plot DIR' read it.")
    w.add_argument("scenario", metavar="SCENARIO", help="scenario file (.toml or .json)")
    w.add_argument("--set", action="append", required=True, type=_parse_set,
                   metavar="KEY=[V1,...]", help="a key and its values as a JSON list; repeat "
                   "for a grid")
    cluster_options(w)
    w.set_defaults(func=cmd_sweep)
    add_version(r, s, c, e, pl)  # the CLI adds it to `study` and `sweep` themselves
