"""MuJoCo as the plant of URDF robots: the Panda and the UR5 agree with ftoc's own plant.

For FBCST and the proposed controller sampled at 0.1 ms, the two engines must give the same
constraint verdict on every joint and RMS errors within 5 % per joint.  The default variant
runs 3 s with the end-effector force switched on at 1.5 s; ``-m slow`` runs the 30 s
scenario with its force at 15 s.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("pinocchio")

from ftoc import SimConfig, simulate  # noqa: E402
from ftoc.scenario import controller_for, load_scenario, scenario_from_dict  # noqa: E402

PANDA = Path(__file__).resolve().parents[1] / "scenarios" / "panda.toml"
UR5_POSE = [0.0, -1.2, 1.0, -0.5, 0.3, 0.0]


def _panda():
    return load_scenario(PANDA)


def _ur5():
    """The Panda scenario's plant and bounds on the UR5 (example-robot-data), 6 joints."""
    d = _panda().to_dict()
    robot = {"type": "urdf", "example_robot_data": "ur_description/urdf/ur5_robot.urdf",
             "ee_frame": "tool0"}
    d["robot"] = robot
    d["plant"]["robot"] = {**robot, "payload": 0.5}
    for key in ("b", "c", "psi"):
        v = d["plant"]["friction"][key]
        d["plant"]["friction"][key] = v if not isinstance(v, list) else v[:6]
    for key in ("factor",):
        v = d["plant"]["fault"][key]
        d["plant"]["fault"][key] = v if not isinstance(v, list) else v[:6]
    sat = d["plant"]["saturation"]
    d["plant"]["saturation"] = [150.0, 150.0, 150.0, 28.0, 28.0, 28.0] if isinstance(sat, list) \
        else sat
    d["reference"] = {"type": "sines", "offset": UR5_POSE,
                      "amplitude": [[0.2]] * 6, "frequency_hz": [[0.25]] * 6,
                      "phase": [[0.0], [0.5], [1.0], [1.5], [2.0], [2.5]]}
    d["initial"] = {"q0": [q + (0.1 if i % 2 == 0 else -0.1) for i, q in enumerate(UR5_POSE)]}
    ctrl = controller_for("proposed", None, n=6).to_dict()
    d["controller"] = {**ctrl, **{k: d["controller"][k] for k in ("K10", "K11")
                                  if not isinstance(d["controller"][k], list)}}
    return scenario_from_dict(d)


def _variant(sc, duration, force_at, controller):
    f = sc.plant.force
    force = dataclasses.replace(f, times=(force_at,) + tuple(f.times[1:]))
    sim = SimConfig(duration=duration, dt=1e-4, timing="sampled", sample_period=1e-4,
                    log_every=10)
    ctrl = controller_for(controller, sc.controller, n=sc.robot.n)
    return sc.with_(plant=dataclasses.replace(sc.plant, force=force), sim=sim,
                    controller=ctrl)


def _agree(sc):
    a = simulate(sc, raise_on_failure=False)
    b = simulate(sc.with_(plant=dataclasses.replace(sc.plant, engine="mujoco")),
                 raise_on_failure=False)
    assert a.ok and b.ok, (a.metrics["status"], b.metrics["status"])
    assert b.metrics["engine"] == "mujoco"
    va = (np.array(a.metrics["violation_time"]) > 0).tolist()
    vb = (np.array(b.metrics["violation_time"]) > 0).tolist()
    assert va == vb
    np.testing.assert_allclose(b.metrics["rms"], a.metrics["rms"], rtol=0.05)
    return a, b


ROBOTS = {"panda": _panda, "ur5": _ur5}


@pytest.mark.parametrize("controller", ["fbcst", "proposed"])
@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_mujoco_agrees_with_ftoc_on_urdf_robots(robot, controller):
    sc = _variant(ROBOTS[robot](), 3.0, 1.5, controller)
    a, b = _agree(sc)
    # the force really acts: the runs differ from a force-free one
    quiet = sc.with_(plant=dataclasses.replace(sc.plant, force=dataclasses.replace(
        sc.plant.force, values=tuple((0.0, 0.0, 0.0) for _ in sc.plant.force.values))))
    q = simulate(quiet)
    assert not np.allclose(q.metrics["rms"], a.metrics["rms"], rtol=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["fbcst", "proposed"])
@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_mujoco_agrees_with_ftoc_on_urdf_robots_30s(robot, controller):
    sc = ROBOTS[robot]()
    _agree(_variant(sc, 30.0, sc.plant.force.times[0], controller))
