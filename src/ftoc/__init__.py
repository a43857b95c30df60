"""ftoc: finite-time output control of manipulators with time-varying output constraints.

Pipeline: robot model -> plant and disturbances -> constraint transformation (funnel) ->
observer -> controller -> plant engine -> result (metrics, plots, files).

The public names are imported lazily (PEP 562): ``import ftoc`` is cheap, so that the command
line installs its signal handlers before the numerical stack (numpy, numba) is loaded.
"""

from __future__ import annotations

import importlib

#: public name -> the module that defines it
_EXPORTS = {
    "Scenario": "ftoc.config", "SimConfig": "ftoc.config",
    "BC": "ftoc.controllers", "FBCST": "ftoc.controllers", "PPC": "ftoc.controllers",
    "Proposed": "ftoc.controllers",
    "ExponentialBound": "ftoc.funnel", "Funnel": "ftoc.funnel",
    "NESO": "ftoc.observers", "LinearESO": "ftoc.observers",
    "ActuatorFault": "ftoc.plant", "ForceProfile": "ftoc.plant", "Friction": "ftoc.plant",
    "MeasurementNoise": "ftoc.plant", "Plant": "ftoc.plant",
    "SimulationError": "ftoc.record", "Reference": "ftoc.reference", "Result": "ftoc.result",
    "Arm3": "ftoc.robots", "RobotModel": "ftoc.robots", "simulate": "ftoc.run",
    "load_scenario": "ftoc.scenario", "ScenarioError": "ftoc.errors",
    "SteppingController": "ftoc.stepping",
}

__all__ = [
    "BC", "FBCST", "PPC", "Proposed", "NESO", "LinearESO", "Funnel", "ExponentialBound",
    "ActuatorFault", "ForceProfile", "Friction", "MeasurementNoise", "Plant", "Reference",
    "Result", "Arm3", "RobotModel", "Scenario", "SimConfig", "SimulationError", "simulate",
    "load_scenario", "ScenarioError", "SteppingController",
]
__version__ = "0.1.0"


def __getattr__(name: str):
    """Import a public name on first use."""
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'ftoc' has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
