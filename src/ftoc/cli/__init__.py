"""The ``ftoc`` command line.

::

    ftoc simulate SCENARIO --out DIR [--set KEY=VALUE ...] [--controller bc|fbcst|proposed]
                  [--duration S] [--timing continuous|sampled] [--sample-period S] [--plot]
    ftoc show METRICS.json [--scenario]
    ftoc scenarios [--print NAME]
    ftoc plot RUN_DIR [--out DIR] [--svg]
    ftoc compare RUN_DIR RUN_DIR ... --out FIG [--label TEXT ...] [--svg]
    ftoc export RUN_DIR --format parquet|csv|netcdf [--out FILE] [--long]
    ftoc study run|show|export|plot ...   (docs/studies.md)
    ftoc sweep SCENARIO --set KEY=[V1,...] --out DIR [--workers N]   (a grid study)
    ftoc tune TUNE --out DIR [--workers N | --scheduler ADDR] [--resume]   (ftoc.tuning)
    ftoc reproduce --out DIR [--svg] [--section all|iv|v] [--scenario SCENARIO]
    ftoc codegen SCENARIO --out DIR [--sample-period S] [--precision double|float] [--check]
    ftoc warmup

SCENARIO is a .toml/.json file, a run folder or the name of a shipped scenario; STUDY and
TUNE are files or the names of shipped ones (``ftoc scenarios`` lists them).  Every command
takes ``--version``.

One module per command (``ftoc.cli.simulate``, ``ftoc.cli.plot``, ...; see :data:`COMMANDS`), each
with a ``register(subparsers)`` function; this module assembles them and maps errors to exit
codes.

Exit status (``docs/reliability.md``): 0 ok; 1 bad input (a scenario or result file, a
missing file, a missing optional extra, an output folder that cannot be written, too little
memory); 2 command-line
usage; 3 the simulation stopped on numerical trouble (its partial result is saved); 4 the run
finished but is meaningless (outside its bounds by far; saved); 5 an internal error (a bug:
please report it); 130 interrupted by SIGINT, 143 by SIGTERM.  Every error is one line on
stderr, ``ftoc: error: ...``, naming the file and the key; ``--debug`` (anywhere on the line,
or ``FTOC_DEBUG=1``) also prints the traceback.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from collections.abc import Sequence

from ftoc import _critical, _files
from ftoc.cli import (
    codegen,
    compare,
    export,
    plot,
    reproduce,
    scenarios,
    simulate,
    study,
    tune,
    warmup,
)
from ftoc.cli.common import (
    EXIT_INPUT,
    EXIT_INTERNAL,
    EXIT_MEANINGLESS,
    EXIT_OK,
    EXIT_SIMULATION,
    EXIT_USAGE,
    Failure,
    Interrupted,
    add_version,
    format_metrics,
    missing_extra_message,
)

__all__ = ["EXIT_INPUT", "EXIT_INTERNAL", "EXIT_MEANINGLESS", "EXIT_OK", "EXIT_SIMULATION",
           "EXIT_USAGE", "Interrupted", "build_parser", "format_metrics", "install_signal_handlers",
           "main"]

#: the command modules, in the order of ``ftoc --help``
COMMANDS = (simulate, scenarios, plot, compare, export, study, tune, reproduce, codegen,
            warmup)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ftoc``."""
    p = argparse.ArgumentParser(
        prog="ftoc", description="Finite-time output control of manipulators with "
        "time-varying output constraints (Tran et al., IEEE Access 2022).",
        epilog="exit status: 0 ok, 1 bad input, 2 usage error, 3 simulation stopped on "
        "numerical trouble, 4 meaningless run (outside its bounds by far), 5 internal error, "
        "130/143 interrupted by SIGINT/SIGTERM. --debug (anywhere) shows tracebacks. "
        "Scenario keys: docs/scenarios.md.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for mod in COMMANDS:
        mod.register(sub)
    add_version(p, *sub.choices.values())  # --version on ftoc and on every command
    return p


#: a signal received during an import, raised as soon as the import is done
_pending: list[int] = []
_RETRY = 0.01  # s between checks for the end of an import


def _importing(frame) -> bool:
    """True when ``frame`` runs inside the import machinery (a module being initialised):
    an exception there would leave the module half initialised."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def _in_commit() -> bool:
    return _critical.in_critical_section()


def _defer(frame) -> bool:
    """True when an exception must wait: inside an import, a commit of files
    (:func:`ftoc._critical.in_critical_section`), or numba's compiler
    (:func:`ftoc._critical.compiling`: llvmlite calls back into Python through ctypes there,
    and an exception raised in a ctypes callback is printed and dropped, so the run would go
    on as if no signal had come)."""
    return _importing(frame) or _in_commit() or _critical.compiling()


def _exit_now(signum: int) -> bool:
    """Inside an import or numba's compiler, for a command that exits at once on an interrupt
    (:func:`_exits_in_import`, run as the program): discard the saves in progress, print the line
    and exit here, rather than wait for the import to end (``import numba`` alone takes
    0.3-0.7 s; loading the cached kernels as long).  False inside a commit, which must end
    first, and when ``main`` was called as a function."""
    if not _may_exit_now():
        return False
    _quiet_exit()
    _exit_at_once(signum)
    return True  # pragma: no cover - os._exit does not return


def _may_exit_now() -> bool:
    """Whether an interrupt may end the process here and now (run as the program, a command
    of :func:`_exits_in_import`, outside a commit)."""
    return _program[0] and _exits_in_import() and not _in_commit()


#: taken by whichever thread prints the interrupt's line and ends the process (the main
#: thread, or :func:`_watch`): the line is printed once
_ENDING = threading.Lock()
#: how long the main thread waits for the watcher to end the process (s)
_WATCHER_DEADLINE = 5.0


def _claim_ending() -> bool:
    """Become the one thread that ends the process (False: another one already is)."""
    return _ENDING.acquire(blocking=False)


def _let_watcher_end(signum: int) -> None:
    """The watcher is ending the process: wait for it (within a deadline, then end it here)."""
    threading.Event().wait(_WATCHER_DEADLINE)
    os._exit(128 + signum)  # pragma: no cover - the watcher's os._exit came first


def _exit_at_once(signum: int) -> None:
    """From the main thread: :func:`_end_process`, or wait for the watcher if that one is
    ending the process already."""
    if not _claim_ending():
        _let_watcher_end(signum)
    _end_process(signum)


def _end_process(signum: int) -> None:
    """Discard the saves in progress, print the interrupt's line and ``os._exit(128 + signum)``
    (in the thread that claimed the ending, :func:`_claim_ending`)."""
    _files.discard_unfinished()
    clear = "\r\033[K" if sys.stderr.isatty() else ""  # a compile notice's spinner line
    print(f"{clear}ftoc: interrupted by {signal.Signals(signum).name}", file=sys.stderr)
    _fast_exit(128 + signum)


# --- the watcher: an interrupt inside a long call into C --------------------------------------
#: the read end of the watcher's pipe (-1: no watcher), and the write end, which Python's
#: C-level signal handler writes every caught signal's number to (``signal.set_wakeup_fd``)
_WAKEUP = [-1, -1]


def _start_watcher() -> None:
    """Start :func:`_watch`, woken by Python's C-level signal handler through a pipe.

    Python runs a signal's handler in the main thread, between two bytecodes: while the main
    thread is inside one long call into C, the handler waits for the call to return.  Loading
    the cached loop is such a call (llvmlite's calls into LLVM: tenths of a second on a
    loaded machine); llvmlite calls LLVM through ctypes, which releases the GIL, so another
    Python thread can run meanwhile.  The watcher is that thread: the C-level handler writes
    the signal's number into the pipe, the watcher wakes and, where the main thread's handler
    would end the process at once (:func:`_exit_now`: inside an import or numba's compiler,
    nothing to clean up but the saves in progress), ends it, without waiting for the call.
    Elsewhere it does nothing, and the main thread's handler acts as before.
    """
    if _WAKEUP[0] != -1 or os.name != "posix":
        return
    r, w = os.pipe()
    os.set_blocking(w, False)  # the C handler never blocks on a full pipe
    try:
        signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except (ValueError, OSError):  # pragma: no cover - not the main thread of the main
        os.close(r)                # interpreter
        os.close(w)
        return
    _WAKEUP[:] = [r, w]
    threading.Thread(target=_watch, args=(r,), name="ftoc-signal-watcher", daemon=True).start()


def _stop_watcher() -> None:
    """Stop feeding the watcher (it stays blocked on its pipe: a daemon thread)."""
    if _WAKEUP[0] != -1:
        signal.set_wakeup_fd(-1)
        _WAKEUP[:] = [-1, -1]


def _forget_watcher_in_child() -> None:
    """After ``fork``: the child's signals must not wake the parent's watcher (the pipe is
    shared), and the child has no watcher thread."""
    if _WAKEUP[0] != -1:
        import contextlib

        with contextlib.suppress(ValueError, OSError):
            signal.set_wakeup_fd(-1)
        for fd in _WAKEUP:
            with contextlib.suppress(OSError):
                os.close(fd)
        _WAKEUP[:] = [-1, -1]


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_watcher_in_child)


def _watch(fd: int) -> None:
    """The watcher thread: each SIGINT/SIGTERM written into ``fd`` by Python's C-level handler
    ends the process at once if the main thread is inside an import or numba's compiler
    (where its own handler would do so, :func:`_exit_now`) and ftoc's handler is the
    signal's handler."""
    while True:
        try:
            data = os.read(fd, 64)
        except OSError:  # pragma: no cover - the pipe closed
            return
        if not data:  # pragma: no cover
            return
        for signum in data:
            if signum not in (signal.SIGINT, signal.SIGTERM):
                continue  # SIGALRM: the main thread's retry timer
            if signal.getsignal(signum) is not _on_signal:
                continue  # another handler is in place (a study's session)
            frame = sys._current_frames().get(threading.main_thread().ident or 0)
            if not (_may_exit_now() and (_critical.compiling() or _importing(frame))):
                continue  # the main thread's handler acts (as soon as it runs)
            if not _claim_ending():
                return  # the main thread ends the process
            _end_process(signum)


def _exits_in_import() -> bool:
    """Whether an interrupt inside an import may end the command at once: a command of
    :data:`_FAST_EXIT`, or one that runs a cluster (:data:`_CLUSTER_COMMANDS`: the imports of
    its study, numba's among them, take about a second) before it has started any (no worker
    process, store or lock yet; once one is started, its session's own handlers take the
    signals, then the wrapper that ends the command; :func:`ftoc.studies.cluster.started`)."""
    if _command[0] in _FAST_EXIT:
        return True
    if _command[0] not in _CLUSTER_COMMANDS:
        return False
    cluster = sys.modules.get("ftoc.studies.cluster")  # (no import in a signal handler)
    return cluster is None or not cluster.started()


def _on_signal(signum, frame):
    """SIGINT/SIGTERM: raise :class:`Interrupted` here, or, inside an import (where an
    exception would leave a module half initialised, and C extensions turn it into an
    ImportError) or a commit of a result, as soon as that is done (checked every 10 ms).
    ``simulate`` and ``show`` exit at once inside an import (:func:`_exit_now`)."""
    if _defer(frame) and not _exit_now(signum):
        if not _pending:
            _pending.append(signum)
            signal.setitimer(signal.ITIMER_REAL, _RETRY)
        return
    _pending.clear()
    raise Interrupted(signum)


def _on_alarm(signum, frame):
    if not _pending:
        return
    if _defer(frame) and not _exit_now(_pending[0]):
        signal.setitimer(signal.ITIMER_REAL, _RETRY)
        return
    raise Interrupted(_pending.pop())


def install_signal_handlers() -> None:
    """SIGINT and SIGTERM raise :class:`Interrupted` (in the main thread), so a run stops at
    the next return to Python (between the engine's chunks) and cleans up on the way out."""
    _pending.clear()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)
    signal.signal(signal.SIGALRM, _on_alarm)


