"""The low-complexity prescribed-performance controller (Bechlioulis and Rovithakis, 2014).

Its law against a hand-written numpy evaluation, its behaviour under the constraints of
Section IV, its scenario-file form and its named errors.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftoc import PPC, SimConfig, simulate
from ftoc.controllers.dispatch import control_eval
from ftoc.controllers.ppc import CTRL_PPC
from ftoc.funnel import ExponentialBound, Funnel
from ftoc.paper import reproduction_scenario
from ftoc.reference import Reference
from ftoc.robots import Arm3
from ftoc.scenario import scenario_from_dict

N = 3
REF = Reference.sines(offset=[0.2, 0.5, 0.8], amplitude=[[0.6], [0.3], [0.4]],
                      frequency_hz=[0.5, 0.7, 0.3], phase=[[0.0], [0.5], [1.5]])
ASYM = Funnel.exponential(
    upper=ExponentialBound((0.5, 0.3, 0.4), (0.02, 0.05, 0.01), (0.7, 0.3, 1.0)),
    lower=ExponentialBound((0.2, 0.6, 0.3), (0.01, 0.03, 0.02), (1.1, 0.2, 0.5)))


def _numpy_ppc(c: PPC, t, y, v, funnel):
    """The 2014 law written out in numpy, from the paper's definitions."""
    r = REF.evaluate([t])[0][0]
    b = funnel.bounds([t], N)[0]
    el, eu = b[0], b[3]
    e = y - r
    xi1 = (2 * e - (eu + el)) / (eu - el)
    alpha = -np.asarray(c.k1) * np.log((1 + xi1) / (1 - xi1))
    rho2 = ((np.asarray(c.rho2_0) - np.asarray(c.rho2_inf)) * np.exp(-np.asarray(c.l2) * t)
            + np.asarray(c.rho2_inf))
    xi2 = (v - alpha) / rho2
    return -np.asarray(c.k2) * np.log((1 + xi2) / (1 - xi2)), alpha, xi1, xi2


def _kernel_ppc(c: PPC, t, y, v, funnel):
    arm = Arm3()
    ref = REF.evaluate([t])[0]
    bnd = funnel.bounds([t], N)[0]
    mem = np.zeros((2, N + 1))
    M0, C0 = np.empty((N, N)), np.empty((N, N))
    G0, vb, z, phi, al, ald, u = (np.empty(N) for _ in range(7))
    gflag = np.zeros(N, dtype=np.bool_)
    g = control_eval(CTRL_PPC, c.compile(N), t, y, v, np.zeros(3 * N), mem, ref, bnd,
                     arm.kind, arm.iparams, arm.fparams, M0, C0, G0, vb, z, phi, al, ald,
                     gflag, u)
    return u.copy(), al.copy(), z.copy(), int(g), gflag.copy()


