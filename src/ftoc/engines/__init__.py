"""Plant engines: who integrates the true robot.  Siblings behind one small contract.

An engine is a module with ``run(scenario) -> ftoc.record.RawRun``: it validates and compiles
the scenario with :func:`ftoc.loop.prepare`, runs the closed loop with the shared controller
kernels of :mod:`ftoc.loop`, and fills the log and the statistics vector of
:mod:`ftoc.record`.  :func:`ftoc.run.simulate` picks the engine named by
``scenario.plant.engine`` and builds the :class:`~ftoc.result.Result`; no engine imports
another, and none imports the result.

* ``"ftoc"``: :mod:`ftoc.engines.native`, the compiled RK4 loop;
* ``"mujoco"``: :mod:`ftoc.engines.mujoco`, MuJoCo's rigid-body engine (the ``[mujoco]``
  extra).
"""

from __future__ import annotations

import importlib
from types import ModuleType

from ftoc.plant import ENGINES as ENGINE_NAMES

#: engine name -> module implementing ``run(scenario) -> RawRun``
ENGINES = {"ftoc": "ftoc.engines.native", "mujoco": "ftoc.engines.mujoco"}
assert tuple(ENGINES) == ENGINE_NAMES, "ftoc.plant.ENGINES and the engine registry differ"


def engine(name: str) -> ModuleType:
    """The engine module called ``name`` (imported on first use)."""
    if name not in ENGINES:
        raise ValueError(f"plant.engine must be one of {tuple(ENGINES)}, got {name!r}")
    return importlib.import_module(ENGINES[name])
