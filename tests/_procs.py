"""Processes of a session, read from /proc: the tests' own view of what a run left behind
(independent of ftoc's clean-up, which they check)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest


def procs_where(keep) -> list[int]:
    """The processes whose ``/proc/PID`` folder and ``stat`` fields (after the command name:
    state, ppid, pgrp, session, ...) satisfy ``keep(folder, fields)``; a process that ends
    while it is read is skipped."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
                if keep(d, stat[stat.rindex(")") + 2:].split()):
                    out.append(int(d.name))
            except (OSError, ValueError):
                continue
    return out


def session_procs(sid: int) -> list[int]:
    """Live (not zombie) processes of session ``sid``."""
    return procs_where(lambda d, fields: int(fields[3]) == sid and fields[0] != "Z")


def interrupt_group(p: subprocess.Popen, what: str, timeout: float = 10.0
                    ) -> tuple[float, str, list[int]]:
    """SIGINT to the process group of ``p`` (started in its own session, its stderr a pipe),
    as a terminal's Ctrl-C; fail naming ``what`` unless it ends within ``timeout`` s.
    Returns (seconds from the signal to the exit, its stderr, the session's processes still
    alive 2 s later)."""
    t0 = time.monotonic()
    os.killpg(p.pid, signal.SIGINT)
    try:
        p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        pytest.fail(f"{what} hung after SIGINT")
    dt = time.monotonic() - t0
    err = p.stderr.read().decode() if p.stderr is not None else ""
    if p.stderr is not None:
        p.stderr.close()
    t_end = time.monotonic() + 2.0
    left = session_procs(p.pid)
    while left and time.monotonic() < t_end:
        time.sleep(0.1)
        left = session_procs(p.pid)
    return dt, err, left
