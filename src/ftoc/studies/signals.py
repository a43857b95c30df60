"""SIGINT and SIGTERM while a study or a tuning runs.

:class:`Signals` turns either signal into :class:`StudyInterrupted`, raised at once in
whatever phase the run is (starting the cluster, registering the warm-up, submitting,
waiting, importing the search), except inside a commit to the store, which ends first
(:meth:`Signals.held`), and during the shutdown (:attr:`Signals.closing`), whose normal
close of the cluster a signal still cuts short (:meth:`Signals.cuttable`).  Every wait on
the cluster polls or runs under :func:`ftoc.studies.cluster.bounded`, so that the main
thread sees the signal within :data:`ftoc.studies.cluster.POLL` s.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["StudyInterrupted", "Signals"]


class StudyInterrupted(KeyboardInterrupt):
    """The study was stopped by SIGINT or SIGTERM (``signum``); what finished is stored."""

    def __init__(self, signum: int):
        super().__init__(f"study interrupted by {signal.Signals(signum).name}")
        self.signum = signum


class Signals:
    """SIGINT/SIGTERM while a study runs (main thread only).

    A context manager: inside it either signal sets :attr:`signum` (the last one received)
    and raises :class:`StudyInterrupted` at once, wherever the main thread is (every wait on
    the cluster is interruptible); inside a :meth:`held` section (a commit to the store) or
    once :attr:`closing` is set (the shutdown), it is only recorded, and :meth:`check` raises
    it when the section ends; inside a :meth:`cuttable` section (the normal close of the
    cluster, during the shutdown) the first signal raises it even so.  The previous handlers
    come back on exit.
    """

    def __init__(self):
        self.signum: int | None = None
        self.closing = False
        self._held = 0
        self._cut = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> Signals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        self.signum = signum
        if self._cut:  # once: the fast shutdown it starts is not cut again
            self._cut = False
            raise StudyInterrupted(signum)
        if not self._held and not self.closing:
            raise StudyInterrupted(signum)

    @contextmanager
    def cuttable(self) -> Iterator[None]:
        """A section of the shutdown that the first signal cuts short, with
        :class:`StudyInterrupted` (raised at once if a signal came already): the normal
        close of the cluster after a finished run, which the fast shutdown then replaces."""
        if self.signum is not None:
            raise StudyInterrupted(self.signum)
        self._cut = True
        try:
            yield
        finally:
            self._cut = False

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
