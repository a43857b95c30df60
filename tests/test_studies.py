"""Studies: parsing with named errors, deterministic points, statistics against independent
oracles, the SQLite store, and real Dask clusters (LocalCluster; dask scheduler + workers)."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _procs import session_procs

from ftoc import simulate
from ftoc.scenario import controller_for, load_scenario, scenario_from_dict
from ftoc.studies import StudyError, generate_points, study_from_dict
from ftoc.studies.points import cells, point_doc, point_rng, set_key
from ftoc.studies.report import open_store, quantiles, wilson, worst_point

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
BIN = Path(sys.executable).parent


def _study(**tables) -> dict:
    d = {"study": {"base": "paper_reproduction", "metrics": ["rms", "violation_time",
                                                             "max_error_over_bound", "peak_u",
                                                             "saturation_fraction"]},
         "set": {"sim.duration": 0.5, "plant.force.times": [0.2], "sim.log_every": 50}}
    d.update(tables)
    return d


SMALL = _study(grid={"controller.type": ["bc", "proposed"]},
               random={"samples": 5, "seed": 11,
                       "plant.robot.payload": {"dist": "uniform", "low": 0.0, "high": 1.5},
                       "plant.force.values[0][2]": {"dist": "uniform", "low": 50, "high": 200},
                       "plant.noise.seed": {"dist": "seed"}})


def _metrics(out_dir) -> dict[int, str]:
    with open_store(out_dir) as st:
        return {r["idx"]: json.dumps(r["metrics"]) for r in st.rows()
                if r["status"] != "pending"}


# --- parsing and points --------------------------------------------------------------------
@pytest.mark.parametrize("tables, match", [
    ({"grid": {}}, r"\[grid\] is empty"),
    ({"grid": {"controller.tpye": ["bc"]}}, r"unknown key 'controller.tpye'"),
    ({"grid": {"plant.robot.payload": []}}, r"needs a non-empty list"),
    ({"random": {"samples": 2, "plant.robot.payload": {"dist": "uniform", "low": 2, "high": 1}}},
     r"random 'plant.robot.payload': needs low < high"),
    ({"random": {"samples": 2, "plant.robot.payload": {"dist": "loguniform", "low": 0,
                                                       "high": 1}}}, r"0 < low"),
    ({"random": {"samples": 2, "plant.robot.payload": {"dist": "normal", "mean": 0,
                                                       "std": -1}}}, r"std must be > 0"),
    ({"random": {"samples": 2, "plant.robot.payload": {"dist": "gauss"}}}, r"dist must be one"),
    ({"random": {"samples": 2, "plant.robot.payloda": {"dist": "uniform", "low": 0,
                                                       "high": 1}}},
     r"unknown key 'plant.robot.payloda'"),
    ({"random": {"samples": 2, "plant.force.values[3][2]": {"dist": "uniform", "low": 0,
                                                            "high": 1}}}, r"index \[3\]"),
    ({"random": {"samples": 0, "plant.robot.payload": {"dist": "seed"}}}, r"random.samples"),
    ({"random": {"samples": 2, "plant.robot.payload": {"dist": "uniform", "low": -5.0,
                                                       "high": -1.0}}}, r"payload"),
    ({"worst_case": {"budget": 0, "plant.robot.payload": [0, 1]}}, r"budget must be >= 1"),
    ({"worst_case": {"budget": 3, "plant.robot.payload": [1, 0]}}, r"low < high"),
    ({"grdi": {}}, r"unknown table '\[grdi\]'"),
    ({"implementable": {"command_change_rms": 0.0}}, r"implementable.command_change_rms must "
                                                       r"be positive and finite"),
    ({"implementable": {"command_change_rms": [5.0, math.nan, 5.0]}},
     r"command_change_rms\[1\] must be positive and finite"),
    ({"implementable": {"command_change_rms": [5.0, 5.0]}}, r"one limit or 3"),
    ({"implementable": {"saturation_after_startup": -0.1}}, r"fraction in \[0, 1\)"),
    ({"implementable": {"command_chnage_rms": 5.0}}, r"unknown key"),
    ({"study": {"base": "paper_reproduction", "window": [0.6]}},
     r"study.window = \[0.6\] s lies outside the run of cell 0"),
    ({"study": {"base": "paper_reproduction", "window": [0.1, 0.7]}}, r"outside the run"),
    ({"study": {"base": "paper_reproduction", "metrics": ["du_rms"]}},
     r"'du_rms' was replaced by command_change_rms"),
])
def test_bad_study_named_errors(tables, match):
    with pytest.raises(StudyError, match=match) as info:
        study_from_dict(_study(**tables), source="bad.toml")
    assert str(info.value).startswith("bad.toml: ")


def test_bad_study_files(tmp_path):
    from ftoc.studies import load_study

    with pytest.raises(StudyError, match="no such study file"):
        load_study(tmp_path / "none.toml")
    f = tmp_path / "s.toml"
    f.write_text("[study]\nbase = 'nope'\n")
    with pytest.raises(StudyError, match=r"s.toml: study.base: no scenario 'nope'"):
        load_study(f)
    f.write_text("[study]\nbase = 'paper_reproduction'\nmetrics = ['rsm']\n")
    with pytest.raises(StudyError, match=r"study.metrics\[0\]: unknown metric 'rsm'"):
        load_study(f)


def test_points_deterministic_from_seed_sequence():
    spec = study_from_dict(SMALL)
    pts = list(generate_points(spec))
    assert [p.index for p in pts] == list(range(10))
    keys = list(spec.random)
    for p in pts:  # oracle: numpy directly, sample j of each cell from SeedSequence(seed, (j,))
        rng = np.random.default_rng(np.random.SeedSequence(11, spawn_key=(p.sample,)))
        want = [rng.uniform(0.0, 1.5), rng.uniform(50, 200), int(rng.integers(0, 2**31))]
        assert [p.params[k] for k in keys] == want
    # same draws whatever the order in which points are asked for, and across cells
    assert pts[3].params["plant.robot.payload"] == pts[8].params["plant.robot.payload"]
    again = study_from_dict(SMALL)
    assert [p.params for p in generate_points(again)] == [p.params for p in pts]
    other = study_from_dict({**SMALL, "random": {**SMALL["random"], "seed": 12}})
    assert next(generate_points(other)).params != pts[0].params
    assert point_rng(11, 3).random() == point_rng(11, 3).random()


def test_controller_type_axis_keeps_shared_gains():
    d = _study(set={"controller.K21": 33.0}, grid={"controller.type": ["fbcst", "bc"]})
    spec = study_from_dict(d)
    c_fb, c_bc = cells(spec)
    doc = point_doc(spec, c_fb.params)
    assert doc["controller"]["type"] == "fbcst" and doc["controller"]["K21"] == 33.0
    base = load_scenario(ROOT / "scenarios" / "paper_reproduction.toml")
    sc = scenario_from_dict(set_key(base.to_dict(), "controller.K21", 33.0))

    def ctrl(s):
        return json.dumps(s.to_dict()["controller"])

    for cell in (c_fb, c_bc):  # as `ftoc simulate --controller` switches it
        want = sc.with_(controller=controller_for(cell.params["controller.type"],
                                                  sc.controller, 3))
        assert ctrl(scenario_from_dict(point_doc(spec, cell.params))) == ctrl(want)


@pytest.mark.parametrize("name", ["quick", pytest.param("robustness", marks=pytest.mark.slow),
                                  pytest.param("robustness_reduced", marks=pytest.mark.slow)])
def test_shipped_studies_load(name):
    from ftoc.studies import load_study

    spec = load_study(ROOT / "studies" / f"{name}.toml")
    assert [c.params["controller.type"] for c in cells(spec)][::3] == ["bc", "fbcst",
                                                                       "proposed"]
    assert set(spec.random) == {"plant.robot.payload", "plant.force.values[0][2]",
                                "plant.fault.factor", "plant.noise.seed"}
    assert spec.worst_case is not None and spec.window is not None


def test_set_key_index_paths():
    d = {"plant": {"force": {"values": [[0.0, 0.0, 100.0]]}}}
    out = set_key(d, "plant.force.values[0][2]", 150.0)
    assert out["plant"]["force"]["values"] == [[0.0, 0.0, 150.0]]
    assert d["plant"]["force"]["values"][0][2] == 100.0
    with pytest.raises(ValueError, match=r"index \[1\]"):
        set_key(d, "plant.force.values[1][2]", 1.0)
    with pytest.raises(ValueError, match="unknown key 'plant.forse'"):
        set_key(d, "plant.forse.values", 1.0)


def test_apply_params_equals_set_key_chain():
    """One deep copy with every key set in it gives what a copy per key gave (the oracle:
    :func:`set_key` applied key by key), and neither the base nor ``params`` changes."""
    from ftoc.studies.points import apply_params

    base = {"plant": {"force": {"values": [[0.0, 0.0, 100.0]]}, "noise": {"seed": 1}},
            "sim": {"timing": "sampled", "sample_period": 1e-4}}
    params = {"plant.force.values": [[1.0, 2.0, 3.0]], "plant.force.values[0][2]": 9.0,
              "plant.noise.seed": 7, "sim.timing": "continuous"}
    before_base, before_params = json.dumps(base), json.dumps(params)
    chain = base
    for k, v in params.items():
        chain = set_key(chain, k, v)
    chain = set_key(chain, "sim.sample_period", None)
    assert apply_params(base, params) == chain
    assert chain["plant"]["force"]["values"] == [[1.0, 2.0, 9.0]]
    assert json.dumps(base) == before_base and json.dumps(params) == before_params


# --- statistics: independent oracles ------------------------------------------------------
@pytest.mark.parametrize("k, n", [(0, 10), (3, 10), (10, 10), (187, 200), (1, 1), (50, 51)])
def test_wilson_against_scipy_quadratic(k, n):
    from scipy.stats import norm

    z = norm.ppf(0.975)
    # the Wilson bounds are the roots of |p_hat - p| = z sqrt(p (1 - p) / n)
    a, b, c = 1 + z * z / n, -(2 * k / n + z * z / n), (k / n) ** 2
    roots = np.sort(np.roots([a, b, c]).real)
    lo, hi = wilson(k, n)
    assert lo == pytest.approx(max(0.0, roots[0]), abs=1e-12)
    assert hi == pytest.approx(min(1.0, roots[1]), abs=1e-12)
    assert all(math.isnan(v) for v in wilson(0, 0))
    if k == 0:  # the root is exactly 0, and so is the bound printed (not 1.7e-18)
        assert lo == 0.0
    if k == n:
        assert hi == 1.0


@pytest.mark.parametrize("b, c", [(0, 0), (0, 1), (3, 0), (2, 9), (9, 2), (10, 10), (40, 23),
                                  (0, 25)])
def test_mcnemar_exact_against_scipy_binomtest(b, c):
    from scipy.stats import binomtest

    from ftoc.studies.report import mcnemar_exact

    oracle = 1.0 if b + c == 0 else binomtest(b, b + c, 0.5).pvalue
    assert mcnemar_exact(b, c) == pytest.approx(oracle, rel=1e-12, abs=1e-300)
    if (b, c) == (0, 25):  # by hand: 2 / 2^25
        assert mcnemar_exact(b, c) == 2.0 / 2 ** 25


def test_implementable_limits_and_paired_verdicts():
    from ftoc.studies.report import Group, paired, study_limits, verdicts

    spec = study_from_dict(_study())
    lim = study_limits(spec)  # the defaults, on the paper's 2000 N.m arm
    assert lim.command_change_rms == (20.0, 20.0, 20.0) and lim.saturation_after_startup == 0.0
    assert "20 N.m per sample" in lim.describe()

    def row(sample, inside=True, du=(1.0, 2.0, 3.0), sat=(0.0, 0.0, 0.0), status="ok"):
        return {"sample": sample, "status": status, "metrics": {
            "violation_time": [0.0, 0.0 if inside else 0.1, 0.0],
            "command_change_rms": list(du), "saturation_after_startup": list(sat)}}

    assert verdicts(row(0), lim) == (True, True)
    assert verdicts(row(0, du=(1.0, 20.5, 1.0)), lim) == (True, False)
    assert verdicts(row(0, sat=(0.0, 0.0, 1e-4)), lim) == (True, False)
    assert verdicts(row(0, du=(1.0, math.nan, 1.0)), lim) == (True, False)  # no sample
    assert verdicts(row(0, inside=False), lim) == (False, False)
    assert verdicts(row(0, status="diverged"), lim) == (False, False)
    assert verdicts(row(0, status="error"), lim) == (None, None)
    # a per-joint limit, and the saturation limit off
    spec2 = study_from_dict(_study(implementable={"command_change_rms": [50, 25.0, 50],
                                                  "saturation_after_startup": False}))
    lim2 = study_limits(spec2)
    assert verdicts(row(0, du=(40.0, 20.0, 40.0), sat=(0.5, 0.5, 0.5)), lim2) == (True, True)
    assert spec2.fingerprint() == spec.fingerprint()  # the limits judge, they do not run
    # the largest change is a study metric, and [worst_case] may search for the worst one
    wc = study_from_dict(_study(worst_case={"budget": 3, "metric": "command_change_max",
                                            "plant.robot.payload": [0.0, 1.5]}))
    assert wc.worst_case.metric == "command_change_max"
    # the largest-change limit: off by default; set, it judges each joint's largest jump
    assert lim.command_change_max is None
    spec3 = study_from_dict(_study(implementable={"command_change_max": 100.0}))
    lim3 = study_limits(spec3)
    assert lim3.command_change_max == (100.0,) * 3 and "command_change_max <= 100" in \
        lim3.describe()
    spiky = row(0)
    spiky["metrics"]["command_change_max"] = [10.0, 150.0, 10.0]
    assert verdicts(spiky, lim) == (True, True) and verdicts(spiky, lim3) == (True, False)
    spiky["metrics"]["command_change_max"] = [10.0, 100.0, 10.0]
    assert verdicts(spiky, lim3) == (True, True)
    # a store written before the metric existed: not judged under that limit
    assert verdicts(row(0), lim3) == (True, None)
    # paired by sample: A holds where B fails on samples 0, 1; B alone on 2; 3 both; 4 an
    # error point on B's side is left out
    a = Group(0, "a", "bc", rows=[row(0), row(1), row(2, inside=False), row(3), row(4)])
    b = Group(1, "b", "bc", rows=[row(0, du=(99, 0, 0)), row(1, inside=False), row(2),
                                  row(3), row(4, status="error")])
    ins, imp = paired(a, b, lim)
    assert (ins.both, ins.only_a, ins.only_b, ins.neither, ins.n) == (2, 1, 1, 0, 4)
    assert (imp.both, imp.only_a, imp.only_b, imp.neither) == (1, 2, 1, 0)
    assert ins.p == 1.0 and imp.p == pytest.approx(1.0)


def test_window_ratio_reads_the_envelopes():
    from ftoc.studies.execute import _window_ratio

    t = np.array([0.0, 0.1, 0.2, 0.3])
    e = np.array([[0.5], [0.0], [0.0], [0.0]])
    sig = {"t": t, "e": e, "el": np.full((4, 1), -1.0), "eu": np.full((4, 1), 2.0),
           "e_min": np.array([[0.5], [-0.3], [-0.1], [0.0]]),
           "e_max": np.array([[0.5], [0.2], [1.0], [0.1]])}
    # the samples are 0 after t = 0; between them the error reached 1.0 (of 2) and -0.3
    assert _window_ratio(sig, (0.1, None)) == [0.5]
    assert _window_ratio(sig, (0.1, 0.15)) == [0.3]
    assert _window_ratio(sig, (0.0, None)) == [0.5]
    sig["e_max"][2, 0] = np.nan  # a row with a non-finite error is left out
    assert _window_ratio(sig, (0.1, None)) == [0.3]


def test_quantiles_against_numpy():
    x = np.random.default_rng(0).lognormal(size=101).tolist() + [math.inf, math.nan]
    got = quantiles(x, (0.5, 0.95, 1.0))
    finite = np.asarray(x[:101])
    assert got == [np.percentile(finite, 50), np.percentile(finite, 95), finite.max()]
    assert all(math.isnan(v) for v in quantiles([]))


def test_cma_finds_known_maximum():
    from ftoc.studies.search import maximize

    def f(p):  # maximum 3 at (0.7, -1.3, 2.0)
        return 3 - (p["a"] - 0.7) ** 2 - 2 * (p["b"] + 1.3) ** 2 - 0.5 * (p["c"] - 2.0) ** 2

    res = maximize(f, {"a": (-2, 2), "b": (-3, 1), "c": (0, 4)}, 300, seed=3)
    assert res.value == pytest.approx(3.0, abs=1e-4)
    assert res.x["a"] == pytest.approx(0.7, abs=0.02)
    assert res.x["b"] == pytest.approx(-1.3, abs=0.02)
    assert len(res.history) == 300
    edge = maximize(lambda p: p["x"], {"x": (0.0, 1.5)}, 30, seed=1)  # on the boundary
    assert edge.value > 1.49


def test_missing_dependency_and_plain_progress(capsys):
    import io

    from ftoc.studies import MissingDependency, require
    from ftoc.studies.progress import StudyProgress

    with pytest.raises(MissingDependency, match=r"pip install 'ftoc\[studies\]'"):
        require("no_such_module_for_ftoc")
    buf = io.StringIO()  # not a terminal: plain lines
    p = StudyProgress(stream=buf, every=0.0)
    p({"start": True, "total": 4, "skipped": 1, "done": 0, "failed": 0, "in_flight": 0})
    p({"done": 1, "failed": 1, "in_flight": 2})
    p({"done": 3, "failed": 1, "in_flight": 0})
    lines = buf.getvalue().splitlines()
    assert lines[0] == "[study] 3 points to run (1 of 4 already stored)"
    assert lines[1].startswith("[study] 1/3 done (1 already stored), 1 failed, 2 in flight")
    assert "ETA" in lines[-1] and lines[-1].startswith("[study] 3/3 done")


# --- output folder and scheduler errors ----------------------------------------------------
def test_bad_output_folder_and_unreachable_scheduler(tmp_path):
    from ftoc.studies.execute import run_study

    spec = study_from_dict(SMALL)
    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(StudyError, match="is a file"):
        run_study(spec, f, workers=1)
    with pytest.raises(StudyError, match="not writable"):
        run_study(spec, f / "sub", workers=1)
    with socket.socket() as s:  # a free port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    with pytest.raises(StudyError, match=rf"--scheduler 127.0.0.1:{port}: no Dask scheduler"):
        run_study(spec, tmp_path / "out", scheduler=f"127.0.0.1:{port}")
    assert time.monotonic() - t0 < 10.0
    assert not (tmp_path / "out" / "study.sqlite").exists()


def test_non_dask_service_at_scheduler_address(tmp_path):
    import threading

    from ftoc.studies.execute import run_study

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    conns = []

    def serve():  # accepts, sends garbage, never completes a handshake
        while True:
            try:
                c, _ = srv.accept()
            except OSError:
                return
            c.sendall(b"\xff" * 64)
            conns.append(c)

    threading.Thread(target=serve, daemon=True).start()
    t0 = time.monotonic()
    try:
        with pytest.raises(StudyError, match="no Dask scheduler answered within"):
            run_study(study_from_dict(SMALL), tmp_path / "out",
                      scheduler=f"127.0.0.1:{srv.getsockname()[1]}")
    finally:
        srv.close()
        for c in conns:
            c.close()
    assert time.monotonic() - t0 < 10.0


# --- real clusters -------------------------------------------------------------------------
def _direct(spec) -> dict[int, dict]:
    """Oracle: every point run with ``simulate`` one by one, in this process."""
    out = {}
    for p in generate_points(spec):
        m = simulate(scenario_from_dict(point_doc(spec, p.params)), raise_on_failure=False).metrics
        out[p.index] = {k: m[k] for k in spec.metrics}
    return out


def _assert_identical(out_dir, oracle, *, complete=True):
    with open_store(out_dir) as st:
        rows = [r for r in st.rows() if r["status"] != "pending"]
    if complete:
        assert len(rows) == len(oracle)
    for r in rows:
        for k, v in oracle[r["idx"]].items():
            assert r["metrics"][k] == v, (r["idx"], k)  # bit-identical floats
    return rows


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", "")}


@pytest.fixture(scope="module")
def one_worker():
    """A real 1-worker LocalCluster (``open_client``), shared by the tests that only need
    some cluster, so that each does not pay for starting one."""
    from ftoc.studies.execute import open_client, shutdown

    client, cluster = open_client(workers=1)
    yield client
    shutdown(client, cluster)


@pytest.fixture(scope="module")
def small():
    spec = study_from_dict(SMALL)
    return spec, _direct(spec)


# 1 worker is also checked, in the default run, by the resume of the signal test
@pytest.mark.parametrize("workers", [2, pytest.param(1, marks=pytest.mark.slow)])
def test_local_cluster_identical_to_simulate(small, workers, tmp_path, one_worker):
    from ftoc.studies.execute import run_study

    spec, oracle = small
    summary = run_study(spec, tmp_path, workers=workers)
    assert summary.counts == {"ok": 10} and summary.workers == workers
    rows = _assert_identical(tmp_path, oracle)
    assert all(r["attempts"] == 1 for r in rows)
    # a resume of a finished study runs nothing and changes nothing
    before = _metrics(tmp_path)
    assert run_study(spec, tmp_path, resume=True, client=one_worker).ran == 0
    assert _metrics(tmp_path) == before
    with pytest.raises(StudyError, match="already exists: pass --resume"):
        run_study(spec, tmp_path, client=one_worker)
    other = study_from_dict({**SMALL, "random": {**SMALL["random"], "seed": 5}})
    with pytest.raises(StudyError, match="different study definition"):
        run_study(other, tmp_path, resume=True, client=one_worker)


def test_local_cluster_runs_with_quiet_dask_settings(one_worker):
    """open_client's cluster runs with LOCAL_CLUSTER_CONFIG in its worker and scheduler."""
    from ftoc.studies.cluster import LOCAL_CLUSTER_CONFIG

    def worker_config():
        import dask

        return {k: dask.config.get(k) for k in LOCAL_CLUSTER_CONFIG}

    assert list(one_worker.run(worker_config).values()) == [LOCAL_CLUSTER_CONFIG]
    assert one_worker.run_on_scheduler(lambda dask_scheduler: dask_scheduler._tick_interval) \
        == 0.5


