"""Progress of a running study: a live ``rich`` bar on a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
import threading
import time
from typing import IO, Any

__all__ = ["StudyProgress"]


class StudyProgress:
    """A callable for :func:`ftoc.studies.execute.run_study`'s ``progress``.

    Shows points done (of those to run), failed and in flight, and the ETA.  On a terminal
    it draws a ``rich`` bar (if ``rich`` is installed); otherwise it prints a plain line at
    most every ``every`` seconds and at the end.

    Workers that compile (:meth:`compile_event`, fed by the runner from
    :data:`ftoc.studies.outcome.COMPILE_TOPIC`) show as "compiling on N workers", with a
    plain line when each starts and ends; the time during which any worker compiled is left
    out of the ETA (the rate is that of the points run, not of the compile).

    Parameters
    ----------
    stream : file, optional
        Where to write (default ``sys.stderr``).
    every : float
        Seconds between plain lines.
    live : bool, optional
        Force the rich bar on or off (default: when ``stream`` is a terminal).
    label : str
        The word before the bar and the lines (``ftoc tune`` shows ``tune``).
    """

    def __init__(self, stream: IO[str] | None = None, every: float = 5.0,
                 live: bool | None = None, label: str = "study"):
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.every = every
        self.live = self.stream.isatty() if live is None else live
        self.total = 0
        self.skipped = 0
        self.t0 = time.monotonic()
        self._last = 0.0
        self._bar: Any = None  # rich's Progress, when live
        self._task: Any = None
        self.state = {"done": 0, "failed": 0, "in_flight": 0}
        self.compiling: dict[str, float] = {}  # worker -> when it started compiling
        self.compile_seconds = 0.0  # time with a worker compiling, since the start
        self._busy_since: float | None = None  # since when a worker compiles
        self._lock = threading.Lock()  # compile events come from the client's loop thread

    def __call__(self, info: dict) -> None:
        if info.get("start"):
            self.total = int(info["total"])
            self.skipped = int(info.get("skipped", 0))
            with self._lock:
                self.t0 = time.monotonic()
                self.compile_seconds = 0.0  # (a warm-up's compile before the start: not run time)
                if self._busy_since is not None:
                    self._busy_since = self.t0
            self._start()
            return
        self.state = {k: info[k] for k in ("done", "failed", "in_flight")}
        if self._bar is not None:
            self._bar.update(self._task, completed=self.state["done"],
                             failed=self.state["failed"], in_flight=self.state["in_flight"],
                             eta=self._eta_text(), note=self._note())
            return
        now = time.monotonic()
        if now - self._last >= self.every or self.state["done"] >= self.todo:
            self._last = now
            print(self.line(), file=self.stream, flush=True)

    @property
    def todo(self) -> int:
        """Points to run in this call (not already stored)."""
        return max(self.total - self.skipped, 0)

    def compile_event(self, msg: dict) -> None:
        """A worker started (``msg["state"] == "start"``) or ended compiling (``"end"``,
        with its ``"seconds"``); ``msg["worker"]`` names it."""
        from ftoc._jit import compile_message

        worker, state = str(msg.get("worker", "?")), msg.get("state")
        now = time.monotonic()
        with self._lock:
            if state == "start":
                if not self.compiling:
                    self._busy_since = now
                self.compiling[worker] = now
                text = f"[{self.label}] worker {worker}: {compile_message()}; not in the ETA"
            elif state == "end" and worker in self.compiling:
                del self.compiling[worker]
                if not self.compiling and self._busy_since is not None:
                    self.compile_seconds += now - self._busy_since
                    self._busy_since = None
                text = (f"[{self.label}] worker {worker}: compiled in "
                        f"{float(msg.get('seconds') or 0.0):.0f} s")
            else:
                return
        if self._bar is not None:
            self._bar.update(self._task, note=self._note(), eta=self._eta_text())
            self._bar.console.print(text, markup=False, highlight=False)
        else:
            print(text, file=self.stream, flush=True)

    def run_seconds(self) -> float:
        """Seconds since the start with no worker compiling: the time the ETA rates."""
        with self._lock:
            busy = self.compile_seconds
            if self._busy_since is not None:
                busy += time.monotonic() - self._busy_since
            return max(time.monotonic() - self.t0 - busy, 0.0)

    def eta(self) -> float:
        """Seconds to go at the rate of the points done, compiling left out (nan before the
        first point)."""
        done = self.state["done"]
        return self.run_seconds() / done * (self.todo - done) if done else float("nan")

    def _eta_text(self) -> str:
        eta = self.eta()
        return f"{eta:.0f} s" if eta == eta else "?"

    def _note(self) -> str:
        n = len(self.compiling)
        return f", compiling on {n} worker{'s' if n > 1 else ''}" if n else ""

    def line(self) -> str:
        """The plain progress line."""
        done, failed, fl = (self.state[k] for k in ("done", "failed", "in_flight"))
        el = time.monotonic() - self.t0
        return (f"[{self.label}] {done}/{self.todo} done ({self.skipped} already stored), {failed} "
                f"failed, {fl} in flight{self._note()}, {el:.0f} s elapsed, "
                f"ETA {self._eta_text()}")

    def _start(self) -> None:
        if not self.live:
            print(f"[{self.label}] {self.todo} points to run ({self.skipped} of {self.total} "
                  f"already stored)", file=self.stream, flush=True)
            return
        from ftoc.studies.spec import MissingDependency, require

        try:
            console = require("rich.console", "the live progress bar")
            rp = require("rich.progress", "the live progress bar")
        except MissingDependency:
            self.live = False
            self._start()
            return
        Console, Progress, TextColumn = console.Console, rp.Progress, rp.TextColumn
        BarColumn, MofNCompleteColumn = rp.BarColumn, rp.MofNCompleteColumn
        TimeElapsedColumn = rp.TimeElapsedColumn
        self._bar = Progress(
            TextColumn(f"[bold]{self.label}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("failed {task.fields[failed]}, in flight {task.fields[in_flight]}"
                       "{task.fields[note]}", markup=False),
            TimeElapsedColumn(), TextColumn("ETA {task.fields[eta]}", markup=False),
            console=Console(file=self.stream), transient=False)
        self._bar.start()
        self._task = self._bar.add_task("study", total=self.todo, failed=0, in_flight=0,
                                        eta="?", note=self._note())

    def close(self) -> None:
        """Stop the live bar (or print the final line)."""
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        elif self.total:
            print(self.line(), file=self.stream, flush=True)
