"""Kinds the compiler knows (ftoc._jit.Kind, static_kind): a loop compiled for one controller
and robot compiles their kernels only, and gives the same numbers as the run-time branch."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from ftoc._jit import Kind, kind_tag
from ftoc.actuators import HydraulicActuator, IdealActuator, LagActuator, actuator_derivative
from ftoc.controllers.dispatch import control_eval
from ftoc.paper import paper_scenario
from ftoc.robots.model import KIND_ARM3, robot_dynamics

SRC = Path(__file__).resolve().parents[1] / "src"


def test_kind_tags_are_interned_ints_that_pickle():
    k = kind_tag(3)
    assert k is kind_tag(3) and k == 3 and int(k) == 3 and hash(k) == hash(3)
    assert k != 2 and isinstance(k, Kind)
    assert pickle.loads(pickle.dumps(k)) is k
    assert [10, 11, 12, 13][k] == 13  # usable as an index


@njit(cache=True)
def _dyn(kind, ip, fp, q, qd, M, C, G):  # pragma: no cover - compiled
    robot_dynamics(kind, ip, fp, q, qd, M, C, G)


@njit(cache=True)
def _ctrl(ck, cp, t, y, qdm, xh, mem, ref, bnd, nk, nip, nfp, M0, C0, G0, v, z, phi,
          alpha, alphad, gflag, u):  # pragma: no cover - compiled
    return control_eval(ck, cp, t, y, qdm, xh, mem, ref, bnd, nk, nip, nfp, M0, C0, G0, v, z,
                        phi, alpha, alphad, gflag, u)


def test_robot_dynamics_static_and_runtime_kind_agree_bit_for_bit():
    arm = paper_scenario("BC").robot
    rng = np.random.default_rng(7)
    for _ in range(5):
        q, qd = rng.normal(size=3), rng.normal(size=3)
        out = []
        for kind in (kind_tag(arm.kind), int(arm.kind)):
            M, C, G = np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
            _dyn(kind, arm.iparams, arm.fparams, q, qd, M, C, G)
            out.append((M, C, G))
        for a, b in zip(*out, strict=True):
            assert np.array_equal(a, b)
        M_ref = arm.mass(q)  # the Python path (integer kind, the kernel itself)
        assert np.array_equal(M_ref, out[0][0])


@pytest.mark.parametrize("name", ["BC", "FBCST", "Proposed", "PPC"])
def test_control_eval_static_and_runtime_kind_agree_bit_for_bit(name, monkeypatch):
    from ftoc.loop import new_data, prepare
    from ftoc.paper import reproduction_scenario

    monkeypatch.setenv("FTOC_STATIC_KINDS", "1")  # the suite runs with integer kinds

    sc = reproduction_scenario(name) if name == "PPC" else paper_scenario(name)
    pr = prepare(sc)
    m = pr.model
    n = pr.n
    rng = np.random.default_rng(11)
    t = 0.37
    ref = np.ascontiguousarray(sc.reference.evaluate(t)[0])  # xd and its derivatives
    bnd = np.ascontiguousarray(sc.funnel.bounds(t, n)[0])  # the bounds, derivatives
    y = ref[0] + 0.2 * (bnd[3] - bnd[0]) * rng.uniform(-0.5, 0.5, size=n)
    qdm = rng.normal(size=n) * 0.1
    xh = np.concatenate([y, qdm, np.zeros(n)])
    outs = []
    for ck, nk in ((m.ctrl_kind, m.nom_kind), (int(m.ctrl_kind), int(m.nom_kind))):
        d = new_data(n, pr.x0.shape[0], pr.x0)
        u = np.zeros(n)
        g = _ctrl(ck, m.ctrl_p, t, y, qdm, xh, d.mem, ref, bnd, nk, m.nom_ip, m.nom_fp,
                  d.M0, d.C0, d.G0, d.v, d.z, d.phi, d.alpha, d.alphad, d.gflag, u)
        M0 = d.M0.copy() if name != "PPC" else np.zeros(1)  # PPC is model-free: no M0
        outs.append((g, u.copy(), d.z.copy(), d.alpha.copy(), M0))
    assert isinstance(m.ctrl_kind, Kind) and m.nom_kind == KIND_ARM3
    (g0, *a), (g1, *b) = outs
    assert g0 == g1
    for x, yy in zip(a, b, strict=True):
        assert np.array_equal(x, yy, equal_nan=True)
    assert np.all(np.isfinite(a[0]))


@njit(cache=True)
def _act(kind, ap, xa, v, q, qd, dxa, tau):  # pragma: no cover - compiled
    actuator_derivative(kind, ap, xa, v, q, qd, dxa, tau)


@pytest.mark.parametrize("actuator", [IdealActuator(), LagActuator(), HydraulicActuator()],
                         ids=["ideal", "lag", "hydraulic"])
def test_actuator_static_and_runtime_kind_agree_bit_for_bit(actuator):
    n = 3
    ap = actuator.compile(n)
    rng = np.random.default_rng(5)
    xa = actuator.initial_state(n) + rng.normal(size=actuator.state_size(n)) * 1e-3
    v, q, qd = rng.normal(size=n) * 3.0, rng.normal(size=n), rng.normal(size=n)
    out = []
    for kind in (kind_tag(actuator.kind), int(actuator.kind)):
        dxa, tau = np.zeros_like(xa), np.empty(n)
        _act(kind, ap, xa, v, q, qd, dxa, tau)
        out.append((dxa, tau))
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])
    assert np.all(np.isfinite(out[0][1]))


def test_the_compile_hooks_are_installed():
    """ftoc._jit's two numba hooks (type-only static_kind cases, one copy per inlining): on
    another numba they would be skipped silently and the cold start would grow again."""
    from numba.core.dispatcher import Dispatcher
    from numba.core.inline_closurecall import InlineWorker

    import ftoc._jit  # noqa: F401 - installs them

    assert getattr(Dispatcher.get_call_template, "_ftoc", False)
    assert getattr(InlineWorker.inline_ir, "_ftoc", False)


def test_type_inference_remembers_call_signatures_with_numbas_answers():
    """ftoc._jit's memory of resolved call signatures (per function's type inference): the
    same result, signature and type of every variable as numba's own resolution, with fewer
    resolutions by numba."""
    from numba.core import typeinfer as ti

    import ftoc._jit  # noqa: F401 - installs it

    assert getattr(ti.TypeInferer.resolve_call, "_ftoc", False)
    script = textwrap.dedent("""
        import sys
        import numpy as np
        from numba import njit
        from numba.core import typeinfer as ti
        from numba.core.typing import context
        import ftoc._jit
        if sys.argv[1] == "off":
            ti.TypeInferer.resolve_call = ti.TypeInferer.resolve_call.__wrapped__
        calls = [0]
        resolve = context.BaseContext.resolve_function_type
        def counted(self, *args):
            calls[0] += 1
            return resolve(self, *args)
        context.BaseContext.resolve_function_type = counted
        @njit(cache=False)
        def f(a):
            s = 0.0
            for i in range(a.shape[0]):
                s += a[i] * a[i] + a[i] * 2.0
            return s
        x = f(np.arange(4.0))
        sig = f.signatures[0]
        types = sorted(str(v) for v in f.overloads[sig].type_annotation.typemap.values())
        print(calls[0], x, sig, types)
    """)
    env = dict(os.environ, PYTHONPATH=str(SRC))
    out = {mode: subprocess.run([sys.executable, "-c", script, mode], env=env, check=True,
                                capture_output=True, text=True).stdout.split(" ", 1)
           for mode in ("on", "off")}
    assert out["on"][1] == out["off"][1]  # result, signature and every variable's type
    assert int(out["on"][0]) < int(out["off"][0])


def test_the_call_signature_memory_is_left_out_for_another_numba(monkeypatch):
    """On a numba release the hook was not read against, numba's own resolution stays."""
    import numba
    from numba.core import typeinfer as ti

    from ftoc import _jit

    monkeypatch.setattr(ti.TypeInferer, "resolve_call",
                        ti.TypeInferer.resolve_call.__wrapped__)
    monkeypatch.setattr(numba, "__version__", "0.99.0")
    _jit._memo_call_types()
    assert not getattr(ti.TypeInferer.resolve_call, "_ftoc", False)
    monkeypatch.setattr(numba, "__version__", "0.68.1")
    _jit._memo_call_types()
    assert getattr(ti.TypeInferer.resolve_call, "_ftoc", False)


