"""Actuator models (ftoc.actuators) against their equations written here in plain numpy.

Each model's equations are re-implemented in this file (not calling the kernel): the
kernel's right-hand side must agree with them pointwise, its step response (RK4 on the
kernel, and the kernel as the right-hand side of solve_ivp) with an independent solve_ivp
integration of the numpy equations, and its steady state with the static map solved here
(scipy.optimize for the hydraulic actuator).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from ftoc.actuators import (
    ACT_HYDRAULIC,
    HYD_PARAMS,
    HYD_STATE,
    HydraulicActuator,
    HydraulicJoint,
    IdealActuator,
    LagActuator,
    ServoValve,
    actuator_derivative,
    command_volts,
)

N = 3


# --- the equations, in plain numpy --------------------------------------------------------
def lag_rhs(x, v, T, vmax, ktv, d, gp, gn):
    vc = np.clip(v, -vmax, vmax)
    tau = np.where(x > d, ktv * gp * (x - d), np.where(x < -d, ktv * gn * (x + d), 0.0))
    return (vc - x) / T, tau


def lag_static(v, vmax, ktv, d, gp, gn):
    return lag_rhs(np.clip(v, -vmax, vmax), v, 1.0, vmax, ktv, d, gp, gn)[1]


class Hyd:
    """The bench's hydraulic equations with the parameters written out again (docs table)."""

    ps, pt, beta, ptr, pcav = 70e5, 0.0, 7.0e8, 1.0e5, -0.95e5
    qn, dpn, fv, zeta, vr = 4.0e-3 / 60, 70e5, 80.0, 0.7, 10.0
    D, rng, vd = 7.0e-6, math.pi, 1.6e-5
    A1, A2 = math.pi / 4 * 0.02 ** 2, math.pi / 4 * (0.02 ** 2 - 0.01 ** 2)
    L, r = 0.10, 0.025
    qmid = np.radians([0.0, 30.0, 40.0])
    ci = np.array([1e-13, 1e-13, 1e-14])
    ce = np.full(3, 1e-15)

    def __init__(self):
        self.a1 = np.array([self.D, self.D, self.A1])
        self.a2 = np.array([self.D, self.D, self.A2])
        self.lev = np.array([1.0, 1.0, self.r])
        self.v1m = self.vd + np.array([self.D * self.rng / 2] * 2 + [self.A1 * self.L / 2])
        self.v2m = self.vd + np.array([self.D * self.rng / 2] * 2 + [self.A2 * self.L / 2])
        self.kq = self.qn / math.sqrt(self.dpn / 2)
        self.wv = 2 * math.pi * self.fv

    def S(self, dp):
        return dp / (dp * dp + self.ptr ** 2) ** 0.25

    def flows(self, xv, p1, p2):
        kx = self.kq * np.clip(xv, -1, 1)
        pos = kx >= 0
        q1 = np.where(pos, kx * self.S(self.ps - p1), kx * self.S(p1 - self.pt))
        q2 = np.where(pos, -kx * self.S(p2 - self.pt), -kx * self.S(self.ps - p2))
        return q1, q2

    def pdot(self, xv, p1s, p2s, q, qd, floor=True):
        pc = self.pcav if floor else -np.inf
        p1, p2 = np.maximum(p1s, pc), np.maximum(p2s, pc)
        s, sd = self.lev * (q - self.qmid), self.lev * qd
        v1 = np.maximum(self.v1m + self.a1 * s, self.vd)
        v2 = np.maximum(self.v2m - self.a2 * s, self.vd)
        q1, q2 = self.flows(xv, p1, p2)
        li = self.ci * (p1 - p2)
        dp1 = self.beta / v1 * (q1 - self.a1 * sd - li - self.ce * (p1 - self.pt))
        dp2 = self.beta / v2 * (q2 + self.a2 * sd + li - self.ce * (p2 - self.pt))
        dp1 = np.where((p1s <= pc) & (dp1 < 0), 0.0, dp1)
        dp2 = np.where((p2s <= pc) & (dp2 < 0), 0.0, dp2)
        return dp1, dp2

    def rhs(self, x, v, q, qd):
        xv, vv, p1, p2 = x[:3], x[3:6], x[6:9], x[9:]
        cmd = np.clip(v, -self.vr, self.vr) / self.vr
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


