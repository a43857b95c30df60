"""Implementability metrics and envelope records (docs/metrics.md).

Oracles:

* numpy on the same run logged at every step (``log_every = 1``): each metric of
  ``metrics.json``, computed by the engine at every step, is recomputed from the logged
  rows with the formulas of docs/metrics.md (windows found from the logged times, not from
  the engine's step indices);
* a synthetic command (±A at every sample) through the compiled accumulator and the
  metrics' formulas: a change of 2A per sample (RMS and largest), every change a reversal;
  a spike before the start-up is left out of the largest change, one after it is not;
* the run logged at every step for the envelopes of a decimated run: min and max over the
  steps of each logged interval, bit for bit;
* the MuJoCo engine's vectorised statistics against the same numpy formulas.
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import replace

import numpy as np
import pytest

from ftoc import SimConfig, simulate
from ftoc.engines.stage import command_change
from ftoc.errors import ScenarioError
from ftoc.paper import paper_scenario
from ftoc.record import (
    ENVELOPE_OF,
    ENVELOPES,
    IMPLEMENTABILITY,
    implementability_metrics,
    new_stats,
    stats_layout,
)
from ftoc.scenario import scenario_from_dict

N = 3
DT = 1e-4
#: low enough that the proposed controller saturates after the start-up on every joint
UMAX = np.array([20.0, 40.0, 40.0])


def _scenario(timing="sampled", sub=2, log_every=1, engine="ftoc", **sim):
    kw = dict(duration=0.3, dt=DT, timing=timing, log_every=log_every,
              metrics_window=(0.05, 0.25), startup=0.1)
    if timing == "sampled":
        kw["sample_period"] = sub * DT
    kw.update(sim)
    sc = paper_scenario("Proposed", noise=True, sim=SimConfig(**kw))
    return sc.with_(plant=replace(sc.plant, saturation=tuple(UMAX), engine=engine))


def numpy_metrics(res, sub: int) -> dict:
    """docs/metrics.md's formulas on the rows of a run logged at every step."""
    s = res.signals
    sim = res.scenario["sim"]
    t = s["t"]
    eps = 1e-9 * DT
    t0, t1 = sim["metrics_window"]
    ts = sim["startup"]
    met = (t >= t0 - eps) & (t <= t1 + eps)
    late = met & (t >= ts - eps)
    u, tau, qd = s["u_sat"], s["tau"], s["qd"]
    us, tsamp = u[::sub], t[::sub]  # the command applied at each controller sample
    du = np.diff(us, axis=0)
    din = (tsamp[1:] >= t0 - eps) & (tsamp[1:] <= t1 + eps)
    rev = (du[1:] * du[:-1] < 0)[din[1:]]
    dlate = din & (tsamp[1:] >= ts - eps)
    return {
        "command_change_rms": np.sqrt(np.mean(du[din] ** 2, axis=0)),
        "command_change_max": np.max(np.abs(du[dlate]), axis=0),
        "command_variation_rate": np.sum(np.abs(du[din]), axis=0) / (t1 - t0),
        "command_reversal_fraction": np.mean(rev, axis=0),
        "command_rms": np.sqrt(np.mean(u[met] ** 2, axis=0)),
        "torque_rms": np.sqrt(np.mean(tau[met] ** 2, axis=0)),
        "mechanical_work": DT * np.sum(np.abs(tau[met] * qd[met]), axis=0),
        "saturation_after_startup": np.mean(np.abs(s["u_cmd"][late]) > UMAX, axis=0),
    }


@pytest.fixture(scope="module")
def sampled_runs():
    """The sampled run (Ts = 2 dt) logged at every step, and the same run logged every 7."""
    return simulate(_scenario()), simulate(_scenario(log_every=7))


def _check_against_numpy(res, sub):
    ref = numpy_metrics(res, sub)
    assert set(ref) == set(IMPLEMENTABILITY)
    for key, want in ref.items():
        got = np.array(res.metrics[key])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=0, err_msg=key)
    return ref


def test_metrics_agree_with_numpy_on_every_sample(sampled_runs):
    res = sampled_runs[0]
    ref = _check_against_numpy(res, sub=2)
    # the run exercises every metric: a moving command, reversals, saturation after start-up
    for key in IMPLEMENTABILITY:
        assert np.all(ref[key] > 0), (key, ref[key])
    assert np.all(ref["saturation_after_startup"] < 1)
    assert res.metrics["metrics_window"] == [0.05, 0.25]
    assert res.metrics["startup"] == 0.1


