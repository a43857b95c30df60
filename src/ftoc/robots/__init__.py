"""Robot models: the interface (:mod:`.base`), the paper's arm (:mod:`.arm3`), dispatch kernels."""

from ftoc.robots.arm3 import Arm3
from ftoc.robots.base import RobotModel

__all__ = ["Arm3", "RobotModel"]
