"""NESO discretisations (ftoc.discrete) against the continuous observer and its linear theory.

The oracle is the continuous observer (17) with the measurement y and the input u held,
written here in plain numpy and integrated by ``scipy.integrate.solve_ivp`` at tight
tolerance; the ZOH update is checked against the matrix exponential of the full 3n-state
linear ESO built here (not the per-joint matrices of the module).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from ftoc.discrete import (
    DISC_PARAMS,
    ObserverDiscretisation,
    neso_step,
    new_work,
)
from ftoc.loop import controller_model, new_data, sample_controller
from ftoc.observers import NESO
from ftoc.robots import Arm3

N = 3
ROBOT = Arm3()
Y = np.array([0.2, 0.5, 0.9])
U = np.array([0.4, 3.0, 1.2])
# an observer state away from equilibrium: a velocity estimate of a few rad/s makes the
# Coriolis term of F(y, x^2) change over the sample
X0 = np.array([0.15, 0.52, 0.86, 2.0, -3.0, 4.0, 5.0, -20.0, 10.0])


def _g(x, lam, eps):
    return np.where(np.abs(x) > eps, 0.5 * (x + np.abs(x) ** lam * np.sign(x)), x)


def _rhs_numpy(xh, y, u, gamma, eps, lam, robot=ROBOT):
    """Eq. (17) in plain numpy: F(y, x^2) + H(y) u = M0^-1 (u - C0 x^2 - G0)."""
    x1, x2, x3 = xh[:N], xh[N:2 * N], xh[2 * N:]
    M0, C0, G0 = robot.dynamics(y, x2)
    w = np.linalg.solve(M0, u - C0 @ x2 - G0)
    g = _g(y - x1, lam, eps)
    return np.concatenate([x2 + 3 * gamma * g, w + x3 + 3 * gamma ** 2 * g, gamma ** 3 * g])


def _rhs_mode(xh, y, u, gamma, lam, outside):
    """Eq. (17) with the branch of g fixed per joint (``outside``: |x~| > eps)."""
    x1, x2, x3 = xh[:N], xh[N:2 * N], xh[2 * N:]
    M0, C0, G0 = ROBOT.dynamics(y, x2)
    w = np.linalg.solve(M0, u - C0 @ x2 - G0)
    e = y - x1
    g = np.where(outside, 0.5 * (e + np.abs(e) ** lam * np.sign(e)), e)
    return np.concatenate([x2 + 3 * gamma * g, w + x3 + 3 * gamma ** 2 * g, gamma ** 3 * g])


def _continuous(ts, gamma, eps=math.inf, lam=0.5, x0=X0):
    """The continuous observer over [0, ts], y and u held.

    g of eq. (18) is discontinuous at |x~| = eps: the integration stops at each crossing
    (an event per joint) and restarts with that joint's branch flipped, so that no step of
    the oracle straddles the switch.
    """
    x = np.array(x0, dtype=float)
    outside = np.abs(Y - x[:N]) > eps
    t = 0.0
    while t < ts:
        def ev(j):
            def f(_t, xx):
                return abs(Y[j] - xx[j]) - eps
            f.terminal = True
            return f
        events = [ev(j) for j in range(N)] if math.isfinite(eps) else None
        sol = solve_ivp(lambda _t, xx: _rhs_mode(xx, Y, U, gamma, lam, outside), (t, ts), x,
                        method="DOP853", rtol=1e-13, atol=1e-13, events=events)
        assert sol.success
        x, t = sol.y[:, -1], sol.t[-1]
        if sol.status == 1:  # a crossing: flip the joint(s) whose event fired
            for j in range(N):
                if sol.t_events[j].size:
                    outside[j] = not outside[j]
    return x


class _Buffers:
    def __init__(self, n=N):
        self.M0, self.C0, self.L = np.empty((n, n)), np.empty((n, n)), np.zeros((n, n))
        self.G0, self.v, self.rhs, self.acc = (np.empty(n) for _ in range(4))
        self.work = new_work(n)


def _step(disc, rate, ts, gamma, eps=math.inf, lam=0.5, x0=X0, robot=ROBOT, y=Y, u=U):
    op = NESO(gamma=gamma, eps=eps, lam=lam).compile(N)
    dp = ObserverDiscretisation(disc, rate).compile(op, N, ts)
    b = _Buffers()
    xh = np.array(x0, dtype=float)
    ok = neso_step(dp, op, y, xh, u, robot.kind, robot.iparams, robot.fparams, False, b.M0,
                   b.C0, b.G0, b.v, b.L, b.rhs, b.acc, b.work)
    assert ok
    return xh


def _order(errs, hs):
    return np.polyfit(np.log(hs), np.log(errs), 1)[0]


# --- convergence to the continuous observer -------------------------------------------------
@pytest.mark.parametrize("disc, expected, tol", [("euler", 1.0, 0.1), ("rk4", 4.0, 0.25),
                                                 ("zoh", 1.0, 0.15)])
def test_converges_to_continuous_observer_at_its_order(disc, expected, tol):
    """Fixed Ts = 1 ms (gamma Ts = 0.2), m = 2..32 substeps: error ~ (Ts / m)^p."""
    ts, gamma = 1e-3, 200.0
    exact = _continuous(ts, gamma)
    rates = np.array([2, 4, 8, 16, 32])
    errs = np.array([np.max(np.abs(_step(disc, m, ts, gamma) - exact)) for m in rates])
    assert np.all(np.diff(errs) < 0), errs
    assert errs[-1] > 1e-11  # still above the round-off of the oracle
    assert _order(errs, ts / rates) == pytest.approx(expected, abs=tol), errs


@pytest.mark.parametrize("disc, expected", [("euler", 2.0), ("rk4", 5.0), ("zoh", 2.0)])
def test_one_sample_local_error_order(disc, expected):
    """One step (m = 1) over Ts -> 0: the local error is O(Ts^(p+1))."""
    gamma = 200.0
    tss = np.array([4e-4, 2e-4, 1e-4, 5e-5])
    errs = np.array([np.max(np.abs(_step(disc, 1, ts, gamma) - _continuous(ts, gamma)))
                     for ts in tss])
    assert errs[-1] > 1e-11
    assert _order(errs, tss) == pytest.approx(expected, abs=0.25), errs


# --- the linear case: ZOH is the matrix exponential ----------------------------------------
def _linear_eso_exact(x0, y, w, gamma, ts):
    """x^+ of x^' = A x^ + B w + L y over ts (3n states, joint-major blocks as in xh)."""
    g = gamma
    n = N
    A = np.zeros((3 * n, 3 * n))
    E = np.zeros((3 * n, 2 * n))  # inputs [w, y]
    for i in range(n):
        i1, i2, i3 = i, n + i, 2 * n + i
        A[i1, i1], A[i1, i2] = -3 * g[i], 1.0
        A[i2, i1], A[i2, i3] = -3 * g[i] ** 2, 1.0
        A[i3, i1] = -g[i] ** 3
        E[i2, i] = 1.0
        E[i1, n + i], E[i2, n + i], E[i3, n + i] = 3 * g[i], 3 * g[i] ** 2, g[i] ** 3
    aug = np.zeros((5 * n, 5 * n))
    aug[:3 * n, :3 * n] = A
    aug[:3 * n, 3 * n:] = E
    full = expm(aug * ts)
    return full[:3 * n, :3 * n] @ x0 + full[:3 * n, 3 * n:] @ np.concatenate([w, y])