#: BC (which does not read its bounds) under a funnel narrowed at a random rate: some points
#: leave the bounds within the 0.5 s, others stay inside (test_stop_on.py: rate 20 against 0.4)
STOPPING = _study(study={"base": "paper_reproduction", "stop_on": "violation",
                         "metrics": ["rms", "violation_time", "max_error_over_bound"]},
                  set={**SMALL["set"], "controller.type": "bc", "funnel.upper.rho_inf": 1e-3,
                       "funnel.lower.rho_inf": 1e-3},
                  grid={"rates": [{"label": "slow", "funnel.upper.rate": 0.4,
                                   "funnel.lower.rate": 0.4},
                                  {"label": "fast", "funnel.upper.rate": 20.0,
                                   "funnel.lower.rate": 20.0}]},
                  random={"samples": 2, "seed": 3,
                          "plant.robot.payload": {"dist": "uniform", "low": 0.0, "high": 1.5}})


def test_stop_on_study_is_deterministic_and_keeps_the_verdicts(tmp_path, one_worker):
    """stop_on on 1 and 2 workers: the same store as each point run alone with
    sim.stop_on, the verdicts of the whole runs, truncated set on the stopped points only;
    study show and the export say so."""
    from ftoc.studies.execute import run_study
    from ftoc.studies.report import export, format_report

    spec = study_from_dict(STOPPING)
    oracle, whole = {}, {}
    for p in generate_points(spec):
        d = point_doc(spec, p.params)
        whole[p.index] = simulate(scenario_from_dict(d)).metrics["constraint"]
        m = simulate(scenario_from_dict(set_key(d, "sim.stop_on", "violation"))).metrics
        oracle[p.index] = {k: m[k] for k in (*spec.metrics, "truncated")}
    assert set(whole.values()) == {"inside", "violated"}
    stores = []
    for workers, kw in ((1, {"client": one_worker}), (2, {"workers": 2})):
        out = tmp_path / f"w{workers}"
        run_study(spec, out, **kw)
        rows = _assert_identical(out, {i: {k: v for k, v in o.items() if k != "rms"}
                                       for i, o in oracle.items()})
        for r in rows:  # NaN != NaN: the RMS of a truncated point compared apart
            o = oracle[r["idx"]]
            assert np.array_equal(r["metrics"]["rms"], o["rms"], equal_nan=True)
            assert r["truncated"] == int(o["truncated"])
            assert bool(r["truncated"]) == (whole[r["idx"]] == "violated")
            assert (max(r["metrics"]["violation_time"]) == 0) == (whole[r["idx"]] == "inside")
        stores.append(_metrics(out))
    assert stores[0] == stores[1]
    with open_store(tmp_path / "w1") as st:
        text = format_report(st)
    assert "stop_on = 'violation'" in text and "2 truncated" in text
    assert "inside the bounds: 2/2" in text and "inside the bounds: 0/2" in text
    pytest.importorskip("pyarrow")
    import pandas as pd

    df = pd.read_csv(export(tmp_path / "w1")[1])
    assert sorted(df["truncated"]) == [False, False, True, True]
    assert (df["truncated"] == ~df["inside"]).all()