def _quiet_exit() -> None:
    """After the first interrupt: further SIGINT/SIGTERM cannot cut the exit short."""
    signal.setitimer(signal.ITIMER_REAL, 0)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM):
        signal.signal(sig, signal.SIG_IGN)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ftoc`` command line; return the exit status.

    SIGINT and SIGTERM stop it with status 130 and 143 and one line on stderr (see
    ``docs/reliability.md``); called as a function (``argv`` given), it restores the caller's
    signal handlers on return.
    """
    in_main = threading.current_thread() is threading.main_thread()
    as_program = argv is None  # the console script / python -m ftoc.cli
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM)}
    _command[0] = None
    _program[0] = as_program and in_main
    try:
        if in_main:
            install_signal_handlers()
            if _program[0]:
                _start_watcher()
        return _main(sys.argv[1:] if argv is None else argv)
    except Interrupted as sig:
        if in_main:
            _quiet_exit()
        if _program[0] and not _claim_ending():
            _let_watcher_end(sig.signum)  # the watcher prints the line and ends the process
        print(f"ftoc: interrupted by {sig.name}", file=sys.stderr)
        if as_program and _command[0] in _FAST_EXIT:
            _fast_exit(sig.exit_code)
        return sig.exit_code
    except KeyboardInterrupt:  # SIGINT outside the main thread, or re-raised by a library
        if in_main:
            _quiet_exit()
        print("ftoc: interrupted by SIGINT", file=sys.stderr)
        return 128 + signal.SIGINT
    finally:
        if in_main and as_program:
            _quiet_exit()  # the work is done: a late signal cannot turn into a traceback
            _stop_watcher()
        elif in_main:  # called as a function: give the caller its handlers back
            signal.setitimer(signal.ITIMER_REAL, 0)
            _pending.clear()
            for s, h in previous.items():
                signal.signal(s, h if h is not None else signal.SIG_DFL)


#: commands whose interrupt exits at once (their clean-up is done when the exception reaches
#: ``main``; the interpreter's teardown of numba/llvmlite would take ~1 s more)
_FAST_EXIT = {None, "simulate", "show"}
#: commands that run a Dask cluster: inside an import, an interrupt ends them at once as long
#: as no cluster is started (:func:`_exits_in_import`)
_CLUSTER_COMMANDS = {"study", "sweep", "tune"}
_command: list = [None]
#: True while ``main`` runs as the program (``argv`` not given), in the main thread
_program: list = [False]


def _fast_exit(code: int) -> None:
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code)


def _main(argv) -> int:
    argv = list(argv)
    command_line = list(argv)
    debug = os.environ.get("FTOC_DEBUG", "") not in ("", "0")
    if "--debug" in argv[: argv.index("--") if "--" in argv else len(argv)]:
        argv.remove("--debug")
        debug = True
    return _run(argv, debug, command_line)


def _run(argv: list[str], debug: bool, command_line: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    _command[0] = args.command
    if extra and args.command != "reproduce":
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.args = extra
    args.debug = debug
    args.as_program = _program[0]
    from ftoc._optional import MissingExtra
    from ftoc.provenance import set_command_line
    from ftoc.record import SimulationError

    set_command_line(["ftoc", *(argv if command_line is None else command_line)])

    try:
        return args.func(args)
    except (Interrupted, KeyboardInterrupt, SystemExit):
        raise
    except Failure as err:
        return _error(err, err.code, debug)
    except SimulationError as err:
        return _error(err, EXIT_SIMULATION, debug)
    except MemoryError as err:
        return _error(err, EXIT_INPUT, debug, "out of memory; raise sim.log_every or shorten "
                      "sim.duration")
    except RecursionError as err:
        return _error(err, EXIT_INPUT, debug, "input nested too deeply")
    except (ValueError, OSError, MissingExtra) as err:
        return _error(err, EXIT_INPUT, debug)
    except ImportError as err:  # an optional module imported without ftoc._optional.require
        msg = missing_extra_message(err)
        if msg is None:
            return _error(err, EXIT_INTERNAL, debug,
                          f"internal error (ImportError: {_one_line(err)}); run with --debug "
                          f"for the traceback and please report it")
        return _error(err, EXIT_INPUT, debug, msg)
    except Exception as err:  # a bug: still one line, and the traceback on request
        return _error(err, EXIT_INTERNAL, debug,
                      f"internal error ({type(err).__name__}: {_one_line(err)}); run with "
                      f"--debug for the traceback and please report it")


def _error(err: BaseException, code: int, debug: bool, text: str | None = None) -> int:
    if debug:
        import traceback

        traceback.print_exception(err, file=sys.stderr)
    from ftoc._format import one_line

    print(f"ftoc: error: {one_line(text or _one_line(err))}", file=sys.stderr)
    return code


def _one_line(err: BaseException) -> str:
    if isinstance(err, OSError) and err.filename is not None:
        return f"{err.filename}: {err.strerror or err}"
    text = " ".join(str(err).split())
    return text or type(err).__name__