def test_metrics_agree_with_numpy_in_continuous_timing():
    """Continuous timing: the command's change per integration step."""
    _check_against_numpy(simulate(_scenario(timing="continuous", duration=0.2,
                                            metrics_window=(0.02, 0.18), startup=0.05)), sub=1)


def test_metrics_agree_with_numpy_with_an_error_controlled_integrator():
    """Dormand-Prince, sampled: the changes at the samples among its own step starts."""
    res = simulate(_scenario(integrator="dopri5"))
    ref = numpy_metrics(res, sub=2)
    for key in ("command_change_rms", "command_change_max", "command_reversal_fraction",
                "command_variation_rate"):
        np.testing.assert_allclose(res.metrics[key], ref[key], rtol=1e-12, atol=0,
                                   err_msg=key)


def test_metrics_do_not_depend_on_the_logging(sampled_runs):
    """The engine computes them at every step: a decimated run has the same metrics."""
    full, dec = sampled_runs
    for key in IMPLEMENTABILITY:
        assert full.metrics[key] == dec.metrics[key], key


def test_envelope_of_a_decimated_run_is_the_min_max_of_every_step(sampled_runs):
    full, dec = sampled_runs
    L = 7
    sf, sd = full.signals, dec.signals
    assert np.array_equal(sd["t"], sf["t"][::L])
    for name in ENVELOPES:
        base = sf[ENVELOPE_OF[name]]
        red = np.minimum if name.endswith("_min") else np.maximum
        want = np.array([red.reduce(base[max(r * L - L + 1, 0):r * L + 1], axis=0)
                         for r in range(len(sd["t"]))])
        assert np.array_equal(sd[name], want), name
        # at every step, the envelope is the sample itself
        assert np.array_equal(sf[name], base), name
    # the interval holds its own sample: the sample lies inside its envelope
    assert np.all(sd["u_cmd_min"] <= sd["u_cmd"]) and np.all(sd["u_cmd"] <= sd["u_cmd_max"])


def test_alternating_command_changes_2A_per_sample_and_always_reverses():
    """±A at every sample, through the compiled accumulator and the metrics' formulas."""
    A = 7.5
    Fake = namedtuple("Fake", "q usat cprev")
    d = Fake(q=np.zeros(N), usat=np.zeros(N), cprev=np.zeros((2, N)))
    stats = new_stats(N)
    samples = 1001
    for j in range(samples):
        d.usat[:] = A if j % 2 == 0 else -A
        d.usat[2] = 0.25 * j  # a ramp on joint 3: changes of 0.25, never a reversal
        command_change(True, True, d, stats)
    m = implementability_metrics(stats, N, 1e-3, (0.0, 1.0), 0.0, 1.0)
    assert m["command_change_rms"][:2] == [2 * A, 2 * A]
    assert m["command_change_max"] == [2 * A, 2 * A, 0.25]
    assert m["command_reversal_fraction"][:2] == [1.0, 1.0]
    assert m["command_variation_rate"][:2] == [2 * A * (samples - 1)] * 2
    assert m["command_change_rms"][2] == 0.25 and m["command_reversal_fraction"][2] == 0.0
    assert m["command_samples"] == samples


def test_largest_change_counts_only_the_samples_after_the_start_up():
    """A spike of 100 before the start-up is left out, one of 30 after it is the largest
    change; a run with no change after the start-up has none (NaN)."""
    Fake = namedtuple("Fake", "q usat cprev")
    d = Fake(q=np.zeros(N), usat=np.zeros(N), cprev=np.zeros((2, N)))
    stats = new_stats(N)
    cmd = [0.0, 1.0, 101.0, 2.0, 3.0, 4.0, 34.0, 5.0]  # spikes at samples 2 and 6
    for j, u in enumerate(cmd):
        d.usat[:] = u
        command_change(True, j >= 4, d, stats)  # the start-up ends at sample 4
    m = implementability_metrics(stats, N, 1e-3, (0.0, 1.0), 0.5, 1.0)
    assert m["command_change_max"] == [30.0] * N  # |34 - 4|, not |101 - 1| = 100
    assert m["command_change_rms"][0] == pytest.approx(
        math.sqrt(np.mean(np.diff(cmd) ** 2)), rel=1e-15)
    early = new_stats(N)
    for u in cmd:
        d.usat[:] = u
        command_change(True, False, d, early)
    m = implementability_metrics(early, N, 1e-3, (0.0, 1.0), 0.5, 1.0)
    assert all(math.isnan(x) for x in m["command_change_max"])