def test_faults_recorded_per_point(tmp_path, one_worker):
    from ftoc.studies.execute import run_study

    d = _study(set={"sim.duration": 0.05, "plant.saturation": "inf", "sim.log_every": 10,
                    "sim.rms_window": [0.0, None], "controller.type": "bc",
                    "plant.noise.power": 0.0},
               grid={"case": [
                   {"label": "good", "sim.timing": "sampled", "sim.sample_period": 1e-4},
                   {"label": "diverges", "sim.timing": "sampled", "sim.sample_period": 5e-3},
                   {"label": "raises", "initial.q0": [1.2, 0.4, 0.5]}]})
    d["study"]["signals"] = ["t", "e"]
    spec = study_from_dict(d)
    run_study(spec, tmp_path, client=one_worker)
    with open_store(tmp_path) as st:
        rows = st.rows(signals=True)
    assert [r["status"] for r in rows] == ["ok", "diverged", "error"]
    import io

    sig = np.load(io.BytesIO(rows[0]["signals"]))
    assert sig["e"].shape == (51, 3) and sig["t"][-1] == pytest.approx(0.05)
    assert rows[1]["status_code"] != 0 and "t =" in rows[1]["error"]
    assert rows[2]["metrics"] is None and "outside its bounds" in rows[2]["error"]


