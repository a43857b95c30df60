"""ftoc tune: the tuner on cheap problems with known answers, on a real Dask LocalCluster.

* a monotone trade-off (FBCST: the RMS falls and the peak torque rises with K20) whose
  optimum under peak |u| <= 2000 N.m sits on the constraint, found independently by
  bisection with run_point;
* infeasible candidates (BC with a fast funnel: a small K1 leaves the bounds) are recorded
  as infeasible with their finite worst ratio, in trials.json and in optuna's storage;
* an interrupted and resumed tuning gives the trials and the best design of an
  uninterrupted one;
* bad tuning files get named errors before anything runs.
"""

import json
import math

import numpy as np
import pytest

from ftoc.studies.execute import StudyInterrupted, open_client, run_point
from ftoc.studies.points import point_doc
from ftoc.tuning import (
    FAIL_RATIO,
    OPTUNA_DB,
    TuneError,
    evaluate_samples,
    load_tuning,
    pareto_front,
    parse_tuning,
    run_tuning,
)

pytest.importorskip("optuna")
pytest.importorskip("distributed")

FAST = {"sim.duration": 1.0, "plant.force.times": [0.5], "sim.log_every": 100}


def tuning(params, *, set_=None, tune=None, objective=None, constraints=None, samples=2):
    d = {"tune": {"base": "paper_reproduction", "trials": 12, "batch": 4, "startup": 4,
                  "seed": 3, **(tune or {})},
         "set": {**FAST, **(set_ or {})},
         "parameters": params,
         "random": {"samples": samples, "seed": 5,
                    "plant.robot.payload": {"dist": "uniform", "low": 0.0, "high": 1.5}}}
    if objective:
        d["objective"] = objective
    if constraints:
        d["constraints"] = constraints
    return d


@pytest.fixture(scope="module")
def client():
    c, cluster = open_client(workers=1)
    yield c
    c.close()
    cluster.close()


def _peak_and_rms(spec, k20):
    outs = [run_point(point_doc(spec.study, {**p.params, "controller.K20": k20}),
                      metrics=("rms", "peak_u")) for p in _points(spec)]
    return (max(max(o["metrics"]["peak_u"]) for o in outs),
            max(max(o["metrics"]["rms"]) for o in outs))


def _points(spec):
    from ftoc.studies.points import generate_points

    return list(generate_points(spec.study))


def test_finds_the_constrained_optimum(client, tmp_path):
    spec = parse_tuning(tuning({"controller.K20": {"low": 5.0, "high": 400.0}},
                               set_={"controller.type": "fbcst"},
                               tune={"trials": 16, "startup": 4},
                               constraints={"peak_u": 2000.0}))
    # the oracle: peak |u| rises and the RMS falls with K20, so the optimum is the K20 where
    # the worst peak reaches 2000 N.m: bisection in log K20 with direct runs
    lo, hi = math.log(5.0), math.log(400.0)
    assert _peak_and_rms(spec, 5.0)[0] < 2000.0 < _peak_and_rms(spec, 400.0)[0]
    for _ in range(8):  # log width 4.4 / 2^8: K20 to 1.7 %
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _peak_and_rms(spec, math.exp(mid))[0] <= 2000.0 else (lo, mid)
    k_opt = math.exp(lo)  # feasible side
    rms_opt = _peak_and_rms(spec, k_opt)[1]
    res = run_tuning(spec, tmp_path / "t", client=client)
    assert res.best is not None
    k = res.best["params"]["controller.K20"]
    ev = res.best["evaluation"]
    assert ev["stats"]["peak_u_max"] <= 2000.0  # the active constraint is respected
    assert k <= math.exp(hi)  # no feasible design above the optimum's bracket
    # 16 TPE trials in one dimension: within 15 % of the optimum (measured: 37.2 against
    # 41.9, 11 %), its RMS within 8 % (the RMS falls as about K20^-0.5 here)
    assert k == pytest.approx(k_opt, rel=0.15)
    assert ev["values"][0] == pytest.approx(rms_opt, rel=0.08)
    assert ev["values"][0] >= _peak_and_rms(spec, math.exp(hi))[1]  # nor beats it
    # infeasible trials (K20 above the optimum) are there, with their constraint values
    assert any(not r["evaluation"]["feasible"] for r in res.trials)
    for name in ("best.toml", "report.md", "history.png", "history.pdf", "trials.json"):
        assert (tmp_path / "t" / name).is_file()
    # best.toml is a scenario that ftoc simulate runs, with the tuned gain
    from ftoc.scenario import load_scenario

    sc = load_scenario(tmp_path / "t" / "best.toml")
    assert float(np.atleast_1d(sc.controller.K20)[0]) == pytest.approx(k)
    text = (tmp_path / "t" / "report.md").read_text()
    assert "Theorem 1" not in text or "gamma" in text  # FBCST: no observer condition
    assert "kappa1" in text and "inside the bounds" in text
    # the implementability constraints, on by default, and the paired test of the designs
    assert "command change per sample (RMS, every joint) <= 20 N.m" in text
    assert "implementable (Wilson 95 %)" in text and "McNemar's exact test" in text


