"""The corrected stability conditions of ftoc.analysis against closed forms and simulations.

* Theorem 1's condition with c = gamma L is gamma > lam_max(P) L (linear in gamma);
* the ultimate bound is sqrt(lam_max/lam_min) times the radius where V0 decreases;
* the printed variants of the reaching times (32), (48), (50);
* a NESO whose error dynamics violate the condition (and Routh-Hurwitz) diverges.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ftoc.analysis import (
    lipschitz_F_x2,
    neso_analysis,
    paper_reaching_times,
    settling_time,
    stability_conditions,
)
from ftoc.paper import reproduction_scenario
from ftoc.robots import Arm3

#: P of A_n1' P + P A_n1 = -2 I, solved by hand (docs/analysis.md)
P_EXACT = np.array([[2.0, -1.0, -2.0], [-1.0, 2.0, -1.0], [-2.0, -1.0, 8.0]])


def test_lyapunov_solution_and_corrected_gamma_condition():
    a = neso_analysis()
    np.testing.assert_allclose(a.P, P_EXACT, atol=1e-12)
    ev = np.linalg.eigvalsh(P_EXACT)
    assert a.lam_max_P == pytest.approx(ev[-1], rel=1e-12)
    assert a.lam_min_P == pytest.approx(ev[0], rel=1e-12)
    # linear in L: gamma > lam_max(P) L, the paper's sqrt(lam_max c) was with c = gamma L
    for L in (0.5, 3.0, 15.0):
        assert a.gamma_min(L) == pytest.approx(ev[-1] * L)
        g = a.gamma_min(L)
        c = g * L  # the paper's c at that bandwidth: gamma - c lam / gamma = 0 exactly
        assert g - c * a.lam_max_P / g == pytest.approx(0.0, abs=1e-9 * g)
    # (54)'s first condition gamma (1 - L/2) > lam L: impossible for L >= 2
    assert a.gamma_min_54(1.0) == pytest.approx(2 * ev[-1])
    assert math.isinf(a.gamma_min_54(2.0))


def test_ultimate_bound_is_the_level_set_around_the_decrease_ball():
    a = neso_analysis()
    gamma, L, d = 200.0, 3.0, 5.0
    r = a.decrease_radius(gamma, L, d)
    assert r == pytest.approx(d * a.lam_max_P / (gamma**2 * (gamma - a.lam_max_P * L)))
    # the paper's form delta lam / (gamma (gamma^2 - c lam)) with c = gamma L is the same
    assert r == pytest.approx(d * a.lam_max_P / (gamma * (gamma**2 - gamma * L
                                                         * a.lam_max_P)))
    assert a.sigma_bound(gamma, L, d) == pytest.approx(
        math.sqrt(a.lam_max_P / a.lam_min_P) * r)
    # the level set V0 = lam_max r^2 / 2 reaches out to sqrt(lam_max / lam_min) r, along the
    # eigenvector of lam_min: the radius alone is not a bound on where sigma ends
    w, vec = np.linalg.eigh(a.P)
    s = vec[:, 0] * math.sqrt(a.lam_max_P / w[0]) * r
    assert 0.5 * s @ a.P @ s == pytest.approx(0.5 * a.lam_max_P * r * r)
    assert np.linalg.norm(s) == pytest.approx(a.sigma_bound(gamma, L, d))


def test_printed_reaching_time_variants():
    V0, k1, k2, beta, phi = 160.0, 30.0, 55.6, 7 / 9, 0.5
    t = paper_reaching_times(V0, k1, k2, beta, phi)
    vp, vm = V0 ** ((1 + beta) / 2), V0 ** ((1 - beta) / 2)
    assert t["(48)"] == pytest.approx(2 / (phi * (1 - beta)) * math.log((phi * k1 * vp + k2) / k2))
    assert t["(50)"] == pytest.approx(2 / (k1 * (1 - beta))
                                      * math.log((k1 * vp + phi * k2) / (phi * k2)))
    t32b = 2 / (k1 * (1 - beta)) * math.log((k1 * V0 ** (1 - beta) + phi * k2) / (phi * k2))
    assert t["(32)"] == pytest.approx(max(t["(48)"], t32b))
    assert t["(48) corrected"] == pytest.approx(
        2 / (phi * k1 * (1 - beta)) * math.log((phi * k1 * vm + k2) / k2))
    assert t["(48) corrected"] == pytest.approx(settling_time(V0, phi * k1, k2, (1 + beta) / 2))
    assert t["(50) corrected"] == pytest.approx(
        2 / (k1 * (1 - beta)) * math.log((k1 * vm + phi * k2) / (phi * k2)))
    assert t["(48)"] == pytest.approx(58.0, rel=0.02)  # docs/analysis.md: 58 s vs 0.32 s
    assert max(t["(48) corrected"], t["(50) corrected"]) == pytest.approx(0.32, rel=0.05)


def _eso_error(gamma: float, L: float, T: float, delta: float = 0.0):
    """The NESO error (19) on its linear branch for x2' = F(x2) = L x2 (so phi~ = L x~2
    exactly), x3' = delta: solved by scipy."""

    def rhs(t, x):
        e1, e2, e3 = x
        return [e2 - 3 * gamma * e1, L * e2 + e3 - 3 * gamma**2 * e1, delta - gamma**3 * e1]

    return solve_ivp(rhs, (0, T), [1e-3, 0.0, 0.0], rtol=1e-10, atol=1e-14,
                     dense_output=True)


