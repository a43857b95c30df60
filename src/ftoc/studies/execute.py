"""Running a study on Dask ``distributed``, recording every point in the store.

The default cluster is a :class:`distributed.LocalCluster` on 127.0.0.1: processes, one
thread each, as many workers as cores (``workers``).  ``scheduler="tcp://host:port"`` uses
an existing cluster (``dask scheduler`` / ``dask worker``); it must answer within
:data:`CONNECT_TIMEOUT` seconds (a refused connection fails at once).  Each worker process
imports ftoc and loads the compiled loop once (a warm-up run when it starts,
:func:`warmup_plugin`), then runs points.  A worker that compiles (a cold numba cache, or a
kind of point its cache lacks) says so on the topic :data:`COMPILE_TOPIC`, which the client
hands to a progress with a ``compile_event`` method (:class:`ftoc.studies.progress.
StudyProgress` shows "compiling" and leaves the compile out of its ETA).

The client keeps at most ``2 x threads`` points in flight and commits each finished point
at once.  SIGINT/SIGTERM raise :class:`StudyInterrupted` at once in whatever phase the run is
(starting the cluster, registering the warm-up, submitting, waiting, importing the search),
except inside a commit to the store, which ends first (:meth:`Signals.held`); the worker
processes of a local cluster are then killed and the client and cluster closed, each within
a deadline (:func:`shutdown`), so the process ends within about a second with no process
left.  The points that were in flight stay ``pending`` and ``resume=True`` runs them.

No wait is without a deadline: every call that waits on the cluster either polls with a
short timeout or runs under :func:`bounded` (:data:`CLUSTER_TIMEOUT`).  A worker that dies
has its points rerun elsewhere by the scheduler; a point whose workers keep dying is
recorded as ``error``.  A worker lost while the warm-up plugin is registered (start-up) is
retried until :data:`CLUSTER_TIMEOUT`; the study goes on while any worker remains.  A lost
scheduler stops the run with a :class:`StudyError` naming its address (the points in
flight stay ``pending``).

The runner is public, for what runs points of a study but is not one (``ftoc tune``'s
candidates): :func:`session` opens the cluster, the store and the signal handling and closes
them on the way out; its :class:`Runner` runs any ``(index, cell, params)`` points and
commits each as it finishes; :class:`Signals` and :func:`shutdown` are its parts.
"""

from __future__ import annotations

import io
import logging
import math
import os
import signal
import socket
import threading
import time
import traceback
import uuid
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from ftoc.studies.points import (
    Point,
    base_doc,
    cells,
    generate_points,
    n_points,
    point_doc,
    with_stop,
)
from ftoc.studies.spec import DEFAULT_METRICS, StudyError, StudySpec, WorstCaseSpec, require
from ftoc.studies.store import STORE_NAME, StudyStore, check_out_dir, lock_out_dir

__all__ = ["run_point", "run_study", "StudyInterrupted", "RunSummary", "CONNECT_TIMEOUT",
           "default_workers", "metric_value", "open_client", "probe_scheduler", "Signals",
           "Runner", "Session", "session", "shutdown", "bounded", "register_warmup",
           "CLUSTER_TIMEOUT", "COMPILE_TOPIC", "compile_kinds", "study_kinds"]

#: seconds to wait for an external scheduler
CONNECT_TIMEOUT = 6.0
#: seconds any other call on the cluster may take (registering the warm-up with the workers,
#: asking the threads, fetching a finished point's result, waiting for a lost scheduler)
CLUSTER_TIMEOUT = 60.0
#: seconds between two checks of a wait on the cluster
POLL = 0.2

#: the Dask event topic on which workers announce numba compiling (``{"worker", "state":
#: "start" | "end", "seconds"}``; seconds of the compile, at its end)
COMPILE_TOPIC = "ftoc-compile"


class StudyInterrupted(KeyboardInterrupt):
    """The study was stopped by SIGINT or SIGTERM (``signum``); what finished is stored."""

    def __init__(self, signum: int):
        super().__init__(f"study interrupted by {signal.Signals(signum).name}")
        self.signum = signum


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


# --- the worker side -----------------------------------------------------------------------
def _announce_compiling(worker=None):
    """``watch_compilation``'s callbacks that log compiling on :data:`COMPILE_TOPIC` as
    ``worker`` (default: the Dask worker running this task; both ``None`` outside one)."""
    if worker is None:
        try:
            from distributed import get_worker

            worker = get_worker()
        except (ImportError, ValueError):  # not in a worker's task: nobody to tell
            return None, None
    t0 = [0.0]

    def start() -> None:
        t0[0] = time.perf_counter()
        worker.log_event(COMPILE_TOPIC, {"worker": worker.address, "state": "start"})

    def end() -> None:
        worker.log_event(COMPILE_TOPIC, {"worker": worker.address, "state": "end",
                                         "seconds": time.perf_counter() - t0[0]})

    return start, end


