"""The closed loop at one instant, shared by the native engine's integrators.

:func:`stage` is the right-hand side of the closed-loop ODE (plant and its actuator, and in
continuous timing the controller and its observer); :func:`record` updates the statistics
and writes a logged row at a step start; :func:`log_row` writes a row from the buffers
:func:`stage` left.  The implementability metrics (:func:`command_change`,
:func:`effort_point`, :func:`effort_add`) and the running envelope of the logged interval
(:func:`envelope_add`) are updated at every step from the same buffers (docs/metrics.md).
"""

from __future__ import annotations

import numpy as np

from ftoc._jit import kernel, kernel_inline, static_kind
from ftoc.actuators import chamber_pressures
from ftoc.controllers.bc import CTRL_BC
from ftoc.funnel import funnel_eval
from ftoc.loop import TIMING_CONTINUOUS, TIMING_EXTERNAL, control_at, sample_and_observe
from ftoc.plant import UMAX, plant_derivative
from ftoc.record import (
    _STB,
    ENV_E_MAX,
    ENV_E_MIN,
    ENV_TAU_MAX,
    ENV_TAU_MIN,
    ENV_U_MAX,
    ENV_U_MIN,
    LOG_ALPHA1,
    LOG_DELTA,
    LOG_E,
    LOG_EL,
    LOG_ENV,
    LOG_EU,
    LOG_P1,
    LOG_P2,
    LOG_Q,
    LOG_QD,
    LOG_TAU,
    LOG_UCMD,
    LOG_USAT,
    LOG_VOLTS,
    LOG_X3,
    LOG_XD,
    LOG_XHAT1,
    LOG_Y,
    LOG_Z,
    PD_TRUE,
    ST_CMD_SAMPLES,
    ST_DU_COUNT,
    ST_DU_LATE_COUNT,
    ST_DU_MAX_LATE,
    ST_EVALS,
    ST_FIRST_GUARD_T,
    ST_GUARD_EVALS,
    ST_GUARD_JOINT,
    ST_LATE_COUNT,
    ST_MAX_ABS_E,
    ST_MAX_RATIO,
    ST_MET_COUNT,
    ST_PEAK_TAU,
    ST_PEAK_U,
    ST_REV_COUNT,
    ST_REVERSALS,
    ST_RMS_COUNT,
    ST_SAT_LATE,
    ST_SAT_STEPS,
    ST_SUM_ABS_DU,
    ST_SUM_DU2,
    ST_SUM_E2,
    ST_SUM_TAU2,
    ST_SUM_U2,
    ST_VIOL_STEPS,
    ST_WORK,
)
from ftoc.reference import reference_eval
from ftoc.robots.model import cholesky_solve, robot_dynamics
from ftoc.sensors import measure


@static_kind
@kernel_inline
def stage_command(timing, t, X, K, s, nrow, m, d):  # pragma: no cover - compiled
    """The command of a stage into ``d.usat`` (and ``d.ucmd``), by ``timing``.

    ``TIMING_CONTINUOUS``: the controller at (t, X) on the measurement q + noise, its
    observer's derivative into row ``s`` of K.  ``TIMING_SAMPLED``: the held command; the
    observer is stepped at the samples (zero derivative).  Given the model's tag
    (``m.timing``), compiled code keeps one branch only (:func:`ftoc._jit.static_kind`): a
    continuous run does not compile the sampled path's kernels, nor a sampled run the
    stage's controller.  Returns (status, guarded joints, bad component).
    """
    n = d.q.shape[0]
    if timing == TIMING_CONTINUOUS:
        for i in range(n):
            d.y[i] = d.q[i] + m.noise[nrow, i]
        if m.has_obs:
            for i in range(3 * n):
                d.xh[i] = X[2 * n + i]
        st, guarded, bad = control_at(t, d.y, d.qd, d.xh, m, d, d.ucmd, d.usat)
        if st != 0:
            return st, guarded, bad
        if m.has_obs:
            for i in range(3 * n):
                K[s, 2 * n + i] = d.dxh[i]
        return 0, guarded, -1
    for i in range(n):
        d.usat[i] = d.usat_hold[i]
    for i in range(2 * n, m.act_off):  # the observer is stepped at the samples
        K[s, i] = 0.0
    return 0, 0, -1


