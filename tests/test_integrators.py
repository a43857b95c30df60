"""The error-controlled integrators of the native engine (Dormand-Prince 5(4), Rodas4).

Orders on a smooth closed loop, error control tracking the tolerance, the stiff method on a
stiff (linear to rounding) closed loop, breakpoints hit exactly, the uniform output grid,
agreement with RK4 on Section IV, and the named errors.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ftoc import BC, Plant, Scenario, SimConfig, simulate
from ftoc.engines.adaptive import breakpoints
from ftoc.funnel import ExponentialBound, Funnel
from ftoc.paper import paper_scenario, reproduction_scenario
from ftoc.plant import ActuatorFault, ForceProfile, MeasurementNoise
from ftoc.reference import Reference
from ftoc.robots import Arm3

WIDE = Funnel.exponential(ExponentialBound(2.0, 1.0, 0.5))  # far away: no constraint acts


def _smooth(duration=0.4, **sim):
    """A smooth, mildly stiff closed loop: BC with soft gains on the paper's arm (no
    fractional powers, no noise, no switches)."""
    ref = Reference.sines(offset=[0.2, 0.5, 0.8], amplitude=[0.3, 0.2, 0.25],
                          frequency_hz=[0.7, 0.5, 0.9])
    return Scenario(robot=Arm3(), plant=Plant(robot=Arm3()), reference=ref, funnel=WIDE,
                    controller=BC(K1=3.0, K2=(2.0, 1.0, 0.5)), q0=(0.25, 0.45, 0.9),
                    sim=SimConfig(duration=duration, dt=1e-4, rms_window=(0.0, None),
                                  log_every=4000, **sim))


def _final(res):
    return np.concatenate([res.signals["q"][-1], res.signals["qd"][-1]])


@pytest.fixture(scope="module")
def smooth_reference():
    """The smooth loop's final state by RK4 at dt = 1e-5 (error ~ 1e-18)."""
    sc = _smooth()
    return _final(simulate(sc.with_(sim=dataclasses.replace(sc.sim, dt=1e-5,
                                                            log_every=40000))))


@pytest.mark.parametrize("integrator,order,hs", [
    ("dopri5", 5, (0.005, 0.0025, 0.00125)),
    # at 1.25e-3 the forward-difference Jacobian's error (5e-11) ends Rodas4's fourth order
    ("rodas4", 4, (0.02, 0.01, 0.005)),
])
def test_error_falls_at_the_method_order(integrator, order, hs, smooth_reference):
    """Fixed steps (max_step = min_step = h, tolerances at their loosest so that every step
    is accepted): halving h divides the global error by 2^order (measured: dopri5 5.31,
    5.22; rodas4 4.14, 4.02)."""
    errs = []
    for h in hs:
        sc = _smooth()
        sc = sc.with_(sim=dataclasses.replace(sc.sim, integrator=integrator, rtol=1.0, atol=1.0,
                                              max_step=h, min_step=h))
        errs.append(np.max(np.abs(_final(simulate(sc)) - smooth_reference)))
    rates = [math.log2(errs[i] / errs[i + 1]) for i in range(len(errs) - 1)]
    assert all(abs(r - order) < 0.5 for r in rates), (errs, rates)


@pytest.mark.parametrize("integrator", ["dopri5", "rodas4"])
def test_error_control_tracks_the_tolerance(integrator, smooth_reference):
    errs = []
    for tol in (1e-3, 1e-5, 1e-7):
        sc = _smooth()
        sc = sc.with_(sim=dataclasses.replace(sc.sim, integrator=integrator, rtol=tol,
                                              atol=tol, min_step=0.0))
        errs.append(np.max(np.abs(_final(simulate(sc)) - smooth_reference)))
    assert errs[0] > errs[1] > errs[2]
    for tol, e in zip((1e-3, 1e-5, 1e-7), errs, strict=True):
        assert e < 50 * tol, (tol, e)