def run_point(doc: Mapping, metrics: Sequence[str] = DEFAULT_METRICS,
              signals: Sequence[str] = (), window: Sequence | None = None) -> dict:
    """Run one point's scenario and return its outcome (never raises for a bad run).

    Parameters
    ----------
    doc : mapping
        The scenario dict.
    metrics : sequence of str
        The metrics to keep (``controller``, ``status`` and ``status_code`` always are).
    signals : sequence of str
        Logged signals to return as an ``.npz`` blob.
    window : (start, end or None), optional
        The window of ``window_max_error_over_bound`` (per joint, the largest ``e / eu`` or
        ``e / el`` over the steps of the logged intervals with ``start <= t <= end``, from
        the envelopes); default: the scenario's RMS window (``sim.rms_window``).

    Returns
    -------
    dict
        ``status`` (``ok``, ``diverged`` or ``error``), ``status_code``, ``metrics`` (``None``
        on error), ``error`` (message or ``None``), ``truncated`` (the run stopped at its
        first violation, ``sim.stop_on``: its metrics as :func:`ftoc.result.truncate`
        leaves them), ``wall_time`` (the whole call, s), ``loop_time`` (the simulation
        loop, s), ``compile_time`` (numba compiling, s: 0 on a warm cache), ``worker``
        (host:pid), ``signals`` (bytes or ``None``).  In a Dask worker, compiling is
        announced on :data:`COMPILE_TOPIC`.
    """
    from ftoc import simulate
    from ftoc._jit import CompileWatch, watch_compilation
    from ftoc.result import truncate
    from ftoc.scenario import scenario_from_dict

    t0 = time.perf_counter()
    worker = f"{socket.gethostname()}:{os.getpid()}"
    watch = CompileWatch()
    start, end = _announce_compiling()
    try:
        with watch_compilation(start, end, watch=watch):
            res = simulate(scenario_from_dict(doc), raise_on_failure=False)
    except Exception as err:  # a point that raises is recorded, the study goes on
        tb = traceback.format_exception_only(type(err), err)[-1].strip()
        return {"status": "error", "status_code": None, "metrics": None, "error": tb,
                "wall_time": time.perf_counter() - t0, "loop_time": None,
                "compile_time": watch.seconds, "worker": worker, "signals": None}
    m = res.metrics
    kept: dict[str, Any] = {"controller": m.get("controller"), "status": m.get("status"),
                            "status_code": m.get("status_code")}
    for name in metrics:
        if name in m:
            kept[name] = _plain(m[name])
    if "failure" in m:
        kept["failure"] = _plain(m["failure"])
    kept["truncated"] = bool(m.get("truncated"))  # sim.stop_on: stopped at its first violation
    if "window_max_error_over_bound" in metrics:
        win = window if window is not None else m.get("rms_window_requested")
        if win is not None:
            kept["window_max_error_over_bound"] = _window_ratio(res.signals, win)
    if "volts_limit_fraction" in metrics:
        kept["volts_limit_fraction"] = _volts_limit_fraction(res, m.get("startup"))
    if kept["truncated"]:
        truncate(kept)
    ok = m.get("status_code") == 0
    error = None
    if not ok:
        f = m.get("failure", {}) or {}
        error = f"{m.get('status')} at t = {f.get('time')} s (step {f.get('step')})"
    blob = None
    if signals:
        import numpy as np

        buf = io.BytesIO()
        arrays: dict[str, Any] = {s: np.asarray(res.signals[s]) for s in signals
                                  if s in res.signals}
        np.savez_compressed(buf, **arrays)
        blob = buf.getvalue()
    return {"status": "ok" if ok else "diverged", "status_code": m.get("status_code"),
            "metrics": kept, "error": error, "truncated": kept["truncated"],
            "wall_time": time.perf_counter() - t0,
            "loop_time": _plain(m.get("loop_time_s")), "compile_time": watch.seconds,
            "worker": worker, "signals": blob}


