"""The one compiled closed loop: fixed-step RK4 plant, continuous or sampled controller.

Timing
------
``continuous``
    The controller is evaluated at every RK4 stage and its own states (the NESO's) are
    integrated with the plant's: one ODE of dimension 2n + 3n.
``sampled``
    Zero-order hold at period ``Ts = sub * dt``: at each sample the controller reads the
    measurement, its command is held for ``sub`` plant steps, and the observer is stepped
    once by forward Euler over Ts.

Exogenous piecewise-constant inputs (measurement noise, end-effector force, fault onset) are
read at the start of each step and held over its four stages.

Everything the loop owns (state, stage buffers, statistics) is allocated once per run; the
inner loop allocates nothing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ftoc._jit import kernel, kernel_inline
from ftoc.config import Scenario, multiple_of_dt
from ftoc.controllers.base import (
    BC,
    FBCST,
    Proposed,
    control_eval,
)
from ftoc.funnel import funnel_eval
from ftoc.observers import eso_derivative
from ftoc.plant import force_at, plant_accel, saturate
from ftoc.record import SIGNALS, STATS
from ftoc.reference import reference_eval
from ftoc.robots.model import cholesky_solve, robot_dynamics


@kernel_inline
def _control(t, y, qd, xh, models, bufs, ucmd, usat):  # pragma: no cover - compiled
    """The controller on (y, qd, xh) with ``ref``/``bnd`` of ``bufs`` already at time t.

    Torque into ``ucmd``, its saturation into ``usat``, the observer's derivative into
    ``dxh`` of ``bufs``.  Returns (status, guarded joints, bad joint).
    """
    (tk, tip, tfp, nk, nip, nfp, pfp, ft, fv, noise, rk, rip, rfp, rtab, fk, ffp, ftab, ck,
     cp, op, has_obs) = models
    (usat_hold, f, mem, ref, bnd, q_, qd_, xh_, dxh, y_, ucmd_, usat_, tau, qdd, M, C, G, p, J,
     L, rhs, acc, M0, C0, G0, v, z, phi, alpha, alphad, gflag) = bufs
    guarded = control_eval(ck, cp, t, y, qd, xh, mem, ref, bnd, nk, nip, nfp, M0, C0, G0, v,
                           z, phi, alpha, alphad, gflag, ucmd)
    for i in range(y.shape[0]):
        if not math.isfinite(ucmd[i]):
            return 3, guarded, i
    saturate(pfp, ucmd, usat)
    if has_obs:
        if not eso_derivative(op, y, xh, usat, M0, C0, G0, L, rhs, acc, dxh):
            return 2, guarded, -1
    return 0, guarded, -1


@kernel_inline
def _stage(t, h, t0, X, K, s, continuous, nrow, models, bufs):
    # pragma: no cover - compiled
    """One derivative evaluation of the closed loop at (t, X) into row ``s`` of K.

    ``t0`` is the start of the step (piecewise-constant inputs are read there).  Returns
    (status, guarded joints, failing component) where status is 0 or an error code.
    """
    (tk, tip, tfp, nk, nip, nfp, pfp, ft, fv, noise, rk, rip, rfp, rtab, fk, ffp, ftab, ck, cp,
     op, has_obs) = models
    (usat_hold, f, mem, ref, bnd, q, qd, xh, dxh, y, ucmd, usat, tau, qdd, M, C, G, p, J, L,
     rhs, acc, M0, C0, G0, v, z, phi, alpha, alphad, gflag) = bufs
    n = q.shape[0]
    for i in range(n):
        q[i] = X[i]
        qd[i] = X[n + i]
    if s != 2:  # RK4's third stage has the second one's time: reference and bounds are kept
        reference_eval(rk, rip, rfp, rtab, t, h, ref)
        funnel_eval(fk, ffp, ftab, t, h, bnd)
    guarded = 0
    if continuous:
        for i in range(n):
            y[i] = q[i] + noise[nrow, i]
        if has_obs:
            for i in range(3 * n):
                xh[i] = X[2 * n + i]
        st, guarded, bad = _control(t, y, qd, xh, models, bufs, ucmd, usat)
        if st != 0:
            return st, guarded, bad
        if has_obs:
            for i in range(3 * n):
                K[s, 2 * n + i] = dxh[i]
    else:
        for i in range(n):
            usat[i] = usat_hold[i]
        for i in range(2 * n, X.shape[0]):
            K[s, i] = 0.0
    if not plant_accel(tk, tip, tfp, pfp, t0, f, q, qd, usat, tau, M, C, G, p, J, L, rhs, qdd):
        return 2, guarded, -1
    for i in range(n):
        K[s, i] = qd[i]
        K[s, n + i] = qdd[i]
    return 0, guarded, -1


@kernel
def sample_controller(t, h, y, qd, xh, models, bufs, ucmd, usat):  # pragma: no cover
    """One controller sample: torque from the measurement (y, qd) and the observer state xh.

    Writes the command into ``ucmd`` and its saturation into ``usat``, the observer's
    derivative into ``dxh`` (of ``bufs``; the caller steps xh by Euler), and commits the
    backward-difference memory.  Shared by the sampled loop and
    :class:`ftoc.stepping.SteppingController`.  Returns (status, guarded joints, bad joint).
    """
    (tk, tip, tfp, nk, nip, nfp, pfp, ft, fv, noise, rk, rip, rfp, rtab, fk, ffp, ftab, ck,
     cp, op, has_obs) = models
    (usat_hold, f, mem, ref, bnd, q, qd_, xh_, dxh, y_, ucmd_, usat_, tau, qdd, M, C, G, p, J,
     L, rhs, acc, M0, C0, G0, v, z, phi, alpha, alphad, gflag) = bufs
    n = y.shape[0]
    reference_eval(rk, rip, rfp, rtab, t, h, ref)
    funnel_eval(fk, ffp, ftab, t, h, bnd)
    st, guarded, bad = _control(t, y, qd, xh, models, bufs, ucmd, usat)
    if st != 0:
        return st, guarded, bad
    for i in range(n + 1):
        mem[0, i] = mem[1, i]
    return 0, guarded, -1


@kernel
def _record(k, t, evaluated, guarded, li, log_every, rms_k0, rms_k1, models, bufs, loopbufs,
            log, stats):  # pragma: no cover - compiled
    """Statistics (every step) and the logged row (every ``log_every`` steps) at t_k.

    Called after the first RK4 stage, whose buffers hold the outputs at t_k.  Returns the
    number of logged rows so far.
    """
    (tk, tip, tfp, nk, nip, nfp, pfp, ft, fv, noise, rk, rip, rfp, rtab, fk, ffp, ftab, ck,
     cp, op, has_obs) = models
    (usat_hold, f, mem, ref, bnd, q, qd, xh, dxh, y, ucmd, usat, tau, qdd, M, C, G, p, J,
     L, rhs, acc, M0, C0, G0, v, z, phi, alpha, alphad, gflag) = bufs
    X, Xs, K, Mt, Ct, Gt, ucmd_hold = loopbufs
    n = q.shape[0]
    S_E2 = 0
    S_MAXE = n
    S_VIOL = 2 * n
    S_RATIO = 3 * n
    S_PEAK = 4 * n
    S_SAT = 5 * n
    S_GJ = 6 * n
    S_TAU = 7 * n
    b0 = 8 * n
    # statistics at t_k, on the true error
    if evaluated:
        stats[b0 + 3] += 1.0
        if guarded > 0:
            stats[b0 + 1] += 1.0
            if stats[b0 + 2] != stats[b0 + 2]:
                stats[b0 + 2] = t
    in_rms = k >= rms_k0 and k <= rms_k1
    if in_rms:
        stats[b0] += 1.0
    for i in range(n):
        e = X[i] - ref[0, i]
        ae = abs(e)
        if in_rms:
            stats[S_E2 + i] += e * e
        if ae > stats[S_MAXE + i]:
            stats[S_MAXE + i] = ae
        if e <= bnd[0, i] or e >= bnd[3, i]:
            stats[S_VIOL + i] += 1.0
        r = e / bnd[3, i] if e >= 0.0 else e / bnd[0, i]
        if r > stats[S_RATIO + i]:
            stats[S_RATIO + i] = r
        au = abs(ucmd[i])
        if au > stats[S_PEAK + i]:
            stats[S_PEAK + i] = au
        if au > pfp[4 * n + i]:
            stats[S_SAT + i] += 1.0
        if evaluated and gflag[i]:
            stats[S_GJ + i] += 1.0
        at = abs(tau[i])
        if at > stats[S_TAU + i]:
            stats[S_TAU + i] = at
    if k % log_every == 0:
        # lumped disturbance of eq. (2) from the nominal model at the true state
        robot_dynamics(nk, nip, nfp, q, qd, Mt, Ct, Gt)
        for i in range(n):
            d = usat[i] - Gt[i]
            for j in range(n):
                d -= Mt[i, j] * qdd[j] + Ct[i, j] * qd[j]
            rhs[i] = d
        cholesky_solve(Mt, rhs, L, acc)
        log[li, 0] = t
        for i in range(n):
            log[li, 1 + i] = X[i]
            log[li, 1 + n + i] = X[n + i]
            log[li, 1 + 2 * n + i] = y[i]
            log[li, 1 + 3 * n + i] = ref[0, i]
            log[li, 1 + 4 * n + i] = X[i] - ref[0, i]
            log[li, 1 + 5 * n + i] = bnd[0, i]
            log[li, 1 + 6 * n + i] = bnd[3, i]
            log[li, 1 + 7 * n + i] = ucmd[i]
            log[li, 1 + 8 * n + i] = usat[i]
            log[li, 1 + 9 * n + i] = tau[i]
            log[li, 1 + 10 * n + i] = rhs[i]
            log[li, 1 + 11 * n + i] = -acc[i]
            log[li, 1 + 12 * n + i] = z[i]
            log[li, 1 + 13 * n + i] = alpha[i]
            for r in range(3):
                log[li, 1 + (14 + r) * n + i] = X[2 * n + r * n + i] if has_obs else np.nan
        li += 1
    return li


@njit(cache=True)
def run_loop(nsteps, dt, sub, log_every, tk, tip, tfp, nk, nip, nfp, pfp, ft, fv, noise,
             hold_steps, rk, rip, rfp, rtab, fk, ffp, ftab, ck, cp, has_obs, x0, rms_k0,
             rms_k1, log, stats):  # pragma: no cover - compiled
    """Run the closed loop for ``nsteps`` RK4 steps of ``dt``; fill ``log`` and ``stats``.

    ``sub = 0`` means continuous timing, ``sub > 0`` sampled at period ``sub * dt``.
    Returns the number of logged rows.
    """
    n = noise.shape[1]
    nx = x0.shape[0]
    op = cp[5 * n + 3:] if has_obs else cp[:1]  # observer parameters, see observer_offset
    # state and RK4 buffers
    X = x0.copy()
    Xs = np.empty(nx)
    K = np.empty((4, nx))
    q = np.empty(n)
    qd = np.empty(n)
    xh = np.zeros(3 * n)
    dxh = np.zeros(3 * n)
    # stage buffers
    ref = np.empty((4, n))
    bnd = np.empty((6, n))
    y = np.empty(n)
    ucmd = np.zeros(n)
    usat = np.zeros(n)
    tau = np.zeros(n)
    qdd = np.zeros(n)
    M = np.empty((n, n))
    C = np.empty((n, n))
    G = np.empty(n)
    p = np.empty(3)
    J = np.empty((3, n))
    L = np.zeros((n, n))
    rhs = np.empty(n)
    acc = np.empty(n)
    M0 = np.empty((n, n))
    C0 = np.empty((n, n))
    G0 = np.empty(n)
    Mt = np.empty((n, n))
    Ct = np.empty((n, n))
    Gt = np.empty(n)
    v = np.empty(n)
    z = np.full(n, np.nan)
    phi = np.empty(n)
    alpha = np.full(n, np.nan)
    alphad = np.empty(n)
    gflag = np.zeros(n, dtype=np.bool_)
    ucmd_hold = np.zeros(n)
    usat_hold = np.zeros(n)
    f = np.zeros(3)
    mem = np.zeros((2, n + 1))
    mem[0, 0] = -np.inf
    models = (tk, tip, tfp, nk, nip, nfp, pfp, ft, fv, noise, rk, rip, rfp, rtab, fk, ffp, ftab,
              ck, cp, op, has_obs)
    bufs = (usat_hold, f, mem, ref, bnd, q, qd, xh, dxh, y, ucmd, usat, tau, qdd, M, C, G, p, J,
            L, rhs, acc, M0, C0, G0, v, z, phi, alpha, alphad, gflag)
    loopbufs = (X, Xs, K, Mt, Ct, Gt, ucmd_hold)
    return _integrate(nsteps, dt, sub, log_every, hold_steps, rms_k0, rms_k1, models, bufs,
                      loopbufs, log, stats)


@kernel
def _integrate(nsteps, dt, sub, log_every, hold_steps, rms_k0, rms_k1, models, bufs, loopbufs,
               log, stats):  # pragma: no cover - compiled
    """The time loop of :func:`run_loop`, on buffers it allocated (no allocation here)."""
    (tk, tip, tfp, nk, nip, nfp, pfp, ft, fv, noise, rk, rip, rfp, rtab, fk, ffp, ftab, ck, cp,
     op, has_obs) = models
    (usat_hold, f, mem, ref, bnd, q, qd, xh, dxh, y, ucmd, usat, tau, qdd, M, C, G, p, J, L,
     rhs, acc, M0, C0, G0, v, z, phi, alpha, alphad, gflag) = bufs
    X, Xs, K, Mt, Ct, Gt, ucmd_hold = loopbufs
    n = noise.shape[1]
    nx = X.shape[0]
    continuous = sub == 0
    # statistics (see ftoc.record.STATS)
    b0 = 8 * n
    for i in range(stats.shape[0]):
        stats[i] = 0.0
    stats[b0 + 2] = np.nan
    status = 0
    fail_step = -1
    fail_index = -1
    li = 0
    steps_done = 0
    Ts = sub * dt
    for k in range(nsteps + 1):
        t = k * dt
        force_at(ft, fv, t, f)
        nrow = k // hold_steps
        guarded = 0
        evaluated = continuous
        if not continuous and k % sub == 0:
            # sample: controller on the measurement, observer stepped by Euler over Ts
            for i in range(n):
                y[i] = X[i] + noise[nrow, i]
                qd[i] = X[n + i]
            if has_obs:
                for i in range(3 * n):
                    xh[i] = X[2 * n + i]
            status, guarded, fail_index = sample_controller(t, 2 * k, y, qd, xh, models,
                                                            bufs, ucmd_hold, usat_hold)
            if status != 0:
                fail_step = k
                break
            evaluated = True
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
                st, g1, bad = _stage(ts, hs, t, Xs, K, s, continuous, nrow, models, bufs)
            if st != 0:
                break
            if s == 0:
                if continuous:
                    guarded = g1
                    for i in range(n + 1):
                        mem[0, i] = mem[1, i]
                else:
                    for i in range(n):
                        ucmd[i] = ucmd_hold[i]
                        y[i] = X[i] + noise[nrow, i]
                li = _record(k, t, evaluated, guarded, li, log_every, rms_k0, rms_k1, models,
                             bufs, loopbufs, log, stats)
                if k == nsteps:
                    last = True
                    break
                if not continuous and k % sub == 0 and has_obs:
                    for i in range(3 * n):
                        X[2 * n + i] += Ts * dxh[i]
        if st != 0:
            status = st
            fail_step = k
            fail_index = bad
            break
        if last:
            break
        for i in range(nx):
            X[i] += dt / 6.0 * (K[0, i] + 2.0 * K[1, i] + 2.0 * K[2, i] + K[3, i])
            if not math.isfinite(X[i]) and status == 0:
                status = 1
                fail_index = i
        steps_done = k + 1
        if status != 0:
            fail_step = k
            break
    stats[b0 + 4] = status
    stats[b0 + 5] = fail_step
    stats[b0 + 6] = fail_index
    stats[b0 + 7] = steps_done
    return li


def _prepare(sc: Scenario):
    """Validate a scenario and build the arguments of :func:`run_loop`."""
    n = sc.robot.n
    if sc.plant.robot.n != n:
        raise ValueError(f"the nominal robot has {n} joints, the plant's true robot "
                         f"{sc.plant.robot.n}")
    if sc.reference.n != n:
        raise ValueError(f"reference has {sc.reference.n} joints, the robot {n}")
    nsteps, sub = sc.sim.validate()
    dt = sc.sim.dt
    q0 = np.asarray(sc.q0, dtype=float)
    qd0 = np.zeros(n) if sc.qd0 is None else np.asarray(sc.qd0, dtype=float)
    for name, a in (("initial.q0", q0), ("initial.qd0", qd0)):
        if a.shape != (n,):
            raise ValueError(f"{name} must have {n} entries, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be finite, got {a.tolist()}")
    if not isinstance(sc.controller, BC | FBCST | Proposed):
        raise TypeError(f"controller must be BC, FBCST or Proposed, got {type(sc.controller)}")
    cp = sc.controller.compile(n)
    pfp, ft, fv = sc.plant.compile()
    noise = sc.plant.noise
    if noise.power > 0:
        hold_steps = multiple_of_dt("plant.noise.hold", noise.hold, dt)
        noise_tab = noise.table(n, sc.sim.duration)
    else:  # off: one row of zeros serves the whole run
        noise.validate()
        hold_steps = nsteps + 1
        noise_tab = np.zeros((1, n))
    needs_grid = sc.reference.kind != 0 or sc.funnel.kind != 0
    grid = np.arange(2 * nsteps + 1) * (dt / 2) if needs_grid else None
    rk, rip, rfp, rtab = sc.reference.compile(grid)
    fk, ffp, ftab = sc.funnel.compile(n, grid)
    # the initial true error must lie strictly inside the bounds
    r0 = sc.reference.evaluate(0.0)[0] if rk == 0 else rtab[0]
    b0 = sc.funnel.bounds(0.0, n)[0] if fk == 0 else ftab[0]
    e0 = q0 - r0[0]
    for i in range(n):
        if not (b0[0, i] < e0[i] < b0[3, i]):
            raise ValueError(
                f"initial error of joint {i + 1} is {e0[i]:.6g} rad, outside its bounds "
                f"({b0[0, i]:.6g}, {b0[3, i]:.6g}) at t = 0")
    has_obs = isinstance(sc.controller, Proposed)
    x0 = np.concatenate([q0, qd0])
    if has_obs:  # NESO starts at the measured position, zero velocity and disturbance
        x0 = np.concatenate([x0, q0 + noise_tab[0], np.zeros(n), np.zeros(n)])
    t0, t1 = sc.sim.rms_window
    t1 = sc.sim.duration if t1 is None else t1
    rms_k0 = int(math.ceil(t0 / dt - 1e-9))
    rms_k1 = int(math.floor(t1 / dt + 1e-9))
    nlog = nsteps // sc.sim.log_every + 1
    log = np.full((nlog, 1 + len(SIGNALS) * n), np.nan)
    stats = np.zeros(STATS.size(n))
    tr = sc.plant.robot
    args = (nsteps, dt, sub, int(sc.sim.log_every), tr.kind, tr.iparams, tr.fparams,
            sc.robot.kind, sc.robot.iparams, sc.robot.fparams, pfp, ft, fv, noise_tab,
            hold_steps, rk, rip, rfp, rtab, fk, ffp, ftab, sc.controller.kind, cp, has_obs,
            x0, rms_k0, rms_k1, log, stats)
    return args, log, stats
