"""One point of a study: its scenario run on a worker, and the outcome kept.

:func:`run_point` runs one scenario dict and returns what the store records: the status,
the metrics the study keeps (with the study's own window and valve metrics), the times and
the signals asked for; :func:`run_points` runs a group of them, in order (the runner's
Dask task).  A worker that compiles (a cold numba cache, or a kind of point its
cache lacks) says so on the topic :data:`COMPILE_TOPIC`, which the client hands to a
progress with a ``compile_event`` method (:class:`ftoc.studies.progress.StudyProgress`
shows "compiling" and leaves the compile out of its ETA).  :func:`metric_value` is the
worst-case search's score of an outcome.
"""

from __future__ import annotations

import io
import math
import os
import socket
import time
import traceback
from collections.abc import Mapping, Sequence
from typing import Any

from ftoc.studies.cluster import current_worker
from ftoc.studies.spec import DEFAULT_METRICS

__all__ = ["run_point", "run_points", "metric_value", "COMPILE_TOPIC"]


#: the Dask event topic on which workers announce numba compiling (``{"worker", "state":
#: "start" | "end", "seconds"}``; seconds of the compile, at its end)
COMPILE_TOPIC = "ftoc-compile"


def _announce_compiling(worker=None):
    """``watch_compilation``'s callbacks that log compiling on :data:`COMPILE_TOPIC` as
    ``worker`` (default: the Dask worker running this task; both ``None`` outside one)."""
    if worker is None:
        worker = current_worker()
        if worker is None:  # not in a worker's task: nobody to tell
            return None, None
    t0 = [0.0]

    def start() -> None:
        t0[0] = time.perf_counter()
        worker.log_event(COMPILE_TOPIC, {"worker": worker.address, "state": "start"})

    def end() -> None:
        worker.log_event(COMPILE_TOPIC, {"worker": worker.address, "state": "end",
                                         "seconds": time.perf_counter() - t0[0]})

    return start, end


def run_point(doc: Mapping, metrics: Sequence[str] = DEFAULT_METRICS,
              signals: Sequence[str] = (), window: Sequence | None = None) -> dict:
    """Run one point's scenario and return its outcome (never raises for a bad run).

    Parameters
    ----------
    doc : mapping
        The scenario dict.
    metrics : sequence of str
        The metrics to keep (``controller``, ``status`` and ``status_code`` always are).
    signals : sequence of str
        Logged signals to return as an ``.npz`` blob.
    window : (start, end or None), optional
        The window of ``window_max_error_over_bound`` (per joint, the largest ``e / eu`` or
        ``e / el`` over the steps of the logged intervals with ``start <= t <= end``, from
        the envelopes); default: the scenario's RMS window (``sim.rms_window``).

    Returns
    -------
    dict
        ``status`` (``ok``, ``diverged`` or ``error``), ``status_code``, ``metrics`` (``None``
        on error), ``error`` (message or ``None``), ``truncated`` (the run stopped at its
        first violation, ``sim.stop_on``: its metrics as :func:`ftoc.result.truncate`
        leaves them), ``wall_time`` (the whole call, s), ``loop_time`` (the simulation
        loop, s), ``compile_time`` (numba compiling, s: 0 on a warm cache), ``worker``
        (host:pid), ``signals`` (bytes or ``None``).  In a Dask worker, compiling is
        announced on :data:`COMPILE_TOPIC`.
    """
    from ftoc import simulate
    from ftoc._jit import CompileWatch, watch_compilation
    from ftoc.result import truncate
    from ftoc.scenario import scenario_from_dict

    t0 = time.perf_counter()
    worker = f"{socket.gethostname()}:{os.getpid()}"
    watch = CompileWatch()
    start, end = _announce_compiling()
    try:
        with watch_compilation(start, end, watch=watch):
            res = simulate(scenario_from_dict(doc), raise_on_failure=False)
    except Exception as err:  # a point that raises is recorded, the study goes on
        tb = traceback.format_exception_only(type(err), err)[-1].strip()
        return {"status": "error", "status_code": None, "metrics": None, "error": tb,
                "wall_time": time.perf_counter() - t0, "loop_time": None,
                "compile_time": watch.seconds, "worker": worker, "signals": None}
    m = res.metrics
    kept: dict[str, Any] = {"controller": m.get("controller"), "status": m.get("status"),
                            "status_code": m.get("status_code")}
    for name in metrics:
        if name in m:
            kept[name] = _plain(m[name])
    if "failure" in m:
        kept["failure"] = _plain(m["failure"])
    kept["truncated"] = bool(m.get("truncated"))  # sim.stop_on: stopped at its first violation
    if "window_max_error_over_bound" in metrics:
        win = window if window is not None else m.get("rms_window_requested")
        if win is not None:
            kept["window_max_error_over_bound"] = _window_ratio(res.signals, win)
    if "volts_limit_fraction" in metrics:
        kept["volts_limit_fraction"] = _volts_limit_fraction(res, m.get("startup"))
    if kept["truncated"]:
        truncate(kept)
    ok = m.get("status_code") == 0
    error = None
    if not ok:
        f = m.get("failure", {}) or {}
        error = f"{m.get('status')} at t = {f.get('time')} s (step {f.get('step')})"
    blob = None
    if signals:
        import numpy as np

        buf = io.BytesIO()
        arrays: dict[str, Any] = {s: np.asarray(res.signals[s]) for s in signals
                                  if s in res.signals}
        np.savez_compressed(buf, **arrays)
        blob = buf.getvalue()
    return {"status": "ok" if ok else "diverged", "status_code": m.get("status_code"),
            "metrics": kept, "error": error, "truncated": kept["truncated"],
            "wall_time": time.perf_counter() - t0,
            "loop_time": _plain(m.get("loop_time_s")), "compile_time": watch.seconds,
            "worker": worker, "signals": blob}