@kernel_inline
def stage(t, h, t0, X, K, s, nrow, m, d, fresh):  # pragma: no cover - compiled
    """One derivative evaluation of the closed loop at (t, X) into row ``s`` of K.

    ``t0`` is the start of the step (piecewise-constant inputs are read there).  The
    command is the controller's at (t, X) in continuous timing, the held one in sampled
    timing (``m.timing``, :func:`stage_command`).  ``fresh`` (the step start only):
    ``d.ref`` and ``d.bnd`` already hold the reference and the bounds at (t, h), so they
    are not evaluated again (the same call on the same arguments: bit-identical).  The
    driver says so where a controller sample at the step start has just evaluated them
    (:func:`take_sample`, sampled timing), and in continuous timing where the previous
    step's last stage had this very time: RK4's ``t_k + dt`` equals the next step's
    ``(k + 1) dt`` to the bit for most k (86 % of the steps at dt = 0.1 ms), and its stage
    evaluates both, BC's bounds included.  In sampled timing the later stages evaluate
    neither: the held command reads neither, and the next step start evaluates its own.
    Returns (status, guarded joints, failing component) where status is 0 or an error
    code.
    """
    q = d.q
    qd = d.qd
    n = q.shape[0]
    for i in range(n):
        q[i] = X[i]
        qd[i] = X[n + i]
    # the reference and the bounds at t: the step start's feed its statistics and log; the
    # other stages need them only where the controller runs (continuous timing), and RK4's
    # third stage has the second one's time, so there they are kept
    if (s == 0 and not fresh) or (s != 2 and s != 0 and m.timing == TIMING_CONTINUOUS):
        reference_eval(m.ref_kind, m.ref_ip, m.ref_fp, m.ref_tab, t, h, d.ref)
        if s != 1 or m.ctrl_kind != CTRL_BC:  # BC reads no bounds: the step start's serve
            funnel_eval(m.fun_kind, m.fun_fp, m.fun_tab, t, h, d.bnd)  # the statistics
            # (the last stage's, the next step start's when they share its time)
    st, guarded, bad = stage_command(m.timing, t, X, K, s, nrow, m, d)
    if st != 0:
        return st, guarded, bad
    # the plant with its actuator, whose state X[act_off:] is integrated in both timings
    off = m.act_off
    if not plant_derivative(m.true_kind, m.true_ip, m.true_fp, m.plant_p, m.act_kind,
                            m.act_p, t0, d.f, q, qd, d.usat, d.volts, X[off:], K[s, off:],
                            d.tau_act, d.tau, d.M, d.C, d.G, d.p, d.J, d.L, d.rhs, d.qdd):
        return 2, guarded, PD_TRUE
    for i in range(n):
        K[s, i] = qd[i]
        K[s, n + i] = d.qdd[i]
    return 0, guarded, -1


@kernel_inline
def error_stats(X, w, in_rms, d, stats):  # pragma: no cover - compiled
    """The true error's statistics at the state X, with ``d.ref``/``d.bnd`` at its time.

    ``w`` is the weight in units of ``dt``: 1 for an RK4 step, a quadrature weight for the
    error-controlled integrators.  Adds to the RMS sums (when ``in_rms``) and the violation
    time, updates the maxima of |e| and |e|/bound.
    """
    n = d.q.shape[0]
    b0 = _STB * n
    if in_rms:
        stats[b0 + ST_RMS_COUNT] += w
    for i in range(n):
        e = X[i] - d.ref[0, i]
        ae = abs(e)
        if in_rms:
            stats[ST_SUM_E2 * n + i] += w * e * e
        if ae > stats[ST_MAX_ABS_E * n + i]:
            stats[ST_MAX_ABS_E * n + i] = ae
        if e <= d.bnd[0, i] or e >= d.bnd[3, i]:
            stats[ST_VIOL_STEPS * n + i] += w
        r = e / d.bnd[3, i] if e >= 0.0 else e / d.bnd[0, i]
        if r > stats[ST_MAX_RATIO * n + i]:
            stats[ST_MAX_RATIO * n + i] = r