def _window_ratio(sig: Mapping, window: Sequence) -> list[float]:
    """Per joint, the largest ``e / eu`` (or ``e / el`` below zero) over the logged rows with
    ``start <= t <= end``, from the rows' envelopes ``e_min``, ``e_max`` (every step of the
    logged interval, docs/metrics.md) against the bounds at the row: with any
    ``sim.log_every``, no step's error is missed."""
    import numpy as np

    t, lo, hi = (np.asarray(sig[k]) for k in ("t", "el", "eu"))
    e_lo = np.asarray(sig["e_min"] if "e_min" in sig else sig["e"])
    e_hi = np.asarray(sig["e_max"] if "e_max" in sig else sig["e"])
    t1 = np.inf if len(window) < 2 or window[1] is None else window[1]
    sel = (t >= window[0]) & (t <= t1) & np.all(np.isfinite(e_lo) & np.isfinite(e_hi), axis=1)
    if not sel.any():
        return [float("nan")] * e_hi.shape[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.maximum(e_hi[sel] / hi[sel], e_lo[sel] / lo[sel])
    return [float(v) for v in ratio.max(axis=0)]


def _volts_limit_fraction(res, startup) -> list[float]:
    """Per joint, the fraction of the logged samples from ``startup`` (s, the run's
    ``sim.startup``) on with the valve command (``volts``, a hydraulic actuator's logged
    signal) at its rated volts (:func:`ftoc.actuators.valve_limit_fraction`); NaN without
    a valve command."""
    import numpy as np

    from ftoc.actuators import valve_limit_fraction

    sig = res.signals
    n = np.asarray(sig["e"]).shape[1]
    if "volts" not in sig:
        return [float("nan")] * n
    valve = (res.scenario.get("plant", {}).get("actuator", {}) or {}).get("valve", {})
    rated = ([v.get("rated_volts", 10.0) for v in valve] if isinstance(valve, list)
             else valve.get("rated_volts", 10.0))
    frac = valve_limit_fraction(sig["t"], sig["volts"], rated,
                                0.0 if startup is None else float(startup))
    return [float(x) for x in frac]


def _plain(v):
    import numpy as np

    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple | np.ndarray):
        return [_plain(x) for x in v]
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


def _tiny(doc: Mapping) -> dict:
    from ftoc.studies.points import set_key

    d = set_key(doc, "sim.duration", 10 * float(doc["sim"]["dt"]))
    d = set_key(d, "sim.rms_window", [0.0, None])
    return set_key(d, "sim.log_every", 1)


def warmup_plugin(doc: Mapping):
    """A ``WorkerPlugin`` that runs a 10-step version of ``doc`` when a worker starts (or
    joins later), so that each worker loads the compiled loop once, before its first point.
    The run is in a thread: the worker's event loop stays free to announce a compile
    (:data:`COMPILE_TOPIC`) and to answer the scheduler's heartbeats meanwhile."""
    plugin = require("distributed.diagnostics.plugin", "ftoc study run")

    class WarmUp(plugin.WorkerPlugin):  # type: ignore[name-defined]  # (an optional module)
        name = "ftoc-warmup"

        def __init__(self, doc: Mapping):
            self.doc = dict(doc)

        async def setup(self, worker=None) -> None:
            import asyncio

            await asyncio.get_running_loop().run_in_executor(None, _warm_up, self.doc, worker)

    return WarmUp(_tiny(doc))


def study_kinds(spec: StudySpec) -> dict[str, dict]:
    """One 10-step scenario dict per loop the study's base scenario and cells compile (the
    base's first), keyed by the engine, the integrator and the numba type of the loop model
    (with the default per-kind loops, :func:`ftoc.loop.static_kinds`, each controller,
    timing and actuator is its own loop; with integer kinds every cell shares one).  Found
    without compiling anything; a cell whose short version does not build is left out (its
    points compile their own)."""
    from numba import typeof

    from ftoc.loop import prepare
    from ftoc.scenario import scenario_from_dict

    base = base_doc(spec)
    out: dict[str, dict] = {}
    # the base scenario first: the warm-up plugin's run (it then only loads from the cache)
    for doc in [_tiny(base)] + [_tiny(point_doc(spec, c.params, base=base))
                                for c in cells(spec)]:
        try:
            sc = scenario_from_dict(doc)
            pr = prepare(sc)
        except Exception:  # noqa: BLE001 - e.g. a window beyond the short run: not warmed
            continue
        out.setdefault(f"{sc.plant.engine}|{pr.integrator}|{typeof(pr.model)}", doc)
    return out