BC = tuning({"controller.K1": {"low": 2.0, "high": 400.0, "scale": "log"}},
            set_={"controller.type": "bc", "funnel.upper.rate": 5.0},
            tune={"trials": 6, "batch": 2, "startup": 2})


@pytest.fixture(scope="module")
def bc_run(client, tmp_path_factory):
    """The BC tuning, uninterrupted (with its outputs)."""
    out = tmp_path_factory.mktemp("bc") / "bc"
    return out, run_tuning(parse_tuning(BC), out, client=client)


def test_infeasible_candidates_are_recorded(bc_run):
    out, res = bc_run
    bad = [r for r in res.trials if not r["evaluation"]["feasible"]]
    assert bad, "a K1 below ~10 leaves the bounds: some of 6 trials should"
    for r in bad:
        ev = r["evaluation"]
        assert 1.0 < ev["worst_ratio"] < FAIL_RATIO and math.isfinite(ev["values"][0])
        assert ev["inside"] < ev["n"] and ev["constraints"]["inside"] > 0
    good = [r for r in res.trials if r["evaluation"]["feasible"]]
    assert res.best in good
    assert res.best["params"]["controller.K1"] > 10.0
    # optuna holds them as completed trials with a positive constraint (not inf, not failed)
    import optuna

    st = optuna.load_study(study_name="ftoc-tune",
                           storage=f"sqlite:///{out / OPTUNA_DB}")
    assert len(st.trials) == 6
    for t in st.trials:
        assert t.state == optuna.trial.TrialState.COMPLETE and math.isfinite(t.value)
        feas = t.user_attrs["evaluation"]["feasible"]
        assert (max(t.system_attrs["constraints"]) <= 0) == feas
    saved = json.loads((out / "trials.json").read_text())
    assert [r["evaluation"]["feasible"] for r in saved["trials"]] == \
        [r["evaluation"]["feasible"] for r in res.trials]


def test_resume_gives_the_uninterrupted_designs(client, bc_run, tmp_path):
    spec = parse_tuning(BC)
    whole = bc_run[1]
    calls = []

    def stop_in_second_batch(info):
        calls.append(info)
        # _report is called before and after each batch: stop with batch 2 asked, not told
        if len(calls) == 4:
            raise StudyInterrupted(15)

    with pytest.raises(StudyInterrupted):
        run_tuning(spec, tmp_path / "cut", client=client, progress=stop_in_second_batch)
    import optuna

    st = optuna.load_study(study_name="ftoc-tune",
                           storage=f"sqlite:///{tmp_path / 'cut' / OPTUNA_DB}")
    states = [t.state.name for t in st.trials]
    assert states == ["COMPLETE", "COMPLETE", "RUNNING", "RUNNING"]
    with pytest.raises(TuneError, match="already exists"):
        run_tuning(spec, tmp_path / "cut", client=client)
    again = run_tuning(spec, tmp_path / "cut", client=client, resume=True, write=False)
    assert [r["params"] for r in again.trials] == [r["params"] for r in whole.trials]
    assert [r["evaluation"]["values"] for r in again.trials] == \
        [r["evaluation"]["values"] for r in whole.trials]
    assert again.best == whole.best
    # a resumed tuning with another definition is refused
    other = parse_tuning({**BC, "tune": {**BC["tune"], "seed": 4}})
    with pytest.raises(TuneError, match="different"):
        run_tuning(other, tmp_path / "cut", client=client, resume=True)