@kernel_inline
def outside(stats, n):  # pragma: no cover - compiled
    """Whether a joint's error has left its bounds so far (its violation time is not zero:
    the run's inside/outside verdict is decided, ``LoopModel.stop_viol``)."""
    for i in range(n):
        if stats[ST_VIOL_STEPS * n + i] > 0.0:
            return True
    return False


@kernel_inline
def command_stats(t, evaluated, guarded, w_sat, m, d, stats):  # pragma: no cover - compiled
    """The command's statistics from the buffers at time t: controller evaluations and
    guarded ones, peak commanded and applied torque; ``d.satw`` flags the saturated joints,
    whose time ``w_sat`` (units of ``dt``) is added (0: the caller adds it later)."""
    n = d.q.shape[0]
    b0 = _STB * n
    if evaluated:
        stats[b0 + ST_EVALS] += 1.0
        if guarded > 0:
            stats[b0 + ST_GUARD_EVALS] += 1.0
            if stats[b0 + ST_FIRST_GUARD_T] != stats[b0 + ST_FIRST_GUARD_T]:
                stats[b0 + ST_FIRST_GUARD_T] = t
    for i in range(n):
        au = abs(d.ucmd[i])
        if au > stats[ST_PEAK_U * n + i]:
            stats[ST_PEAK_U * n + i] = au
        d.satw[i] = 1.0 if au > m.plant_p[UMAX * n + i] else 0.0
        stats[ST_SAT_STEPS * n + i] += w_sat * d.satw[i]
        if evaluated and d.gflag[i]:
            stats[ST_GUARD_JOINT * n + i] += 1.0
        at = abs(d.tau[i])
        if at > stats[ST_PEAK_TAU * n + i]:
            stats[ST_PEAK_TAU * n + i] = at


@kernel_inline
def command_change(in_win, late, d, stats):  # pragma: no cover - compiled
    """One command sample (``d.usat``, the command applied at the sample): its change from
    the previous sample and whether it reverses the previous change, added to the sums when
    ``in_win``, and its largest size after the start-up when ``late`` (docs/metrics.md).
    ``d.cprev`` keeps the previous sample and change."""
    n = d.q.shape[0]
    b0 = _STB * n
    c = stats[b0 + ST_CMD_SAMPLES]
    for i in range(n):
        u = d.usat[i]
        if c >= 1.0:
            du = u - d.cprev[0, i]
            if in_win:
                adu = abs(du)
                stats[ST_SUM_DU2 * n + i] += du * du
                stats[ST_SUM_ABS_DU * n + i] += adu
                if c >= 2.0 and du * d.cprev[1, i] < 0.0:
                    stats[ST_REVERSALS * n + i] += 1.0
                if late and adu > stats[ST_DU_MAX_LATE * n + i]:
                    stats[ST_DU_MAX_LATE * n + i] = adu
            d.cprev[1, i] = du
        d.cprev[0, i] = u
    if in_win:
        if c >= 1.0:
            stats[b0 + ST_DU_COUNT] += 1.0
            if late:
                stats[b0 + ST_DU_LATE_COUNT] += 1.0
        if c >= 2.0:
            stats[b0 + ST_REV_COUNT] += 1.0
    stats[b0 + ST_CMD_SAMPLES] = c + 1.0


@kernel_inline
def effort_point(d):  # pragma: no cover - compiled
    """u_sat^2, tau^2 and the power |tau qd| at the step start into ``d.effw``."""
    for i in range(d.q.shape[0]):
        u = d.usat[i]
        tq = d.tau[i]
        d.effw[0, i] = u * u
        d.effw[1, i] = tq * tq
        d.effw[2, i] = abs(tq * d.qd[i])


