"""Actuator models (ftoc.actuators) against their equations written here in plain numpy.

Each model's equations are re-implemented in this file (not calling the kernel): the
kernel's right-hand side must agree with them pointwise, its step response (RK4 on the
kernel, and the kernel as the right-hand side of solve_ivp) with an independent solve_ivp
integration of the numpy equations, and its steady state with the static map solved here
(scipy.optimize for the hydraulic actuator).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from ftoc.actuators import (
    ACT_HYDRAULIC,
    HYD_PARAMS,
    HYD_STATE,
    ForceLoop,
    HydraulicActuator,
    HydraulicJoint,
    IdealActuator,
    LagActuator,
    ServoValve,
    actuator_derivative,
    actuator_limit,
    command_volts,
)
from ftoc.errors import ScenarioError

N = 3


# --- the equations, in plain numpy --------------------------------------------------------
def lag_rhs(x, v, T, vmax, ktv, d, gp, gn):
    vc = np.clip(v, -vmax, vmax)
    tau = np.where(x > d, ktv * gp * (x - d), np.where(x < -d, ktv * gn * (x + d), 0.0))
    return (vc - x) / T, tau


def lag_static(v, vmax, ktv, d, gp, gn):
    return lag_rhs(np.clip(v, -vmax, vmax), v, 1.0, vmax, ktv, d, gp, gn)[1]


class Hyd:
    """The bench's hydraulic equations with the parameters written out again (docs table).

    ``lap`` is the valves' underlap, ``prv`` / ``override`` the relief valves' cracking
    pressure and override (rated flow at prv + override), ``ci`` the internal leakage;
    ``force`` = (kf, kffp, kffn, resolution) closes the inner torque loop (its gains are
    inputs here: the rule that chooses them is tested against :meth:`linear`).
    """

    ps, pt, beta, ptr, pcav = 70e5, 0.0, 7.0e8, 1.0e5, -0.95e5
    qn, dpn, fv, zeta, vr = 4.0e-3 / 60, 70e5, 80.0, 0.7, 10.0
    D, rng, vd = 7.0e-6, math.pi, 1.6e-5
    A1, A2 = math.pi / 4 * 0.02 ** 2, math.pi / 4 * (0.02 ** 2 - 0.01 ** 2)
    L, r = 0.10, 0.025
    qmid = np.radians([0.0, 30.0, 40.0])
    ce = np.full(3, 1e-15)

    def __init__(self, lap=0.0, prv=None, override=3.5e5, ci=(1e-13, 1e-13, 1e-14),
                 force=None):
        self.a1 = np.array([self.D, self.D, self.A1])
        self.a2 = np.array([self.D, self.D, self.A2])
        self.lev = np.array([1.0, 1.0, self.r])
        self.v1m = self.vd + np.array([self.D * self.rng / 2] * 2 + [self.A1 * self.L / 2])
        self.v2m = self.vd + np.array([self.D * self.rng / 2] * 2 + [self.A2 * self.L / 2])
        self.kq = self.qn / math.sqrt(self.dpn / 2)
        self.wv = 2 * math.pi * self.fv
        self.lap = lap
        self.prv = self.ps if prv is None else prv
        self.krv = self.qn / override
        self.ci = np.asarray(ci, dtype=float)
        self.force = force

    def null(self):
        """Zero torque, a1 P1 = a2 P2, and P2 - P_t = alpha^2 (P_s - P1) (docs)."""
        al = self.a2 / self.a1
        p1 = (al ** 2 * self.ps + self.pt) / (1 / al + al ** 2)
        return p1, p1 / al

    def x0(self):
        p1, p2 = self.null()
        return np.concatenate([np.zeros(6), p1, p2])

    def S(self, dp):
        return dp / (dp * dp + self.ptr ** 2) ** 0.25

    def flows(self, xv, p1, p2):
        x = np.clip(xv, -1, 1)
        w_pa = np.maximum(self.lap + x, 0.0)  # = w_BT
        w_at = np.maximum(self.lap - x, 0.0)  # = w_PB
        q1 = self.kq * (w_pa * self.S(self.ps - p1) - w_at * self.S(p1 - self.pt))
        q2 = self.kq * (w_at * self.S(self.ps - p2) - w_pa * self.S(p2 - self.pt))
        return q1, q2

    def pdot(self, xv, p1s, p2s, q, qd, floor=True):
        pc = self.pcav if floor else -np.inf
        p1, p2 = np.maximum(p1s, pc), np.maximum(p2s, pc)
        s, sd = self.lev * (q - self.qmid), self.lev * qd
        v1 = np.maximum(self.v1m + self.a1 * s, self.vd)
        v2 = np.maximum(self.v2m - self.a2 * s, self.vd)
        q1, q2 = self.flows(xv, p1, p2)
        li = self.ci * (p1 - p2)
        r1 = self.krv * np.maximum(p1 - self.prv, 0.0)
        r2 = self.krv * np.maximum(p2 - self.prv, 0.0)
        dp1 = self.beta / v1 * (q1 - self.a1 * sd - li - self.ce * (p1 - self.pt) - r1)
        dp2 = self.beta / v2 * (q2 + self.a2 * sd + li - self.ce * (p2 - self.pt) - r2)
        dp1 = np.where((p1s <= pc) & (dp1 < 0), 0.0, dp1)
        dp2 = np.where((p2s <= pc) & (dp2 < 0), 0.0, dp2)
        return dp1, dp2

    def valve_volts(self, x, u, qd):
        """The valve's command: u (V) itself, or the inner loop's on the torque u (N.m)."""
        if self.force is None:
            return np.clip(u, -self.vr, self.vr)
        kf, kffp, kffn, res = self.force
        p1, p2 = (np.maximum(x[6:9], self.pcav), np.maximum(x[9:], self.pcav))
        if res > 0:
            p1, p2 = res * np.floor(p1 / res + 0.5), res * np.floor(p2 / res + 0.5)
        tm = self.lev * (self.a1 * p1 - self.a2 * p2)
        v = kf * (u - tm) + np.where(qd >= 0, kffp, kffn) * qd
        return np.clip(v, -self.vr, self.vr)

    def rhs(self, x, u, q, qd):
        xv, vv, p1, p2 = x[:3], x[3:6], x[6:9], x[9:]
        cmd = self.valve_volts(x, u, qd) / self.vr
        dvv = self.wv ** 2 * (cmd - xv) - 2 * self.zeta * self.wv * vv
        dp1, dp2 = self.pdot(xv, p1, p2, q, qd)
        tau = self.lev * (self.a1 * np.maximum(p1, self.pcav)
                          - self.a2 * np.maximum(p2, self.pcav))
        return np.concatenate([vv, dvv, dp1, dp2]), tau

    def static(self, v, q, qd):
        """Steady torque for a constant command at (q, qd) held: spool at v / v_rated,
        P1' = P2' = 0 solved per joint."""
        xv = np.clip(v, -self.vr, self.vr) / self.vr
        out = np.empty(3)
        for i in range(3):
            def f(p, i=i):  # unknowns P / P_s, residuals: the net flows over k_q sqrt(P_s)
                a, b = self.pdot(xv, np.full(3, p[0] * self.ps), np.full(3, p[1] * self.ps),
                                 q, qd, floor=False)
                return np.array([a[i], b[i]]) / self.beta * self.vd / (self.kq
                                                                       * math.sqrt(self.ps))
            guess = [0.9, 0.1] if xv[i] >= 0 else [0.1, 0.9]
            sol = fsolve(f, guess, xtol=1e-13)
            assert np.max(np.abs(f(sol))) < 1e-12, f(sol)
            sol = sol * self.ps
            assert np.all(sol > self.pcav)  # the floor is inactive at this steady state
            out[i] = self.lev[i] * (self.a1[i] * sol[0] - self.a2[i] * sol[1])
        return out

    def linear(self, i, side=1.0, h=1e-7):
        """(A, B, C) of joint i blocked at mid-travel, at the null, by central differences
        of these equations (the spool's column one-sided, on ``side``): states (x_v, x_v',
        P1, P2), input the valve's volts, output the torque."""
        assert self.force is None
        x0 = self.x0()
        q, qd = self.qmid.copy(), np.zeros(3)
        idx = [i, 3 + i, 6 + i, 9 + i]

        def f(xs, u):
            x = x0.copy()
            x[idx] = xs
            return self.rhs(x, np.full(3, u), q, qd)[0][idx]

        xs0 = x0[idx]
        A = np.zeros((4, 4))
        for j, step in enumerate((h, 1.0, 1.0, 1.0)):
            e = np.zeros(4)
            if j == 0:  # one-sided in the spool: the flow gain has a kink at x_v = 0
                e[0] = side * 1e-9
                A[:, 0] = (f(xs0 + e, 0.0) - f(xs0, 0.0)) / e[0]
            else:
                e[j] = step
                A[:, j] = (f(xs0 + e, 0.0) - f(xs0 - e, 0.0)) / (2 * step)
        B = (f(xs0, 1e-3) - f(xs0, -1e-3)) / 2e-3
        C = np.array([0.0, 0.0, self.lev[i] * self.a1[i], -self.lev[i] * self.a2[i]])
        self.drift = f(xs0, 0.0)  # the null is not quite at rest: the leakage's drift
        return A, B, C


