"""The one table reader (ftoc.schema) and the one whole-scenario check (validate_scenario).

* every error of the reader names the full dotted key, in ``.key`` and in the message, for
  any error type (a scenario's, a study's);
* every ``ScenarioError`` raised in ``src/`` names its key where it is raised: no key is
  read back from a message;
* parsing builds no compiled array: the shipped scenarios load with every ``compile`` of the
  parts replaced by a trap;
* ``check_scenario`` (the command line) and ``prepare`` (every engine) refuse a bad scenario
  with the same error, key and message.
"""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import ftoc
from ftoc.errors import ScenarioError
from ftoc.schema import Table, read_fields

SRC = Path(ftoc.__file__).parent


def test_reader_names_the_full_key():
    t = Table({"friction": {"b": "five", "c": [1.0, [2.0]]}, "n": 2.5}, "plant")
    with pytest.raises(ScenarioError) as err:
        t.table("friction").array("b", max_depth=1)
    assert err.value.key == "plant.friction.b" and str(err.value).startswith("plant.friction.b")
    with pytest.raises(ScenarioError) as err:
        t.table("friction").array("c")
    assert err.value.key == "plant.friction.c"  # a ragged array
    with pytest.raises(ScenarioError) as err:
        t.integer("n")
    assert err.value.key == "plant.n"
    with pytest.raises(ScenarioError, match=r"did you mean 'plant\.friction'") as err:
        Table({"frictoin": {}}, "plant").only(("friction", "noise"))
    assert err.value.key == "plant.frictoin"
    with pytest.raises(ScenarioError) as err:
        t.table("fault")
    assert err.value.key == "plant.fault" and "missing table '[plant.fault]'" in str(err.value)


def test_reader_raises_the_documents_own_error_type():
    from ftoc.studies.spec import StudyError

    t = Table({"samples": 0, "low": "x"}, "random", StudyError)
    with pytest.raises(StudyError, match=r"random\.samples must be an integer >= 1") as err:
        t.integer("samples", minimum=1)
    assert err.value.key == "random.samples"
    with pytest.raises(StudyError, match=r"random\.low must be a finite number"):
        t.number("low", finite=True)


def test_fields_are_read_by_their_declared_type():
    from ftoc.config import SimConfig

    t = Table({"duration": 2, "timing": "sampled", "sample_period": 1e-3, "log_every": 5.0},
              "sim")
    assert read_fields(t, SimConfig) == {"duration": 2.0, "timing": "sampled",
                                         "sample_period": 1e-3, "log_every": 5}
    with pytest.raises(ScenarioError, match="sim.integrator must be 'rk4' or 'dopri5' or "
                                            "'rodas4'"):
        read_fields(Table({"integrator": "euler"}, "sim"), SimConfig)

    @dataclasses.dataclass
    class Odd:
        x: complex = 1j

    with pytest.raises(TypeError, match="Odd.x: no file form"):  # a bug of the class
        read_fields(Table({"x": 1}, "odd"), Odd)


def test_a_moved_error_keeps_its_text():
    from ftoc.robots import Arm3

    with pytest.raises(ScenarioError) as err:
        Arm3.from_dict({"masses": [-1.0, 0.5, 0.5]}, "plant.robot")
    assert err.value.key == "plant.robot.masses"
    assert str(err.value).startswith("plant.robot.masses must be > 0")


def _calls_without_key(tree: ast.AST) -> list[int]:
    names = ("ScenarioError", "ResultError")
    return [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, "id", getattr(n.func, "attr", None)) in names
            and not any(k.arg == "key" for k in n.keywords)]


def test_every_scenario_error_names_its_key():
    """Where a ScenarioError is raised, its key is named (the key is never parsed back out of
    the message, as the regex of errors.py once did)."""
    missing = {str(p.relative_to(SRC)): lines for p in sorted(SRC.rglob("*.py"))
               if (lines := _calls_without_key(ast.parse(p.read_text())))}
    assert missing == {}
    planted = ast.parse("raise ScenarioError('sim.dt must be > 0')\n"
                        "raise ScenarioError('x', key='x')\n")
    assert _calls_without_key(planted) == [1]


@pytest.mark.parametrize("name", ["paper_reproduction", "paper_experiment",
                                  "paper_experiment_force_loop", "tuned_payload"])