#: BC as the tuning file a user writes
BC_TOML = """
[tune]
base = "paper_reproduction"
trials = 6
batch = 2
startup = 2
seed = 3

[set]
"sim.duration" = 1.0
"plant.force.times" = [0.5]
"sim.log_every" = 100
"controller.type" = "bc"
"funnel.upper.rate" = 5.0

[parameters]
"controller.K1" = {low = 2.0, high = 400.0, scale = "log"}

[random]
samples = 2
seed = 5
"plant.robot.payload" = {dist = "uniform", low = 0.0, high = 1.5}
"""


@pytest.mark.slow  # (about 30 s: a CLI run with its own cluster, then the resume)
def test_sigint_to_ftoc_tune_then_resume(client, bc_run, tmp_path):
    """Ctrl-C (SIGINT to the process group) while ``ftoc tune`` runs: exit 130 within 10 s
    with one line, no process left, no worker's traceback; ``--resume`` then gives the trials
    and the best design of the uninterrupted run (docs/design-tuning.md, "resume")."""
    import os
    import subprocess
    import sys
    import time
    import tomllib
    from pathlib import Path

    from _procs import interrupt_group
    from proc_util import wait_for_handlers

    from ftoc.studies.report import open_store
    from ftoc.studies.spec import StudyError

    assert tomllib.loads(BC_TOML) == BC
    f = tmp_path / "bc.toml"
    f.write_text(BC_TOML)
    out = tmp_path / "cut"
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.Popen([str(Path(sys.executable).parent / "ftoc"), "tune", str(f), "--out",
                          str(out), "--workers", "1", "--quiet"], env=env,
                         start_new_session=True, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)

    def done() -> int:
        try:
            with open_store(out) as st:
                return st.counts().get("ok", 0)
        except StudyError:
            return 0

    wait_for_handlers(p)
    t_end = time.monotonic() + 120
    while done() < 3 and time.monotonic() < t_end and p.poll() is None:
        time.sleep(0.02)  # the base design's 2 runs, and a trial's first
    assert p.poll() is None, p.stderr.read().decode()
    dt, err, left = interrupt_group(p, "ftoc tune")
    print(f"ftoc tune: exit {p.returncode} {dt:.2f} s after SIGINT")
    assert p.returncode == 130 and dt < 10, (p.returncode, dt, err)
    assert left == []
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert [ln for ln in err.splitlines() if ln.startswith("ftoc: ")] == [
        "ftoc: study interrupted by SIGINT; finished runs are stored, run again with --resume"]
    again = run_tuning(parse_tuning(BC), out, client=client, resume=True, write=False)
    whole = bc_run[1]
    assert [r["params"] for r in again.trials] == [r["params"] for r in whole.trials]
    assert [r["evaluation"]["values"] for r in again.trials] == \
        [r["evaluation"]["values"] for r in whole.trials]
    assert again.best == whole.best


