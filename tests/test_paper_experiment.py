"""scenarios/paper_experiment.toml and paper_experiment_force_loop.toml: Section V's
conditions, read back, run on the simulated hydraulic bench (valves only, and with the inner
force loop), and their verdicts (``ftoc reproduce``, Section V)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from ftoc import simulate
from ftoc.actuators import HYD_PARAMS, ForceLoop, HydraulicActuator
from ftoc.paper import EXPERIMENT_BC, STEADY_WINDOW_S
from ftoc.reproduce import (
    format_section_v,
    run_section_v,
    section_v_figures,
    section_v_verdicts,
)
from ftoc.scenario import load_scenario

FILE = Path(__file__).resolve().parents[1] / "scenarios" / "paper_experiment.toml"
FORCE_FILE = FILE.with_name("paper_experiment_force_loop.toml")
T = np.linspace(0.0, 5.0, 41)


@pytest.fixture(scope="module")
def sc():
    return load_scenario(FILE)


@pytest.fixture(scope="module")
def sc_force():
    return load_scenario(FORCE_FILE)


def test_references_are_the_papers(sc):
    d = math.pi / 180
    want = np.stack([25 * np.sin(np.pi * T), -20 * np.cos(np.pi * T) + 30,
                     20 * np.sin(np.pi * T) + 40], axis=1) * d
    got = sc.reference.evaluate(T)[:, 0, :]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)


def test_bounds_initial_state_and_timing_are_the_papers(sc):
    d = math.pi / 180
    ebar = (85 * np.exp(-0.9 * T) + 1.1) * d
    b = sc.funnel.bounds(T, 3)
    np.testing.assert_allclose(b[:, 3, :], np.repeat(ebar[:, None], 3, 1), rtol=1e-14)
    np.testing.assert_allclose(b[:, 0, :], -b[:, 3, :], rtol=0, atol=0)
    np.testing.assert_allclose(sc.q0, np.array([-55.0, -17.0, 3.0]) * d, rtol=1e-15)
    np.testing.assert_array_equal(sc.qd0, np.zeros(3))
    assert sc.sim.timing == "sampled" and sc.sim.sample_period == 1e-3


def test_the_bench_is_the_documented_hydraulic_actuator(sc):
    # (the file writes the relief pressure out: the supply pressure, the default)
    assert sc.plant.actuator == HydraulicActuator(relief_pressure=70e5)
    np.testing.assert_array_equal(sc.plant.actuator.compile(3), HydraulicActuator().compile(3))
    enc = sc.plant.encoder  # E40H6-5000 with x4 decoding
    assert enc is not None and enc.to_dict()["counts_per_rev"] in (20000, [20000] * 3)


def test_the_force_loop_bench_is_the_same_bench_with_the_inner_loop(sc, sc_force):
    """Everything of the valve-only bench but the inner loop (and the controller's gains):
    the paper's references, bounds, initial state, encoders and 1 ms sampling, the bench's
    parameters; the inner loop by the rule with the documented transducers."""
    a, b = sc.to_dict(), sc_force.to_dict()
    for key in ("robot", "reference", "funnel", "initial", "sim"):
        assert a[key] == b[key], key
    fl = sc_force.plant.actuator.force_loop  # the rule's gains
    assert fl == ForceLoop(phase_margin_deg=60.0, pressure_resolution=305.0)
    assert dataclasses.replace(sc_force.plant.actuator, force_loop=None) == sc.plant.actuator
    assert dataclasses.replace(sc_force.plant, actuator=sc.plant.actuator) == sc.plant
    des = sc_force.plant.actuator.force_loop_design(3)
    assert des.stable.all() and np.all(des.bandwidth > 300.0)


def test_command_limit_is_ten_volts_of_the_hydraulic_map(sc):
    ktv = HYD_PARAMS.unpack(3, sc.plant.actuator.compile(3))["ktv"]
    np.testing.assert_allclose(sc.plant.saturation, 10.0 * ktv, rtol=2e-3)


def _short(sc, duration):
    return sc.with_(sim=dataclasses.replace(sc.sim, duration=duration))


@pytest.mark.parametrize("bench", ["valve", "force"])
def test_one_second_on_the_bench_runs_and_reports(sc, sc_force, bench, tmp_path):
    """Not slow: 1 s of BC and the proposed controller on each bench (with each bench's
    gains), the verdict rows, and the actuators' null at t = 0 (zero torque)."""
    base = sc if bench == "valve" else sc_force
    res = run_section_v(progress=lambda *a, **k: None, scenario=_short(base, 1.0))
    assert res["BC"].scenario["controller"] == EXPERIMENT_BC[base.name].to_dict()
    for r in res.values():
        assert np.abs(r.signals["tau"][0]).max() < 1e-9
        assert np.isfinite(r.signals["p1"]).all() and np.isfinite(r.signals["volts"]).all()
    m = res["Proposed"].metrics
    assert m["status"] == "ok" and m["controller_evaluations"] == 1001
    rows = section_v_verdicts(res)
    for name in ("BC", "Proposed"):
        r = rows[name]
        s = res[name].signals
        late = s["t"] >= 1.0 - STEADY_WINDOW_S
        np.testing.assert_allclose(r["steady_max_abs_deg"],
                                   np.degrees(np.abs(s["e"][late]).max(axis=0)), rtol=1e-12)
        out = (s["e"] <= s["el"]) | (s["e"] >= s["eu"])
        assert r["inside"] == (~out.any(axis=0)).tolist()
        # implementability from the start-up on: the valve at +-10 V over the logged rows
        # (one per 1 ms sample) and the command beyond its limit over every plant step
        # (held between samples on the valve-only bench: the rows give the same fraction)
        m = res[name].metrics
        after = s["t"] >= m["startup"]
        np.testing.assert_array_equal(r["volts_limit_fraction"],
                                      (np.abs(s["volts"][after]) >= 10.0 * (1 - 1e-9))
                                      .mean(axis=0))
        if bench == "valve":
            sat = (np.abs(s["u_cmd"][after]) > np.asarray(base.plant.saturation)).mean(0)
            np.testing.assert_allclose(r["saturation_after_startup"], sat, atol=2 / after.sum())
            np.testing.assert_allclose(r["volts_limit_fraction"], sat, atol=2 / after.sum())
    # the first second: both inside the (wide) bounds
    assert all(rows["Proposed"]["inside"]) and all(rows["BC"]["inside"])
    assert "verdicts:" in format_section_v(rows)
    # Figs. 9-10 of the bench, and the arrays behind them (with the force loop: the torque
    # command and the applied torque too)
    key = {"valve": "valve_only", "force": "force_loop"}[bench]
    paths = section_v_figures(res, tmp_path, bench=key, title=key)
    assert [p.name for p in paths] == [f"fig9_{key}_errors.png", f"fig10_{key}_volts.png"]
    sp = res["Proposed"].signals
    with np.load(tmp_path / f"fig10_{key}_volts.npz") as z:
        np.testing.assert_array_equal(z["volts"], sp["volts"])
        np.testing.assert_array_equal(z["p2"], sp["p2"])
        assert ("tau" in z) == (bench == "force")
        if bench == "force":
            np.testing.assert_array_equal(z["tau"], sp["tau"])


def test_the_applied_torque_is_not_the_assumed_map(sc):
    """The bench's point: the actuator's torque differs from k_tv v (the NESO's input)."""
    res = simulate(_short(sc, 0.2))
    s = res.signals
    assert np.abs(s["tau"] - s["u_sat"]).max() > 10.0  # N.m


def _implementability(res, sc) -> dict:
    """Per joint, from 1 s on, over the logged rows (one per 1 ms sample): the fraction of
    samples with the valve command at +-10 V, with the controller's command beyond its
    saturation, and with the saturated command moving by its limit or more in one sample."""
    s = res.signals
    after = s["t"] >= 1.0
    umax = np.asarray(sc.plant.saturation, float)
    du = np.abs(np.diff(s["u_sat"], axis=0))[after[1:]]
    return {"at10V": (np.abs(s["volts"][after]) >= 10.0 - 1e-9).mean(axis=0),
            "sat": (np.abs(s["u_cmd"][after]) > umax).mean(axis=0),
            "jump": (du >= umax).mean(axis=0)}


@pytest.mark.slow
def test_section_v_verdicts(sc):
    """The 20 s valve-only bench (measured, docs/digital.md, "Gains for the benches"): BC
    leaves the bounds on joints 1 and 3; the proposed controller keeps joints 2 and 3 inside
    and leaves them on joint 1 (max |e| / bound 1.13): the loop limit-cycles between the
    +-10 V limits (joint 1 near the valve's null, where its pressure gain is highest), at
    the limits at 66-76 % of the samples; RMS and the steady-state error (max |e| over the
    last 2 s) as measured, the paper's 1.9 deg beside."""
    res = run_section_v(progress=lambda *a, **k: None, scenario=sc)
    rows = section_v_verdicts(res)
    bc, p = rows["BC"], rows["Proposed"]
    assert bc["status"] == p["status"] == "ok"
    assert bc["inside"] == [False, True, False]
    assert p["inside"] == [False, True, True]
    assert p["max_error_over_bound"][0] < 1.2 and max(p["max_error_over_bound"][1:]) < 0.85
    assert bc["max_error_over_bound"][2] > 3.0
    np.testing.assert_allclose(p["rms_deg"], [2.18, 0.53, 0.44], rtol=0.05)
    np.testing.assert_allclose(p["steady_max_abs_deg"], [1.24, 0.85, 0.78], rtol=0.1)
    assert max(p["steady_max_abs_deg"]) < 1.9  # below the paper's 1.9 deg
    imp = _implementability(res["Proposed"], sc)
    assert np.all(imp["at10V"] > 0.6)  # not implementable: a limit cycle between the rails


@pytest.mark.slow
def test_section_v_verdicts_with_the_force_loop(sc_force):
    """The 20 s bench with the inner force loop and the rule's gains (docs/digital.md):
    both controllers inside the bounds on every joint, and implementable: from 1 s on no
    sample with the valve at +-10 V, none with the command beyond its saturation, none with
    a jump of the command by its limit; steady-state errors well below the paper's 1.9 deg
    (max |e| over the last 2 s: proposed 0.05 / 0.07 / 0.09 deg, BC 0.23 / 0.15 / 0.29)."""
    res = run_section_v(progress=lambda *a, **k: None, scenario=sc_force)
    rows = section_v_verdicts(res)
    for name, steady in (("Proposed", [0.05, 0.07, 0.09]), ("BC", [0.23, 0.15, 0.29])):
        r = rows[name]
        assert r["status"] == "ok" and r["inside"] == [True, True, True], (name, r)
        assert max(r["max_error_over_bound"]) < 0.7
        np.testing.assert_allclose(r["steady_max_abs_deg"], steady, rtol=0.25, atol=0.01)
        imp = _implementability(res[name], sc_force)
        for key, v in imp.items():
            assert np.all(v == 0.0), (name, key, v)


def test_valve_limit_fraction_counts_the_rows_at_the_rated_volts():
    """ftoc.actuators.valve_limit_fraction: per joint, the rows from t0 on at |v| >= rated."""
    from ftoc.actuators import valve_limit_fraction

    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    v = np.array([[10.0, 0.0], [-10.0, 5.0], [9.99, -5.0], [-10.0, 4.0], [3.0, 5.0]])
    np.testing.assert_array_equal(valve_limit_fraction(t, v, 10.0, 0.15), [1 / 3, 0.0])
    np.testing.assert_array_equal(valve_limit_fraction(t, v, [10.0, 5.0]), [0.6, 0.6])
    assert np.isnan(valve_limit_fraction(t, v, 10.0, 1.0)).all()


def test_the_sensitivity_study_runs_the_two_benches():
    """studies/section_v_sensitivity.toml: 4 designs x 14 levels; its designs are the
    shipped benches (the force-loop cell: paper_experiment_force_loop.toml with K_f written
    out at the rule's values; the valve-only cell: paper_experiment.toml with k_tv written
    out at its default); a level sets the parameter it names (C_i on joints 1-2)."""
    from ftoc.scenario import scenario_from_dict
    from ftoc.studies.points import cells, point_doc
    from ftoc.studies.study import load_study

    spec = load_study(FILE.parents[1] / "studies" / "section_v_sensitivity.toml")
    cs = cells(spec)
    assert len(cs) == 56
    by = {c.label: c for c in cs}
    valve = scenario_from_dict(point_doc(spec, by["design: valve only, proposed; "
                                                  "parameter: nominal"].params))
    base = load_scenario(FILE)
    assert valve.controller == base.controller
    np.testing.assert_array_equal(valve.plant.actuator.compile(3),
                                  base.plant.actuator.compile(3))
    force = scenario_from_dict(point_doc(spec, by["design: force loop, proposed; "
                                                  "parameter: nominal"].params))
    ref = load_scenario(FORCE_FILE)
    assert force.controller == ref.controller
    rule = ref.plant.actuator.force_loop_design(3).gain
    np.testing.assert_array_equal(force.plant.actuator.force_loop.gain, rule)
    np.testing.assert_array_equal(force.plant.actuator.compile(3),
                                  ref.plant.actuator.compile(3))
    bc = scenario_from_dict(point_doc(spec, by["design: force loop, BC; "
                                               "parameter: C_i 4e-12"].params))
    assert bc.controller.to_dict() == EXPERIMENT_BC[ref.name].to_dict()
    assert [j.leak_internal for j in bc.plant.actuator.joints] == [4e-12, 4e-12, 1e-14]


def test_draw_band_mean_draws_each_windows_range_and_mean():
    """ftoc.plots.draw_band_mean: per window of ``width`` s, the band from the minimum to
    the maximum (of the signal and its envelopes) and the line through the mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ftoc.plots import draw_band_mean

    t = np.arange(0.0, 1.0, 0.01)  # 100 rows, windows of 0.25 s: 25 rows each
    y = np.sin(40 * t) + t
    hi = y + 0.5 * (t > 0.5)
    fig, ax = plt.subplots()
    draw_band_mean(ax, t, y, 0.25, y, hi, scale=2.0)
    line = ax.get_lines()[0]
    w = y.reshape(4, 25)
    np.testing.assert_allclose(line.get_ydata(), 2 * w.mean(axis=1), rtol=1e-12)
    np.testing.assert_allclose(line.get_xdata(), t[::25] + 0.125, rtol=1e-12)
    band = ax.collections[0].get_paths()[0].vertices
    np.testing.assert_allclose(band[:, 1].max(), 2 * hi.max(), rtol=1e-12)
    np.testing.assert_allclose(band[:, 1].min(), 2 * y.min(), rtol=1e-12)
    plt.close(fig)


def test_the_force_loop_actuator_compiles_once_per_parameters(sc_force):
    """HydraulicActuator.compile with a force loop keeps its vector per (actuator, n): the
    same parameters give the same vector (a copy: changing it changes no later call), other
    parameters their own, as computed without the store."""

    act = sc_force.plant.actuator
    first = act.compile(3)
    again = act.compile(3)
    np.testing.assert_array_equal(first, again)
    again[:] = 0.0
    np.testing.assert_array_equal(act.compile(3), first)
    np.testing.assert_array_equal(first, act._compile(3))  # the uncached computation
    other = dataclasses.replace(act, supply_pressure=80e5)
    np.testing.assert_array_equal(other.compile(3), other._compile(3))
    assert not np.array_equal(other.compile(3), first)
    from ftoc.actuators import hydraulic

    assert len(hydraulic._COMPILED) <= 64


def test_a_study_point_records_the_valve_at_its_limit(sc):
    """The study metric volts_limit_fraction (and saturation_after_startup) of a point of
    the valve-only bench: the fraction of its logged samples from sim.startup on with the
    valve at +-10 V, recomputed here from the same run's signals."""
    from ftoc.studies.execute import run_point

    short = _short(sc, 0.8)
    out = run_point(short.to_dict(), metrics=("volts_limit_fraction",
                                               "saturation_after_startup"))
    assert out["status"] == "ok"
    res = simulate(short)
    s = res.signals
    after = s["t"] >= res.metrics["startup"]
    want = (np.abs(s["volts"][after]) >= 10.0 * (1 - 1e-9)).mean(axis=0)
    np.testing.assert_array_equal(out["metrics"]["volts_limit_fraction"], want)
    np.testing.assert_array_equal(out["metrics"]["saturation_after_startup"],
                                  res.metrics["saturation_after_startup"])