def test_a_static_kind_compiles_its_branch_only(tmp_path):
    """In a fresh interpreter with an empty cache: the arm's kind compiles the arm's kernels
    and not the URDF tree's; BC's compiles BC's law and no other; an integer kind compiles
    every branch."""
    code = textwrap.dedent("""
        import numpy as np
        from numba import njit
        from ftoc._jit import kind_tag
        from ftoc.robots.model import KIND_ARM3, robot_dynamics
        from ftoc.robots import elbow, tree

        @njit
        def dyn(kind, ip, fp, q, qd, M, C, G):
            robot_dynamics(kind, ip, fp, q, qd, M, C, G)

        a = (np.zeros(1, dtype=np.int64), np.ones(40), np.zeros(3), np.zeros(3),
             np.empty((3, 3)), np.empty((3, 3)), np.empty(3))
        try:
            dyn(kind_tag(KIND_ARM3), *a)
        except Exception:
            pass  # the numbers do not matter, the compilation does
        print(len(elbow.arm3_dynamics.signatures), len(tree.tree_dynamics.signatures))
        dyn(KIND_ARM3, *a)
        print(len(elbow.arm3_dynamics.signatures), len(tree.tree_dynamics.signatures))

        # the actuator: the ideal one's tag does not compile the hydraulic model's helpers
        from ftoc import actuators as act
        @njit
        def drive(kind, ap, xa, v, q, qd, dxa, tau):
            act.actuator_derivative(kind, ap, xa, v, q, qd, dxa, tau)
        b = (act.IdealActuator().compile(3), np.zeros(0), np.ones(3), np.zeros(3),
             np.zeros(3), np.zeros(0), np.empty(3))
        drive(kind_tag(act.ACT_IDEAL), *b)
        print(len(act._ssqrt.signatures))
        drive(act.ACT_IDEAL, *b)
        print(len(act._ssqrt.signatures))
    """)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), PYTHONPATH=str(SRC))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.split("\n")
    assert out[0] == "1 0", out  # static: the arm only
    assert out[1] == "1 1", out  # integer kind: both branches
    assert out[2:4] == ["0", "1"], out  # the ideal actuator's tag, then an integer kind


