"""Closing a study's cluster with no process left behind.

:func:`shutdown` closes the client and the cluster, each within a deadline; after a signal or
an error (``fast``) the local cluster's worker processes are killed first, so that the
process ends within about a second.  A signal during the normal close (``stop``: the run
finished, its store closed) cuts it short for that fast shutdown.  The worker processes
are found in ``/proc`` (:func:`children`: this process's descendants started by
``multiprocessing``'s spawn).
"""

from __future__ import annotations

import logging
import os
import signal
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from ftoc.studies.cluster import bounded, stop_restarts
from ftoc.studies.signals import Signals, StudyInterrupted

__all__ = ["shutdown", "children", "ending_process"]


def _worker_pids(cluster) -> list[int]:
    """The process ids of a local cluster's worker processes (those its nannies started)."""
    pids = []
    for w in list(getattr(cluster, "workers", {}).values()):
        proc = getattr(getattr(w, "process", None), "process", None)
        pid = getattr(proc, "pid", None)
        if isinstance(pid, int) and pid > 0:
            pids.append(pid)
    return pids


def _stat(pid: int) -> tuple[str, int] | None:
    """``(state, parent pid)`` of a process from ``/proc/PID/stat``, ``None`` if gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    return fields[0], int(fields[1])


def _parents() -> dict[int, int]:
    """``{pid: parent pid}`` of the live (not zombie) processes in ``/proc`` (Linux)."""
    out = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            st = _stat(int(d.name))
            if st is not None and st[0] != "Z":
                out[int(d.name)] = st[1]
    return out


def children() -> set[int]:
    """The process ids of this process's worker processes: its descendants started by
    ``multiprocessing``'s spawn (as a nanny starts its worker; not its resource tracker).
    Every process's parent is read, the command line of this process's descendants only."""
    table = _parents()
    mine, todo = set(), [os.getpid()]
    while todo:
        parent = todo.pop()
        for pid, ppid in table.items():
            if ppid == parent and pid not in mine:
                mine.add(pid)
                todo.append(pid)
    out = set()
    for pid in mine:
        try:
            if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                out.add(pid)
        except OSError:
            continue
    return out


#: whether the process ends right after a signal's shutdown (:func:`ending_process`)
_ENDING = [False]


def ending_process(on: bool = True) -> None:
    """Say that this process ends as soon as a signal's shutdown is done, without the
    interpreter's teardown (the command line run as the program: ``os._exit``, the store
    committed and closed first).  A fast shutdown after a signal then kills the local
    workers and skips closing the client and the cluster, which the exit makes moot: each
    close is bounded at 1 s, but under heavy load it is most of the time to the exit."""
    _ENDING[0] = on


def shutdown(client, cluster, *, fast: bool = False, spare: set[int] | None = None,
             signalled: bool = False, stop: Signals | None = None) -> bool:
    """Close ``client`` (best effort, 10 s) and then ``cluster`` (when not ``None``, 20 s):
    no worker process is left.

    ``fast`` (after a signal, or an error): the local cluster's worker processes are killed
    first (their points are ``pending`` in the store anyway), then the client and the
    cluster closed within about 2 s in all; any worker process still alive is killed at the
    end, and so is every child process started since ``spare`` (the children before the
    cluster started: a worker the nanny restarted meanwhile).  ``signalled`` (the fast
    shutdown after a signal), when the process ends right after (:func:`ending_process`):
    only the kills, no close.

    ``stop`` (the run's :class:`~ftoc.studies.signals.Signals`, during a normal close): a
    signal that comes while the client and the cluster close (which takes about 2 s, more
    under load) cuts the close short, and the fast shutdown after a signal follows at once.
    Returns whether that happened (the caller then raises :class:`StudyInterrupted`).
    """
    pids = _worker_pids(cluster) if cluster is not None else []
    cut = False
    if not fast and stop is not None:
        try:
            with stop.cuttable():
                _closed_in_thread(client, cluster, pids)
            return False
        except StudyInterrupted:  # the close goes on in its thread, or is moot (the exit)
            fast = signalled = cut = True
    with _quiet_logs(fast):
        if fast and spare is not None and cluster is not None:
            pids = sorted(set(pids) | (children() - spare))
        _shutdown(client, cluster, pids, fast, close=not (fast and signalled and _ENDING[0]))
        if fast and spare is not None and cluster is not None:
            _kill_children(sorted(children() - spare))
    return cut


def _closed_in_thread(client, cluster, pids: list[int]) -> None:
    """The normal close (:func:`_shutdown`, within its own deadlines: 10 s and 20 s) run in a
    helper thread, so that the main thread, waiting for it, takes a signal at once."""
    try:
        bounded(lambda: _shutdown(client, cluster, pids, fast=False), 32.0,
                "closing the client and the cluster")
    except TimeoutError:
        _kill_children(pids)
        raise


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


def _shutdown(client, cluster, pids: list[int], fast: bool, close: bool = True) -> None:
    if not close and cluster is not None:
        try:
            stop_restarts(cluster)  # (a worker restarted now would outlive the kills)
        except Exception:  # noqa: BLE001 - best effort: the kills below still happen
            pass
    if fast:
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
    if not close:
        _kill_children(pids)  # reaped, so that the exit finds no worker left
        return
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
    me = os.getpid()
    killed = []
    for pid in pids:
        st = _stat(pid)
        if st is None or st[0] == "Z" or st[1] != me:
            continue  # gone, or not ours (any more)
        try:
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
        except OSError:
            continue
    t_end = time.monotonic() + 2.0
    while killed and time.monotonic() < t_end:
        killed = [pid for pid in killed if (_stat(pid) or ("Z",))[0] != "Z"]  # dead: reaped
        if killed:                                                              # or a zombie
            time.sleep(0.01)
