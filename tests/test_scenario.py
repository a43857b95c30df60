"""Scenario files: TOML/JSON <-> Scenario, unknown keys, types, ranges, units, round trips."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ftoc import SimConfig, simulate
from ftoc._files import json_safe
from ftoc.controllers import BC, FBCST, Proposed
from ftoc.funnel import ExponentialBound, Funnel
from ftoc.observers import NESO, LinearESO
from ftoc.paper import paper_scenario
from ftoc.reference import Reference
from ftoc.robots import Arm3
from ftoc.scenario import (
    controller_for,
    load_scenario,
    scenario_from_dict,
    scenario_to_toml,
)

PAPER_TOML = Path(__file__).resolve().parents[1] / "scenarios" / "paper_sim.toml"


def paper_doc() -> dict:
    """The shipped Section IV file, parsed (a fresh copy each time)."""
    return tomllib.loads(PAPER_TOML.read_text())


def with_key(doc: dict, dotted: str, value) -> dict:
    """A copy of ``doc`` with the dotted key set (intermediate tables created)."""
    doc = copy.deepcopy(doc)
    *path, last = dotted.split(".")
    t = doc
    for k in path:
        t = t.setdefault(k, {})
    t[last] = value
    return doc


def without_key(doc: dict, dotted: str) -> dict:
    doc = copy.deepcopy(doc)
    *path, last = dotted.split(".")
    t = doc
    for k in path:
        t = t[k]
    del t[last]
    return doc


def via_json(d: dict) -> dict:
    """What a metrics.json holds: ``json_safe`` (non-finite floats as strings), then JSON."""
    return json.loads(json.dumps(json_safe(d)))


# --- the shipped file ----------------------------------------------------------------------
def test_paper_file_is_paper_scenario():
    sc = load_scenario(PAPER_TOML)
    ref = paper_scenario("Proposed")
    a, b = sc.to_dict(), ref.to_dict()
    a.pop("name")
    b.pop("name")
    assert a == b
    assert sc.name == "paper_sim"
    # the decisions the file documents
    assert sc.plant.noise.power == 0.0 and sc.plant.noise.unit == "deg"
    assert sc.q0 == tuple(math.radians(x) for x in (0.0, 22.9, 28.6))


def test_paper_file_noise_switch_gives_paper_noise():
    sc = scenario_from_dict(with_key(paper_doc(), "plant.noise.power", 57e-8))
    assert sc.plant.to_dict() == paper_scenario("Proposed", noise=True).plant.to_dict()


# --- round trips ---------------------------------------------------------------------------
def _variants():
    base = paper_scenario("Proposed", noise=True)
    sc_bc = paper_scenario("BC", sim=SimConfig(duration=2.0, dt=1e-3, timing="sampled",
                                               sample_period=2e-3, rms_window=(0.5, 1.5)))
    asym = Funnel.exponential(upper=ExponentialBound(0.9, [5e-3, 6e-3, 7e-3], 0.4),
                              lower=ExponentialBound(0.7, 4e-3, [0.3, 0.4, 0.5]))
    mixed = base.with_(
        controller=Proposed(K10=[[15.0, 0, 0], [0, 25.0, 0], [0, 0, 20.0]], beta=[0.7, 0.8, 0.75],
                            alpha_dot="backward", observer=LinearESO(300.0)),
        funnel=asym,
        plant=dataclasses.replace(base.plant, robot=Arm3(payload=0.25, mass_model="rod"),
                                  saturation=[2000.0, math.inf, 1500.0]),
        reference=Reference.sines([0.1, 0.2, 0.3], [[0.1, 0.05], [0.2, 0.0], [0.3, 0.1]],
                                  [[0.5, 1.0], [0.5, 0.5], [0.25, 2.0]]),
        qd0=(0.1, -0.2, 0.0))
    return {"proposed_noise": base, "fbcst": paper_scenario("FBCST"), "bc_sampled": sc_bc,
            "mixed": mixed}


@pytest.mark.parametrize("name", list(_variants()))
def test_to_dict_round_trip(name):
    sc = _variants()[name]
    d = sc.to_dict()
    assert scenario_from_dict(d).to_dict() == d
    assert scenario_from_dict(via_json(d)).to_dict() == d  # strings "inf", null
    assert scenario_from_dict(tomllib.loads(scenario_to_toml(sc))).to_dict() == d


def test_round_trip_behaves_the_same():
    sc = paper_scenario("Proposed", sim=SimConfig(duration=0.05, dt=1e-4, rms_window=(0.0, None)))
    again = scenario_from_dict(via_json(sc.to_dict()))
    r1, r2 = simulate(sc), simulate(again)
    assert r1.metrics["rms"] == r2.metrics["rms"]
    np.testing.assert_array_equal(r1.signals["u_cmd"], r2.signals["u_cmd"])


def test_metrics_json_loads_directly(tmp_path):
    sc = paper_scenario("FBCST", sim=SimConfig(duration=0.02, dt=1e-4, rms_window=(0.0, None)))
    res = simulate(sc)
    res.save(tmp_path / "run")
    for source in (tmp_path / "run" / "metrics.json", tmp_path / "run"):
        again = load_scenario(source)
        assert again.to_dict() == sc.to_dict()
    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert scenario_from_dict(doc).to_dict() == sc.to_dict()
    with pytest.raises(ValueError, match="unknown key 'extra'"):
        scenario_from_dict({**doc, "extra": 1})


def test_json_and_toml_files_and_default_name(tmp_path):
    d = paper_doc()
    del d["name"]
    p = tmp_path / "my_run.json"
    p.write_text(json.dumps(d))
    assert load_scenario(p).name == "my_run"
    t = tmp_path / "other.toml"
    t.write_text(scenario_to_toml(paper_scenario("BC")).replace('name = "paper_sim"\n', ""))
    assert load_scenario(t).name == "other"
    assert scenario_from_dict(d).name == "scenario"
    bad = tmp_path / "x.yaml"
    bad.write_text("a: 1")
    with pytest.raises(ValueError, match=r"\.toml or \.json"):
        load_scenario(bad)
    broken = tmp_path / "broken.toml"
    broken.write_text("a = [")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_scenario(broken)
    with pytest.raises(OSError):
        load_scenario(tmp_path / "missing.toml")


def test_file_errors_start_with_the_path(tmp_path):
    p = tmp_path / "typo.toml"
    p.write_text("[plant]\nfrictoin = 1\n")
    with pytest.raises(ValueError, match=r"typo\.toml: unknown key 'plant\.frictoin'"):
        load_scenario(p)


# --- unknown and missing keys --------------------------------------------------------------
@pytest.mark.parametrize("dotted", [
    "plnt", "plant.frictoin", "plant.friction.bb", "plant.force.time", "plant.fault.onst",
    "plant.noise.sed", "plant.robot.mas", "robot.lenghts", "reference.offst",
    "funnel.upper.rho", "funnel.lower.rate_", "funnel.midle", "controller.K3",
    "controller.observer.gama", "initial.q00", "sim.dtt",
])
def test_unknown_key_names_full_path(dotted):
    with pytest.raises(ValueError, match=rf"unknown key '{dotted}'"):
        scenario_from_dict(with_key(paper_doc(), dotted, 1.0))


def test_unknown_key_suggests_the_right_one():
    with pytest.raises(ValueError, match=r"did you mean 'plant\.friction'"):
        scenario_from_dict(with_key(paper_doc(), "plant.frictoin", {}))


def test_keys_of_another_controller_are_unknown():
    d = with_key(paper_doc(), "controller.type", "bc")
    with pytest.raises(ValueError, match="unknown key 'controller.K10'"):
        scenario_from_dict(d)


@pytest.mark.parametrize("dotted, match", [
    ("reference", r"missing table '\[reference\]'"),
    ("funnel", r"missing table '\[funnel\]'"),
    ("controller", r"missing table '\[controller\]'"),
    ("initial", r"missing table '\[initial\]'"),
    ("funnel.upper", r"missing table '\[funnel.upper\]'"),
    ("controller.type", "missing key 'controller.type'"),
    ("initial.q0", "missing key 'initial.q0'"),
    ("reference.offset", "missing key 'reference.offset'"),
    ("funnel.upper.rate", "missing key 'funnel.upper.rate'"),
])
def test_missing_key(dotted, match):
    with pytest.raises(ValueError, match=match):
        scenario_from_dict(without_key(paper_doc(), dotted))


# --- bad types and shapes ------------------------------------------------------------------
@pytest.mark.parametrize("dotted, value, match", [
    ("plant", 3, "plant must be a table"),
    ("sim.dt", "fast", "sim.dt must be a number"),
    ("sim.duration", True, "sim.duration must be a number"),
    ("sim.log_every", 2.5, "sim.log_every must be an integer"),
    ("sim.rms_window", 0.1, r"sim.rms_window must be \[start\]"),
    ("sim.timing", "discrete", "sim.timing must be 'continuous' or 'sampled'"),
    ("name", 3, "name must be a string"),
    ("robot.type", "ur5", "robot.type must be 'arm3'"),
    ("robot.lengths", [0.1, 0.5], "robot.lengths must have 3 entries"),
    ("robot.mass_model", "cloud", "robot.mass_model must be 'point' or 'rod'"),
    ("plant.friction.b", "five", "plant.friction.b must be a number or a list of numbers"),
    ("plant.friction.psi", [50.0, "x", 50.0], r"plant.friction.psi\[1\] must be a number"),
    ("plant.noise.unit", "grad", "plant.noise.unit must be 'rad' or 'deg'"),
    ("plant.noise.seed", 1.5, "plant.noise.seed must be an integer"),
    ("plant.force.values", [[0.0, 0.0]], r"plant.force.values must be a list of \[fx, fy, fz\]"),
    ("plant.force.values", [[0.0, 0.0, 1.0], [1.0, 2.0, 3.0]], "one .* per entry"),
    ("plant.saturation", [[1.0]], r"plant.saturation\[0\] must be a number, got a list"),
    ("reference.type", "spline", "reference.type must be 'sines'"),
    ("reference.unit", "grad", "reference.unit must be 'rad' or 'deg'"),
    ("reference.offset", [0.0, 1.0], "reference.offset must have 3 entries"),
    ("reference.amplitude", [[1.0, 2.0], [3.0]], "reference.amplitude must be a rectangular"),
    ("reference.amplitude", [[1.0], [2.0]], r"reference.amplitude must have shape \(3, K\)"),
    ("funnel.type", "linear", "funnel.type must be 'exponential'"),
    ("funnel.upper", 0.8, "funnel.upper must be a table"),
    ("funnel.upper.rho0", [[0.8]], r"funnel.upper.rho0\[0\] must be a number"),
    ("controller.type", "pid", "controller.type must be 'bc', 'fbcst', 'proposed' or 'ppc'"),
    ("controller.K20", [1.0, 2.0], "controller.K20 must be a scalar, a length-3 vector"),
    ("controller.K21", [[1.0, 2.0, 0], [0, 1.0, 0], [0, 0, 1.0]],
     "controller.K21 must be diagonal"),
    ("controller.alpha_dot", 3, "controller.alpha_dot must be a string"),
    ("controller.observer.type", "kalman", "controller.observer.type must be 'neso' or"),
    ("initial.q0", [0.0, 1.0], "initial.q0 must have 3 entries"),
    ("initial.qd0", "zero", "initial.qd0 must be a list of numbers"),
    ("initial.unit", "turns", "initial.unit must be 'rad' or 'deg'"),
])
def test_bad_type_names_key(dotted, value, match):
    with pytest.raises(ValueError, match=match):
        scenario_from_dict(with_key(paper_doc(), dotted, value))


# --- bad values: the configuration classes' checks, with the file's key -------------------
@pytest.mark.parametrize("dotted, value, match", [
    ("robot.masses", [-1.0, 0.5, 0.5], r"^robot.masses must be > 0"),
    ("robot.g", -9.81, r"^robot.g must be >= 0"),
    ("plant.robot.payload", -1.0, r"^plant.robot.payload must be finite and >= 0"),
    ("plant.robot.mass_scale", [1.0, 0.0, 1.0], r"^plant.robot.mass_scale must be > 0"),
    ("plant.friction.b", -1.0, r"^plant.friction.b must be >= 0"),
    ("plant.friction.psi", 0.0, r"^plant.friction.psi must be > 0"),
    ("plant.fault.factor", 1.5, r"^plant.fault.factor must be in \(0, 1\]"),
    ("plant.fault.onset", -1.0, r"^plant.fault.onset must be finite and >= 0"),
    ("plant.saturation", 0.0, r"^plant.saturation must be > 0"),
    ("plant.noise.power", -1.0, r"^plant.noise.power must be finite and >= 0"),
    ("plant.noise.hold", 0.0, r"^plant.noise.hold must be finite and > 0"),
    ("plant.force.sign", 2.0, r"^plant.force.sign must be \+1 or -1"),
    ("plant.force.times", [math.nan], r"^plant.force.times and plant.force.values must be"),
    ("reference.frequency_hz", -0.5, r"^reference.frequency_hz must be >= 0"),
    ("reference.phase", "nan", r"^reference.phase must be finite"),
    ("funnel.upper.rho0", -0.8, r"^funnel.upper.rho0 must be > 0"),
    ("funnel.upper.rho_inf", [1e-3, 0.0, 1e-3], r"^funnel.upper.rho_inf must be > 0"),
    ("funnel.lower", {"rho0": 0.8, "rho_inf": 1e-3, "rate": -1.0},
     r"^funnel.lower.rate must be >= 0"),
    ("controller.K10", 0.0, r"^controller.K10 must be > 0"),
    ("controller.beta", 1.5, r"^controller.beta must satisfy 0 < beta < 1"),
    ("controller.guard", 0.6, r"^controller.guard must satisfy"),
    ("controller.z_reg", "inf", r"^controller.z_reg must be finite"),
    ("controller.alpha_dot", "forward", r"^controller.alpha_dot must be 'analytic'"),
    ("controller.observer.gamma", -1.0, r"^controller.observer.gamma must be > 0"),
    ("controller.observer.lam", 1.2, r"^controller.observer.lam must satisfy 0 < lam < 1"),
    ("controller.observer.eps", 0.0, r"^controller.observer.eps must be > 0"),
    ("sim.dt", -1e-4, r"^sim.dt must be finite and > 0"),
    ("sim.duration", 0.12345, r"^sim.duration = 0.12345 must be a positive multiple"),
    ("sim.log_every", 0, r"^sim.log_every must be an integer >= 1"),
    ("sim.rms_window", [0.1, 40.0], r"^sim.rms_window must satisfy"),
    ("sim.sample_period", 1e-3, r"^sim.sample_period is only used with timing = 'sampled'"),
])
def test_bad_value_names_key(dotted, value, match):
    with pytest.raises(ValueError, match=match):
        scenario_from_dict(with_key(paper_doc(), dotted, value))


def test_force_times_must_increase():
    d = with_key(paper_doc(), "plant.force", {"times": [2.0, 1.0],
                                              "values": [[0, 0, 1], [0, 0, 2]]})
    with pytest.raises(ValueError, match="^plant.force.times must be strictly increasing"):
        scenario_from_dict(d)


def test_sampled_needs_period():
    with pytest.raises(ValueError, match="sim.sample_period is required"):
        scenario_from_dict(with_key(paper_doc(), "sim.timing", "sampled"))


def test_callable_parts_cannot_be_loaded():
    sc = paper_scenario("BC")
    f = sc.reference.evaluate
    d = sc.with_(reference=Reference.from_callable(lambda t: f(t).transpose(1, 0, 2), 3))
    with pytest.raises(ValueError, match="reference.type = 'callable' cannot be loaded"):
        scenario_from_dict(via_json(d.to_dict()))
    d = sc.with_(funnel=Funnel.from_callable(lambda t: None, 3))
    with pytest.raises(ValueError, match="funnel.type = 'callable' cannot be loaded"):
        scenario_from_dict(via_json(d.to_dict()))


# --- units, defaults, overrides ------------------------------------------------------------
def test_units_deg_and_rad_agree():
    d = paper_doc()
    rad = with_key(d, "initial", {"q0": [math.radians(x) for x in (0.0, 22.9, 28.6)],
                                  "qd0": [math.radians(10.0), 0.0, 0.0]})
    deg = with_key(d, "initial", {"unit": "deg", "q0": [0.0, 22.9, 28.6],
                                  "qd0": [10.0, 0.0, 0.0]})
    a, b = scenario_from_dict(rad), scenario_from_dict(deg)
    np.testing.assert_allclose(a.q0, b.q0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(a.qd0, b.qd0, rtol=0, atol=1e-15)
    ref = d["reference"]
    rref = {**ref, "unit": "rad", "offset": [math.radians(x) for x in ref["offset"]],
            "amplitude": [[math.radians(a) for a in row] for row in ref["amplitude"]]}
    ra = scenario_from_dict(with_key(d, "reference", rref)).reference.evaluate([0.3, 1.7])
    rb = scenario_from_dict(d).reference.evaluate([0.3, 1.7])
    np.testing.assert_allclose(ra, rb, rtol=1e-14, atol=1e-14)


def test_defaults_are_the_paper_gains_and_class_defaults():
    d = {"reference": paper_doc()["reference"], "funnel": {"upper": {"rho0": 0.805,
                                                                      "rho_inf": 5e-3,
                                                                      "rate": 0.4}},
         "controller": {"type": "Proposed"}, "initial": {"q0": [0.0, 0.4, 0.5]}}
    sc = scenario_from_dict(d)
    assert sc.controller.to_dict() == paper_scenario("Proposed").controller.to_dict()
    assert sc.robot.to_dict() == Arm3().to_dict()
    assert sc.plant.robot is sc.robot  # no [plant.robot]: the true robot is the nominal one
    assert sc.sim == SimConfig()
    assert sc.plant.friction.to_dict() == {"b": 0.0, "c": 0.0, "psi": 1.0}  # ideal plant
    assert sc.qd0 is None
    assert sc.funnel.to_dict()["lower"] == sc.funnel.to_dict()["upper"]  # mirrored


def test_plant_robot_overrides_the_nominal_robot():
    d = with_key(paper_doc(), "robot.masses", [0.5, 0.6, 0.7])
    d = with_key(d, "plant.robot", {"payload": 0.25, "mass_model": "rod"})
    sc = scenario_from_dict(d)
    true = sc.plant.robot
    assert true.masses == (0.5, 0.6, 0.7) and true.lengths == sc.robot.lengths
    assert true.payload == 0.25 and true.mass_model == "rod"
    assert sc.robot.payload == 0.0 and sc.robot.mass_model == "point"


def test_observer_table_and_linear_eso():
    d = with_key(paper_doc(), "controller.observer", {"gamma": 180})
    obs = scenario_from_dict(d).controller.observer
    assert obs == NESO(gamma=180.0, eps=2.8, lam=0.91)
    d = with_key(paper_doc(), "controller.observer", {"type": "linear", "gamma": 300.0})
    assert scenario_from_dict(d).controller.observer == LinearESO(300.0)
    d = with_key(d, "controller.observer.eps", 1.0)
    with pytest.raises(ValueError, match="controller.observer.eps is not used"):
        scenario_from_dict(d)


def test_nonfinite_strings_from_json():
    d = with_key(paper_doc(), "plant.saturation", "inf")
    d = with_key(d, "controller.observer.eps", "inf")
    sc = scenario_from_dict(d)
    assert sc.plant.saturation == math.inf and sc.controller.observer.eps == math.inf


@pytest.mark.parametrize("window, expected", [
    ([0.1], (0.1, None)), ([0.1, "end"], (0.1, None)), ([0.1, None], (0.1, None)),
    ([0.5, 20], (0.5, 20.0)),
])
def test_rms_window_forms(window, expected):
    sc = scenario_from_dict(with_key(paper_doc(), "sim.rms_window", window))
    assert sc.sim.rms_window == expected


def test_sampled_timing_from_file():
    d = with_key(paper_doc(), "sim.timing", "sampled")
    d = with_key(d, "sim.sample_period", 1e-3)
    sim = scenario_from_dict(d).sim
    assert sim.timing == "sampled" and sim.sample_period == 1e-3
    assert sim.validate() == (300000, 10)


def test_controller_for_switching():
    custom = FBCST(K10=(1.0, 2.0, 3.0), K21=7.0)
    p = controller_for("proposed", custom)
    assert isinstance(p, Proposed) and p.K10 == (1.0, 2.0, 3.0) and p.K21 == 7.0
    assert p.observer == paper_scenario("Proposed").controller.observer
    back = controller_for("fbcst", p)
    assert type(back) is FBCST and back.K10 == (1.0, 2.0, 3.0)
    assert controller_for("bc", custom) == BC()
    assert controller_for("FBCST", BC()) == FBCST()
    assert controller_for("fbcst", custom) is custom
    with pytest.raises(ValueError, match="controller must be"):
        controller_for("pid")


# --- URDF robots ---------------------------------------------------------------------------
def _ur5_doc() -> dict:
    return {
        "name": "ur5",
        "robot": {"type": "urdf", "example_robot_data": "ur_description/urdf/ur5_robot.urdf"},
        "plant": {"robot": {"payload": 0.5}, "saturation": 150.0},
        "reference": {"offset": [0.0, -1.0, 1.0, 0.0, 0.5, 0.0], "amplitude": [0.2] * 6,
                      "frequency_hz": 0.25},
        "funnel": {"upper": {"rho0": 0.5, "rho_inf": 5e-3, "rate": 0.5}},
        "controller": {"type": "bc", "K1": 20.0, "K2": 50.0},
        "initial": {"q0": [0.0, -1.0, 1.0, 0.0, 0.5, 0.0]},
        "sim": {"duration": 0.01, "rms_window": [0.0]},
    }


def test_urdf_robot_from_example_robot_data():
    pytest.importorskip("pinocchio")
    try:
        sc = scenario_from_dict(_ur5_doc())
    except ValueError as err:
        if "example-robot-data" in str(err):
            pytest.skip(str(err))
        raise
    assert sc.robot.n == 6 and sc.robot.to_dict()["type"] == "urdf"
    assert sc.plant.robot.payload == 0.5 and sc.robot.payload == 0.0
    d = sc.to_dict()
    assert scenario_from_dict(via_json(d)).to_dict() == d
    assert scenario_from_dict(tomllib.loads(scenario_to_toml(sc))).to_dict() == d


@pytest.mark.parametrize("dotted, value, match", [
    ("robot.path", "/nonexistent/robot.urdf", "needs exactly one of 'robot.path'"),
    ("robot.ee_frmae", "tool0", "unknown key 'robot.ee_frmae'"),
    ("robot.locked_joints", "wrist_3_joint", "robot.locked_joints must be a list"),
    ("plant.robot.mass_scale", 0.0, "^plant.robot.mass_scale must be finite and > 0"),
    ("controller.K1", [1.0, 2.0, 3.0], "controller.K1 must be a scalar, a length-6 vector"),
])
def test_urdf_robot_errors(dotted, value, match):
    pytest.importorskip("pinocchio")
    doc = with_key(_ur5_doc(), dotted, value)
    with pytest.raises(ValueError, match=match):
        scenario_from_dict(doc)


def test_urdf_missing_file():
    pytest.importorskip("pinocchio")
    doc = with_key(without_key(_ur5_doc(), "robot.example_robot_data"), "robot.path",
                   "/nonexistent/robot.urdf")
    with pytest.raises(ValueError, match="robot.path: no such URDF file"):
        scenario_from_dict(doc)


def test_reproduction_file_is_the_reproduction_scenario():
    from ftoc.paper import reproduction_scenario

    sc = load_scenario(PAPER_TOML.with_name("paper_reproduction.toml"))
    a, b = sc.to_dict(), reproduction_scenario("Proposed").to_dict()
    a.pop("name")
    b.pop("name")
    assert a == b
