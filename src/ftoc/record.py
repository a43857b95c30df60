"""What every plant engine writes: signal names, status codes, the statistics layout.

An engine (:mod:`ftoc.engines`) hands back a *raw run*: the logged rows (time plus the
signals of :data:`SIGNALS`, ``n`` columns each) and a statistics vector laid out by
:data:`STATS`.  :class:`ftoc.result.Result` turns both into signals and metrics; this module
is the contract between them, below both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ftoc.layout import Layout

#: when a run ends (``sim.stop_on``): at ``sim.duration``, or at its first step with a joint
#: error outside its bounds, its inside/outside verdict then decided (docs/studies.md)
STOP_ON = ("end", "violation")

# --- status codes ------------------------------------------------------------------------
STATUS_OK = 0
STATUS_NONFINITE_STATE = 1
STATUS_NOT_PD = 2
STATUS_NONFINITE_U = 3
STATUS_STEP_UNDERFLOW = 4
STATUS_SINGULAR_STEP = 5
STATUS_TEXT = {
    STATUS_OK: "ok",
    STATUS_NONFINITE_STATE: "the state became non-finite",
    STATUS_NOT_PD: "a mass matrix was not positive definite",
    STATUS_NONFINITE_U: "the controller output was non-finite",
    STATUS_STEP_UNDERFLOW: "the error-controlled step fell below its floor",
    STATUS_SINGULAR_STEP: "the Rosenbrock step's matrix I / (h gamma) - J was singular",
}

#: with :data:`STATUS_NOT_PD`, the failure index names the model whose mass matrix failed:
#: the plant's true M(q), or the controller's nominal M0 (the observer's, at the measurement)
PD_TRUE, PD_NOMINAL = 0, 1

#: the envelope of a logged row: the minimum and maximum over its logged interval (the steps
#: after the previous row, up to and including its own) of the true error, the command before
#: saturation and the applied torque (docs/metrics.md, "Records that cannot alias")
ENVELOPES = ("e_min", "e_max", "u_cmd_min", "u_cmd_max", "tau_min", "tau_max")
#: the signal each envelope bounds
ENVELOPE_OF = {"e_min": "e", "e_max": "e", "u_cmd_min": "u_cmd", "u_cmd_max": "u_cmd",
               "tau_min": "tau", "tau_max": "tau"}

#: the logged signals, in the order of the log's column blocks (``n`` columns each);
#: ``volts``, ``p1``, ``p2`` are the actuator's: ``volts`` the command at its input (V:
#: clip(u_sat / k_tv), or the valve command of a hydraulic actuator's inner force loop),
#: ``p1``, ``p2`` the hydraulic chamber pressures (Pa; NaN for an actuator without
#: chambers); the :data:`ENVELOPES` follow
SIGNALS = ("q", "qd", "y", "xd", "e", "el", "eu", "u_cmd", "u_sat", "tau", "delta", "x3",
           "z", "alpha1", "xhat1", "xhat2", "xhat3", "volts", "p1", "p2") + ENVELOPES

#: the columns of a logged row after its time: one block of ``n`` per signal
LOG_COLUMNS = Layout(per_joint=SIGNALS)
(LOG_Q, LOG_QD, LOG_Y, LOG_XD, LOG_E, LOG_EL, LOG_EU, LOG_UCMD, LOG_USAT, LOG_TAU, LOG_DELTA,
 LOG_X3, LOG_Z, LOG_ALPHA1, LOG_XHAT1, LOG_XHAT2, LOG_XHAT3, LOG_VOLTS, LOG_P1,
 LOG_P2, LOG_ENV) = LOG_COLUMNS.blocks()[:21]
#: rows of the running envelope ``LoopData.env`` (its row r is the log block LOG_ENV + r)
ENV_E_MIN, ENV_E_MAX, ENV_U_MIN, ENV_U_MAX, ENV_TAU_MIN, ENV_TAU_MAX = range(6)

#: the statistics vector an engine fills: per-joint blocks, then scalars.  The
#: implementability sums (docs/metrics.md) follow the error statistics: over the metrics
#: window, ``sum_du2``, ``sum_abs_du`` and ``reversals`` per command sample (the applied
#: u_sat at each controller sample; at each step start in continuous timing), ``sum_u2``,
#: ``sum_tau2`` and ``work`` (|tau qd|) per step in units of ``dt``, ``sat_late`` the
#: saturated steps after the start-up, ``du_max_late`` the largest |change| of the command
#: samples after the start-up (0 before any); their counts are the scalars ``du_count``,
#: ``rev_count``, ``met_count``, ``late_count`` and ``du_late_count``; ``cmd_samples``
#: counts every command sample of the run.
STATS = Layout(
    per_joint=("sum_e2", "max_abs_e", "viol_steps", "max_ratio", "peak_u", "sat_steps",
               "guard_joint_evals", "peak_tau", "sum_du2", "sum_abs_du", "reversals",
               "sum_u2", "sum_tau2", "work", "sat_late", "du_max_late"),
    scalars=("rms_count", "guard_evals", "first_guard_t", "evals", "status", "fail_step",
             "fail_index", "steps_done", "met_count", "du_count", "rev_count", "late_count",
             "cmd_samples", "du_late_count"),
)


(ST_SUM_E2, ST_MAX_ABS_E, ST_VIOL_STEPS, ST_MAX_RATIO, ST_PEAK_U, ST_SAT_STEPS, ST_GUARD_JOINT,
 ST_PEAK_TAU, ST_SUM_DU2, ST_SUM_ABS_DU, ST_REVERSALS, ST_SUM_U2, ST_SUM_TAU2, ST_WORK,
 ST_SAT_LATE, ST_DU_MAX_LATE) = STATS.blocks()
(ST_RMS_COUNT, ST_GUARD_EVALS, ST_FIRST_GUARD_T, ST_EVALS, ST_STATUS, ST_FAIL_STEP,
 ST_FAIL_INDEX, ST_STEPS_DONE, ST_MET_COUNT, ST_DU_COUNT, ST_REV_COUNT, ST_LATE_COUNT,
 ST_CMD_SAMPLES, ST_DU_LATE_COUNT) = STATS.scalar_index()
_STB = STATS.nblocks


#: the implementability metrics of ``metrics.json`` (docs/metrics.md), one number per joint:
#: name -> (unit, the signal it reads, what it is).  "Sample" is a controller sample in
#: sampled timing and a step start (an integration step) in continuous timing.
IMPLEMENTABILITY = {
    "command_change_rms": ("N.m", "u_sat",
                           "RMS of the command's change from one sample to the next"),
    "command_change_max": ("N.m", "u_sat",
                           "largest change of the command from one sample to the next, "
                           "after the start-up"),
    "command_variation_rate": ("N.m/s", "u_sat",
                               "total variation of the command per second of the window"),
    "command_reversal_fraction": ("1", "u_sat",
                                  "fraction of the changes whose sign is opposite to the "
                                  "previous change's"),
    "command_rms": ("N.m", "u_sat", "RMS of the command sent to the actuator"),
    "torque_rms": ("N.m", "tau", "RMS of the torque applied at the joint"),
    "mechanical_work": ("J", "tau, qd", "integral of |tau qd| dt over the window"),
    "saturation_after_startup": ("1", "u_cmd",
                                 "fraction of the window after the start-up with |u_cmd| "
                                 "above the saturation limit"),
}


def implementability_metrics(stats: np.ndarray, n: int, dt: float, window: tuple[float, float],
                             startup: float, end_time: float) -> dict:
    """The metrics of :data:`IMPLEMENTABILITY` from a statistics vector (:data:`STATS`).

    ``window`` is the metrics window (s), ``startup`` the start-up (s), ``end_time`` the time
    the run ended (a failed run's metrics cover the completed part of the window).  A metric
    with no sample in the window is NaN.  Returns the per-joint lists and the window
    actually covered (``metrics_window``, None when the run ended before it).
    """
    lay = stats_layout(n)

    def s(name):
        return stats[lay[name]]

    def ratio(num, den):
        return (num / den).tolist() if den > 0 else [math.nan] * n

    t0, t1 = window
    reached = min(t1, end_time)
    span = reached - t0
    met, du, rev, late = (float(s(k)[0]) for k in ("met_count", "du_count", "rev_count",
                                                   "late_count"))
    late_du = float(s("du_late_count")[0])
    out = {
        "command_change_rms": np.sqrt(ratio(s("sum_du2"), du)).tolist(),
        "command_change_max": (s("du_max_late").tolist() if late_du > 0
                               else [math.nan] * n),
        "command_variation_rate": ratio(s("sum_abs_du"), span if du > 0 else 0.0),
        "command_reversal_fraction": ratio(s("reversals"), rev),
        "command_rms": np.sqrt(ratio(s("sum_u2"), met)).tolist(),
        "torque_rms": np.sqrt(ratio(s("sum_tau2"), met)).tolist(),
        "mechanical_work": (s("work") * dt).tolist() if met > 0 else [math.nan] * n,
        "saturation_after_startup": ratio(s("sat_late"), late),
        "metrics_window": [t0, reached] if span > 0 else None,
        "metrics_window_requested": [t0, t1],
        "startup": float(startup),
        "command_samples": int(s("cmd_samples")[0]),
    }
    return out


def stats_layout(n: int) -> dict[str, slice]:
    """Slices of the statistics vector for ``n`` joints (see :data:`STATS`)."""
    return STATS.slices(n)


def new_stats(n: int) -> np.ndarray:
    """A zeroed statistics vector for ``n`` joints."""
    return np.zeros(STATS.size(n))


class SimulationError(RuntimeError):
    """A run stopped on numerical trouble; ``result`` holds what was computed until then."""

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


@dataclass
class RawRun:
    """What an engine returns: logged rows, statistics, wall time and engine metrics.

    Attributes
    ----------
    log : array (rows, 1 + len(SIGNALS) n): time, then the signals' column blocks.
    stats : statistics vector laid out by :data:`STATS`.
    wall : wall-clock time of the loop in s (compilation excluded where the engine knows it).
    extra : metrics the engine adds (``engine``, versions, controller period, ...).
    """

    log: np.ndarray
    stats: np.ndarray
    wall: float
    extra: dict = field(default_factory=dict)