def kernel_rhs(kind, ap, x, v, q, qd):
    """The kernel's derivative and torque (and the valve's volts it wrote back)."""
    dx = np.zeros_like(x)
    tau = np.empty(N)
    volts = np.array(v, dtype=float)  # the inner force loop writes the valve's command here
    actuator_derivative(kind, ap, np.ascontiguousarray(x), volts, q, qd, dx, tau)
    return dx, tau, volts


def rk4(kind, ap, x0, v, motion, T, dt, every=None):
    """RK4 on the kernel with the state's hard limits after each step (as the engines do);
    ``v`` a command or a function of t; with ``every``, also the states every that many
    steps."""
    x = np.array(x0, float)
    cmd = v if callable(v) else (lambda t: v)
    xs = [x.copy()]
    for k in range(int(round(T / dt))):
        t = k * dt
        u = cmd(t)

        def f(tt, xx, u=u):
            q, qd = motion(tt)
            return kernel_rhs(kind, ap, xx, u, q, qd)[0]
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        actuator_limit(kind, ap, x)
        if every and (k + 1) % every == 0:
            xs.append(x.copy())
    return np.array(xs) if every else x


def motion(t):
    """A prescribed joint motion (the arm is not coupled here)."""
    q0 = np.radians([0.0, 30.0, 40.0])
    w = np.array([3.0, 2.0, 4.0])
    return q0 + 0.3 * np.sin(w * t), 0.3 * w * np.cos(w * t)


# --- ideal --------------------------------------------------------------------------------
def test_ideal_is_the_linear_map_clipped():
    act = IdealActuator(torque_per_volt=[5.0, 6.0, 7.0], volt_limit=10.0)
    ap = act.compile(N)
    v = np.array([3.0, -12.0, 11.0])
    _, tau, _ = kernel_rhs(act.kind, ap, np.zeros(0), v, np.zeros(N), np.zeros(N))
    np.testing.assert_array_equal(tau, [15.0, -60.0, 70.0])
    assert act.state_size(N) == 0
    u = np.array([15.0, -100.0, 7.0])
    volts = np.empty(N)
    command_volts(ap, u, volts)
    np.testing.assert_array_equal(volts, [3.0, -10.0, 1.0])


