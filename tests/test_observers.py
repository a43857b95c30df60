"""The switching NESO (eqs. 17-18) against the analytic behaviour of its linear error system."""

import math

import numpy as np
import pytest

from ftoc.observers import NESO, LinearESO, eso_derivative, g_fal


def test_g_fal_switches_exactly_at_eps():
    eps, lam = 2.8, 0.91
    assert g_fal(eps, lam, eps) == eps  # |x| <= eps: linear branch
    assert g_fal(-eps, lam, eps) == -eps
    above = math.nextafter(eps, math.inf)
    assert g_fal(above, lam, eps) == pytest.approx(0.5 * (above + above**lam), rel=1e-15)
    assert g_fal(-above, lam, eps) == pytest.approx(-0.5 * (above + above**lam), rel=1e-15)
    # odd, and continuous away from the switch
    for x in (0.1, 1.0, 3.0, 10.0):
        assert g_fal(-x, lam, eps) == -g_fal(x, lam, eps)
    assert g_fal(0.0, lam, eps) == 0.0


def _simulate_eso(gamma, d0, d1, T=2.0, dt=1e-4, eps=math.inf, lam=0.5, n=2, m=(2.0, 0.5)):
    """True plant x1'' = u / m + x3 with x3 = d0 + d1 t; observer by RK4 on the joint system."""
    M0 = np.diag(m)
    C0 = np.zeros((n, n))
    G0 = np.zeros(n)
    op = NESO(gamma=gamma, eps=eps, lam=lam).compile(n)
    L = np.zeros((n, n))
    rhs = np.empty(n)
    acc = np.empty(n)
    dxh = np.empty(3 * n)

    def u_of(t):
        return np.array([np.sin(3 * t), 0.5 * np.cos(2 * t)])

    def f(t, s):
        x1, x2, xh = s[:n], s[n:2 * n], s[2 * n:]
        u = u_of(t)
        x3 = d0 + d1 * t
        eso_derivative(op, x1.copy(), xh.copy(), u, M0, C0, G0, L, rhs, acc, dxh)
        return np.concatenate([x2, u / np.array(m) + x3, dxh])

    s = np.zeros(5 * n)
    s[:n] = [0.3, -0.2]
    steps = int(round(T / dt))
    for k in range(steps):
        t = k * dt
        k1 = f(t, s)
        k2 = f(t + dt / 2, s + dt / 2 * k1)
        k3 = f(t + dt / 2, s + dt / 2 * k2)
        k4 = f(t + dt, s + dt * k3)
        s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    x3 = d0 + d1 * T
    err = np.concatenate([s[:n] - s[2 * n:3 * n], s[n:2 * n] - s[3 * n:4 * n], x3 - s[4 * n:]])
    return err


def test_eso_converges_to_zero_for_constant_disturbance():
    err = _simulate_eso(gamma=60.0, d0=np.array([1.5, -3.0]), d1=np.zeros(2), T=1.0)
    # error system has a triple pole at -gamma: after 60 time constants it is at rounding level
    assert np.max(np.abs(err)) < 1e-9


@pytest.mark.parametrize("gamma", [40.0, 80.0, 160.0])
def test_eso_ramp_steady_state_matches_theory(gamma):
    # For x3' = delta constant, the linear error system settles at
    # x~1 = delta / gamma^3, x~2 = 3 delta / gamma^2, x~3 = 3 delta / gamma.
    d1 = np.array([2.0, -5.0])
    err = _simulate_eso(gamma=gamma, d0=np.zeros(2), d1=d1, T=1.0)
    n = 2
    np.testing.assert_allclose(err[:n], d1 / gamma**3, rtol=1e-6)
    np.testing.assert_allclose(err[n:2 * n], 3 * d1 / gamma**2, rtol=1e-6)
    np.testing.assert_allclose(err[2 * n:], 3 * d1 / gamma, rtol=1e-6)


def test_nonlinear_branch_errors_shrink_with_gamma():
    # eps small: the switching law is active; errors still settle and shrink as gamma grows
    d1 = np.array([2.0, -5.0])
    e_lo = _simulate_eso(gamma=40.0, d0=np.array([1.0, 1.0]), d1=d1, eps=1e-6, lam=0.7)
    e_hi = _simulate_eso(gamma=160.0, d0=np.array([1.0, 1.0]), d1=d1, eps=1e-6, lam=0.7)
    assert np.all(np.isfinite(e_lo)) and np.all(np.isfinite(e_hi))
    assert np.max(np.abs(e_hi[4:])) < np.max(np.abs(e_lo[4:]))
    assert np.max(np.abs(e_hi[4:])) < 0.5


def test_linear_eso_is_neso_without_switch():
    op = LinearESO(100.0).compile(3)
    assert np.all(np.isinf(op[3:6]))


@pytest.mark.parametrize("kw,name", [(dict(gamma=0.0), "gamma"), (dict(lam=1.0), "lam"),
                                     (dict(lam=0.0), "lam"), (dict(eps=-1.0), "eps"),
                                     (dict(gamma=[1.0, 2.0]), "gamma")])
def test_observer_validation_names_parameter(kw, name):
    with pytest.raises(ValueError, match=name):
        NESO(**kw).compile(3)