@pytest.mark.parametrize("funnel", [Funnel.paper(), ASYM], ids=["paper", "asymmetric"])
def test_law_matches_numpy_evaluation(funnel):
    rng = np.random.default_rng(7)
    c = PPC(k1=(4.0, 6.0, 3.0), k2=(80.0, 120.0, 60.0), rho2_0=(15.0, 25.0, 10.0),
            rho2_inf=(1.0, 3.0, 0.5), l2=(0.8, 1.5, 0.3))
    checked = 0
    for _ in range(200):
        t = rng.uniform(0.0, 10.0)
        r = REF.evaluate([t])[0][0]
        b = funnel.bounds([t], N)[0]
        y = r + b[0] + rng.uniform(0.05, 0.95, N) * (b[3] - b[0])  # strictly inside
        with np.errstate(invalid="ignore"):  # only alpha is used from this call
            _, a0, _, xi2_0 = _numpy_ppc(c, t, y, np.zeros(N), funnel)
        rho2 = -a0 / xi2_0  # xi2 = (v - alpha) / rho2 at v = 0
        v = a0 + rho2 * rng.uniform(-0.95, 0.95, N)  # inside the velocity funnel
        u_np, a_np, xi1, xi2 = _numpy_ppc(c, t, y, v, funnel)
        u, al, z, guarded, _ = _kernel_ppc(c, t, y, v, funnel)
        np.testing.assert_allclose(al, a_np, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(u, u_np, rtol=1e-11, atol=1e-9)
        np.testing.assert_allclose(z, np.log((1 + xi1) / (1 - xi1)), rtol=1e-12, atol=1e-13)
        assert guarded == 0
        checked += 1
    assert checked == 200


def test_guard_keeps_the_logarithm_finite_and_is_counted():
    c = PPC()
    t = 1.0
    r = REF.evaluate([t])[0][0]
    b = Funnel.paper().bounds([t], N)[0]
    y = r + np.array([b[3, 0] * 1.5, 0.0, b[0, 2] * 2.0])  # joints 1 and 3 outside
    u, al, z, guarded, flags = _kernel_ppc(c, t, y, np.zeros(N), Funnel.paper())
    assert guarded == 2 and flags.tolist() == [True, False, True]
    lim = 1 - c.guard
    assert z[0] == pytest.approx(math.log((1 + lim) / (1 - lim)))
    assert np.all(np.isfinite(u))


def test_section_iv_stays_inside_the_bounds():
    """Section IV (payload, friction, 80 % efficiency, 100 N force from 15 s, noise): the
    model-free PPC keeps every joint strictly inside the paper's bounds for the whole run,
    with no guarded evaluation and its command far below the saturation."""
    sc = reproduction_scenario("BC").with_(controller=PPC())
    res = simulate(sc)
    m = res.metrics
    assert m["status"] == "ok"
    assert m["violation_time"] == [0.0, 0.0, 0.0]
    assert max(m["max_error_over_bound"]) < 0.8
    assert m["guarded_evaluations"] == 0
    assert max(m["peak_u"]) < 2000.0
    e, el, eu = (res.signals[k] for k in ("e", "el", "eu"))
    assert np.all((e > el) & (e < eu))


def test_scenario_file_round_trip_and_named_errors():
    sc = reproduction_scenario("BC", sim=SimConfig(duration=0.01, rms_window=(0.0, None))).with_(
        controller=PPC(k1=3.0, rho2_0=[10.0, 12.0, 14.0]))
    d = sc.to_dict()
    assert d["controller"]["type"] == "ppc"
    assert scenario_from_dict(d).to_dict() == d
    bad = {**d, "controller": {**d["controller"], "rho2_inf": 50.0}}
    with pytest.raises(ValueError, match="controller.rho2_inf must be <= controller.rho2_0"):
        scenario_from_dict(bad)
    bad = {**d, "controller": {**d["controller"], "k1": -1.0}}
    with pytest.raises(ValueError, match="controller.k1 must be > 0"):
        scenario_from_dict(bad)
    bad = {**d, "controller": {**d["controller"], "K10": 1.0}}
    with pytest.raises(ValueError, match="K10"):
        scenario_from_dict(bad)


def test_initial_velocity_error_must_lie_inside_rho2():
    """|x2(0) - alpha(0)| < rho2_0 on every joint (the 2014 paper's condition on rho2(0)):
    checked with the scenario, the key named; alpha(0) from the numpy evaluation."""
    from ftoc.errors import ScenarioError
    from ftoc.scenario import check_scenario

    base = reproduction_scenario("BC")
    sc = base.with_(controller=PPC(), funnel=ASYM, reference=REF,
                    q0=tuple(REF.evaluate([0.0])[0][0] + np.array([0.1, -0.2, 0.1])),
                    qd0=(0.3, 0.0, -0.2))
    check_scenario(sc)  # the defaults: rho2_0 = 20 rad/s
    _, alpha, _, _ = _numpy_ppc(sc.controller, 0.0, np.array(sc.q0), np.array(sc.qd0), ASYM)
    dv = np.abs(np.array(sc.qd0) - alpha)
    assert np.all(dv > 0.5)
    just_in = tuple(dv * 1.001)
    check_scenario(sc.with_(controller=PPC(rho2_0=just_in, rho2_inf=0.1)))
    j = int(np.argmax(dv))
    short = tuple(dv * np.where(np.arange(N) == j, 0.999, 1.5))
    with pytest.raises(ScenarioError, match=rf"joint {j + 1} has {dv[j]:.6g} rad/s") as err:
        check_scenario(sc.with_(controller=PPC(rho2_0=short, rho2_inf=0.1)))
    assert err.value.key == "controller.rho2_0"
    # the library's entry point refuses it too, before any computation
    from ftoc.loop import prepare

    with pytest.raises(ValueError, match=r"controller\.rho2_0 must exceed .* joint "
                                         rf"{j + 1} has"):
        prepare(sc.with_(controller=PPC(rho2_0=short, rho2_inf=0.1)))
    # the other laws have no such condition
    check_scenario(sc.with_(controller=reproduction_scenario("FBCST").controller))


def test_reproduce_table_marks_ppc_as_not_in_the_paper():
    from ftoc.reproduce import format_table, table1

    sim = SimConfig(duration=0.2, rms_window=(0.0, None))
    rows = table1({"BC": simulate(reproduction_scenario("BC", sim=sim)),
                   "PPC": simulate(reproduction_scenario("BC", sim=sim).with_(controller=PPC()))})
    assert rows["BC"]["in_paper"] and not rows["PPC"]["in_paper"]
    assert all(math.isnan(x) for x in rows["PPC"]["paper"])
    text = format_table(rows)
    assert "PPC *" in text and "* not in the paper" in text and "BC *" not in text
