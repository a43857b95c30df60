"""ftoc's own plant engine: one compiled loop, fixed-step RK4, continuous or sampled controller.

Timing
------
``continuous``
    The controller is evaluated at every RK4 stage and its own states (the NESO's) are
    integrated with the plant's: one ODE of dimension 2n + 3n.
``sampled``
    Zero-order hold at period ``Ts = sub * dt``: at each sample the controller reads the
    measurement (through the encoders, ``plant.encoder``), its command is held for ``sub``
    plant steps (from ``sim.delay`` later on, the computation delay), and the observer is
    stepped over Ts (forward Euler by default; ``controller.observer.discretisation`` and
    ``rate``: :mod:`ftoc.discrete`).

Exogenous piecewise-constant inputs (measurement noise, end-effector force, fault onset) are
read at the start of each step and held over its four stages.

One driver (:func:`drive`) runs every integrator: the sample, delay, log and statistics
flow of a step is written once, and the step itself is the kernel of the integrator's tag
(``kind``, a constant of each compiled entry, pruned before typing as
:func:`ftoc._jit.static_kind` prunes the robot's or the controller's branches): RK4's
update of its four stages (:func:`rk4_step`), or the error-controlled step of
:mod:`ftoc.engines.adaptive` (dopri5, rodas4).  Compiled for one tag, the driver holds that
step only.

The loop runs in chunks (:func:`integrate` for RK4, :func:`integrate_error_controlled`,
up to ``max_steps`` steps) on a
:class:`~ftoc.loop.LoopData` that Python allocates once per run: between chunks control
returns to the interpreter, so that signal handlers (Ctrl-C, SIGTERM) run within one chunk's
time (:data:`CHUNK_SECONDS`), and the chunk results are bit-identical to one long call.  The
inner loop allocates nothing.
"""

from __future__ import annotations

import math
import time as _time
from typing import NamedTuple

import numpy as np

from ftoc._jit import entry_point, kernel, kernel_inline
from ftoc.actuators import actuator_limit
from ftoc.config import Scenario, Timebase
from ftoc.engines import adaptive
from ftoc.engines.adaptive import breakpoints
from ftoc.engines.stage import record, stage, take_sample
from ftoc.loop import (
    PROG_ACCEPTED,
    PROG_FAIL_INDEX,
    PROG_FAIL_STEP,
    PROG_FLOORED,
    PROG_JAC,
    PROG_LOGGED,
    PROG_NEXT,
    PROG_REJECTED,
    PROG_RHS,
    PROG_STATUS,
    TIMING_CONTINUOUS,
    LoopData,
    Prepared,
    prepare,
)
from ftoc.plant import PLANT_PARAMS, force_at
from ftoc.record import (
    _STB,
    ST_FAIL_INDEX,
    ST_FAIL_STEP,
    ST_FIRST_GUARD_T,
    ST_STATUS,
    ST_STEPS_DONE,
    RawRun,
)
from ftoc.sensors import measure

#: wall-clock time one chunk of the loop aims at (s): the latency of a signal
CHUNK_SECONDS = 0.05
#: steps of the first chunk (later chunks are sized from the measured speed), and the
#: fewest a chunk takes: RK4's steps, the error-controlled integrators' accepted steps
FIRST_CHUNK = {"rk4": 2000, "error-controlled": 100}
MIN_CHUNK = {"rk4": 100, "error-controlled": 10}

#: the driver's step kernels, chosen by the tag: RK4's fixed step, or the error-controlled
#: step of ftoc.engines.adaptive (whose method, dopri5 or rodas4, is ``Settings.method``)
STEP_RK4, STEP_ERROR_CONTROLLED = 0, 1
#: ``sim.integrator`` -> its number (``Settings.method``; the error-controlled ones are
#: ftoc.engines.adaptive's)
METHODS = {"rk4": 0, **adaptive.METHODS}


