"""The Dask cluster of a study: started or connected, and every wait on it bounded.

The default cluster is a :class:`distributed.LocalCluster` on 127.0.0.1: processes, one
thread each, as many workers as cores (``workers``).  ``scheduler="tcp://host:port"`` uses
an existing cluster (``dask scheduler`` / ``dask worker``); it must answer within
:data:`CONNECT_TIMEOUT` seconds (a refused connection fails at once).

No wait is without a deadline: every call that waits on the cluster either polls with a
short timeout (:data:`POLL`) or runs under :func:`bounded` (:data:`CLUSTER_TIMEOUT`).  The
environment variable ``FTOC_CLUSTER_TIMEOUT`` (seconds) sets both deadlines for a process
(read once, at import): a shorter one for tests, a longer one for a slow network.  A
scheduler that stops answering while points run (a frozen host, a cut network) is reported
after :data:`CLUSTER_TIMEOUT` s: the runner asks it every :data:`PING` s.

This is the one module that imports ``distributed`` (:func:`load_distributed`): the other
modules of the studies ask it for the module.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from ftoc.studies.spec import StudyError, require

__all__ = ["CONNECT_TIMEOUT", "CLUSTER_TIMEOUT", "POLL", "PING", "LOCAL_CLUSTER_CONFIG",
           "dask_setup",
           "load_distributed", "current_worker", "default_workers", "probe_scheduler",
           "bounded", "open_client", "stop_restarts", "started"]


def _env_seconds(name: str, default: float) -> float:
    """``default``, or the positive number of seconds in the environment variable ``name``
    (a bad value is an error naming the variable)."""
    text = os.environ.get(name, "").strip()
    if not text:
        return default
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise StudyError(f"{name}={text!r}: expected a positive number of seconds")
    return value


#: seconds any other call on the cluster may take (registering the warm-up with the workers,
#: asking the threads, fetching a finished point's result, waiting for a lost scheduler, a
#: scheduler that stops answering); ``FTOC_CLUSTER_TIMEOUT`` sets it
CLUSTER_TIMEOUT = _env_seconds("FTOC_CLUSTER_TIMEOUT", 60.0)
#: seconds to wait for an external scheduler (at most :data:`CLUSTER_TIMEOUT`)
CONNECT_TIMEOUT = min(6.0, CLUSTER_TIMEOUT)
#: seconds between two checks of a wait on the cluster
POLL = 0.2
#: seconds between two questions to the scheduler while points run (is it still there?)
PING = 2.0

#: the Dask settings of :func:`open_client`'s local cluster, for its scheduler, nannies and
#: workers: distributed's own periodic work, which runs whether points run or not, made
#: rarer.  Its defaults (an event-loop tick every 20 ms in every process, a statistical
#: profiler sampling each worker's threads every 10 ms, the system monitor every 0.5 s and
#: each nanny's memory check every 0.1 s) cost an idle 2-worker cluster 14 % of a core
#: (4.2 s of CPU in 30 s), 2 % with these (docs/performance.md, "Studies").  The tick
#: still reports a blocked event loop, the memory check still stops a worker past its limit
#: (within 1 s).  With a dashboard (``dashboard``), the workers' profiler stays on (its
#: "Profile" page).  An external scheduler's cluster keeps its own settings.
LOCAL_CLUSTER_CONFIG = {
    "distributed.admin.tick.interval": "500ms",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.worker.profile.enabled": False,
}


def load_distributed(what: str = "ftoc study run"):
    """The ``distributed`` module (:class:`ftoc.studies.spec.MissingDependency` naming
    ``what`` without it)."""
    return require("distributed", what)


def current_worker():
    """The Dask worker running this task, or ``None`` outside one (or without Dask)."""
    try:
        from distributed import get_worker

        return get_worker()
    except (ImportError, ValueError):  # not in a worker's task
        return None


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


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
            box["client"] = distributed.Client(addr, timeout=max(CONNECT_TIMEOUT - 1.0,
                                                                  CONNECT_TIMEOUT / 2),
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


def dask_setup(worker) -> None:
    """distributed's preload hook, run in each worker process of :func:`open_client`'s local
    cluster as it starts (its ``preload`` is this module): SIGINT is ignored there, so that a
    Ctrl-C to the process group reaches ftoc, which kills the workers, and not the workers,
    which would each print a ``KeyboardInterrupt`` traceback.  Before the hook, in the first
    second or so of a worker's interpreter start-up, SIGINT is blocked (inherited from the
    thread that started the cluster: :func:`_sigint_blocked`), so a Ctrl-C then waits, and
    is discarded here; the hook unblocks it.  (A cluster made in the main thread, as
    ``--dashboard`` does, has no such mask: a Ctrl-C in that first second can reach its
    workers.)"""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # (a SIGINT pending is discarded)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # (_sigint_blocked)


@contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread (not the main thread, which takes the signals) while a
    local cluster is made: the threads it starts inherit the mask (its event loop's, each
    nanny's process-starting one), and so does each worker process they spawn, since a
    signal mask is kept across ``fork`` and ``execve``.  A Ctrl-C to the process group in a
    worker's first second (its interpreter's start-up, before :func:`dask_setup` ignores
    SIGINT) thus stays pending and is discarded, instead of printing a ``KeyboardInterrupt``
    traceback; a worker the nanny restarts later is covered too.  SIGTERM and SIGKILL are
    not blocked: the shutdown still ends every worker.  multiprocessing's resource tracker
    is started first: its launch ends with ``SIG_UNBLOCK`` of SIGINT in the thread that
    starts it (the cluster's event loop's, which the nannies' queues would make do so)."""
    if threading.current_thread() is threading.main_thread():
        yield  # (blocked here, the process's own Ctrl-C would wait for the cluster)
        return
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()  # its first start unblocks SIGINT in its thread
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def stop_restarts(cluster) -> None:
    """Mark a local cluster's nannies closing, so that none restarts its worker when it is
    killed (a fast shutdown before the process ends, which does not close the cluster)."""
    status = load_distributed().core.Status
    for nanny in list(getattr(cluster, "workers", {}).values()):
        if hasattr(nanny, "status"):
            nanny.status = status.closing


#: whether this process has started (or connected) a cluster (:func:`open_client`, :func:`started`)
_STARTED = [False]


def started() -> bool:
    """Whether this process has started a local cluster or connected to a scheduler (so far,
    a signal may end it without a shutdown: the command line does so inside an import)."""
    return _STARTED[0]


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
    _STARTED[0] = True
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
    import dask

    config = dict(LOCAL_CLUSTER_CONFIG)
    if dashboard is not None:
        config.pop("distributed.worker.profile.enabled")
    # (read as the servers start; each nanny hands it to its worker, restarted ones too)
    with warnings.catch_warnings(), _sigint_blocked(), dask.config.set(config):
        # the HTTP (health) server moving off a busy port 8787
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           host="127.0.0.1", dashboard_address=dashboard,
                                           silence_logs=logging.ERROR, preload=[__name__])
        try:
            client = distributed.Client(cluster, set_as_default=False)
        except BaseException:
            cluster.close()
            raise
    return client, cluster
