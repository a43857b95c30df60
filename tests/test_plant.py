"""The plant of eq. (1): measurement noise, validation, and the acceleration the loop integrates.

The acceleration oracle is written here in numpy from the plant equation

    M q'' + C q' + G + s_f J^T f + b q' + c tanh(q' / psi) = kappa(t) sat(u)

with M, C, G, J from :class:`Arm3` (checked against Pinocchio in ``test_arm3.py``); the
simulator's logged states are compared with an independent RK4 step of it.  Exogenous
piecewise-constant inputs (force, fault, noise) are read at the start of each step and held over
its four stages (the documented convention of ``ftoc.simulator``).
"""

import dataclasses
import math

import numpy as np
import pytest

from ftoc import SimConfig, simulate
from ftoc.controllers import BC
from ftoc.plant import ActuatorFault, ForceProfile, Friction, MeasurementNoise, Plant
from ftoc.reference import Reference
from ftoc.robots import Arm3

# --- measurement noise ---------------------------------------------------------------------


@pytest.mark.parametrize("unit, scale", [("rad", 1.0), ("deg", math.pi / 180.0)])
@pytest.mark.parametrize("power, hold", [(57e-8, 0.1), (2e-6, 0.01)])
def test_noise_table_variance(unit, scale, power, hold):
    """Samples of variance power / hold (in ``unit``), zero mean, independent."""
    noise = MeasurementNoise(power=power, hold=hold, seed=7, unit=unit)
    duration = 20000 * hold
    tab = noise.table(3, duration)
    assert tab.shape == (20001, 3)
    var = power / hold * scale**2
    n = tab.shape[0]
    se = math.sqrt(2.0 / n)  # relative standard error of a sample variance
    np.testing.assert_allclose(tab.var(axis=0), var, rtol=5 * se)
    np.testing.assert_allclose(np.mean(tab**2), var, rtol=5 * se / math.sqrt(3))
    assert np.all(np.abs(tab.mean(axis=0)) < 5 * math.sqrt(var / n))
    # independent in time and across joints
    corr = np.corrcoef(np.hstack([tab[1:], tab[:-1]]).T)
    off = corr - np.diag(np.diag(corr))
    assert np.abs(off).max() < 5 / math.sqrt(n)
    assert noise.sigma_rad == pytest.approx(math.sqrt(var), rel=1e-14)


def test_noise_units_and_seed():
    rad = MeasurementNoise(power=57e-8, hold=0.1, seed=3, unit="rad").table(3, 10.0)
    deg = MeasurementNoise(power=57e-8, hold=0.1, seed=3, unit="deg").table(3, 10.0)
    np.testing.assert_allclose(deg, rad * math.pi / 180.0, rtol=1e-15, atol=0)
    other = MeasurementNoise(power=57e-8, hold=0.1, seed=4, unit="rad").table(3, 10.0)
    assert not np.any(other == rad)
    off = MeasurementNoise(power=0.0, hold=0.1).table(3, 10.0)
    np.testing.assert_array_equal(off, 0.0)


