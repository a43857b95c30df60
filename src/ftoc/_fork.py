"""A command's independent pieces of work on every core: :func:`run_shared`.

ftoc's commands are single processes; where a command has independent pieces (the figures of
``ftoc plot``, Section IV and Section V of ``ftoc reproduce``), :func:`run_shared` runs a
share of them in forked children while the calling process does its own share, and returns
every piece's result in order.  A forked child starts with everything its parent has loaded
(modules, compiled kernels, the run's arrays): nothing is imported, loaded or compiled again,
and nothing but the results is pickled.  Each child sends its results (or its error) back
through a pipe and exits at once (``os._exit``: no clean-up of its parent's state).

It runs everything in the calling process instead when there is one worker or one piece, on
a platform without ``fork``, or when another thread runs (forking a threaded process can copy
a lock in its held state).  :func:`workers` is the number of processes: ``FTOC_PROCESSES`` if
set (``1``: never fork), else the cores this process may run on, at most the pieces.

:func:`paused_gc` holds off Python's cyclic garbage collector over a burst of work that
makes many short-lived objects and few cycles worth collecting at once (imports, drawing
figures): its collections cost about 0.1 s of CPU of ``ftoc plot``, and in a forked child
they touch, and so copy, every page of the parent's objects.

Standard library only (a foundation module).
"""

from __future__ import annotations

import contextlib
import gc
import os
import pickle
import select
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["run_shared", "workers", "paused_gc", "WorkerError", "ENV", "DEADLINE_S"]

#: the environment variable of :func:`workers`
ENV = "FTOC_PROCESSES"
#: the default deadline of a child's share (s), from when the parent starts waiting for it
DEADLINE_S = 3600.0


class WorkerError(RuntimeError):
    """A forked child failed: its traceback, or how it ended."""


def workers(pieces: int | None = None) -> int:
    """The processes to share ``pieces`` between: ``FTOC_PROCESSES`` (a positive integer) if
    set, else the cores this process may run on; at most ``pieces``.

    Raises
    ------
    ValueError
        If ``FTOC_PROCESSES`` is set to anything but a positive integer.
    """
    env = os.environ.get(ENV, "").strip()
    if env:
        if not env.isdigit() or int(env) < 1:
            raise ValueError(f"{ENV} must be a positive integer (1: one process), got {env!r}")
        n = int(env)
    else:
        try:
            n = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            n = os.cpu_count() or 1
    return max(1, min(n, pieces)) if pieces is not None else max(1, n)


@contextlib.contextmanager
def paused_gc() -> Iterator[None]:
    """Python's cyclic garbage collector off inside the block (nested blocks too), back on
    after it if it was on.  Nothing is lost: what reference counting frees is freed at once,
    and objects in cycles made meanwhile (a drawn figure and its canvas, with its pixel
    buffer) wait for the first collection after the block."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _can_fork() -> bool:
    return hasattr(os, "fork") and threading.active_count() == 1


def run_shared(tasks: Sequence[Callable[[], Any]], n_workers: int | None = None, *,
               deadline: float = DEADLINE_S, child_setup: Callable[[], object] | None = None
               ) -> list[Any]:
    """The results of ``tasks`` (callables without arguments), in order, the work shared
    between this process and ``n_workers - 1`` forked children.

    Child ``k`` runs the tasks ``k, k + w, k + 2w, ...`` and this process the tasks
    ``0, w, 2w, ...`` (put the longest first).  ``child_setup`` runs first in each child.
    A task's result must pickle.  A child that raises, is killed, or has not answered
    ``deadline`` seconds after this process finished its own share raises
    :class:`WorkerError` here (the other children are stopped); an exception in this
    process's own share (an interrupt included) stops the children first.

    Parameters
    ----------
    tasks : sequence of callables
    n_workers : int, optional
        Default :func:`workers` (``len(tasks)`` at most).
    """
    n = len(tasks)
    w = workers(n) if n_workers is None else max(1, min(int(n_workers), n))
    if w <= 1 or not _can_fork():
        return [task() for task in tasks]
    children: list[tuple[int, int]] = []  # (pid, read end)
    results: dict[int, Any] = {}
    _flush()  # (a child must not inherit, and write again, what this process has buffered)
    try:
        for k in range(1, w):
            r, wfd = os.pipe()
            pid = os.fork()
            if pid == 0:  # the child: never returns
                os.close(r)
                _child(tasks, range(k, n, w), wfd, child_setup)
            os.close(wfd)
            children.append((pid, r))
        for i in range(0, n, w):
            results[i] = tasks[i]()
        end = time.monotonic() + deadline
        while children:
            pid, r = children[0]
            payload = _read_all(r, end, pid)
            os.close(r)
            children.pop(0)
            status = _reap(pid, end)
            results.update(_decode(payload, status, pid))
    finally:
        for pid, r in children:  # an error here or in a child: stop the others
            os.close(r)
            _stop(pid)
    return [results[i] for i in range(n)]


def _child(tasks, share, wfd: int, setup) -> None:
    code = 0
    try:
        signal.signal(signal.SIGINT, signal.SIG_DFL)  # the parent reports an interrupt
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        if setup is not None:
            setup()
        out: tuple = ("ok", [(i, tasks[i]()) for i in share])
        payload = pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL)
    except BaseException:  # noqa: BLE001 - everything goes back to the parent
        code = 1
        payload = pickle.dumps(("error", traceback.format_exc()))
    try:
        _flush()
        with os.fdopen(wfd, "wb") as fh:
            fh.write(payload)
    finally:
        os._exit(code)


def _flush() -> None:
    import sys

    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):
            pass


def _read_all(fd: int, end: float, pid: int) -> bytes:
    chunks: list[bytes] = []
    while True:
        left = end - time.monotonic()
        if left <= 0:
            raise WorkerError(f"worker process {pid} did not finish within its deadline")
        ready, _, _ = select.select([fd], [], [], min(left, 1.0))
        if not ready:
            continue
        chunk = os.read(fd, 1 << 20)
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)


def _reap(pid: int, end: float) -> int:
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return status
        if time.monotonic() > end:
            _stop(pid)
            raise WorkerError(f"worker process {pid} did not exit within its deadline")
        time.sleep(0.005)


def _decode(payload: bytes, status: int, pid: int) -> dict[int, Any]:
    if os.WIFSIGNALED(status):
        raise WorkerError(f"worker process {pid} was killed by signal "
                          f"{signal.Signals(os.WTERMSIG(status)).name}")
    try:
        kind, body = pickle.loads(payload)
    except Exception:  # noqa: BLE001 - an empty or cut payload: say how the child ended
        raise WorkerError(f"worker process {pid} ended (status {status}) without "
                          f"its results") from None
    if kind == "error":
        raise WorkerError(f"worker process {pid} failed:\n{body}")
    return dict(body)


def _stop(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        pass
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        try:
            done, _ = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            return
        if done:
            return
        time.sleep(0.01)
    try:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    except (ProcessLookupError, ChildProcessError):
        pass
