"""Run one scenario: pick its plant engine, run it, build the :class:`~ftoc.result.Result`."""

from __future__ import annotations

from ftoc._jit import watch_compilation
from ftoc.config import Scenario
from ftoc.engines import engine
from ftoc.record import STATUS_OK, SimulationError
from ftoc.result import Result


def simulate(scenario: Scenario, *, raise_on_failure: bool = True, **engine_options) -> Result:
    """Run a scenario and return its :class:`~ftoc.result.Result`.

    ``scenario.plant.engine`` picks who integrates the true robot (:mod:`ftoc.engines`):
    ``"ftoc"``, the compiled loop, or ``"mujoco"``.

    Raises ``ValueError`` for bad input before anything runs, and :class:`SimulationError`
    (carrying the partial result) when the run meets numerical trouble, unless
    ``raise_on_failure`` is False.  ``engine_options`` go to the engine's ``run`` (for
    example ``friction="applied"`` for MuJoCo, :func:`ftoc.engines.mujoco.run`).

    The metrics separate ``compile_time_s`` (numba compiling the kernels this run needs: 0
    when they all came from its on-disk cache) from ``loop_time_s`` (the simulation itself).
    """
    with watch_compilation() as compiling:
        raw = engine(scenario.plant.engine).run(scenario, **engine_options)
    res = Result.from_run(scenario, raw.log, raw.stats, raw.wall,
                          compile_time=compiling.seconds,
                          stopped=raw.extra.get("stopped_on") is not None)
    res.metrics.update(raw.extra)
    if res.status != STATUS_OK and raise_on_failure:
        raise SimulationError(res.failure_message(), result=res)
    return res
