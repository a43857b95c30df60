"""The robot-model interface: M(q), Christoffel-form C(q, qdot), G(q), p_ee(q), J(q).

A robot model is an immutable Python object (the *model*, as in MuJoCo and Pinocchio) that
carries its compiled form: an integer ``kind`` and two flat parameter arrays
(``iparams``: int64, ``fparams``: float64).  The compiled loop calls the dispatch kernels
of :mod:`ftoc.robots.model` with that triple, so every robot, closed-form or parsed from a
URDF, runs through the same loop.  The Python-level methods (:meth:`RobotModel.mass` and
friends) call the same kernels: there is no second implementation of the maths.
"""

from __future__ import annotations

import abc
import dataclasses

import numpy as np

from ftoc._jit import kind_tag
from ftoc.errors import ScenarioError
from ftoc.robots.model import robot_dynamics_of, robot_end_effector


def _check_positive(name: str, values, allow_zero: bool = False) -> None:
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{name} must be finite, got {values}", key=name)
    bad = arr < 0.0 if allow_zero else arr <= 0.0
    if np.any(bad):
        rel = ">= 0" if allow_zero else "> 0"
        raise ScenarioError(f"{name} must be {rel}, got {values}", key=name)


class RobotModel(abc.ABC):
    """Interface of an n-DOF manipulator model (immutable)."""

    @property
    @abc.abstractmethod
    def n(self) -> int:
        """Number of joints."""

    @property
    @abc.abstractmethod
    def kind(self) -> int:
        """Integer tag of the compiled kernels (``KIND_ARM3``, ``KIND_TREE``)."""

    @property
    @abc.abstractmethod
    def iparams(self) -> np.ndarray:
        """Integer parameters of the compiled form (int64, 1-D)."""

    @property
    @abc.abstractmethod
    def fparams(self) -> np.ndarray:
        """Float parameters of the compiled form (float64, 1-D)."""

    @abc.abstractmethod
    def to_dict(self) -> dict:
        """A serialisable description from which the model can be rebuilt."""

    @classmethod
    def from_dict(cls, d, path: str = "robot") -> RobotModel:
        """The robot of its scenario table at ``path`` (the inverse of :meth:`to_dict`);
        errors name ``path.<key>``."""
        raise NotImplementedError(f"{cls.__name__} cannot be read from a scenario table")

    @classmethod
    def file_keys(cls) -> tuple[str, ...]:
        """The keys of the robot's scenario table: ``type`` and its constructor fields."""
        fields = dataclasses.fields(cls)  # type: ignore[arg-type]  # (a dataclass subclass)
        return ("type", *(f.name for f in fields if f.init))

    # -- Python-level evaluation, through the compiled kernels ---------------------------
    def _q(self, q) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=np.float64)
        if q.shape != (self.n,):
            raise ValueError(f"q must have shape ({self.n},), got {q.shape}")
        return q

    def dynamics(self, q, qd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(M, C, G)`` at ``(q, qd)``."""
        q = self._q(q)
        qd = self._q(qd)
        M = np.empty((self.n, self.n))
        C = np.empty((self.n, self.n))
        G = np.empty(self.n)
        robot_dynamics_of(kind_tag(self.kind), self.iparams, self.fparams, q, qd, M, C, G)
        return M, C, G

    def mass(self, q) -> np.ndarray:
        """Joint-space inertia matrix M(q) (n x n, symmetric positive definite)."""
        return self.dynamics(q, np.zeros(self.n))[0]

    def coriolis(self, q, qd) -> np.ndarray:
        """Christoffel-form Coriolis matrix C(q, qdot): dM/dt - 2C is skew-symmetric."""
        return self.dynamics(q, qd)[1]

    def gravity(self, q) -> np.ndarray:
        """Gravity torque vector G(q)."""
        return self.dynamics(q, np.zeros(self.n))[2]

    def end_effector(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(p, J)``: end-effector position (3,) and linear Jacobian (3 x n)."""
        q = self._q(q)
        p = np.empty(3)
        J = np.empty((3, self.n))
        robot_end_effector(self.kind, self.iparams, self.fparams, q, p, J)
        return p, J

    def ee_position(self, q) -> np.ndarray:
        """End-effector position p(q) in the base frame."""
        return self.end_effector(q)[0]

    def ee_jacobian(self, q) -> np.ndarray:
        """Linear end-effector Jacobian J(q) = dp/dq (3 x n)."""
        return self.end_effector(q)[1]