def _one_step(method, h):
    """One trial step of ``method`` from the smooth loop's initial state, and the exact
    solution there (scipy's DOP853 at rtol 1e-13 on the same compiled right-hand side).

    Returns ``(X_new, estimate, exact)``; the embedded solution is ``X_new - estimate``.
    """
    from scipy.integrate import solve_ivp

    from ftoc.engines import adaptive
    from ftoc.loop import prepare
    from ftoc.plant import force_at

    pr = prepare(_smooth())
    d, m = pr.new_data(), pr.model
    force_at(m.force_t, m.force_v, 0.0, d.f)
    adaptive._rhs(0.0, 0.0, d.X, d.F0, 0, m, d)
    if method == "rodas4":
        assert adaptive._jacobian(0.0, 0.0, 0, m, d)[0] == 0
        st, _ = adaptive._rodas4_step(0.0, h, 0.0, 0, m, d)
    else:
        st, _ = adaptive._dopri5_step(0.0, h, 0.0, 0, m, d)
    assert st == 0
    x_new, est = d.Xn.copy(), d.Xe.copy()
    out = np.zeros_like(pr.x0)

    def f(t, x):
        adaptive._rhs(t, 0.0, np.ascontiguousarray(x), out, 0, m, d)
        return out.copy()

    exact = solve_ivp(f, (0.0, h), pr.x0.copy(), method="DOP853", rtol=1e-13,
                      atol=1e-15).y[:, -1]
    return x_new, est, exact


@pytest.mark.parametrize("integrator", ["dopri5", "rodas4"])
def test_embedded_estimate_tracks_the_true_local_error(integrator):
    """The estimate ``X_new - X_embedded`` of one step equals the embedded solution's true
    error (to 15 %, parallel to it) and bounds the propagated solution's error, which is
    far smaller.  Measured, h = 0.01 and 0.005: |estimate| / |true error of the embedded
    solution| 1.14, 1.07 (dopri5) and 1.06, 1.03 (rodas4); the propagated solution's error
    0.12, 0.07 (dopri5) and 0.06, 0.02 (rodas4) of the estimate."""
    for h in (0.01, 0.005):
        x_new, est, exact = _one_step(integrator, h)
        low = x_new - est - exact  # the embedded (lower-order) solution's true error
        ratio = np.linalg.norm(est) / np.linalg.norm(low)
        cos = -np.dot(est, low) / (np.linalg.norm(est) * np.linalg.norm(low))
        assert 0.9 < ratio < 1.15 and cos > 0.999, (h, ratio, cos)
        assert np.linalg.norm(x_new - exact) < 0.2 * np.linalg.norm(est), h


def test_stiff_method_takes_far_fewer_steps_on_a_stiff_loop():
    """Zero gravity, a constant reference, errors of 1e-6 rad: BC's closed loop is linear to
    rounding, e1' = e2 - K1 e1, M e2' = -K2 e2 - e1, with K1 = 1 and K2 = 1e5 M_33: its
    eigenvalues span -1 to about -1e5.  Both methods meet the tolerance; the explicit one
    needs a step under its stability limit 3.3e-5 s."""
    arm = Arm3(g=0.0)
    q_ref = np.array([0.3, 0.4, 0.5])
    M = arm.mass(q_ref)
    K2 = 1e5 * M[2, 2]
    ref = Reference.sines(offset=q_ref, amplitude=[0.0, 0.0, 0.0], frequency_hz=1.0)
    sc = Scenario(robot=arm, plant=Plant(robot=arm), reference=ref, funnel=WIDE,
                  controller=BC(K1=1.0, K2=K2), q0=tuple(q_ref + 1e-6),
                  sim=SimConfig(duration=2.0, dt=1e-4, rms_window=(0.0, None),
                                log_every=20000, min_step=0.0))
    # the linearisation's eigenvalues, from the closed-form law (M0 = M, C0 q' ~ 0)
    n = 3
    A = np.block([[-np.eye(n), np.eye(n)], [-np.linalg.inv(M), -K2 * np.linalg.inv(M)]])
    lam = np.linalg.eigvals(A).real
    assert lam.max() == pytest.approx(-1.0, rel=1e-3) and lam.min() < -9e4
    # the exact solution of the linear system: e1(0) = 1e-6, e2(0) = qd - alpha1 = K1 e1
    from scipy.linalg import expm

    x0 = np.concatenate([np.full(n, 1e-6), np.full(n, 1e-6)])
    exact = expm(A * 2.0) @ x0
    runs = {}
    for integ in ("dopri5", "rodas4"):
        s = sc.with_(sim=dataclasses.replace(sc.sim, integrator=integ, rtol=1e-6, atol=1e-12))
        runs[integ] = simulate(s)
        e1 = runs[integ].signals["e"][-1]
        np.testing.assert_allclose(e1, exact[:n], rtol=1e-3, atol=1e-12)
    steps = {k: r.metrics["accepted_steps"] for k, r in runs.items()}
    assert steps["dopri5"] > 2.0 / 3.4e-5 * 0.9  # held at its stability limit
    assert steps["rodas4"] * 100 < steps["dopri5"], steps


