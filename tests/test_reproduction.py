"""Section IV claims on the reproduction's defaults, and behaviour near the bounds."""

import numpy as np
import pytest

from ftoc import SimConfig, simulate
from ftoc.paper import CONTROLLERS, FORCE_ONSET, paper_scenario, reproduction_scenario
from ftoc.reproduce import table1, violation_split


@pytest.fixture(scope="module")
def runs():
    return {name: simulate(reproduction_scenario(name)) for name in CONTROLLERS}


def test_fbcst_and_proposed_stay_strictly_inside(runs):
    for name in ("FBCST", "Proposed"):
        m = runs[name].metrics
        assert m["violation_time"] == [0.0, 0.0, 0.0], name
        assert max(m["max_error_over_bound"]) < 1.0, name
        assert m["guarded_evaluations"] == 0, name


def test_bc_leaves_bounds_on_joints_2_and_3_after_the_force(runs):
    before, after = violation_split(runs["BC"], FORCE_ONSET)
    assert np.all(before == 0.0)
    assert after[1] > 1.0 and after[2] > 1.0
    # in-loop count (every step) agrees with the logged-sample count
    np.testing.assert_allclose(runs["BC"].metrics["violation_time"], before + after, atol=0.01)


def test_ranking_proposed_below_fbcst_below_bc_on_every_joint(runs):
    bc, fb, pr = (np.array(runs[n].metrics["rms"]) for n in CONTROLLERS)
    assert np.all(pr < fb) and np.all(fb < bc)


def test_table1_rows(runs):
    rows = table1(runs)
    assert set(rows) == set(CONTROLLERS)
    for r in rows.values():
        np.testing.assert_allclose(np.array(r["rms_deg"]), np.degrees(r["rms_rad"]))
        np.testing.assert_allclose(np.array(r["ratio_rad"]) * np.array(r["paper"]),
                                   r["rms_rad"])


def test_noise_outside_bounds_is_guarded_counted_and_finite():
    # noise read in rad: sigma = 2.4e-3 rad, half the final bound; the measured error leaves
    # the bounds although the true error need not
    sc = paper_scenario("FBCST", noise=True, noise_unit="rad",
                        sim=SimConfig(duration=20.0, dt=1e-4, log_every=10))
    res = simulate(sc)
    m = res.metrics
    assert res.ok
    assert m["guarded_evaluations"] > 0
    assert sum(m["guarded_evaluations_per_joint"]) >= m["guarded_evaluations"]
    assert np.isfinite(m["first_guard_time"]) and m["first_guard_time"] > 5.0
    for key in ("u_cmd", "z", "alpha1", "q"):
        assert np.all(np.isfinite(res.signals[key])), key
    # the guard bounds the transformation: |z| <= 0.5 ln((1 - g) / g), Phi <= 1 / (g w)
    g = sc.controller.guard
    assert np.nanmax(np.abs(res.signals["z"])) <= 0.5 * np.log((1 - g) / g) + 1e-9
    assert np.max(np.abs(res.signals["u_sat"])) <= 2000.0
    assert max(m["peak_u"]) < 1e6