@pytest.mark.parametrize("timing", ["continuous", "sampled"])
@pytest.mark.parametrize("unit", ["rad", "deg"])
def test_noise_is_held_for_hold_seconds_in_measurement(short_scenario, timing, unit):
    dt, hold, duration = 1e-4, 1e-3, 0.05
    noise = MeasurementNoise(power=57e-8, hold=hold, seed=11, unit=unit)
    sim = dict(log_every=1, timing=timing)
    if timing == "sampled":
        sim["sample_period"] = 2e-4
    sc = short_scenario("BC", duration=duration, dt=dt, **sim)
    sc = sc.with_(plant=dataclasses.replace(sc.plant, noise=noise))
    s = simulate(sc).signals
    meas = s["y"] - s["q"]
    k = np.arange(len(s["t"]))
    assert len(k) == round(duration / dt) + 1
    hold_steps = round(hold / dt)
    tab = noise.table(3, duration)
    np.testing.assert_allclose(meas, tab[k // hold_steps], rtol=0, atol=1e-15)
    # constant within each hold, new sample at each hold boundary (and only there)
    changes = np.any(np.abs(np.diff(meas, axis=0)) > 1e-15, axis=1)
    boundary = (k[1:] % hold_steps) == 0
    np.testing.assert_array_equal(changes, boundary)
    assert meas.std() > 0.1 * noise.sigma_rad


# --- validation ----------------------------------------------------------------------------
BAD_PLANTS = [
    (dict(friction=Friction(b=-1.0)), "friction.b"),
    (dict(friction=Friction(b=(1.0, -0.1, 1.0))), "friction.b"),
    (dict(friction=Friction(c=-5.0)), "friction.c"),
    (dict(friction=Friction(psi=0.0)), "friction.psi"),
    (dict(friction=Friction(psi=-50.0)), "friction.psi"),
    (dict(saturation=0.0), "saturation"),
    (dict(saturation=-2000.0), "saturation"),
    (dict(saturation=(2000.0, 0.0, 2000.0)), "saturation"),
    (dict(fault=ActuatorFault(factor=0.0)), "fault.factor"),
    (dict(fault=ActuatorFault(factor=1.2)), "fault.factor"),
    (dict(fault=ActuatorFault(factor=-0.8)), "fault.factor"),
    (dict(fault=ActuatorFault(factor=(0.8, 0.8, 1.01))), "fault.factor"),
    (dict(fault=ActuatorFault(factor=0.8, onset=-1.0)), "fault.onset"),
    (dict(force=ForceProfile(times=(1.0, 1.0), values=((0, 0, 1), (0, 0, 2)))), "force.times"),
    (dict(force=ForceProfile(times=(2.0, 1.0), values=((0, 0, 1), (0, 0, 2)))), "force.times"),
    (dict(force=ForceProfile(times=(1.0,), values=((0, 0, 1), (0, 0, 2)))), "force.values"),
    (dict(force=ForceProfile(times=(1.0,), values=((0, 0, 1),), sign=2.0)), "force.sign"),
    (dict(noise=MeasurementNoise(power=-1e-8)), "noise.power"),
    (dict(noise=MeasurementNoise(hold=0.0)), "noise.hold"),
    (dict(noise=MeasurementNoise(power=1e-8, unit="grad")), "noise.unit"),
]


@pytest.mark.parametrize("changes, word", BAD_PLANTS)
def test_plant_validation_names_parameter(changes, word):
    plant = Plant(robot=Arm3(), **changes)
    with pytest.raises(ValueError, match=word.replace(".", r"\.")):
        plant.compile()


@pytest.mark.parametrize("changes, word", BAD_PLANTS)
def test_simulate_rejects_bad_plant_before_running(short_scenario, forbid_run, changes, word):
    sc = short_scenario("BC")
    sc = sc.with_(plant=dataclasses.replace(sc.plant, **changes))
    with pytest.raises(ValueError, match=word.replace(".", r"\.")):
        simulate(sc)


def test_noise_hold_must_be_multiple_of_step(short_scenario, forbid_run):
    sc = short_scenario("BC", duration=0.02, dt=1e-4)
    sc = sc.with_(plant=dataclasses.replace(
        sc.plant, noise=MeasurementNoise(power=1e-8, hold=1.5e-4)))
    with pytest.raises(ValueError, match=r"noise\.hold"):
        simulate(sc)


# --- the acceleration of eq. (1), independently ---------------------------------------------
def _force(plant: Plant, t: float) -> np.ndarray:
    f = np.zeros(3)
    for tk, v in zip(plant.force.times, plant.force.values, strict=True):
        if tk <= t:
            f = np.asarray(v, dtype=float)
    return f


def _kappa(plant: Plant, t: float) -> np.ndarray:
    k = np.broadcast_to(np.asarray(plant.fault.factor, dtype=float), (3,))
    return k if t >= plant.fault.onset else np.ones(3)


def true_accel(plant: Plant, t_hold: float, q, qd, usat) -> np.ndarray:
    """q'' = M^-1 (kappa sat(u) - C q' - G - s_f J^T f - b q' - c tanh(q'/psi))."""
    M, C, G = plant.robot.dynamics(q, qd)
    _, J = plant.robot.end_effector(q)
    b, c, psi = (np.broadcast_to(np.asarray(v, dtype=float), (3,))
                 for v in (plant.friction.b, plant.friction.c, plant.friction.psi))
    fric = b * qd + c * np.tanh(qd / psi)
    rhs = (_kappa(plant, t_hold) * usat - C @ qd - G
           - plant.force.sign * J.T @ _force(plant, t_hold) - fric)
    return np.linalg.solve(M, rhs)


def _rk4(f, x, dt):
    k1 = f(0.0, x)
    k2 = f(0.5 * dt, x + 0.5 * dt * k1)
    k3 = f(0.5 * dt, x + 0.5 * dt * k2)
    k4 = f(dt, x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


TRUE_ARM = Arm3(mass_model="rod", payload=0.2, mass_scale=(1.0, 1.1, 0.9))
SAT = np.array([40.0, 30.0, 6.0])


def _plant(sign: float, onset: float = 0.0) -> Plant:
    return Plant(
        robot=TRUE_ARM,
        friction=Friction(b=(1.0, 2.0, 3.0), c=(0.5, 1.0, 1.5), psi=(0.5, 1.0, 2.0)),
        force=ForceProfile(times=(0.02, 0.05225), values=((1.0, -2.0, 30.0), (-5.0, 4.0, 10.0)),
                           sign=sign),
        fault=ActuatorFault(factor=(0.9, 0.8, 0.7), onset=onset),
        saturation=tuple(SAT),
    )


def _check_logged_plant_quantities(sc, s):
    """u_sat = sat(u_cmd), tau = kappa u_sat, delta and x3 of eq. (2)/(15) at every row."""
    plant = sc.plant
    np.testing.assert_array_equal(s["u_sat"], np.clip(s["u_cmd"], -SAT, SAT))
    assert np.any(np.abs(s["u_cmd"]) > SAT), "saturation never active: weak test"
    for k, t in enumerate(s["t"]):
        q, qd, usat = s["q"][k], s["qd"][k], s["u_sat"][k]
        np.testing.assert_allclose(s["tau"][k], _kappa(plant, t) * usat, rtol=1e-15, atol=0)
        a = true_accel(plant, t, q, qd, usat)
        M0, C0, G0 = sc.robot.dynamics(q, qd)
        delta = usat - M0 @ a - C0 @ qd - G0
        np.testing.assert_allclose(s["delta"][k], delta, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(s["x3"][k], -np.linalg.solve(M0, delta), rtol=1e-10,
                                   atol=1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_sampled_step_is_rk4_of_plant_equation(short_scenario, sign):
    """Zero-order hold: each logged step is one RK4 step of eq. (1) with sat(u) held."""
    dt = 5e-4
    sc = short_scenario("BC", duration=0.1, dt=dt, timing="sampled", sample_period=2e-3,
                        log_every=1)
    sc = sc.with_(plant=_plant(sign), robot=Arm3())
    s = simulate(sc).signals
    plant = sc.plant
    X = np.hstack([s["q"], s["qd"]])
    worst = 0.0
    for k in range(len(s["t"]) - 1):
        t, usat = s["t"][k], s["u_sat"][k]

        def f(_, x, t=t, usat=usat):
            return np.concatenate([x[3:], true_accel(plant, t, x[:3], x[3:], usat)])

        x1 = _rk4(f, X[k], dt)
        scale = 1.0 + np.abs(x1)
        worst = max(worst, float(np.max(np.abs(X[k + 1] - x1) / scale)))
    assert worst < 1e-12
    # the force switched on, and the loaded arm moved differently from an unloaded one
    assert np.abs(s["qd"]).max() > 0.1
    _check_logged_plant_quantities(sc, s)


def _bc_numpy(K1, K2, nominal: Arm3, ref: dict, t, y, v):
    """BC law of notes.md, written independently: reference in closed form."""
    w, A, ph, off = ref["w"], ref["A"], ref["ph"], ref["off"]
    xd = off + A * np.sin(w * t + ph)
    xd1 = A * w * np.cos(w * t + ph)
    xd2 = -A * w**2 * np.sin(w * t + ph)
    e1 = y - xd
    alpha = xd1 - K1 * e1
    alphad = xd2 - K1 * (v - xd1)
    M0, C0, G0 = nominal.dynamics(y, v)
    return -K2 * (v - alpha) - e1 + C0 @ alpha + G0 + M0 @ alphad


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_continuous_step_is_rk4_of_closed_loop(sign):
    """Continuous timing: each step is RK4 of eq. (1) under BC, u re-evaluated per stage."""
    dt, duration, hold = 2e-4, 0.08, 4e-3
    ref = dict(off=np.array([0.1, 0.6, 0.9]), A=np.array([0.5, 0.3, 0.4]),
               w=2 * math.pi * np.array([0.5, 0.7, 1.1]), ph=np.array([0.0, 0.5, 1.0]))
    reference = Reference.sines(offset=ref["off"], amplitude=ref["A"][:, None],
                                frequency_hz=ref["w"][:, None] / (2 * math.pi),
                                phase=ref["ph"][:, None])
    K1, K2 = np.array([45.0, 75.0, 60.0]), np.array([75.0, 60.0, 50.0])
    noise = MeasurementNoise(power=57e-8, hold=hold, seed=5, unit="rad")
    plant = dataclasses.replace(_plant(sign), noise=noise)
    from ftoc import Scenario
    from ftoc.funnel import Funnel

    sc = Scenario(robot=Arm3(), plant=plant, reference=reference, funnel=Funnel.paper(),
                  controller=BC(K1=K1, K2=K2), q0=(0.3, 0.2, 0.5), qd0=(0.5, -0.2, 0.1),
                  sim=SimConfig(duration=duration, dt=dt, log_every=1, rms_window=(0.0, None)))
    s = simulate(sc).signals
    tab = noise.table(3, duration)
    hold_steps = round(hold / dt)
    X = np.hstack([s["q"], s["qd"]])
    worst_x = worst_u = 0.0
    for k in range(len(s["t"]) - 1):
        t = s["t"][k]
        nz = tab[k // hold_steps]

        def u_of(ts, x, nz=nz):
            return np.clip(_bc_numpy(K1, K2, sc.robot, ref, ts, x[:3] + nz, x[3:]), -SAT, SAT)

        def f(tau, x, t=t, u_of=u_of):
            return np.concatenate([x[3:], true_accel(plant, t, x[:3], x[3:], u_of(t + tau, x))])

        worst_u = max(worst_u, float(np.max(np.abs(s["u_cmd"][k] - _bc_numpy(
            K1, K2, sc.robot, ref, t, X[k, :3] + nz, X[k, 3:])) / (1 + np.abs(s["u_cmd"][k])))))
        x1 = _rk4(f, X[k], dt)
        worst_x = max(worst_x, float(np.max(np.abs(X[k + 1] - x1) / (1.0 + np.abs(x1)))))
    assert worst_u < 1e-12
    assert worst_x < 1e-12
    _check_logged_plant_quantities(sc, s)


def test_fault_onset_read_at_step_start(short_scenario):
    """The fault switches at the first step starting at or after its onset, like the force."""
    dt = 5e-4
    onset = 0.0301  # inside step 60 ([0.030, 0.0305]): stages 2-4 lie after the onset
    sc = short_scenario("BC", duration=0.04, dt=dt, timing="sampled", sample_period=2e-3,
                        log_every=1)
    sc = sc.with_(plant=_plant(1.0, onset=onset))
    s = simulate(sc).signals
    plant = sc.plant
    X = np.hstack([s["q"], s["qd"]])
    for k in range(len(s["t"]) - 1):
        t, usat = s["t"][k], s["u_sat"][k]

        def f(_, x, t=t, usat=usat):
            return np.concatenate([x[3:], true_accel(plant, t, x[:3], x[3:], usat)])

        x1 = _rk4(f, X[k], dt)
        np.testing.assert_allclose(X[k + 1], x1, rtol=1e-12, atol=1e-12,
                                   err_msg=f"step {k} (t = {t})")


@pytest.mark.parametrize("n", [3, 7])
def test_cholesky_solve_against_numpy(n):
    """The mass-matrix solve, both its 3 x 3 case (the size passed as a literal) and the
    general one, against numpy's solver; a matrix that is not positive definite is refused."""
    from ftoc.robots.model import cholesky_solve

    rng = np.random.default_rng(n)
    a = rng.standard_normal((n, n))
    A = a @ a.T + n * np.eye(n)
    b = rng.standard_normal(n)
    L = np.zeros((n, n))
    x = np.zeros(n)
    assert cholesky_solve(A, b, L, x)
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.tril(L) @ np.tril(L).T, A, rtol=1e-12)
    A[n - 1, n - 1] = -1.0
    assert not cholesky_solve(A, b, L, x)