def test_breakpoints_contain_every_switch_and_nothing_is_stepped_over():
    bp, row, flag = breakpoints(nsteps=1000, dt=1e-3, sub=0, hold_steps=100, noisy=True,
                                force_times=[0.12345, 0.5], onset=0.3333,
                                rms_t0=0.1, rms_t1=0.75)
    for t in (0.0, 0.12345, 0.5, 0.3333, 0.1, 0.75, 1.0, *np.arange(11) * 0.1):
        assert np.min(np.abs(bp - t)) == 0.0 or np.min(np.abs(bp - t)) < 1e-15, t
    assert np.all(np.diff(bp) > 0) and bp[-1] == 1.0
    # the noise sample of each interval is the one of its start
    assert row[np.searchsorted(bp, 0.12345)] == 1 and row[np.searchsorted(bp, 0.5)] == 5
    assert not flag.any()
    _, _, flag = breakpoints(nsteps=1000, dt=1e-3, sub=5, hold_steps=1001, noisy=False,
                             force_times=[], onset=0.0, rms_t0=0.0, rms_t1=1.0)
    assert flag.sum() == 201


@pytest.mark.parametrize("integrator", ["dopri5", "rodas4"])
def test_switches_off_the_grid_are_hit_exactly(integrator):
    """A 60 N force and a fault at times that are not multiples of the run's dt (2^-13 s) but
    are of the fine RK4 reference's (2^-20 s, exact in binary): the error-controlled run
    matches the reference to its tolerance; stepping over either switch, as RK4 at dt does
    (it switches at the next step start), costs orders of magnitude more."""
    fine = 2.0**-20
    sc = _smooth()
    ts, onset = 12345 * fine, 25001 * fine
    plant = dataclasses.replace(sc.plant, force=ForceProfile.step((0.0, 0.0, 60.0), ts),
                                fault=ActuatorFault(factor=0.5, onset=onset))
    sim = SimConfig(duration=400 * 2.0**-13, dt=2.0**-13, log_every=400,
                    rms_window=(0.0, None))
    sc = sc.with_(plant=plant, sim=sim)
    ref = simulate(sc.with_(sim=dataclasses.replace(sim, dt=fine, log_every=51200)))
    res = simulate(sc.with_(sim=dataclasses.replace(sim, integrator=integrator, rtol=1e-9,
                                                    atol=1e-11, min_step=0.0)))
    err = np.max(np.abs(_final(res) - _final(ref)))
    assert err < 1e-7
    rk4 = simulate(sc)
    assert np.max(np.abs(_final(rk4) - _final(ref))) > 100 * err