def test_evaluate_samples_scores_and_constraints():
    spec = parse_tuning(tuning({"controller.K20": [5.0, 50.0]},
                               objective={"statistic": "quantile", "q": 0.5},
                               constraints={"peak_u": "saturation",
                                            "command_change_rms": 10.0}))

    def ok(rms, ratio, peak, du, vt=0.0, sat=0.0):
        return {"status": "ok", "metrics": {"rms": [rms, rms / 2, 0.0],
                                            "max_error_over_bound": [ratio, 0.1, 0.1],
                                            "violation_time": [vt, 0.0, 0.0],
                                            "peak_u": [peak, 1.0, 1.0],
                                            "command_change_rms": [du, 0, 0],
                                            "saturation_after_startup": [0, sat, 0],
                                            "saturation_fraction": [0, 0, 0]}}

    ev = evaluate_samples([ok(1.0, 0.5, 1000.0, 5.0), ok(3.0, 0.7, 1500.0, 2.0)], spec)
    assert ev.feasible and ev.values == [2.0] and ev.inside == 2
    assert ev.constraints["inside"] == pytest.approx(-0.3)
    assert ev.constraints["peak_u"] == pytest.approx(1500.0 / 2000.0 - 1)
    assert ev.constraints["command_change_rms"] == pytest.approx(-0.5)
    assert ev.constraints["saturation_after_startup"] == 0.0  # the default limit: none
    assert ev.verdicts == [[True, True], [True, True]]
    # a saturated step after the start-up, a command change above the limit: infeasible
    ev = evaluate_samples([ok(1.0, 0.5, 1000.0, 5.0, sat=0.01), ok(1.0, 0.5, 10.0, 30.0)],
                          spec)
    assert not ev.feasible and ev.inside == 2 and ev.verdicts == [[True, False], [True, False]]
    assert ev.constraints["saturation_after_startup"] == pytest.approx(0.01)
    assert ev.constraints["command_change_rms"] == pytest.approx(2.0)
    ev = evaluate_samples([ok(1.0, 2.5, 1000.0, 5e3, vt=0.2),
                           {"status": "diverged", "metrics": {"rms": [float("nan")] * 3}}],
                          spec)
    assert not ev.feasible and ev.diverged == 1 and ev.inside == 0
    assert ev.worst_ratio == FAIL_RATIO and math.isfinite(ev.values[0])
    # the largest-change limit: off by default, a constraint and a verdict when set
    assert "command_change_max" not in ev.constraints
    spec_max = parse_tuning(tuning({"controller.K20": [5.0, 50.0]},
                                   constraints={"command_change_max": 100.0}))

    def spiky(big):
        o = ok(1.0, 0.5, 1000.0, 5.0)
        o["metrics"]["command_change_max"] = [big, 1.0, 1.0]
        return o

    ev = evaluate_samples([spiky(50.0), spiky(250.0)], spec_max)
    assert ev.constraints["command_change_max"] == pytest.approx(1.5)  # 250 / 100 - 1
    assert not ev.feasible and ev.verdicts == [[True, True], [True, False]]
    assert ev.stats["command_change_max_max"] == 250.0
    assert "command_change_max" in spec_max.active_constraints()
    front = pareto_front([{"evaluation": {"values": v}} for v in
                          ([1, 5], [2, 3], [3, 4], [4, 1], [2, 3])])
    assert [r["evaluation"]["values"] for r in front] == [[1, 5], [2, 3], [2, 3], [4, 1]]


@pytest.mark.parametrize("change, match", [
    ({"tune": {"base": "paper_reproduction", "trails": 3}}, "unknown key 'tune.trails'"),
    ({"objectve": {}}, "unknown table"),
    ({"parameters": {"controller.K20": {"low": 5.0, "high": 5.0}}}, "low < high"),
    ({"parameters": {"controller.K20": {"low": 0.0, "high": 5.0}}}, "log.*0 < low"),
    ({"parameters": {"controller.K20": {"low": -1.0, "high": 5.0, "scale": "log"}}},
     "scale = \"log\""),
    ({"parameters": {"controller.K20": {"low": 1.0, "high": 5.0, "step": 1}}},
     "unknown key 'parameters 'controller.K20'.step'"),
    ({"parameters": {"sim.timing": {"low": 1.0, "high": 5.0}}}, "not numeric"),
    ({"parameters": {"controller.observer.gama": {"low": 1.0, "high": 5.0}}}, "gama"),
    ({"parameters": {"controler.K20": {"low": 1.0, "high": 5.0}}}, "controler"),
    ({"parameters": {}}, "names no key"),
    ({"random": None}, "uncertainty set is empty"),
    ({"random": {"samples": 0, "seed": 1,
                 "plant.robot.payload": {"dist": "uniform", "low": 0, "high": 1}}},
     "random.samples"),
    ({"random": {"samples": 3, "seed": 1}}, "names no key"),
    ({"random": {"samples": 3,
                 "plant.robot.payload": {"dist": "uniform", "low": 0, "high": 1}}},
     "random.seed is required"),
    ({"objective": {"metric": "rmss"}}, "unknown metric 'rmss'"),
    ({"objective": {"statistic": "median"}}, "objective.statistic"),
    ({"constraints": {"peak_u": -3.0}}, "constraints.peak_u"),
    ({"constraints": {"peak": 3.0}}, "unknown key 'constraints.peak'"),
    ({"parameters": {"plant.robot.payload": {"low": 0.1, "high": 1.0}}}, "uncertainty set"),
])
def test_bad_input_named_errors(change, match, tmp_path):
    d = tuning({"controller.K20": {"low": 5.0, "high": 50.0}})
    for k, v in change.items():
        if v is None:
            d.pop(k)
        elif k == "tune":
            d["tune"] = v
        else:
            d[k] = v
    path = tmp_path / "bad.toml"
    with pytest.raises(TuneError, match=match) as err:
        parse_tuning(d, source=path)
    assert str(err.value).startswith(str(path))
    assert not (tmp_path / OPTUNA_DB).exists()