def test_groups_of_points_equal_single_points(small, tmp_path, one_worker):
    """Several points per Dask task: the store is, point for point, the one of one point
    per task (and simulate's), whatever the group size; a bad size is a named error."""
    from ftoc.studies.execute import run_study

    spec, oracle = small
    stores, tasks = [], []
    for g in (1, 4, None):  # None: group_size(10 pending, 1 thread) = 2 points per task
        out = tmp_path / f"g{g}"
        summary = run_study(spec, out, client=one_worker, group_size=g)
        assert summary.counts == {"ok": 10} and summary.ran == 10
        rows = _assert_identical(out, oracle)
        assert all(r["attempts"] == 1 for r in rows)
        stores.append(_metrics(out))
        tasks.append(summary.tasks)
    assert stores[0] == stores[1] == stores[2]
    assert tasks == [10, 3, 8]  # 4 + 4 + 2 points; 2 + 2, then the tail one by one
    for bad in (0, 2.5, True):
        with pytest.raises(StudyError, match=r"group_size must be a whole number .* got"):
            run_study(spec, tmp_path / "bad", client=one_worker, group_size=bad)
    assert not (tmp_path / "bad" / "study.sqlite").exists()


def test_a_failing_point_does_not_take_its_group_down(tmp_path, one_worker):
    """One task runs a good, a diverging and a raising point: each is recorded as it is
    when run in a task of its own (status, error, metrics), the group's others unharmed."""
    from ftoc.studies.execute import run_study

    d = _study(set={"sim.duration": 0.05, "plant.saturation": "inf", "sim.log_every": 10,
                    "sim.rms_window": [0.0, None], "controller.type": "bc",
                    "plant.noise.power": 0.0},
               grid={"case": [
                   {"label": "raises", "initial.q0": [1.2, 0.4, 0.5]},
                   {"label": "good", "sim.timing": "sampled", "sim.sample_period": 1e-4},
                   {"label": "diverges", "sim.timing": "sampled", "sim.sample_period": 5e-3},
                   {"label": "good 2", "plant.robot.payload": 0.5}]})
    spec = study_from_dict(d)
    got = {}
    for g in (4, 1):
        summary = run_study(spec, tmp_path / f"g{g}", client=one_worker, group_size=g)
        assert summary.tasks == 4 // g
        with open_store(tmp_path / f"g{g}") as st:
            got[g] = [(r["status"], r["error"], json.dumps(r["metrics"])) for r in st.rows()]
    assert [s for s, _, _ in got[4]] == ["error", "ok", "diverged", "ok"]
    assert got[4] == got[1]