def compile_kinds(client, spec: StudySpec, stop: Signals | None = None) -> int:
    """Compile the study's loops (:func:`study_kinds`) before any point runs: one short run
    of each, spread over the workers, so that each kind is compiled once (on a cold cache,
    every worker compiling every kind at its first point would multiply the CPU time by the
    workers) and the kinds compile in parallel; the workers then load them from the cache.
    Returns the number of kinds.  A signal (:class:`Signals`) cancels the runs and raises
    :class:`StudyInterrupted`."""
    distributed = require("distributed")
    token = uuid.uuid4().hex[:8]
    futs = [client.submit(run_point, doc, (), key=f"ftoc-compile-{token}-{i}", pure=False)
            for i, doc in enumerate(study_kinds(spec).values())]
    pending = list(futs)
    try:
        while pending:
            if stop is not None:
                stop.check()
            try:
                res = distributed.wait(pending, timeout=POLL)
            except TimeoutError:
                continue
            pending = list(res.not_done)
    except BaseException:  # a signal (raised at once by Signals) or a lost scheduler
        try:
            client.cancel(pending)
        except Exception:  # noqa: BLE001 - a cluster going down: the shutdown ends them
            pass
        raise
    return len(futs)


def _warm_up(doc: Mapping, worker) -> None:
    """The warm-up run of :func:`warmup_plugin`, its compiling announced as ``worker``."""
    from ftoc._jit import watch_compilation

    with watch_compilation(*_announce_compiling(worker)):
        run_point(doc, ())


def metric_value(outcome: Mapping | None, metric: str) -> float:
    """The worst-case score of an outcome: the largest ``metric`` over the joints
    (``inf`` for a diverged run, ``nan`` for an error)."""
    if outcome is None or outcome.get("status") == "error":
        return math.nan
    if outcome.get("status") != "ok":
        return math.inf
    vals = outcome["metrics"].get(metric)
    if vals is None:
        return math.nan
    vals = [float(x) for x in (vals if isinstance(vals, list) else [vals])]
    return max(vals) if vals else math.nan


# --- the client side -----------------------------------------------------------------------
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


def probe_scheduler(scheduler: str, timeout: float = 5.0) -> str:
    """Check that something listens at a ``tcp://HOST:PORT`` scheduler address; return the
    address with its ``tcp://``.  A refused connection fails at once, an address that does
    not answer within ``timeout`` s fails then.

    Raises
    ------
    StudyError
        Naming the address.
    """
    addr = scheduler if "://" in scheduler else f"tcp://{scheduler}"
    proto, _, rest = addr.partition("://")
    host, sep, port = rest.rpartition(":")
    if proto != "tcp" or not sep or not port.isdigit() or not host:
        raise StudyError(f"--scheduler {scheduler}: expected tcp://HOST:PORT")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as err:
        raise StudyError(f"--scheduler {scheduler}: no Dask scheduler answered "
                         f"({type(err).__name__}: {err}); start one with 'dask scheduler' "
                         f"(docs/studies.md)") from None
    return addr


def _connect(distributed, addr: str):
    """``distributed.Client(addr)``, given up after :data:`CONNECT_TIMEOUT` s even if the
    other end accepts the connection but never completes Dask's handshake."""
    box: dict[str, Any] = {}

    def target():
        try:
            box["client"] = distributed.Client(addr, timeout=CONNECT_TIMEOUT - 1.0,
                                               set_as_default=False)
        except BaseException as err:  # noqa: BLE001 - handed to the caller
            _drop_half_made_client(err, distributed)
            box["error"] = err.with_traceback(None)

    th = threading.Thread(target=target, name="ftoc-connect", daemon=True)
    th.start()
    th.join(CONNECT_TIMEOUT)
    if "client" in box:
        return box["client"]
    if "error" in box:
        raise box["error"]
    raise TimeoutError(f"no Dask handshake from {addr} within {CONNECT_TIMEOUT:g} s")


def bounded(fn: Callable[[], Any], timeout: float, what: str) -> Any:
    """``fn()`` run in a helper thread and given up after ``timeout`` s (``TimeoutError``
    naming ``what``); its exception is raised here.  The main thread waits in short
    ``join``s, so that a signal still interrupts it."""
    box: dict[str, Any] = {}

    def target():
        try:
            box["value"] = fn()
        except BaseException as err:  # noqa: BLE001 - handed to the caller
            box["error"] = err

    th = threading.Thread(target=target, name="ftoc-bounded", daemon=True)
    th.start()
    t_end = time.monotonic() + timeout
    while th.is_alive() and time.monotonic() < t_end:
        th.join(POLL)
    if "error" in box:
        raise box["error"]
    if "value" in box or not th.is_alive():
        return box.get("value")
    raise TimeoutError(f"{what}: no answer from the Dask cluster within {timeout:g} s")


def _drop_half_made_client(err: BaseException, distributed) -> None:
    """Mark the ``Client`` whose constructor raised ``err`` closed: otherwise its
    ``__del__`` tries to close it at exit, waits 10 s for a scheduler that is not there and
    prints "Exception ignored in Client.__del__"."""
    tb = err.__traceback__
    while tb is not None:
        obj = tb.tb_frame.f_locals.get("self")
        if isinstance(obj, distributed.Client):
            obj.status = "closed"
            return
        tb = tb.tb_next


