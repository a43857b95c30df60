"""Robot models: the interface (:mod:`.base`), the paper's arm (:mod:`.arm3`), URDF
manipulators (:mod:`.urdf`, compiled by :mod:`.tree`), dispatch kernels (:mod:`.model`)."""

from __future__ import annotations

from collections.abc import Mapping

from ftoc.robots.arm3 import Arm3
from ftoc.robots.base import RobotModel
from ftoc.robots.urdf import UrdfRobot, example_robot_data_path
from ftoc.schema import Table

__all__ = ["Arm3", "RobotModel", "UrdfRobot", "example_robot_data_path", "ROBOT_TYPES",
           "robot_from_dict"]

#: the robot classes by the ``type`` of their scenario table; each has ``from_dict(table,
#: path)`` and ``file_keys()``
ROBOT_TYPES: dict[str, type[RobotModel]] = {"arm3": Arm3, "urdf": UrdfRobot}


def robot_from_dict(d: Mapping, path: str = "robot", base: Mapping | None = None
                    ) -> RobotModel:
    """The robot of the scenario table ``d`` at ``path`` (``type`` chooses the class,
    ``"arm3"`` by default).

    ``base`` (the nominal robot's full table) supplies the keys a ``[plant.robot]`` table of
    the same type omits: the true robot is the nominal one with what the table changes (a
    new ``path`` or ``example_robot_data`` replaces the nominal's file).
    """
    t = Table(d, path)
    typ = t.string("type", None, options=tuple(ROBOT_TYPES))
    d = dict(t)
    if base is not None:
        base_type = base.get("type", "arm3")
        if typ is None or typ == base_type:
            t.only(ROBOT_TYPES[base_type].file_keys())  # named under path
            base = dict(base)
            if "path" in d or "example_robot_data" in d:  # another URDF file
                base.pop("path", None)
                base.pop("example_robot_data", None)
            d = {**base, **d}
            typ = base_type
    typ = typ or "arm3"
    d.setdefault("type", typ)
    return ROBOT_TYPES[typ].from_dict(d, path)
