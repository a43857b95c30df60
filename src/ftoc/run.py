"""Run one scenario: pick its plant engine, run it, build the :class:`~ftoc.result.Result`."""

from __future__ import annotations

import time as _time

from ftoc.config import Scenario
from ftoc.record import STATUS_OK, SimulationError
from ftoc.result import Result


def simulate(scenario: Scenario, *, raise_on_failure: bool = True) -> Result:
    """Run a scenario and return its :class:`~ftoc.result.Result`.

    ``scenario.plant.engine`` picks who integrates the true robot: ``"ftoc"`` (the compiled
    loop, :mod:`ftoc.simulator`) or ``"mujoco"`` (:mod:`ftoc.mujoco_plant`).

    Raises ``ValueError`` for bad input before anything runs, and :class:`SimulationError`
    (carrying the partial result) when the run meets numerical trouble, unless
    ``raise_on_failure`` is False.
    """
    if scenario.plant.engine == "mujoco":  # lazy: MuJoCo is an optional dependency
        from ftoc.mujoco_plant import simulate_mujoco

        return simulate_mujoco(scenario, raise_on_failure=raise_on_failure)
    from ftoc.simulator import _prepare, run_loop

    args, log, stats = _prepare(scenario)
    t_start = _time.perf_counter()
    nlogged = run_loop(*args)
    wall = _time.perf_counter() - t_start
    res = Result.from_run(scenario, log[:nlogged], stats, wall)
    if res.status != STATUS_OK and raise_on_failure:
        raise SimulationError(res.failure_message(), result=res)
    return res