def test_mujoco_statistics_agree_with_numpy():
    """The MuJoCo engine's vectorised statistics, on a short sampled run."""
    pytest.importorskip("mujoco")
    res = simulate(_scenario(engine="mujoco", duration=0.2, metrics_window=(0.05, 0.15)))
    _check_against_numpy(res, sub=2)
    dec = simulate(_scenario(engine="mujoco", duration=0.2, metrics_window=(0.05, 0.15),
                             log_every=5))
    for name in ENVELOPES:
        base = res.signals[ENVELOPE_OF[name]]
        red = np.minimum if name.endswith("_min") else np.maximum
        want = np.array([red.reduce(base[max(r * 5 - 4, 0):r * 5 + 1], axis=0)
                         for r in range(len(dec.signals["t"]))])
        np.testing.assert_array_equal(dec.signals[name], want, err_msg=name)


def test_no_sample_in_the_window_gives_nan():
    stats = new_stats(N)
    m = implementability_metrics(stats, N, DT, (0.1, 0.2), 0.1, 0.05)
    assert all(math.isnan(x) for key in IMPLEMENTABILITY for x in m[key])
    assert m["metrics_window"] is None
    assert stats_layout(N)["sum_du2"].stop - stats_layout(N)["sum_du2"].start == N


# --- bad input -----------------------------------------------------------------------------
@pytest.mark.parametrize(("sim", "key"), [
    ({"metrics_window": (0.5, 2.0)}, "sim.metrics_window"),
    ({"metrics_window": (-0.1, 0.5)}, "sim.metrics_window"),
    ({"metrics_window": (0.5, 0.2)}, "sim.metrics_window"),
    ({"metrics_window": (0.0, math.nan)}, "sim.metrics_window"),
    ({"startup": -1.0}, "sim.startup"),
    ({"startup": math.inf}, "sim.startup"),
    ({"startup": math.nan}, "sim.startup"),
    ({"startup": 1.0}, "sim.startup"),  # nothing of the window is left after it
    ({"startup": 0.6, "metrics_window": (0.1, 0.5)}, "sim.startup"),
])
def test_windows_outside_the_run_are_named_errors(sim, key, forbid_run):
    sc = paper_scenario("BC", sim=SimConfig(duration=1.0, **sim))
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")) as info:
        simulate(sc)
    assert info.value.key == key


def test_scenario_file_keys_are_read_and_checked():
    doc = paper_scenario("BC").to_dict()
    doc["sim"].update(duration=1.0, metrics_window=[0.2, "end"], startup=0.4)
    sc = scenario_from_dict(doc)
    assert sc.sim.metrics_window == (0.2, None) and sc.sim.startup == 0.4
    assert sc.sim.metrics_window_s() == (0.2, 1.0)
    doc["sim"]["metrics_window"] = [0.2, 3.0]
    with pytest.raises(ScenarioError, match=r"sim\.metrics_window .*not inside the run"):
        scenario_from_dict(doc)
    doc["sim"]["metrics_window"] = None
    doc["sim"]["startup"] = "soon"
    with pytest.raises(ValueError, match=r"sim\.startup must be a number"):
        scenario_from_dict(doc)


def test_default_startup_fits_short_runs():
    """The default start-up (0.5 s) gives way to the window's start in a shorter run."""
    assert SimConfig(duration=1.0).startup_s() == 0.5
    assert SimConfig(duration=0.3).startup_s() == 0.1


def _verdicts_by_hand(m, ccr, sas):
    """Per joint: no time outside, change per sample <= ccr_j, saturated after start-up
    <= sas (numpy on metrics.json's numbers)."""
    return list((np.array(m["violation_time"]) == 0)
                & (np.array(m["command_change_rms"]) <= np.asarray(ccr))
                & (np.array(m["saturation_after_startup"]) <= sas))


