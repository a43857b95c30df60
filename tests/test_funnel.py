"""The output-constraint transformation (eqs. 9-14, 24) against independent oracles."""

import math

import numpy as np
import pytest

from ftoc.funnel import ExponentialBound, Funnel, T_inv, T_map, transform, transform_error
from ftoc.reference import Reference

RNG = np.random.default_rng(7)


def test_T_inverse_roundtrip():
    for _ in range(200):
        eta = -RNG.uniform(0.05, 3.0)
        s = RNG.uniform(eta, 1.0)
        z = T_inv(s, eta)
        assert T_map(z, eta) == pytest.approx(s, abs=1e-13)
        z2 = RNG.normal(scale=4.0)
        s2 = T_map(z2, eta)
        # T^-1 amplifies the rounding of s by |dz/ds| = (1 - eta) / (2 (s - eta)(1 - s))
        cond = (1.0 - eta) / (2.0 * (s2 - eta) * (1.0 - s2))
        assert T_inv(s2, eta) == pytest.approx(z2, abs=8 * np.finfo(float).eps * cond + 1e-14)


def test_T_matches_paper_form_and_limits():
    # T(z, eta) = (e^z + eta e^-z) / (e^z + e^-z), eq. (9); limits of eq. (10)
    for z in np.linspace(-5, 5, 21):
        for eta in (-1.0, -0.3, -2.5):
            paper = (math.exp(z) + eta * math.exp(-z)) / (math.exp(z) + math.exp(-z))
            assert T_map(z, eta) == pytest.approx(paper, rel=1e-13, abs=1e-15)
    assert T_map(-50.0, -0.4) == pytest.approx(-0.4)
    assert T_map(50.0, -0.4) == pytest.approx(1.0)


def test_symmetric_bounds_reduce_to_atanh():
    eu = 0.3
    for s in np.linspace(-0.95, 0.95, 19):
        z, phi, psi0 = transform(s * eu, -eu, eu, 0.0, 0.0)
        assert z == pytest.approx(math.atanh(s), abs=1e-12)
        assert phi == pytest.approx(1.0 / (eu * (1.0 - s * s)), rel=1e-12)
        assert psi0 == 0.0


def _bounds_cases():
    sym_const = Funnel.exponential(ExponentialBound(0.2, 0.2, 0.0))
    sym_exp = Funnel.paper()
    asym_exp = Funnel.exponential(upper=ExponentialBound((0.5, 0.3), (0.02, 0.05), (0.7, 0.3)),
                                  lower=ExponentialBound((0.2, 0.6), (0.01, 0.03), (1.1, 0.2)))

    def user(t):  # asymmetric, oscillating user bounds with analytic derivatives
        t = np.asarray(t)[:, None]
        w = np.array([1.3, 2.1])
        eu = 0.3 + 0.1 * np.sin(w * t)
        el = -0.2 - 0.05 * np.cos(w * t)
        return (el, 0.05 * w * np.sin(w * t), 0.05 * w * w * np.cos(w * t),
                eu, 0.1 * w * np.cos(w * t), -0.1 * w * w * np.sin(w * t))

    return [("symmetric constant", sym_const), ("symmetric exponential", sym_exp),
            ("asymmetric exponential", asym_exp),
            ("user callable", Funnel.from_callable(user, 2))]


@pytest.mark.parametrize("label,funnel", _bounds_cases(), ids=lambda x: x if isinstance(x, str)
                         else "")
def test_phi_psi_against_finite_difference_along_trajectory(label, funnel):
    n = 2
    ref = Reference.sines(offset=[0.1, -0.2], amplitude=[[0.5], [0.3]], frequency_hz=0.4,
                          phase=[[0.0], [1.0]])
    h = 1e-6
    for t in np.linspace(0.2, 6.0, 25):
        ts = np.array([t - h, t, t + h])
        b = funnel.bounds(ts, n)  # (3, 6, n)
        r = ref.evaluate(ts)  # (3, 4, n)
        # a trajectory q(t) = xd(t) + e(t), e(t) kept inside by construction
        frac = 0.6 * np.sin(0.9 * ts[:, None] + np.array([0.3, 2.0]))  # in (-0.6, 0.6)
        fracd = 0.6 * 0.9 * np.cos(0.9 * t + np.array([0.3, 2.0]))
        mid = 0.5 * (b[:, 0] + b[:, 3])
        half = 0.5 * (b[:, 3] - b[:, 0])
        e = mid + frac * half
        q = r[:, 0] + e
        midd = 0.5 * (b[1, 1] + b[1, 4])
        halfd = 0.5 * (b[1, 4] - b[1, 1])
        qd = r[1, 1] + midd + fracd * half[1] + frac[1] * halfd
        z = np.array([transform_error(q[k] - r[k, 0], b[k, 0], b[k, 3], b[k, 1], b[k, 4])[0]
                      for k in range(3)])
        zdot_fd = (z[2] - z[0]) / (2 * h)
        _, phi, psi0 = transform_error(e[1], b[1, 0], b[1, 3], b[1, 1], b[1, 4])
        psi = psi0 - phi * r[1, 1]  # the paper's Psi of eq. (24): z' = Phi x2 + Psi
        np.testing.assert_allclose(phi * qd + psi, zdot_fd, rtol=1e-6, atol=1e-7)


