"""The compiled closed loop: RK4 order, zero-order hold, input checks, failures, BC acceptance,
result files."""

import dataclasses
import json
import math
import re

import numpy as np
import pytest

from ftoc import SimConfig, SimulationError, simulate
from ftoc.controllers import BC, FBCST, Proposed
from ftoc.observers import NESO
from ftoc.paper import paper_scenario
from ftoc.plant import MeasurementNoise
from ftoc.reference import Reference
from ftoc.result import Result

N_SIGNALS = ("q", "qd", "y", "xd", "e", "el", "eu", "u_cmd", "u_sat", "tau", "delta", "x3",
             "z", "alpha1", "xhat1", "xhat2", "xhat3", "volts", "p1", "p2", "e_min", "e_max",
             "u_cmd_min", "u_cmd_max", "tau_min", "tau_max")
COMPONENT = re.compile(r"\((?:q|qd|xhat[123])\[[123]\]\)|joint [123]")


def _paper_xd(t):
    """Section IV reference (notes.md), in rad, written independently of ftoc.reference."""
    w = 2 * math.pi * 0.5
    t = np.asarray(t)[:, None]
    deg = np.hstack([45 * np.sin(w * t), 22.5 * np.sin(w * t + 0.5) + 30,
                     30 * np.sin(w * t + 0.5) + 45])
    return np.radians(deg)


# --- RK4 order -----------------------------------------------------------------------------
def _trajectory(dt, timing, T=0.5, Ts=None):
    """BC on the paper's arm, no saturation (smooth right-hand side), logged every 2^-7 s."""
    xd0 = tuple(_paper_xd([0.0])[0])
    sc = paper_scenario("BC", sim=SimConfig(duration=T, dt=dt, timing=timing, sample_period=Ts,
                                            log_every=round(2.0**-7 / dt)))
    sc = sc.with_(q0=xd0, plant=dataclasses.replace(
        sc.plant, saturation=math.inf, noise=MeasurementNoise(hold=T)))
    s = simulate(sc).signals
    assert np.allclose(s["t"], np.arange(len(s["t"])) * 2.0**-7, rtol=0, atol=1e-15)
    return np.hstack([s["q"], s["qd"]])


@pytest.mark.parametrize("timing", ["continuous", "sampled"])
def test_rk4_fourth_order(timing):
    """Sup-norm error over the trajectory against a dt/64 run falls by ~16 per halving."""
    h = 2.0**-12
    Ts = h if timing == "sampled" else None  # the hold period stays fixed as dt shrinks
    ref = _trajectory(h / 64, timing, Ts=Ts)
    errs = np.array([np.abs(_trajectory(h / 2**k, timing, Ts=Ts) - ref).max()
                     for k in range(3)])
    ratios = errs[:-1] / errs[1:]
    assert np.all(errs > 1e-13), f"errors at round-off level, the test is blind: {errs}"
    assert np.all((ratios > 12) & (ratios < 20)), f"errors {errs}, ratios {ratios}"


# --- zero-order hold -------------------------------------------------------------------------
def test_sampled_holds_command_over_each_period(short_scenario):
    dt, Ts = 1e-4, 1e-3
    sc = short_scenario("BC", duration=0.05, dt=dt, timing="sampled", sample_period=Ts,
                        log_every=1)
    s = simulate(sc).signals
    sub = round(Ts / dt)
    nblocks = (len(s["t"]) - 1) // sub
    for name in ("u_cmd", "u_sat", "tau"):
        u = s[name]
        for b in range(nblocks):
            block = u[b * sub:(b + 1) * sub]
            np.testing.assert_array_equal(block, np.broadcast_to(block[0], block.shape),
                                          err_msg=f"{name} not held over block {b}")
        starts = u[::sub]
        assert np.all(np.any(starts[1:] != starts[:-1], axis=1)), f"{name} never updated"
    # the state itself evolves inside each period
    assert np.all(np.any(np.diff(s["qd"], axis=0) != 0, axis=1))


def test_continuous_command_changes_every_step(short_scenario):
    s = simulate(short_scenario("BC", duration=0.01, dt=1e-4, log_every=1)).signals
    assert np.all(np.any(np.diff(s["u_cmd"], axis=0) != 0, axis=1))


# --- bad input -------------------------------------------------------------------------------
def _xd0():
    return _paper_xd([0.0])[0]


