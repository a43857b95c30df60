"""The stepping controller API against the compiled sampled simulator (same kernels)."""

import numpy as np
import pytest

from ftoc import SimConfig, simulate
from ftoc.paper import paper_scenario
from ftoc.stepping import SteppingController

TS = 5e-4


def _plant_accel(arm, q, qd, u, t):
    """Section IV plant in numpy: friction, 100 N from 15 s (not reached), 80 % efficiency."""
    M, C, G = arm.dynamics(q, qd)
    tau = 0.8 * u - 5.0 * qd - 5.0 * np.tanh(qd / 50.0)
    return np.linalg.solve(M, tau - C @ qd - G)


@pytest.mark.parametrize("name", ["BC", "FBCST", "Proposed"])
def test_stepping_loop_reproduces_sampled_simulation(name):
    T = 0.5
    sc = paper_scenario(name, sim=SimConfig(duration=T, dt=1e-4, timing="sampled",
                                            sample_period=TS, log_every=5))
    ref = simulate(sc)
    ctrl = SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel,
                              sample_period=TS, saturation=2000.0)
    q = np.array(sc.q0, dtype=float)
    qd = np.zeros(3)
    ctrl.reset(q)
    arm = sc.plant.robot
    dt = 1e-4
    qs = [q.copy()]
    for k in range(int(round(T / TS))):
        t = k * TS
        u = ctrl.step(t, q, qd).copy()
        def f(x, tt, u=u):
            return np.concatenate([x[3:], _plant_accel(arm, x[:3], x[3:], u, tt)])

        for j in range(5):  # RK4 substeps with u held, as the simulator does
            x = np.concatenate([q, qd])
            tt = t + j * dt
            k1 = f(x, tt)
            k2 = f(x + dt / 2 * k1, tt + dt / 2)
            k3 = f(x + dt / 2 * k2, tt + dt / 2)
            k4 = f(x + dt * k3, tt + dt)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            q, qd = x[:3], x[3:]
        qs.append(q.copy())
    np.testing.assert_allclose(np.array(qs), ref.signals["q"], rtol=0, atol=1e-9)


def test_stepping_errors():
    sc = paper_scenario("FBCST")
    ctrl = SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel, 1e-3)
    with pytest.raises(RuntimeError, match="reset"):
        ctrl.step(0.0, np.zeros(3), np.zeros(3))
    ctrl.reset(np.array(sc.q0))
    with pytest.raises(ValueError, match="qd_measured"):
        ctrl.step(0.0, np.array(sc.q0))
    with pytest.raises(ValueError, match="q_measured"):
        ctrl.step(0.0, np.zeros(2), np.zeros(3))
    ctrl.step(0.0, np.array(sc.q0), np.zeros(3))
    with pytest.raises(ValueError, match="increase"):
        ctrl.step(0.0, np.array(sc.q0), np.zeros(3))
    with pytest.raises(ValueError, match="sample_period"):
        SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel, 0.0)


# --- what step() hands out: a new array, or the caller's out -------------------------------
def _logged_at_every_sample(name, samples=100):
    """A sampled run with noise, logged at every sample (log_every = Ts / dt): the oracle."""
    sub = 5
    sc = paper_scenario(name, noise=True, sim=SimConfig(duration=samples * sub * 1e-4,
                                                        dt=1e-4, timing="sampled",
                                                        sample_period=sub * 1e-4,
                                                        log_every=sub,
                                                        rms_window=(0.0, None)))
    res = simulate(sc)
    return sc, res.signals["t"], res.signals


def _stepper(sc, y0):
    ctrl = SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel,
                              sample_period=sc.sim.sample_period,
                              saturation=sc.plant.saturation)
    ctrl.reset(y0)  # the loop's NESO starts at the first measurement, as reset does
    return ctrl


@pytest.mark.parametrize("name", ["FBCST", "Proposed"])
def test_commands_collected_without_copying_are_the_simulators(name):
    """The issue's loop, as a new user writes it: each entry must be its own sample's command
    (it was the last one for all), equal bit for bit to the simulator's logged sat(u) at
    that sample when the stepper is fed the measurements the simulator logged there."""
    sc, t, sig = _logged_at_every_sample(name)
    y, qd = sig["y"], sig["qd"]
    assert len(t) == 101 and np.allclose(np.diff(t), sc.sim.sample_period)
    ctrl = _stepper(sc, y[0])
    uc = [ctrl.step(t[k], y[k], qd[k]) for k in range(100)]
    assert len({id(u) for u in uc}) == 100  # a new array per call
    np.testing.assert_array_equal(np.array(uc), sig["u_sat"][:100])
    assert np.ptp(np.array(uc), axis=0).min() > 1.0  # the commands differ: the test can fail
    # the live views hold the last sample's values, and refuse writes
    np.testing.assert_array_equal(ctrl.u, uc[-1])
    np.testing.assert_array_equal(ctrl.u_cmd, sig["u_cmd"][99])
    np.testing.assert_array_equal(ctrl.y, y[99])
    for view in (ctrl.u, ctrl.u_cmd, ctrl.y, ctrl.z, ctrl.alpha1, ctrl.guard_flags):
        assert not view.flags.writeable


