"""Generated C against the kernels (``ftoc codegen``; docs/realtime.md).

The oracle is ftoc itself: the C is compiled by the system compiler, driven with the
measurements of a sampled ``simulate`` run logged at every sample, and must give the run's
commands at every sample to 1e-9 relative (1e-9 N.m absolute below 1 N.m); in the loop on
ftoc's plant (ctypes) it must give the native run's metrics to 1e-9.  Runs are short (0.2 to
0.5 s) and reuse the suite's compiled loop.
"""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ftoc import SimConfig
from ftoc.codegen.build import FP, STRICT, Controller, compilers, shared_library
from ftoc.codegen.check import (
    FTOC_ERR_INPUT,
    FTOC_ERR_NONFINITE,
    FTOC_ERR_SINGULAR,
    RTOL,
    compare_metrics,
    logged_at_every_sample,
    replay,
    software_in_the_loop,
)
from ftoc.codegen.emit import CodegenError, generate
from ftoc.paper import paper_scenario
from ftoc.plant import MeasurementNoise
from ftoc.run import simulate
from ftoc.sensors import Encoder

pytestmark = pytest.mark.skipif(not compilers(), reason="no C compiler (gcc or clang)")

ERR_RESET = 5


def sampled(law: str, ts: float, duration: float = 0.3, **sim) -> object:
    """Section IV with the controller sampled at ``ts``, a row logged per sample."""
    sc = paper_scenario(law, sim=SimConfig(duration=duration, dt=1e-4, timing="sampled",
                                           sample_period=ts, rms_window=(0.0, None), **sim))
    return logged_at_every_sample(sc)


def with_controller(sc, **changes):
    return sc.with_(controller=dataclasses.replace(sc.controller, **changes))


def with_observer(sc, **changes):
    return with_controller(sc, observer=dataclasses.replace(sc.controller.observer, **changes))


def compiled(sc, tmp_path: Path, precision: str = "double", cc: str | None = None):
    gen = generate(sc, precision=precision)
    d = tmp_path / f"code_{precision}"
    d.mkdir(parents=True, exist_ok=True)
    for name, text in gen.files.items():
        (d / name).write_text(text)
    return Controller(shared_library(d, d / "libftoc_controller.so", cc=cc), gen)


def check_replay(sc, tmp_path):
    res = simulate(sc)
    rep = replay(compiled(sc, tmp_path), res)
    nsteps, sub = sc.sim.validate()
    assert rep.samples == nsteps // sub + 1
    assert rep.max_error <= RTOL, (rep.max_error, rep.worst_time, rep.worst_joint)
    assert rep.max_error_sat <= RTOL
    return rep


@pytest.mark.parametrize("ts", [1e-4, 1e-3])
@pytest.mark.parametrize("law", ["BC", "FBCST", "Proposed", "PPC"])
def test_replay_of_section_iv_reproduces_every_command(law, ts, tmp_path):
    check_replay(sampled(law, ts), tmp_path)


def test_replay_proposed_with_one_sample_delay_and_rk4_observer(tmp_path):
    sc = with_observer(sampled("Proposed", 1e-3, 0.5, delay=1), discretisation="rk4")
    check_replay(sc, tmp_path)


def test_replay_zoh_observer_substeps_and_backward_alpha_with_the_guard(tmp_path):
    """Branches beyond the Section IV defaults: the ZOH observer at two substeps, and
    FBCST's backward difference under a wide guard band and a two-sample delay."""
    sc = with_observer(sampled("Proposed", 1e-3, 0.3), discretisation="zoh", rate=2)
    check_replay(sc, tmp_path / "zoh")
    sc = with_controller(sampled("FBCST", 1e-3, 0.3, delay=2), alpha_dot="backward",
                         guard=0.3)
    rep = check_replay(sc, tmp_path / "backward")
    assert rep.statuses.get(1, 0) > 10


def panda(duration: float, ts: float = 1e-4):
    from ftoc.overrides import load_with_sets

    sc = load_with_sets("panda", [])
    sim = dataclasses.replace(sc.sim, duration=duration, timing="sampled", sample_period=ts,
                              rms_window=(0.0, None))
    return logged_at_every_sample(sc.with_(sim=sim))


def test_replay_panda(tmp_path):
    rep = check_replay(panda(0.2), tmp_path)
    assert rep.samples == 2001