# --- first-order lag + static nonlinearity -----------------------------------------------
LAG = dict(T=np.array([0.01, 0.02, 0.005]), vmax=10.0, ktv=np.array([5.0, 4.0, 3.0]),
           d=np.array([0.2, 0.0, 0.5]), gp=np.array([1.0, 1.2, 0.9]),
           gn=np.array([0.8, 0.7, 1.1]))


def _lag():
    p = LAG
    return LagActuator(torque_per_volt=p["ktv"], volt_limit=p["vmax"], time_constant=p["T"],
                       deadband=p["d"], gain_pos=p["gp"], gain_neg=p["gn"])


@pytest.mark.parametrize("v", [[3.0, -4.0, 0.3], [-2.0, 15.0, -0.4], [-0.1, 0.0, 6.0]])
def test_lag_steady_state_is_the_static_map(v):
    act = _lag()
    ap = act.compile(N)
    v = np.array(v)
    want = lag_static(v, LAG["vmax"], LAG["ktv"], LAG["d"], LAG["gp"], LAG["gn"])
    x = rk4(act.kind, ap, act.initial_state(N), v, motion, 0.5, 1e-4)  # 25 time constants
    dx, tau, _ = kernel_rhs(act.kind, ap, x, v, *motion(0.5))
    np.testing.assert_allclose(tau, want, rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(dx)) < 1e-6


