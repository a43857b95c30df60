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