def test_a_group_whose_worker_dies_is_split_into_single_points(tmp_path, one_worker):
    """A group whose worker keeps dying (Dask's KilledWorker: here at its first death) is
    not recorded as errors: each of its points runs again in a task of its own.  The
    worker really dies (``os._exit`` in a worker plugin, as a group of point 2 starts); its
    nanny restarts it."""
    import distributed

    from ftoc.studies.execute import open_client, run_study, shutdown

    class DieOnGroup(distributed.WorkerPlugin):
        name = "die-on-group"

        def transition(self, key, start, finish, **kwargs):
            parts = str(key).split("-")
            if (finish == "executing" and len(parts) == 4 and parts[0] == "ftoc"
                    and parts[2].isdigit() and parts[3].isdigit()
                    and int(parts[2]) <= 2 <= int(parts[3])):
                os._exit(1)

    spec = study_from_dict(_study(set={"sim.duration": 0.05, "sim.log_every": 10,
                                       "sim.rms_window": [0.0, None], "controller.type": "bc"},
                                  random={"samples": 4, "seed": 2, "plant.robot.payload": {
                                      "dist": "uniform", "low": 0.0, "high": 1.5}}))
    client, cluster = open_client(workers=1)
    try:
        client.run_on_scheduler(lambda dask_scheduler: setattr(dask_scheduler,
                                                               "allowed_failures", 0))
        client.register_plugin(DieOnGroup())
        summary = run_study(spec, tmp_path / "g", client=client, group_size=4,
                            max_in_flight=4)
    finally:
        shutdown(client, cluster)
    assert summary.counts == {"ok": 4} and summary.tasks == 1 + 4  # the group, then 4 singles
    with open_store(tmp_path / "g") as st:
        assert [r["attempts"] for r in st.rows()] == [1, 1, 1, 1]  # none recorded twice
    run_study(spec, tmp_path / "one", client=one_worker, group_size=1)
    assert _metrics(tmp_path / "g") == _metrics(tmp_path / "one")