def open_client(workers: int | None = None, scheduler: str | None = None,
                dashboard: str | None = None):
    """A ``distributed.Client`` and the ``LocalCluster`` it owns (``None`` for an external
    scheduler).

    ``dashboard`` (``HOST:PORT``, e.g. ``127.0.0.1:8787``; port 0: any free one) starts the
    local cluster's Dask dashboard there (task stream, worker memory and CPU; it needs
    ``bokeh``, in the studies extra); its address is then ``client.dashboard_link``.  Without
    it the local cluster has no dashboard.  An external scheduler has its own.

    Raises
    ------
    StudyError
        The scheduler does not answer within :data:`CONNECT_TIMEOUT` s, or ``workers`` < 1.
    """
    distributed = require("distributed", "ftoc study run")
    if dashboard is not None and scheduler is None:
        require("bokeh", "the Dask dashboard (--dashboard)")
    if scheduler is not None:
        addr = probe_scheduler(scheduler)
        try:
            client = _connect(distributed, addr)
        except Exception as err:  # noqa: BLE001 - timeouts, refusals, a non-Dask service
            msg = " ".join(str(err).split())[:200]
            raise StudyError(f"--scheduler {scheduler}: no Dask scheduler answered within "
                             f"{CONNECT_TIMEOUT:g} s ({type(err).__name__}: {msg}); start one "
                             f"with 'dask scheduler' (docs/studies.md)") from None
        return client, None
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise StudyError(f"--workers must be >= 1, got {n}")
    with warnings.catch_warnings():  # the HTTP (health) server moving off a busy port 8787
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           host="127.0.0.1", dashboard_address=dashboard,
                                           silence_logs=logging.ERROR)
    try:
        client = distributed.Client(cluster, set_as_default=False)
    except BaseException:
        cluster.close()
        raise
    return client, cluster