BAD_SCENARIOS = [
    (dict(q0=(0.0, 0.4)), "initial.q0"),
    (dict(q0=(0.0, 0.4, 0.5, 0.1)), "initial.q0"),
    (dict(q0=(0.0, math.nan, 0.5)), "initial.q0"),
    (dict(q0=(math.inf, 0.4, 0.5)), "initial.q0"),
    (dict(qd0=(0.0, 0.0)), "initial.qd0"),
    (dict(qd0=(0.0, math.nan, 0.0)), "initial.qd0"),
    (dict(sim=SimConfig(duration=0.02005, dt=1e-4)), "sim.duration"),
    (dict(sim=SimConfig(duration=0.02, dt=0.0)), "sim.dt"),
    (dict(sim=SimConfig(duration=0.02, dt=-1e-4)), "sim.dt"),
    (dict(sim=SimConfig(duration=0.02, dt=math.nan)), "sim.dt"),
    (dict(sim=SimConfig(duration=0.02, dt=1e-4, timing="sampled", sample_period=1.5e-4)),
     "sim.sample_period"),
    (dict(sim=SimConfig(duration=0.02, dt=1e-4, timing="sampled", sample_period=0.0)),
     "sim.sample_period"),
    (dict(sim=SimConfig(duration=0.02, dt=1e-4, timing="sampled")), "sim.sample_period"),
    (dict(sim=SimConfig(duration=0.02, dt=1e-4, timing="adaptive")), "sim.timing"),
    (dict(sim=SimConfig(duration=0.02, dt=1e-4, log_every=0)), "sim.log_every"),
    (dict(controller=BC(K1=0.0)), "controller.K1"),
    (dict(controller=BC(K1=(45.0, -1.0, 60.0))), "controller.K1"),
    (dict(controller=BC(K2=-75.0)), "controller.K2"),
    (dict(controller=FBCST(K10=0.0)), "controller.K10"),
    (dict(controller=FBCST(K11=-30.0)), "controller.K11"),
    (dict(controller=FBCST(K20=0.0)), "controller.K20"),
    (dict(controller=FBCST(K21=(60.0, 0.0, 60.0))), "controller.K21"),
    (dict(controller=Proposed(observer=NESO(gamma=0.0))), "observer.gamma"),
    (dict(controller=FBCST(beta=0.0)), "beta"),
    (dict(controller=FBCST(beta=1.0)), "beta"),
    (dict(controller=FBCST(beta=1.3)), "beta"),
    (dict(controller=FBCST(beta=-0.5)), "beta"),
    (dict(controller=Proposed(beta=1.0)), "beta"),
]


@pytest.mark.parametrize("changes, word", BAD_SCENARIOS)
def test_bad_input_rejected_before_run(short_scenario, forbid_run, changes, word):
    sc = short_scenario("BC")
    if "sim" in changes:  # keep the conftest's noise hold a multiple of dt
        changes = dict(changes, sim=dataclasses.replace(changes["sim"], rms_window=(0.0, None)))
    with pytest.raises(ValueError, match=re.escape(word)):
        simulate(sc.with_(**changes))


def test_bad_saturation_rejected_before_run(short_scenario, forbid_run):
    sc = short_scenario("BC")
    for sat in (0.0, -2000.0):
        with pytest.raises(ValueError, match="saturation"):
            simulate(sc.with_(plant=dataclasses.replace(sc.plant, saturation=sat)))


@pytest.mark.parametrize("joint, offset", [(1, 0.9), (2, -1.0), (3, 0.81)])
def test_initial_error_outside_bounds_names_joint(short_scenario, forbid_run, joint, offset):
    q0 = _xd0().copy()  # paper bound at t = 0: |e| < 0.805 rad
    q0[joint - 1] += offset
    with pytest.raises(ValueError, match=rf"joint {joint}\b"):
        simulate(short_scenario("FBCST").with_(q0=tuple(q0)))


def test_initial_error_inside_bounds_accepted(short_scenario):
    q0 = _xd0() + np.array([0.8, -0.8, 0.8])
    assert simulate(short_scenario("BC").with_(q0=tuple(q0))).ok


# --- numerical failure -----------------------------------------------------------------------
def _diverging(timing, Ts, dt):
    """BC without saturation: unstable at a 5 ms hold (K2 Ts / M33 ~ 19) or a too large RK4 step."""
    sc = paper_scenario("BC", sim=SimConfig(duration=1.0, dt=dt, timing=timing,
                                            sample_period=Ts))
    return sc.with_(plant=dataclasses.replace(sc.plant, saturation=math.inf))