def test_observer_violating_the_condition_diverges():
    gamma = 100.0
    a = neso_analysis()
    # Routh-Hurwitz of s^3 + (3g - L) s^2 + 3g (g - L) s + g^3: stable iff
    # 3 (3 - x)(1 - x) > 1 with x = L / g, i.e. x < 2 - 2/sqrt(3) = 0.845
    x_crit = 2 - 2 / math.sqrt(3)
    for x, grows in ((0.05, False), (0.5, False), (0.95, True)):
        L = x * gamma
        ev = np.linalg.eigvals(np.array([[-3 * gamma, 1, 0], [-3 * gamma**2, L, 1],
                                         [-gamma**3, 0, 0]]))
        assert (np.max(ev.real) > 0) == grows == (x > x_crit)
        sol = _eso_error(gamma, L, 1.0)
        final = np.abs(sol.y[:, -1]).max()
        assert (final > 1.0) if grows else (final < 1e-8)
        assert (gamma > a.gamma_min(L)) == (x < 1 / a.lam_max_P)
    # sufficient, not necessary: x = 0.5 breaks gamma > lam_max(P) L and is stable


def test_ultimate_bound_holds_on_the_simulated_observer():
    gamma, L, delta = 200.0, 10.0, 50.0  # gamma > lam_max(P) L = 86.7
    a = neso_analysis()
    sol = _eso_error(gamma, L, 0.5, delta=delta)
    x = sol.y[:, -1]
    sigma = np.array([x[0], x[1] / gamma, x[2] / gamma**2])
    # |phi~| = L |x~2| and |D| = delta: the bound of (38) with c = gamma L
    assert np.linalg.norm(sigma) <= a.sigma_bound(gamma, L, delta)
    assert np.linalg.norm(sigma) > 0.05 * a.sigma_bound(gamma, L, delta)  # not vacuous


def test_lipschitz_of_F_on_the_arm():
    arm = Arm3()
    rng = np.random.default_rng(3)
    q = rng.uniform(-1.0, 1.0, (5, 3))
    qd = rng.uniform(-2.0, 2.0, (5, 3))
    L = lipschitz_F_x2(arm, q, qd)
    # C(q, v) v is quadratic in v: L scales linearly with the velocity range, and is 0 at rest
    assert lipschitz_F_x2(arm, q, 2 * qd) == pytest.approx(2 * L, rel=1e-6)
    assert lipschitz_F_x2(arm, q, 0 * qd) == pytest.approx(0.0, abs=1e-6)

    def F(qk, v):
        return -np.linalg.solve(arm.mass(qk), arm.coriolis(qk, v) @ v + arm.gravity(qk))

    # difference quotients of F never exceed L near the points (first order in the step)
    for qk, vk in zip(q, qd, strict=True):
        for _ in range(20):
            d = rng.normal(size=3) * 1e-4
            ratio = np.linalg.norm(F(qk, vk + d) - F(qk, vk)) / np.linalg.norm(d)
            assert ratio <= L * (1 + 1e-3)


def test_conditions_of_the_paper_design():
    sc = reproduction_scenario("Proposed")
    c = stability_conditions(sc)
    a = neso_analysis()
    L = c["L"]["value"]
    assert L > 2  # so (54)'s first condition cannot hold for any gamma on this arm
    assert c["theorem1"]["value"] == pytest.approx(500.0 / (a.lam_max_P * L))
    assert c["eq54a"]["holds"] is False
    assert c["eq54b"]["value"] < 0
    assert c["kappa1"]["value"] == pytest.approx(30.0)
    assert "sampled_neso" not in c
    sampled = sc.with_(sim=sc.sim.__class__(**{**sc.sim.__dict__, "timing": "sampled",
                                                "sample_period": 1e-3}))
    e = stability_conditions(sampled)["sampled_neso"]
    assert e["value"] == pytest.approx(0.5) and e["holds"]


def test_sampled_neso_condition_follows_the_discretisation():
    from dataclasses import replace

    sc = reproduction_scenario("Proposed")
    sc = sc.with_(sim=replace(sc.sim, timing="sampled", sample_period=2e-3))
    obs = sc.controller.observer
    for disc, rate, holds in (("euler", 1, True), ("euler", 1, False), ("rk4", 2, True),
                              ("zoh", 1, True)):
        gamma = 500.0 if holds else 1200.0  # gamma Ts = 1 or 2.4
        ctrl = replace(sc.controller, observer=replace(obs, gamma=gamma,
                                                       discretisation=disc, rate=rate))
        e = stability_conditions(sc.with_(controller=ctrl))["sampled_neso"]
        assert e["value"] == pytest.approx(gamma * 2e-3 / rate)
        assert e["holds"] is holds
