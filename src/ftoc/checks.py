"""Validation of parameters at the boundary, naming the parameter."""

from __future__ import annotations

from typing import Any

import numpy as np

from ftoc.errors import ScenarioError


def vector(name: str, value: Any, n: int, *, positive: bool = False, nonneg: bool = False,
           allow_inf: bool = False) -> np.ndarray:
    """A per-joint vector from a scalar or a length-n sequence, validated.

    Errors are :class:`~ftoc.errors.ScenarioError` whose key is ``name`` (the parameter's
    scenario key, e.g. ``controller.K1``).  ``None`` is refused with its own message (numpy
    would read it as NaN); where ``inf`` is allowed the message says that it is the way to
    ask for none (no limit).
    """
    if value is None:
        hint = " (math.inf, or inf in a scenario file, for none)" if allow_inf else ""
        raise ScenarioError(f"{name} must be a number or {n} numbers{hint}, got None",
                            key=name)
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.ndim == 2 and arr.shape == (n, n):
        if np.any(arr - np.diag(np.diag(arr))):
            raise ScenarioError(f"{name} must be diagonal (the laws are per joint), got {value}",
                                key=name)
        arr = np.diag(arr).copy()
    if arr.ndim != 1 or arr.shape[0] != n:
        raise ScenarioError(f"{name} must be a scalar, a length-{n} vector or a diagonal "
                            f"{n}x{n} matrix, got shape {np.shape(value)}", key=name)
    finite = np.isfinite(arr) | (allow_inf & (arr == np.inf))
    if not np.all(finite):
        raise ScenarioError(f"{name} must be finite, got {value}", key=name)
    if positive and np.any(arr <= 0):
        raise ScenarioError(f"{name} must be > 0, got {value}", key=name)
    if nonneg and np.any(arr < 0):
        raise ScenarioError(f"{name} must be >= 0, got {value}", key=name)
    return arr
