"""The ideal actuator and the first-order lag with a deadband (:mod:`ftoc.actuators`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ftoc.actuators.common import fail, plain, positive
from ftoc.actuators.kernels import ACT_IDEAL, ACT_LAG, IDEAL_PARAMS, LAG_PARAMS, LAG_STATE
from ftoc.checks import vector
from ftoc.schema import Table, field_names

__all__ = ["IdealActuator", "LagActuator", "read_gains"]


def read_gains(t: Table, cls: type) -> dict:
    """The per-joint entries of an actuator table (``torque_per_volt`` and the other keys of
    ``cls`` read as a number or one per joint) that are present and not None (the hydraulic
    default k_tv is None, which ``to_dict`` writes)."""
    per_joint = ("torque_per_volt", "volt_limit", "time_constant", "deadband", "gain_pos",
                 "gain_neg")
    return {k: t.array(k, max_depth=1) for k in per_joint
            if k in field_names(cls) and t.get(k) is not None}


@dataclass(frozen=True)
class IdealActuator:
    """tau = k_tv clip(v, +-v_max): the linear map the controller assumes, exactly.

    Parameters
    ----------
    torque_per_volt : k_tv, N.m/V (> 0), per joint.
    volt_limit : v_max, V (> 0, ``inf`` for none), per joint.
    """

    torque_per_volt: float | Sequence[float] = 1.0
    volt_limit: float | Sequence[float] = math.inf
    kind: int = field(default=ACT_IDEAL, init=False, repr=False)

    def compile(self, n: int) -> np.ndarray:
        return IDEAL_PARAMS.pack(n, {
            "ktv": positive("plant.actuator.torque_per_volt", self.torque_per_volt, n),
            "vmax": positive("plant.actuator.volt_limit", self.volt_limit, n, allow_inf=True)})

    def state_size(self, n: int) -> int:
        return 0

    def initial_state(self, n: int) -> np.ndarray:
        return np.zeros(0)

    @classmethod
    def from_dict(cls, t: Table) -> IdealActuator:
        """``[plant.actuator]`` of ``type = "ideal"`` (its keys checked by the caller)."""
        return cls(**read_gains(t, cls))

    def to_dict(self) -> dict:
        return {"type": "ideal", "torque_per_volt": plain(self.torque_per_volt),
                "volt_limit": plain(self.volt_limit)}


@dataclass(frozen=True)
class LagActuator:
    """First-order lag plus a static nonlinearity (module docstring).

    Parameters
    ----------
    torque_per_volt : k_tv, N.m/V (> 0): the controller's assumed linear map; the true
        gains are ``gain_pos`` k_tv and ``gain_neg`` k_tv.
    volt_limit : v_max, V (> 0).
    time_constant : T, s (> 0).
    deadband : d, V (>= 0, < v_max).
    gain_pos, gain_neg : g+, g- (> 0): true slope over the assumed one for positive and
        negative commands (a single-rod cylinder's area ratio, a valve's asymmetry).
    """

    torque_per_volt: float | Sequence[float] = 5.0
    volt_limit: float | Sequence[float] = 10.0
    time_constant: float | Sequence[float] = 0.01
    deadband: float | Sequence[float] = 0.2
    gain_pos: float | Sequence[float] = 1.0
    gain_neg: float | Sequence[float] = 0.75
    kind: int = field(default=ACT_LAG, init=False, repr=False)

    def compile(self, n: int) -> np.ndarray:
        tc = vector("plant.actuator.time_constant", self.time_constant, n)
        if np.any(tc <= 0):
            raise fail("plant.actuator.time_constant", f"must be > 0 (a lag; use "
                                                       f"IdealActuator for none), got "
                                                       f"{self.time_constant}")
        vmax = positive("plant.actuator.volt_limit", self.volt_limit, n)
        dead = vector("plant.actuator.deadband", self.deadband, n, nonneg=True)
        if np.any(dead >= vmax):
            raise fail("plant.actuator.deadband", f"must be < volt_limit, got "
                                                  f"{self.deadband}")
        return LAG_PARAMS.pack(n, {
            "ktv": positive("plant.actuator.torque_per_volt", self.torque_per_volt, n),
            "vmax": vmax, "tc": tc, "dead": dead,
            "gpos": positive("plant.actuator.gain_pos", self.gain_pos, n),
            "gneg": positive("plant.actuator.gain_neg", self.gain_neg, n)})

    def state_size(self, n: int) -> int:
        return LAG_STATE.size(n)

    def initial_state(self, n: int) -> np.ndarray:
        return np.zeros(self.state_size(n))

    @classmethod
    def from_dict(cls, t: Table) -> LagActuator:
        """``[plant.actuator]`` of ``type = "lag"`` (its keys checked by the caller)."""
        return cls(**read_gains(t, cls))

    def to_dict(self) -> dict:
        return {"type": "lag", **{k: plain(getattr(self, k)) for k in (
            "torque_per_volt", "volt_limit", "time_constant", "deadband", "gain_pos",
            "gain_neg")}}