@njit
def _compare(k):  # pragma: no cover - compiled
    return k == 2, k != 2, 2 == k, k == 3


def test_a_kind_compares_with_integers_in_compiled_code():
    assert _compare(kind_tag(2)) == (True, False, True, False)
    assert _compare(2) == (True, False, True, False)  # the integer path agrees


@pytest.mark.parametrize("case", ["continuous", "sampled-lag"])
def test_a_whole_run_with_static_kinds_is_the_run_with_integer_kinds(case, monkeypatch):
    """The switch of ftoc.loop.static_kinds (the suite runs with integer kinds, the default is
    tags): the same closed loop, every logged signal and statistic to the bit; continuous
    timing with the ideal actuator, and sampled timing (1 ms) with a lag actuator, whose
    tags (``LoopModel.timing``, ``act_kind``) prune the other timing's and actuators'
    kernels."""
    from dataclasses import replace

    from ftoc import SimConfig, simulate
    from ftoc.loop import TIMING_SAMPLED, prepare, static_kinds

    if case == "continuous":
        sc = paper_scenario("BC", sim=SimConfig(duration=0.2, rms_window=(0.0, None)))
    else:
        sc = paper_scenario("BC", sim=SimConfig(duration=0.2, rms_window=(0.0, None),
                                                timing="sampled", sample_period=1e-3))
        lag = LagActuator(torque_per_volt=100.0, volt_limit=10.0, time_constant=0.005,
                          deadband=0.0, gain_pos=1.1, gain_neg=0.9)
        sc = sc.with_(plant=replace(sc.plant, actuator=lag))
        assert prepare(sc).model.timing == TIMING_SAMPLED
    runs = {}
    for flag in ("1", "0"):
        monkeypatch.setenv("FTOC_STATIC_KINDS", flag)
        assert static_kinds() is (flag == "1")
        m = prepare(sc).model
        assert isinstance(m.ctrl_kind, Kind) is (flag == "1")
        runs[flag] = simulate(sc)
    a, b = runs["1"], runs["0"]
    assert a.signals.keys() == b.signals.keys()
    for k in a.signals:
        assert np.array_equal(a.signals[k], b.signals[k], equal_nan=True), k
    assert a.metrics["rms"] == b.metrics["rms"]
    assert a.metrics["status"] == "ok"
    monkeypatch.setenv("FTOC_STATIC_KINDS", "yes")
    with pytest.raises(ValueError, match="FTOC_STATIC_KINDS must be 0, 1, plant or robot"):
        static_kinds()


