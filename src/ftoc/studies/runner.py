"""The studies' public runner: a session on the cluster, and points run through it.

:func:`session` opens the cluster (:mod:`ftoc.studies.cluster`), the store and the signal
handling (:class:`ftoc.studies.signals.Signals`), compiles the study's loops on the workers
(:mod:`ftoc.studies.warmup`), and closes them on the way out (:func:`ftoc.studies.shutdown.
shutdown`).  Its :class:`Runner` runs any ``(index, cell, params)`` points and commits each
as it finishes: a study's phases (:mod:`ftoc.studies.execute`, :mod:`ftoc.studies.
worst_case`) and what runs points of a study but is not one (``ftoc tune``'s candidates).

The runner sends several points per Dask task (:func:`group_size`: up to
:data:`GROUP_CAP`, fewer as the points still to submit run out, so that the last tasks do
not leave a worker idle), keeps at most ``2 x threads`` tasks in flight, and commits each
finished task's points at once, in one transaction.  A worker that dies has its task rerun
elsewhere by the scheduler; a group whose workers keep dying is split, each of its points
run as its own task, so that only a point whose workers keep dying is recorded as
``error``.  A lost scheduler stops the run with a
:class:`StudyError` naming its address (the points in flight stay ``pending``).  After a
signal the worker processes of a local cluster are killed and the client and cluster
closed, each within a deadline, so the process ends within about a second with no process
left; the points that were in flight stay ``pending`` and ``resume=True`` runs them.  A
signal during the normal close of a finished run cuts that close short the same way (and
raises :class:`~ftoc.studies.signals.StudyInterrupted` after it).
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ftoc.studies.cluster import (
    CLUSTER_TIMEOUT,
    PING,
    POLL,
    bounded,
    load_distributed,
    open_client,
)
from ftoc.studies.outcome import run_points
from ftoc.studies.points import base_doc, cells, point_doc, with_stop
from ftoc.studies.shutdown import _kill_children, children, shutdown
from ftoc.studies.signals import Signals, StudyInterrupted
from ftoc.studies.spec import StudyError, StudySpec
from ftoc.studies.store import STORE_NAME, StudyStore, lock_out_dir
from ftoc.studies.warmup import (
    _listen_for_compiling,
    _stop_listening,
    compile_kinds,
    register_warmup,
    warmup_plugin,
)

__all__ = ["Runner", "Session", "session", "group_size", "GROUP_CAP"]

#: the most points one Dask task runs (:func:`group_size`)
GROUP_CAP = 8
#: the groups each of the cluster's threads is left of the points still to submit
GROUPS_PER_THREAD = 4


def group_size(remaining: int, threads: int, cap: int = GROUP_CAP) -> int:
    """Points in the next Dask task: ``remaining // (4 x threads)``, clipped to ``[1, cap]``.

    ``remaining`` counts the points of this call not yet submitted (the next one included).
    While many are left, each task runs ``cap`` points, so that the scheduler's traffic, the
    submission, the fetch and the commit are paid once per ``cap`` points; as they run out
    the groups shrink, down to one point, so that every thread still has about four tasks
    to take and the last tasks end at about the same time (a CMA-ES generation of 63 points
    on 2 threads: groups of 7, 7, 6, 5, 4, ... then 15 single points).
    """
    return max(1, min(cap, remaining // (GROUPS_PER_THREAD * max(threads, 1))))


def _check_group(group: int | None) -> int | None:
    """``group`` (points per Dask task: ``None`` for :func:`group_size`), checked."""
    if group is None:
        return None
    if isinstance(group, bool) or not isinstance(group, int) or group < 1:
        raise StudyError(f"group_size must be a whole number of points per Dask task, >= 1 "
                         f"(or None: chosen from the pending points), got {group!r}")
    return group


class Runner:
    """Submit points, keep a bounded number in flight, commit each result.

    Parameters
    ----------
    client : distributed.Client
        The cluster's client.
    store : StudyStore
        The open store: each finished point is recorded at once (:meth:`StudyStore.record`).
    spec : StudySpec
        The study whose base scenario and cells the points' parameters change.
    stop : Signals
        Its flag ends a wait with :class:`StudyInterrupted`.
    progress : callable, optional
        Called with ``{"done", "failed", "in_flight"}`` (points) as tasks finish.
    max_in_flight : int, optional
        The most points submitted at a time (default: no limit on points; twice the
        cluster's threads in tasks).
    group_size : int, optional
        Points per Dask task (default: :func:`group_size`, from the points still to
        submit and the cluster's threads).

    :meth:`run_all` runs ``(index, cell, params)`` points; ``done``, ``failed``,
    ``loop_time`` and ``wall_time`` count what it ran, ``tasks`` the Dask tasks.
    """

    def __init__(self, client, store: StudyStore, spec: StudySpec, stop: Signals,
                 progress: Callable[[dict], None] | None = None,
                 max_in_flight: int | None = None, group_size: int | None = None):
        distributed = load_distributed()
        self.distributed = distributed
        self.client = client
        self.store = store
        self.spec = spec
        self.stop = stop
        self.progress = progress
        self.max_in_flight = max_in_flight
        self.group = _check_group(group_size)
        self.base = base_doc(spec)
        self.cell_docs: dict[int, dict] = {}
        self.token = uuid.uuid4().hex[:8]
        self.in_flight: dict[Any, tuple[list[int], list[dict]]] = {}  # task -> its points
        self.points_in_flight = 0
        self.retry: list[tuple[int, dict]] = []  # the points of a split group, to run alone
        self.tasks = 0
        self.done = 0
        self.failed = 0
        self.loop_time = 0.0
        self.wall_time = 0.0
        self._limit_at = 0.0
        self._limit = 2
        self._asked_at = time.monotonic()

    def limit(self) -> int:
        """Tasks in flight at most: twice the cluster's threads (asked at most every 2 s)."""
        now = time.monotonic()
        if now > self._limit_at:
            self._limit = max(2, 2 * self.threads())
            self._limit_at = now + 2.0
        return self._limit

    def next_group(self, remaining: int) -> int:
        """Points of the next task (0: none now), of ``remaining`` still to submit."""
        if self.max_in_flight is not None:
            room = self.max_in_flight - self.points_in_flight
            if room <= 0:
                return 0
        elif len(self.in_flight) >= self.limit():
            return 0
        else:
            room = remaining
        g = self.group if self.group is not None else group_size(remaining, self.limit() // 2)
        return max(1, min(g, room, remaining))

    def threads(self, timeout: float = CLUSTER_TIMEOUT) -> int:
        """The cluster's threads, asked of the scheduler: one that does not answer within
        ``timeout`` s, or cannot be asked, is lost (:meth:`lost_scheduler`)."""
        try:
            n = sum(bounded(self.client.nthreads, timeout,
                            "asking the workers' threads").values())
        except TimeoutError:
            raise self.lost_scheduler(f"no answer within {timeout:g} s") from None
        except Exception as err:  # noqa: BLE001 - a closed comm: the scheduler is gone
            raise self.lost_scheduler(type(err).__name__) from None
        self._asked_at = time.monotonic()
        return n

    def doc(self, cell: int, params: Mapping) -> dict:
        """The scenario dict of a point: the base, its cell's parameters, then ``params``."""
        if cell not in self.cell_docs:
            cell_params = next(c.params for c in cells(self.spec) if c.index == cell)
            self.cell_docs[cell] = point_doc(self.spec, cell_params, base=self.base)
        return point_doc(self.spec, params, base=self.cell_docs[cell])

    def submit(self, indices: Sequence[int], docs: Sequence[dict]) -> None:
        """Submit one task running the points ``indices`` (their scenario dicts ``docs``)."""
        key = f"ftoc-{self.token}-{indices[0]}" + (f"-{indices[-1]}" if len(indices) > 1
                                                    else "")
        fut = self.client.submit(run_points, list(docs), list(self.spec.metrics),
                                 list(self.spec.signals), self.spec.window, key=key,
                                 pure=False)
        self.in_flight[fut] = (list(indices), list(docs))
        self.points_in_flight += len(indices)
        self.tasks += 1

    def _check_stop(self) -> None:
        self.stop.check()

    def _check_client(self, since: list[float]) -> None:
        """Raise :class:`StudyError` when the client has been cut from its scheduler for
        :data:`CLUSTER_TIMEOUT` s (``since``: when it was first seen so)."""
        status = getattr(self.client, "status", "running")
        if status == "running":
            since.clear()
            return
        if not since:
            since.append(time.monotonic())
        if status in ("closed", "failed") or time.monotonic() - since[0] > CLUSTER_TIMEOUT:
            raise self.lost_scheduler(f"client {status}")

    def lost_scheduler(self, why: str) -> StudyError:
        """The named error of a scheduler that went away (the points in flight stay
        pending)."""
        addr = getattr(getattr(self.client, "scheduler", None), "address", None) or "?"
        return StudyError(f"lost the Dask scheduler at {addr} ({why}); the finished points "
                          f"are stored: restart the scheduler (or drop --scheduler) and run "
                          f"again with --resume")

    def _result(self, fut) -> list[dict] | dict:
        """The outcomes of a finished task's points, fetched within :data:`CLUSTER_TIMEOUT`
        s; a failed task, or one whose result cannot be fetched, is one ``error`` outcome
        (a dict, not a list); a cancelled one means the scheduler is gone.

        The fetch is one call with the whole deadline, never a loop of short ones:
        ``Future.result(timeout)`` cancels a fetch still under way at its timeout, and
        distributed's ``sync`` then lets the cancellation escape as an ``UnboundLocalError``
        (its ``result`` never assigned) instead of a ``TimeoutError``.  A loop of 0.2 s
        fetches thus never fetched a result that takes longer to move (a point's signals, a
        loaded machine), and recorded every such point as an error.  A fetch that ends
        without a result asks the scheduler, which must then answer within :data:`PING` s
        (it has had the whole deadline already): one that does not is lost (the point stays
        ``pending``), not the points' error."""
        cancelled = getattr(self.distributed, "CancelledError", ())
        try:
            return fut.result(timeout=CLUSTER_TIMEOUT)
        except (TimeoutError, UnboundLocalError):
            try:  # a frozen scheduler: StudyError, the point kept pending
                self.threads(PING)
            except StudyError:
                raise self.lost_scheduler(f"no answer within {CLUSTER_TIMEOUT:g} s") from None
            msg = f"TimeoutError: no result from the cluster within {CLUSTER_TIMEOUT:g} s"
        except Exception as err:  # KilledWorker after repeated deaths, cancellation
            if (isinstance(err, cancelled) or type(err).__name__.endswith("CancelledError")
                    or getattr(self.client, "status", "running") != "running"):
                raise self.lost_scheduler(type(err).__name__) from None
            msg = f"{type(err).__name__}: {' '.join(str(err).split())[:300]}"
        return {"status": "error", "status_code": None, "metrics": None, "error": msg,
                "wall_time": None, "loop_time": None, "worker": None, "signals": None}

    def wait_some(self) -> dict[int, dict]:
        """Wait for at least one task; commit and return the finished points' outcomes.

        A task that failed as a whole (its workers kept dying, or its result could not be
        fetched) with several points is split: each point is submitted again as its own
        task (:meth:`run_all` submits them first), so that one point does not take its
        group's others down."""
        cut: list[float] = []
        while True:
            self._check_stop()
            self._check_client(cut)
            if time.monotonic() - self._asked_at > PING:  # a frozen scheduler answers nothing
                self.threads()
            try:
                res = self.distributed.wait(list(self.in_flight), timeout=POLL,
                                            return_when="FIRST_COMPLETED")
            except TimeoutError:
                continue
            except Exception as err:  # noqa: BLE001 - FuturesCancelledError: the scheduler
                raise self.lost_scheduler(type(err).__name__) from None
            if res.done:
                break
        out = {}
        for fut in res.done:
            got = self._result(fut)
            indices, docs = self.in_flight.pop(fut)
            self.points_in_flight -= len(indices)
            if isinstance(got, dict):
                if len(indices) > 1:  # the group failed as a whole: its points one by one
                    self.retry.extend(zip(indices, docs, strict=True))
                    continue
                got = [got]
            pairs = list(zip(indices, got, strict=True))
            with self.stop.held():  # a commit is never cut by a signal
                self.store.record_many(pairs)
            for index, outcome in pairs:
                self.done += 1
                self.failed += outcome["status"] != "ok"
                self.loop_time += outcome.get("loop_time") or 0.0
                self.wall_time += outcome.get("wall_time") or 0.0
                out[index] = outcome
        self._check_stop()
        self.report()
        return out

    def report(self) -> None:
        if self.progress is not None:
            self.progress({"done": self.done, "failed": self.failed,
                           "in_flight": self.points_in_flight})

    def run_all(self, todo: Iterable[tuple[int, int, dict]], keep: bool = True,
                count: int | None = None) -> dict[int, dict]:
        """Run ``(index, cell, params)`` points; return their outcomes by index (none unless
        ``keep``).

        ``count``: how many points ``todo`` holds (default ``len(todo)``; an iterable
        without a length and no ``count`` runs one point per task).  The points are sent
        in groups of consecutive points (:meth:`next_group`)."""
        out: dict[int, dict] = {}
        if count is None:
            count = len(todo) if hasattr(todo, "__len__") else None  # type: ignore[arg-type]
        it = iter(todo)
        remaining = count if count is not None else 0
        exhausted = False
        while True:
            while True:
                self._check_stop()
                if self.retry:  # a split group's points, one task each, first
                    if self.next_group(1) == 0:
                        break
                    index, doc = self.retry.pop(0)
                    self.submit([index], [doc])
                    continue
                if exhausted:
                    break
                g = self.next_group(max(remaining, 1))
                if g == 0:
                    break
                indices, docs = [], []
                for _ in range(g):
                    try:
                        index, cell, params = next(it)
                    except StopIteration:
                        exhausted = True
                        break
                    indices.append(index)
                    docs.append(with_stop(self.spec, self.doc(cell, params), index))
                remaining -= len(indices)
                if indices:
                    self.submit(indices, docs)
            if not self.in_flight and not self.retry:
                return out
            done = self.wait_some()
            if keep:
                out.update(done)


@dataclass
class Session:
    """What :func:`session` opened: the client, the store, the runner and the stop flag."""

    client: Any
    store: StudyStore
    runner: Runner
    stop: Signals


@contextmanager
def session(spec: StudySpec, out_dir: str | Path, *, workers: int | None = None,
            scheduler: str | None = None, resume: bool = False,
            study_text: str | None = None, client=None,
            progress: Callable[[dict], None] | None = None,
            max_in_flight: int | None = None,
            group_size: int | None = None) -> Iterator[Session]:
    """Everything the points of ``spec`` run in, opened in order and closed on the way out.

    SIGINT/SIGTERM become a flag (:class:`Signals`); a local cluster is started
    (:func:`open_client`, unless ``client`` is given); the store ``out_dir/study.sqlite`` is
    opened for the run (:meth:`StudyStore.open_for_run`: a new one, or ``resume``) and the
    study's cells added; the loop of each kind the cells use is compiled once, spread over
    the workers (:func:`compile_kinds`), and every worker loads the compiled loop before its
    first point (:func:`warmup_plugin`).  The :class:`Runner` yielded (in :class:`Session`)
    runs any points (``group_size`` of them per Dask task: :class:`Runner`).  On the way
    out, normal or not, the store is closed and the cluster shut down (:func:`shutdown`; a
    ``client`` given is left open), and the signal handlers restored.

    Raises
    ------
    StudyError
        Bad output folder, unreachable scheduler, a store of another study.
    """
    out = Path(out_dir)
    _check_group(group_size)  # before anything starts
    with Signals() as stop, lock_out_dir(out):
        if not resume and (out / STORE_NAME).exists():  # refused before the cluster starts
            raise StudyError(f"{out / STORE_NAME} already exists: pass --resume to continue "
                             f"that study, or choose another --out")
        own = client is None
        cluster = None
        failed = True
        before = children()
        try:
            if own:
                client, cluster = _start_local(workers, scheduler, stop, before)
            store = StudyStore.open_for_run(out_dir, spec, resume=resume,
                                            study_text=study_text)
            listening = _listen_for_compiling(client, progress)
            try:
                with client.as_current():
                    with stop.held():
                        store.add_cells(cells(spec))
                    stop.check()
                    compile_kinds(client, spec, stop)  # each kind once, before the warm-up
                    register_warmup(client, warmup_plugin(base_doc(spec)))
                    yield Session(client=client, store=store, stop=stop,
                                  runner=Runner(client, store, spec, stop, progress,
                                                max_in_flight, group_size))
                failed = False
            finally:
                with stop.held():  # the store is closed, whatever signal comes
                    if listening:
                        _stop_listening(client)
                    store.close()
                    stop.closing = True
        finally:
            stop.closing = True  # the shutdown is not cut short by a second signal
            signalled = stop.signum is not None
            if own and client is not None:  # a signal cuts a normal close short (stop)
                shutdown(client, cluster, fast=failed or signalled, spare=before,
                         signalled=signalled, stop=None if failed or signalled else stop)
            if not failed and stop.signum is not None:  # a signal once the points were done
                raise StudyInterrupted(stop.signum)


def _start_local(workers: int | None, scheduler: str | None, stop: Signals,
                 spare: set[int] | None = None):
    """:func:`open_client` in a helper thread, so that a signal interrupts the wait for the
    workers; a cluster that comes up after the signal is shut down there (no process left)."""
    box: dict[str, Any] = {}
    done = threading.Event()
    abandoned = threading.Event()

    def target():
        try:
            box["value"] = open_client(workers, scheduler)
        except BaseException as err:  # noqa: BLE001 - handed to the caller
            box["error"] = err
        if abandoned.is_set() and "value" in box:
            shutdown(*box["value"], fast=True)
        done.set()

    th = threading.Thread(target=target, name="ftoc-cluster-start", daemon=True)
    th.start()
    t_end = time.monotonic() + CLUSTER_TIMEOUT
    try:
        while not done.wait(POLL):
            if time.monotonic() > t_end:
                raise StudyError(f"the local Dask cluster did not start within "
                                 f"{CLUSTER_TIMEOUT:g} s")
    except BaseException:
        abandoned.set()
        if done.is_set() and "value" in box:
            shutdown(*box["value"], fast=True, spare=spare)
        else:  # the workers started so far are killed; the thread closes what comes up
            _kill_children(sorted(children() - (spare or set())))
        raise
    if "error" in box:
        raise box["error"]
    return box["value"]
