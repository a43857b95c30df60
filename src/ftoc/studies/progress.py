"""Progress of a running study: a live ``rich`` bar on a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
import time
from typing import IO, Any

__all__ = ["StudyProgress"]


class StudyProgress:
    """A callable for :func:`ftoc.studies.execute.run_study`'s ``progress``.

    Shows points done (of those to run), failed and in flight, and the ETA.  On a terminal
    it draws a ``rich`` bar (if ``rich`` is installed); otherwise it prints a plain line at
    most every ``every`` seconds and at the end.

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

    def __call__(self, info: dict) -> None:
        if info.get("start"):
            self.total = int(info["total"])
            self.skipped = int(info.get("skipped", 0))
            self.t0 = time.monotonic()
            self._start()
            return
        self.state = {k: info[k] for k in ("done", "failed", "in_flight")}
        if self._bar is not None:
            self._bar.update(self._task, completed=self.state["done"],
                             failed=self.state["failed"], in_flight=self.state["in_flight"])
            return
        now = time.monotonic()
        if now - self._last >= self.every or self.state["done"] >= self.todo:
            self._last = now
            print(self.line(), file=self.stream, flush=True)

    @property
    def todo(self) -> int:
        """Points to run in this call (not already stored)."""
        return max(self.total - self.skipped, 0)

    def line(self) -> str:
        """The plain progress line."""
        done, failed, fl = (self.state[k] for k in ("done", "failed", "in_flight"))
        el = time.monotonic() - self.t0
        eta = el / done * (self.todo - done) if done else float("nan")
        eta_s = f"{eta:.0f} s" if eta == eta else "?"
        return (f"[{self.label}] {done}/{self.todo} done ({self.skipped} already stored), {failed} "
                f"failed, {fl} in flight, {el:.0f} s elapsed, ETA {eta_s}")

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
        TimeElapsedColumn, TimeRemainingColumn = rp.TimeElapsedColumn, rp.TimeRemainingColumn
        self._bar = Progress(
            TextColumn(f"[bold]{self.label}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("failed {task.fields[failed]}, in flight {task.fields[in_flight]}"),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
            console=Console(file=self.stream), transient=False)
        self._bar.start()
        self._task = self._bar.add_task("study", total=self.todo, failed=0, in_flight=0)

    def close(self) -> None:
        """Stop the live bar (or print the final line)."""
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        elif self.total:
            print(self.line(), file=self.stream, flush=True)