@pytest.mark.parametrize("ts", [1e-4, 1e-3, 4e-3, 2e-2])
def test_zoh_is_the_matrix_exponential_of_the_linear_eso(ts):
    """With w = F(y, x^2) + H u held over the substep, ZOH = expm of the 3n-state linear ESO,
    for gamma Ts from 0.018 to 20 (Euler diverges beyond 2)."""
    gamma = np.array([180.0, 500.0, 1000.0])
    op = NESO(gamma=gamma, eps=math.inf).compile(N)
    dp = ObserverDiscretisation("zoh", 1).compile(op, N, ts)
    b = _Buffers()
    xh = X0.copy()
    assert neso_step(dp, op, Y, xh, U, ROBOT.kind, ROBOT.iparams, ROBOT.fparams, False,
                     b.M0, b.C0, b.G0, b.v, b.L, b.rhs, b.acc, b.work)
    M0, C0, G0 = ROBOT.dynamics(Y, X0[N:2 * N])
    w = np.linalg.solve(M0, U - C0 @ X0[N:2 * N] - G0)
    exact = _linear_eso_exact(X0, Y, w, gamma, ts)
    scale = np.max(np.abs(exact))
    assert np.max(np.abs(xh - exact)) <= 1e-12 * scale, np.abs(xh - exact)




