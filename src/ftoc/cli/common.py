"""What every command shares: the one-line error with its exit status, number formats, the
metrics table of a run."""

from __future__ import annotations

import argparse
import math
import os
from typing import Any

from ftoc._format import format_series

EXIT_OK = 0
EXIT_INPUT = 1
EXIT_USAGE = 2
EXIT_SIMULATION = 3
EXIT_MEANINGLESS = 4
EXIT_INTERNAL = 5


class Interrupted(KeyboardInterrupt):
    """Raised by the command line's SIGINT/SIGTERM handlers: a ``KeyboardInterrupt`` (so no
    ``except Exception`` swallows it, and code that cleans up on Ctrl-C, e.g. a study's
    cluster, does so for SIGTERM too), with the signal's number."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def name(self) -> str:
        import signal

        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class Failure(Exception):
    """A one-line error with its exit status."""

    def __init__(self, message: str, code: int = EXIT_INPUT):
        super().__init__(message)
        self.code = code


#: optional modules and the extra that installs each (for a bare ImportError from a library)
EXTRA_OF_MODULE = {"pinocchio": "urdf", "mujoco": "mujoco", "dask": "studies",
                   "distributed": "studies", "cma": "studies", "rich": "studies",
                   "optuna": "tuning", "pandas": "data", "xarray": "data", "pyarrow": "data"}


def missing_extra_message(err: ImportError) -> str | None:
    """The "install extra" message for a bare ImportError of an optional module, or None."""
    name = (getattr(err, "name", None) or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(name)
    if extra is None:
        return None
    return (f"this feature needs the optional package {name!r}, which is not installed: "
            f"pip install 'ftoc[{extra}]'")


class _Version(argparse.Action):
    """``--version``: the versions, looked up when asked (``import numba`` and the git
    queries of :func:`ftoc.provenance.version_string` cost about a second that no other
    command should wait for)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        import sys

        from ftoc.provenance import version_string

        print(version_string(), file=sys.stdout)  # (argparse's own version action's stream)
        parser.exit()


def add_version(*parsers: argparse.ArgumentParser) -> None:
    """Give each parser a ``--version`` option printing ftoc's and its libraries' versions."""
    for p in parsers:
        p.add_argument("--version", action=_Version,
                       help="print the versions of ftoc, Python, numpy and numba and exit")


