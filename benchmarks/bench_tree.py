"""Cost of one call of the robot kernels (ns), through the dispatch the compiled loop uses.

Usage: ``python benchmarks/bench_tree.py [--calls N]``.  Needs Pinocchio (``pin``) and
example-robot-data to build the Panda (7 arm joints, fingers locked) and the UR5; the
paper's closed-form 3-DOF arm is timed for comparison.  The calls run inside a compiled
loop, so the numbers exclude Python's call overhead; each call sees a new configuration.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from numba import njit

from ftoc.robots import Arm3, UrdfRobot, example_robot_data_path
from ftoc.robots.model import robot_all, robot_dynamics, robot_end_effector


@njit(cache=True, _nrt=False)
def _loop_dynamics(calls, kind, ip, fp, Q, QD, M, C, G):  # pragma: no cover - compiled
    acc = 0.0
    m = Q.shape[0]
    for i in range(calls):
        robot_dynamics(kind, ip, fp, Q[i % m], QD[i % m], M, C, G)
        acc += M[0, 0] + C[0, 1] + G[1]
    return acc


@njit(cache=True, _nrt=False)
def _loop_ee(calls, kind, ip, fp, Q, p, J):  # pragma: no cover - compiled
    acc = 0.0
    m = Q.shape[0]
    for i in range(calls):
        robot_end_effector(kind, ip, fp, Q[i % m], p, J)
        acc += p[0] + J[0, 0]
    return acc


@njit(cache=True, _nrt=False)
def _loop_all(calls, kind, ip, fp, Q, QD, M, C, G, p, J):  # pragma: no cover - compiled
    acc = 0.0
    m = Q.shape[0]
    for i in range(calls):
        robot_all(kind, ip, fp, Q[i % m], QD[i % m], M, C, G, p, J)
        acc += M[0, 0] + C[0, 1] + G[1] + p[0] + J[0, 0]
    return acc


def bench(robot, calls: int, repeats: int = 5) -> dict[str, float]:
    """Best-of-``repeats`` ns per call of robot_dynamics, robot_end_effector, robot_all."""
    n = robot.n
    rng = np.random.default_rng(0)
    Q = rng.uniform(-np.pi, np.pi, (256, n))
    QD = rng.uniform(-2.0, 2.0, (256, n))
    M = np.empty((n, n))
    C = np.empty((n, n))
    G = np.empty(n)
    p = np.empty(3)
    J = np.empty((3, n))
    k, ip, fp = robot.kind, robot.iparams, robot.fparams
    cases = {
        "dynamics": lambda c: _loop_dynamics(c, k, ip, fp, Q, QD, M, C, G),
        "end_effector": lambda c: _loop_ee(c, k, ip, fp, Q, p, J),
        "all": lambda c: _loop_all(c, k, ip, fp, Q, QD, M, C, G, p, J),
    }
    out = {}
    for name, fn in cases.items():
        fn(10)  # compile / load from cache
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn(calls)
            best = min(best, time.perf_counter() - t0)
        out[name] = best / calls * 1e9
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=200_000)
    args = ap.parse_args()
    robots = {
        "arm3 (closed form)": Arm3(),
        "panda (7 DOF, URDF)": UrdfRobot.from_urdf(
            example_robot_data_path("panda_description/urdf/panda.urdf"),
            locked_joints=("panda_finger_joint1", "panda_finger_joint2")),
        "ur5 (6 DOF, URDF)": UrdfRobot.from_urdf(
            example_robot_data_path("ur_description/urdf/ur5_robot.urdf")),
    }
    print(f"{'robot':<22}{'dynamics':>12}{'end_effector':>14}{'all':>10}   (ns per call)")
    for name, robot in robots.items():
        r = bench(robot, args.calls)
        print(f"{name:<22}{r['dynamics']:>12.0f}{r['end_effector']:>14.0f}{r['all']:>10.0f}")


if __name__ == "__main__":
    main()