def run_points(docs: Sequence[Mapping], metrics: Sequence[str] = DEFAULT_METRICS,
               signals: Sequence[str] = (), window: Sequence | None = None) -> list[dict]:
    """Run a group of points, one :func:`run_point` each, in order; their outcomes.

    The runner's Dask task (:class:`ftoc.studies.runner.Runner` sends several points per
    task).  :func:`run_point` never raises for a bad run, so a failing point is its own
    ``diverged`` or ``error`` outcome and the group's other points are run and returned.
    """
    return [run_point(doc, metrics, signals, window) for doc in docs]


def _window_ratio(sig: Mapping, window: Sequence) -> list[float]:
    """Per joint, the largest ``e / eu`` (or ``e / el`` below zero) over the logged rows with
    ``start <= t <= end``, from the rows' envelopes ``e_min``, ``e_max`` (every step of the
    logged interval, docs/metrics.md) against the bounds at the row: with any
    ``sim.log_every``, no step's error is missed."""
    import numpy as np

    t = np.asarray(sig["t"])
    t1 = np.inf if len(window) < 2 or window[1] is None else window[1]
    # the rows' times increase: the window's rows are one slice, cut before any arithmetic
    r0, r1 = np.searchsorted(t, window[0], side="left"), np.searchsorted(t, t1, side="right")
    lo, hi = (np.asarray(sig[k])[r0:r1] for k in ("el", "eu"))
    e_lo = np.asarray(sig["e_min"] if "e_min" in sig else sig["e"])[r0:r1]
    e_hi = np.asarray(sig["e_max"] if "e_max" in sig else sig["e"])[r0:r1]
    sel = np.all(np.isfinite(e_lo) & np.isfinite(e_hi), axis=1)
    if not sel.any():
        return [float("nan")] * e_hi.shape[1]
    if not sel.all():  # (a whole window, the usual case, needs no masked copies)
        lo, hi, e_lo, e_hi = lo[sel], hi[sel], e_lo[sel], e_hi[sel]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.maximum(e_hi / hi, e_lo / lo)
    return [float(v) for v in ratio.max(axis=0)]


def _volts_limit_fraction(res, startup) -> list[float]:
    """Per joint, the fraction of the logged samples from ``startup`` (s, the run's
    ``sim.startup``) on with the valve command (``volts``, a hydraulic actuator's logged
    signal) at its rated volts (:func:`ftoc.actuators.valve_limit_fraction`); NaN without
    a valve command."""
    import numpy as np

    from ftoc.actuators import valve_limit_fraction

    sig = res.signals
    n = np.asarray(sig["e"]).shape[1]
    if "volts" not in sig:
        return [float("nan")] * n
    valve = (res.scenario.get("plant", {}).get("actuator", {}) or {}).get("valve", {})
    rated = ([v.get("rated_volts", 10.0) for v in valve] if isinstance(valve, list)
             else valve.get("rated_volts", 10.0))
    frac = valve_limit_fraction(sig["t"], sig["volts"], rated,
                                0.0 if startup is None else float(startup))
    return [float(x) for x in frac]


def _plain(v):
    import numpy as np

    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple | np.ndarray):
        return [_plain(x) for x in v]
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


def metric_value(outcome: Mapping | None, metric: str) -> float:
    """The worst-case score of an outcome: the largest ``metric`` over the joints
    (``inf`` for a diverged run, ``nan`` for an error)."""
    if outcome is None or outcome.get("status") == "error":
        return math.nan
    if outcome.get("status") != "ok":
        return math.inf
    vals = outcome["metrics"].get(metric)
    if vals is None:
        return math.nan
    vals = [float(x) for x in (vals if isinstance(vals, list) else [vals])]
    return max(vals) if vals else math.nan
