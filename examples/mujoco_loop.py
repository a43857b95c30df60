"""A fixed-rate control loop with MuJoCo as the plant.

    python examples/mujoco_loop.py [--duration 5] [--controller Proposed] [--period 1e-4]

The controller (:class:`ftoc.stepping.SteppingController`) runs every ``--period`` seconds
on the measured joint positions (and velocities for BC and FBCST); its saturated torque is
held while MuJoCo takes ``period / dt`` RK4 steps of the Section IV arm
(:class:`ftoc.engines.mujoco.MujocoPlant`: friction, 80 % actuator efficiency, the 100 N
end-effector force from 15 s).  This is what :func:`ftoc.simulate` does with
``plant.engine = "mujoco"``, written out; at the end the RMS tracking error is printed
beside that function's.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
from mujoco import mj_step

from ftoc import SimConfig, simulate
from ftoc.engines.mujoco import MujocoPlant
from ftoc.paper import reproduction_scenario
from ftoc.stepping import SteppingController

FMT = {"float_kind": "{:.4e}".format}  # how the RMS errors are printed


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--controller", default="Proposed", choices=["BC", "FBCST", "Proposed"])
    ap.add_argument("--period", type=float, default=1e-4, help="controller period (s)")
    a = ap.parse_args(argv)
    dt = 1e-4
    sub = round(a.period / dt)
    sc = reproduction_scenario(a.controller, sim=SimConfig(
        timing="sampled", sample_period=sub * dt, dt=dt, duration=a.duration))

    arm = MujocoPlant(sc.plant, dt)  # the true arm (with its payload) in MuJoCo
    ctrl = SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel,
                              sample_period=sub * dt, saturation=sc.plant.saturation)
    noise = sc.plant.noise.table(3, a.duration)  # the measurement noise of the scenario
    hold = round(sc.plant.noise.hold / dt)
    q0 = np.array(sc.q0)
    arm.reset(q0)
    ctrl.reset(q0 + noise[0])

    nsteps = round(a.duration / dt)
    sq_err, count = np.zeros(3), 0
    u = np.zeros(3)  # the held torque: step() writes into it (out=), no allocation per call
    for k in range(nsteps + 1):
        t = k * dt
        if t >= 0.1:  # the RMS window, 0.1 s to the end
            e = arm.qpos - sc.reference.evaluate(t)[0, 0]
            sq_err += e * e
            count += 1
        if k == nsteps:
            break
        if k % sub == 0:  # a controller sample: measure, compute, hold
            y = arm.qpos + noise[k // hold]
            ctrl.step(t, y, arm.qvel, out=u)
        arm.set_force(arm.force_at(t))  # the plant's piecewise-constant inputs at t
        arm.set_torque(u, arm.kappa_at(t))  # (and the friction at the current velocity)
        mj_step(arm.model, arm.data)
    rms = np.sqrt(sq_err / count)
    print(f"{a.controller}, {a.duration:g} s, controller every {sub * dt * 1e3:g} ms")
    print("RMS error, this loop (rad):      ", np.array2string(rms, formatter=FMT))
    ref = simulate(sc.with_(plant=dataclasses.replace(sc.plant, engine="mujoco"))).metrics["rms"]
    print("RMS error, ftoc.simulate (rad):  ", np.array2string(np.array(ref), formatter=FMT))


if __name__ == "__main__":
    main()