def test_noise_holds_and_rms_window_are_hit_exactly(monkeypatch):
    """Noise held for 40 dt (sigma 2 mrad) and an RMS window whose ends are off the dt grid
    (on the fine reference's): the error-controlled runs match RK4 at 2^-20 s (measured:
    final state 1e-10 rad, RMS 5e-6 relative, the reference's rectangle rule).  Negative
    controls: the same runs with the hold boundaries or the window ends taken out of the
    breakpoints (a step then straddles them) are off by 2e-3 rad and 2e-4, or 2e-3 in the
    RMS; RK4 at dt, which rounds the window to its grid, by 5e-4."""
    import ftoc.engines.native as native

    fine, dt = 2.0**-20, 2.0**-13
    sc = _smooth()
    hold = 40 * dt
    plant = dataclasses.replace(sc.plant, noise=MeasurementNoise(power=(2e-3) ** 2 * hold,
                                                                 hold=hold, seed=5))
    sim = SimConfig(duration=400 * dt, dt=dt, log_every=400,
                    rms_window=(1111 * fine, 40001 * fine))
    sc = sc.with_(plant=plant, sim=sim)
    ref = simulate(sc.with_(sim=dataclasses.replace(sim, dt=fine, log_every=51200)))
    rms_ref = np.array(ref.metrics["rms"])

    def deviation(res):
        return (np.max(np.abs(_final(res) - _final(ref))),
                np.max(np.abs(np.array(res.metrics["rms"]) / rms_ref - 1)))

    assert deviation(simulate(sc))[1] > 2e-4  # RK4 at dt: the window rounded to the grid
    exact = native.breakpoints

    def no_holds(nsteps, dt, sub, hold_steps, noisy, *rest):
        bp, _, flag = exact(nsteps, dt, sub, hold_steps, False, *rest)
        holds = np.arange(0, nsteps + 1, hold_steps) * dt
        return bp, (np.searchsorted(holds, bp, side="right") - 1).astype(np.int64), flag

    def no_window(nsteps, dt, sub, hold_steps, noisy, force_times, onset, t0, t1, extra=()):
        # neither the RMS window nor the metrics window (by default the same) as breakpoints
        return exact(nsteps, dt, sub, hold_steps, noisy, force_times, onset, 0.0, nsteps * dt)

    for integrator in ("dopri5", "rodas4"):
        s = sc.with_(sim=dataclasses.replace(sim, integrator=integrator, rtol=1e-9,
                                             atol=1e-11, min_step=0.0))
        dx, drms = deviation(simulate(s))
        assert dx < 1e-8 and drms < 2e-5, (integrator, dx, drms)
        monkeypatch.setattr(native, "breakpoints", no_holds)
        dx_h, drms_h = deviation(simulate(s))
        monkeypatch.setattr(native, "breakpoints", no_window)
        drms_w = deviation(simulate(s))[1]
        monkeypatch.setattr(native, "breakpoints", exact)
        assert dx_h > 1e-4 and drms_h > 5 * drms and drms_w > 5 * drms, (dx_h, drms_h, drms_w)


def test_output_grid_is_the_rk4_grid():
    sc = paper_scenario("FBCST", sim=SimConfig(duration=0.3, log_every=7))
    a = simulate(sc)
    b = simulate(sc.with_(sim=dataclasses.replace(sc.sim, integrator="dopri5")))
    np.testing.assert_array_equal(a.signals["t"], b.signals["t"])
    # the same trajectory: against RK4 at 1e-5 (RK4 at 1e-4 is itself 2e-5 rad off in
    # FBCST's initial transient, where the command is 1000 N.m)
    fine = simulate(sc.with_(sim=dataclasses.replace(sc.sim, dt=1e-5, log_every=70)))
    np.testing.assert_allclose(fine.signals["t"], b.signals["t"], rtol=1e-12)
    np.testing.assert_allclose(b.signals["q"], fine.signals["q"], atol=1e-6)
    assert np.max(np.abs(a.signals["q"] - fine.signals["q"])) > 1e-5


@pytest.mark.parametrize("name", ["BC", "FBCST", "Proposed"])
@pytest.mark.parametrize("integrator,rtol", [("dopri5", 1e-6), ("rodas4", 1e-4)])
def test_section_iv_agrees_with_rk4_at_1e_5(name, integrator, rtol):
    """3 s of the reproduction scenario (noise, payload, fault) with its force moved to
    1.5 s: RMS within 1 % of RK4 at dt = 1e-5 and the same verdicts."""
    sc = reproduction_scenario(name, sim=SimConfig(duration=3.0))
    sc = sc.with_(plant=dataclasses.replace(sc.plant, force=dataclasses.replace(
        sc.plant.force, times=(1.5,))))
    ref = simulate(sc.with_(sim=dataclasses.replace(sc.sim, dt=1e-5, log_every=100)))
    res = simulate(sc.with_(sim=dataclasses.replace(sc.sim, integrator=integrator, rtol=rtol,
                                                    atol=rtol * 1e-2)))
    np.testing.assert_allclose(res.metrics["rms"], ref.metrics["rms"], rtol=0.01)
    assert ((np.array(res.metrics["violation_time"]) > 0).tolist()
            == (np.array(ref.metrics["violation_time"]) > 0).tolist())
    np.testing.assert_allclose(res.metrics["violation_time"], ref.metrics["violation_time"],
                               rtol=0.02, atol=2e-3)
    assert res.metrics["integrator"] == integrator and res.metrics["accepted_steps"] > 0


def test_sampled_timing_with_an_adaptive_plant():
    sc = reproduction_scenario("Proposed", sim=SimConfig(duration=1.0, timing="sampled",
                                                         sample_period=2e-4))
    a = simulate(sc)
    b = simulate(sc.with_(sim=dataclasses.replace(sc.sim, integrator="dopri5", rtol=1e-8,
                                                  atol=1e-10, min_step=0.0)))
    np.testing.assert_allclose(b.metrics["rms"], a.metrics["rms"], rtol=2e-3)
    np.testing.assert_allclose(b.signals["u_cmd"], a.signals["u_cmd"], rtol=1e-3, atol=1e-3)


