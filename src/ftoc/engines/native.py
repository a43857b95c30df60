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

The loop runs in chunks (:func:`integrate` from step ``k0`` to ``k1``) on a
:class:`~ftoc.loop.LoopData` that Python allocates once per run: between chunks control
returns to the interpreter, so that signal handlers (Ctrl-C, SIGTERM) run within one chunk's
time (:data:`CHUNK_SECONDS`), and the chunk results are bit-identical to one long call.  The
inner loop allocates nothing.
"""

from __future__ import annotations

import math
import time as _time

import numpy as np

from ftoc._jit import entry_point, kernel
from ftoc.actuators import actuator_limit
from ftoc.config import Scenario
from ftoc.engines.adaptive import METHODS, breakpoints, integrate_adaptive
from ftoc.engines.stage import outside, record, stage, take_sample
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
    PROG_STOPPED,
    TIMING_CONTINUOUS,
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


@kernel
def integrate(k0, k1, nsteps, dt, sub, log_every, hold_steps, rms_k0, rms_k1, m, d, log,
              stats):  # pragma: no cover - compiled
    """Run steps ``k0`` to ``k1 - 1`` of the closed loop (``k1 = nsteps + 1`` ends the run).

    The progress (next step, logged rows, status) lives in ``d.prog``, so that consecutive
    calls continue one run exactly.  ``k0 = 0`` initialises the statistics.
    """
    X = d.X
    K = d.K
    Xs = d.Xs
    n = d.q.shape[0]
    nx = X.shape[0]
    continuous = m.timing == TIMING_CONTINUOUS  # (then sub = 0: checked by run_prepared)
    if not sized(m, d):  # (what follows may take the arm's n = 3 as known)
        raise ValueError("the loop's buffers do not have the robot's joint count")
    b0 = _STB * n
    if k0 == 0:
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
    Ts = sub * dt
    k = k0
    while k < k1:
        t = k * dt
        force_at(m.force_t, m.force_v, t, d.f)
        nrow = k // hold_steps
        guarded = 0
        evaluated = continuous
        sample = not continuous and k % sub == 0
        if sample:
            # sample: controller on the measurement, observer stepped over Ts (into d.xh);
            # with a delay the command waits in slot j of d.uq / d.sq
            if m.delay_steps == 0:
                status, guarded, fail_index = take_sample(m.timing, t, 2 * k, X, nrow, Ts,
                                                          m, d, d.ucmd_hold, d.usat_hold)
            else:
                j = (k // sub) % d.uq.shape[0]
                status, guarded, fail_index = take_sample(m.timing, t, 2 * k, X, nrow, Ts,
                                                          m, d, d.uq[j], d.sq[j])
            if status != 0:
                fail_step = k
                break
            evaluated = True
        if not continuous and m.delay_steps > 0 and k >= m.delay_steps and \
                (k - m.delay_steps) % sub == 0:  # the command of sample j reaches the plant
            j = ((k - m.delay_steps) // sub) % d.uq.shape[0]
            for i in range(n):
                d.ucmd_hold[i] = d.uq[j, i]
                d.usat_hold[i] = d.sq[j, i]
        # RK4; the first stage also provides the outputs at t_k (statistics and log)
        last = False
        st = 0
        bad = -1
        for s in range(4):
            cs = 0.0 if s == 0 else (1.0 if s == 3 else 0.5)
            hs = 2 * k if s == 0 else (2 * k + 2 if s == 3 else 2 * k + 1)
            ts = t + cs * dt
            for i in range(nx):
                Xs[i] = X[i] + cs * dt * K[s - 1, i] if s > 0 else X[i]
                if not math.isfinite(Xs[i]) and st == 0:
                    st = 1
                    bad = i
            if st == 0:
                st, g1, bad = stage(ts, hs, t, Xs, K, s, nrow, m, d)
            if st != 0:
                break
            if s == 0:
                if continuous:
                    guarded = g1
                    for i in range(n + 1):
                        d.mem[0, i] = d.mem[1, i]
                else:
                    for i in range(n):
                        d.ucmd[i] = d.ucmd_hold[i]
                    measure(m.enc_p, d.q, m.noise[nrow], d.y)
                li = record(k, t, evaluated, guarded, li, log_every, rms_k0, rms_k1, m, d,
                             log, stats)
                if k == nsteps or (m.stop_viol and outside(stats, n)):  # (sim.stop_on)
                    d.prog[PROG_STOPPED] = k < nsteps  # the verdict decided: outside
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
            k += 1
            break
        for i in range(nx):
            X[i] += dt / 6.0 * (K[0, i] + 2.0 * K[1, i] + 2.0 * K[2, i] + K[3, i])
            if not math.isfinite(X[i]) and status == 0:
                status = 1
                fail_index = i
        actuator_limit(m.act_kind, m.act_p, X[m.act_off:])  # spool stops, cavitation floor
        k += 1
        stats[b0 + ST_STEPS_DONE] = k
        if status != 0:
            fail_step = k - 1
            break
    d.prog[PROG_NEXT] = k
    d.prog[PROG_LOGGED] = li
    if status != 0:
        d.prog[PROG_STATUS] = status
        d.prog[PROG_FAIL_STEP] = fail_step
        d.prog[PROG_FAIL_INDEX] = fail_index
    stats[b0 + ST_STATUS] = d.prog[PROG_STATUS]
    stats[b0 + ST_FAIL_STEP] = d.prog[PROG_FAIL_STEP]
    stats[b0 + ST_FAIL_INDEX] = d.prog[PROG_FAIL_INDEX]
    return li


def start(pr: Prepared) -> tuple[LoopData, np.ndarray, np.ndarray]:
    """Fresh data, log and statistics for a prepared run."""
    return pr.new_data(), pr.new_log(), pr.new_stats()


def advance(pr: Prepared, d: LoopData, log: np.ndarray, stats: np.ndarray, steps: int,
            kernel=None) -> bool:
    """Run up to ``steps`` more steps; return True while the run goes on.

    ``kernel`` is :func:`integrate` or its resolved entry point (:func:`ftoc._jit.entry_point`).
    """
    k0 = int(d.prog[PROG_NEXT])
    k1 = min(k0 + steps, pr.nsteps + 1)
    (kernel or integrate)(k0, k1, pr.nsteps, pr.dt, pr.sub, pr.log_every, pr.hold_steps,
                          pr.rms_k0, pr.rms_k1, pr.model, d, log, stats)
    return (d.prog[PROG_STATUS] == 0 and d.prog[PROG_NEXT] <= pr.nsteps
            and d.prog[PROG_STOPPED] == 0)


def run_prepared(pr: Prepared) -> RawRun:
    """Run a prepared scenario in chunks of about :data:`CHUNK_SECONDS`."""
    check_timing(pr)
    if pr.integrator != "rk4":
        return _run_adaptive(pr)
    d, log, stats = start(pr)
    kernel = entry_point(integrate, (0, 1, pr.nsteps, pr.dt, pr.sub, pr.log_every,
                                     pr.hold_steps, pr.rms_k0, pr.rms_k1, pr.model, d, log,
                                     stats))
    steps = FIRST_CHUNK
    wall = 0.0
    going = True
    while going:
        t0 = _time.perf_counter()
        going = advance(pr, d, log, stats, steps, kernel)
        dt_wall = _time.perf_counter() - t0
        wall += dt_wall
        if dt_wall > 0:  # size the next chunk from the measured speed
            steps = max(100, min(int(steps * CHUNK_SECONDS / dt_wall), 1_000_000))
    return RawRun(log=log[: int(d.prog[PROG_LOGGED])], stats=stats, wall=wall,
                  extra=_extra(pr, d, {"engine": "ftoc", "integrator": "rk4"}))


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


def adaptive_args(pr: Prepared):
    """The breakpoints and settings of an error-controlled run (see ftoc.engines.adaptive)."""
    m = pr.model
    onset = float(m.plant_p[PLANT_PARAMS.slices(pr.n)["onset"]][0])
    bp_t, bp_row, bp_sample = breakpoints(pr.nsteps, pr.dt, pr.sub, pr.hold_steps,
                                          pr.hold_steps <= pr.nsteps, m.force_t.tolist(),
                                          onset, pr.rms_t0, pr.rms_t1, m.met_t.tolist())
    return (METHODS[pr.integrator], pr.nsteps, pr.dt, pr.sub, pr.log_every, pr.rtol, pr.atol,
            pr.max_step, pr.min_step, pr.rms_t0, pr.rms_t1, bp_t, bp_row, bp_sample)


def _run_adaptive(pr: Prepared) -> RawRun:
    check_timing(pr)
    d, log, stats = start(pr)
    (method, nsteps, dt, sub, log_every, rtol, atol, max_step, min_step, rms_t0, rms_t1, bp_t,
     bp_row, bp_sample) = adaptive_args(pr)
    d.fprog[1] = min(dt, max_step)  # the first trial step
    args = (method, 100, nsteps, dt, sub, log_every, rtol, atol, max_step, min_step, rms_t0,
            rms_t1, bp_t, bp_row, bp_sample, pr.model, d, log, stats)
    kernel = entry_point(integrate_adaptive, args)
    steps = 100
    wall = 0.0
    done = False
    while not done:
        t0 = _time.perf_counter()
        done = kernel(method, steps, *args[2:])
        dt_wall = _time.perf_counter() - t0
        wall += dt_wall
        if dt_wall > 0:
            steps = max(10, min(int(steps * CHUNK_SECONDS / dt_wall), 1_000_000))
    extra = {"engine": "ftoc", "integrator": pr.integrator,
             "accepted_steps": int(d.prog[PROG_ACCEPTED]),
             "rejected_steps": int(d.prog[PROG_REJECTED]),
             "rhs_evaluations": int(d.prog[PROG_RHS]), "jacobians": int(d.prog[PROG_JAC]),
             "floored_steps": int(d.prog[PROG_FLOORED])}
    return RawRun(log=log[: int(d.prog[PROG_LOGGED])], stats=stats, wall=wall,
                  extra=_extra(pr, d, extra))