def test_the_plant_mode_tags_the_plant_and_leaves_the_laws_to_run_time(monkeypatch):
    """``FTOC_STATIC_KINDS=plant``: the robot, timing and actuator are tags, the controller's
    and observer's kinds integers (one loop for every law on one plant); every law on one
    plant then has one numba type of its model, so one compiled loop serves them."""
    from numba import typeof

    from ftoc.controllers import PPC
    from ftoc.loop import kind_mode, prepare, static_kinds

    monkeypatch.setenv("FTOC_STATIC_KINDS", "plant")
    assert kind_mode() == "plant" and static_kinds()
    models = [prepare(paper_scenario(name)).model for name in ("BC", "FBCST", "Proposed")]
    models.append(prepare(paper_scenario("BC").with_(controller=PPC())).model)
    for m in models:
        assert isinstance(m.true_kind, Kind) and isinstance(m.timing, Kind)
        assert isinstance(m.act_kind, Kind)
        assert not isinstance(m.ctrl_kind, Kind) and not isinstance(m.obs_kind, Kind)
    assert len({typeof(m) for m in models}) == 1
    monkeypatch.setenv("FTOC_STATIC_KINDS", "1")
    assert len({typeof(prepare(paper_scenario(name)).model) for name in ("BC", "Proposed")}) == 2


def test_the_robot_mode_shares_one_loop_between_timings_actuators_and_laws(monkeypatch):
    """``FTOC_STATIC_KINDS=robot`` (the default): the robots are tags, every other kind an
    integer, so that Section IV (continuous, ideal actuator), a sampled run and Section V's
    hydraulic bench, with any controller, have one numba type of their model: one compiled
    loop serves both sections of ``ftoc reproduce`` and every cell of the quick study."""
    from dataclasses import replace

    from numba import typeof

    from ftoc.loop import kind_mode, prepare, static_kinds
    from ftoc.reproduce import section_v_scenarios
    from ftoc.scenario import load_scenario

    monkeypatch.delenv("FTOC_STATIC_KINDS", raising=False)
    assert kind_mode() == "robot" and static_kinds()
    bc = paper_scenario("BC")
    scs = [bc, paper_scenario("Proposed"),
           bc.with_(sim=replace(bc.sim, timing="sampled", sample_period=2e-4))]
    scs += list(section_v_scenarios(load_scenario("paper_experiment")).values())
    models = [prepare(sc).model for sc in scs]
    for m in models:
        assert isinstance(m.true_kind, Kind) and isinstance(m.nom_kind, Kind)
        assert not isinstance(m.timing, Kind) and not isinstance(m.act_kind, Kind)
        assert not isinstance(m.ctrl_kind, Kind)
    assert len({typeof(m) for m in models}) == 1
    monkeypatch.setenv("FTOC_STATIC_KINDS", "plant")
    assert len({typeof(prepare(sc).model) for sc in scs}) == 3