def test_dense_output_coefficients_are_scipys():
    """The Dormand-Prince tableau and Shampine's dense output, against scipy's RK45."""
    from scipy.integrate._ivp.rk import RK45

    from ftoc.engines import adaptive

    np.testing.assert_allclose(adaptive._DP_P, RK45.P, rtol=1e-15, atol=1e-16)
    np.testing.assert_allclose(adaptive._DP_A[1:6, :5], RK45.A[1:], rtol=1e-15)
    np.testing.assert_allclose(adaptive._DP_B[:6], RK45.B, rtol=1e-15)
    np.testing.assert_allclose(adaptive._DP_E, -RK45.E, rtol=1e-15, atol=1e-18)
    np.testing.assert_allclose(adaptive._DP_C[:6], RK45.C, rtol=1e-15)


@pytest.mark.parametrize("sim,match", [
    (dict(integrator="euler"), "sim.integrator must be one of"),
    (dict(integrator="dopri5", rtol=0.0), "sim.rtol must satisfy 0 < rtol <= 1"),
    (dict(integrator="dopri5", atol=2.0), "sim.atol must satisfy 0 < atol <= 1"),
    (dict(integrator="rodas4", rtol=math.nan), "sim.rtol"),
    (dict(max_step=1e-3), "sim.max_step is only used by the error-controlled"),
    (dict(integrator="dopri5", max_step=-1.0), "sim.max_step must be finite and > 0"),
    (dict(integrator="dopri5", min_step=1e-2, max_step=1e-3), "must not exceed"),
])
def test_bad_settings_are_named(sim, match):
    with pytest.raises(ValueError, match=match):
        SimConfig(duration=1.0, **sim).validate()


def test_unsupported_combinations_are_named():
    sc = paper_scenario("FBCST", sim=SimConfig(duration=0.1, rms_window=(0.0, None),
                                               integrator="dopri5"))
    with pytest.raises(ValueError, match="alpha_dot = 'backward'.*dopri5"):
        simulate(sc.with_(controller=dataclasses.replace(sc.controller, alpha_dot="backward")))
    table = Reference.from_callable(
        lambda t: (np.zeros((t.size, 3)) + [0.0, 0.4, 0.5], np.zeros((t.size, 3)),
                   np.zeros((t.size, 3)), np.zeros((t.size, 3))), 3)
    with pytest.raises(ValueError, match="tabulated reference"):
        simulate(sc.with_(reference=table, q0=(0.0, 0.4, 0.5)))
    noisy = sc.with_(plant=dataclasses.replace(sc.plant, noise=MeasurementNoise(power=1e-9,
                                                                                hold=0.01)))
    assert simulate(noisy).ok  # noise is supported (its holds are breakpoints)


def test_the_mujoco_engine_refuses_an_error_controlled_integrator():
    """MuJoCo integrates with its own RK4: an error-controlled integrator is refused by name
    instead of being ignored."""
    pytest.importorskip("mujoco")
    from ftoc.errors import ScenarioError

    sc = paper_scenario("BC", sim=SimConfig(duration=0.01, rms_window=(0.0, None),
                                            integrator="rodas4"))
    with pytest.raises(ScenarioError, match="sim.integrator = 'rodas4' cannot run with "
                                            "plant.engine = 'mujoco'"):
        simulate(sc.with_(plant=dataclasses.replace(sc.plant, engine="mujoco")))


def test_the_step_floor_at_the_fractional_powers():
    """FBCST (|x|^beta, beta = 7/9) on 1 s of Section IV with Rodas4 at rtol 1e-4: the floor
    (min_step = dt) takes the steps the error control would shrink at the non-Lipschitz
    crossings, counts them, and halves the step count (measured 581 with 118 floored against
    1,323 without the floor); both runs keep the RMS of RK4 at 1e-5 within 1e-3."""
    sc = reproduction_scenario("FBCST", sim=SimConfig(duration=1.0))
    ref = np.array(simulate(sc.with_(sim=dataclasses.replace(sc.sim, dt=1e-5,
                                                            log_every=100))).metrics["rms"])
    runs = {}
    for floor in (None, 0.0):
        sim = dataclasses.replace(sc.sim, integrator="rodas4", rtol=1e-4, atol=1e-6,
                                  min_step=floor)
        runs[floor] = simulate(sc.with_(sim=sim)).metrics
        np.testing.assert_allclose(runs[floor]["rms"], ref, rtol=1e-3)
    assert runs[0.0]["floored_steps"] == 0 and runs[None]["floored_steps"] > 50
    assert 2 * runs[None]["accepted_steps"] < runs[0.0]["accepted_steps"], runs