def test_nan_stops_run_with_time_and_component(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sc = _diverging("sampled", 5e-3, 1e-4)
    with pytest.raises(SimulationError) as info:
        simulate(sc)
    msg = str(info.value)
    res = info.value.result
    assert res is not None and not res.ok
    assert res.metrics["status"] != "ok"
    m = re.search(r"t = ([0-9.eE+-]+) s", msg)
    assert m, msg
    t_fail = float(m.group(1))
    assert 0.0 < t_fail < sc.sim.duration
    assert t_fail == pytest.approx(res.metrics["failure"]["time"], rel=1e-5)
    assert COMPONENT.search(msg), f"no component named in: {msg}"
    # what was logged before the failure is finite and ends at the failure
    s = res.signals
    assert s["t"][-1] <= t_fail + 1e-12
    assert np.all(np.isfinite(s["q"])) and np.all(np.isfinite(s["qd"]))
    assert res.metrics["steps"] < round(sc.sim.duration / sc.sim.dt)
    # no result file is written anywhere
    assert list(tmp_path.iterdir()) == []
    # the same run without raising hands back the partial result
    res2 = simulate(sc, raise_on_failure=False)
    assert not res2.ok and res2.failure_message() == msg


@pytest.mark.parametrize("timing, Ts, dt", [
    pytest.param("continuous", None, 1e-3),
    pytest.param("sampled", 2e-3, 1e-4),
])
def test_every_divergence_names_a_component(timing, Ts, dt):
    with pytest.raises(SimulationError) as info:
        simulate(_diverging(timing, Ts, dt))
    assert COMPONENT.search(str(info.value)), str(info.value)


# --- BC acceptance on the paper scenario -----------------------------------------------------
@pytest.fixture(scope="module")
def paper_bc():
    sc = paper_scenario("BC")  # continuous, noise off, true model = nominal, 30 s at 1e-4
    assert sc.sim.duration == 30.0 and sc.sim.dt == 1e-4 and sc.sim.timing == "continuous"
    assert sc.plant.noise.power == 0.0 and sc.plant.robot == sc.robot
    return sc, simulate(sc)


def test_bc_paper_rms(paper_bc):
    sc, res = paper_bc
    assert res.ok
    assert res.metrics["steps"] == 300000
    rms = np.array(res.metrics["rms"])
    assert np.all((rms > 1e-3) & (rms < 1e-2)), rms
    np.testing.assert_allclose(res.metrics["rms_deg"], np.degrees(rms), rtol=1e-12)
    # the logged reference is the paper's; the RMS agrees with one from the logged error
    s = res.signals
    np.testing.assert_allclose(s["xd"], _paper_xd(s["t"]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(s["e"], s["q"] - s["xd"], rtol=0, atol=1e-15)
    w = (s["t"] >= 0.1 - 1e-9) & (s["t"] <= 30.0 + 1e-9)
    rms_log = np.sqrt(np.mean((s["q"][w] - _paper_xd(s["t"][w])) ** 2, axis=0))
    np.testing.assert_allclose(rms, rms_log, rtol=1e-3)


def test_bc_paper_no_saturation_after_first_second(paper_bc):
    sc, res = paper_bc
    s = res.signals
    late = s["t"] > 1.0
    assert np.abs(s["u_cmd"][late]).max() < 2000.0
    # every step, not only the logged ones: all saturated steps of the 30 s run happen in
    # its first second (the two runs coincide there)
    first = simulate(sc.with_(sim=dataclasses.replace(sc.sim, duration=1.0)))
    n30 = np.array(res.metrics["saturation_fraction"]) * (res.metrics["steps"] + 1)
    n1 = np.array(first.metrics["saturation_fraction"]) * (first.metrics["steps"] + 1)
    np.testing.assert_allclose(n30, n1, rtol=0, atol=1e-6)


# --- result files ----------------------------------------------------------------------------
def _json_normal(obj):
    """What a JSON round trip of ``obj`` should give (tuples to lists, nan/inf to strings)."""
    if isinstance(obj, dict):
        return {str(k): _json_normal(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_normal(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return "nan" if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


def test_logged_grid(short_scenario):
    sc = short_scenario("Proposed", duration=0.03, dt=1e-4, log_every=7)
    res = simulate(sc)
    s = res.signals
    nlog = 300 // 7 + 1
    np.testing.assert_allclose(s["t"], np.arange(nlog) * 7e-4, rtol=0, atol=1e-15)
    for name in N_SIGNALS:
        assert s[name].shape == (nlog, 3), name
    assert np.all(np.isfinite(s["xhat3"]))


def test_save_load_round_trip(tmp_path, short_scenario):
    sc = short_scenario("Proposed", duration=0.05, dt=1e-4, log_every=3)
    sc = sc.with_(plant=dataclasses.replace(sc.plant, noise=MeasurementNoise(
        power=57e-8, hold=0.01, seed=2, unit="deg")),
        reference=Reference.paper(0.5))
    res = simulate(sc)
    out = tmp_path / "run"
    res.save(out)
    res.save(out)  # overwriting is fine
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "signals.npz"]
    back = Result.load(out)
    assert set(back.signals) == set(res.signals) == {"t", *N_SIGNALS}
    for k, v in res.signals.items():
        np.testing.assert_array_equal(back.signals[k], v, err_msg=k)
    assert back.metrics == _json_normal(res.metrics)
    doc = json.loads((out / "metrics.json").read_text())
    assert set(doc) >= {"metrics", "scenario"}
    assert doc["scenario"] == _json_normal(sc.to_dict())
    assert back.scenario == doc["scenario"]
    # the scenario dict carries what is needed to know the run
    scen = doc["scenario"]
    assert scen["controller"]["type"] == "proposed"
    assert scen["plant"]["noise"] == {"power": 57e-8, "hold": 0.01, "seed": 2, "unit": "deg"}
    assert scen["plant"]["robot"]["mass_model"] == "point"
    assert scen["sim"]["dt"] == 1e-4 and scen["sim"]["duration"] == 0.05
    assert scen["initial"]["q0"] == list(sc.q0)
