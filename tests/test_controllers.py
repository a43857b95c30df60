"""Control laws: alpha1' against central differences, identities between the laws."""

import numpy as np
import pytest

from ftoc.controllers import BC, FBCST, Proposed
from ftoc.controllers.bc import CTRL_BC
from ftoc.controllers.dispatch import control_eval
from ftoc.controllers.fbcst import CTRL_FBCST, virtual_control
from ftoc.controllers.proposed import CTRL_PROPOSED
from ftoc.funnel import ExponentialBound, Funnel
from ftoc.observers import NESO
from ftoc.reference import Reference
from ftoc.robots import Arm3

N = 3
REF = Reference.sines(offset=[0.2, 0.5, 0.8], amplitude=[[0.6], [0.3], [0.4]],
                      frequency_hz=[0.5, 0.7, 0.3], phase=[[0.0], [0.5], [1.5]])
FUNNELS = {
    "paper": Funnel.paper(),
    "asymmetric": Funnel.exponential(
        upper=ExponentialBound((0.5, 0.3, 0.4), (0.02, 0.05, 0.01), (0.7, 0.3, 1.0)),
        lower=ExponentialBound((0.2, 0.6, 0.3), (0.01, 0.03, 0.02), (1.1, 0.2, 0.5))),
}


def _traj(t, funnel=FUNNELS["paper"]):
    """x1(t) with z away from 0, inside ``funnel``'s bounds, and its exact derivative."""
    r = REF.evaluate([t])[0]
    b = funnel.bounds([t], N)[0]
    w = np.array([1.1, 0.8, 1.7])
    frac = 0.4 + 0.3 * np.sin(w * t + 0.4)  # in [0.1, 0.7]: z stays away from 0
    fracd = 0.3 * w * np.cos(w * t + 0.4)
    mid, half = 0.5 * (b[0] + b[3]), 0.5 * (b[3] - b[0])
    midd, halfd = 0.5 * (b[1] + b[4]), 0.5 * (b[4] - b[1])
    e = mid + frac * half
    ed = midd + fracd * half + frac * halfd
    return r[0] + e, r[1] + ed


def _alpha(cp, t, x1, v, funnel):
    ref = REF.evaluate([t])[0]
    bnd = funnel.bounds([t], N)[0]
    mem = np.zeros((2, N + 1))
    mem[0, 0] = -np.inf
    z, phi, al, ald = (np.empty(N) for _ in range(4))
    gflag = np.zeros(N, dtype=np.bool_)
    virtual_control(cp, t, x1, v, ref, bnd, mem, z, phi, al, ald, gflag)
    assert not gflag.any()
    return al, ald, z


@pytest.mark.parametrize("fname", list(FUNNELS))
def test_alpha1_dot_matches_central_difference(fname):
    funnel = FUNNELS[fname]
    cp = FBCST().compile(N)
    h = 1e-6
    for t in np.linspace(0.3, 8.0, 12):
        x1, v = _traj(t, funnel)
        _, ald, z = _alpha(cp, t, x1, v, funnel)
        assert np.all(np.abs(z) > 1e-2)  # away from the regularised singularity
        a_p = _alpha(cp, t + h, *_traj(t + h, funnel), funnel)[0]
        a_m = _alpha(cp, t - h, *_traj(t - h, funnel), funnel)[0]
        fd = (a_p - a_m) / (2 * h)
        np.testing.assert_allclose(ald, fd, rtol=2e-6, atol=1e-6 * np.max(np.abs(fd)))


def test_bc_alpha1_dot_is_exact():
    # u of BC is affine in alpha1'; check alpha1' = d/dt (xd' - K1 (x1 - xd)) numerically
    bc = BC()
    cp = bc.compile(N)
    arm = Arm3()
    h = 1e-6
    t = 1.3
    x1, v = _traj(t)

    def alpha(t):
        x, _ = _traj(t)
        r = REF.evaluate([t])[0]
        return r[1] - np.asarray(bc.K1) * (x - r[0])

    fd = (alpha(t + h) - alpha(t - h)) / (2 * h)
    out = _eval(CTRL_BC, cp, t, x1, v, np.zeros(3 * N), arm, FUNNELS["paper"])
    np.testing.assert_allclose(out["alphad"], fd, rtol=1e-7, atol=1e-8)
    M, C, G = arm.dynamics(x1, v)
    r = REF.evaluate([t])[0]
    alpha_t = alpha(t)
    u_ref = -75.0 * (v - alpha_t) - (x1 - r[0]) + C @ alpha_t + G + M @ fd
    np.testing.assert_allclose(out["u"], u_ref, rtol=1e-6)