def kernel_rhs(kind, ap, x, v, q, qd):
    dx = np.zeros_like(x)
    tau = np.empty(N)
    actuator_derivative(kind, ap, np.ascontiguousarray(x), v, q, qd, dx, tau)
    return dx, tau


def rk4(kind, ap, x0, v, motion, T, dt):
    x = np.array(x0, float)
    for k in range(int(round(T / dt))):
        t = k * dt

        def f(tt, xx):
            q, qd = motion(tt)
            return kernel_rhs(kind, ap, xx, v, q, qd)[0]
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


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
    _, tau = kernel_rhs(act.kind, ap, np.zeros(0), v, np.zeros(N), np.zeros(N))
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
    dx, tau = kernel_rhs(act.kind, ap, x, v, *motion(0.5))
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
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        LagActuator(**kw).compile(N)


# --- hydraulic ----------------------------------------------------------------------------
H = Hyd()


def test_hydraulic_parameters_are_the_documented_ones():
    p = HYD_PARAMS.unpack(N, HydraulicActuator().compile(N))
    np.testing.assert_allclose(p["a1"], H.a1, rtol=1e-15)
    np.testing.assert_allclose(p["a2"], H.a2, rtol=1e-15)
    np.testing.assert_allclose(p["v1mid"], H.v1m, rtol=1e-15)
    np.testing.assert_allclose(p["kq"], H.kq, rtol=1e-15)
    # the controller's map: stall torque at full command over 10 V
    np.testing.assert_allclose(p["ktv"], H.lev * (H.a1 * H.ps - H.a2 * H.pt) / H.vr)
    assert 3.0 < p["ktv"].min() and p["ktv"].max() < 8.0  # tens of N.m at 10 V


def test_hydraulic_rhs_matches_numpy_pointwise():
    act = HydraulicActuator()
    ap = act.compile(N)
    rng = np.random.default_rng(3)
    for _ in range(50):
        x = np.concatenate([rng.uniform(-1.2, 1.2, 3), rng.uniform(-50, 50, 3),
                            rng.uniform(-5e5, 75e5, 6)])
        v = rng.uniform(-12, 12, 3)
        q = H.qmid + rng.uniform(-0.5, 0.5, 3)
        qd = rng.uniform(-2, 2, 3)
        dk, tk = kernel_rhs(ACT_HYDRAULIC, ap, x, v, q, qd)
        dn, tn = H.rhs(x, v, q, qd)
        np.testing.assert_allclose(dk, dn, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(tk, tn, rtol=1e-12, atol=1e-9)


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
    dx, tau = kernel_rhs(ACT_HYDRAULIC, ap, x, v, q, qd)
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
    assert np.all(p1 >= H.pcav - 1e3) and np.all(p1 <= H.pcav + 1e-6), p1
    dx, tau = kernel_rhs(ACT_HYDRAULIC, ap, x, np.zeros(N), q, qd)
    assert np.all(dx[6:9] == 0.0)
    np.testing.assert_allclose(tau, H.lev * (H.a1 * H.pcav - H.a2 * x[9:]), rtol=1e-12)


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
    ({"torque_per_volt": -2.0}, "plant.actuator.torque_per_volt"),
])
def test_bad_hydraulic_is_named(kw, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.").replace("[", r"\[")):
        HydraulicActuator(**kw).compile(N)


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
    ({"type": "vane"}, "type"),
])
def test_bad_hydraulic_joint_is_named(kw, key):
    joints = (HydraulicJoint(), HydraulicJoint(**kw), HydraulicJoint("cylinder"))
    with pytest.raises(ValueError, match=rf"plant\.actuator\.joints\[1\]\.{key}"):
        HydraulicActuator(joints=joints).compile(N)


def test_hydraulic_state_layout():
    act = HydraulicActuator()
    assert act.state_size(N) == HYD_STATE.size(N) == 12
    s = HYD_STATE.unpack(N, act.initial_state(N))
    np.testing.assert_array_equal(s["p1"], np.full(N, 35e5))
    assert not s["xv"].any()
