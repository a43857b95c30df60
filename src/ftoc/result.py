"""The record of a run: logged signals, metrics, save/load, export and plots.

:class:`Result` turns an engine's raw run (:mod:`ftoc.record`) into signals and metrics
(with the failure diagnosis of :mod:`ftoc.diagnosis`), saves and loads itself as a run
folder (:mod:`ftoc.run_folder`: ``signals.npz`` and ``metrics.json`` written as one unit,
read back checked), and exports (:mod:`ftoc.export`) and plots (:mod:`ftoc.plots`) itself.
The names of the run-folder protocol that the command line and older code import from here
are re-exported.  See ``docs/reliability.md``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ftoc._critical import in_critical_section, signals_held
from ftoc._files import atomic_write, discard_unfinished, remove_stale
from ftoc.diagnosis import MEANINGLESS_RATIO, MEANINGLESS_RMS, failing_model, verdict
from ftoc.errors import OutputError, ResultError
from ftoc.metrics_schema import check_metrics, read_metrics
from ftoc.provenance import provenance
from ftoc.record import (
    SIGNALS,
    STATUS_NONFINITE_STATE,
    STATUS_NOT_PD,
    STATUS_OK,
    STATUS_TEXT,
    implementability_metrics,
    stats_layout,
)
from ftoc.run_folder import RUN_FILES, check_output, check_pair, inspect_run, load_run, save_run

__all__ = ["MEANINGLESS_RATIO", "MEANINGLESS_RMS", "RUN_FILES", "OutputError", "Result",
           "TRUNCATED_NAN", "truncate",
           "ResultError", "atomic_write_bytes", "check_metrics", "check_output", "check_pair",
           "discard_unfinished", "in_critical_section", "inspect_run", "read_metrics",
           "remove_stale", "signals_held"]

#: the one atomic write (:func:`ftoc._files.atomic_write`), under its older name
atomic_write_bytes = atomic_write


#: the metrics of a run that describe the whole run (averages, fractions, rates and sums over
#: a window) and are NaN when it stopped at its first violation (``sim.stop_on``); the maxima,
#: the violation time and the counts keep the completed part's values, lower bounds of the
#: whole run's (docs/studies.md, "stop_on")
TRUNCATED_NAN = ("rms", "rms_deg", "saturation_fraction", "guarded_fraction",
                 "command_change_rms", "command_variation_rate", "command_reversal_fraction",
                 "command_rms", "torque_rms", "mechanical_work", "saturation_after_startup",
                 "volts_limit_fraction")


def truncate(metrics: dict) -> dict:
    """Mark the metrics of a run stopped at its first violation: the entries of
    :data:`TRUNCATED_NAN` present become NaN (per joint where they are lists), in place;
    returns ``metrics``."""
    for name in TRUNCATED_NAN:
        v = metrics.get(name)
        if isinstance(v, list):
            metrics[name] = [math.nan] * len(v)
        elif v is not None:
            metrics[name] = math.nan
    if "rms" in metrics:
        metrics["rms_note"] = ("truncated: the run stopped at its first violation "
                               "(sim.stop_on = 'violation')")
    return metrics


class Result:
    """Signals and metrics of one run.

    Attributes
    ----------
    signals : dict of arrays; ``t`` (N,) and each name of ``SIGNALS`` (N, n).
    metrics : dict, the content of ``metrics.json`` (without the scenario).
    scenario : dict, the scenario's parameters (``Scenario.to_dict()``).
    """

    def __init__(self, signals: dict, metrics: dict, scenario: dict):
        self.signals = signals
        self.metrics = metrics
        self.scenario = scenario

    # -- construction --------------------------------------------------------------------
    @classmethod
    def from_run(cls, sc, log: np.ndarray, stats: np.ndarray, wall: float,
                 compile_time: float = 0.0, stopped: bool = False) -> Result:
        """Signals and metrics of a raw run (see :mod:`ftoc.record`).

        The signals are views of ``log`` (no copy: the log is the largest allocation of a
        run). The metrics separate the numerical outcome (``numerics``: ``ok``/``diverged``,
        ``numerics_reason``, ``failing_model``) from the constraint verdict (``constraint``:
        ``inside``/``violated``) and flag runs that are outside their bounds by far
        (``meaningless``, see :data:`MEANINGLESS_RATIO` and :data:`MEANINGLESS_RMS`);
        ``verdict`` sums them up in one word and ``status`` is ``"ok"``, ``"meaningless"`` or
        the numerical failure. A failed run's RMS covers the completed part of the window
        only (NaN, with ``rms_note``, when none of it was reached) and ``end_time`` is the
        time the run stopped.  ``loop_time_s`` is ``wall``, the engine's time in the loop, and
        ``compile_time_s`` the time numba spent compiling for this run (0 on a warm cache).
        The implementability metrics (:data:`ftoc.record.IMPLEMENTABILITY`, over
        ``metrics_window``; docs/metrics.md) come from the engine's every step, not from the
        logged rows.  ``stopped``: the run ended at its first violation (``sim.stop_on =
        "violation"``): its metrics are ``truncated`` (:func:`truncate`).
        """
        n = sc.robot.n
        sig = {"t": log[:, 0]}
        for j, name in enumerate(SIGNALS):
            sig[name] = log[:, 1 + j * n: 1 + (j + 1) * n]
        lay = stats_layout(n)

        def s(name):
            return stats[lay[name]]

        dt = sc.sim.dt
        count = float(s("rms_count")[0])
        steps_done = int(s("steps_done")[0])
        evals = max(s("evals")[0], 1.0)
        status = int(s("status")[0])
        uses_funnel = sc.controller.uses_funnel
        t0, t1 = sc.sim.rms_window
        t1 = sc.sim.duration if t1 is None else t1
        fail_step = int(s("fail_step")[0]) if status != STATUS_OK else -1
        end_time = fail_step * dt if status != STATUS_OK else sc.sim.duration
        stopped = stopped and status == STATUS_OK
        if stopped:  # the step of the first violation
            end_time = steps_done * dt
        if count > 0:
            rms = np.sqrt(s("sum_e2") / count)
            if status == STATUS_OK:
                window = [t0, t1]
            else:  # the completed part: steps k0.. (rk4), or a quadrature weight (in dt)
                from ftoc.config import resolve_integrator  # (loading a run needs no numba)

                k0 = int(math.ceil(t0 / dt - 1e-9))
                reached = ((k0 + count - 1) * dt if resolve_integrator(sc) == "rk4"
                           else t0 + count * dt)
                window = [t0, min(reached, t1, end_time)]
            note = (None if status == STATUS_OK else
                    f"over the completed part of the window only ({window[0]:.6g} to "
                    f"{window[1]:.6g} s of {t0:.6g} to {t1:.6g} s)")
        else:
            rms = np.full(n, np.nan)
            window = None
            note = (f"no step of the RMS window ({t0:.6g} to {t1:.6g} s) was reached: the run "
                    f"stopped at t = {end_time:.6g} s")
        peak_cmd = s("peak_u")
        peak_tau = s("peak_tau")
        viol = s("viol_steps") * dt
        ratio = s("max_ratio")
        metrics = {
            "controller": sc.controller.name,
            "status": STATUS_TEXT[status],
            "status_code": status,
            "rms": rms.tolist(),
            "rms_deg": np.degrees(rms).tolist(),
            "rms_window": window,
            "rms_window_requested": [t0, t1],
            "rms_note": note,
            "max_abs_error": s("max_abs_e").tolist(),
            "violation_time": viol.tolist(),
            "max_error_over_bound": ratio.tolist(),
            "peak_u": peak_cmd.tolist(),
            "peak_u_cmd": peak_cmd.tolist(),
            "peak_u_applied": peak_tau.tolist(),
            "saturation_fraction": (s("sat_steps") / max(steps_done + 1, 1)).tolist(),
            "guarded_evaluations": int(s("guard_evals")[0]) if uses_funnel else 0,
            "guarded_evaluations_per_joint": (s("guard_joint_evals").astype(int).tolist()
                                              if uses_funnel else [0] * n),
            "guarded_fraction": float(s("guard_evals")[0] / evals) if uses_funnel else 0.0,
            "first_guard_time": float(s("first_guard_t")[0]),
            "controller_evaluations": int(s("evals")[0]),
            "steps": steps_done,
            "rows": int(log.shape[0]),
            "end_time": end_time,
            "loop_time_s": wall,
            "compile_time_s": float(compile_time),
            "mass_model": sc.plant.robot.to_dict().get("mass_model"),
            "provenance": provenance(),  # ftoc.provenance: versions, commit, command, time
        }
        # the implementability metrics (docs/metrics.md; ftoc.record.IMPLEMENTABILITY)
        metrics.update(implementability_metrics(stats, n, dt, sc.sim.metrics_window_s(),
                                                max(sc.sim.metrics_window_s()[0],
                                                    sc.sim.startup_s()), end_time))
        metrics.update(verdict(status, rms, ratio, viol))
        metrics["truncated"] = stopped
        if stopped:
            metrics["stopped_on"] = "violation"
            truncate(metrics)  # (so no joint of it is judged implementable below)
        # implementable per joint, against the scenario's limits (its [implementable])
        scd = sc.to_dict()
        lim = sc.implementable.resolve_own(scd)
        from ftoc.implementable import joint_verdicts  # (not needed to load a run)

        per_joint = joint_verdicts(metrics, lim) if status == STATUS_OK else None
        metrics["implementable"] = per_joint if per_joint is not None else [False] * n
        metrics["implementable_limits"] = {
            "command_change_rms": (None if lim.command_change_rms is None
                                   else list(lim.command_change_rms)),
            "saturation_after_startup": lim.saturation_after_startup,
            "command_change_max": (None if lim.command_change_max is None
                                   else list(lim.command_change_max)),
            "how": dict(lim.how)}
        if status != STATUS_OK:
            fi = int(s("fail_index")[0])
            metrics["failure"] = {"step": fail_step, "time": end_time, "index": fi}
            metrics.update(failing_model(sc, status, fi, sig))
        return cls(sig, metrics, scd)

    # -- queries ---------------------------------------------------------------------------
    @property
    def status(self) -> int:
        """The engine's numerical status code (:data:`ftoc.record.STATUS_OK` = 0: no trouble)."""
        return int(self.metrics["status_code"])

    @property
    def ok(self) -> bool:
        """True when the run completed without numerical trouble (it may still be
        ``meaningless`` or violate its bounds: see ``metrics["verdict"]``)."""
        return self.status == STATUS_OK

    @property
    def verdict(self) -> str:
        """``"ok"``, ``"violated"``, ``"meaningless"`` or ``"diverged"``."""
        return str(self.metrics.get("verdict", "ok" if self.ok else "diverged"))

    def failure_message(self) -> str:
        """One line: where and why the run stopped, and which model failed."""
        if self.ok:
            return "ok"
        f = self.metrics["failure"]
        n = len(self.metrics["rms"])
        idx = f["index"]
        what = ""
        if idx >= 0:
            if self.status == STATUS_NONFINITE_STATE:
                names = ["q", "qd", "xhat1", "xhat2", "xhat3"]
                what = f" ({names[idx // n]}[{idx % n + 1}])" if idx // n < 5 else ""
            elif self.status == STATUS_NOT_PD:
                what = ""  # the index names the model (PD_TRUE, PD_NOMINAL): said below
            else:
                what = f" (joint {idx + 1})"
        model = self.metrics.get("failing_model")
        who = f"; failing model: {model}" if model else ""
        return (f"simulation stopped at t = {f['time']:.6g} s (step {f['step']}): "
                f"{self.metrics['status']}{what}{who}")

    # -- files ---------------------------------------------------------------------------
    def save(self, out_dir, *, extra=None) -> Path:
        """Write ``signals.npz`` and ``metrics.json`` as one unit into the folder ``out_dir``.

        The files are written to a temporary folder next to ``out_dir`` and renamed into
        place (an existing run there is moved aside first and deleted after), with SIGINT and
        SIGTERM held off during the rename; on any error or interrupt before it, the
        temporary folder is removed and ``out_dir`` is unchanged.  ``out_dir`` must be new,
        empty or a previous run (:func:`check_output`).

        Parameters
        ----------
        out_dir : path
            The run's folder.
        extra : callable, optional
            Called with the temporary folder before the commit, to add files of the run
            (e.g. ``lambda d: res.plot(d / "plot.png")``); they are committed with the pair.

        Returns
        -------
        Path
            ``out_dir``.
        """
        self.metrics = save_run(out_dir, self.signals, self.metrics, self.scenario,
                                extra=extra)
        return Path(out_dir)

    @classmethod
    def load(cls, out_dir) -> Result:
        """Read a saved run (its folder or its ``metrics.json``), checking that both files
        belong to the same run.

        Raises
        ------
        ResultError
            (a ``ValueError``) When a file is malformed, truncated, or of another run; it
            names the file and the entry.
        OSError
            When a file cannot be read.
        """
        sig, doc = load_run(out_dir)
        return cls(sig, doc["metrics"], doc.get("scenario", {}))

    # -- data out (ftoc.export) ------------------------------------------------------------
    def to_pandas(self, form: str = "wide", columns: str = "flat"):
        """The signals as a pandas DataFrame indexed by time; see :func:`ftoc.export.to_pandas`.

        ``form="wide"`` (columns ``q[1]``, ... or, with ``columns="multi"``, a MultiIndex
        ``(signal, joint)``) or ``form="long"`` (one row per time and joint).  Needs the
        ``data`` extra.
        """
        from ftoc.export import to_pandas

        return to_pandas(self, form=form, columns=columns)

    def to_xarray(self):
        """The signals as an xarray Dataset ``(time, joint)`` with units and descriptions.

        See :func:`ftoc.export.to_xarray`.  Needs the ``data`` extra.
        """
        from ftoc.export import to_xarray

        return to_xarray(self)

    # -- plots ---------------------------------------------------------------------------
    def plot(self, path=None, signals=("e", "u_cmd")):
        """Plot each joint's tracking error with its bounds, and other signals beside it.

        Parameters
        ----------
        path : str or Path, optional
            Where to write the figure (format from the suffix, 200 dpi); a ``.png`` is
            accompanied by a ``.pdf`` of the same name.  Nothing is written when None.
        signals : sequence of str
            The panels of each joint, side by side (names of ``Result.signals``).  ``"e"``
            gets the bounds and, once they have closed, a zoom in mrad.

        Returns
        -------
        matplotlib.figure.Figure
            The figure: with ``path`` None a pyplot figure left open (``plt.show()``
            shows it); otherwise drawn outside pyplot and written.
        """
        from ftoc.plots import save, signals_figure

        fig = signals_figure(self, tuple(signals), pyplot=path is None)
        if path is not None:
            p = Path(path)
            fmt = p.suffix.lower().lstrip(".") or "png"
            save(fig, p, formats=[fmt, "pdf"] if fmt == "png" else [fmt])
        return fig