def _eval(ck, cp, t, y, qd, xh, arm, funnel):
    ref = REF.evaluate([t])[0]
    bnd = funnel.bounds([t], N)[0]
    mem = np.zeros((2, N + 1))
    mem[0, 0] = -np.inf
    bufs = {k: np.empty((N, N)) for k in ("M0", "C0")}
    G0, v, z, phi, al, ald, u = (np.empty(N) for _ in range(7))
    gflag = np.zeros(N, dtype=np.bool_)
    control_eval(ck, cp, t, y, qd, xh, mem, ref, bnd, arm.kind, arm.iparams, arm.fparams,
                 bufs["M0"], bufs["C0"], G0, v, z, phi, al, ald, gflag, u)
    return {"u": u.copy(), "alpha": al.copy(), "alphad": ald.copy(), "z": z.copy(),
            "phi": phi.copy()}


def test_fbcst_law_matches_equation_30():
    arm = Arm3()
    fb = FBCST()
    t = 2.1
    x1, v = _traj(t)
    out = _eval(CTRL_FBCST, fb.compile(N), t, x1, v, np.zeros(3 * N), arm, FUNNELS["paper"])
    M, C, G = arm.dynamics(x1, v)
    e2 = v - out["alpha"]
    b = 7.0 / 9.0
    u = (-out["phi"] * out["z"] - 15.0 * e2 - 60.0 * np.sign(e2) * np.abs(e2) ** b
         + C @ out["alpha"] + G + M @ out["alphad"])
    np.testing.assert_allclose(out["u"], u, rtol=1e-10)


def test_proposed_with_exact_estimates_equals_fbcst_minus_m0_x3():
    arm = Arm3()
    t = 2.1
    x1, v = _traj(t, FUNNELS["asymmetric"])
    x3 = np.array([0.7, -1.2, 2.0])
    xh = np.concatenate([x1, v, x3])
    fb = _eval(CTRL_FBCST, FBCST().compile(N), t, x1, v, xh, arm, FUNNELS["asymmetric"])
    pr = _eval(CTRL_PROPOSED, Proposed(observer=NESO(gamma=300.0)).compile(N), t, x1,
               np.full(N, 99.0), xh, arm, FUNNELS["asymmetric"])  # measured velocity unused
    np.testing.assert_allclose(pr["u"], fb["u"] - arm.mass(x1) @ x3, rtol=1e-12)


def test_regularisation_only_acts_near_zero():
    cp_a = FBCST(z_reg=1e-9).compile(N)
    cp_b = FBCST(z_reg=1e-3).compile(N)
    t = 0.9
    x1, v = _traj(t)
    a = _alpha(cp_a, t, x1, v, FUNNELS["paper"])
    b = _alpha(cp_b, t, x1, v, FUNNELS["paper"])
    assert np.all(np.abs(a[2]) > 1e-3)
    np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize("kw,name", [
    (dict(K10=0.0), "K10"), (dict(K21=-1.0), "K21"), (dict(beta=1.0), "beta"),
    (dict(beta=0.0), "beta"), (dict(z_reg=0.0), "z_reg"), (dict(guard=0.6), "guard"),
    (dict(alpha_dot="forward"), "alpha_dot"), (dict(K11=[1.0, 2.0]), "K11"),
    (dict(K20=[[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "K20"),
])
def test_fbcst_validation_names_parameter(kw, name):
    with pytest.raises(ValueError, match=name):
        FBCST(**kw).compile(N)


def test_gains_accept_scalar_vector_and_diagonal_matrix():
    a = FBCST(K20=15.0).compile(N)
    b = FBCST(K20=[15.0, 15.0, 15.0]).compile(N)
    c = FBCST(K20=np.diag([15.0, 15.0, 15.0])).compile(N)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
