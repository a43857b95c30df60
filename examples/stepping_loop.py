"""A fixed-rate control loop around your own simulator: the arm integrated by RK4 in numpy.

    python examples/stepping_loop.py [--duration 2] [--controller FBCST] [--period 2e-4]

The plant is ftoc's closed-form 3-DOF arm (``Arm3.dynamics``, ``Arm3.end_effector``) with
the Section IV disturbances written out in numpy: friction ``b q' + c tanh(q'/psi)``, 80 %
actuator efficiency, the 100 N end-effector force from 15 s, the 2000 N.m saturation (done
by the controller).  A :class:`ftoc.stepping.SteppingController` is called every
``--period`` seconds; its torque is held over ``period / dt`` RK4 steps.  The loop is what
``ftoc.simulate`` does with ``timing = "sampled"``; the RMS error is printed beside
that function's.
"""

from __future__ import annotations

import argparse

import numpy as np

from ftoc import SimConfig, simulate
from ftoc.paper import paper_scenario
from ftoc.stepping import SteppingController

FMT = {"float_kind": "{:.4e}".format}  # how the RMS errors are printed


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--controller", default="FBCST", choices=["BC", "FBCST", "Proposed"])
    ap.add_argument("--period", type=float, default=2e-4, help="controller period (s)")
    a = ap.parse_args(argv)
    dt = 1e-4
    sub = round(a.period / dt)
    sc = paper_scenario(a.controller, sim=SimConfig(timing="sampled", sample_period=sub * dt,
                                                    dt=dt, duration=a.duration))
    arm = sc.plant.robot  # the true arm
    b, c, psi = 5.0, 5.0, 50.0

    def accel(x, tau, f):
        """The plant of eq. (1): M q'' + C q' + G + J^T f + friction = tau."""
        q, qd = x[:3], x[3:]
        M, C, G = arm.dynamics(q, qd)
        rhs = tau - C @ qd - G - b * qd - c * np.tanh(qd / psi)
        if f is not None:
            rhs -= arm.end_effector(q)[1].T @ f
        return np.concatenate([qd, np.linalg.solve(M, rhs)])

    ctrl = SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel,
                              sample_period=sub * dt, saturation=2000.0)
    x = np.concatenate([sc.q0, np.zeros(3)])
    ctrl.reset(x[:3])
    nsteps = round(a.duration / dt)
    sq_err, count = np.zeros(3), 0
    for k in range(nsteps + 1):
        t = k * dt
        if t >= 0.1:  # the RMS window, 0.1 s to the end
            e = x[:3] - sc.reference.evaluate(t)[0, 0]
            sq_err += e * e
            count += 1
        if k == nsteps:
            break
        if k % sub == 0:
            u = ctrl.step(t, x[:3], x[3:])  # measured position and velocity
        tau = 0.8 * u  # what the faulty actuators deliver
        f = np.array([0.0, 0.0, 100.0]) if t >= 15.0 else None
        k1 = accel(x, tau, f)
        k2 = accel(x + dt / 2 * k1, tau, f)
        k3 = accel(x + dt / 2 * k2, tau, f)
        k4 = accel(x + dt * k3, tau, f)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    rms = np.sqrt(sq_err / count)
    print(f"{a.controller}, {a.duration:g} s, controller every {sub * dt * 1e3:g} ms")
    print("RMS error, this loop (rad):", np.array2string(rms, formatter=FMT))
    ref = simulate(sc).metrics["rms"]
    print("RMS error, simulate (rad): ", np.array2string(np.array(ref), formatter=FMT))


if __name__ == "__main__":
    main()
