"""The paper's 3-DOF elbow arm (Section IV) in closed form.

Geometry (docs/decisions.md): joint 1 is a yaw about the vertical z axis, joint 2
an elevation about a horizontal axis at height ``l1``, joint 3 a parallel elbow at the end of
link 2, measured relative to link 2.  End-effector position

    p = [r cos q1, r sin q1, l1 + l2 sin q2 + l3 sin(q2 + q3)],  r = l2 cos q2 + l3 cos(q2 + q3).

Whatever the mass model (point masses at the distal ends, uniform slender rods, a payload at
the end effector, per-link mass scaling), the dynamics of eq. (1) reduce to five constants
``a, b, c, g2, g3``:

    M11 = a c2^2 + 2 b c2 c23 + c c23^2,  M22 = a + c + 2 b c3,  M23 = c + b c3,  M33 = c,
    M12 = M13 = 0,  G = [0, g2 c2 + g3 c23, g3 c23],

and the Coriolis matrix C is built from the Christoffel symbols of M (Property 1).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from ftoc.errors import ScenarioError
from ftoc.robots.base import RobotModel, _check_positive
from ftoc.robots.elbow import arm3_constants
from ftoc.robots.model import KIND_ARM3
from ftoc.schema import Table, building, read_fields


@dataclass(frozen=True)
class Arm3(RobotModel):
    """The paper's 3-DOF elbow arm.

    Parameters
    ----------
    lengths : (l1, l2, l3) in m; the paper's values (0.1, 0.5, 0.2) by default.
    masses : (m1, m2, m3) in kg; 0.5 each by default.
    g : gravitational acceleration, m/s^2.
    mass_model : ``"point"`` (default: point masses at the distal link ends) or ``"rod"``.
    payload : extra point mass at the end effector, kg (>= 0).
    mass_scale : per-link factors applied to ``masses`` (a modelling-error knob).
    """

    lengths: tuple[float, float, float] = (0.1, 0.5, 0.2)
    masses: tuple[float, float, float] = (0.5, 0.5, 0.5)
    g: float = 9.81
    mass_model: str = field(default="point", metadata={"options": ("point", "rod")})
    payload: float = 0.0
    mass_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    _fp: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("lengths", "masses", "mass_scale"):
            val = tuple(float(x) for x in np.asarray(getattr(self, name), dtype=float).ravel())
            if len(val) != 3:
                raise ScenarioError(f"Arm3.{name} must have 3 entries, got {len(val)}",
                                    key=f"Arm3.{name}")
            object.__setattr__(self, name, val)
        _check_positive("Arm3.lengths", self.lengths)
        _check_positive("Arm3.masses", self.masses)
        _check_positive("Arm3.mass_scale", self.mass_scale)
        _check_positive("Arm3.g", (self.g,), allow_zero=True)
        if not (np.isfinite(self.payload) and self.payload >= 0.0):
            raise ScenarioError(f"Arm3.payload must be finite and >= 0, got {self.payload}",
                                key="Arm3.payload")
        if self.mass_model not in ("point", "rod"):
            raise ScenarioError(f"Arm3.mass_model must be 'point' or 'rod', got "
                                f"{self.mass_model!r}", key="Arm3.mass_model")
        m = cast(tuple[float, float, float],
                 tuple(mi * si for mi, si in zip(self.masses, self.mass_scale, strict=True)))
        fp = arm3_constants(self.lengths, m, self.g, self.mass_model, self.payload)
        fp.setflags(write=False)
        object.__setattr__(self, "_fp", fp)

    @property
    def n(self) -> int:
        return 3

    @property
    def kind(self) -> int:
        return KIND_ARM3

    @property
    def iparams(self) -> np.ndarray:
        return np.zeros(1, dtype=np.int64)

    @property
    def fparams(self) -> np.ndarray:
        return self._fp

    @classmethod
    def from_dict(cls, d: Mapping | Table, path: str = "robot") -> Arm3:
        """The robot of a scenario table at ``path`` (``robot`` or ``plant.robot``), the
        inverse of :meth:`to_dict`; errors name ``path.<key>``."""
        t = Table(d, path).only(cls.file_keys())
        kw = read_fields(t, cls)
        with building(path, "Arm3"):
            return cls(**kw)

    def to_dict(self) -> dict:
        return {
            "type": "arm3",
            "lengths": list(self.lengths),
            "masses": list(self.masses),
            "g": self.g,
            "mass_model": self.mass_model,
            "payload": self.payload,
            "mass_scale": list(self.mass_scale),
        }