@pytest.mark.parametrize("lines,match", [
    ('integrator = "euler"', r"bad\.toml: .*sim\.integrator"),
    ('integrator = "rodas4"\nrtol = 0.0', r"bad\.toml: .*sim\.rtol must satisfy 0 < rtol <= 1"),
    ('integrator = "dopri5"\natol = 1.5', r"bad\.toml: .*sim\.atol must satisfy 0 < atol <= 1"),
    ('max_step = 1e-3', r"bad\.toml: .*sim\.max_step is only used by the error-controlled"),
])
def test_scenario_files_name_the_file_and_the_key(tmp_path, lines, match):
    """The integrator keys of a scenario file: a bad value names the file and the key; good
    ones survive the round trip through the file."""
    from pathlib import Path

    from ftoc.scenario import load_scenario, scenario_to_toml

    text = (Path(__file__).resolve().parents[1] / "scenarios" / "paper_sim.toml").read_text()
    assert text.count("[sim]\n") == 1
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[sim]\n", "[sim]\n" + lines + "\n"))
    with pytest.raises(ValueError, match=match):
        load_scenario(bad)
    good = tmp_path / "good.toml"
    good.write_text(text.replace("[sim]\n", '[sim]\nintegrator = "rodas4"\nrtol = 1e-4\n'
                                             "atol = 1e-6\nmax_step = 0.01\nmin_step = 0.0\n"))
    sim = load_scenario(good).sim
    assert (sim.integrator, sim.rtol, sim.atol, sim.max_step, sim.min_step) == (
        "rodas4", 1e-4, 1e-6, 0.01, 0.0)
    again = tmp_path / "again.toml"
    again.write_text(scenario_to_toml(load_scenario(good)))
    assert load_scenario(again).sim == sim


@pytest.fixture(scope="module")
def bc_outside():
    """3 s of Section IV with BC, the force at 1.5 s and a funnel that has narrowed by then
    (rate 4 1/s instead of 0.4; BC does not use it): joints 2 and 3 leave the bounds for
    1.15 s and 0.095 s.  With the paper's funnel the 3 s run never leaves them."""
    sc = reproduction_scenario("BC", sim=SimConfig(duration=3.0))
    sc = sc.with_(plant=dataclasses.replace(sc.plant, force=dataclasses.replace(
        sc.plant.force, times=(1.5,))), funnel=Funnel.exponential(
            ExponentialBound(rho0=0.805, rho_inf=5e-3, rate=4.0)))
    ref = simulate(sc.with_(sim=dataclasses.replace(sc.sim, dt=1e-5, log_every=100)))
    return sc, ref.metrics


@pytest.mark.parametrize("integrator,rtol", [("dopri5", 1e-6), ("rodas4", 1e-4)])
def test_violation_time_is_integrated_over_time(bc_outside, integrator, rtol):
    """The violation time of the error-controlled runs (quadrature of the indicator over each
    step) against RK4 at 1e-5 (a count of its steps), where it is not zero.  Measured:
    dopri5 (5,850 steps) within 1e-4 s; rodas4 (396 steps, 7.6 ms on average) 2.7e-3 s on
    joint 2 and 1.9e-3 s on joint 3: three Gauss nodes place each crossing of the bound to a
    fraction of a step."""
    sc, ref = bc_outside
    viol = np.array(ref["violation_time"])
    assert viol[0] == 0.0 and viol[1] > 1.0 and viol[2] > 0.05
    res = simulate(sc.with_(sim=dataclasses.replace(sc.sim, integrator=integrator, rtol=rtol,
                                                    atol=rtol * 1e-2))).metrics
    np.testing.assert_allclose(res["violation_time"], viol, rtol=0.01, atol=3e-3)
    np.testing.assert_allclose(res["rms"], ref["rms"], rtol=1e-4)