class Signals:
    """SIGINT/SIGTERM while a study runs (main thread only).

    A context manager: inside it either signal sets :attr:`signum` (the last one received)
    and raises :class:`StudyInterrupted` at once, wherever the main thread is (every wait on
    the cluster is interruptible); inside a :meth:`held` section (a commit to the store) or
    once :attr:`closing` is set (the shutdown), it is only recorded, and :meth:`check` raises
    it when the section ends.  The previous handlers come back on exit.
    """

    def __init__(self):
        self.signum: int | None = None
        self.closing = False
        self._held = 0
        self._old: dict[int, Any] = {}

    def __enter__(self) -> Signals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        self.signum = signum
        if not self._held and not self.closing:
            raise StudyInterrupted(signum)

    @contextmanager
    def held(self) -> Iterator[None]:
        """A section a signal does not cut: it is raised by :meth:`check` after it."""
        self._held += 1
        try:
            yield
        finally:
            self._held -= 1

    def check(self) -> None:
        """Raise :class:`StudyInterrupted` if a signal came (outside a held section)."""
        if self.signum is not None and not self._held and not self.closing:
            raise StudyInterrupted(self.signum)

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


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
        Called with ``{"done", "failed", "in_flight"}`` as points finish.
    max_in_flight : int, optional
        Points submitted at a time (default: twice the cluster's threads).

    :meth:`run_all` runs ``(index, cell, params)`` points; ``done``, ``failed``,
    ``loop_time`` and ``wall_time`` count what it ran.
    """

    def __init__(self, client, store: StudyStore, spec: StudySpec, stop: Signals,
                 progress: Callable[[dict], None] | None = None,
                 max_in_flight: int | None = None):
        distributed = require("distributed")
        self.distributed = distributed
        self.client = client
        self.store = store
        self.spec = spec
        self.stop = stop
        self.progress = progress
        self.max_in_flight = max_in_flight
        self.base = base_doc(spec)
        self.cell_docs: dict[int, dict] = {}
        self.token = uuid.uuid4().hex[:8]
        self.in_flight: dict[Any, int] = {}
        self.done = 0
        self.failed = 0
        self.loop_time = 0.0
        self.wall_time = 0.0
        self._limit_at = 0.0
        self._limit = 2

    def limit(self) -> int:
        if self.max_in_flight is not None:
            return self.max_in_flight
        now = time.monotonic()
        if now > self._limit_at:
            threads = sum(bounded(self.client.nthreads, CLUSTER_TIMEOUT,
                                  "asking the workers' threads").values())
            self._limit = max(2, 2 * threads)
            self._limit_at = now + 2.0
        return self._limit

    def doc(self, cell: int, params: Mapping) -> dict:
        """The scenario dict of a point: the base, its cell's parameters, then ``params``."""
        if cell not in self.cell_docs:
            cell_params = next(c.params for c in cells(self.spec) if c.index == cell)
            self.cell_docs[cell] = point_doc(self.spec, cell_params, base=self.base)
        return point_doc(self.spec, params, base=self.cell_docs[cell])

    def submit(self, index: int, doc: Mapping) -> None:
        fut = self.client.submit(run_point, doc, list(self.spec.metrics),
                                 list(self.spec.signals), self.spec.window,
                                 key=f"ftoc-{self.token}-{index}", pure=False)
        self.in_flight[fut] = index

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

    def _result(self, fut) -> dict:
        """The outcome of a finished future, fetched within :data:`CLUSTER_TIMEOUT` s (a
        failed point, or one whose result cannot be fetched, is an ``error`` outcome; a
        cancelled one means the scheduler is gone)."""
        cancelled = getattr(self.distributed, "CancelledError", ())
        t_end = time.monotonic() + CLUSTER_TIMEOUT
        while True:
            try:
                return fut.result(timeout=POLL)
            except TimeoutError as err:
                if time.monotonic() < t_end:
                    continue
                msg = f"TimeoutError: no result from the cluster within {CLUSTER_TIMEOUT:g} s"
                del err
            except Exception as err:  # KilledWorker after repeated deaths, cancellation
                if (isinstance(err, cancelled) or type(err).__name__.endswith("CancelledError")
                        or getattr(self.client, "status", "running") != "running"):
                    raise self.lost_scheduler(type(err).__name__) from None
                msg = f"{type(err).__name__}: {' '.join(str(err).split())[:300]}"
            return {"status": "error", "status_code": None, "metrics": None, "error": msg,
                    "wall_time": None, "loop_time": None, "worker": None, "signals": None}

    def wait_some(self) -> dict[int, dict]:
        """Wait for at least one future; commit and return the finished outcomes."""
        cut: list[float] = []
        while True:
            self._check_stop()
            self._check_client(cut)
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
            outcome = self._result(fut)
            index = self.in_flight.pop(fut)
            with self.stop.held():  # a commit is never cut by a signal
                self.store.record(index, outcome)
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
                           "in_flight": len(self.in_flight)})

    def run_all(self, todo: Iterable[tuple[int, int, dict]], keep: bool = True
                ) -> dict[int, dict]:
        """Run ``(index, cell, params)`` points; return their outcomes by index (none unless
        ``keep``)."""
        out: dict[int, dict] = {}
        it = iter(todo)
        exhausted = False
        while True:
            while not exhausted and len(self.in_flight) < self.limit():
                self._check_stop()
                try:
                    index, cell, params = next(it)
                except StopIteration:
                    exhausted = True
                    break
                self.submit(index, with_stop(self.spec, self.doc(cell, params), index))
            if not self.in_flight:
                return out
            done = self.wait_some()
            if keep:
                out.update(done)


def run_study(spec: StudySpec, out_dir: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, resume: bool = False,
              progress: Callable[[dict], None] | None = None,
              study_text: str | None = None, max_in_flight: int | None = None,
              client=None) -> RunSummary:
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
        Points submitted at a time (default: twice the cluster's threads).
    client : distributed.Client, optional
        An already connected client (:func:`open_client`) to use instead of ``workers`` /
        ``scheduler``; it is left open.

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
                 max_in_flight=max_in_flight) as run:
        return _run(spec, run, progress, t0, out)


def _worker_pids(cluster) -> list[int]:
    """The process ids of a local cluster's worker processes (those its nannies started)."""
    pids = []
    for w in list(getattr(cluster, "workers", {}).values()):
        proc = getattr(getattr(w, "process", None), "process", None)
        pid = getattr(proc, "pid", None)
        if isinstance(pid, int) and pid > 0:
            pids.append(pid)
    return pids


def _proc_table() -> dict[int, tuple[int, str]]:
    """``{pid: (parent pid, command line)}`` of the processes in ``/proc`` (Linux)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if fields[0] != "Z":
            out[int(d.name)] = (int(fields[1]), cmd)
    return out


def children() -> set[int]:
    """The process ids of this process's worker processes: its descendants started by
    ``multiprocessing``'s spawn (as a nanny starts its worker; not its resource tracker)."""
    table = _proc_table()
    mine, todo = set(), [os.getpid()]
    while todo:
        parent = todo.pop()
        for pid, (ppid, _) in table.items():
            if ppid == parent and pid not in mine:
                mine.add(pid)
                todo.append(pid)
    return {pid for pid in mine if "spawn_main" in table[pid][1]}