def test_reproduce_compiles_the_shared_loop_once_before_its_fork(monkeypatch):
    """``ftoc reproduce`` compiles (or loads) the loop before it forks its two sections when
    both sections need the same one (the default robot mode, and the suite's integer kinds):
    the forked child inherits it and compiles nothing; with a loop per plant it leaves each
    section to compile its own, in parallel."""
    from ftoc._jit import watch_compilation
    from ftoc.paper import reproduction_scenario
    from ftoc.reproduce import shared_loop_compile

    base = reproduction_scenario("Proposed")
    monkeypatch.setenv("FTOC_STATIC_KINDS", "plant")
    with watch_compilation() as w:
        assert shared_loop_compile(base) is False
    assert not any(name.endswith(".integrate") for name in w.compiled)
    monkeypatch.setenv("FTOC_STATIC_KINDS", "0")  # (the suite's loop: loaded, not compiled)
    assert shared_loop_compile(base) is True


def test_the_loop_refuses_buffers_without_the_arms_three_joints():
    """``ftoc.loop.sized``: the loop's code after its check may take the arm's n = 3 as known
    (with the robot's tag, the compiler unrolls the per-joint loops); data whose per-joint
    buffers have another size is refused before any step, not read out of bounds."""
    from ftoc import SimConfig
    from ftoc.engines.native import advance, start
    from ftoc.loop import prepare

    pr = prepare(paper_scenario("BC", sim=SimConfig(duration=0.01, rms_window=(0.0, None))))
    d, log, stats = start(pr)
    for bad in (d._replace(ref=np.zeros((4, 2))), d._replace(L=np.zeros((3, 4))),
                d._replace(satw=np.zeros(4))):
        with pytest.raises(ValueError, match="joint count"):
            advance(pr, bad, log, stats, 5)
        assert d.prog[0] == 0  # no step taken
    assert advance(pr, d, log, stats, 5) and d.prog[0] == 5


# --- the entry-point cache (ftoc._jit.entry_point, type_key) --------------------------------
def _variants():
    """Arguments whose numba types differ in one respect each (and some that agree)."""
    from ftoc.config import Timebase

    a = np.zeros((3, 4))
    ro = np.zeros(3)
    ro.flags.writeable = False
    tb = Timebase.of(1e-4, 10, 0)
    out = [a, np.zeros((5, 2)), np.asfortranarray(a), a[:, ::2], a[0], np.zeros(3), ro,
           np.zeros(3, dtype=np.int64), np.zeros(3, dtype=np.bool_), np.zeros(3, np.float32),
           np.zeros((2, 2, 2)), kind_tag(1), kind_tag(2), 1, 2, 1.0, True, None,
           np.float64(1.0), np.int64(1), np.bool_(True), (1, 2.0), (np.zeros(2), kind_tag(1)),
           (np.zeros(2), kind_tag(2))]
    return out + [tb, Timebase.of(2e-4, 10, 2)]


def test_type_key_equal_exactly_when_numba_types_equal():
    """The oracle is numba's own ``typeof``: over every pair of the variants, two keys are
    equal if and only if the two numba types are."""
    from numba import typeof

    from ftoc._jit import type_key

    vals = _variants()
    keys = [type_key(v) for v in vals]
    assert all(k is not None for k in keys)
    for i, u in enumerate(vals):
        for j, w in enumerate(vals):
            assert (keys[i] == keys[j]) == (typeof(u) == typeof(w)), (u, w)
    assert type_key(2 ** 63) is None and type_key([1.0]) is None  # left to typeof


@njit
def _which(k, a):  # pragma: no cover - compiled
    if k == 1:
        return a.sum()
    return -a.sum()


def test_entry_point_cache_picks_the_overload_of_each_kind_alternated():
    """Two kinds and two layouts alternated in one process: each call gets the entry point
    of its own overload (a cached one of the other kind would give the other sign)."""
    from numba import typeof

    from ftoc._jit import entry_point

    a = np.arange(6.0).reshape(2, 3)
    for _ in range(2):
        for k, arr, want in [(kind_tag(1), a, 15.0), (kind_tag(2), a, -15.0),
                             (kind_tag(1), np.asfortranarray(a), 15.0),
                             (kind_tag(2), a[:, ::2], -10.0)]:
            fn = entry_point(_which, (k, arr))
            assert fn is _which.overloads[(typeof(k), typeof(arr))].entry_point
            assert fn(k, arr) == want