@pytest.mark.parametrize("case", ["proposed", "panda"])
def test_software_in_the_loop_gives_the_native_metrics(case, tmp_path):
    """The C closes the loop on ftoc's plant (encoders and noise on the plant's side for
    the arm); every metric equals the native run's to 1e-9."""
    if case == "panda":
        sc = panda(0.2)
    else:
        sc = sampled("Proposed", 1e-3, 0.4, delay=1)
        sc = sc.with_(plant=dataclasses.replace(
            sc.plant, encoder=Encoder(), noise=MeasurementNoise(power=57e-8, hold=0.01,
                                                                seed=3, unit="deg")))
    native = simulate(sc)
    sil = software_in_the_loop(sc, compiled(sc, tmp_path))
    bad = [(k, r) for k, r, ok in compare_metrics(native.metrics, sil.metrics) if not ok]
    assert not bad
    assert sil.metrics["steps"] == native.metrics["steps"] > 0
    assert np.array_equal(sil.signals["u_sat"], native.signals["u_sat"])


# --- the command line, the example, the folder ---------------------------------------------
@pytest.fixture(scope="module")
def codegen_dir(tmp_path_factory):
    from ftoc.cli import main

    out = tmp_path_factory.mktemp("codegen") / "proposed_1ms"
    rc = main(["codegen", "paper_sim", "--out", str(out), "--sample-period", "1e-3",
               "--check", "--duration", "0.2"])
    assert rc == 0
    return out


def test_codegen_check_writes_the_folder_and_passes(codegen_dir):
    for name in ("ftoc_controller.h", "ftoc_controller.c", "example_main.c", "Makefile",
                 "README.md", "codegen.json"):
        assert (codegen_dir / name).is_file(), name
    readme = (codegen_dir / "README.md").read_text()
    assert "paper_sim" in readme and "commit" in readme and "--sample-period" in readme
    assert "Checked by `ftoc codegen --check`" in readme
    head = (codegen_dir / "ftoc_controller.h").read_text()
    assert re.search(r"#define FTOC_N 3\b", head) and "#define FTOC_TS 0.001" in head


