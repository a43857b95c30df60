"""Speed of the MuJoCo-plant run of the Section IV scenario. Prints figures; asserts nothing.

    python benchmarks/bench_mujoco.py [--runs 3] [--duration 30]

Per controller: wall time of :func:`ftoc.simulate` with ``plant.engine = "mujoco"`` on the
reproduction's Section IV scenario sampled at 1e-4 s (30 s at dt = 1e-4: 300,000 steps, a
controller sample at each), median over ``--runs``: the whole call (model build, loop, metrics)
and the
Python loop alone, in s and in microseconds per step; beside it, ftoc's own compiled loop on
the same scenario.  Then a breakdown of one step's cost: MuJoCo's RK4 step
(``mj_forward`` + ``mj_RungeKutta``), one ``SteppingController.step`` call.
Target (issue 4): <= 15 s per controller.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def scenario(name: str, duration: float):
    from ftoc import SimConfig
    from ftoc.paper import reproduction_scenario

    return reproduction_scenario(name, sim=SimConfig(timing="sampled", sample_period=1e-4,
                                                     dt=1e-4, duration=duration))


def run(name: str, runs: int, duration: float) -> dict[str, float]:
    import dataclasses

    from ftoc import simulate

    def simulate_mujoco(sc):
        return simulate(sc.with_(plant=dataclasses.replace(sc.plant, engine="mujoco")))

    sc = scenario(name, duration)
    simulate_mujoco(sc.with_(sim=sc.sim.__class__(**{**sc.sim.to_dict(), "duration": 0.01,
                                                     "rms_window": (0.0, None)})))  # warm
    total, loop, ftoc = [], [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        res = simulate_mujoco(sc)
        total.append(time.perf_counter() - t0)
        loop.append(res.metrics["loop_time_s"])
        ftoc.append(simulate(sc).metrics["loop_time_s"])
    return {"steps": res.metrics["steps"], "total": statistics.median(total),
            "loop": statistics.median(loop), "ftoc": statistics.median(ftoc)}


def breakdown(steps: int = 50000) -> dict[str, float]:
    import mujoco

    from ftoc.engines.mujoco import MujocoPlant
    from ftoc.stepping import SteppingController

    sc = scenario("Proposed", 30.0)
    arm = MujocoPlant(sc.plant, 1e-4)
    arm.reset(sc.q0)
    m, d = arm.model, arm.data
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_forward(m, d)
        mujoco.mj_RungeKutta(m, d, 4)
    rk4 = (time.perf_counter() - t0) / steps * 1e6
    out = {"mj_forward + mj_RungeKutta": rk4}
    q, qd = np.array(sc.q0), np.zeros(3)
    for name in ("BC", "Proposed"):
        ctrl = SteppingController(scenario(name, 30.0).controller, sc.robot, sc.reference,
                                  sc.funnel, 1e-4, 2000.0)
        ctrl.reset(q)
        t0 = time.perf_counter()
        for k in range(steps):
            ctrl.step(k * 1e-4, q, qd)
        out[f"SteppingController.step ({name})"] = (time.perf_counter() - t0) / steps * 1e6
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0)
    a = ap.parse_args(argv)
    import mujoco

    print(f"MuJoCo {mujoco.__version__}; Section IV, sampled at 1e-4 s, {a.duration:g} s, "
          f"median of {a.runs}")
    print(f"{'controller':<10} {'steps':>8} {'total s':>8} {'loop s':>7} {'us/step':>8} "
          f"{'ftoc s':>7}")
    for name in ("BC", "FBCST", "Proposed"):
        r = run(name, a.runs, a.duration)
        print(f"{name:<10} {r['steps']:>8d} {r['total']:>8.2f} {r['loop']:>7.2f} "
              f"{r['loop'] / r['steps'] * 1e6:>8.2f} {r['ftoc']:>7.2f}")
    print("per-step parts (us):")
    for k, v in breakdown().items():
        print(f"  {k:<36} {v:6.2f}")


if __name__ == "__main__":
    main()