def test_out_returns_the_callers_array_filled_in():
    sc, t, sig = _logged_at_every_sample("Proposed", samples=20)
    ctrl, by_copy = _stepper(sc, sig["y"][0]), _stepper(sc, sig["y"][0])
    log = np.full((20, 3), np.nan)  # an allocation-free loop writes into the rows of a log
    ys = np.array(sig["y"])  # (and the measurement buffer it refills is not kept)
    buf = np.empty(3)
    for k in range(20):
        buf[:] = ys[k]
        row = log[k]
        got = ctrl.step(t[k], buf, out=row)
        assert got is row
        ref = by_copy.step(t[k], ys[k])
        np.testing.assert_array_equal(log[k], ref)
    np.testing.assert_array_equal(log, sig["u_sat"][:20])
    np.testing.assert_array_equal(ctrl.y, ys[19])
    # the same array object comes back
    out = np.empty(3)
    assert ctrl.step(t[20], ys[20], out=out) is out


def test_bad_out_is_refused_by_name_before_the_state_moves():
    sc = paper_scenario("FBCST")
    ctrl = SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel, 1e-3)
    q0, qd = np.array(sc.q0), np.zeros(3)
    ctrl.reset(q0)
    good = np.empty(3)
    ctrl.step(0.0, q0, qd, out=good)  # one accepted (and remembered): others still checked
    xh, log = ctrl.xhat.copy(), np.zeros((3, 4))
    ro = np.zeros(3)
    ro.flags.writeable = False
    for bad, err, what in [(np.zeros(2), ValueError, "shape"),
                           (np.zeros((1, 3)), ValueError, "shape"),
                           (np.zeros(3, dtype=np.float32), TypeError, "dtype float64"),
                           (np.zeros(3, dtype=int), TypeError, "dtype float64"),
                           (np.zeros(6)[::2], ValueError, "contiguous"),
                           (log[:, 0], ValueError, "contiguous"),
                           (ro, ValueError, "writeable"),
                           ([0.0, 0.0, 0.0], TypeError, "numpy array")]:
        with pytest.raises(err, match=f"out must .*{what}"):
            ctrl.step(1e-3, q0, qd, out=bad)
    assert ctrl.steps == 1 and np.array_equal(ctrl.xhat, xh)
    # a float64 dtype object that is not numpy's own (an unpickled array) is accepted
    import pickle
    odd = pickle.loads(pickle.dumps(np.zeros(3)))
    assert ctrl.step(1e-3, q0, qd, out=odd) is odd and np.all(odd == ctrl.u)
    assert ctrl.step(2e-3, q0, qd, out=good) is good and np.all(good == ctrl.u)


def test_no_saturation_is_none_or_inf():
    """``saturation=None`` is no limit, as ``math.inf`` is; a scenario's plant names inf."""
    import math

    from ftoc import Plant
    sc = paper_scenario("FBCST")
    q0, qd = np.array(sc.q0) + 0.3, np.zeros(3)  # far from the reference: a large command
    us = []
    for sat in (None, math.inf, [math.inf] * 3, 1.0):
        ctrl = SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel, 1e-3,
                                  saturation=sat)
        ctrl.reset(q0)
        us.append(ctrl.step(0.0, q0, qd))
    assert np.max(np.abs(us[0])) > 10.0
    np.testing.assert_array_equal(us[0], us[1])
    np.testing.assert_array_equal(us[0], us[2])
    np.testing.assert_array_equal(us[3], np.clip(us[0], -1.0, 1.0))  # a limit does limit
    with pytest.raises(ValueError, match=r"saturation must be > 0"):
        SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel, 1e-3,
                           saturation=0.0)
    plant = Plant(sc.plant.robot, saturation=None)
    with pytest.raises(ValueError, match=r"saturation must be a number .*math\.inf.*got None"):
        plant.compile()


def test_measurements_are_copied_in_or_refused_by_name():
    """Any (n,) float64 array (strided, read-only, big-endian converted) or a list is what
    the law sees; other shapes and non-numbers are refused by name, leaving ``y`` as it was."""
    sc = paper_scenario("FBCST")
    q0 = np.array(sc.q0)
    kw = dict(sample_period=1e-3, saturation=2000.0)
    ref = SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel, **kw)
    ctrl = SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel, **kw)
    ref.reset(q0)
    ctrl.reset(q0)
    ro = q0 + 0.01
    ro.flags.writeable = False
    qd = np.array([0.1, -0.2, 0.3])
    inputs = [(np.repeat(q0 + 0.02, 2)[::2], qd[::-1].copy()[::-1]),
              (ro, list(qd)), ((q0 + 0.03).astype(">f8"), qd.astype(np.float32)),
              (tuple(q0 + 0.04), np.broadcast_to(0.5, 3))]
    for k, (q, v) in enumerate(inputs):
        got = ctrl.step(k * 1e-3, q, v)
        want = ref.step(k * 1e-3, np.array(q, dtype=float), np.array(v, dtype=float))
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(ctrl.y, np.asarray(q, dtype=float))
    y_last = ctrl.y.copy()
    t = len(inputs) * 1e-3
    for bad, what in [(np.zeros(2), r"q_measured must have shape \(3,\), got \(2,\)"),
                      (np.zeros((1, 3)), r"q_measured must have shape"),
                      (1.0, r"q_measured must have shape \(3,\), got \(\)"),
                      (["a", "b", "c"], r"q_measured must be 3 numbers")]:
        with pytest.raises(ValueError, match=what):
            ctrl.step(t, bad, qd)
    with pytest.raises(ValueError, match=r"qd_measured must have shape"):
        ctrl.step(t, q0 + 1.0, np.zeros(4))
    assert ctrl.steps == len(inputs)
    np.testing.assert_array_equal(ctrl.y, y_last)