def shutdown(client, cluster, *, fast: bool = False, spare: set[int] | None = None) -> None:
    """Close ``client`` (best effort, 10 s) and then ``cluster`` (when not ``None``, 20 s):
    no worker process is left.

    ``fast`` (after a signal, or an error): the local cluster's worker processes are killed
    first (their points are ``pending`` in the store anyway), then the client and the
    cluster closed within about 2 s in all; any worker process still alive is killed at the
    end, and so is every child process started since ``spare`` (the children before the
    cluster started: a worker the nanny restarted meanwhile).
    """
    pids = _worker_pids(cluster) if cluster is not None else []
    with _quiet_logs(fast):
        if fast and spare is not None and cluster is not None:
            pids = sorted(set(pids) | (children() - spare))
        _shutdown(client, cluster, pids, fast)
        if fast and spare is not None and cluster is not None:
            _kill_children(sorted(children() - spare))


@contextmanager
def _quiet_logs(quiet: bool) -> Iterator[None]:
    """Silence distributed's and asyncio's logs (a fast shutdown kills workers mid-call:
    their "Stream is closed" errors say nothing to the user)."""
    if not quiet:
        yield
        return
    loggers = [logging.getLogger(n) for n in ("distributed", "asyncio", "tornado")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, lev in zip(loggers, levels, strict=True):
            lg.setLevel(lev)


def _shutdown(client, cluster, pids: list[int], fast: bool) -> None:
    if fast:
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
    try:
        if fast:
            bounded(lambda: client.close(timeout=1), 1.0, "closing the client")
        else:
            client.close(timeout=10)
    except Exception:  # noqa: BLE001 - closing is best effort; the cluster must still close
        pass
    if cluster is not None:
        try:
            if fast:
                bounded(lambda: cluster.close(timeout=1), 1.0, "closing the cluster")
            else:
                cluster.close(timeout=20)
        except Exception:  # noqa: BLE001 - the processes are killed below
            if not fast:
                raise
        finally:
            _kill_children(pids)


def _kill_children(pids: Sequence[int]) -> None:
    """SIGKILL those of ``pids`` that are still this process's children (not a reused id),
    and wait (2 s at most) until each is dead (multiprocessing reaps it)."""
    table = _proc_table()
    killed = []
    for pid in pids:
        if table.get(pid, (None,))[0] != os.getpid():
            continue  # gone, or not ours (any more)
        try:
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
        except OSError:
            continue
    t_end = time.monotonic() + 2.0
    while killed and time.monotonic() < t_end:
        killed = [pid for pid in killed if pid in _proc_table()]  # zombies are left out
        if killed:
            time.sleep(0.01)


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
            max_in_flight: int | None = None) -> Iterator[Session]:
    """Everything the points of ``spec`` run in, opened in order and closed on the way out.

    SIGINT/SIGTERM become a flag (:class:`Signals`); a local cluster is started
    (:func:`open_client`, unless ``client`` is given); the store ``out_dir/study.sqlite`` is
    opened for the run (:meth:`StudyStore.open_for_run`: a new one, or ``resume``) and the
    study's cells added; the loop of each kind the cells use is compiled once, spread over
    the workers (:func:`compile_kinds`), and every worker loads the compiled loop before its
    first point (:func:`warmup_plugin`).  The :class:`Runner` yielded (in :class:`Session`) runs any
    points.  On the way out, normal or not, the store is closed and the cluster shut down
    (:func:`shutdown`; a ``client`` given is left open), and the signal handlers restored.

    Raises
    ------
    StudyError
        Bad output folder, unreachable scheduler, a store of another study.
    """
    out = Path(out_dir)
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
                                                max_in_flight))
                failed = False
            finally:
                if listening:
                    _stop_listening(client)
                store.close()
        finally:
            stop.closing = True  # the shutdown is not cut short by a second signal
            if own and client is not None:
                shutdown(client, cluster, fast=failed, spare=before)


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


def register_warmup(client, plugin, timeout: float = CLUSTER_TIMEOUT) -> None:
    """Register the warm-up ``plugin`` with the cluster, again while a worker dies during
    it (the scheduler's broadcast then fails: "Stream is closed"), until ``timeout`` s; then
    wait until at least one worker is there.

    Raises
    ------
    StudyError
        No worker is left, or the cluster does not answer, within ``timeout`` s.
    """
    t_end = time.monotonic() + timeout
    last = ""
    while True:
        left = t_end - time.monotonic()
        try:
            bounded(lambda: client.register_plugin(plugin, name="ftoc-warmup"), max(left, 1.0),
                    "registering the warm-up with the workers")
            if sum(bounded(client.nthreads, max(left, 1.0), "asking the workers").values()):
                return
            last = "no worker connected"
        except StudyError:
            raise
        except Exception as err:  # noqa: BLE001 - a worker lost during the broadcast
            last = f"{type(err).__name__}: {' '.join(str(err).split())[:200]}"
        if time.monotonic() > t_end:
            raise StudyError(f"the Dask workers did not start within {timeout:g} s ({last})")
        time.sleep(POLL)


