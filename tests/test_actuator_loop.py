"""The actuator inside the closed loop (issue 9): the wiring, against independent oracles.

``tests/test_actuators.py`` tests the actuator kernels alone (pointwise against numpy, step
responses against solve_ivp, steady states against the static maps).  This file tests what
the loop adds: the default ideal actuator leaves every run as it was (tau = kappa sat(u),
to the bit); the lag and hydraulic states integrated inside the loop, driven by the loop's
own held command and the arm's own motion, agree with a solve_ivp integration of the
equations written in numpy (``test_actuators.Hyd``, ``lag_rhs``) given the logged q, qd and
u_sat; the error-controlled integrators run the actuator states; scenario keys, errors and
the writer's round trip.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline
from test_actuators import Hyd, lag_rhs

from ftoc import simulate
from ftoc.actuators import (
    HYD_PARAMS,
    ForceLoop,
    HydraulicActuator,
    HydraulicJoint,
    IdealActuator,
    LagActuator,
    ServoValve,
    volts_sent,
)
from ftoc.errors import ScenarioError
from ftoc.loop import prepare
from ftoc.plant import Plant
from ftoc.robots import Arm3
from ftoc.scenario import load_scenario, scenario_from_dict, scenario_to_toml

FILE = Path(__file__).resolve().parents[1] / "scenarios" / "paper_experiment.toml"
SIGS = ("q", "qd", "u_cmd", "u_sat", "tau", "e", "xhat1", "xhat3")


@pytest.fixture(scope="module")
def bench():
    """The Section V bench without its encoders: these tests are about the actuator (and
    some run it in continuous timing, where encoders are refused)."""
    sc = load_scenario(FILE)
    return sc.with_(plant=dataclasses.replace(sc.plant, encoder=None))


def _short(sc, actuator, duration=0.3, log_every=1, **sim):
    sim.setdefault("rms_window", (0.0, None))
    return sc.with_(plant=dataclasses.replace(sc.plant, actuator=actuator),
                    sim=dataclasses.replace(sc.sim, duration=duration, log_every=log_every,
                                            **sim))


def _same(a, b):
    for k in SIGS:
        np.testing.assert_array_equal(a.signals[k], b.signals[k], err_msg=k)


# --- the ideal actuator changes nothing --------------------------------------------------
def test_default_ideal_applies_the_saturated_command_to_the_bit(short_scenario):
    """Section IV (fault 0.8, saturation 2000 N.m): the logged torque is kappa sat(u)."""
    sc = short_scenario("Proposed", duration=0.05)
    assert sc.plant.actuator == IdealActuator()
    res = simulate(sc)
    s = res.signals
    np.testing.assert_array_equal(s["tau"], 0.8 * s["u_sat"])
    np.testing.assert_array_equal(s["u_sat"], np.clip(s["u_cmd"], -2000.0, 2000.0))


@pytest.mark.parametrize("timing", ["continuous", "sampled"])
def test_ideal_with_an_exact_map_is_bit_identical_to_the_default(short_scenario, timing):
    """k_tv a power of two (u / k_tv k_tv is exact), its volt limit at the saturation: the
    same run to the bit as without an actuator, in both timings."""
    kw = {"sample_period": 1e-3} if timing == "sampled" else {}
    sc = short_scenario("Proposed", duration=0.05, timing=timing, **kw)
    ref = simulate(sc)
    for act in (IdealActuator(torque_per_volt=4.0, volt_limit=500.0),
                IdealActuator(torque_per_volt=0.5)):
        _same(simulate(sc.with_(plant=dataclasses.replace(sc.plant, actuator=act))), ref)


# --- the actuator state inside the loop against solve_ivp ---------------------------------
def _held_volts(res, act, sub):
    """Per logged step: the volts of the last sample (the loop holds sat(u) over Ts)."""
    v = volts_sent(act, res.signals["u_sat"])
    return v[(np.arange(v.shape[0]) // sub) * sub]


def _integrate(rhs, x0, t, sub):
    """solve_ivp from sample to sample (the command jumps there), states at every t."""
    xs = [np.asarray(x0, float)]
    x = xs[0]
    for k0 in range(0, t.shape[0] - 1, sub):
        k1 = min(k0 + sub, t.shape[0] - 1)
        sol = solve_ivp(lambda tt, xx, k0=k0: rhs(tt, xx, k0), (t[k0], t[k1]), x,
                        method="DOP853", t_eval=t[k0 + 1:k1 + 1], rtol=1e-12, atol=1e-12)
        assert sol.success
        xs.extend(sol.y.T)
        x = sol.y[:, -1]
    return np.array(xs)


def _integrate_with_stops(rhs, x0, t, sub, n=3):
    """:func:`_integrate` for the hydraulic state (x_v, x_v', P1, P2 per joint) with the
    spools' hard stops as events: a spool reaching +-1 stops there (its velocity zeroed),
    and rests on the stop while the command holds it (its acceleration is then zero)."""
    def stop(i, side):
        def ev(tt, xx, k0):  # (just past the stop: a spool resting on it is no event)
            return xx[i] - side * (1.0 + 1e-12)
        ev.terminal = True
        ev.direction = side
        return ev
    events = [stop(i, s) for i in range(n) for s in (1.0, -1.0)]
    xs = [np.asarray(x0, float)]
    x = xs[0]
    for k0 in range(0, t.shape[0] - 1, sub):
        k1 = min(k0 + sub, t.shape[0] - 1)
        ta = t[k0]
        while True:
            sol = solve_ivp(rhs, (ta, t[k1]), x, method="DOP853", args=(k0,), rtol=1e-12,
                            atol=1e-12, events=events, dense_output=True)
            assert sol.success
            if sol.status == 1:  # a spool reached a stop
                te = sol.t[-1]
                sel = (t > ta) & (t <= te) & (np.arange(t.shape[0]) <= k1)
                if sel.any():
                    xs.extend(sol.sol(t[sel]).T)
                x = sol.y[:, -1].copy()
                for i in range(n):  # every spool at its stop now (simultaneous events too)
                    for side in (1.0, -1.0):
                        if side * x[i] >= 1.0 - 1e-9 and side * x[n + i] > 0.0:
                            x[i], x[n + i] = side, 0.0
                ta = te
                continue
            sel = (t > ta) & (np.arange(t.shape[0]) <= k1)
            if sel.any():
                xs.extend(sol.sol(t[sel]).T)
            x = sol.y[:, -1]
            break
    return np.array(xs)


def test_lag_inside_the_loop_matches_solve_ivp(bench):
    """The in-loop lag (sampled 1 ms, the bench's proposed controller, whose command
    chatters) against solve_ivp of T x' = v - x with the loop's held volts."""
    ktv = np.array([4.9, 4.9, 5.5])
    act = LagActuator(torque_per_volt=ktv, volt_limit=10.0, time_constant=0.01,
                      deadband=0.2, gain_pos=1.0, gain_neg=0.75)
    res = simulate(_short(bench, act))
    assert res.metrics["status"] == "ok"
    s = res.signals
    sub = 10
    v = _held_volts(res, act, sub)
    assert np.ptp(v, axis=0).min() > 5.0  # the command does move
    x = _integrate(lambda tt, xx, k0: lag_rhs(xx, v[k0], 0.01, 10.0, ktv, 0.2, 1.0, 0.75)[0],
                   np.zeros(3), s["t"], sub)
    tau = np.array([lag_rhs(xk, vk, 0.01, 10.0, ktv, 0.2, 1.0, 0.75)[1]
                    for xk, vk in zip(x, v, strict=True)])
    err = np.abs(s["tau"] - tau).max() / (10.0 * ktv.max())
    assert err < 1e-6, err


def test_hydraulic_inside_the_loop_matches_solve_ivp(bench):
    """The in-loop hydraulic actuator (spool, chamber pressures, orifice flows driven by the
    arm's own motion) against solve_ivp of the numpy equations, given the logged q, qd
    (cubic splines of the 25 us log) and the loop's held volts, the spools' stops as
    events; the bench's first 0.12 s, the spools at their stops for much of it.

    The run stops before joint 2's chamber 1 reaches the cavitation floor (at 0.137 s): the
    floor's P' = max(P', 0) is a discontinuous right-hand side, where any fixed-step method
    is first order (measured there: 1.8e-3 of the stall torque at dt = 0.1 ms, 4.3e-4 at
    25 us); the floor itself is tested in test_actuators.py.  Joint 2's chamber 1 touches
    its relief valve (70.1 bar) at 5.9 ms, a kink of the right-hand side (K_rv [P -
    P_rv]+): there RK4 loses its order too (measured: 1.3e-6 of the stall torque at 50 us,
    5.4e-7 at 25 us, everywhere else below 1e-7), hence the 25 us step."""
    act = HydraulicActuator()
    res = simulate(_short(bench, act, duration=0.12, dt=2.5e-5))
    assert res.metrics["status"] == "ok"
    s = res.signals
    t = s["t"]
    sub = 40
    v = _held_volts(res, act, sub)
    qs, qds = CubicSpline(t, s["q"]), CubicSpline(t, s["qd"])
    h = Hyd()
    x = _integrate_with_stops(lambda tt, xx, k0: h.rhs(xx, v[k0], qs(tt), qds(tt))[0],
                              act.initial_state(3), t, sub)
    assert np.abs(x[:, :3]).max() <= 1.0 and (np.abs(s["volts"]) >= 10.0).any()
    tau = np.array([h.rhs(xk, vk, qk, qdk)[1]
                    for xk, vk, qk, qdk in zip(x, v, s["q"], s["qd"], strict=True)])
    stall = 49.0
    err = np.abs(s["tau"] - tau).max() / stall
    assert np.ptp(s["tau"], axis=0).min() > 5.0  # the torque does move
    assert err < 1e-6, err


def test_force_loop_in_the_loop_logs_its_valve_command_and_pressures(bench):
    """The force-loop bench in the loop (BC, sampled 1 ms, 50 ms, every step logged): the
    logged torque is r (a1 p1 - a2 p2) of the logged pressures, the logged valve command
    is the inner loop's law on the logged state and command (``test_actuators.Hyd``), the
    controller's command reaches it as a torque (no volt conversion), and t = 0 is the
    actuators' null (zero torque).  (Torque tracking itself: the blocked-actuator tests of
    test_actuators.py; here the start-up saturates the command.)"""
    from ftoc.scenario import controller_for

    act = HydraulicActuator(force_loop=ForceLoop())
    des = act.force_loop_design(3)
    sc = _short(bench, act, duration=0.05).with_(controller=controller_for("bc"))
    res = simulate(sc)
    assert res.metrics["status"] == "ok"
    s = res.signals
    h = Hyd(force=(des.gain, *des.feedforward, 305.0))
    assert np.abs(s["tau"][0]).max() < 1e-9
    x = np.concatenate([np.zeros((len(s["t"]), 6)), s["p1"], s["p2"]], axis=1)
    np.testing.assert_allclose(s["tau"], h.lev * (h.a1 * s["p1"] - h.a2 * s["p2"]),
                               rtol=1e-12, atol=1e-9)
    want = np.array([h.valve_volts(xk, uk, qdk)
                     for xk, uk, qdk in zip(x, s["u_sat"], s["qd"], strict=True)])
    np.testing.assert_allclose(s["volts"], want, rtol=1e-12, atol=1e-12)
    assert np.ptp(s["volts"], axis=0).min() > 1.0  # the valves do move


def test_valve_only_bench_starts_at_the_null_and_logs_volts(bench):
    """Without the inner loop the logged volts are the assumed map's (volts_sent), the
    logged pressures the chambers', and the torque at t = 0 zero on every joint."""
    act = HydraulicActuator()
    res = simulate(_short(bench, act, duration=0.01))
    s = res.signals
    np.testing.assert_array_equal(s["volts"], volts_sent(act, s["u_sat"]))
    assert np.abs(s["tau"][0]).max() < 1e-9
    np.testing.assert_allclose(s["p1"][0], act.initial_state(3)[6:9], rtol=0)


def test_lag_settles_on_its_static_map(bench):
    """A constant reference, BC in continuous timing, the arm at rest: the logged torque is
    the lag's static map N(v) of the final volts (x = v at steady state, a true gain 1.3
    times the assumed one),
    and it holds the arm's gravity.  (No deadband here: with one, an integrating controller
    hunts around it, a limit cycle and no steady state.)"""
    from ftoc.reference import Reference
    from ftoc.scenario import controller_for

    ktv = np.array([4.9, 4.9, 5.5])
    act = LagActuator(torque_per_volt=ktv, volt_limit=10.0, deadband=0.0, gain_pos=1.3,
                      gain_neg=0.75)
    ref = Reference.sines(offset=[0.0, 30.0, 40.0], amplitude=[[0.0]] * 3, frequency_hz=0.5,
                          unit="deg")
    sc = _short(bench, act, duration=4.0, log_every=100, timing="continuous",
                sample_period=None).with_(reference=ref, controller=controller_for("bc"),
                                          q0=tuple(np.radians([5.0, 35.0, 45.0])))
    res = simulate(sc)
    s = res.signals
    assert np.abs(s["qd"][-1]).max() < 1e-9
    v = volts_sent(act, s["u_sat"][-1])
    assert v[1] > 0.5 and v[2] > 0.02  # gravity loads joints 2-3: the true gain 1.3 acts
    want = lag_rhs(v, v, 0.01, 10.0, ktv, 0.0, 1.3, 0.75)[1]
    np.testing.assert_allclose(s["tau"][-1], want, rtol=1e-6, atol=1e-9)
    G = sc.plant.robot.gravity(s["q"][-1])
    np.testing.assert_allclose(s["tau"][-1], G, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("integrator", ["dopri5", "rodas4"])
def test_error_controlled_integrators_run_the_actuator_states(bench, integrator):
    """dopri5 and rodas4 (forward-difference Jacobian over every state, the actuator's
    included) against RK4 at 10 us on the lag, BC sampled at 1 ms (the bench's proposed
    controller chatters at 1 ms, which amplifies any difference of the integrators)."""
    from ftoc.scenario import controller_for

    act = LagActuator(torque_per_volt=[4.9, 4.9, 5.5], volt_limit=10.0)
    bc = bench.with_(controller=controller_for("bc"))
    rk4 = simulate(_short(bc, act, duration=0.1, log_every=1000, dt=1e-5))
    ad = simulate(_short(bc, act, duration=0.1, log_every=100, dt=1e-4,
                         integrator=integrator, rtol=1e-9, atol=1e-10))
    assert ad.metrics["status"] == "ok"
    np.testing.assert_allclose(ad.signals["tau"], rk4.signals["tau"], rtol=0, atol=1e-5 * 49)
    np.testing.assert_allclose(ad.signals["q"], rk4.signals["q"], rtol=0, atol=1e-8)


# --- configuration --------------------------------------------------------------------------
def test_state_layout_follows_the_observer(bench):
    pr = prepare(_short(bench, HydraulicActuator()))
    n = 3
    assert pr.model.act_off == 5 * n and pr.x0.shape == (5 * n + 4 * n,)
    np.testing.assert_array_equal(pr.x0[5 * n:], HydraulicActuator().initial_state(n))
    from ftoc.scenario import controller_for

    bc = _short(bench, LagActuator()).with_(controller=controller_for("bc"))
    pr = prepare(bc)
    assert pr.model.act_off == 2 * n and pr.x0.shape == (3 * n,)


def test_mujoco_refuses_a_non_ideal_actuator():
    for act in (LagActuator(), HydraulicActuator(), IdealActuator(volt_limit=10.0)):
        with pytest.raises(ValueError, match=r"plant\.actuator\.type = .* plant\.engine = "
                                             r"'mujoco'"):
            Plant(robot=Arm3(), engine="mujoco", actuator=act).compile()
    Plant(robot=Arm3(), engine="mujoco").compile()  # the default is fine


def _doc(sc, actuator: dict) -> dict:
    d = sc.to_dict()
    d["plant"]["actuator"] = actuator
    return d


@pytest.mark.parametrize("act", [
    IdealActuator(torque_per_volt=[4.0, 4.0, 5.0], volt_limit=10.0),
    LagActuator(time_constant=[0.01, 0.02, 0.005], deadband=0.1, gain_neg=0.5),
    HydraulicActuator(),
    HydraulicActuator(valve=(ServoValve(), ServoValve(damping=0.5), ServoValve(rated_flow=1e-4)),
                      torque_per_volt=[5.0, 5.0, 6.0], bulk_modulus=1.2e9,
                      joints=(HydraulicJoint("rotary"), HydraulicJoint("rotary", q_mid=0.5),
                              HydraulicJoint("cylinder", lever=0.03))),
    HydraulicActuator(force_loop=ForceLoop()),
    HydraulicActuator(relief_pressure=60e5, relief_override=2e5,
                      valve=ServoValve(null_leakage=1e-6),
                      force_loop=ForceLoop(gain=[0.05, 0.06, 0.07], phase_margin_deg=45.0,
                                           velocity_feedforward=False,
                                           pressure_resolution=0.0))])
def test_scenario_writer_round_trip(bench, act):
    sc = bench.with_(plant=dataclasses.replace(bench.plant, actuator=act))
    back = scenario_from_dict(tomllib.loads(scenario_to_toml(sc)))
    assert back.plant.actuator == act
    assert back.to_dict() == sc.to_dict()
    assert scenario_from_dict(sc.to_dict()).plant.actuator == act  # and a run's metrics.json


@pytest.mark.parametrize("table, key", [
    ({"type": "lag", "time_constant": -0.01}, "plant.actuator.time_constant"),
    ({"type": "lag", "time_constant": 0.0}, "plant.actuator.time_constant"),
    ({"type": "lag", "deadband": 20.0}, "plant.actuator.deadband"),
    ({"type": "ideal", "torque_per_volt": 0.0}, "plant.actuator.torque_per_volt"),
    ({"type": "hydraulic", "bulk_modulus": 0.0}, "plant.actuator.bulk_modulus"),
    ({"type": "hydraulic", "bulk_modulus": -7e8}, "plant.actuator.bulk_modulus"),
    ({"type": "hydraulic", "supply_pressure": 0.0}, "plant.actuator.supply_pressure"),
    ({"type": "hydraulic", "valve": {"rated_flow": -1.0}}, "plant.actuator.valve.rated_flow"),
    ({"type": "hydraulic", "joints": [{"type": "rotary"}, {"type": "rotary"},
                                      {"type": "cylinder", "area_a": 0.0}]},
     "plant.actuator.joints[2].area_a"),
    ({"type": "hydraulic", "joints": [{"type": "rotary", "dead_volume": 0.0}, {}, {}]},
     "plant.actuator.joints[0].dead_volume"),
    ({"type": "hydraulic", "joints": [{}, {}]}, "plant.actuator.joints"),
    ({"type": "hydraulic", "joints": [{"type": "vane"}, {}, {}]}, "plant.actuator.joints[0].type"),
    ({"type": "hydraulic", "joints": [{"stroke": 0.1, "bore": 1.0}, {}, {}]},
     "plant.actuator.joints[0].bore"),
    ({"type": "lag", "supply_pressure": 1.0}, "plant.actuator.supply_pressure"),
    ({"type": "pneumatic"}, "plant.actuator.type"),
    ({"type": "hydraulic", "relief_pressure": 0.0}, "plant.actuator.relief_pressure"),
    ({"type": "hydraulic", "relief_pressure": -1e5}, "plant.actuator.relief_pressure"),
    ({"type": "hydraulic", "relief_pressure": 80e5}, "plant.actuator.relief_pressure"),
    ({"type": "hydraulic", "valve": {"null_leakage": -1e-6}},
     "plant.actuator.valve.null_leakage"),
    ({"type": "ideal", "force_loop": {}}, "plant.actuator.force_loop"),
    ({"force_loop": {"gain": 0.1}}, "plant.actuator.force_loop"),
    ({"type": "lag", "force_loop": {}}, "plant.actuator.force_loop"),
    ({"type": "hydraulic", "force_loop": {"gain": "nan"}}, "plant.actuator.force_loop.gain"),
    ({"type": "hydraulic", "force_loop": {"gain": [0.1, "inf", 0.1]}},
     "plant.actuator.force_loop.gain"),
    ({"type": "hydraulic", "force_loop": {"gain": 0.0}}, "plant.actuator.force_loop.gain"),
    ({"type": "hydraulic", "force_loop": {"velocity_feedforward": 1}},
     "plant.actuator.force_loop.velocity_feedforward"),
    ({"type": "hydraulic", "force_loop": {"phase_margin_deg": 95.0}},
     "plant.actuator.force_loop.phase_margin_deg"),
    ({"type": "hydraulic", "force_loop": {"kp": 1.0}}, "plant.actuator.force_loop.kp"),
    ({"type": "hydraulic", "torque_per_volt": 5.0, "force_loop": {}},
     "plant.actuator.torque_per_volt"),
])
def test_bad_actuator_keys_are_named(bench, table, key):
    with pytest.raises(ScenarioError) as ei:
        scenario_from_dict(_doc(bench, table))
    assert ei.value.key == key, str(ei.value)
    assert key in str(ei.value)


def test_the_documented_defaults_reach_the_loop(bench):
    """The file's [plant.actuator] is the documented bench (docs/digital.md)."""
    act = bench.plant.actuator
    assert isinstance(act, HydraulicActuator)
    ap = HYD_PARAMS.unpack(3, act.compile(3))
    stall = [7e-6 * 70e5, 7e-6 * 70e5, 0.025 * math.pi / 4 * 0.02 ** 2 * 70e5]  # N.m
    np.testing.assert_allclose(ap["ktv"], np.array(stall) / 10.0, rtol=1e-12)


def test_the_default_actuator_is_not_written(bench):
    """A scenario without an actuator writes (and saves) the same table as before."""
    sc = bench.with_(plant=dataclasses.replace(bench.plant, actuator=IdealActuator()))
    assert "actuator" not in sc.to_dict()["plant"]
    assert scenario_from_dict(sc.to_dict()).plant.actuator == IdealActuator()
    assert "actuator" in bench.to_dict()["plant"]