# --- substeps, today's Euler, the nonlinear branch ------------------------------------------
@pytest.mark.parametrize("disc", ["euler", "rk4", "zoh"])
def test_m_substeps_equal_m_steps_of_ts_over_m(disc):
    ts, gamma, m = 2e-3, 300.0, 5
    once = _step(disc, m, ts, gamma, eps=0.05, lam=0.7)
    xh = X0.copy()
    for _ in range(m):
        xh = _step(disc, 1, ts / m, gamma, eps=0.05, lam=0.7, x0=xh)
    np.testing.assert_array_equal(once, xh)
    assert np.max(np.abs(once - X0)) > 1e-3  # it moved


def test_euler_with_rate_one_is_todays_sampled_observer():
    """The loop's sample (sample_controller, then xh += Ts dxh) is reproduced bit for bit."""
    from ftoc.controllers import Proposed
    from ftoc.funnel import ExponentialBound, Funnel
    from ftoc.reference import Reference

    n, ts = N, 1e-3
    ctrl = Proposed()
    ref = Reference.sines(offset=[0.0, 0.5, 0.8], amplitude=[[0.3], [0.2], [0.1]],
                          frequency_hz=0.5)
    fun = Funnel.exponential(ExponentialBound(rho0=0.8, rho_inf=5e-3, rate=0.4))
    m = controller_model(ctrl, ROBOT, ref, fun, np.full(n, 2000.0), n=n)
    d = new_data(n, 5 * n)
    xh = np.concatenate([Y - 0.01, [0.3, -0.2, 0.1], [1.0, -2.0, 3.0]])
    st, _, _ = sample_controller(0.3, 0, Y, np.zeros(n), xh, m, d, d.ucmd, d.usat)
    assert st == 0
    today = xh + ts * d.dxh
    dp = ObserverDiscretisation("euler", 1).compile(m.obs_p, n, ts)
    b = _Buffers()
    mine = xh.copy()
    # the controller left M0(y), C0(y, x^2), G0(y) in d.M0..: have_model = True
    assert neso_step(dp, m.obs_p, Y, mine, d.usat, m.nom_kind, m.nom_ip, m.nom_fp, True,
                     d.M0, d.C0, d.G0, b.v, b.L, b.rhs, b.acc, b.work)
    np.testing.assert_array_equal(mine, today)
    again = xh.copy()  # and without the controller's model: recomputed, the same bits
    assert neso_step(dp, m.obs_p, Y, again, d.usat, m.nom_kind, m.nom_ip, m.nom_fp, False,
                     b.M0, b.C0, b.G0, b.v, b.L, b.rhs, b.acc, b.work)
    np.testing.assert_array_equal(again, today)


