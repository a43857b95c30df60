"""The digital controller in the sampled loop (issue 9): delay, encoders, NESO discretisations.

Oracles:

* the SteppingController driven by hand with the measurements the loop logged (the same
  kernels, but called one sample at a time from Python, with no delay queue, no encoder, no
  plant): the loop's applied command must be its output shifted by the delay, bit for bit;
* :func:`ftoc.discrete.neso_step` called directly on the logged observer state, measurement
  and command: the loop's observer at the next sample, bit for bit;
* the count grid (np.floor / np.round in numpy) for the encoders;
* the generic observer path (``neso_step`` with Euler, m = 1) against the default one
  (``xh += Ts dxh``), bit for bit, and the continuous-timing run as Ts -> 0;
* main's output for the default keys was compared by hand (bit-identical logs and statistics
  for BC, FBCST and the proposed controller, paper_reproduction sampled at 0.1 ms;
  docs/digital.md); here the default-path run is compared with the generic path.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from ftoc import SimConfig
from ftoc.discrete import neso_step, new_work
from ftoc.engines import native
from ftoc.errors import ScenarioError
from ftoc.loop import prepare
from ftoc.paper import paper_scenario
from ftoc.record import SIGNALS
from ftoc.scenario import load_scenario, scenario_from_dict, scenario_to_toml
from ftoc.sensors import Encoder
from ftoc.stepping import SteppingController

N = 3
DT = 1e-4
SUB = 10  # Ts = 1 ms


def _sc(name="Proposed", *, duration=0.3, sub=SUB, delay=0, encoder=None, disc="euler",
        rate=1, noise=True, log_every=1):
    sim = SimConfig(duration=duration, dt=DT, timing="sampled", sample_period=sub * DT,
                    log_every=log_every, delay=delay)
    sc = paper_scenario(name, noise=noise, sim=sim)
    if encoder is not None:
        sc = sc.with_(plant=replace(sc.plant, encoder=encoder))
    if hasattr(sc.controller, "observer"):
        obs = replace(sc.controller.observer, discretisation=disc, rate=rate)
        sc = sc.with_(controller=replace(sc.controller, observer=obs))
    return sc


def _col(log, name, n=N):
    j = SIGNALS.index(name)
    return log[:, 1 + j * n:1 + (j + 1) * n]


def _stepper(sc, delay=0, encoder=None):
    pr = prepare(sc)
    umax = np.asarray(sc.plant.saturation, dtype=float) * np.ones(N)
    c = SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel,
                           sample_period=pr.sub * pr.dt, saturation=umax, delay=delay,
                           encoder=encoder)
    # the loop's NESO starts at its first measurement; a stepper with encoders quantises it
    y0 = pr.x0[:N] + pr.model.noise[0]
    c.reset(pr.x0[2 * N:3 * N] if pr.model.has_obs and encoder is None else y0)
    return c, pr


def _drive(sc, log, delay=0, encoder=None, measured="y"):
    """Commands of a SteppingController fed the loop's logged measurements at each sample."""
    c, pr = _stepper(sc, delay=delay, encoder=encoder)
    ks = np.arange(0, pr.nsteps + 1, pr.sub)
    if measured == "y":
        ys = _col(log, "y")[ks]
    else:  # the true position plus this step's noise sample (the encoder is the stepper's)
        ys = _col(log, "q")[ks] + pr.model.noise[ks // pr.hold_steps]
    qds = _col(log, "qd")[ks]
    out = np.empty((len(ks), N))
    for i, k in enumerate(ks):
        c.step(k * pr.dt, np.ascontiguousarray(ys[i]), np.ascontiguousarray(qds[i]))
        out[i] = c.u_cmd
    return ks, out


# --- defaults -------------------------------------------------------------------------------
def test_generic_observer_path_equals_the_default_bit_for_bit():
    """neso_step (Euler, m = 1, the model reused) in the loop == xh += Ts dxh."""
    sc = _sc(duration=0.5)
    pr = prepare(sc)
    assert pr.model.euler_obs
    fast = native.run_prepared(pr)
    slow = native.run_prepared(replace(pr, model=pr.model._replace(euler_obs=False)))
    np.testing.assert_array_equal(fast.log, slow.log)
    np.testing.assert_array_equal(fast.stats, slow.stats)


# --- delay ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["FBCST", "Proposed"])
def test_one_sample_delay_shifts_the_command_by_one_period(name):
    sc = _sc(name, delay=1)
    log = native.run(sc).log
    ks, u = _drive(sc, log)  # the undelayed law on the measurements the delayed loop saw
    ucmd = _col(log, "u_cmd")
    assert np.all(ucmd[:SUB] == 0.0)  # nothing has arrived during the first period
    np.testing.assert_array_equal(ucmd[ks[1:]], u[:-1])
    for r in range(1, SUB):  # and it is held over the period
        np.testing.assert_array_equal(ucmd[ks[1:-1] + r], u[:-2])
    # the stepper's own delay gives the same sequence
    _, ud = _drive(sc, log, delay=1)
    np.testing.assert_array_equal(ucmd[ks], ud)
    # and the delay changes the run
    assert np.max(np.abs(_col(native.run(_sc(name)).log, "q") - _col(log, "q"))) > 1e-6


def test_fractional_delay_switches_at_its_step():
    sc = _sc(delay=0.3)  # 3 steps of dt
    assert sc.sim.delay_steps() == 3
    log = native.run(sc).log
    ks, u = _drive(sc, log)
    ucmd = _col(log, "u_cmd")
    assert np.all(ucmd[:3] == 0.0)
    np.testing.assert_array_equal(ucmd[ks[:-1] + 3], u[:-1])
    np.testing.assert_array_equal(ucmd[ks[1:-1] + 2], u[:-2])  # still the previous one


# --- encoders -------------------------------------------------------------------------------
@pytest.mark.parametrize("rounding, order", [("floor", "noise_then_quantise"),
                                             ("nearest", "quantise_then_noise")])
def test_the_controller_sees_the_count_grid(rounding, order):
    counts = [2000, 5000, 20000]  # coarse enough to matter
    enc = Encoder(counts_per_rev=counts, zero=0.01, rounding=rounding, order=order)
    sc = _sc(encoder=enc)
    pr = prepare(sc)
    log = native.run(sc).log
    y, q = _col(log, "y"), _col(log, "q")
    noise = pr.model.noise[np.arange(len(q)) // pr.hold_steps]
    delta = 2 * np.pi / np.array(counts)
    on_grid = (y if order == "noise_then_quantise" else y - noise) - 0.01
    r = on_grid / delta
    assert np.max(np.abs(r - np.round(r))) < 1e-7
    x = q + noise if order == "noise_then_quantise" else q
    want = 0.01 + delta * (np.floor((x - 0.01) / delta) if rounding == "floor"
                           else np.floor((x - 0.01) / delta + 0.5))
    if order == "quantise_then_noise":
        want = want + noise
    np.testing.assert_allclose(y, want, rtol=0, atol=1e-12)
    # the law was computed on these measurements: the stepper fed them gives the commands,
    ks, u = _drive(sc, log)
    np.testing.assert_array_equal(_col(log, "u_cmd")[ks], u)
    # and the stepper's own encoder, fed q + noise, the same (noise before the quantiser)
    if order == "noise_then_quantise":
        _, u2 = _drive(sc, log, encoder=enc, measured="q")
        np.testing.assert_array_equal(_col(log, "u_cmd")[ks], u2)
    assert np.max(np.abs(y - (q + noise))) > 1e-4  # it quantised


# --- NESO discretisations -------------------------------------------------------------------
class _Buf:
    def __init__(self, n=N):
        self.M0, self.C0, self.L = np.empty((n, n)), np.empty((n, n)), np.zeros((n, n))
        self.G0, self.v, self.rhs, self.acc = (np.empty(n) for _ in range(4))
        self.work = new_work(n)


@pytest.mark.parametrize("disc, rate", [("euler", 4), ("rk4", 1), ("rk4", 4), ("zoh", 1),
                                        ("zoh", 4)])
def test_loop_observer_is_neso_step(disc, rate):
    sc = _sc(disc=disc, rate=rate, duration=0.2, encoder=Encoder())
    pr = prepare(sc)
    m = pr.model
    assert not m.euler_obs
    log = native.run_prepared(pr).log
    xh = np.hstack([_col(log, f"xhat{r}") for r in (1, 2, 3)])
    y, us = _col(log, "y"), _col(log, "u_sat")
    b = _Buf()
    ks = np.arange(0, pr.nsteps - SUB + 1, SUB)
    for k in ks:
        x = xh[k].copy()
        assert neso_step(m.disc_p, m.obs_p, np.ascontiguousarray(y[k]), x,
                         np.ascontiguousarray(us[k]), m.nom_kind, m.nom_ip, m.nom_fp, False,
                         b.M0, b.C0, b.G0, b.v, b.L, b.rhs, b.acc, b.work)
        np.testing.assert_array_equal(x, xh[k + SUB])
        # logged at the step start, before the sample's update: then held until the next
        assert np.all(xh[k + 1:k + SUB + 1] == xh[k + SUB])


def test_sampled_loop_converges_to_continuous_timing():
    """Every discretisation: sampled -> continuous as Ts -> 0, first order (the ZOH of the
    command and the measurement dominate the observer's own error at these Ts).

    Measured (max |q - q_continuous| over 0.3 s, dt = 25 us, Ts = 8, 4, 2, 1 dt): euler
    1.3e-3 / 6.5e-4 / 3.2e-4 / 1.6e-4, rk4 and zoh 3.2e-3 / 1.5e-3 / 7.2e-4 / 3.5e-4.
    """
    T, dt = 0.3, 2.5e-5
    sim = SimConfig(duration=T, dt=dt, log_every=1)
    cont = native.run(paper_scenario("Proposed", sim=sim)).log
    for disc in ("euler", "rk4", "zoh"):
        errs = []
        subs = np.array([4, 2, 1])
        for sub in subs:
            sc = paper_scenario("Proposed", sim=replace(sim, timing="sampled",
                                                        sample_period=int(sub) * dt))
            obs = replace(sc.controller.observer, discretisation=disc)
            log = native.run(sc.with_(controller=replace(sc.controller, observer=obs))).log
            errs.append(np.max(np.abs(_col(log, "q") - _col(cont, "q"))))
        errs = np.array(errs)
        assert np.all(np.diff(errs) < 0), (disc, errs)
        order = np.polyfit(np.log(subs * dt), np.log(errs), 1)[0]
        assert order == pytest.approx(1.0, abs=0.15), (disc, errs)


# --- the stepping API equals the loop ------------------------------------------------------
def test_stepping_controller_with_every_option_equals_the_loop():
    enc = Encoder(counts_per_rev=5000)
    sc = _sc(delay=2, encoder=enc, disc="zoh", rate=2)
    log = native.run(sc).log
    ks, u = _drive(sc, log, delay=2, encoder=enc, measured="q")
    np.testing.assert_array_equal(_col(log, "u_cmd")[ks], u)
    c, _ = _stepper(sc, delay=2, encoder=enc)
    assert c._model.disc_p.shape[0] > 1 and not c._model.euler_obs


@pytest.mark.parametrize("name, alpha_dot", [("Proposed", "backward"), ("FBCST", "backward"),
                                             ("BC", None)])
def test_alpha_dot_modes_and_every_law_with_the_digital_keys(name, alpha_dot):
    """alpha1' by backward difference (and BC) with delay, encoders, zoh m = 2: the loop
    equals the stepper driven by hand, and the backward difference is really used."""
    enc = Encoder(counts_per_rev=10000)
    sc = _sc(name, delay=1, encoder=enc, disc="zoh", rate=2)
    if alpha_dot is not None:
        sc = sc.with_(controller=replace(sc.controller, alpha_dot=alpha_dot))
    log = native.run(sc).log
    ks, u = _drive(sc, log, delay=1, encoder=enc, measured="q")
    np.testing.assert_array_equal(_col(log, "u_cmd")[ks], u)
    if alpha_dot is not None:
        other = native.run(sc.with_(controller=replace(sc.controller, alpha_dot="analytic")))
        assert np.max(np.abs(_col(other.log, "u_cmd") - _col(log, "u_cmd"))) > 1e-6


# --- files and errors -----------------------------------------------------------------------
def _doc(**sim):
    sc = _sc(delay=1, encoder=Encoder(counts_per_rev=[20000, 20000, math.inf],
                                      rounding="nearest"), disc="rk4", rate=4)
    d = sc.to_dict()
    d["sim"].update(sim)
    return d


def test_digital_keys_round_trip_through_toml(tmp_path):
    d = _doc()
    p = tmp_path / "s.toml"
    p.write_text(scenario_to_toml(d))
    back = load_scenario(p)
    assert back.to_dict() == scenario_from_dict(d).to_dict()
    assert back.sim.delay == 1 and back.controller.observer.discretisation == "rk4"
    assert back.controller.observer.rate == 4
    assert back.plant.encoder == Encoder(counts_per_rev=[20000.0, 20000.0, math.inf],
                                         zero=0.0, rounding="nearest")
    # no encoder: no key
    assert "encoder" not in paper_scenario("Proposed").to_dict()["plant"]


@pytest.mark.parametrize("path, value, key", [
    ("sim.delay", -1, "sim.delay"), ("sim.delay", 0.35, "sim.delay"),
    ("sim.delay", "one", "sim.delay"), ("sim.delay", math.nan, "sim.delay"),
    ("controller.observer.rate", 0, "controller.observer.rate"),
    ("controller.observer.rate", 1.5, "controller.observer.rate"),
    ("controller.observer.discretisation", "tustin", "controller.observer.discretisation"),
    ("plant.encoder.counts_per_rev", 0, "plant.encoder.counts_per_rev"),
    ("plant.encoder.counts_per_rev", -5000, "plant.encoder.counts_per_rev"),
    ("plant.encoder.counts_per_rev", 2000.5, "plant.encoder.counts_per_rev"),
    ("plant.encoder.rounding", "up", "plant.encoder.rounding"),
    ("plant.encoder.order", "both", "plant.encoder.order"),
])
def test_bad_digital_keys_are_named(path, value, key):
    d = _doc()
    t = d
    *head, last = path.split(".")
    for h in head:
        t = t[h]
    t[last] = value
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(d)
    assert err.value.key == key
    assert key in str(err.value)


@pytest.mark.parametrize("change, key", [
    (dict(timing="continuous", sample_period=None, delay=0), "plant.encoder"),
    (dict(integrator="rodas4", delay=0), "plant.encoder"),
    (dict(timing="continuous", sample_period=None), "sim.delay"),
    (dict(integrator="rodas4"), "sim.delay"),
])
def test_digital_keys_need_the_sampled_rk4_loop(change, key):
    with pytest.raises(ScenarioError) as err:
        sc = scenario_from_dict(_doc(**change))
        prepare(sc)
    assert err.value.key == key


def test_discretisation_needs_sampled_timing():
    d = paper_scenario("Proposed").to_dict()
    d["controller"]["observer"]["discretisation"] = "zoh"
    sc = scenario_from_dict(d)
    with pytest.raises(ScenarioError) as err:
        prepare(sc)
    assert err.value.key == "controller.observer.discretisation"


def test_stepping_controller_refuses_a_bad_delay():
    sc = paper_scenario("Proposed")
    for bad in (-1, 0.5, True):
        with pytest.raises(ValueError, match="delay"):
            SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel, 1e-3,
                               delay=bad)


def test_mujoco_engine_runs_the_digital_controller():
    """The MuJoCo plant with a delay, RK4 substeps and encoders agrees with ftoc's plant.

    At Ts = 0.2 ms (stable; at 1 ms the paper's loop is not, and the two plants drift
    apart).  Measured over 0.5 s: max |q_mujoco - q_ftoc| = 5.4e-6 rad with the defaults,
    5.8e-6 with delay 1 and rk4 m = 2; 8e-5 with 20000-count encoders (a difference of
    1e-6 rad flips a count now and then, a jump of 3e-4 rad in the measurement).
    """
    pytest.importorskip("mujoco")
    from ftoc.engines import mujoco as mj

    def both(sc):
        return native.run(sc), mj.run(sc.with_(plant=replace(sc.plant, engine="mujoco")))

    a, b = both(_sc(delay=1, disc="rk4", rate=2, sub=2, duration=0.5, log_every=10))
    assert np.max(np.abs(_col(a.log, "q") - _col(b.log, "q"))) < 2e-5
    a, b = both(_sc(encoder=Encoder(), sub=2, duration=0.5, log_every=10))
    assert np.max(np.abs(_col(a.log, "q") - _col(b.log, "q"))) < 3e-4
    r = _col(b.log, "y") / (2 * np.pi / 20000)
    assert np.max(np.abs(r - np.round(r))) < 1e-7  # MuJoCo's controller saw the grid too
    bad = _sc(delay=0.5)
    with pytest.raises(ScenarioError, match="sim.delay"):
        mj.run(bad.with_(plant=replace(bad.plant, engine="mujoco")))
