"""Error-controlled integrators of the native engine: Dormand-Prince 5(4) and Rodas4.

Both run the same closed loop as the fixed-step RK4 (:func:`ftoc.engines.stage.stage`: plant,
and in continuous timing the controller and its observer), on the same
:class:`~ftoc.loop.LoopModel`/:class:`~ftoc.loop.LoopData` pair, in chunks.

``dopri5``
    The explicit embedded pair of J. R. Dormand and P. J. Prince, "A family of embedded
    Runge-Kutta formulae", J. Comp. Appl. Math. 6 (1980) 19-26: order 5, error estimate of
    order 4, seven stages (the seventh is f at the new point).
``rodas4``
    The L-stable, stiffly accurate Rosenbrock method of order 4 (six stages, embedded order
    3) of E. Hairer and G. Wanner, "Solving Ordinary Differential Equations II", 2nd ed.,
    Springer 1996, Section VI.4 (coefficients of their code RODAS, in the form
    ``G K_i = f(t + alpha_i h, X + sum_j a_ij K_j) + sum_j c_ij / h K_j + h gamma_i f_t``,
    ``G = I / (h gamma) - J``).  The Jacobian ``J = df/dX`` of the closed loop and ``f_t``
    are compiled forward differences (nx + 1 evaluations a step), the linear systems an LU
    factorisation with partial pivoting.

The step floor ``min_step`` (default ``dt``): at the zero crossings of the fractional
powers |x|^beta sign(x) of the finite-time laws (beta = 7/9) the closed loop's right-hand side
is continuous but not Lipschitz, and the error control, left alone, shrinks the step by orders
of magnitude (measured on Section IV: 21,600 Rodas4 steps in 5 s with beta = 7/9 against 960
with beta = 0.999).  A step the control would make shorter than the floor is taken at the
floor and counted (``floored_steps``) if its error norm is at most :data:`FLOOR_ERR` (100):
the run is then at least as finely resolved there as the fixed-step RK4 reference at ``dt``.
A larger error at the floor is a real transient (FBCST's first milliseconds, with 1000 N.m
commands): the step then goes on shrinking below the floor.

Step control: the error is the RMS over the state of ``err_i / (atol + rtol max(|x_i|,
|x_new_i|))``; a step is accepted when it is <= 1, the next step is ``h min(5, max(0.2,
0.9 err^(-1/q)))`` with ``q = 5`` (dopri5) or 4 (rodas4).

Breakpoints are hit, never stepped over: a step ends at the next of the force switch times,
the fault onset, the noise hold boundaries, the sample instants (sampled timing), the ends of
the RMS window and the end of the run (:func:`breakpoints`).  The piecewise-constant inputs are
read at the start of the interval, so within a step they are constant.

Output stays on the uniform grid ``t_j = j log_every dt``: the state there is the method's
interpolant of the step (Shampine's fourth-order dense output for dopri5, the cubic Hermite
interpolant of X and f at both ends for rodas4), the other signals are the closed loop
evaluated at that state.  Statistics are integrated over time: three-point
Gauss-Legendre quadrature of the interpolant on every step for the RMS and the violation time
(in units of ``dt``, so that :class:`~ftoc.result.Result` reads them as it reads the RK4
counts), maxima over the nodes and the step ends, the command's peak and saturated time from
the controller at each step start.  The implementability metrics take the command's change
at each controller sample (sampled timing) or accepted step start (continuous timing), and
weight the step start's effort by the step's length; a logged row's envelope holds the step
starts and logged rows of its interval (docs/metrics.md).
"""

from __future__ import annotations

import math

import numpy as np

from ftoc._jit import kernel, kernel_inline
from ftoc.engines.stage import (
    command_change,
    command_stats,
    effort_add,
    effort_point,
    envelope_add,
    error_stats,
    log_row,
    stage,
)
from ftoc.funnel import funnel_eval
from ftoc.loop import (
    PROG_ACCEPTED,
    PROG_BP,
    PROG_FLOORED,
    PROG_JAC,
    PROG_LOGGED,
    PROG_REJECTED,
    PROG_RHS,
    TIMING_CONTINUOUS,
)
from ftoc.record import (
    _STB,
    ST_SAT_STEPS,
    ST_STEPS_DONE,
    STATUS_SINGULAR_STEP,
    STATUS_STEP_UNDERFLOW,
)
from ftoc.reference import reference_eval