def test_load_tuning_file_errors(tmp_path):
    with pytest.raises(TuneError, match="no such tuning file"):
        load_tuning(tmp_path / "none.toml")
    (tmp_path / "x.toml").write_text("[tune\n")
    with pytest.raises(TuneError, match="not valid TOML"):
        load_tuning(tmp_path / "x.toml")


def test_shipped_example_parses():
    from pathlib import Path

    spec = load_tuning(Path(__file__).resolve().parents[1] / "tuning" / "payload.toml")
    assert spec.n_samples == 50 and spec.screen == 10
    assert spec.study.base_doc["controller"]["type"] == "proposed"
    # its Pareto twin: 11 of its draws, exactly (the label names the sample), 3 objectives
    from ftoc.studies.points import cells, generate_points

    par = load_tuning(Path(__file__).resolve().parents[1] / "tuning" / "payload_pareto.toml")
    draws = [p.params for p in generate_points(spec.study)]
    grid = cells(par.study)
    assert len(grid) == par.n_samples == 11
    for c in grid:
        assert c.params == draws[int(c.label.split()[-1])], c.label
    assert par.objective.names == ("p_inside", "command_change_rms",
                                   "controller.observer.gamma") and par.screen == 0
    # the spike search: the same 11 draws, the largest change as the second objective
    spk = load_tuning(Path(__file__).resolve().parents[1] / "tuning" / "payload_spikes.toml")
    assert [c.params for c in cells(spk.study)] == [c.params for c in grid]
    assert spk.objective.names == ("p_inside", "command_change_max")
    assert spk.limits().command_change_max == (100.0,) * 3
    con = load_tuning(Path(__file__).resolve().parents[1] / "tuning"
                      / "payload_spikes_constrained.toml")
    assert [c.params for c in cells(con.study)] == [c.params for c in grid]
    assert con.objective.names == ("command_change_max",)
    assert con.active_constraints() == ["inside", "command_change_rms",
                                        "saturation_after_startup", "command_change_max"]


def test_cmaes_sampler_records_and_replays(client, tmp_path):
    d = {**BC, "tune": {**BC["tune"], "sampler": "cmaes", "trials": 4, "batch": 2}}
    spec = parse_tuning(d)
    res = run_tuning(spec, tmp_path / "cma", client=client, write=False)
    assert [r["number"] for r in res.trials] == [0, 1, 2, 3]
    assert all(2.0 <= r["params"]["controller.K1"] <= 400.0 for r in res.trials)
    assert res.ran == 5 * 2  # base design + 4 trials, 2 samples each
    # a resumed CMA-ES replays the same asks and reuses every stored trial and run
    again = run_tuning(spec, tmp_path / "cma", client=client, resume=True, write=False)
    assert again.ran == 0
    assert [r["params"] for r in again.trials] == [r["params"] for r in res.trials]
    assert again.best == res.best


def test_default_constraints_refuse_the_chattering_design():
    """The shipped tuned_payload_chattering.toml (gamma 3317) holds its bounds but its
    command changes by 37 N.m per sample on joint 3 within 0.6 s: the default limit (1 % of
    the 2000 N.m saturation, 20 N.m) refuses it; the paper's gains in the same setting pass
    (1.9 N.m, most of it the measurement noise's)."""
    from pathlib import Path

    from ftoc.studies.points import cells

    root = Path(__file__).resolve().parents[1]
    evs = {}
    for name, gains in (("tuned", {}), ("paper", {"controller.K10[1]": 25.0,
                                                   "controller.K11[1]": 50.0,
                                                   "controller.K20": 15.0,
                                                   "controller.K21": 60.0,
                                                   "controller.observer.gamma": 500.0})):
        chatter = root / "scenarios" / "tuned_payload_chattering.toml"
        spec = parse_tuning({"tune": {"base": str(chatter)},
                             "set": {"sim.duration": 0.6, **gains},
                             "grid": {"plant.robot.payload": [1.0]},
                             "parameters": {"controller.K21": [10.0, 1000.0]}})
        assert spec.constraints.active(spec.limits()) == [
            "inside", "command_change_rms", "saturation_after_startup"]
        assert spec.limits().command_change_rms == (20.0, 20.0, 20.0)
        cell = cells(spec.study)[0]
        out = run_point(point_doc(spec.study, cell.params), spec.study.metrics, (),
                        spec.study.window)
        evs[name] = evaluate_samples([out], spec)
    tuned, paper = evs["tuned"], evs["paper"]
    assert tuned.inside == 1 and tuned.constraints["inside"] <= 0  # inside its bounds ...
    assert tuned.stats["command_change_rms_max"] > 30.0            # ... but chattering
    assert tuned.constraints["command_change_rms"] > 0 and not tuned.feasible
    assert tuned.verdicts == [[True, False]]
    assert paper.feasible and paper.stats["command_change_rms_max"] < 5.0


