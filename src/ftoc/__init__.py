"""ftoc: finite-time output control of manipulators with time-varying output constraints.

Pipeline: robot model -> plant and disturbances -> constraint transformation (funnel) ->
observer -> controller -> plant engine -> result (metrics, plots, files).
"""

from ftoc.config import Scenario, SimConfig
from ftoc.controllers import BC, FBCST, PPC, Proposed
from ftoc.funnel import ExponentialBound, Funnel
from ftoc.observers import NESO, LinearESO
from ftoc.plant import ActuatorFault, ForceProfile, Friction, MeasurementNoise, Plant
from ftoc.record import SimulationError
from ftoc.reference import Reference
from ftoc.result import Result
from ftoc.robots import Arm3, RobotModel
from ftoc.run import simulate
from ftoc.scenario import load_scenario
from ftoc.stepping import SteppingController

__all__ = [
    "BC", "FBCST", "PPC", "Proposed", "NESO", "LinearESO", "Funnel", "ExponentialBound",
    "ActuatorFault", "ForceProfile", "Friction", "MeasurementNoise", "Plant", "Reference",
    "Result", "Arm3", "RobotModel", "Scenario", "SimConfig", "SimulationError", "simulate",
    "load_scenario", "SteppingController",
]
__version__ = "0.1.0"