def test_a_result_slower_to_fetch_than_a_poll_is_fetched(tmp_path, one_worker, monkeypatch):
    """A finished point's result takes time to move (its signals, a loaded machine).  Were
    it fetched in short polls, each poll would cancel the fetch under way (and distributed
    reports that as an UnboundLocalError): the point would be recorded as an error.  Here
    every poll of the runner is 1 ms, shorter than the fetch of these signals."""
    from ftoc.studies import runner
    from ftoc.studies.execute import run_study

    monkeypatch.setattr(runner, "POLL", 1e-3)
    d = _study(set={"sim.duration": 0.2, "sim.log_every": 1, "sim.rms_window": [0.0, None],
                    "controller.type": "bc", "plant.noise.power": 0.0},
               grid={"case": [{"label": "a"}, {"label": "b", "plant.robot.payload": 0.5}]})
    d["study"]["signals"] = ["t", "e", "u_cmd", "q", "qd"]
    run_study(study_from_dict(d), tmp_path, client=one_worker)
    with open_store(tmp_path) as st:
        rows = st.rows(signals=True)
    assert [(r["status"], r["error"]) for r in rows] == [("ok", None), ("ok", None)]
    assert all(len(r["signals"]) > 10_000 for r in rows)


def test_external_scheduler_and_killed_worker(external_cluster, tmp_path):
    import threading

    from ftoc.studies.execute import run_study

    addr, procs = external_cluster
    d = _study(set={"sim.duration": 3.0, "plant.force.times": [1.0], "sim.log_every": 50},
               random={"samples": 24, "seed": 3,
                       "plant.robot.payload": {"dist": "uniform", "low": 0.0, "high": 1.5},
                       "plant.noise.seed": {"dist": "seed"}})
    spec = study_from_dict(d)
    oracle = _direct(spec)
    box: dict = {}
    th = threading.Thread(target=lambda: box.update(s=run_study(spec, tmp_path,
                                                                scheduler=addr)))
    th.start()
    db = tmp_path / "study.sqlite"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60:
        if db.exists():
            with open_store(tmp_path) as st:
                if st.counts().get("ok", 0) >= 4:
                    break
        time.sleep(0.02)
    killed_at = time.time()
    procs[1].send_signal(signal.SIGKILL)  # worker "wa" dies with points in flight
    th.join(timeout=120)
    assert not th.is_alive() and box["s"].counts == {"ok": 24}
    assert procs[1].wait(timeout=5) == -signal.SIGKILL
    rows = _assert_identical(tmp_path, oracle)
    late = [r for r in rows if r["finished_at"] > killed_at + 0.3]
    assert late and all(r["worker"].endswith(f":{procs[2].pid}") for r in late)  # on "wb"


