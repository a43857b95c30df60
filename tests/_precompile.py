"""Compile, before the suite starts, the loops that most of its tests share.

`make test` runs this while ruff and mypy check the sources.  The suite runs with one generic
loop for every kind (``FTOC_STATIC_KINDS=0``, tests/conftest.py); with a cold numba cache,
each pytest-xdist worker would otherwise compile that same loop itself at its first
simulation, both at once: the same minute and a half of CPU, twice.  Here each loop is
compiled once, in its own process, and written to numba's on-disk cache, from which every
worker then loads it.  The engines compiled: the RK4 loop, the error-controlled loop
(dopri5 and rodas4 share it) and MuJoCo's.  A failure here is reported and the suite still
runs (it would then compile, and fail, in the tests themselves).

Usage: ``python tests/_precompile.py [--jobs N]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("FTOC_STATIC_KINDS", "0")

#: the loops compiled, each in its own process: (label, integrator, engine)
LOOPS = (("rk4", "rk4", "ftoc"), ("dopri5", "dopri5", "ftoc"), ("mujoco", "rk4", "mujoco"))


def _compile(loop: tuple[str, str, str]) -> tuple[str, float, str]:
    """Run a 10 ms Section IV run with this loop; return (label, CPU seconds, error)."""
    from dataclasses import replace

    from ftoc import SimConfig, simulate
    from ftoc.paper import paper_scenario

    label, integrator, engine = loop
    t0 = time.process_time()
    try:
        if engine == "mujoco":
            import importlib.util

            if importlib.util.find_spec("mujoco") is None:
                return label, 0.0, "mujoco is not installed: skipped"
        sc = paper_scenario("BC", sim=SimConfig(duration=0.01, rms_window=(0.0, None),
                                                integrator=integrator))
        if engine != "ftoc":
            sc = sc.with_(plant=replace(sc.plant, engine=engine))
        simulate(sc)
    except Exception as err:  # reported, not raised: the suite shows the real failure
        return label, time.process_time() - t0, f"{type(err).__name__}: {err}"
    return label, time.process_time() - t0, ""


def main(argv: list[str] | None = None) -> int:
    """Compile :data:`LOOPS` in ``--jobs`` processes; print one line per loop."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    jobs = max(1, ap.parse_args(argv).jobs)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(min(jobs, len(LOOPS))) as pool:
        for label, cpu, err in pool.map(_compile, LOOPS):
            print(f"precompile: {label:7s} {cpu:6.1f} s of CPU" + (f"  ({err})" if err else ""))
    print(f"precompile: done in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