class Settings(NamedTuple):
    """What the driver reads besides the model and the data (one argument of the kernel).

    ``tb`` is the run's :class:`~ftoc.config.Timebase`; ``rms_k0``..``rms_k1`` the RMS window
    in steps (RK4) and ``rms_t0``..``rms_t1`` in s (error-controlled); ``method`` the
    integrator (:data:`METHODS`), ``rtol`` .. ``min_step`` its error control; ``bp_t``,
    ``bp_row``, ``bp_sample`` the breakpoints of the error-controlled integrators
    (:func:`ftoc.engines.adaptive.breakpoints`; one dummy entry for RK4).
    """

    tb: Timebase
    log_every: int
    hold_steps: int
    rms_k0: int
    rms_k1: int
    rms_t0: float
    rms_t1: float
    method: int
    rtol: float
    atol: float
    max_step: float
    min_step: float
    bp_t: np.ndarray
    bp_row: np.ndarray
    bp_sample: np.ndarray


@kernel_inline
def clock(kind, continuous, s, m, d):  # pragma: no cover - compiled
    """The next step's start, by the step kernel's tag ``kind``.

    Returns ``(t, t0, k, h, nrow, sample, in_rms, in_met, late, w, end, stages)``: its time,
    the start of the interval whose piecewise-constant inputs hold (t itself for RK4), its
    step number (for the error-controlled integrators the nearest step of ``dt``: the
    failure's record), the half-step index of tabulated references and bounds, the noise
    row, whether a controller sample falls there, whether it is in the RMS and metrics
    windows and after the start-up, its weight in units of ``dt`` (1 for an RK4 step; 0 for
    the error-controlled integrators, whose step adds its share once accepted), whether the
    run ends there, and the stages the driver evaluates (RK4's four; the error-controlled
    integrators' first only, their trial steps evaluate their own).
    """
    tb = s.tb
    if kind == STEP_RK4:
        k = d.prog[PROG_NEXT]
        in_met = k >= m.met_k[0] and k <= m.met_k[1]
        return (k * tb.dt, k * tb.dt, k, 2 * k, k // s.hold_steps,
                not continuous and k % tb.sub == 0, k >= s.rms_k0 and k <= s.rms_k1, in_met,
                in_met and k >= m.met_k[2], 1.0, k == tb.nsteps, 4)
    return adaptive.clock(continuous, tb.dt, s.bp_t, s.bp_row, s.bp_sample, m, d)


@kernel_inline
def derivative(kind, t, h, t0, X, K, s, nrow, m, d):  # pragma: no cover - compiled
    """The closed loop's derivative at (t, X) into row ``s`` of K (:func:`stage`), by the
    step kernel's tag: inlined for RK4, whose stages are the driver's loop (one inlined
    copy of the stage in the loop); a call for the error-controlled integrators
    (:func:`ftoc.engines.adaptive._rhs`, which their trial steps call too, and which also
    keeps f(t, X) in ``d.F0`` and counts the evaluation).  Returns (status, guarded, bad).
    """
    if kind == STEP_RK4:
        return stage(t, h, t0, X, K, s, nrow, m, d)
    return adaptive._rhs(t, t0, X, d.F0, nrow, m, d)


@kernel_inline
def rk4_step(k, dt, d, stats):  # pragma: no cover - compiled
    """RK4's new state from its four stages (rows of ``d.K``), and the progress.

    Returns ``(status, bad component, failing step, moved)``.
    """
    X = d.X
    K = d.K
    st = 0
    bad = -1
    for i in range(X.shape[0]):
        X[i] += dt / 6.0 * (K[0, i] + 2.0 * K[1, i] + 2.0 * K[2, i] + K[3, i])
        if not math.isfinite(X[i]) and st == 0:
            st = 1
            bad = i
    d.prog[PROG_NEXT] = k + 1
    stats[_STB * d.q.shape[0] + ST_STEPS_DONE] = k + 1
    return st, bad, k, True


@kernel_inline
def step(kind, t, t0, k, nrow, li, s, m, d, log, stats):  # pragma: no cover - compiled
    """The step from (t, X) by the step kernel's tag ``kind``, its stages evaluated by the
    driver: RK4's update (:func:`rk4_step`), or one accepted step of the error-controlled
    integrators (:func:`ftoc.engines.adaptive.step`, which also logs the rows inside it).
    Returns ``(status, bad component, failing step, logged rows, moved)``; ``moved``: X
    was updated (a failure before the update leaves it as it was).
    """
    if kind == STEP_RK4:
        st, bad, fk, moved = rk4_step(k, s.tb.dt, d, stats)
        return st, bad, fk, li, moved
    return adaptive.step(t, t0, nrow, li, s.tb.dt, s.log_every, s.method, s.rtol, s.atol,
                         s.max_step, s.min_step, s.rms_t0, s.rms_t1, s.bp_t, m, d, log,
                         stats)


