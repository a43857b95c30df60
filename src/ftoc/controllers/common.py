"""What the controller configurations share: gain types and their plain (JSON) form."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ftoc.checks import vector

__all__ = ["Gain", "plain", "vector"]

#: a per-joint gain: a scalar, a length-n vector or a diagonal n x n matrix
Gain = float | Sequence[float] | Sequence[Sequence[float]]


def plain(v):
    """A gain as a float or a (nested) list, for files."""
    a = np.asarray(v, dtype=float)
    return float(a) if a.ndim == 0 else a.tolist()
