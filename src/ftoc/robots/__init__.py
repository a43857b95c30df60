"""Robot models: the interface (:mod:`.base`), the paper's arm (:mod:`.arm3`), URDF
manipulators (:mod:`.urdf`, compiled by :mod:`.tree`), dispatch kernels (:mod:`.model`)."""

from ftoc.robots.arm3 import Arm3
from ftoc.robots.base import RobotModel
from ftoc.robots.urdf import UrdfRobot, example_robot_data_path

__all__ = ["Arm3", "RobotModel", "UrdfRobot", "example_robot_data_path"]