def test_zoh_nonlinear_branch_is_held_input_rk4_per_joint():
    """Joints with |y - x^1| > eps take one RK4 step of their own (17)-(18) with w held."""
    ts, gamma, eps, lam = 1e-3, 200.0, 0.045, 0.7
    # joint 1 error 0.05 > eps (nonlinear), joints 2, 3 inside (linear)
    xh = _step("zoh", 1, ts, gamma, eps=eps, lam=lam)
    x2 = X0[N:2 * N]
    M0, C0, G0 = ROBOT.dynamics(Y, x2)
    w = np.linalg.solve(M0, U - C0 @ x2 - G0)
    i = 0
    assert abs(Y[i] - X0[i]) > eps
    assert all(abs(Y[j] - X0[j]) <= eps for j in (1, 2))

    def f(x):
        g = _g(np.array([Y[i] - x[0]]), lam, eps)[0]
        return np.array([x[1] + 3 * gamma * g, w[i] + x[2] + 3 * gamma ** 2 * g,
                         gamma ** 3 * g])

    x = X0[[i, N + i, 2 * N + i]]
    k1 = f(x)
    k2 = f(x + ts / 2 * k1)
    k3 = f(x + ts / 2 * k2)
    k4 = f(x + ts * k3)
    want = x + ts / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(xh[[i, N + i, 2 * N + i]], want, rtol=1e-13, atol=1e-13)
    lin = _linear_eso_exact(X0, Y, w, np.full(N, gamma), ts)
    for j in (1, 2):
        got = xh[[j, N + j, 2 * N + j]]
        np.testing.assert_allclose(got, lin[[j, N + j, 2 * N + j]], rtol=1e-12, atol=1e-12)


def test_nonlinear_observer_converges_too():
    """With the switch active (eps small), each scheme converges to (17)-(18), at order 1.

    g jumps at |x~| = eps, so a substep that straddles a crossing makes an error of order
    h times the jump of the right-hand side whatever the scheme; the error is bounded by
    that envelope (two crossings here: joints 1 and 3 enter the linear band).
    """
    ts, gamma, eps, lam = 1e-3, 200.0, 0.03, 0.7
    exact = _continuous(ts, gamma, eps=eps, lam=lam)
    jump = gamma ** 3 * 0.5 * (eps ** lam - eps)  # of x^3' across the switch
    for disc in ("euler", "rk4", "zoh"):
        errs = []
        for m in (1024, 16384):
            h = ts / m
            err = np.max(np.abs(_step(disc, m, ts, gamma, eps=eps, lam=lam) - exact))
            assert err <= 2 * 2 * h * jump, (disc, m, err, h * jump)
            errs.append(err)
        assert errs[1] < errs[0] / 5, (disc, errs)


# --- configuration -------------------------------------------------------------------------
def test_layout_and_packing():
    op = NESO(gamma=[180.0, 500.0, 1000.0]).compile(N)
    dp = ObserverDiscretisation("zoh", 4).compile(op, N, 1e-3)
    assert dp.shape == (DISC_PARAMS.size(N),)
    v = DISC_PARAMS.unpack(N, dp)
    assert v["kind"][0] == 2 and v["rate"][0] == 4 and v["h"][0] == 1e-3 / 4
    phi00 = expm(np.array([[-3 * 500.0, 1, 0], [-3 * 500.0 ** 2, 0, 1],
                           [-500.0 ** 3, 0, 0]]) * 2.5e-4)[0, 0]
    assert v["p00"][1] == pytest.approx(phi00, rel=1e-13)
    e = DISC_PARAMS.unpack(N, ObserverDiscretisation("euler").compile(op, N, 1e-3))
    assert e["kind"][0] == 0 and np.all(e["p00"] == 0)


@pytest.mark.parametrize("kw, key", [
    ({"discretisation": "tustin"}, "controller.observer.discretisation"),
    ({"discretisation": 3}, "controller.observer.discretisation"),
    ({"rate": 0}, "controller.observer.rate"),
    ({"rate": -2}, "controller.observer.rate"),
    ({"rate": 2.5}, "controller.observer.rate"),
    ({"rate": True}, "controller.observer.rate"),
    ({"rate": math.inf}, "controller.observer.rate"),
])
def test_bad_configuration_is_named(kw, key):
    op = NESO().compile(N)
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        ObserverDiscretisation(**kw).compile(op, N, 1e-3)


def test_bad_sample_period_is_named():
    with pytest.raises(ValueError, match=r"sim\.sample_period"):
        ObserverDiscretisation().compile(NESO().compile(N), N, 0.0)
