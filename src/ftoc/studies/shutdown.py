"""Closing a study's cluster with no process left behind.

:func:`shutdown` closes the client and the cluster, each within a deadline; after a signal or
an error (``fast``) the local cluster's worker processes are killed first, so that the
process ends within about a second.  The worker processes are found in ``/proc``
(:func:`children`: this process's descendants started by ``multiprocessing``'s spawn).
"""

from __future__ import annotations

import logging
import os
import signal
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from ftoc.studies.cluster import bounded

__all__ = ["shutdown", "children"]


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