def _listen_for_compiling(client, progress) -> bool:
    """Hand the workers' compile announcements (:data:`COMPILE_TOPIC`) to
    ``progress.compile_event`` (in the client's event-loop thread), if it has one."""
    handler = getattr(progress, "compile_event", None)
    if handler is None:
        return False

    def on_event(event) -> None:
        _, msg = event
        handler(msg)

    client.subscribe_topic(COMPILE_TOPIC, on_event)
    return True


def _stop_listening(client) -> None:
    try:
        client.unsubscribe_topic(COMPILE_TOPIC)
    except Exception:  # noqa: BLE001 - a client already closing: nothing left to hear
        pass


def _run(spec: StudySpec, run: Session, progress, t0: float, out: Path) -> RunSummary:
    store, client = run.store, run.client
    store.add_points(generate_points(spec))
    n_todo = store.conn.execute("SELECT COUNT(*) FROM points WHERE status = 'pending' AND "
                                "phase != 'worst_case'").fetchone()[0]
    total = n_points(spec) + (len(cells(spec)) * spec.worst_case.budget
                              if spec.worst_case is not None else 0)
    skipped = total - n_todo - (_wc_pending(spec, store))
    if progress is not None:
        progress({"start": True, "total": total, "skipped": skipped, "done": 0, "failed": 0,
                  "in_flight": 0})
    runner = run.runner
    runner.run_all(_pending_points(store), keep=False)
    wc = {}
    if spec.worst_case is not None:
        wc = _worst_case(spec, store, runner)
    nthreads = sum(bounded(client.nthreads, CLUSTER_TIMEOUT, "asking the workers").values())
    return RunSummary(out_dir=out, total=total, ran=runner.done, counts=store.counts(),
                      elapsed=time.perf_counter() - t0, workers=nthreads,
                      loop_time=runner.loop_time, wall_time=runner.wall_time, worst_case=wc)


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


def _wc_pending(spec: StudySpec, store: StudyStore) -> int:
    if spec.worst_case is None:
        return 0
    done = store.conn.execute("SELECT COUNT(*) FROM points WHERE phase = 'worst_case' AND "
                              "status != 'pending'").fetchone()[0]
    return len(cells(spec)) * spec.worst_case.budget - done


def _worst_case(spec: StudySpec, store: StudyStore, runner: Runner) -> dict:
    """CMA-ES per grid cell, all cells' populations in parallel; replays stored results."""
    import json

    from ftoc.studies.search import CmaSearch

    wc = cast(WorstCaseSpec, spec.worst_case)  # (called for a study with [worst_case])
    first = n_points(spec)
    searches = {c.index: CmaSearch(wc.box, wc.budget, sigma0=wc.sigma0, popsize=wc.popsize,
                                   seed=wc.seed) for c in cells(spec)}
    cell_params = {c.index: c.params for c in cells(spec)}
    while any(not s.done for s in searches.values()):
        asked: dict[int, list[tuple[int, dict]]] = {}
        todo = []
        for ci, s in searches.items():
            if s.done:
                continue
            pts = []
            for k, x in enumerate(s.ask()):
                index = first + ci * wc.budget + s.used + k
                params = {**cell_params[ci], **x}
                pts.append((index, params))
                row = store.get(index)
                if row is None:
                    store.add_points([Point(index=index, phase="worst_case", cell=ci,
                                            params=params, sample=s.used + k)])
                elif row["status"] != "pending":
                    if json.dumps(row["params"]) != json.dumps(json.loads(
                            json.dumps(params))):
                        raise StudyError(f"{store.path}: stored worst-case point {index} has "
                                         f"other parameters than this run's search")
                    continue
                todo.append((index, ci, params))
            asked[ci] = pts
        runner.run_all(todo)
        for ci, pts in asked.items():
            values = [metric_value(store.get(i), wc.metric) for i, _ in pts]
            searches[ci].tell([0.0 if math.isnan(v) else v for v in values])
    out = {}
    for ci, s in searches.items():
        r = s.result()
        out[ci] = {"x": r.x, "value": r.value}
    return out