def test_parsing_compiles_nothing(name, monkeypatch):
    """scenario_from_dict checks every value (each part's validate) but compiles no part:
    the compiled arrays are built once, by loop.prepare, after validate_scenario."""
    from ftoc.controllers import BC, FBCST, PPC, Proposed
    from ftoc.funnel import ExponentialBound, Funnel
    from ftoc.observers import NESO
    from ftoc.plant import Plant
    from ftoc.reference import Reference
    from ftoc.scenario import load_scenario
    from ftoc.sensors import Encoder

    def trap(*args, **kw):
        raise AssertionError("compiled while parsing")

    for cls, meth in ((Encoder, "compile"), (Proposed, "compile"), (FBCST, "compile"),
                      (BC, "compile"), (PPC, "compile"), (NESO, "compile"),
                      (ExponentialBound, "arrays"), (Funnel, "compile"), (Plant, "compile"),
                      (Reference, "compile")):
        monkeypatch.setattr(cls, meth, trap)
    sc = load_scenario(name)
    assert sc.robot.n == len(sc.q0)


def _bad_scenarios():
    from ftoc.config import SimConfig
    from ftoc.controllers import PPC
    from ftoc.paper import paper_scenario
    from ftoc.plant import MeasurementNoise
    from ftoc.robots import Arm3

    sc = paper_scenario("BC", sim=SimConfig(duration=0.01, dt=1e-4, rms_window=(0.0, None)))
    rep = dataclasses.replace
    return {
        "initial.q0": sc.with_(q0=(0.0, 2.0, 0.5)),
        "initial.qd0": sc.with_(qd0=(0.0, math.nan, 0.0)),
        "plant.noise.hold": sc.with_(plant=rep(sc.plant, noise=MeasurementNoise(
            power=1e-8, hold=1.5e-4))),
        "plant.friction.b": sc.with_(plant=rep(sc.plant, friction=rep(sc.plant.friction,
                                                                       b=-1.0))),
        "controller.rho2_0": sc.with_(controller=PPC(rho2_0=0.5, rho2_inf=0.1),
                                      qd0=(3.0, 0.0, 0.0)),
        "controller.K1": sc.with_(controller=rep(sc.controller, K1=0.0)),
        "controller.alpha_dot": paper_scenario("FBCST", sim=SimConfig(
            duration=0.01, dt=1e-4, rms_window=(0.0, None), integrator="dopri5")).with_(
            controller=rep(paper_scenario("FBCST").controller, alpha_dot="backward")),
        "sim.rms_window": sc.with_(sim=SimConfig(duration=0.01, dt=1e-4)),
        "funnel.upper.rate": sc.with_(funnel=type(sc.funnel).exponential(
            rep(sc.funnel.upper, rate=-1.0))),
        "plant.robot": sc.with_(plant=rep(sc.plant, robot=_TwoJoints(Arm3()))),
    }


class _TwoJoints:
    """A robot of the wrong size (the joint count is all validate_scenario reads of it)."""

    def __init__(self, robot):
        self.robot = robot

    n = 2

    def to_dict(self):
        return {"type": "arm3"}


@pytest.mark.parametrize("key", list(_bad_scenarios()))
def test_check_scenario_and_prepare_refuse_alike(key):
    """One validate_scenario: the command line's check and every engine's give the same
    error (type, key, message) before anything is compiled or run."""
    from ftoc.loop import prepare
    from ftoc.scenario import check_scenario

    sc = _bad_scenarios()[key]
    errors = []
    for check in (check_scenario, prepare):
        with pytest.raises(ScenarioError) as err:
            check(sc)
        errors.append(err.value)
    a, b = errors
    assert a.key == b.key == key and str(a) == str(b), (str(a), str(b))
    assert key in str(a)


def test_prepare_compiles_after_validation():
    """A valid scenario prepares to the same arrays as before the one check (the NESO starts
    at the measured position, the bounds' table is the paper's)."""
    from ftoc.loop import prepare
    from ftoc.paper import paper_scenario

    p = prepare(paper_scenario("Proposed"))
    assert p.nsteps == 300000 and p.sub == 0 and p.hold_steps == p.nsteps + 1
    np.testing.assert_array_equal(p.x0[6:9], p.x0[:3])