def test_example_main_builds_with_its_makefile_and_runs_1000_periods(codegen_dir):
    cc = compilers()[0]
    subprocess.run(["make", f"CC={cc}"], cwd=codegen_dir, check=True, capture_output=True,
                   timeout=120)
    out = subprocess.run(["./ftoc_example", "--periods", "1000"], cwd=codegen_dir,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "periods 1000: ok" in out.stdout
    assert re.search(r"SCHED_FIFO: (yes|not permitted)", out.stdout)
    assert re.search(r"mlockall: (yes|not permitted)", out.stdout)
    lat = re.search(r"ftoc_step latency \(us\): p50 ([\d.]+)\s+p99 ([\d.]+)", out.stdout)
    assert lat and 0 < float(lat.group(1)) <= float(lat.group(2))


def test_example_main_reads_measurements_from_stdin(codegen_dir):
    """The example's stdin mode on a sampled run's measurements gives the run's commands."""
    subprocess.run(["make", "ftoc_example"], cwd=codegen_dir, check=True,
                   capture_output=True, timeout=120)
    res = simulate(sampled("Proposed", 1e-3, 0.05))
    sig = res.signals
    lines = "".join(f"{float(t)!r} " + " ".join(repr(float(v)) for v in y) + "\n"
                    for t, y in zip(sig["t"], sig["y"], strict=True))
    out = subprocess.run(["./ftoc_example", "--stdin"], cwd=codegen_dir, input=lines,
                         capture_output=True, text=True, timeout=60, check=True)
    got = np.array([[float(x) for x in ln.split()] for ln in out.stdout.splitlines()])
    assert got.shape == (len(sig["t"]), 4)
    np.testing.assert_array_equal(got[:, :3], sig["u_sat"])


def _cli(args, capsys):
    from ftoc.cli import main

    rc = main(args)
    return rc, capsys.readouterr().err


def test_named_errors_of_the_command(tmp_path, capsys):
    rc, err = _cli(["codegen", "paper_sim", "--out", str(tmp_path / "a")], capsys)
    assert rc == 1 and "sim.timing" in err and "--sample-period" in err
    f = tmp_path / "file"
    f.write_text("x")
    rc, err = _cli(["codegen", "paper_sim", "--out", str(f), "--sample-period", "1e-3"], capsys)
    assert rc == 1 and "exists and is not a folder" in err
    with pytest.raises(SystemExit) as exc:
        _cli(["codegen", "paper_sim", "--out", str(tmp_path / "b"), "--sample-period", "1e-3",
              "--precision", "half"], capsys)
    assert exc.value.code == 2 and "--precision" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_named_errors_of_the_generator():
    from ftoc.controllers import BC
    from ftoc.funnel import Funnel
    from ftoc.reference import Reference

    sc = sampled("BC", 1e-3)
    with pytest.raises(CodegenError) as e:
        generate(sc, precision="half")
    assert e.value.key == "precision"

    @dataclasses.dataclass(frozen=True)
    class Mine(BC):  # a law of the user's, registered under another kind
        kind: int = dataclasses.field(default=99, init=False, repr=False)
        name: str = dataclasses.field(default="Mine", init=False, repr=False)

    with pytest.raises(CodegenError) as e:
        generate(sc.with_(controller=Mine()))
    assert e.value.key == "controller.type" and "Mine" in str(e.value)

    def ref(t):
        z = np.zeros((len(t), 3))
        return z, z, z, z

    with pytest.raises(CodegenError) as e:
        generate(sc.with_(reference=Reference.from_callable(ref, 3)))
    assert e.value.key == "reference.type"

    def bounds(t):
        one = np.ones((len(t), 3))
        return -one, 0 * one, 0 * one, one, 0 * one, 0 * one

    with pytest.raises(CodegenError) as e:
        generate(sc.with_(funnel=Funnel.from_callable(bounds, 3)))
    assert e.value.key == "funnel.type"
    with pytest.raises(CodegenError) as e:
        generate(sc.with_(sim=dataclasses.replace(sc.sim, delay=0.5)))
    assert e.value.key == "sim.delay"
    with pytest.raises(CodegenError) as e:
        generate(paper_scenario("BC"))
    assert e.value.key == "sim.timing"


def test_an_inexpressible_robot_is_refused():
    sc = sampled("BC", 1e-3)

    class Other(type(sc.robot)):
        @property
        def kind(self):
            return 7

    robot = sc.robot
    other = Other.__new__(Other)
    other.__dict__.update(robot.__dict__)
    with pytest.raises(CodegenError) as e:
        generate(sc.with_(robot=other))
    assert e.value.key == "robot.type"


# --- the C API ----------------------------------------------------------------------------
def test_status_codes(tmp_path):
    c = compiled(sampled("FBCST", 1e-3), tmp_path)
    assert c.step(0.0, [0.0, 0.4, 0.5], [0.0, 0.0, 0.0]) == ERR_RESET
    c.reset([0.0, 0.4, 0.5])
    assert c.step(0.0, [0.0, math.nan, 0.5], [0.0, 0.0, 0.0]) == FTOC_ERR_INPUT
    assert c.step(0.0, [0.0, 0.4, 0.5], None) == FTOC_ERR_INPUT  # a full-state law needs qd
    assert int(c.state.steps) == 0 and np.all(c.u == 0)  # nothing happened
    assert c.step(0.0, [0.0, 0.4, 0.5], [0.0, 0.0, 0.0]) in (0, 1)
    assert int(c.state.steps) == 1
    assert c.step(1e-3, [0.0, 0.4, 0.5], [1e308, 1e308, 1e308]) == FTOC_ERR_NONFINITE
    # a failure stays until the reset, with a zero command
    assert c.step(2e-3, [0.0, 0.4, 0.5], [0.0, 0.0, 0.0]) == FTOC_ERR_NONFINITE
    assert np.all(c.u == 0)
    c.reset([0.0, 0.4, 0.5])
    assert c.step(0.0, [0.0, 0.4, 0.5], [0.0, 0.0, 0.0]) in (0, 1)
    assert "non-finite" in c.status_string(FTOC_ERR_NONFINITE)



def test_a_nominal_mass_matrix_not_positive_definite_is_status_singular(tmp_path):
    """The nominal arm's inertial constants negated, so that M0(y) is negative definite
    (as the engine's own test does): the NESO's solve with M0 fails, the first call returns
    FTOC_ERR_SINGULAR with a zero command, and every later call the same until the reset.
    (The full-state laws only multiply by M0, so they have no solve to fail.)"""
    sc = sampled("Proposed", 1e-3)

    class Negated(type(sc.robot)):
        @property
        def fparams(self):
            return -super().fparams

    neg = Negated.__new__(Negated)
    neg.__dict__.update(sc.robot.__dict__)
    c = compiled(sc.with_(robot=neg), tmp_path)
    q0, qd0 = [0.0, 0.4, 0.5], [0.0, 0.0, 0.0]
    c.reset(q0)
    assert c.step(0.0, q0, qd0) == FTOC_ERR_SINGULAR
    assert np.all(c.u == 0)
    assert c.step(1e-3, q0, qd0) == FTOC_ERR_SINGULAR
    assert "positive definite" in c.status_string(FTOC_ERR_SINGULAR)
    # the same arm un-negated runs: the status comes from M0, not from the test's set-up
    ok = compiled(sc, tmp_path / "ok")
    ok.reset(q0)
    assert ok.step(0.0, q0, qd0) in (0, 1)

# --- the code itself ----------------------------------------------------------------------
def variants():
    yield "proposed_zoh", with_observer(sampled("Proposed", 1e-3, delay=1), discretisation="zoh",
                                        rate=2)
    yield "fbcst_backward", with_controller(sampled("FBCST", 1e-4), alpha_dot="backward")
    yield "ppc", sampled("PPC", 1e-3)
    yield "bc", sampled("BC", 1e-3)
    yield "panda_rk4", with_observer(panda(0.1, 1e-3), discretisation="rk4")


def _callgraph_cycles(ci: str) -> list[str]:
    edges: dict[str, list[str]] = {}
    for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', ci):
        edges.setdefault(m.group(1), []).append(m.group(2))
    bad, state = [], {}

    def visit(f):
        state[f] = 1
        for g in edges.get(f, []):
            if state.get(g) == 1:
                bad.append(f"{f} -> {g}")
            elif g not in state:
                visit(g)
        state[f] = 2

    for f in list(edges):
        if f not in state:
            visit(f)
    return bad


def test_the_code_is_strict_c99_with_four_headers_no_globals_no_recursion(tmp_path):
    """Every variant (laws, observers, the tree, float) compiles under -std=c99 -Wall
    -Wextra -Wpedantic -Werror with every compiler found (gcc, clang), includes only
    <math.h>, <stddef.h>, <stdint.h>, <string.h>, allocates nothing, has no mutable global,
    and its call graph (gcc -fcallgraph-info) has no cycle."""
    ccs = compilers()
    gcc = next((c for c in ccs if "clang" not in Path(c).name), None)
    for name, sc in variants():
        for precision in ("double", "float"):
            gen = generate(sc, precision=precision)
            d = tmp_path / f"{name}_{precision}"
            d.mkdir()
            for fn, text in gen.files.items():
                (d / fn).write_text(text)
            code = gen.files["ftoc_controller.c"] + gen.files["ftoc_controller.h"]
            incs = set(re.findall(r'#include [<"]([^>"]+)[>"]', code))
            assert incs <= {"math.h", "stddef.h", "stdint.h", "string.h",
                            "ftoc_controller.h"}, incs
            assert not re.search(r"\b(malloc|calloc|realloc|free|alloca)\s*\(", code)
            for line in gen.files["ftoc_controller.c"].splitlines():
                if line.startswith("static ") and "(" not in line:
                    assert line.startswith("static const "), line  # no mutable global
            # every compiler on the double code, the first on the float code (the two
            # differ only in types, literals and the math functions' names)
            for cc in ccs if precision == "double" else ccs[:1]:
                graph = ["-fcallgraph-info"] if cc == gcc else []
                subprocess.run([cc, *STRICT, *FP, "-O2", *graph, "-c", "ftoc_controller.c"],
                               cwd=d, check=True, capture_output=True)
                if graph:
                    ci = (d / "ftoc_controller.ci").read_text()
                    assert "ftoc_step" in ci and not _callgraph_cycles(ci)


def test_float_precision_error_is_the_designs_sensitivity_to_float_rounding(tmp_path):
    """The float code against the double kernels (PPC at 1 ms, well conditioned): its
    error is of the order of the double code's when the measurements are perturbed by
    float's epsilon, 6e-8 relative; docs/realtime.md gives the figures of every case."""
    sc = sampled("PPC", 1e-3, 0.3)
    sig = simulate(sc).signals
    cf = compiled(sc, tmp_path, "float")
    cd = compiled(sc, tmp_path, "double")
    rng = np.random.default_rng(0)
    cf.reset(sig["y"][0])
    cd.reset(sig["y"][0])
    ef = ed = 0.0
    for k in range(len(sig["t"])):
        cf.step(float(sig["t"][k]), sig["y"][k], sig["qd"][k])
        cd.step(float(sig["t"][k]), sig["y"][k] * (1 + 6e-8 * rng.standard_normal(3)),
                sig["qd"][k])
        ef = max(ef, float(np.abs(cf.u - sig["u_sat"][k]).max()))
        ed = max(ed, float(np.abs(cd.u - sig["u_sat"][k]).max()))
    peak = float(np.abs(sig["u_sat"]).max())
    assert 0 < ef < 1e-4 * peak
    assert ef < 30 * ed


def test_every_mirrored_kernel_is_as_its_c_was_checked_against():
    """A kernel whose code changed must have its C mirror (templates/controller.c) updated,
    the equivalence tests run, and its fingerprint in ftoc/codegen/mirrors.py renewed."""
    from ftoc.codegen.mirrors import MIRRORS, changed

    stale = changed()
    assert not stale, "changed kernels and their C mirrors: " + "; ".join(
        f"{k} -> {MIRRORS[k]}" for k in stale)