def test_scenario_implementable_limits_give_the_verdict_per_joint(sampled_runs):
    from ftoc.cli.common import format_metrics
    from ftoc.implementable import Limits

    res = sampled_runs[0]
    m = res.metrics
    # the default limits: 1 % of each joint's saturation per sample, no saturation after
    # the start-up (this run saturates after it on every joint)
    assert m["implementable_limits"]["command_change_rms"] == pytest.approx(0.01 * UMAX)
    assert m["implementable"] == _verdicts_by_hand(m, 0.01 * UMAX, 0.0) == [False] * N
    assert res.scenario["implementable"] == {"command_change_rms": "default",
                                             "saturation_after_startup": "default"}
    # the scenario's own [implementable], through the file form (serialised in the run)
    doc = res.scenario
    doc["implementable"] = {"command_change_rms": [1e3, 1e3, 1e-6],
                            "saturation_after_startup": 0.9}
    sc = scenario_from_dict(doc)
    assert sc.implementable == Limits((1e3, 1e3, 1e-6), 0.9)
    again = simulate(sc)
    want = _verdicts_by_hand(again.metrics, [1e3, 1e3, 1e-6], 0.9)
    assert again.metrics["implementable"] == want and want[2] is np.False_
    assert any(want), "the loose limits should pass a joint inside its bounds"
    assert again.scenario["implementable"] == doc["implementable"]
    text = format_metrics(again.metrics, again.scenario)
    row = next(line for line in text.splitlines() if line.startswith("implementable "))
    assert row.split()[1:] == ["yes" if v else "no" for v in want]
    assert "change per sample <= 1000/1000/1.000e-06 N.m" in text
    # a study's or a tuning's limits override the scenario's key by key
    r = Limits(command_change_rms=5.0).resolve(doc)
    assert r.command_change_rms == (5.0,) * N and r.saturation_after_startup == 0.9
    assert Limits().resolve(doc).command_change_rms == (1e3, 1e3, 1e-6)
    assert Limits(saturation_after_startup=None).resolve(doc).saturation_after_startup is None


def test_largest_change_limit_is_off_by_default_and_judges_each_joint(sampled_runs):
    """``command_change_max`` (off by default) in a scenario's [implementable]: the run's
    verdict per joint, by hand from metrics.json's numbers, and in ``ftoc show``."""
    from ftoc.cli.common import format_metrics
    from ftoc.implementable import Limits, joint_verdicts

    res = sampled_runs[0]
    m = res.metrics
    assert m["implementable_limits"]["command_change_max"] is None
    assert m["implementable_limits"]["how"]["command_change_max"] == "off"
    assert "command_change_max" not in res.scenario["implementable"]  # its file form
    doc = res.scenario
    big = m["command_change_max"]
    lim = [2 * big[0], 0.5 * big[1], 2 * big[2]]  # joint 2 over its limit
    doc["implementable"] = {"command_change_rms": 1e6, "saturation_after_startup": 0.99,
                            "command_change_max": lim}
    sc = scenario_from_dict(doc)
    assert sc.implementable == Limits(1e6, 0.99, tuple(lim))
    again = simulate(sc)
    am = again.metrics
    inside = [v == 0.0 for v in am["violation_time"]]
    want = [ins and x <= c for ins, x, c in zip(inside, am["command_change_max"], lim,
                                                         strict=True)]
    assert am["implementable"] == want and want[1] is False and any(want)
    assert am["implementable_limits"]["command_change_max"] == lim
    assert again.scenario["implementable"]["command_change_max"] == lim
    text = format_metrics(am, again.scenario)
    assert "largest change after start-up <= " in text
    assert "largest change (N.m)" in text
    # a study's or a tuning's limit overrides the scenario's; false turns it off
    r = Limits(command_change_max=1e9).resolve(doc)
    assert r.command_change_max == (1e9,) * N and joint_verdicts(am, r) == inside
    assert Limits(command_change_max=None).resolve(doc).command_change_max is None


@pytest.mark.parametrize("table, match", [
    ({"command_change_rms": 0.0}, r"implementable\.command_change_rms must be positive"),
    ({"command_change_rms": -1.0}, r"implementable\.command_change_rms must be positive"),
    ({"command_change_rms": math.inf}, r"implementable\.command_change_rms must be positive"),
    ({"command_change_rms": "big"}, r"implementable\.command_change_rms must be positive"),
    ({"command_change_rms": [1.0, 2.0]}, r"implementable\.command_change_rms: needs one "),
    ({"command_change_rms": [1.0, 0.0, 1.0]}, r"implementable\.command_change_rms\[1\]"),
    ({"command_change_max": 0.0}, r"implementable\.command_change_max must be positive"),
    ({"command_change_max": math.nan}, r"implementable\.command_change_max must be positive"),
    ({"command_change_max": [1.0, 2.0]}, r"implementable\.command_change_max: needs one "),
    ({"saturation_after_startup": 1.0}, r"implementable\.saturation_after_startup must be"),
    ({"saturation_after_startup": -0.1}, r"implementable\.saturation_after_startup must be"),
    ({"comand_change_rms": 1.0}, r"implementable\.comand_change_rms"),
])
def test_scenario_implementable_bad_values_are_named(table, match):
    doc = paper_scenario("BC").to_dict()
    doc["implementable"] = table
    with pytest.raises(ScenarioError, match=match):
        scenario_from_dict(doc)