@kernel_inline
def drive(kind, max_steps, s, m, d, log, stats):  # pragma: no cover - compiled
    """Run up to ``max_steps`` more steps of the closed loop (accepted steps for the
    error-controlled integrators); return True when the run has ended (completed or failed).

    ``kind`` is the step kernel's tag, a constant of each compiled entry (:func:`integrate`,
    :func:`integrate_error_controlled`): numba inlines this body into the entry, sees the
    tag bound to a constant and prunes the other kind's branches (of :func:`clock`,
    :func:`derivative`, :func:`step`) before it types anything, so that an RK4 loop holds
    no error-controlled code, and the stage is inlined once, directly.

    One step: its clock (:func:`clock`), the controller's sample and a delayed command's
    arrival, the stages of the fixed step (:func:`derivative`; the first, at the step start,
    is every integrator's), whose buffers at the step start feed the statistics and the log
    (:func:`ftoc.engines.stage.record`), the end of the run, the observer's update, the
    integrator's step (:func:`step`, by the tag ``kind``) and the actuator's limits.  The
    progress (next step or time, logged rows, status) lives in ``d.prog`` and ``d.fprog``,
    so that consecutive calls continue one run exactly.
    """
    X = d.X
    K = d.K
    Xs = d.Xs
    n = d.q.shape[0]
    nx = X.shape[0]
    tb = s.tb
    dt = tb.dt
    continuous = m.timing == TIMING_CONTINUOUS  # (then sub = 0: checked by run_prepared)
    b0 = _STB * n
    if d.prog[PROG_NEXT] == 0 and d.prog[PROG_ACCEPTED] == 0 and d.fprog[0] == 0.0:
        for i in range(stats.shape[0]):
            stats[i] = 0.0
        stats[b0 + ST_FIRST_GUARD_T] = np.nan
        for i in range(n):  # the envelope of the first row
            for r in range(6):
                d.env[r, i] = np.inf if r % 2 == 0 else -np.inf
    status = 0
    fail_step = -1
    fail_index = -1
    li = d.prog[PROG_LOGGED]
    steps = 0
    while steps < max_steps and d.prog[PROG_NEXT] <= tb.nsteps and d.prog[PROG_STATUS] == 0:
        t, t0, k, h, nrow, sample, in_rms, in_met, late, w, end, ns = clock(kind, continuous,
                                                                              s, m, d)
        force_at(m.force_t, m.force_v, t0, d.f)
        guarded = 0
        if sample:
            # sample: controller on the measurement, observer stepped over Ts (into d.xh);
            # with a delay the command waits in slot j of d.uq / d.sq
            if m.delay_steps == 0:
                status, guarded, fail_index = take_sample(m.timing, t, h, X, nrow, tb.ts, m,
                                                          d, d.ucmd_hold, d.usat_hold)
            else:
                j = (k // tb.sub) % d.uq.shape[0]
                status, guarded, fail_index = take_sample(m.timing, t, h, X, nrow, tb.ts, m,
                                                          d, d.uq[j], d.sq[j])
            if status != 0:
                fail_step = k
                break
        if not continuous and m.delay_steps > 0 and k >= m.delay_steps and \
                (k - m.delay_steps) % tb.sub == 0:  # the command of sample j reaches the plant
            j = ((k - m.delay_steps) // tb.sub) % d.uq.shape[0]
            for i in range(n):
                d.ucmd_hold[i] = d.uq[j, i]
                d.usat_hold[i] = d.sq[j, i]
        # the stages; the first also provides the outputs at the step start (statistics
        # and log)
        last = False
        st = 0
        bad = -1
        for r in range(ns):
            cs = 0.0 if r == 0 else (1.0 if r == 3 else 0.5)
            hs = h if r == 0 else (h + 2 if r == 3 else h + 1)
            ts = t + cs * dt
            for i in range(nx):
                Xs[i] = X[i] + cs * dt * K[r - 1, i] if r > 0 else X[i]
                if not math.isfinite(Xs[i]) and st == 0:
                    st = 1
                    bad = i
            if st == 0:
                st, g1, bad = derivative(kind, ts, hs, t0, Xs, K, r, nrow, m, d)
            if st != 0:
                break
            if r == 0:
                if continuous:
                    guarded = g1
                    for i in range(n + 1):
                        d.mem[0, i] = d.mem[1, i]
                else:
                    for i in range(n):
                        d.ucmd[i] = d.ucmd_hold[i]
                    measure(m.enc_p, d.q, m.noise[nrow], d.y)
                # (the error-controlled integrators count an evaluation at every step)
                li = record(t, continuous or sample or kind != STEP_RK4, guarded,
                            continuous or sample, w, in_rms, in_met, late, li, s.log_every,
                            dt, m, d, log, stats)
                if end:
                    last = True
                    break
                if sample and m.has_obs:  # the observer, advanced at the sample
                    for i in range(3 * n):
                        X[2 * n + i] = d.xh[i]
        if st != 0:
            status = st
            fail_step = k
            fail_index = bad
            break
        if last:
            stats[b0 + ST_STEPS_DONE] = tb.nsteps
            d.prog[PROG_NEXT] = tb.nsteps + 1
            break
        status, fail_index, fail_step, li, moved = step(kind, t, t0, k, nrow, li, s, m, d,
                                                        log, stats)
        if moved:
            actuator_limit(m.act_kind, m.act_p, X[m.act_off:])  # spool stops, cavitation
        if status != 0:
            break
        steps += 1
    d.prog[PROG_LOGGED] = li
    if status != 0:
        d.prog[PROG_STATUS] = status
        d.prog[PROG_FAIL_STEP] = fail_step
        d.prog[PROG_FAIL_INDEX] = fail_index
    stats[b0 + ST_STATUS] = d.prog[PROG_STATUS]
    stats[b0 + ST_FAIL_STEP] = d.prog[PROG_FAIL_STEP]
    stats[b0 + ST_FAIL_INDEX] = d.prog[PROG_FAIL_INDEX]
    return d.prog[PROG_STATUS] != 0 or d.prog[PROG_NEXT] > tb.nsteps


@kernel
def integrate(max_steps, s, m, d, log, stats):  # pragma: no cover - compiled
    """:func:`drive` with RK4's step: the loop of ``sim.integrator = 'rk4'``."""
    return drive(STEP_RK4, max_steps, s, m, d, log, stats)


@kernel
def integrate_error_controlled(max_steps, s, m, d, log, stats):  # pragma: no cover
    """:func:`drive` with the error-controlled step (dopri5, rodas4: ``s.method``)."""
    return drive(STEP_ERROR_CONTROLLED, max_steps, s, m, d, log, stats)


def settings(pr: Prepared) -> Settings:
    """The driver's settings of a prepared run (the breakpoints of an error-controlled one:
    :func:`ftoc.engines.adaptive.breakpoints`)."""
    tb = pr.timebase
    if pr.integrator == "rk4":
        bp_t, bp_row, bp_sample = (np.zeros(1), np.zeros(1, dtype=np.int64),
                                   np.zeros(1, dtype=np.bool_))
    else:
        m = pr.model
        onset = float(m.plant_p[PLANT_PARAMS.slices(pr.n)["onset"]][0])
        bp_t, bp_row, bp_sample = breakpoints(tb.nsteps, tb.dt, tb.sub, pr.hold_steps,
                                              pr.hold_steps <= tb.nsteps, m.force_t.tolist(),
                                              onset, pr.rms_t0, pr.rms_t1, m.met_t.tolist())
    return Settings(tb=tb, log_every=pr.log_every, hold_steps=pr.hold_steps,
                    rms_k0=pr.rms_k0, rms_k1=pr.rms_k1, rms_t0=pr.rms_t0, rms_t1=pr.rms_t1,
                    method=METHODS[pr.integrator], rtol=pr.rtol, atol=pr.atol,
                    max_step=pr.max_step, min_step=pr.min_step, bp_t=bp_t, bp_row=bp_row,
                    bp_sample=bp_sample)


class Driver:
    """:func:`integrate` resolved once for one prepared run (:func:`ftoc._jit.entry_point`:
    no type dispatch per chunk), with its settings: ``driver(d, log, stats, steps)``."""

    def __init__(self, pr: Prepared, d: LoopData, log: np.ndarray, stats: np.ndarray):
        self.pr = pr
        self.settings = settings(pr)
        entry = integrate if pr.integrator == "rk4" else integrate_error_controlled
        self.fn = entry_point(entry, (1, self.settings, pr.model, d, log, stats))

    def __call__(self, d: LoopData, log: np.ndarray, stats: np.ndarray, steps: int) -> bool:
        """Run up to ``steps`` more steps; True once the run has ended."""
        return self.fn(steps, self.settings, self.pr.model, d, log, stats)


def start(pr: Prepared) -> tuple[LoopData, np.ndarray, np.ndarray]:
    """Fresh data, log and statistics for a prepared run."""
    d = pr.new_data()
    if pr.integrator != "rk4":
        d.fprog[1] = min(pr.dt, pr.max_step)  # the first trial step
    return d, pr.new_log(), pr.new_stats()


def entry(pr: Prepared, d: LoopData, log: np.ndarray, stats: np.ndarray) -> Driver:
    """The compiled driver of a prepared run (compiled, or loaded from the cache, here)."""
    check_timing(pr)
    return Driver(pr, d, log, stats)


def advance(pr: Prepared, d: LoopData, log: np.ndarray, stats: np.ndarray, steps: int,
            kernel: Driver | None = None) -> bool:
    """Run up to ``steps`` more steps; return True while the run goes on.

    ``kernel`` is the run's :class:`Driver` (:func:`entry`); made here if not given.
    """
    (kernel or Driver(pr, d, log, stats))(d, log, stats, steps)
    return d.prog[PROG_STATUS] == 0 and d.prog[PROG_NEXT] <= pr.nsteps


def run_prepared(pr: Prepared) -> RawRun:
    """Run a prepared scenario in chunks of about :data:`CHUNK_SECONDS`."""
    d, log, stats = start(pr)
    driver = entry(pr, d, log, stats)
    family = "rk4" if pr.integrator == "rk4" else "error-controlled"
    steps = FIRST_CHUNK[family]
    wall = 0.0
    going = True
    while going:
        t0 = _time.perf_counter()
        going = advance(pr, d, log, stats, steps, driver)
        dt_wall = _time.perf_counter() - t0
        wall += dt_wall
        if dt_wall > 0:  # size the next chunk from the measured speed
            steps = max(MIN_CHUNK[family], min(int(steps * CHUNK_SECONDS / dt_wall),
                                               1_000_000))
    extra: dict = {"engine": "ftoc"}
    if pr.integrator != "rk4":
        extra.update({"integrator": pr.integrator,
                      "accepted_steps": int(d.prog[PROG_ACCEPTED]),
                      "rejected_steps": int(d.prog[PROG_REJECTED]),
                      "rhs_evaluations": int(d.prog[PROG_RHS]),
                      "jacobians": int(d.prog[PROG_JAC]),
                      "floored_steps": int(d.prog[PROG_FLOORED])})
    return RawRun(log=log[: int(d.prog[PROG_LOGGED])], stats=stats, wall=wall, extra=extra)


def run(scenario: Scenario) -> RawRun:
    """Validate, compile and run a scenario with ftoc's plant (the engine contract)."""
    return run_prepared(prepare(scenario))


def check_timing(pr: Prepared) -> None:
    """The kernels take the timing from the model's tag, the sample period from the
    timebase: they must agree (``prepare`` makes them so)."""
    if (pr.sub == 0) != (pr.model.timing == TIMING_CONTINUOUS):
        raise ValueError(f"the model's timing ({'continuous' if pr.sub == 0 else 'sampled'} "
                         f"expected from sub = {pr.sub}) does not match its tag "
                         f"{pr.model.timing!r}")
