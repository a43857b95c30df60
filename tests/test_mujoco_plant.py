"""MuJoCo as an independent plant: its model of the arm, its inputs and the Section IV runs."""

import dataclasses
import math
import re
import runpy
import tomllib
from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from ftoc import SimConfig, SimulationError, simulate  # noqa: E402
from ftoc.engines.mujoco import (  # noqa: E402
    MujocoPlant,
    step_statistics,
)
from ftoc.engines.mujoco_model import build_model  # noqa: E402
from ftoc.funnel import ExponentialBound, Funnel  # noqa: E402
from ftoc.paper import CONTROLLERS, paper_scenario, reproduction_scenario  # noqa: E402
from ftoc.plant import ActuatorFault, ForceProfile, Friction, Plant, plant_accel  # noqa: E402
from ftoc.result import Result  # noqa: E402
from ftoc.robots import Arm3  # noqa: E402
from ftoc.scenario import scenario_from_dict, scenario_to_toml  # noqa: E402

ARMS = {
    "point": Arm3(),
    "rod": Arm3(mass_model="rod"),
    "point+payload": Arm3(payload=0.25),
    "rod+payload+scale": Arm3(mass_model="rod", payload=0.4, mass_scale=(1.0, 1.3, 0.7),
                              lengths=(0.15, 0.45, 0.25), masses=(0.6, 0.5, 0.4), g=9.7),
}


def _mj(sc):
    """The scenario with MuJoCo as its plant engine."""
    return sc.with_(plant=dataclasses.replace(sc.plant, engine="mujoco"))


def _states(seed: int, count: int = 20):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield rng.uniform(-math.pi, math.pi, 3), rng.uniform(-3.0, 3.0, 3)


