"""``ftoc warmup``: compile the simulation kernels ahead of time (for CI or cluster images)."""

from __future__ import annotations

import sys
import time

from ftoc.cli.common import EXIT_OK


def register(sub) -> None:
    """Add the ``warmup`` command to the subparsers ``sub``."""
    w = sub.add_parser("warmup", help="compile the simulation kernels now (cached for later "
                       "runs)",
                       description="Run one very short simulation per controller (every "
                       "registered law: BC, FBCST, proposed, PPC) on the paper's arm so that "
                       "numba compiles and caches each controller's loop; later runs then "
                       "start without the compile pause. A URDF robot, the sampled timing, "
                       "another actuator or another integrator compile "
                       "their own kernels on first use. Useful when building a CI or cluster "
                       "image.")
    w.set_defaults(func=_cmd_warmup)


def _cmd_warmup(args) -> int:
    from dataclasses import replace

    from ftoc.controllers import CONTROLLERS
    from ftoc.paper import reproduction_scenario
    from ftoc.run import simulate

    total = time.perf_counter()
    for cls in CONTROLLERS.values():  # each controller kind is its own compiled loop
        name = cls().name
        sc = reproduction_scenario(name)
        sc = sc.with_(sim=replace(sc.sim, duration=0.01, rms_window=(0.0, None)))
        sc = sc.with_(plant=replace(sc.plant, noise=replace(sc.plant.noise, hold=0.01)))
        print(f"{name:9s}", end="", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        simulate(sc)
        print(f" ready in {time.perf_counter() - t0:5.1f} s", file=sys.stderr)
    print(f"kernels compiled and cached in {time.perf_counter() - total:.1f} s")
    return EXIT_OK
