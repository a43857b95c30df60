"""ftoc's own plant engine: one loop driver for every integrator, continuous or sampled controller.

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
read at the start of each step and held over its stages.

One driver runs every integrator, as scipy's ``RungeKutta`` holds step control once: the
sample, delay, log and statistics flow of a step is written once (:func:`_driver`), and the
step itself is the kernel of the integrator's tag: RK4's four stages and update (fixed step
``dt``), or the error-controlled step of :mod:`ftoc.engines.adaptive` (dopri5, rodas4).  The
tag is a constant of each compiled driver (:func:`integrate`, :func:`integrate_error_controlled`),
so each compiles its own step kernel only.

The loop runs in chunks (:class:`Driver`: up to ``steps`` more steps) on a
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

from ftoc._jit import entry_point, kernel
from ftoc.actuators import actuator_limit
from ftoc.config import Scenario, Timebase
from ftoc.engines import adaptive
from ftoc.engines.adaptive import METHODS, breakpoints
from ftoc.engines.stage import outside, record, stage, take_sample
from ftoc.loop import (
    PROG_ACCEPTED,
    PROG_BP,
    PROG_FAIL_INDEX,
    PROG_FAIL_STEP,
    PROG_FLOORED,
    PROG_JAC,
    PROG_LOGGED,
    PROG_NEXT,
    PROG_REJECTED,
    PROG_RHS,
    PROG_STATUS,
    PROG_STOPPED,
    TIMING_CONTINUOUS,
    TIMING_SAMPLED,
    LoopData,
    Prepared,
    prepare,
    sized,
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
#: steps of the first chunk (later chunks are sized from the measured speed)
FIRST_CHUNK = 2000


#: the driver's step kernels, by tag: RK4's fixed step, or the error-controlled step of
#: ftoc.engines.adaptive (dopri5 or rodas4, ``Settings.method``, read at run time)
STEP_RK4, STEP_ERROR_CONTROLLED = 0, 1


class Settings(NamedTuple):
    """What the driver reads besides the model and the data (one argument of the kernel).

    ``tb`` is the run's :class:`~ftoc.config.Timebase`; ``rms_k0``..``rms_k1`` the RMS window
    in steps (RK4) and ``rms_t0``..``rms_t1`` in s (error-controlled); ``method`` the
    error-controlled integrator (:data:`ftoc.engines.adaptive.METHODS`; 0 for RK4), ``rtol``
    .. ``min_step`` its error control; ``bp_t``, ``bp_row``, ``bp_sample`` its breakpoints
    (:func:`ftoc.engines.adaptive.breakpoints`; one dummy entry for RK4).
    """

    tb: Timebase
    log_every: int
    hold_steps: int
    rms_k0: int
    rms_k1: int
    method: int
    rtol: float
    atol: float
    max_step: float
    min_step: float
    rms_t0: float
    rms_t1: float
    bp_t: np.ndarray
    bp_row: np.ndarray
    bp_sample: np.ndarray


def _driver(step_kind: int):
    """The one driver, compiled for the step kernel ``step_kind`` (a constant of the closure).

    numba reads a closure's variable as a constant and prunes every ``if step_kind == ...``
    branch that does not match before it types anything (its dead-branch pruning, which
    runs first), so an RK4 loop holds no error-controlled code and the reverse: each tag's
    driver compiles only its own step kernel, and its body is compiled directly, not inlined
    into an entry (docs/design.md, "One loop driver").  numba caches each closure apart (the
    closure's constant is part of its cache key).
    """

    @kernel
    def drive(steps, s, m, d, log, stats):  # pragma: no cover - compiled
        """Run up to ``steps`` more steps of the closed loop (RK4's steps of ``dt``; the
        error-controlled integrators' accepted steps); return True once the run has ended
        (completed, failed or stopped).

        One step: its clock (step ``k`` of ``dt`` for RK4; for the error-controlled
        integrators the time ``d.fprog[0]`` within its breakpoint interval), the
        piecewise-constant inputs, the controller's sample (``take_sample``) and a delayed
        command's arrival, the derivative at the step start, whose buffers feed the
        statistics and the log there (:func:`ftoc.engines.stage.record`, or
        :func:`ftoc.engines.adaptive.record_start`), the end of the run and the stop
        (``sim.stop_on``), the observer's update at a sample, the integrator's step (RK4's
        remaining three stages and update, or :func:`ftoc.engines.adaptive.step`) and the
        actuator's limits.  The progress (next step or time, logged rows, status) lives in
        ``d.prog`` and ``d.fprog``, so that consecutive calls continue one run exactly.
        """
        X = d.X
        K = d.K
        Xs = d.Xs
        n = d.q.shape[0]
        nx = X.shape[0]
        tb = s.tb
        dt = tb.dt
        nsteps = tb.nsteps
        continuous = m.timing == TIMING_CONTINUOUS  # (then sub = 0: checked by entry)
        sampled = m.timing == TIMING_SAMPLED  # (TIMING_EXTERNAL's samples compute nothing)
        if step_kind == STEP_RK4 and not sized(m, d):  # (what follows may take the
            # arm's n = 3 as known: loop.sized)
            raise ValueError("the loop's buffers do not have the robot's joint count")
        b0 = _STB * n
        k = d.prog[PROG_NEXT]
        t = k * dt
        if step_kind == STEP_RK4:
            k1 = k + steps
            if k1 > nsteps + 1:  # (not min(): one kernel fewer to compile)
                k1 = nsteps + 1
            first = k == 0
            ns = 4  # the stages the driver evaluates
        else:
            T = s.bp_t[s.bp_t.shape[0] - 1]
            t = d.fprog[0]
            first = t == 0.0 and d.prog[PROG_ACCEPTED] == 0
            ns = 1  # the step start's; the trial steps evaluate their own
        if first:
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
        done = 0
        ended = False
        t_last = -1.0  # the time of the last stage whose reference and bounds d holds
        while True:
            # the clock: the step's start t, the start t0 of the interval whose
            # piecewise-constant inputs hold, its step number k (the nearest step of dt for
            # the error-controlled integrators: a failure's record), the half-step index hh
            # of tabulated references and bounds, the noise row, a controller sample
            if step_kind == STEP_RK4:
                if k >= k1:
                    break
                t = k * dt
                t0 = t
                hh = 2 * k
                nrow = k // s.hold_steps
                sample = not continuous and k % tb.sub == 0
            else:
                if done >= steps:
                    break
                ib = d.prog[PROG_BP]
                t0 = s.bp_t[ib]
                t_end = s.bp_t[ib + 1] if ib + 1 < s.bp_t.shape[0] else T
                nrow = s.bp_row[ib]
                k = int(round(t / dt))
                hh = 0
                sample = not continuous and t == t0 and s.bp_sample[ib]
            force_at(m.force_t, m.force_v, t0, d.f)
            guarded = 0
            if sample:
                # sample: controller on the measurement, observer stepped over Ts (into
                # d.xh); with a delay the command waits in slot j of d.uq / d.sq (chosen
                # before the one call: the sample is inlined once)
                if m.delay_steps == 0:
                    u_out = d.ucmd_hold
                    s_out = d.usat_hold
                else:
                    j = (k // tb.sub) % d.uq.shape[0]
                    u_out = d.uq[j]
                    s_out = d.sq[j]
                status, guarded, fail_index = take_sample(m.timing, t, hh, X, nrow, tb.ts,
                                                          m, d, u_out, s_out)
                if status != 0:
                    fail_step = k
                    break
            if not continuous and m.delay_steps > 0 and k >= m.delay_steps and \
                    (k - m.delay_steps) % tb.sub == 0:  # sample j's command reaches the plant
                j = ((k - m.delay_steps) // tb.sub) % d.uq.shape[0]
                for i in range(n):
                    d.ucmd_hold[i] = d.uq[j, i]
                    d.usat_hold[i] = d.sq[j, i]
            # the stages the driver evaluates; the first, at the step start, also provides
            # the outputs there (statistics and log)
            last = False
            st = 0
            bad = -1
            for r in range(ns):
                cs = 0.0 if r == 0 else (1.0 if r == 3 else 0.5)
                hs = hh if r == 0 else (hh + 2 if r == 3 else hh + 1)
                ts = t + cs * dt
                for i in range(nx):
                    Xs[i] = X[i] + cs * dt * K[r - 1, i] if r > 0 else X[i]
                    if not math.isfinite(Xs[i]) and st == 0:
                        st = 1
                        bad = i
                if st == 0:
                    if step_kind == STEP_RK4:  # the stage inlined once, in this loop
                        # (at a sample's step start d.ref and d.bnd hold t's values, and
                        # in continuous timing where the last stage's time was t's)
                        st, g1, bad = stage(ts, hs, t, Xs, K, r, nrow, m, d,
                                            r == 0 and (sample and sampled or
                                                        continuous and ts == t_last))
                        if continuous and r == 3:
                            t_last = ts
                    else:  # f(t, X) kept in d.F0 for the step
                        st, g1, bad = adaptive._rhs(t, t0, Xs, d.F0, nrow, m, d)
                if st != 0:
                    break
                if r == 0:
                    if continuous:
                        guarded = g1
                        if step_kind == STEP_RK4:
                            for i in range(n + 1):
                                d.mem[0, i] = d.mem[1, i]
                    else:
                        for i in range(n):
                            d.ucmd[i] = d.ucmd_hold[i]
                        if step_kind == STEP_RK4:
                            measure(m.enc_p, d.q, m.noise[nrow], d.y)
                        else:
                            for i in range(n):
                                d.y[i] = X[i] + m.noise[nrow, i]
                    if step_kind == STEP_RK4:
                        li = record(k, t, continuous or sample, guarded, li, s.log_every,
                                    s.rms_k0, s.rms_k1, m, d, log, stats)
                        if k == nsteps or (m.stop_viol and outside(stats, n)):  # stop_on
                            d.prog[PROG_STOPPED] = k < nsteps  # the verdict decided
                            last = True
                            break
                    else:
                        li = adaptive.record_start(t, continuous or sample, guarded, li,
                                                   s.log_every, dt, T, m, d, log, stats)
                        if t >= T:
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
            if last:  # the end of the run, or its stop
                if step_kind == STEP_RK4:
                    k += 1
                else:
                    stats[b0 + ST_STEPS_DONE] = nsteps
                    d.prog[PROG_LOGGED] = li
                    d.fprog[0] = t
                ended = True
                break
            # the step
            if step_kind == STEP_RK4:
                for i in range(nx):
                    X[i] += dt / 6.0 * (K[0, i] + 2.0 * K[1, i] + 2.0 * K[2, i] + K[3, i])
                    if not math.isfinite(X[i]) and status == 0:
                        status = 1
                        fail_index = i
                k += 1
                stats[b0 + ST_STEPS_DONE] = k
                fail_step = k - 1
            else:
                status, fail_index, fail_step, t, li = adaptive.step(
                    t, d.fprog[1], t0, t_end, T, ib, k, nrow, li, s, m, d, log, stats)
                if status != 0:
                    break
            actuator_limit(m.act_kind, m.act_p, X[m.act_off:])  # spool stops, cavitation
            if status != 0:
                break
            done += 1
            if step_kind != STEP_RK4 and m.stop_viol and t < T and outside(stats, n):
                d.prog[PROG_STOPPED] = 1  # sim.stop_on: the verdict decided
                ended = True
                break
        if step_kind == STEP_RK4:
            d.prog[PROG_NEXT] = k
            d.prog[PROG_LOGGED] = li
        if status != 0:
            d.prog[PROG_STATUS] = status
            d.prog[PROG_FAIL_STEP] = fail_step
            d.prog[PROG_FAIL_INDEX] = fail_index
        if step_kind == STEP_RK4 or status != 0:  # (the error-controlled integrators'
            # statistics keep 0, not -1, for the failing step and index of a run that did
            # not fail: read only on a failure, kept as they were, bit for bit)
            stats[b0 + ST_STATUS] = d.prog[PROG_STATUS]
            stats[b0 + ST_FAIL_STEP] = d.prog[PROG_FAIL_STEP]
            stats[b0 + ST_FAIL_INDEX] = d.prog[PROG_FAIL_INDEX]
        return ended or status != 0

    return drive


#: the driver of ``sim.integrator = 'rk4'``
integrate = _driver(STEP_RK4)
#: the driver of the error-controlled integrators (dopri5, rodas4: ``Settings.method``)
integrate_error_controlled = _driver(STEP_ERROR_CONTROLLED)


def settings(pr: Prepared) -> Settings:
    """The driver's settings of a prepared run (the breakpoints of an error-controlled one:
    :func:`ftoc.engines.adaptive.breakpoints`)."""
    tb = pr.timebase
    if pr.integrator == "rk4":
        bp_t, bp_row, bp_sample = (np.zeros(1), np.zeros(1, dtype=np.int64),
                                   np.zeros(1, dtype=np.bool_))
        method = 0
    else:
        m = pr.model
        onset = float(m.plant_p[PLANT_PARAMS.slices(pr.n)["onset"]][0])
        bp_t, bp_row, bp_sample = breakpoints(tb.nsteps, tb.dt, tb.sub, pr.hold_steps,
                                              pr.hold_steps <= tb.nsteps, m.force_t.tolist(),
                                              onset, pr.rms_t0, pr.rms_t1, m.met_t.tolist())
        method = METHODS[pr.integrator]
    return Settings(tb=tb, log_every=pr.log_every, hold_steps=pr.hold_steps,
                    rms_k0=pr.rms_k0, rms_k1=pr.rms_k1, method=method, rtol=pr.rtol,
                    atol=pr.atol, max_step=pr.max_step, min_step=pr.min_step,
                    rms_t0=pr.rms_t0, rms_t1=pr.rms_t1, bp_t=bp_t, bp_row=bp_row,
                    bp_sample=bp_sample)


class Driver:
    """The run's driver (:func:`integrate` or :func:`integrate_error_controlled`) resolved
    once (:func:`ftoc._jit.entry_point`: no type dispatch per chunk), with its settings:
    ``driver(d, log, stats, steps)`` runs up to ``steps`` more steps, True once the run
    has ended."""

    def __init__(self, pr: Prepared, d: LoopData, log: np.ndarray, stats: np.ndarray):
        check_timing(pr)
        self.pr = pr
        self.settings = settings(pr)
        fn = integrate if pr.integrator == "rk4" else integrate_error_controlled
        self.fn = entry_point(fn, (1, self.settings, pr.model, d, log, stats))

    def __call__(self, d: LoopData, log: np.ndarray, stats: np.ndarray, steps: int) -> bool:
        return self.fn(steps, self.settings, self.pr.model, d, log, stats)


def start(pr: Prepared) -> tuple[LoopData, np.ndarray, np.ndarray]:
    """Fresh data, log and statistics for a prepared run."""
    d = pr.new_data()
    if pr.integrator != "rk4":
        d.fprog[1] = min(pr.dt, pr.max_step)  # the first trial step
    return d, pr.new_log(), pr.new_stats()


def entry(pr: Prepared, d: LoopData, log: np.ndarray, stats: np.ndarray) -> Driver:
    """The compiled driver of a prepared run (compiled, or loaded from the cache, here)."""
    return Driver(pr, d, log, stats)


def advance(pr: Prepared, d: LoopData, log: np.ndarray, stats: np.ndarray, steps: int,
            kernel: Driver | None = None) -> bool:
    """Run up to ``steps`` more steps; return True while the run goes on.

    ``kernel`` is the run's :class:`Driver` (:func:`entry`); made here if not given.
    """
    (kernel or Driver(pr, d, log, stats))(d, log, stats, steps)
    return (d.prog[PROG_STATUS] == 0 and d.prog[PROG_NEXT] <= pr.nsteps
            and d.prog[PROG_STOPPED] == 0)


def run_prepared(pr: Prepared) -> RawRun:
    """Run a prepared scenario in chunks of about :data:`CHUNK_SECONDS`."""
    d, log, stats = start(pr)
    driver = entry(pr, d, log, stats)
    rk4 = pr.integrator == "rk4"
    steps = FIRST_CHUNK if rk4 else 100
    wall = 0.0
    done = False
    while not done:
        t0 = _time.perf_counter()
        done = driver(d, log, stats, steps)
        dt_wall = _time.perf_counter() - t0
        wall += dt_wall
        if dt_wall > 0:  # size the next chunk from the measured speed
            steps = max(100 if rk4 else 10, min(int(steps * CHUNK_SECONDS / dt_wall),
                                                1_000_000))
    extra: dict[str, object] = {"engine": "ftoc", "integrator": pr.integrator}
    if not rk4:
        extra.update({"accepted_steps": int(d.prog[PROG_ACCEPTED]),
                      "rejected_steps": int(d.prog[PROG_REJECTED]),
                      "rhs_evaluations": int(d.prog[PROG_RHS]),
                      "jacobians": int(d.prog[PROG_JAC]),
                      "floored_steps": int(d.prog[PROG_FLOORED])})
    return RawRun(log=log[: int(d.prog[PROG_LOGGED])], stats=stats, wall=wall,
                  extra=_extra(pr, d, extra))


def _extra(pr: Prepared, d: LoopData, extra: dict) -> dict:
    """The engine's metrics with the stop (``sim.stop_on``) and the integrator's choice."""
    if d.prog[PROG_STOPPED]:
        extra["stopped_on"] = "violation"
    if pr.integrator_requested != pr.integrator:
        extra["integrator_requested"] = pr.integrator_requested
    return extra


def run(scenario: Scenario) -> RawRun:
    """Validate, compile and run a scenario with ftoc's plant (the engine contract)."""
    return run_prepared(prepare(scenario))


def check_timing(pr: Prepared) -> None:
    """The kernels take the timing from the model's tag, the sample period from ``pr.sub``:
    they must agree (``prepare`` makes them so)."""
    if (pr.sub == 0) != (pr.model.timing == TIMING_CONTINUOUS):
        raise ValueError(f"the model's timing ({'continuous' if pr.sub == 0 else 'sampled'} "
                         f"expected from sub = {pr.sub}) does not match its tag "
                         f"{pr.model.timing!r}")