METHOD_DOPRI5 = 1
METHOD_RODAS4 = 2
#: method name -> kernel tag
METHODS = {"dopri5": METHOD_DOPRI5, "rodas4": METHOD_RODAS4}

# --- Dormand-Prince 5(4) -------------------------------------------------------------------
_DP_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
_DP_A = np.array([
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [1 / 5, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3 / 40, 9 / 40, 0.0, 0.0, 0.0, 0.0],
    [44 / 45, -56 / 15, 32 / 9, 0.0, 0.0, 0.0],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0.0, 0.0],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656, 0.0],
    [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84],
])
#: order-5 weights (the last row of A: the seventh stage is f at the new point, FSAL)
_DP_B = _DP_A[6].copy()
#: b - b_hat: the difference to the order-4 solution, over the seven stages
_DP_E = np.array([71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525,
                  -1 / 40])

#: Shampine's fourth-order dense output of the pair (L. F. Shampine, "Some practical
#: Runge-Kutta formulas", Math. Comp. 46 (1986) 135-150, as in Hairer's DOPRI5 and scipy's
#: RK45): X(t + theta h) = X + h sum_j K_j (P_j1 theta + P_j2 theta^2 + P_j3 theta^3 + P_j4
#: theta^4)
_DP_P = np.array([
    [1.0, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
    [0.0, 0.0, 0.0, 0.0],
    [0.0, 131558114200 / 32700410799, -68118460800 / 10900136933,
     87487479700 / 32700410799],
    [0.0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
    [0.0, 127303824393 / 49829197408, -318862633887 / 49829197408,
     701980252875 / 199316789632],
    [0.0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
    [0.0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
])

# --- Rodas4 (Hairer and Wanner, RODAS) -----------------------------------------------------
_RO_GAMMA = 0.25
_RO_ALPHA = np.array([0.0, 0.386, 0.210, 0.630, 1.0, 1.0])
_RO_GAMMAI = np.array([0.25, -0.1043, 0.1035, -0.0362, 0.0, 0.0])
_RO_A = np.zeros((6, 6))
_RO_C = np.zeros((6, 6))
(_RO_A[1, 0], _RO_A[2, 0], _RO_A[2, 1], _RO_A[3, 0], _RO_A[3, 1], _RO_A[3, 2],
 _RO_A[4, 0], _RO_A[4, 1], _RO_A[4, 2], _RO_A[4, 3]) = (
    1.544, 0.9466785280815826, 0.2557011698983284, 3.314825187068521, 2.896124015972201,
    0.9986419139977817, 1.221224509226641, 6.019134481288629, 12.53708332932087,
    -0.6878860361058950)
_RO_A[5, :4] = _RO_A[4, :4]
_RO_A[5, 4] = 1.0
(_RO_C[1, 0], _RO_C[2, 0], _RO_C[2, 1], _RO_C[3, 0], _RO_C[3, 1], _RO_C[3, 2], _RO_C[4, 0],
 _RO_C[4, 1], _RO_C[4, 2], _RO_C[4, 3], _RO_C[5, 0], _RO_C[5, 1], _RO_C[5, 2], _RO_C[5, 3],
 _RO_C[5, 4]) = (
    -5.6688, -2.430093356833875, -0.2063599157091915, -0.1073529058151375,
    -9.594562251023355, -20.47028614809616, 7.496443313967647, -10.24680431464352,
    -33.99990352819905, 11.70890893206160, 8.083246795921522, -7.981132988064893,
    -31.52159432874371, 16.31930543123136, -6.058818238834054)
#: the new solution X + sum M_j K_j (stiffly accurate: the last stage's argument plus K_6)
_RO_M = np.array([1.221224509226641, 6.019134481288629, 12.53708332932087,
                  -0.6878860361058950, 1.0, 1.0])
#: the error estimate sum E_j K_j = K_6
_RO_E = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])

# Gauss-Legendre nodes and weights on [0, 1]
_GL_X = np.array([0.5 - math.sqrt(15.0) / 10.0, 0.5, 0.5 + math.sqrt(15.0) / 10.0])
_GL_W = np.array([5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0])

#: at the step floor, a step whose error norm is at most this is taken; a larger error (a
#: real transient, not a non-Lipschitz crossing) goes on shrinking the step below the floor
FLOOR_ERR = 100.0
#: a step below this fraction of the run's duration is refused (status "step underflow")
H_FLOOR = 1e-12


def breakpoints(nsteps: int, dt: float, sub: int, hold_steps: int, noisy: bool,
                force_times, onset: float, rms_t0: float, rms_t1: float, extra=()):
    """The times a step must end at, with the noise row and sample flag of each interval.

    ``extra`` adds more times (the ends of the metrics window and the start-up).

    Returns ``(bp_t, bp_row, bp_sample)``: sorted times from 0 to ``T = nsteps dt``; the
    noise sample of the interval starting at ``bp_t[i]``; whether ``bp_t[i]`` is a
    controller sample instant.  Grid times are ``k dt`` exactly as the RK4 loop computes
    them.
    """
    T = nsteps * dt
    grid = [np.array([0, nsteps])]
    if sub > 0:
        grid.append(np.arange(0, nsteps + 1, sub))
    if noisy:
        grid.append(np.arange(0, nsteps + 1, hold_steps))
    ks = np.unique(np.concatenate(grid))
    times = [ks.astype(float) * dt]
    other = [t for t in (*force_times, onset, rms_t0, rms_t1, *extra)
             if math.isfinite(t) and 0 < t < T]
    bp = np.unique(np.concatenate(times + [np.array(other, dtype=float)]))
    # a breakpoint within rounding of a grid time is that grid time
    keep = np.ones(bp.shape[0], dtype=bool)
    keep[1:] = np.diff(bp) > 1e-12 * max(T, 1.0)
    bp = bp[keep]
    bp[-1] = T
    holds = (np.arange(0, nsteps + 1, hold_steps).astype(float) * dt) if noisy else np.zeros(1)
    row = np.searchsorted(holds, bp, side="right") - 1
    samples = set((np.arange(0, nsteps + 1, sub).astype(float) * dt).tolist()) if sub else set()
    flag = np.array([t in samples for t in bp], dtype=np.bool_)
    return bp, row.astype(np.int64), flag


@kernel
def _rhs(t, t0, X, out, nrow, m, d):  # pragma: no cover - compiled
    """f(t, X) of the closed loop into ``out`` (inputs of the interval starting at t0)."""
    st, g, bad = stage(t, 0, t0, X, d.K, 0, nrow, m, d, False)
    d.prog[PROG_RHS] += 1
    for i in range(X.shape[0]):
        out[i] = d.K[0, i]
    return st, g, bad


@kernel
def _err_norm(X, Xn, E, rtol, atol):  # pragma: no cover - compiled
    s = 0.0
    nx = X.shape[0]
    for i in range(nx):
        sc = atol + rtol * max(abs(X[i]), abs(Xn[i]))
        r = E[i] / sc
        s += r * r
    return math.sqrt(s / nx)


@kernel
def _hermite(X0, F0, X1, F1, h, th, out):  # pragma: no cover - compiled
    """The cubic Hermite interpolant of a step at theta in [0, 1]."""
    t2 = th * th
    t3 = t2 * th
    h00 = 2.0 * t3 - 3.0 * t2 + 1.0
    h10 = t3 - 2.0 * t2 + th
    h01 = -2.0 * t3 + 3.0 * t2
    h11 = t3 - t2
    for i in range(X0.shape[0]):
        out[i] = h00 * X0[i] + h10 * h * F0[i] + h01 * X1[i] + h11 * h * F1[i]


@kernel
def _dopri5_dense(X0, Ka, h, th, out):  # pragma: no cover - compiled
    """Shampine's dense output of the last Dormand-Prince step at theta in [0, 1]."""
    for i in range(X0.shape[0]):
        out[i] = X0[i]
    for j in range(7):
        bj = h * th * (_DP_P[j, 0] + th * (_DP_P[j, 1] + th * (_DP_P[j, 2]
                                                               + th * _DP_P[j, 3])))
        if bj != 0.0:
            for i in range(X0.shape[0]):
                out[i] += bj * Ka[j, i]


@kernel
def _interpolate(method, X0, F0, X1, F1, Ka, h, th, out):  # pragma: no cover - compiled
    """The state inside the last accepted step: Shampine's dense output (dopri5, fourth
    order) or the cubic Hermite interpolant (rodas4, third order)."""
    if method == METHOD_DOPRI5:
        _dopri5_dense(X0, Ka, h, th, out)
    else:
        _hermite(X0, F0, X1, F1, h, th, out)


@kernel
def _dopri5_step(t, h, t0, nrow, m, d):  # pragma: no cover - compiled
    """One Dormand-Prince trial step from (t, X) with f(t, X) in d.F0: X_new, error, f_new.

    Returns (status, bad component); on status 0, ``d.Xn``, ``d.Xe`` and ``d.F1`` are set.
    """
    X = d.X
    Ka = d.Ka
    Xt = d.Xt
    nx = X.shape[0]
    for i in range(nx):
        Ka[0, i] = d.F0[i]
    for s in range(1, 7):
        for i in range(nx):
            acc = X[i]
            for j in range(s):
                acc += h * _DP_A[s, j] * Ka[j, i]
            Xt[i] = acc
            if not math.isfinite(acc):
                return 1, i
        st, g, bad = _rhs(t + _DP_C[s] * h, t0, Xt, d.Fw, nrow, m, d)
        if st != 0:
            return st, bad
        for i in range(nx):
            Ka[s, i] = d.Fw[i]
    for i in range(nx):
        d.Xn[i] = Xt[i]  # the seventh stage's argument is the order-5 solution
        d.F1[i] = Ka[6, i]
        e = 0.0
        for j in range(7):
            e += _DP_E[j] * Ka[j, i]
        d.Xe[i] = h * e
    return 0, -1


@kernel
def _lu(A, piv):  # pragma: no cover - compiled
    """LU factorisation with partial pivoting in place; False if A is singular."""
    n = A.shape[0]
    for k in range(n):
        p = k
        big = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > big:
                big = abs(A[i, k])
                p = i
        piv[k] = p
        if not big > 0.0:
            return False
        if p != k:
            for j in range(n):
                tmp = A[k, j]
                A[k, j] = A[p, j]
                A[p, j] = tmp
        inv = 1.0 / A[k, k]
        for i in range(k + 1, n):
            A[i, k] *= inv
            f = A[i, k]
            if f != 0.0:
                for j in range(k + 1, n):
                    A[i, j] -= f * A[k, j]
    return True


@kernel
def _lu_solve(A, piv, b):  # pragma: no cover - compiled
    """Solve with the factors of :func:`_lu`, in place on b."""
    n = A.shape[0]
    for k in range(n):
        p = piv[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= A[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= A[i, j] * b[j]
        b[i] = s / A[i, i]


@kernel
def _jacobian(t, t0, nrow, m, d):  # pragma: no cover - compiled
    """Forward-difference J = df/dX and f_t at (t, X), f(t, X) being in d.F0."""
    X = d.X
    Xt = d.Xt
    nx = X.shape[0]
    d.prog[PROG_JAC] += 1
    for i in range(nx):
        Xt[i] = X[i]
    for j in range(nx):
        dx = 1.4901161193847656e-08 * max(abs(X[j]), 1e-3)
        Xt[j] = X[j] + dx
        dx = Xt[j] - X[j]  # the representable increment
        st, g, bad = _rhs(t, t0, Xt, d.Fw, nrow, m, d)
        if st != 0:
            return st, bad
        for i in range(nx):
            d.Jac[i, j] = (d.Fw[i] - d.F0[i]) / dx
        Xt[j] = X[j]
    dt_ = 1.4901161193847656e-08 * max(abs(t), 1e-3)
    st, g, bad = _rhs(t + dt_, t0, X, d.Fw, nrow, m, d)
    if st != 0:
        return st, bad
    for i in range(nx):
        d.dFdt[i] = (d.Fw[i] - d.F0[i]) / dt_
    return 0, -1


@kernel
def _rodas4_step(t, h, t0, nrow, m, d):  # pragma: no cover - compiled
    """One Rodas4 trial step from (t, X), with f(t, X) in d.F0 and J, f_t current.

    Returns (status, bad component); on status 0, ``d.Xn``, ``d.Xe`` and ``d.F1`` are set.
    """
    X = d.X
    Ka = d.Ka
    Xt = d.Xt
    nx = X.shape[0]
    hg = 1.0 / (h * _RO_GAMMA)
    for i in range(nx):
        for j in range(nx):
            d.Gm[i, j] = -d.Jac[i, j]
        d.Gm[i, i] += hg
    if not _lu(d.Gm, d.piv):
        return STATUS_SINGULAR_STEP, -1
    for s in range(6):
        if s == 0:
            for i in range(nx):
                d.Fw[i] = d.F0[i]
        else:
            for i in range(nx):
                acc = X[i]
                for j in range(s):
                    acc += _RO_A[s, j] * Ka[j, i]
                Xt[i] = acc
                if not math.isfinite(acc):
                    return 1, i
            st, g, bad = _rhs(t + _RO_ALPHA[s] * h, t0, Xt, d.Fw, nrow, m, d)
            if st != 0:
                return st, bad
        for i in range(nx):
            acc = d.Fw[i] + h * _RO_GAMMAI[s] * d.dFdt[i]
            for j in range(s):
                acc += _RO_C[s, j] / h * Ka[j, i]
            Ka[s, i] = acc
        _lu_solve(d.Gm, d.piv, Ka[s])
    for i in range(nx):
        acc = X[i]
        e = 0.0
        for j in range(6):
            acc += _RO_M[j] * Ka[j, i]
            e += _RO_E[j] * Ka[j, i]
        d.Xn[i] = acc
        d.Xe[i] = e
        if not math.isfinite(acc):
            return 1, i
    st, g, bad = _rhs(t + h, t0, d.Xn, d.F1, nrow, m, d)
    if st != 0:
        return st, bad
    return 0, -1


@kernel
def _error_stats(t, X, w, in_rms, m, d, stats):  # pragma: no cover - compiled
    """The true error's statistics at (t, X) with quadrature weight w (units of dt)."""
    reference_eval(m.ref_kind, m.ref_ip, m.ref_fp, m.ref_tab, t, 0, d.ref)
    funnel_eval(m.fun_kind, m.fun_fp, m.fun_tab, t, 0, d.bnd)
    error_stats(X, w, in_rms, d, stats)


@kernel_inline
def record_start(t, change, guarded, li, log_every, dt, T, m, d, log, stats):
    # pragma: no cover - compiled
    """The statistics and the log at a step start t, from the buffers of its derivative
    evaluation (the driver's, :func:`ftoc.engines.native.integrate_error_controlled`).

    The log rows of the uniform grid at t (the observer before its update), the step start
    in the envelope of the next row, the maxima of the error (quadrature weight 0: the
    accepted step adds its share, :func:`step`), the command's statistics (its saturated
    time added once the step is accepted), its change at a command sample (``change``:
    every step start in continuous timing) and the effort of the step start.  Returns the
    number of logged rows so far.
    """
    X = d.X
    nlog = log.shape[0]
    envelope_add(X, d)
    while li < nlog and abs((li * log_every) * dt - t) <= 1e-9 * dt:
        log_row(li, (li * log_every) * dt, X, m, d, log)
        li += 1
    _error_stats(t, X, 0.0, False, m, d, stats)  # maxima at the step's start
    command_stats(t, True, guarded, 0.0, m, d, stats)
    if change:
        c_in = t >= m.met_t[0] - 1e-12 * T and t <= m.met_t[1] + 1e-12 * T
        command_change(c_in, c_in and t >= m.met_t[2] - 1e-12 * T, d, stats)
    effort_point(d)
    return li


@kernel_inline
def step(t, h, t_start, t_end, T, ib, k_equiv, nrow, li, s, m, d, log, stats):
    # pragma: no cover - compiled
    """One accepted step of the error-controlled integrator ``s.method`` from (t, X), f(t, X)
    being in ``d.F0`` (the driver's evaluation at the step start).

    The Jacobian (rodas4), trial steps until one is accepted (the step floor, the
    breakpoint ``t_end``), the statistics over the step (Gauss-Legendre on the interpolant),
    the log rows of the grid inside it, X moved to the new state and the progress (time,
    next step size, breakpoint interval, logged rows) stored in ``d.fprog`` / ``d.prog``.

    Returns ``(status, bad component, failing step, t, logged rows)``; on a failure X is
    unchanged and the progress not stored.
    """
    X = d.X
    n = d.q.shape[0]
    nx = X.shape[0]
    b0 = _STB * n
    dt = s.tb.dt
    method = s.method
    log_every = s.log_every
    nlog = log.shape[0]
    continuous = m.timing == TIMING_CONTINUOUS
    q = 5.0 if method == METHOD_DOPRI5 else 4.0
    if method == METHOD_RODAS4:
        st, bad = _jacobian(t, t_start, nrow, m, d)
        if st != 0:
            return st, bad, k_equiv, t, li
    # trial steps until one is accepted
    last_st = 0
    last_bad = -1
    below = False  # the step went below the floor for a large error
    while True:
        to_bp = t_end - t
        last = h >= 0.99 * to_bp  # a step ending within 1 % of h before the breakpoint
        if last:                  # is stretched to it, not followed by a sliver
            h = to_bp
        if h > s.max_step:
            h = s.max_step
            last = h >= to_bp
        if h < H_FLOOR * T:  # report the stage failure that shrank the step, if any
            if last_st != 0:
                return last_st, last_bad, k_equiv, t, li
            return STATUS_STEP_UNDERFLOW, -1, k_equiv, t, li
        floored = h <= s.min_step and not last and not below
        if floored:  # never past the breakpoint
            h = s.min_step
            if h >= 0.99 * to_bp:
                h = to_bp
                last = True
        if method == METHOD_DOPRI5:
            st, bad = _dopri5_step(t, h, t_start, nrow, m, d)
        else:
            st, bad = _rodas4_step(t, h, t_start, nrow, m, d)
        if st == 0:
            err = _err_norm(X, d.Xn, d.Xe, s.rtol, s.atol)
        else:
            err = np.inf  # a failed stage: retry with a smaller step
            last_st = st
            last_bad = bad
        if err <= 1.0:
            break
        if floored and err <= FLOOR_ERR:  # at the floor: taken as it is, and counted
            d.prog[PROG_FLOORED] += 1
            break
        if floored and h <= H_FLOOR * T * 2.0 and st != 0:  # nothing left to shrink
            return st, bad, k_equiv, t, li
        d.prog[PROG_REJECTED] += 1
        if floored:
            below = True
        if err == np.inf:
            fac = 0.25
        else:
            fac = max(0.2, 0.9 * err ** (-1.0 / q))
        h = h * fac
    d.prog[PROG_ACCEPTED] += 1
    t1 = t_end if last else t + h
    hs = t1 - t
    for i in range(n):
        stats[ST_SAT_STEPS * n + i] += d.satw[i] * hs / dt
    in_met = t >= m.met_t[0] - 1e-12 * T and t1 <= m.met_t[1] + 1e-12 * T
    effort_add(hs / dt, in_met, in_met and t >= m.met_t[2] - 1e-12 * T, d, stats)
    # statistics over the step: Gauss-Legendre on the interpolant
    in_rms = t >= s.rms_t0 - 1e-12 * T and t1 <= s.rms_t1 + 1e-12 * T
    for j in range(3):
        _interpolate(method, X, d.F0, d.Xn, d.F1, d.Ka, hs, _GL_X[j], d.Xt)
        _error_stats(t + _GL_X[j] * hs, d.Xt, _GL_W[j] * hs / dt, in_rms, m, d, stats)
    # the log at grid times inside the step
    while li < nlog and (li * log_every) * dt < t1 - 1e-9 * dt:
        tg = (li * log_every) * dt  # the rk4 loop's grid time, to the bit
        _interpolate(method, X, d.F0, d.Xn, d.F1, d.Ka, hs, (tg - t) / hs, d.Xt)
        for i in range(nx):
            d.Xs[i] = d.Xt[i]
        st, g, bad = _rhs(tg, t_start, d.Xs, d.Fw, nrow, m, d)
        if st != 0:
            return st, bad, int(round(tg / dt)), t, li
        if not continuous:
            for i in range(n):
                d.ucmd[i] = d.ucmd_hold[i]
                d.y[i] = d.Xs[i] + m.noise[nrow, i]
        envelope_add(d.Xs, d)
        log_row(li, tg, d.Xs, m, d, log)
        li += 1
    # accept
    for i in range(nx):
        X[i] = d.Xn[i]
    err_ = max(err, 1e-10)
    t = t1
    if last:
        ib += 1
    stats[b0 + ST_STEPS_DONE] = int(round(t / dt))
    d.fprog[0] = t
    d.fprog[1] = h * min(5.0, max(0.2, 0.9 * err_ ** (-1.0 / q)))
    d.prog[PROG_BP] = ib
    d.prog[PROG_LOGGED] = li
    return 0, -1, -1, t, li