def test_constraint_limits_named_errors():
    for cons, match in (({"du_rms": 1e4}, "du_rms was replaced by constraints.command_change"),
                        ({"command_change_rms": 0.0}, "command_change_rms must be positive"),
                        ({"command_change_rms": float("inf")}, "positive and finite"),
                        ({"command_change_rms": [1.0, -2.0, 1.0]},
                         r"command_change_rms\[1\] must be positive"),
                        ({"saturation_after_startup": 1.5}, "in \\[0, 1\\)"),
                        ({"command_change_rms": [1.0, 2.0]}, "one limit or 3"),
                        ({"command_change_max": -5.0}, "command_change_max must be positive"),
                        ({"command_change_max": [1.0, 2.0]}, "one limit or 3")):
        with pytest.raises(TuneError, match=match):
            spec = parse_tuning(tuning({"controller.K20": [5.0, 50.0]}, constraints=cons))
            spec.limits()
    with pytest.raises(TuneError, match="objective.effort: 'du_rms' was replaced"):
        parse_tuning(tuning({"controller.K20": [5.0, 50.0]},
                            objective={"metric": "rms", "effort": "du_rms"}))
    spec = parse_tuning(tuning({"controller.K20": [5.0, 50.0]},
                               constraints={"command_change_rms": False,
                                            "saturation_after_startup": False}))
    assert spec.constraints.active(spec.limits()) == ["inside"]


def test_pareto_mode_front_and_plot(client, tmp_path):
    d = {**BC, "tune": {**BC["tune"], "trials": 4, "batch": 4, "startup": 4},
         "objective": {"metric": "rms", "effort": "peak_u"}}
    res = run_tuning(parse_tuning(d), tmp_path / "p", client=client)
    feas = [r for r in res.trials if r["evaluation"]["feasible"]]
    assert res.front and all(r in feas for r in res.front)
    for r in feas:  # no feasible trial dominates a front member
        for f in res.front:
            a, b = r["evaluation"]["values"], f["evaluation"]["values"]
            assert not (a[0] <= b[0] and a[1] <= b[1] and a != b)
    assert all(len(r["evaluation"]["values"]) == 2 for r in res.trials)
    assert (tmp_path / "p" / "pareto.png").is_file() and (tmp_path / "p" / "pareto.pdf").is_file()
    assert "Pareto front" in (tmp_path / "p" / "report.md").read_text()


def _brute_front(vals, directions):
    """The non-dominated rows of ``vals`` by direct comparison of every pair (numpy)."""
    a = np.asarray(vals, dtype=float) * np.where(np.array(directions) == "maximize", -1, 1)
    keep = []
    for i in range(len(a)):
        dom = np.all(a <= a[i], axis=1) & np.any(a < a[i], axis=1)
        if not dom.any():
            keep.append(i)
    return keep


def test_pareto_front_mixed_directions_against_brute_force():
    rng = np.random.default_rng(0)
    # a small grid (ties included): P in {0, .5, 1} maximised, two minimised objectives
    vals = np.c_[rng.choice([0.0, 0.5, 1.0], 60), rng.integers(0, 5, 60), rng.integers(0, 4, 60)]
    dirs = ["maximize", "minimize", "minimize"]
    trials = [{"number": i, "evaluation": {"values": list(v)}} for i, v in enumerate(vals)]
    front = pareto_front(trials, dirs)
    assert sorted(r["number"] for r in front) == _brute_front(vals, dirs)
    assert front[0]["evaluation"]["values"][0] == vals[:, 0].max()  # best P first
    # a known front: on the line P = x / 4, y = x (more P costs more y), 3 dominated points
    line = [[x / 4, x, 0] for x in range(5)] + [[0.0, 2, 0], [0.5, 3, 1], [0.25, 4, 0]]
    f = pareto_front([{"number": i, "evaluation": {"values": v}} for i, v in enumerate(line)],
                     dirs)
    assert sorted(r["number"] for r in f) == [0, 1, 2, 3, 4]