# --- (a) the MJCF arm is ftoc's Arm3 --------------------------------------------------------
@pytest.mark.parametrize("name", list(ARMS))
def test_mass_bias_and_jacobian_agree_with_arm3(name):
    arm = ARMS[name]
    mj = MujocoPlant(Plant(robot=arm), dt=1e-4)
    for q, qd in _states(hash(name) % 1000):
        M, bias, p, J = mj.dynamics(q, qd)
        M0, C0, G0 = arm.dynamics(q, qd)
        p0, J0 = arm.end_effector(q)
        np.testing.assert_allclose(M, M0, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(bias, C0 @ qd + G0, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(p, p0, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(J, J0, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("arm_name", ["rod+payload+scale", "point"])
@pytest.mark.parametrize("friction", ["damping", "applied"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_acceleration_with_every_plant_input_agrees_with_ftoc(friction, sign, arm_name):
    """Friction, end-effector force (xfrc_applied at the tip), fault and the torque.

    Without a payload too: the MJCF model of the first MuJoCo plant put the tip body's
    centre of mass l3 beyond the tip, and applied the force there."""
    arm = ARMS[arm_name]
    plant = Plant(robot=arm, friction=Friction(b=(5.0, 3.0, 2.0), c=(5.0, 4.0, 1.0),
                                               psi=(50.0, 2.0, 0.5)),
                  force=ForceProfile(times=(0.5, 1.0), values=((10.0, -20.0, 100.0),
                                                               (-30.0, 5.0, 7.0)), sign=sign),
                  fault=ActuatorFault(factor=(0.8, 0.6, 0.9), onset=0.7), saturation=50.0)
    mj = MujocoPlant(plant, dt=1e-4, friction=friction)
    pfp, ft, fv = plant.compile()
    f = np.zeros(3)
    tau, qdd, rhs, G, p = (np.zeros(3) for _ in range(5))
    M, C, L, J = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
    rng = np.random.default_rng(3)
    for t in (0.0, 0.6, 0.7, 1.2):
        f[:] = mj.force_at(t)
        for q, qd in _states(int(t * 10)):
            usat = np.clip(rng.uniform(-60.0, 60.0, 3), -50.0, 50.0)
            assert plant_accel(arm.kind, arm.iparams, arm.fparams, pfp, t, f, q, qd, usat, tau,
                               M, C, G, p, J, L, rhs, qdd)
            # relative to the largest component: M is ill-conditioned near the vertical
            err = np.max(np.abs(mj.accel(t, q, qd, usat) - qdd))
            assert err <= 1e-9 * max(np.max(np.abs(qdd)), 1.0), (q, qd, err)
            np.testing.assert_allclose(mj.tau, tau, rtol=1e-12)


def test_mjcf_has_no_contacts_armature_or_constraints():
    mj = MujocoPlant(Plant(robot=Arm3(payload=0.1)), dt=2e-4)
    m = mj.model
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert m.opt.timestep == 2e-4
    assert np.allclose(m.opt.gravity, [0.0, 0.0, -9.81])
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    assert np.all(m.dof_armature == 0.0)
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)
    assert m.nu == 0 and m.nv == 3
    assert mj.model.body_mass[mj.ee_body] == pytest.approx(0.1)
    with pytest.raises(TypeError, match="no MuJoCo model for a str"):
        build_model("not a robot", dt=2e-4)


# --- (b) Section IV on both plants ----------------------------------------------------------
def _section_iv(name, **sim):
    kw = dict(timing="sampled", sample_period=1e-4, dt=1e-4, duration=30.0)
    kw.update(sim)
    return reproduction_scenario(name, sim=SimConfig(**kw))


@pytest.fixture(scope="module")
def section_iv_runs():
    """The 30 s Section IV scenario (300,000 steps) per controller on both plants."""
    out = {}
    for name in CONTROLLERS:
        sc = _section_iv(name)
        out[name] = (simulate(sc), simulate(_mj(sc)))
    return out


@pytest.mark.parametrize("name", CONTROLLERS)
def test_section_iv_rms_and_verdicts_agree(section_iv_runs, name):
    ftoc_run, mj_run = section_iv_runs[name]
    assert ftoc_run.ok and mj_run.ok
    assert mj_run.metrics["steps"] == ftoc_run.metrics["steps"] == 300_000
    assert mj_run.metrics["engine"] == "mujoco"
    a = np.array(ftoc_run.metrics["rms"])
    b = np.array(mj_run.metrics["rms"])
    np.testing.assert_allclose(b, a, rtol=0.05)  # the acceptance criterion
    np.testing.assert_allclose(b, a, rtol=1e-4)  # what is measured: a few 1e-6
    va = np.array(ftoc_run.metrics["violation_time"]) > 0
    vb = np.array(mj_run.metrics["violation_time"]) > 0
    assert va.tolist() == vb.tolist()
    assert set(mj_run.metrics) >= set(ftoc_run.metrics)
    for key in ("max_abs_error", "max_error_over_bound", "peak_u"):
        np.testing.assert_allclose(mj_run.metrics[key], ftoc_run.metrics[key], rtol=1e-3)


def test_section_iv_signals_agree(section_iv_runs):
    ftoc_run, mj_run = section_iv_runs["Proposed"]
    s, r = ftoc_run.signals, mj_run.signals
    assert set(s) == set(r)
    for key in s:
        assert s[key].shape == r[key].shape, key
        assert np.array_equal(np.isfinite(s[key]), np.isfinite(r[key])), key
    np.testing.assert_array_equal(r["t"], s["t"])
    np.testing.assert_array_equal(r["xd"], s["xd"])
    np.testing.assert_array_equal(r["eu"], s["eu"])
    assert np.max(np.abs(r["q"] - s["q"])) < 1e-4
    # delta from MuJoCo's acceleration vs ftoc's: same disturbance up to a few N.m
    assert np.max(np.abs(r["delta"] - s["delta"])) < 1e-2 * np.max(np.abs(s["delta"]))


def test_damping_path_is_exact_without_tanh_friction():
    """Viscous friction as joint damping: MuJoCo's RK4 is ftoc's RK4 to rounding error.

    With ``friction="applied"`` the held ``b q'`` is a first-order error, about 1e-4 rad
    here; the default mode's only approximation is the held ``tanh`` term.
    """
    sc = _section_iv("BC", duration=0.5)
    sc = sc.with_(plant=dataclasses.replace(sc.plant, friction=Friction(b=5.0, c=0.0)))
    ref = simulate(sc).signals["q"]
    exact = simulate(_mj(sc), friction="damping").signals["q"]
    held = simulate(_mj(sc), friction="applied").signals["q"]
    assert np.max(np.abs(exact - ref)) < 1e-11
    assert np.max(np.abs(held - ref)) > 1e-6


def test_continuous_timing_samples_at_the_step():
    sc = paper_scenario("FBCST", sim=SimConfig(duration=0.3, dt=1e-4))
    assert sc.sim.timing == "continuous"
    res = simulate(_mj(sc))
    assert res.metrics["controller_period"] == 1e-4
    ref = simulate(sc.with_(sim=SimConfig(duration=0.3, dt=1e-4, timing="sampled",
                                          sample_period=1e-4)))
    np.testing.assert_allclose(res.metrics["rms"], ref.metrics["rms"], rtol=1e-3)


def test_step_statistics_reproduce_the_compiled_loop():
    """The vectorised statistics give the compiled loop's metrics (violations, saturation)."""
    sc = _section_iv("BC", duration=3.0, sample_period=2e-4, log_every=1)
    sc = sc.with_(funnel=Funnel.exponential(ExponentialBound(0.8, 5e-4, 2.0)))
    res = simulate(sc)
    s = res.signals
    n, sub = 3, 2
    stats = step_statistics(n, s["e"], s["el"], s["eu"], s["u_cmd"], np.full(n, 2000.0),
                            1000, 30000, np.arange(15001) * 2e-4, np.zeros(15001, bool),
                            np.zeros((15001, n), bool))
    assert len(s["t"]) == 30001 and sub * 15000 == 30000
    mine = Result.from_run(sc, np.zeros((0, 1 + 17 * n)), stats, 0.0).metrics
    assert np.any(np.array(res.metrics["violation_time"]) > 0)
    assert np.any(np.array(res.metrics["saturation_fraction"]) > 0)
    for key in ("rms", "max_abs_error", "violation_time", "max_error_over_bound", "peak_u",
                "saturation_fraction", "controller_evaluations", "guarded_evaluations",
                "steps"):
        np.testing.assert_allclose(mine[key], res.metrics[key], rtol=1e-12, err_msg=key)
    assert mine["status"] == res.metrics["status"] == "ok"


# --- failures, scenario files ---------------------------------------------------------------
def test_divergence_raises_simulation_error_with_component():
    sc = paper_scenario("BC", sim=SimConfig(duration=1.0, dt=1e-4, timing="sampled",
                                            sample_period=5e-3))
    sc = sc.with_(plant=dataclasses.replace(sc.plant, saturation=math.inf))
    with pytest.raises(SimulationError) as info:
        simulate(_mj(sc))
    msg = str(info.value)
    res = info.value.result
    assert not res.ok and re.search(r"\((q|qd)\[[123]\]\)", msg), msg
    t_fail = res.metrics["failure"]["time"]
    assert 0.0 < t_fail < 1.0
    assert np.all(np.isfinite(res.signals["q"])) and res.signals["t"][-1] <= t_fail
    partial = simulate(_mj(sc), raise_on_failure=False)
    assert partial.metrics["status"] == res.metrics["status"]


def test_engine_key_in_scenario_files_dispatches_to_mujoco():
    sc = _section_iv("Proposed", duration=0.2)
    sc = sc.with_(plant=dataclasses.replace(sc.plant, engine="mujoco"))
    d = sc.to_dict()
    assert d["plant"]["engine"] == "mujoco"
    assert scenario_from_dict(d).to_dict() == d
    assert scenario_from_dict(tomllib.loads(scenario_to_toml(sc))).to_dict() == d
    res = simulate(sc)
    assert res.metrics["engine"] == "mujoco"
    direct = simulate(_mj(sc))
    assert res.metrics["rms"] == direct.metrics["rms"]
    bad = {**d, "plant": {**d["plant"], "engine": "bullet"}}
    with pytest.raises(ValueError, match=r"plant\.engine must be 'ftoc' or 'mujoco'"):
        scenario_from_dict(bad)
    assert scenario_from_dict({**d, "plant": {k: v for k, v in d["plant"].items()
                                              if k != "engine"}}).plant.engine == "ftoc"
    with pytest.raises(ValueError, match="plant.engine"):
        dataclasses.replace(sc.plant, engine="bullet").compile()


# --- the examples --------------------------------------------------------------------------
@pytest.mark.parametrize("example", ["mujoco_loop.py", "stepping_loop.py"])
def test_examples_reproduce_the_simulators(example, capsys):
    """Each example's hand-written loop prints the same RMS as the library's run."""
    main = runpy.run_path(str(Path(__file__).parents[1] / "examples" / example))["main"]
    main(["--duration", "0.4"])
    rows = re.findall(r"\[([^\]]+)\]", capsys.readouterr().out)
    assert len(rows) == 2 and rows[0] == rows[1], rows


# --- longer variants ------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", CONTROLLERS)
@pytest.mark.parametrize("variant", ["rod", "noise_rad", "Ts=0.2ms"])
def test_section_iv_variants_agree(name, variant):
    """Rod-model true arm, noise read in rad (guarded evaluations), a slower controller.

    Not at Ts >= 0.3 ms: the proposed controller's loop then degrades (0.5 ms: RMS 0.06 rad
    on joints 2-3, 18 s of violations) and becomes so sensitive that ftoc alone changes its
    RMS by 5-7 % when psi moves by 1e-6 relative; the two plants then agree only
    statistically, as two runs of ftoc would.
    """
    sc = _section_iv(name, sample_period=2e-4 if variant == "Ts=0.2ms" else 1e-4)
    if variant == "rod":
        sc = sc.with_(plant=dataclasses.replace(sc.plant,
                                                robot=Arm3(mass_model="rod", payload=0.25)))
    if variant == "noise_rad":
        sc = sc.with_(plant=dataclasses.replace(
            sc.plant, noise=dataclasses.replace(sc.plant.noise, unit="rad")))
    a, b = simulate(sc, raise_on_failure=False), simulate(_mj(sc), raise_on_failure=False)
    assert a.metrics["status"] == b.metrics["status"]
    if a.ok:
        np.testing.assert_allclose(b.metrics["rms"], a.metrics["rms"], rtol=0.05)
        assert ((np.array(a.metrics["violation_time"]) > 0).tolist()
                == (np.array(b.metrics["violation_time"]) > 0).tolist())