@kernel_inline
def effort_add(w, in_win, late, d, stats):  # pragma: no cover - compiled
    """Add the step-start values of ``d.effw`` and the saturation flags ``d.satw`` with the
    weight ``w`` (units of ``dt``): to the effort sums when ``in_win``, to the saturated time
    after the start-up when ``late``."""
    n = d.q.shape[0]
    b0 = _STB * n
    if in_win:
        stats[b0 + ST_MET_COUNT] += w
        for i in range(n):
            stats[ST_SUM_U2 * n + i] += w * d.effw[0, i]
            stats[ST_SUM_TAU2 * n + i] += w * d.effw[1, i]
            stats[ST_WORK * n + i] += w * d.effw[2, i]
    if late:
        stats[b0 + ST_LATE_COUNT] += w
        for i in range(n):
            stats[ST_SAT_LATE * n + i] += w * d.satw[i]


@kernel_inline
def envelope_add(X, d):  # pragma: no cover - compiled
    """The true error at X (``d.ref`` at its time), the command ``d.ucmd`` and the torque
    ``d.tau`` into the running envelope ``d.env`` (written and reset by :func:`log_row`)."""
    env = d.env
    for i in range(d.q.shape[0]):
        e = X[i] - d.ref[0, i]
        if e < env[ENV_E_MIN, i]:
            env[ENV_E_MIN, i] = e
        if e > env[ENV_E_MAX, i]:
            env[ENV_E_MAX, i] = e
        u = d.ucmd[i]
        if u < env[ENV_U_MIN, i]:
            env[ENV_U_MIN, i] = u
        if u > env[ENV_U_MAX, i]:
            env[ENV_U_MAX, i] = u
        tq = d.tau[i]
        if tq < env[ENV_TAU_MIN, i]:
            env[ENV_TAU_MIN, i] = tq
        if tq > env[ENV_TAU_MAX, i]:
            env[ENV_TAU_MAX, i] = tq


@kernel_inline
def record(k, t, evaluated, guarded, li, log_every, rms_k0, rms_k1, m, d, log, stats):
    # pragma: no cover - compiled
    """Statistics (every step) and the logged row (every ``log_every`` steps) at t_k.

    Called after the first RK4 stage, whose buffers hold the outputs at t_k.  The command's
    change is taken at the controller samples (``evaluated``: every step in continuous
    timing).  Returns the number of logged rows so far.

    Inlined into the loop: as a call, passing the model and data bundles (some 700 words)
    cost more instructions than the statistics themselves (callgrind: 15,211 instructions
    per BC step with the call, docs/metrics.md).  :func:`log_row`, run every ``log_every``
    steps, stays a call: inlined, its robot-dynamics dispatch raises numba's pedantic
    ``NumbaIRAssumptionWarning``.
    """
    X = d.X
    # statistics at t_k, on the true error, each step counting once
    command_stats(t, evaluated, guarded, 1.0, m, d, stats)
    error_stats(X, 1.0, k >= rms_k0 and k <= rms_k1, d, stats)
    in_met = k >= m.met_k[0] and k <= m.met_k[1]
    late = in_met and k >= m.met_k[2]
    if evaluated:
        command_change(in_met, late, d, stats)
    effort_point(d)
    effort_add(1.0, in_met, late, d, stats)
    envelope_add(X, d)
    if k % log_every == 0:
        log_row(li, t, X, m, d, log)
        li += 1
    return li


