"""What every plant engine writes: signal names, status codes, the statistics layout.

An engine (:mod:`ftoc.engines`) hands back a *raw run*: the logged rows (time plus the
signals of :data:`SIGNALS`, ``n`` columns each) and a statistics vector laid out by
:data:`STATS`.  :class:`ftoc.result.Result` turns both into signals and metrics; this module
is the contract between them, below both.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ftoc.layout import Layout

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

#: the logged signals, in the order of the log's column blocks (``n`` columns each);
#: the last three are the actuator's: ``volts`` the command at its input (V: clip(u_sat /
#: k_tv), or the valve command of a hydraulic actuator's inner force loop), ``p1``, ``p2``
#: the hydraulic chamber pressures (Pa; NaN for an actuator without chambers)
SIGNALS = ("q", "qd", "y", "xd", "e", "el", "eu", "u_cmd", "u_sat", "tau", "delta", "x3",
           "z", "alpha1", "xhat1", "xhat2", "xhat3", "volts", "p1", "p2")

#: the columns of a logged row after its time: one block of ``n`` per signal
LOG_COLUMNS = Layout(per_joint=SIGNALS)
(LOG_Q, LOG_QD, LOG_Y, LOG_XD, LOG_E, LOG_EL, LOG_EU, LOG_UCMD, LOG_USAT, LOG_TAU, LOG_DELTA,
 LOG_X3, LOG_Z, LOG_ALPHA1, LOG_XHAT1, LOG_XHAT2, LOG_XHAT3, LOG_VOLTS, LOG_P1,
 LOG_P2) = LOG_COLUMNS.blocks()

#: the statistics vector an engine fills: per-joint blocks, then scalars
STATS = Layout(
    per_joint=("sum_e2", "max_abs_e", "viol_steps", "max_ratio", "peak_u", "sat_steps",
               "guard_joint_evals", "peak_tau"),
    scalars=("rms_count", "guard_evals", "first_guard_t", "evals", "status", "fail_step",
             "fail_index", "steps_done"),
)


(ST_SUM_E2, ST_MAX_ABS_E, ST_VIOL_STEPS, ST_MAX_RATIO, ST_PEAK_U, ST_SAT_STEPS, ST_GUARD_JOINT,
 ST_PEAK_TAU) = STATS.blocks()
(ST_RMS_COUNT, ST_GUARD_EVALS, ST_FIRST_GUARD_T, ST_EVALS, ST_STATUS, ST_FAIL_STEP,
 ST_FAIL_INDEX, ST_STEPS_DONE) = STATS.scalar_index()
_STB = STATS.nblocks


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
