"""What a signal must not cut in half: a commit of files, or numba at work.

The command line's signal handler (:mod:`ftoc.cli`) asks this module, and nothing else, what
the process is doing when SIGINT or SIGTERM arrives:

* :func:`in_critical_section` -- a commit of files (renames, a clean-up) runs inside
  :func:`signals_held`; the handler defers its exception until the section has ended;
* :func:`compiling` -- numba is inside LLVM (llvmlite holds its lock: numba compiles, or
  loads cached machine code): llvmlite calls back into Python through ctypes there (its
  object cache), and an exception raised in a ctypes callback is printed and dropped, so it
  too must wait (or the process exits at once).

The module is light (standard library only), so the handler can import it before numpy or
numba are loaded; :mod:`ftoc._jit` connects :func:`compiling` to numba's ``numba:llvm_lock``
events when it is imported (every kernel module imports it: before that, no ftoc kernel can
be compiling).
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator

__all__ = ["compiling", "in_critical_section", "signals_held"]

#: the signals held off in a critical section
HELD = {signal.SIGINT, signal.SIGTERM}

#: depth of the critical sections in progress
_CRITICAL = [0]
#: depth of llvmlite's lock (counted by :func:`note_llvm_lock`)
_COMPILING = [0]


def in_critical_section() -> bool:
    """True while a commit or a clean-up runs (:func:`signals_held`)."""
    return _CRITICAL[0] > 0


def compiling() -> bool:
    """True while numba is inside LLVM (llvmlite's lock is held): it compiles, or loads
    cached machine code."""
    return _COMPILING[0] > 0


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """A short critical section (a commit's renames, a clean-up) that no signal cuts in half.

    SIGINT and SIGTERM are blocked in this thread, and :func:`in_critical_section` is true:
    the command line's handler, which Python runs in the main thread even when another
    thread received the signal, then defers its exception until the section has ended.
    """
    _CRITICAL[0] += 1
    old = (signal.pthread_sigmask(signal.SIG_BLOCK, HELD)
           if hasattr(signal, "pthread_sigmask") else None)
    try:
        yield
    finally:
        if old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        _CRITICAL[0] -= 1


def note_llvm_lock(start: bool) -> None:
    """Count llvmlite's lock taken (``start``) or released: called by the listener of
    ``numba:llvm_lock`` events that :mod:`ftoc._jit` registers.  The lock is re-entrant: the
    count is its depth."""
    _COMPILING[0] = _COMPILING[0] + 1 if start else max(_COMPILING[0] - 1, 0)