def test_objectives_list_scores_probabilities_and_parameters():
    spec = parse_tuning(tuning({"controller.K20": [5.0, 50.0], "controller.K21": [10.0, 90.0]},
                               objective={"objectives": ["p_inside", "command_change_rms",
                                                         "controller.K20"]}))
    assert spec.pareto and spec.objective.directions == ("maximize", "minimize", "minimize")
    assert spec.active_constraints() == []  # the probability replaces inside and the limits

    def ok(du, vt=0.0):
        return {"status": "ok", "metrics": {"rms": [0.1] * 3, "violation_time": [vt, 0, 0],
                                            "max_error_over_bound": [0.5 + vt, 0.1, 0.1],
                                            "command_change_rms": [du, 1.0, 0.0],
                                            "saturation_after_startup": [0.0] * 3}}

    ev = evaluate_samples([ok(5.0), ok(30.0), ok(2.0, vt=0.1)], spec, {"controller.K20": 7.5})
    assert ev.values == [pytest.approx(2 / 3), 30.0, 7.5] and ev.feasible
    assert ev.verdicts == [[True, True], [True, False], [False, False]]
    # the base design's value of a tuned key: the base scenario's (the paper's K20 = 15)
    assert evaluate_samples([ok(1.0)], spec).values[2] == 15.0
    bad = [({"objectives": ["p_inside"]}, "two objectives or more"),
           ({"objectives": ["p_inside", "comand_change_rms"]}, "did you mean"),
           ({"objectives": ["p_inside", "controller.K10"]}, "not a tuned parameter"),
           ({"objectives": ["p_inside", "rms"], "metric": "rms"}, "exclude each other"),
           ({"objectives": ["rms", "rms"]}, "listed twice")]
    for obj, match in bad:
        with pytest.raises(TuneError, match=match):
            parse_tuning(tuning({"controller.K20": [5.0, 50.0]}, objective=obj))
    with pytest.raises(TuneError, match="tune.screen"):
        parse_tuning(tuning({"controller.K20": [5.0, 50.0]}, tune={"screen": 1},
                            objective={"objectives": ["p_inside", "rms"]}))
    with pytest.raises(TuneError, match="nsga2"):
        parse_tuning(tuning({"controller.K20": [5.0, 50.0]}, tune={"sampler": "nsga2"}))
    with pytest.raises(TuneError, match="cmaes"):
        parse_tuning(tuning({"controller.K20": [5.0, 50.0]}, tune={"sampler": "cmaes"},
                            objective={"objectives": ["p_inside", "rms"]}))


@pytest.mark.parametrize("sampler", ["tpe", "nsga2"])
def test_pareto_probability_against_gain_matches_direct_runs(client, tmp_path, sampler):
    """P(inside) (maximised) against BC's K1 (minimised): every trial's P equals the
    fraction of direct run_point runs inside, and the front is the brute-force front of
    those oracle values."""
    d = {**BC, "tune": {**BC["tune"], "trials": 6, "batch": 3, "startup": 3,
                        "sampler": sampler},
         "objective": {"objectives": ["p_inside", "controller.K1"]}}
    spec = parse_tuning(d)
    res = run_tuning(spec, tmp_path / sampler, client=client)
    oracle = []
    for r in res.trials:
        outs = [run_point(point_doc(spec.study, {**p.params, **r["params"]}),
                          metrics=("violation_time",)) for p in _points(spec)]
        p_in = sum(max(o["metrics"]["violation_time"]) == 0.0 for o in outs) / len(outs)
        assert r["evaluation"]["values"] == [p_in, r["params"]["controller.K1"]]
        oracle.append([p_in, r["params"]["controller.K1"]])
    assert len({v[0] for v in oracle}) > 1, "the trials should span two verdicts"
    want = {res.trials[i]["number"] for i in _brute_front(oracle, ["maximize", "minimize"])}
    assert {r["number"] for r in res.front} == want
    text = (tmp_path / sampler / "report.md").read_text()
    assert "## Pareto front" in text and "P(inside)" in text and "constraints: none" in text
    assert (tmp_path / sampler / "pareto.png").is_file()