@pytest.mark.parametrize("sig", [signal.SIGTERM,
                                 pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_signal_then_resume_identical(sig, tmp_path, one_worker):
    from ftoc.studies.execute import run_study

    d = _study(set={"sim.duration": 2.0, "plant.force.times": [1.0], "sim.log_every": 50},
               random={"samples": 20, "seed": 9,
                       "plant.fault.factor": {"dist": "uniform", "low": 0.5, "high": 1.0},
                       "plant.noise.seed": {"dist": "seed"}})
    f = tmp_path / "s.toml"
    from ftoc.studies.spec import SCENARIO_DIR

    spec = study_from_dict(d)
    toml_lines = ["[study]", f"base = '{SCENARIO_DIR / 'paper_reproduction.toml'}'",
                  f"metrics = {json.dumps(d['study']['metrics'])}", "[set]"]
    toml_lines += [f'"{k}" = {json.dumps(v)}' for k, v in d["set"].items()]
    toml_lines += ["[random]", "samples = 20", "seed = 9",
                   '"plant.fault.factor" = {dist = "uniform", low = 0.5, high = 1.0}',
                   '"plant.noise.seed" = {dist = "seed"}']
    f.write_text("\n".join(toml_lines) + "\n")
    from ftoc.studies import load_study

    spec = load_study(f)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from ftoc.cli import main; "
                             "sys.exit(main())", "study", "run", str(f), "--out", str(out),
                             "--workers", "2", "--quiet"], env=_env(), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    done = 0
    while time.monotonic() - t0 < 90 and proc.poll() is None:
        if (out / "study.sqlite").exists():
            try:
                with open_store(out) as st:
                    done = st.counts().get("ok", 0)
            except Exception:  # noqa: BLE001 - the file may be being created
                done = 0
            if done >= 3:
                break
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read().decode()
    proc.send_signal(sig)
    err = proc.communicate(timeout=60)[1].decode()
    assert proc.returncode == 128 + sig, err
    assert "--resume" in err
    time.sleep(0.5)
    assert session_procs(proc.pid) == []  # no worker, nanny or scheduler left behind
    with open_store(out) as st:
        stored = st.counts()
    assert 3 <= stored.get("ok", 0) < 20 and stored["ok"] + stored["pending"] == 20
    oracle = _direct(spec)
    _assert_identical(out, oracle, complete=False)
    summary = run_study(spec, out, resume=True, client=one_worker)  # 1 worker
    assert summary.ran == stored["pending"] and summary.workers == 1
    rows = _assert_identical(out, oracle)
    assert all(r["attempts"] == 1 for r in rows)  # nothing committed was run again


def test_cli_run_show_export_plot_and_worst_case(tmp_path, capsys, one_worker):
    import pandas as pd

    from ftoc.cli import main
    from ftoc.studies.execute import run_point

    f = tmp_path / "wc.toml"
    f.write_text("""
[study]
base = "paper_reproduction"
window = [1.0]                 # after the force
[set]
"sim.duration" = 2.0
"plant.force.times" = [1.0]
"sim.log_every" = 20
[random]
samples = 3
seed = 1
"plant.robot.payload" = {dist = "uniform", low = 0.0, high = 1.5}
[worst_case]
budget = 18
metric = "window_max_error_over_bound"
"plant.robot.payload" = [0.0, 1.5]
""")
    out = tmp_path / "out"
    assert main(["study", "run", str(f), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "inside the bounds: 3/3" in text and "Wilson 95 %" in text
    assert "implementable:     3/3" in text and "du per sample rms (N.m)" in text
    # the search's maximum on the payload axis is at least a grid's over the same interval
    with open_store(out) as st:
        spec = st.spec()
        assert st.spec() is spec  # parsed and checked once per open store (the report's cells)
    grid = [max(run_point(point_doc(spec, {"plant.robot.payload": m}), spec.metrics, (),
                          spec.window)["metrics"]["window_max_error_over_bound"])
            for m in np.linspace(0.0, 1.5, 4)]
    with open_store(out) as st:
        wc = [max(r["metrics"]["window_max_error_over_bound"]) for r in st.rows()
              if r["phase"] == "worst_case"]
        assert len(wc) == 18 and max(wc) >= max(grid)
        row = worst_point(st)
        assert row["phase"] == "worst_case"
    assert main(["study", "show", str(out)]) == 0
    assert "worst point of cell 0" in capsys.readouterr().out
    assert main(["study", "compare", str(out), "0", "0"]) == 0  # a cell against itself
    assert "3 pairs" in capsys.readouterr().out
    assert main(["study", "compare", str(out), "0", "5"]) == 1
    assert "no cell 5" in capsys.readouterr().err
    # the worst point's TOML reproduces its metrics exactly with simulate
    res = simulate(load_scenario(out / "worst" / "worst_cell0.toml"), raise_on_failure=False)
    for k in ("rms", "max_error_over_bound", "peak_u", "violation_time"):
        assert res.metrics[k] == row["metrics"][k]
    assert main(["study", "export", str(out)]) == 0
    df = pd.read_parquet(out / "points.parquet")
    csv = pd.read_csv(out / "points.csv")
    assert len(df) == len(csv) == 21
    assert {"plant.robot.payload", "rms_1", "rms_3", "max_error_over_bound_2", "status",
            "window_max_error_over_bound_3", "cell_label", "command_change_rms_3",
            "command_change_max_2", "saturation_after_startup_1", "mechanical_work_2", "inside",
            "implementable"} <= set(df.columns)
    assert df["rms_2"].tolist() == pytest.approx(csv["rms_2"].tolist(), rel=1e-15)
    assert main(["study", "plot", str(out)]) == 0
    for name in ("ecdf.png", "ecdf.pdf", "scatter.png", "scatter.pdf"):
        assert (out / name).stat().st_size > 0
    assert main(["study", "show", str(tmp_path / "nothing")]) == 1
    # resume replays the seeded search: runs lost mid-search are rerun at the same points
    before = _metrics(out)
    from ftoc.studies.store import StudyStore

    with StudyStore(out) as st:  # a writer (open_store is read-only)
        st.conn.execute("UPDATE points SET status = 'pending', metrics = NULL WHERE idx >= 15")
    from ftoc.studies.execute import run_study

    assert run_study(spec, out, resume=True, client=one_worker).ran == 6
    assert _metrics(out) == before


def test_sweep_alias_is_a_grid_study(tmp_path, capsys):
    from ftoc.cli import main

    sc = tmp_path / "sc.toml"
    from ftoc.scenario import scenario_to_toml

    doc = point_doc(study_from_dict(_study()), {"controller.type": "fbcst"})
    sc.write_text(scenario_to_toml(doc))
    out = tmp_path / "out"
    assert main(["sweep", str(sc), "--set", "controller.K21=[30.0, 60.0]", "--out", str(out),
                 "--workers", "1", "--quiet"]) == 0
    assert "controller.K21=30.0" in capsys.readouterr().out
    with open_store(out) as st:
        assert [r["params"] for r in st.rows()] == [{"controller.K21": 30.0},
                                                    {"controller.K21": 60.0}]
    with pytest.raises(SystemExit):
        main(["sweep", str(sc), "--set", "controller.K21=30", "--out", str(tmp_path / "o2")])
    assert main(["sweep", str(sc), "--set", "controller.K2l=[1.0]", "--out",
                 str(tmp_path / "o3")]) == 1
    assert "unknown key 'controller.K2l'" in capsys.readouterr().err
    assert not (tmp_path / "o3").exists()
