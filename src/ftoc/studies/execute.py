"""Running a study on Dask ``distributed``, recording every point in the store.

:func:`run_study` runs every point of a study not yet in its store, phase by phase: the grid
and random points, then the worst-case search (:mod:`ftoc.studies.worst_case`).  The parts
are modules of their own:

- :mod:`ftoc.studies.cluster`: the local cluster or an external scheduler, and the bounded
  waits on it (:data:`CLUSTER_TIMEOUT`, :func:`bounded`);
- :mod:`ftoc.studies.signals`: SIGINT/SIGTERM (:class:`Signals`, :class:`StudyInterrupted`);
- :mod:`ftoc.studies.shutdown`: closing the cluster with no process left (:func:`shutdown`);
- :mod:`ftoc.studies.outcome`: one point's run on a worker (:func:`run_point`);
- :mod:`ftoc.studies.warmup`: the compiled loops loaded on the workers before the first point;
- :mod:`ftoc.studies.runner`: the public runner (:func:`session`, :class:`Runner`), which
  ``ftoc tune`` uses too.

Their main public names are importable from here as well (``__all__``).  SIGINT/SIGTERM
end the run at once in whatever phase it is (the points in flight stay ``pending``;
``resume=True`` runs them) with :class:`StudyInterrupted`, after the cluster is shut down.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ftoc.studies.cluster import open_client
from ftoc.studies.outcome import COMPILE_TOPIC, metric_value, run_point
from ftoc.studies.outcome import _announce_compiling as _announce_compiling
from ftoc.studies.outcome import _window_ratio as _window_ratio
from ftoc.studies.points import cells, generate_points, n_points
from ftoc.studies.runner import Runner, Session, session
from ftoc.studies.shutdown import shutdown
from ftoc.studies.signals import Signals, StudyInterrupted
from ftoc.studies.spec import StudySpec
from ftoc.studies.store import StudyStore, check_out_dir
from ftoc.studies.warmup import _listen_for_compiling as _listen_for_compiling
from ftoc.studies.warmup import _stop_listening as _stop_listening
from ftoc.studies.warmup import compile_kinds, register_warmup, study_kinds
from ftoc.studies.worst_case import run_worst_case, worst_case_pending

#: the names of the study modules importable from here too (the tests', the API pages')
__all__ = ["run_study", "RunSummary", "run_point", "metric_value", "COMPILE_TOPIC",
           "StudyInterrupted", "Signals", "open_client", "shutdown", "session", "Runner",
           "Session", "compile_kinds", "register_warmup", "study_kinds"]


@dataclass
class RunSummary:
    """What a call of :func:`run_study` did."""

    out_dir: Path
    total: int
    ran: int
    counts: dict
    elapsed: float
    workers: int
    loop_time: float = 0.0
    wall_time: float = 0.0
    worst_case: dict = field(default_factory=dict)
    #: the Dask tasks that ran the points (several points per task: the runner's groups)
    tasks: int = 0


def run_study(spec: StudySpec, out_dir: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, resume: bool = False,
              progress: Callable[[dict], None] | None = None,
              study_text: str | None = None, max_in_flight: int | None = None,
              client=None, group_size: int | None = None) -> RunSummary:
    """Run every point of ``spec`` not yet in the store of ``out_dir``.

    Parameters
    ----------
    spec : StudySpec
        A checked study (:func:`ftoc.studies.load_study`).
    out_dir : path
        The output folder; ``study.sqlite`` is created there.
    workers : int, optional
        Workers of the local cluster (default: the number of cores).
    scheduler : str, optional
        Address of an existing Dask scheduler instead of a local cluster.
    resume : bool
        Continue the study already in ``out_dir`` (finished points are skipped).
    progress : callable, optional
        Called with ``{"total", "done", "failed", "in_flight", "skipped"}`` as points finish
        (``"total"`` and ``"skipped"`` once first, with ``"start": True``).
    study_text : str, optional
        The study file's text, kept in the store.
    max_in_flight : int, optional
        The most points submitted at a time (default: twice the cluster's threads in
        tasks, whatever their points).
    client : distributed.Client, optional
        An already connected client (:func:`open_client`) to use instead of ``workers`` /
        ``scheduler``; it is left open.
    group_size : int, optional
        Points per Dask task (default: chosen from the points still to submit and the
        cluster's threads, :func:`ftoc.studies.runner.group_size`); the store is the same
        whatever it is.

    Returns
    -------
    RunSummary

    Raises
    ------
    StudyError
        Bad output folder, unreachable scheduler, a store of another study.
    StudyInterrupted
        On SIGINT/SIGTERM, after the cluster is shut down.
    """
    out = Path(out_dir)
    check_out_dir(out)
    t0 = time.perf_counter()
    with session(spec, out, workers=workers, scheduler=scheduler, resume=resume,
                 study_text=study_text, client=client, progress=progress,
                 max_in_flight=max_in_flight, group_size=group_size) as run:
        return _run(spec, run, progress, t0, out)


def _run(spec: StudySpec, run: Session, progress, t0: float, out: Path) -> RunSummary:
    store = run.store
    store.add_points(generate_points(spec))
    n_todo = store.conn.execute("SELECT COUNT(*) FROM points WHERE status = 'pending' AND "
                                "phase != 'worst_case'").fetchone()[0]
    total = n_points(spec) + (len(cells(spec)) * spec.worst_case.budget
                              if spec.worst_case is not None else 0)
    skipped = total - n_todo - worst_case_pending(spec, store)
    if progress is not None:
        progress({"start": True, "total": total, "skipped": skipped, "done": 0, "failed": 0,
                  "in_flight": 0})
    runner = run.runner
    runner.run_all(_pending_points(store), keep=False, count=n_todo)
    wc = {}
    if spec.worst_case is not None:
        wc = run_worst_case(spec, store, runner)
    nthreads = runner.threads()
    return RunSummary(out_dir=out, total=total, ran=runner.done, counts=store.counts(),
                      elapsed=time.perf_counter() - t0, workers=nthreads,
                      loop_time=runner.loop_time, wall_time=runner.wall_time, worst_case=wc,
                      tasks=runner.tasks)


def _pending_points(store: StudyStore, chunk: int = 1000):
    """``(index, cell, params)`` of the pending grid/random points, read page by page (a
    study of millions of points is never held in memory)."""
    import json

    last = -1
    while True:
        rows = store.conn.execute(
            "SELECT idx, cell, params FROM points WHERE status = 'pending' AND "
            "phase != 'worst_case' AND idx > ? ORDER BY idx LIMIT ?", (last, chunk)).fetchall()
        if not rows:
            return
        for i, c, p in rows:
            yield i, c, json.loads(p)
        last = rows[-1][0]