def test_funnel_bound_derivatives_by_finite_difference():
    f = Funnel.exponential(upper=ExponentialBound((0.5, 0.3), (0.02, 0.05), (0.7, 0.3)),
                           lower=ExponentialBound((0.2, 0.6), (0.01, 0.03), (1.1, 0.2)))
    h = 1e-5
    for t in (0.0 + 2 * h, 0.7, 3.0):
        b = f.bounds([t - h, t, t + h], 2)
        for row in (0, 3):
            np.testing.assert_allclose(b[1, row + 1], (b[2, row] - b[0, row]) / (2 * h),
                                       rtol=1e-7)
            np.testing.assert_allclose(b[1, row + 2], (b[2, row + 1] - b[0, row + 1]) / (2 * h),
                                       rtol=1e-6)
        assert np.all(b[:, 0] < 0) and np.all(b[:, 3] > 0)


def test_asymmetric_bounds_against_the_formula_and_the_layout():
    """Every side and joint from its own (rho0, rho_inf, rate): rho(t) = (rho0 - rho_inf)
    exp(-rate t) + rho_inf, el = -rho_lower, eu = rho_upper; the vector is FUNNEL_PARAMS."""
    from ftoc.funnel import FUNNEL_PARAMS

    up = ((0.5, 0.3, 0.4), (0.02, 0.05, 0.01), (0.7, 0.3, 1.0))
    lo = ((0.2, 0.6, 0.3), (0.01, 0.03, 0.02), (1.1, 0.2, 0.5))
    f = Funnel.exponential(upper=ExponentialBound(*up), lower=ExponentialBound(*lo))
    kind, fp, _ = f.compile(3)
    got = FUNNEL_PARAMS.unpack(3, fp)
    for side, (r0, ri, lam) in (("lower", lo), ("upper", up)):
        np.testing.assert_array_equal(got[f"rho0_{side}"], r0)
        np.testing.assert_array_equal(got[f"rho_inf_{side}"], ri)
        np.testing.assert_array_equal(got[f"rate_{side}"], lam)
    t = np.array([0.0, 0.4, 2.5, 9.0])
    b = f.bounds(t, 3)
    for row, (r0, ri, lam), sgn in ((0, lo, -1.0), (3, up, 1.0)):
        r0, ri, lam = (np.asarray(x) for x in (r0, ri, lam))
        ex = (r0 - ri) * np.exp(-np.outer(t, lam))
        np.testing.assert_allclose(b[:, row], sgn * (ex + ri), rtol=1e-15)
        np.testing.assert_allclose(b[:, row + 1], -sgn * lam * ex, rtol=1e-15)
        np.testing.assert_allclose(b[:, row + 2], sgn * lam ** 2 * ex, rtol=1e-15)


def test_paper_funnel_values():
    b = Funnel.paper().bounds([0.0, 30.0], 3)
    np.testing.assert_allclose(b[0, 3], 0.805)
    np.testing.assert_allclose(b[0, 0], -0.805)
    np.testing.assert_allclose(b[1, 3], 0.8 * math.exp(-12.0) + 5e-3)


@pytest.mark.parametrize("kw,name", [
    (dict(rho0=0.0, rho_inf=0.1, rate=1.0), "rho0"),
    (dict(rho0=0.5, rho_inf=-0.1, rate=1.0), "rho_inf"),
    (dict(rho0=0.5, rho_inf=0.1, rate=-1.0), "rate"),
    (dict(rho0=float("nan"), rho_inf=0.1, rate=1.0), "rho0"),
])
def test_bad_bounds_name_the_parameter(kw, name):
    with pytest.raises(ValueError, match=name):
        Funnel.exponential(ExponentialBound(**kw)).compile(3)