@kernel
def log_row(li, t, X, m, d, log):  # pragma: no cover - compiled
    """Write row ``li`` of the log at time t from the state X and the buffers at (t, X),
    with the running envelope ``d.env`` (which the caller has updated with this row's
    values, :func:`envelope_add`), and reset the envelope."""
    ref = d.ref
    bnd = d.bnd
    n = d.q.shape[0]
    # lumped disturbance of eq. (2) from the nominal model at the true state
    robot_dynamics(m.nom_kind, m.nom_ip, m.nom_fp, d.q, d.qd, d.Mt, d.Ct, d.Gt)
    for i in range(n):
        dl = d.usat[i] - d.Gt[i]
        for j in range(n):
            dl -= d.Mt[i, j] * d.qdd[j] + d.Ct[i, j] * d.qd[j]
        d.rhs[i] = dl
    cholesky_solve(d.Mt, d.rhs, d.L, d.acc)
    log[li, 0] = t
    for i in range(n):
        log[li, 1 + LOG_Q * n + i] = X[i]
        log[li, 1 + LOG_QD * n + i] = X[n + i]
        log[li, 1 + LOG_Y * n + i] = d.y[i]
        log[li, 1 + LOG_XD * n + i] = ref[0, i]
        log[li, 1 + LOG_E * n + i] = X[i] - ref[0, i]
        log[li, 1 + LOG_EL * n + i] = bnd[0, i]
        log[li, 1 + LOG_EU * n + i] = bnd[3, i]
        log[li, 1 + LOG_UCMD * n + i] = d.ucmd[i]
        log[li, 1 + LOG_USAT * n + i] = d.usat[i]
        log[li, 1 + LOG_TAU * n + i] = d.tau[i]
        log[li, 1 + LOG_DELTA * n + i] = d.rhs[i]
        log[li, 1 + LOG_X3 * n + i] = -d.acc[i]
        log[li, 1 + LOG_Z * n + i] = d.z[i]
        log[li, 1 + LOG_ALPHA1 * n + i] = d.alpha[i]
        for r in range(3):
            log[li, 1 + (LOG_XHAT1 + r) * n + i] = X[2 * n + r * n + i] if m.has_obs \
                else np.nan
        log[li, 1 + LOG_VOLTS * n + i] = d.volts[i]
        p1, p2 = chamber_pressures(m.act_kind, X[m.act_off:], n, i)
        log[li, 1 + LOG_P1 * n + i] = p1
        log[li, 1 + LOG_P2 * n + i] = p2
        for r in range(6):
            log[li, 1 + (LOG_ENV + r) * n + i] = d.env[r, i]
            d.env[r, i] = np.inf if r % 2 == 0 else -np.inf


@kernel
def count_flags(flags):  # pragma: no cover - compiled
    """The number of True entries of a boolean vector."""
    c = 0
    for i in range(flags.shape[0]):
        if flags[i]:
            c += 1
    return c


@static_kind
@kernel_inline
def take_sample(timing, t, h, X, nrow, Ts, m, d, ucmd, usat):  # pragma: no cover - compiled
    """A controller sample of the sampled timing at the state X (``timing`` = ``m.timing``).

    The measurement y = Q(q + noise) (``m.enc_p``: the encoders, or q + noise without them;
    :func:`ftoc.sensors.measure`) into ``d.ys``, the measured velocity into ``d.qd``, the
    law's command into ``ucmd`` (raw) and ``usat`` (saturated), and the observer state
    copied into ``d.xh`` and advanced there over ``Ts`` (:func:`ftoc.loop.observer_step`):
    the caller writes ``d.xh`` back into X once the step start has been recorded.  ``h`` is
    the half-step index of tabulated references and bounds.  Returns (status, guarded, bad).

    A continuous model has no samples and its callers never call this (they sample only
    when ``m.timing`` is sampled): with its tag, the call compiles to nothing, its kernels
    neither typed nor compiled.

    ``TIMING_EXTERNAL`` (software in the loop, :mod:`ftoc.codegen.check`): the command is
    another controller's, set by the caller into ``ucmd``/``usat`` before the chunk that
    starts at this sample, with its guard flags in ``d.gflag`` and its observer state in
    ``d.xh``; nothing is computed here but the count of guarded joints.
    """
    if timing == TIMING_CONTINUOUS:
        return 0, 0, -1
    n = d.q.shape[0]
    if timing == TIMING_EXTERNAL:
        return 0, count_flags(d.gflag), -1
    for i in range(n):
        d.q[i] = X[i]
        d.qd[i] = X[n + i]
    measure(m.enc_p, d.q, m.noise[nrow], d.ys)
    if m.has_obs:
        for i in range(3 * n):
            d.xh[i] = X[2 * n + i]
    return sample_and_observe(t, h, d.ys, d.qd, d.xh, Ts, m, d, ucmd, usat)