def positive(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be finite and > 0, got {text}")
    return v


def _float(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def _fmt(x) -> str:
    v = _float(x)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if v == 0:
        return "0"
    if 1e-2 <= abs(v) < 1e5:
        return f"{v:.4g}"
    return f"{v:.3e}"


def format_metrics(metrics: dict, scenario: dict | None = None) -> str:
    """A compact, per-joint table of a run's metrics (as in ``metrics.json``); each metric's
    row has one number format (:func:`ftoc._format.series_format`)."""
    rms = list(metrics.get("rms", []))
    n = len(rms)
    head = [f"controller {metrics.get('controller', '?')}",
            f"status {metrics.get('status', '?')}"]
    info = []
    if scenario is not None:
        head.insert(0, f"scenario {scenario.get('name', '?')}")
        sim = scenario.get("sim", {})
        timing = sim.get("timing", "?")
        if timing == "sampled":
            timing += f" at {_fmt(sim.get('sample_period'))} s"
        info += [f"{_fmt(sim.get('duration'))} s", timing, f"dt {_fmt(sim.get('dt'))} s"]
    if metrics.get("mass_model"):
        info.append(f"true mass model {metrics['mass_model']}")
    rows = [
        ("rms (rad)", metrics.get("rms")),
        ("rms (deg)", metrics.get("rms_deg")),
        ("max |e| (rad)", metrics.get("max_abs_error")),
        ("max |e|/bound", metrics.get("max_error_over_bound")),
        ("violation time (s)", metrics.get("violation_time")),
        ("peak |u| (N.m)", metrics.get("peak_u_cmd", metrics.get("peak_u"))),
        ("peak |kappa sat(u)| (N.m)", metrics.get("peak_u_applied")),
        ("saturated fraction", metrics.get("saturation_fraction")),
        # implementability (docs/metrics.md), over the metrics window
        ("change per sample rms (N.m)", metrics.get("command_change_rms")),
        ("largest change (N.m)", metrics.get("command_change_max")),
        ("command variation (N.m/s)", metrics.get("command_variation_rate")),
        ("command reversals", metrics.get("command_reversal_fraction")),
        ("command rms (N.m)", metrics.get("command_rms")),
        ("torque rms (N.m)", metrics.get("torque_rms")),
        ("work |tau qd| (J)", metrics.get("mechanical_work")),
        ("saturated after start-up", metrics.get("saturation_after_startup")),
    ]
    width = 12
    label_w = max(len(r[0]) for r in rows) + 2
    lines = [" | ".join(head)] + ([", ".join(info)] if info else [])
    lines += [" " * label_w + "".join(f"{'joint ' + str(i + 1):>{width}}"
                                           for i in range(n))]
    for label, vals in rows:
        if vals is None:
            continue
        lines.append(f"{label:<{label_w}}" + "".join(f"{c:>{width}}"
                                                    for c in format_series(vals)))
    impl = metrics.get("implementable")
    if isinstance(impl, list) and impl:
        lines.append(f"{'implementable':<{label_w}}" + "".join(
            f"{'yes' if v else 'no':>{width}}" for v in impl))
    win = metrics.get("rms_window")
    tail = []
    if win:
        tail.append(f"rms over {_fmt(win[0])} to {_fmt(win[1])} s")
    mwin = metrics.get("metrics_window")
    if mwin and "command_change_rms" in metrics:
        per = "step"
        if scenario is not None and scenario.get("sim", {}).get("timing") == "sampled":
            per = f"sample ({_fmt(scenario['sim'].get('sample_period'))} s)"
        tail.append(f"command metrics over {_fmt(mwin[0])} to {_fmt(mwin[1])} s per {per}, "
                    f"start-up {_fmt(metrics.get('startup'))} s")
    lim = metrics.get("implementable_limits")
    if isinstance(lim, dict) and isinstance(impl, list):
        tail.append("implementable: inside, " + _limits_text(lim))
    if "guarded_evaluations" in metrics:
        tail.append(f"guarded evaluations {metrics['guarded_evaluations']} "
                    f"({100 * _float(metrics.get('guarded_fraction', 0)):.3g} %)")
    chosen = (f" (sim.integrator = {metrics['integrator_requested']!r})"
              if metrics.get("integrator_requested") else "")
    if "accepted_steps" in metrics:  # an error-controlled integrator: its own steps
        tail.append(f"{metrics['accepted_steps']} {metrics.get('integrator', '')}{chosen} steps "
                    f"({metrics.get('rejected_steps', 0)} rejected, "
                    f"{metrics.get('floored_steps', 0)} at the floor) in "
                    f"{_fmt(_loop_time(metrics))} s" + _compile_note(metrics))
    elif "steps" in metrics:
        integ = f" {metrics['integrator']}{chosen}" if chosen else ""
        tail.append(f"{metrics['steps']}{integ} steps in {_fmt(_loop_time(metrics))} s"
                    + _compile_note(metrics))
    if tail:
        lines.append("; ".join(tail))
    verdict = _verdict_line(metrics)
    if verdict:
        lines.append(verdict)
    if metrics.get("truncated"):
        lines.append(f"truncated: stopped at t = {_fmt(metrics.get('end_time'))} s, its first "
                     f"step outside the bounds (sim.stop_on = 'violation'); RMS, fractions and "
                     f"rates are NaN, the maxima those up to the stop")
    if metrics.get("rms_note"):
        lines.append(f"rms: {metrics['rms_note']}")
    if isinstance(metrics.get("failure"), dict):
        f = metrics["failure"]
        model = metrics.get("failing_component") or metrics.get("failing_model")
        lines.append(f"FAILED at t = {_fmt(f.get('time'))} s (step {f.get('step')}): "
                     f"{metrics.get('numerics_reason') or metrics.get('status')}"
                     + (f"; failing: {model}" if model else ""))
    if metrics.get("meaningless"):
        reasons = metrics.get("meaningless_reasons") or []
        lines.append("MEANINGLESS: " + ("; ".join(map(str, reasons)) if isinstance(reasons, list)
                                        else str(reasons)))
    return "\n".join(lines)


def _limits_text(lim: dict) -> str:
    """``change per sample <= 20 N.m (default), saturated after start-up <= 0``."""
    how = lim.get("how") or {}
    parts = []
    c = lim.get("command_change_rms")
    if isinstance(c, list) and c:
        vals = "/".join(_fmt(v) for v in c) if len(set(c)) > 1 else _fmt(c[0])
        parts.append(f"change per sample <= {vals} N.m"
                     + (" (default)" if "default" in str(how.get("command_change_rms")) else ""))
    s = lim.get("saturation_after_startup")
    if s is not None:
        parts.append(f"saturated after start-up <= {_fmt(s)}"
                     + (" (default)" if how.get("saturation_after_startup") == "default"
                        else ""))
    c = lim.get("command_change_max")
    if isinstance(c, list) and c:
        vals = "/".join(_fmt(v) for v in c) if len(set(c)) > 1 else _fmt(c[0])
        parts.append(f"largest change after start-up <= {vals} N.m")
    return ", ".join(parts) if parts else "no limit"


def _loop_time(metrics: dict):
    """The loop's wall time (``loop_time_s``; files written before it was split from the
    compile time call it ``wall_time_s``)."""
    return metrics.get("loop_time_s", metrics.get("wall_time_s"))


def _compile_note(metrics: dict) -> str:
    """`` (+ 31.2 s compiling)`` when the run compiled kernels, else empty."""
    c = _float(metrics.get("compile_time_s"))
    return f" (+ {c:.1f} s compiling the kernels)" if c > 0 else ""


def _verdict_line(metrics: dict) -> str:
    """``verdict ok: numerics ok, bounds inside`` (empty for results without a verdict)."""
    if "verdict" not in metrics:
        return ""
    viol = [_float(v) for v in (metrics.get("violation_time") or [])]
    bounds = str(metrics.get("constraint", "?"))
    if bounds == "violated" and viol:
        j = max(range(len(viol)), key=lambda i: viol[i] if not math.isnan(viol[i]) else -1)
        bounds += f" (up to {_fmt(viol[j])} s, joint {j + 1})"
    end = metrics.get("end_time")
    tail = f", ended at t = {_fmt(end)} s" if metrics.get("numerics") == "diverged" else ""
    return (f"verdict {metrics['verdict']}: numerics {metrics.get('numerics', '?')}, "
            f"bounds {bounds}{tail}")


# --- the first run: a notice while numba compiles ----------------------------------------
#: compilations that start within this many seconds of the previous one's end belong to one
#: notice (a run compiles its reference, its bounds and its loop in one burst)
NOTICE_GAP_S = 2.0


class CompileNotice:
    """What the command line says on ``stream`` while numba compiles (it is silent on a
    warm cache).

    Every burst of compilations (a run's loop for a controller, timing and integrator not yet
    in the cache; bursts apart by more than :data:`NOTICE_GAP_S`) gets its notice
    (:func:`ftoc._jit.compile_message`, with the figure of ``estimate``, default
    :data:`ftoc._jit.COLD_START_S`): on a terminal a spinner with the seconds elapsed, on a file or
    pipe one plain line.  :meth:`close` ends with the total time compiling.  Use through
    :func:`compile_notice`."""

    def __init__(self, stream, estimate: float | None = None):
        from ftoc._jit import COLD_START_S  # (numba is imported only by a command that runs)

        self.stream = stream
        self.estimate = COLD_START_S if estimate is None else estimate
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.started = False
        self.bursts = 0
        self._pid = os.getpid()  # (a forked child's notices are its own lines)
        # the spinner's thread and its stop (threading's objects), while a compilation runs
        self._stop: Any = None
        self._thread: Any = None
        self._t0 = 0.0  # when this burst started
        self._end = -math.inf  # when the last compilation ended

    @property
    def message(self) -> str:
        from ftoc._jit import compile_message

        return compile_message(self.estimate)

    def on_start(self) -> None:
        import threading
        import time

        now = time.perf_counter()
        new_burst = now - self._end > NOTICE_GAP_S
        if new_burst:
            self.bursts += 1
            self._t0 = now
        self.started = True
        if os.getpid() != self._pid:
            # a process the command forked (ftoc._fork): one line of its own per burst, named
            # (ftoc._jit.compile_label), that clears the parent's spinner line, so that two
            # processes compiling at once do not overwrite each other
            if new_burst:
                from ftoc._jit import compile_label

                name = compile_label() or f"process {os.getpid()}"
                self.stream.write(("\r\033[K" if self.tty else "") + f"[{name}] {self.message}\n")
                self.stream.flush()
            return
        if not self.tty:
            if new_burst:
                print(self.message, file=self.stream, flush=True)
            return
        # the spinner runs in a thread only while numba compiles: between compilations the
        # process has no other thread, and can fork (ftoc._fork.run_shared)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, args=(self._stop,),
                                        name="ftoc-compile-notice", daemon=True)
        self._thread.start()

    def on_end(self) -> None:
        import time

        self._end = time.perf_counter()
        self._stop_spinner()

    def _stop_spinner(self) -> None:
        """Stop the spinner's thread, if it runs, and clear its line for other output."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
            self.stream.write("\r\033[K")
            self.stream.flush()

    def _spin(self, stop) -> None:
        import time

        frames = "|/-\\"
        i = 0
        while not stop.wait(0.1):
            i += 1
            self.stream.write(f"\r{frames[i % 4]} {self.message}: "
                              f"{time.perf_counter() - self._t0:.0f} s")
            self.stream.flush()

    def close(self, seconds: float) -> None:
        """Stop the spinner and say how long compiling took in all (nothing if nothing
        compiled)."""
        if not self.started:
            return
        self._stop_spinner()
        self.stream.write(f"compiling the simulation kernels took {seconds:.1f} s in all; "
                          f"cached: later runs of the same kinds start at once\n")
        self.stream.flush()


class compile_notice:  # noqa: N801 - a context manager, like open()
    """Context manager of the commands that run simulations (``simulate``, ``reproduce``):
    a :class:`CompileNotice` on stderr whenever numba compiles inside the block."""

    def __init__(self, stream=None):
        import sys

        self.notice = CompileNotice(stream if stream is not None else sys.stderr)

    def __enter__(self) -> CompileNotice:
        from ftoc._jit import watch_compilation

        self._watch = watch_compilation(self.notice.on_start, self.notice.on_end)
        self._measured = self._watch.__enter__()
        return self.notice

    def __exit__(self, *exc) -> None:
        self._watch.__exit__(*exc)
        self.notice.close(self._measured.seconds)
