"""Cost of one NESO sample per discretisation and rate (ns per neso_step, 3-DOF arm).

    PYTHONPATH=src python benchmarks/bench_discrete.py
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit

from ftoc.discrete import ObserverDiscretisation, neso_step, new_work
from ftoc.observers import NESO
from ftoc.robots import Arm3


@njit(cache=False)
def _loop(reps, dp, op, y, xh, u, nk, nip, nfp, M0, C0, G0, v, L, rhs, acc, work):
    x0 = xh.copy()
    for _ in range(reps):
        for i in range(x0.shape[0]):
            xh[i] = x0[i]
        neso_step(dp, op, y, xh, u, nk, nip, nfp, False, M0, C0, G0, v, L, rhs, acc, work)
    return xh[0]


def main() -> None:
    rob = Arm3()
    n = 3
    op = NESO(gamma=500.0).compile(n)
    y = np.array([0.2, 0.5, 0.9])
    u = np.array([0.4, 3.0, 1.2])
    xh = np.concatenate([y - 0.01, [0.3, -0.2, 0.1], [1.0, -2.0, 3.0]])
    bufs = (np.empty((n, n)), np.empty((n, n)), np.empty(n), np.empty(n), np.zeros((n, n)),
            np.empty(n), np.empty(n), new_work(n))
    reps = 200_000
    print("discretisation  rate  ns/sample")
    for disc in ("euler", "rk4", "zoh"):
        for m in (1, 4):
            dp = ObserverDiscretisation(disc, m).compile(op, n, 1e-3)
            args = (dp, op, y, xh.copy(), u, rob.kind, rob.iparams, rob.fparams, *bufs)
            _loop(10, *args)
            t = time.perf_counter()
            _loop(reps, *args)
            dt = (time.perf_counter() - t) / reps
            print(f"{disc:14s}  {m:4d}  {dt * 1e9:9.0f}")


if __name__ == "__main__":
    main()
