"""Helpers for tests that signal a real ``ftoc`` process."""

from __future__ import annotations

import signal
import subprocess
import time


def wait_for_handlers(proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Poll ``/proc/PID/status`` until the process catches SIGTERM (ftoc's handler).

    Before that, a signal meets Python's defaults (SIGTERM kills with -15, SIGINT raises
    KeyboardInterrupt in the middle of an import): on a loaded machine the interpreter can
    still be importing numpy after a fixed sleep, so a test must wait for this instead.
    """
    bit = 1 << (signal.SIGTERM - 1)
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end and proc.poll() is None:
        try:
            with open(f"/proc/{proc.pid}/status") as fh:
                for line in fh:
                    if line.startswith("SigCgt:") and int(line.split()[1], 16) & bit:
                        return
        except OSError:
            pass
        time.sleep(0.002)