def test_lag_step_response_matches_solve_ivp():
    act = _lag()
    ap = act.compile(N)
    v = np.array([3.0, -4.0, 0.3])
    T = 0.05
    ref = solve_ivp(lambda t, x: lag_rhs(x, v, LAG["T"], LAG["vmax"], LAG["ktv"], LAG["d"],
                                         LAG["gp"], LAG["gn"])[0],
                    (0, T), np.zeros(N), method="DOP853", rtol=1e-12, atol=1e-14)
    via = solve_ivp(lambda t, x: kernel_rhs(act.kind, ap, x, v, *motion(t))[0], (0, T),
                    np.zeros(N), method="DOP853", rtol=1e-12, atol=1e-14)
    mine = rk4(act.kind, ap, np.zeros(N), v, motion, T, 1e-4)
    for x in (via.y[:, -1], mine):
        np.testing.assert_allclose(x, ref.y[:, -1], rtol=1e-6, atol=1e-9)
        tk = kernel_rhs(act.kind, ap, x, v, *motion(T))[1]
        tn = lag_rhs(ref.y[:, -1], v, LAG["T"], LAG["vmax"], LAG["ktv"], LAG["d"],
                     LAG["gp"], LAG["gn"])[1]
        np.testing.assert_allclose(tk, tn, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("kw, key", [
    ({"time_constant": -0.01}, "plant.actuator.time_constant"),
    ({"time_constant": 0.0}, "plant.actuator.time_constant"),
    ({"deadband": -0.1}, "plant.actuator.deadband"),
    ({"deadband": 10.0}, "plant.actuator.deadband"),
    ({"gain_pos": 0.0}, "plant.actuator.gain_pos"),
    ({"gain_neg": -1.0}, "plant.actuator.gain_neg"),
    ({"torque_per_volt": 0.0}, "plant.actuator.torque_per_volt"),
    ({"volt_limit": -1.0}, "plant.actuator.volt_limit"),
])
def test_bad_lag_is_named(kw, key):
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")) as ei:
        LagActuator(**kw).compile(N)
    assert ei.value.key == key


# --- hydraulic ----------------------------------------------------------------------------
H = Hyd()
FL = ForceLoop()  # the rule's gains (and the 305 Pa transducers)


def test_hydraulic_parameters_are_the_documented_ones():
    p = HYD_PARAMS.unpack(N, HydraulicActuator().compile(N))
    np.testing.assert_allclose(p["a1"], H.a1, rtol=1e-15)
    np.testing.assert_allclose(p["a2"], H.a2, rtol=1e-15)
    np.testing.assert_allclose(p["v1mid"], H.v1m, rtol=1e-15)
    np.testing.assert_allclose(p["kq"], H.kq, rtol=1e-15)
    np.testing.assert_allclose(p["krv"], H.krv, rtol=1e-15)  # rated flow 3.5 bar above P_rv
    assert p["prv"] == H.ps and not p["lap"].any() and p["fl"] == 0.0
    # the controller's map: stall torque at full command over 10 V
    np.testing.assert_allclose(p["ktv"], H.lev * (H.a1 * H.ps - H.a2 * H.pt) / H.vr)
    assert 3.0 < p["ktv"].min() and p["ktv"].max() < 8.0  # tens of N.m at 10 V
    # null leakage: an underlap of Q_l / (2 Q_N)
    v = ServoValve(null_leakage=0.2e-3 / 60)
    p = HYD_PARAMS.unpack(N, HydraulicActuator(valve=v).compile(N))
    np.testing.assert_allclose(p["lap"], 0.2 / 4 / 2, rtol=1e-14)


def _configs():
    """(actuator, numpy oracle) pairs: the bench, an underlapped valve with a low relief
    pressure and high leakage, and the inner force loop (with its transducers' rounding)."""
    ci = (4e-12, 4e-12, 1e-14)
    joints = tuple(dataclasses.replace(j, leak_internal=c)
                   for j, c in zip(HydraulicActuator().joints, ci, strict=True))
    under = HydraulicActuator(valve=ServoValve(null_leakage=0.3e-3 / 60), joints=joints,
                              relief_pressure=50e5, relief_override=2e5)
    fl = HydraulicActuator(force_loop=FL)
    des = fl.force_loop_design(N)
    return [(HydraulicActuator(), Hyd()),
            (under, Hyd(lap=0.3 / 8, prv=50e5, override=2e5, ci=ci)),
            (fl, Hyd(force=(des.gain, *des.feedforward, 305.0)))]


@pytest.mark.parametrize("k", range(3))
def test_hydraulic_rhs_matches_numpy_pointwise(k):
    act, h = _configs()[k]
    ap = act.compile(N)
    rng = np.random.default_rng(3)
    scale = 10.0 if h.force is None else 60.0  # volts, or N.m for the inner loop
    for _ in range(50):
        x = np.concatenate([rng.uniform(-1.2, 1.2, 3), rng.uniform(-50, 50, 3),
                            rng.uniform(-5e5, 75e5, 6)])
        u = rng.uniform(-1.2, 1.2, 3) * scale
        q = H.qmid + rng.uniform(-0.5, 0.5, 3)
        qd = rng.uniform(-2, 2, 3)
        dk, tk, vk = kernel_rhs(ACT_HYDRAULIC, ap, x, u, q, qd)
        dn, tn = h.rhs(x, u, q, qd)
        np.testing.assert_allclose(dk, dn, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(tk, tn, rtol=1e-12, atol=1e-9)
        if h.force is not None:  # the valve command the loop computed, written back
            np.testing.assert_allclose(vk, h.valve_volts(x, u, qd), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("v, qd", [([3.0, -4.0, 6.0], [0.0, 0.0, 0.0]),
                                   ([-1.0, 2.0, -7.0], [0.0, 0.0, 0.0]),
                                   ([5.0, -5.0, 8.0], [0.3, -0.2, 0.5])])
def test_hydraulic_steady_state_is_the_static_map(v, qd):
    """A constant command with the joint blocked (or moving at a constant velocity, its
    position held): the torque settles on the static map solved here by fsolve."""
    act = HydraulicActuator()
    ap = act.compile(N)
    v, qd = np.array(v), np.array(qd)
    q = H.qmid + np.array([0.1, -0.1, 0.05])
    want = H.static(v, q, qd)
    x = rk4(ACT_HYDRAULIC, ap, act.initial_state(N), v, lambda t: (q, qd), 0.4, 2e-5)
    dx, tau, _ = kernel_rhs(ACT_HYDRAULIC, ap, x, v, q, qd)
    np.testing.assert_allclose(tau, want, rtol=1e-6)
    assert np.max(np.abs(dx[6:])) < 1.0  # Pa/s: settled
    if not qd.any():  # blocked: almost the stall torque (the leakage takes a little)
        stall = H.lev * np.where(v > 0, H.a1 * H.ps - H.a2 * H.pt, H.a1 * H.pt - H.a2 * H.ps)
        assert np.all(np.abs(tau / stall - 1) < 0.05)


def test_hydraulic_step_response_matches_solve_ivp():
    act = HydraulicActuator()
    ap = act.compile(N)
    v = np.array([3.0, -4.0, 6.0])
    T = 0.15
    x0 = act.initial_state(N)
    atol = np.concatenate([np.full(6, 1e-12), np.full(6, 1e-6)])
    ref = solve_ivp(lambda t, x: H.rhs(x, v, *motion(t))[0], (0, T), x0, method="DOP853",
                    rtol=1e-11, atol=atol)
    via = solve_ivp(lambda t, x: kernel_rhs(ACT_HYDRAULIC, ap, x, v, *motion(t))[0], (0, T),
                    x0, method="DOP853", rtol=1e-11, atol=atol)
    mine = rk4(ACT_HYDRAULIC, ap, x0, v, motion, T, 1e-5)
    assert ref.success and via.success
    xr = ref.y[:, -1]
    scale = np.concatenate([np.ones(6) * [1, 1, 1, H.wv, H.wv, H.wv], np.full(6, H.ps)])
    tr = H.rhs(xr, v, *motion(T))[1]
    for x in (via.y[:, -1], mine):
        assert np.max(np.abs(x - xr) / scale) < 1e-6, np.abs(x - xr) / scale
        tk = kernel_rhs(ACT_HYDRAULIC, ap, x, v, *motion(T))[1]
        assert np.max(np.abs(tk - tr)) < 1e-6 * np.max(np.abs(H.lev * H.a1 * H.ps))
    # and the run is not trivial: the spool opened and the pressures moved
    assert np.all(np.abs(xr[:3]) > 0.2) and np.ptp(xr[6:]) > 1e6


def test_cavitation_floor_holds_an_expanding_chamber():
    """Valve closed, joint driven so that chamber 1 expands: without a floor its pressure
    would fall without bound (beta / V * a1 s' t); it stops at the cavitation pressure."""
    act = HydraulicActuator()
    ap = act.compile(N)
    q, qd = H.qmid.copy(), np.array([1.0, 1.0, 1.0])  # s' > 0: chamber 1 expands
    x = rk4(ACT_HYDRAULIC, ap, act.initial_state(N), np.zeros(N), lambda t: (q, qd), 0.05,
            1e-5)
    p1 = x[6:9]
    np.testing.assert_array_equal(p1, H.pcav)  # held at the floor after every step
    dx, tau, _ = kernel_rhs(ACT_HYDRAULIC, ap, x, np.zeros(N), q, qd)
    assert np.all(dx[6:9] == 0.0)
    np.testing.assert_allclose(tau, H.lev * (H.a1 * H.pcav - H.a2 * x[9:]), rtol=1e-12)


# --- the model's corrections: null, relief valves, spool stops ------------------------------
def test_initial_state_is_the_actuators_null():
    """Zero torque at t = 0 on every joint, the single-rod cylinder included (where equal
    chamber pressures would give r (a1 - a2) P_s / 2 = 6.9 N.m), at the pressures whose
    metering flows match the areas for a slow extension."""
    act = HydraulicActuator()
    x0 = act.initial_state(N)
    np.testing.assert_allclose(x0, H.x0(), rtol=1e-15)
    _, tau, _ = kernel_rhs(ACT_HYDRAULIC, act.compile(N), x0, np.zeros(N), H.qmid,
                           np.zeros(N))
    assert np.max(np.abs(tau)) < 1e-12 * 49.0, tau
    p1, p2 = x0[6:9], x0[9:]
    np.testing.assert_allclose(p2 - H.pt, (H.a2 / H.a1) ** 2 * (H.ps - p1), rtol=1e-14)
    np.testing.assert_allclose(p1[:2], 35e5, rtol=1e-15)  # rotary: half the supply
    np.testing.assert_allclose([p1[2], p2[2]], [0.2967 * H.ps, 0.3956 * H.ps], rtol=2e-4)
    assert H.r * (H.A1 - H.A2) * H.ps / 2 > 6.8  # what equal pressures would give


def test_relief_valve_caps_a_backdriven_chamber():
    """Valve closed, each joint driven at constant speed into chamber 1: without relief
    valves the trapped oil's pressure would grow without bound (beta / V a1 s'); it settles
    where the relief passes the displaced flow, P1 = P_rv + (a1 |s'| - leakage) / K_rv,
    below the stated cap P_rv + a1 |s'| / K_rv (chamber 2 at the cavitation floor)."""
    act = HydraulicActuator()
    ap = act.compile(N)
    q, qd = H.qmid.copy(), np.array([-1.0, -1.0, -1.0])  # s' < 0: chamber 1 compressed
    # (at the relief from about 20 ms (rotary) and 28 ms (cylinder) on; then e^(-4000 t))
    x = rk4(ACT_HYDRAULIC, ap, act.initial_state(N), np.zeros(N), lambda t: (q, qd), 0.08,
            1e-5)
    p1, p2 = x[6:9], x[9:]
    np.testing.assert_array_equal(p2, H.pcav)
    flow = H.a1 * H.lev * 1.0  # displaced, m^3/s
    # P1 from K_rv (P1 - P_rv) = flow - C_i (P1 - p_cav) - C_e (P1 - P_t), solved for P1
    want = ((flow + H.krv * H.prv + H.ci * H.pcav + H.ce * H.pt)
            / (H.krv + H.ci + H.ce))
    np.testing.assert_allclose(p1, want, rtol=1e-9)
    assert np.all(p1 > H.ps) and np.all(p1 <= H.prv + flow / H.krv)
    # and the trapped chamber without a relief (override 1e6 x larger) would be far above
    free = HydraulicActuator(relief_override=3.5e11).compile(N)
    xf = rk4(ACT_HYDRAULIC, free, act.initial_state(N), np.zeros(N), lambda t: (q, qd),
             0.2, 1e-4)
    assert np.all(xf[6:9] > 2.0 * H.ps)


def test_relief_valve_caps_the_blocked_torque():
    """Blocked, the valves wide open (+-10 V) against relief valves at 50 bar: each
    pressurised chamber settles where the valve's flow leaves through the relief (solved
    here by brentq), not at the supply pressure."""
    from scipy.optimize import brentq

    prv = 50e5
    act = HydraulicActuator(relief_pressure=prv)
    h = Hyd(prv=prv)
    ap = act.compile(N)
    v = np.array([10.0, -10.0, 10.0])
    q, qd = H.qmid.copy(), np.zeros(N)
    x = rk4(ACT_HYDRAULIC, ap, act.initial_state(N), v, lambda t: (q, qd), 0.1, 2e-5)
    dx, tau, _ = kernel_rhs(ACT_HYDRAULIC, ap, x, v, q, qd)
    assert np.max(np.abs(dx[6:])) < 10.0
    for i, hi in ((0, 6), (1, 9), (2, 6)):  # the pressurised chamber of each joint
        j = hi + i
        other = x[9 + i] if hi == 6 else x[6 + i]
        sgn = 1.0 if hi == 6 else -1.0

        def net(p, i=i, hi=hi, other=other, sgn=sgn):
            xs = x.copy()
            xs[hi + i] = p
            xs[(9 if hi == 6 else 6) + i] = other
            return h.pdot(np.sign(v) * 1.0, xs[6:9], xs[9:], q, qd)[0 if hi == 6 else 1][i]
        want = brentq(net, prv, H.ps + 5e5)
        np.testing.assert_allclose(x[j], want, rtol=1e-9)
        assert prv < x[j] < prv + H.qn / H.krv  # within the override
    stall = H.lev * np.abs(np.where(v > 0, H.a1 * H.ps, -H.a2 * H.ps))
    assert np.all(np.abs(tau) < 0.8 * stall)


def _spool_oracle(t, ts, v0, zeta, wv):
    """The stroke-limited spool, from rest at 0, under full commands of alternating sign
    switched at the times ts (v0 first): from rest at x0 (0, then the last stop), the free
    second-order response x = c + (x0 - c) h(t) towards the command c, which first reaches
    c (h = 0) at t_hit; from there the spool rests on the stop until the command
    reverses."""
    wd = wv * math.sqrt(1 - zeta ** 2)
    t_hit = (math.pi - math.acos(zeta)) / wd  # the first time h(t) = 0

    def h(tt):  # the step response's complement from rest: x = c + (x0 - c) h
        return np.exp(-zeta * wv * tt) * (np.cos(wd * tt)
                                          + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * tt))
    out = np.empty_like(t)
    edges = [0.0, *ts, np.inf]
    x0, c = 0.0, v0
    for k in range(len(edges) - 1):
        sel = (t >= edges[k]) & (t < edges[k + 1])
        tt = t[sel] - edges[k]
        x = c + (x0 - c) * h(tt)
        hit = tt >= t_hit
        x[hit] = c
        out[sel] = x
        x0, c = c, -c
    return out


def test_spool_stays_within_its_stroke():
    """Full commands of alternating sign every 20 ms: the spool, held by its stops, never
    leaves [-1, 1] (the free second-order model overshoots to 1 + exp(-zeta pi /
    sqrt(1 - zeta^2)) = 1.046), and it leaves a stop as soon as the command reverses (no
    wind-up): the analytic stroke-limited response, at every step of RK4 with the limits."""
    act = HydraulicActuator()
    ap = act.compile(N)
    dt = 1e-5
    ts = [0.02, 0.04, 0.06]

    def cmd(t):
        return np.full(N, 10.0 * (-1.0) ** sum(t >= x - 1e-12 for x in ts))
    xs = rk4(ACT_HYDRAULIC, ap, act.initial_state(N), cmd, lambda t: (H.qmid, np.zeros(N)),
             0.08, dt, every=1)
    xv = xs[:, :3]
    assert np.abs(xv).max() <= 1.0
    t = np.arange(xs.shape[0]) * dt
    want = _spool_oracle(t, ts, 1.0, H.zeta, H.wv)
    np.testing.assert_allclose(xv, np.repeat(want[:, None], 3, 1), rtol=0, atol=1e-8)
    assert (np.abs(xv) == 1.0).mean() > 0.5  # mostly at a stop: the limit is exercised
    free = 1 + math.exp(-H.zeta * math.pi / math.sqrt(1 - H.zeta ** 2))
    assert free > 1.04


@pytest.mark.parametrize("kw, key", [
    ({"cavitation_pressure": -2e5}, "plant.actuator.cavitation_pressure"),
    ({"cavitation_pressure": 1e5}, "plant.actuator.cavitation_pressure"),
    ({"bulk_modulus": 0.0}, "plant.actuator.bulk_modulus"),
    ({"bulk_modulus": -1e9}, "plant.actuator.bulk_modulus"),
    ({"supply_pressure": 0.0}, "plant.actuator.supply_pressure"),
    ({"tank_pressure": 80e5}, "plant.actuator.tank_pressure"),
    ({"transition_pressure": 0.0}, "plant.actuator.transition_pressure"),
    ({"valve": ServoValve(damping=0.0)}, "plant.actuator.valve.damping"),
    ({"valve": ServoValve(rated_flow=-1.0)}, "plant.actuator.valve.rated_flow"),
    ({"valve": ServoValve(null_leakage=-1e-6)}, "plant.actuator.valve.null_leakage"),
    ({"valve": ServoValve(null_leakage=math.nan)}, "plant.actuator.valve.null_leakage"),
    ({"torque_per_volt": -2.0}, "plant.actuator.torque_per_volt"),
    ({"relief_pressure": 0.0}, "plant.actuator.relief_pressure"),
    ({"relief_pressure": -1e5}, "plant.actuator.relief_pressure"),
    ({"relief_pressure": 71e5}, "plant.actuator.relief_pressure"),
    ({"relief_override": 0.0}, "plant.actuator.relief_override"),
    ({"force_loop": ForceLoop(gain=math.nan)}, "plant.actuator.force_loop.gain"),
    ({"force_loop": ForceLoop(gain=[0.1, math.inf, 0.1])}, "plant.actuator.force_loop.gain"),
    ({"force_loop": ForceLoop(gain=-0.1)}, "plant.actuator.force_loop.gain"),
    ({"force_loop": ForceLoop(phase_margin_deg=90.0)},
     "plant.actuator.force_loop.phase_margin_deg"),
    ({"force_loop": ForceLoop(pressure_resolution=-1.0)},
     "plant.actuator.force_loop.pressure_resolution"),
    ({"force_loop": ForceLoop(), "torque_per_volt": 5.0}, "plant.actuator.torque_per_volt"),
])
def test_bad_hydraulic_is_named(kw, key):
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.").replace("[", r"\[")) as ei:
        HydraulicActuator(**kw).compile(N)
    assert ei.value.key == key


@pytest.mark.parametrize("kw, key", [
    ({"dead_volume": 0.0}, "dead_volume"),
    ({"dead_volume": -1e-6}, "dead_volume"),
    ({"displacement": 0.0}, "displacement"),
    ({"type": "cylinder", "area_a": 0.0}, "area_a"),
    ({"type": "cylinder", "area_b": -1e-4}, "area_b"),
    ({"type": "cylinder", "area_b": 1e-3}, "area_b"),  # rod side larger than the cap side
    ({"type": "cylinder", "stroke": 0.0}, "stroke"),
    ({"type": "cylinder", "lever": 0.0}, "lever"),
    ({"leak_internal": -1e-13}, "leak_internal"),
    ({"leak_external": -1e-15}, "leak_external"),
    ({"q_mid": "up"}, "q_mid"),
    ({"type": "vane"}, "type"),
])
def test_bad_hydraulic_joint_is_named(kw, key):
    """Each error is a ScenarioError keyed by the full dotted key of the file (the second
    joint's table, ``plant.actuator.joints[1]``)."""
    joints = (HydraulicJoint(), HydraulicJoint(**kw), HydraulicJoint("cylinder"))
    with pytest.raises(ScenarioError, match=rf"plant\.actuator\.joints\[1\]\.{key}") as ei:
        HydraulicActuator(joints=joints).compile(N)
    assert ei.value.key == f"plant.actuator.joints[1].{key}"


def test_actuators_raise_no_plain_value_error():
    """The configuration modules of ftoc.actuators raise ScenarioErrors that carry their key
    (the compiled kernels' unreachable ``unknown actuator kind`` apart)."""
    import ast
    from pathlib import Path

    import ftoc.actuators

    folder = Path(ftoc.actuators.__file__).parent
    plain = []
    for path in sorted(folder.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call)
                    and getattr(node.exc.func, "id", None) == "ValueError"):
                plain.append(f"{path.name}:{node.lineno}")
    assert [p for p in plain if not p.startswith("kernels.py")] == []


def test_hydraulic_state_layout():
    act = HydraulicActuator()
    assert act.state_size(N) == HYD_STATE.size(N) == 12
    s = HYD_STATE.unpack(N, act.initial_state(N))
    np.testing.assert_array_equal(s["p1"][:2], np.full(2, 35e5))
    assert not s["xv"].any()


# --- the inner force loop ---------------------------------------------------------------------
def _phase(z):
    return np.degrees(np.angle(z))


@pytest.mark.parametrize("ci", [1e-13, 4e-12])
def test_force_loop_rule_gives_its_phase_margin(ci):
    """The rule's K_f against this file's own linearisation (central differences of the
    numpy equations, blocked at the null): the loop K_f C (jw - A)^-1 B crosses 1 at the
    design's w_c with the phase margin asked for, on both sides of a critically centred
    valve's null (the worse has exactly 60 deg); the closed-loop eigenvalues are the
    design's, all stable; the gain margin and -3 dB bandwidth as computed."""
    cis = (ci, ci, 1e-14)
    joints = tuple(dataclasses.replace(j, leak_internal=c)
                   for j, c in zip(HydraulicActuator().joints, cis, strict=True))
    act = HydraulicActuator(joints=joints, force_loop=FL)
    des = act.force_loop_design(N)
    h = Hyd(ci=cis)
    assert des.stable.all()
    for i in range(N):
        pms, bws = [], []
        for side in (1.0, -1.0):
            A, B, C = h.linear(i, side)
            kf = des.gain[i]
            L = kf * (C @ np.linalg.solve(1j * des.crossover[i] * np.eye(4) - A, B))
            pms.append(180.0 + _phase(L))
            Acl = A - kf * np.outer(B, C)
            t0 = C @ np.linalg.solve(-Acl, kf * B)
            bws.append(abs(C @ np.linalg.solve(1j * des.bandwidth[i] * np.eye(4) - Acl,
                                               kf * B)) / t0)
        # the side with the smaller margin is the rule's: |L| = 1 at w_c, 60 deg there
        k = int(np.argmin(pms))
        A, B, C = h.linear(i, (1.0, -1.0)[k])
        Lc = des.gain[i] * (C @ np.linalg.solve(1j * des.crossover[i] * np.eye(4) - A, B))
        np.testing.assert_allclose(abs(Lc), 1.0, rtol=1e-4)
        assert abs(min(pms) - 60.0) < 0.05 and max(pms) >= 60.0 - 0.05
        cl = np.sort_complex(np.linalg.eigvals(A - des.gain[i] * np.outer(B, C)))
        np.testing.assert_allclose(cl, np.sort_complex(des.poles[i]), rtol=1e-5, atol=1e-3)
        assert np.all(cl.real < 0)
        # the bandwidth: -3 dB of T(0) on the slower side, less attenuation on the other
        np.testing.assert_allclose(min(bws), 2 ** -0.5, rtol=1e-4)
        np.testing.assert_allclose(des.static_gain[i], C @ np.linalg.solve(
            -(A - des.gain[i] * np.outer(B, C)), des.gain[i] * B), rtol=1e-6)
    assert np.all(des.gain_margin > 2.0)


def _blocked(t):
    return H.qmid, np.zeros(N)


def test_inner_loop_alone_tracks_a_torque_step_with_the_predicted_bandwidth():
    """Blocked actuators, the inner loop alone (exact transducers): a 1 N.m torque step
    from the null, and a 1 N.m sine at the design's -3 dB bandwidth.  solve_ivp of the
    numpy equations (with the loop) is the oracle of RK4 on the kernel; the nonlinear step
    response follows the design's linear closed loop (1 N.m of 49 N.m: the linear range),
    and the sine's amplitude is T(0) / sqrt(2) of the command's: the bandwidth the rule
    predicts."""
    from scipy.signal import StateSpace, lsim

    fl = ForceLoop(pressure_resolution=0.0)
    act = HydraulicActuator(force_loop=fl)
    des = act.force_loop_design(N)
    h = Hyd(force=(des.gain, *des.feedforward, 0.0))
    ap = act.compile(N)
    x0 = act.initial_state(N)
    T = 0.03
    atol = np.concatenate([np.full(6, 1e-12), np.full(6, 1e-5)])
    u = np.ones(N)
    ref = solve_ivp(lambda t, x: h.rhs(x, u, *_blocked(t))[0], (0, T), x0, method="DOP853",
                    rtol=1e-10, atol=atol, dense_output=True)
    dt = 1e-5
    mine = rk4(ACT_HYDRAULIC, ap, x0, u, _blocked, T, dt, every=10)
    t = np.arange(mine.shape[0]) * 10 * dt
    tau_ref = np.array([h.rhs(x, u, *_blocked(0))[1] for x in ref.sol(t).T])
    tau_mine = np.array([kernel_rhs(ACT_HYDRAULIC, ap, x, u, *_blocked(0))[1] for x in mine])
    np.testing.assert_allclose(tau_mine, tau_ref, rtol=0, atol=1e-6)
    for i in range(N):  # the design's linear closed loop (with the null's leakage drift)
        lin = Hyd()
        A, B, C = lin.linear(i, 1.0)
        kf = des.gain[i]
        sys = StateSpace(A - kf * np.outer(B, C), np.stack([kf * B, lin.drift], axis=1),
                         C[None, :], np.zeros((1, 2)))
        _, y, _ = lsim(sys, np.ones((t.size, 2)), t)
        # within 0.5 % of the step on the rotary actuators; 1 % on the cylinder, whose
        # spool's undershoot below null meets the other side's flow gain (14 % smaller)
        tol = 0.006 if i < 2 else 0.012
        assert np.abs(tau_ref[:, i] - y).max() < tol, np.abs(tau_ref[:, i] - y).max()
    # the sine at the bandwidth: amplitude ratio 1 / sqrt(2) of T(0) on the rotary
    # actuators; on the cylinder, whose two sides differ, between the two sides' linear
    # |T(jw_b)| / T(0) (the design's bandwidth is the slower side's: that one is 1 / sqrt 2)
    for i in range(N):
        w = des.bandwidth[i]
        Tsin = 8 * 2 * math.pi / w  # 8 periods; fit the last 4

        def rhs(t, x, w=w, i=i):
            uu = np.zeros(N)
            uu[i] = math.sin(w * t)
            return h.rhs(x, uu, *_blocked(t))[0]
        sol = solve_ivp(rhs, (0, Tsin), x0, method="DOP853", rtol=1e-10, atol=atol,
                        dense_output=True)
        tt = np.linspace(Tsin / 2, Tsin, 400)
        tau = np.array([h.rhs(x, np.zeros(N), *_blocked(0))[1][i] for x in sol.sol(tt).T])
        M = np.stack([np.sin(w * tt), np.cos(w * tt), np.ones_like(tt)], axis=1)
        c = np.linalg.lstsq(M, tau, rcond=None)[0]
        ratio = math.hypot(c[0], c[1]) / des.static_gain[i]
        sides = []
        for side in (1.0, -1.0):
            A, B, C = Hyd().linear(i, side)
            Acl, kf = A - des.gain[i] * np.outer(B, C), des.gain[i]
            t0 = C @ np.linalg.solve(-Acl, kf * B)
            sides.append(abs(C @ np.linalg.solve(1j * w * np.eye(4) - Acl, kf * B)) / t0)
        assert min(sides) - 0.01 < ratio < max(sides) + 0.01, (i, ratio, sides)
        assert abs(min(sides) - 2 ** -0.5) < 1e-3  # the design's bandwidth: the slower side
        if i < 2:
            assert abs(ratio - 2 ** -0.5) < 0.01, (i, ratio)


@pytest.mark.parametrize("ci", [1e-13, 4e-12])
def test_blocked_torque_follows_the_command_within_the_stated_error(ci):
    """Blocked actuators, torque commands held 50 ms each, from 5 % to 80 % of the stall
    torque of either sign (the cylinder retracting: to 49 %), the 305 Pa transducers on,
    RK4 at the bench's 0.1 ms step: the settled torque is within the stated error
    (HydraulicActuator.blocked_torque_error) of the command, and within the transducers'
    resolution of solve_ivp's torque for exact transducers (the cylinder's chambers keep a
    slow common mode, the reason for an integration rather than a steady-state solve)."""
    cis = (ci, ci, 1e-14)
    joints = tuple(dataclasses.replace(j, leak_internal=c)
                   for j, c in zip(HydraulicActuator().joints, cis, strict=True))
    act = HydraulicActuator(joints=joints, force_loop=FL)
    des = act.force_loop_design(N)
    ap = act.compile(N)
    exact = Hyd(ci=cis, force=(des.gain, *des.feedforward, 0.0))
    # (the cylinder's commands up to half its stall torque when retracting: the bound's range)
    levels = np.array([[2.5, -2.5, 2.8], [-20.0, 15.0, -20.0], [39.0, -39.0, 44.0]])
    hold = 0.05
    dt = 1e-4
    xs = rk4(ACT_HYDRAULIC, ap, act.initial_state(N), lambda t: levels[int(t // hold)],
             _blocked, hold * len(levels), dt, every=int(round(hold / dt)))
    # the oracle: solve_ivp of the numpy equations with exact transducers, hold by hold
    atol = np.concatenate([np.full(6, 1e-12), np.full(6, 1e-5)])
    x, tau_exact = act.initial_state(N), []
    for u in levels:
        sol = solve_ivp(lambda t, xx, u=u: exact.rhs(xx, u, *_blocked(t))[0], (0, hold), x,
                        method="LSODA", rtol=1e-10, atol=atol)
        assert sol.success
        x = sol.y[:, -1]
        tau_exact.append(exact.rhs(x, u, *_blocked(0))[1])
    for k, u in enumerate(levels):
        x = xs[k + 1]
        dx, tau, _ = kernel_rhs(ACT_HYDRAULIC, ap, x, u, *_blocked(0))
        err = np.abs(tau - u)
        bound = act.blocked_torque_error(u)
        assert np.all(err <= bound), (k, err, bound)

        want = tau_exact[k]
        assert np.all(np.abs(tau - want) <= 2 * des.torque_resolution + 1e-6), (tau, want)
    if ci > 1e-13:  # the leaky vanes: the error is the leakage's, and it is not small
        assert err[:2].max() > 0.1 * np.abs(levels[-1, :2]).max()
