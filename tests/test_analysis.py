"""The paper's analysis: settling-time lemma, Theorem 2's mechanism, the NESO's Lyapunov bound."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ftoc import Scenario, SimConfig, simulate
from ftoc.analysis import (
    comparison_solution,
    lyapunov_V2,
    neso_analysis,
    nominal_kappas,
    settling_time,
    theorem2_bound,
)
from ftoc.controllers import FBCST
from ftoc.funnel import Funnel
from ftoc.plant import Plant
from ftoc.reference import Reference
from ftoc.robots import Arm3


@pytest.mark.parametrize("a,b,p", [(2.0, 1.0, 0.7), (0.0, 3.0, 0.5), (10.0, 0.1, 0.9)])
def test_settling_time_matches_ode(a, b, p):
    V0 = 4.0
    T = settling_time(V0, a, b, p)

    def rhs(t, v):
        return [-a * max(v[0], 0.0) - b * max(v[0], 0.0) ** p]

    level = 1e-6

    def hit(t, v):
        return v[0] - level
    hit.terminal = True
    sol = solve_ivp(rhs, (0, 10 * T), [V0], events=hit, rtol=1e-11, atol=1e-14)
    # analytic time to reach `level`: W = V^(1-p) is affine-exponential in t
    w0, wl = V0 ** (1 - p), level ** (1 - p)
    t_level = ((w0 - wl) / (b * (1 - p)) if a == 0
               else math.log((w0 + b / a) / (wl + b / a)) / (a * (1 - p)))
    assert sol.t_events[0][0] == pytest.approx(t_level, rel=1e-6)
    assert t_level < T
    tt = np.linspace(0, T, 7)
    ref = solve_ivp(rhs, (0, T), [V0], t_eval=tt[:-1], rtol=1e-11, atol=1e-14).y[0]
    # the reference solver works to atol = 1e-14: compare tiny values absolutely
    np.testing.assert_allclose(comparison_solution(tt[:-1], V0, a, b, p), ref, rtol=1e-6,
                               atol=1e-12)
    assert comparison_solution([1.01 * T], V0, a, b, p)[0] == 0.0


def test_theorem2_residual_and_paper_formula():
    b = theorem2_bound(V0=2.0, kappa1=3.0, kappa2=1.5, beta=7 / 9, delta0=0.3, phi0=0.5)
    assert b.residual == pytest.approx(min(0.3 / 1.5, (0.3 / 0.75) ** (1 / (8 / 9))))
    assert b.T > 0 and math.isfinite(b.T_paper)
    # with no disturbance the residual set shrinks to zero
    assert theorem2_bound(2.0, 3.0, 1.5, 7 / 9, 0.0).residual == 0.0


def test_undisturbed_fbcst_stays_below_comparison_solution():
    """Theorem 2 without model error or disturbance: V2(t) <= W(t), the comparison solution."""
    arm = Arm3()
    sc = Scenario(robot=arm, plant=Plant(robot=arm), reference=Reference.paper(),
                  funnel=Funnel.paper(), controller=FBCST(),
                  q0=tuple(math.radians(x) for x in (0.0, 22.9, 28.6)),
                  sim=SimConfig(duration=3.0, dt=1e-4, log_every=5, rms_window=(0.0, None)))
    res = simulate(sc)
    V = lyapunov_V2(res, arm)
    lam = max(np.max(np.linalg.eigvalsh(arm.mass(q))) for q in res.signals["q"])
    c = sc.controller
    k1, k2 = nominal_kappas(np.array(c.K10), np.array(c.K11), c.K20, c.K21, c.beta, lam)
    p = 0.5 * (1 + c.beta)
    W = comparison_solution(res.signals["t"], V[0], k1, k2, p)
    T = settling_time(V[0], k1, k2, p)
    assert T < 3.0
    # RK4 cannot follow the non-Lipschitz e2^beta term below its chatter band, where one step
    # of -K21 e2^beta / M overshoots e2: |e2| ~ (dt K21 / lam_min(M))^(1 / (1 - beta))
    lam_min = min(np.min(np.linalg.eigvalsh(arm.mass(q))) for q in res.signals["q"])
    e_floor = (sc.sim.dt * c.K21 / lam_min) ** (1.0 / (1.0 - c.beta))
    V_floor = 0.5 * lam * 3 * e_floor**2
    assert np.all(V <= np.maximum(W * (1 + 1e-6), V_floor))
    after = res.signals["t"] > T
    assert 0 < np.max(V[after]) < V_floor < 1e-3 * V[0]
    # V2 is not below W at every logged time: it crosses W just before W reaches 0 (at
    # 0.189 s, T = 0.200 s), by about 5.7e-11, at the floor (docs/analysis.md)
    t = res.signals["t"]
    above = V > W
    assert 0.18 < t[above][0] < T
    assert 1e-11 < np.max((V - W)[t <= T]) < 1e-10


def test_neso_error_matrix_is_hurwitz_not_negative_definite():
    a = neso_analysis(1.0)
    assert a.hurwitz
    np.testing.assert_allclose(a.eigenvalues, -1.0, atol=1e-4)  # (s + 1)^3
    assert not a.negative_definite  # the paper calls A_n1 negative definite: it is not
    np.testing.assert_allclose(a.A.T @ a.P + a.P @ a.A, -2 * np.eye(3), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(a.P) > 0)


@pytest.mark.parametrize("gamma", [40.0, 160.0, 500.0])
def test_neso_bound_covers_exact_ramp_response(gamma):
    # exact steady state of the linear ESO for x3' = delta (tests/test_observers.py)
    delta = 3.0
    exact = np.array([delta / gamma**3, 3 * delta / gamma**2, 3 * delta / gamma])
    bounds = neso_analysis().error_bounds(gamma, L=0.0, delta_bar=delta)
    assert np.all(exact <= bounds)
    assert np.all(neso_analysis().error_bounds(2 * gamma, 0.0, delta) < bounds)


def test_neso_gamma_condition():
    a = neso_analysis()
    g = a.gamma_min(L=10.0)
    assert math.isinf(a.sigma_bound(0.99 * g, 10.0, 1.0))
    assert math.isfinite(a.sigma_bound(1.01 * g, 10.0, 1.0))
