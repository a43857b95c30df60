"""What the actuators' configurations share: checked parameters that name their scenario key.

Every error is a :class:`~ftoc.errors.ScenarioError` whose ``key`` is the full dotted key of
the scenario file (``plant.actuator.joints[1].dead_volume``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ftoc.checks import vector
from ftoc.errors import ScenarioError

__all__ = ["fail", "plain", "positive", "scalar"]


def fail(key: str, message: str) -> ScenarioError:
    """The error of the entry ``key``: its message begins with the key."""
    return ScenarioError(f"{key} {message}", key=key)


def positive(name: str, value: Any, n: int, allow_inf: bool = False) -> np.ndarray:
    """A per-joint vector of positive values (``inf`` where ``allow_inf``), checked."""
    return vector(name, value, n, positive=True, allow_inf=allow_inf)


def scalar(name: str, value: Any, *, positive: bool = True) -> float:
    """A finite number (> 0 where ``positive``), checked."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise fail(name, f"must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise fail(name, f"must be finite, got {value}")
    if positive and v <= 0:
        raise fail(name, f"must be > 0, got {value}")
    return v


def plain(v: Any) -> float | list | None:
    """A parameter as JSON: None, a float, or a list of floats."""
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    return float(a) if a.ndim == 0 else a.tolist()
