"""Named layouts of the flat parameter and statistics vectors the compiled kernels read.

A :class:`Layout` is defined once per vector: per-joint blocks (``n`` entries each) followed
by scalars.  Python code reads and writes by name (:meth:`Layout.pack`, :meth:`Layout.slices`);
compiled kernels read through the integer constants the layout generates
(:meth:`Layout.constants`), bound at module level so that numba folds them:

    FB = Layout(per_joint=("K10", "K11"), scalars=("z_reg",))
    K10, K11 = FB.blocks()          # block indices: cp[K10 * n + i]
    Z_REG, = FB.scalar_index()      # scalar index: cp[FB.scalar_base(n) + Z_REG]

No kernel counts offsets by hand.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


class Layout:
    """Per-joint blocks then scalars of a flat float64 vector.

    Parameters
    ----------
    per_joint : names of the blocks of ``n`` entries, in order.
    scalars : names of the single entries after the blocks, in order.
    """

    def __init__(self, per_joint: tuple[str, ...] = (), scalars: tuple[str, ...] = ()):
        names = tuple(per_joint) + tuple(scalars)
        if len(set(names)) != len(names):
            raise ValueError(f"layout names must be unique, got {names}")
        self.per_joint = tuple(per_joint)
        self.scalars = tuple(scalars)

    @property
    def nblocks(self) -> int:
        return len(self.per_joint)

    def size(self, n: int) -> int:
        """Length of the vector for ``n`` joints."""
        return self.nblocks * n + len(self.scalars)

    def scalar_base(self, n: int) -> int:
        """Index of the first scalar for ``n`` joints."""
        return self.nblocks * n

    def blocks(self) -> tuple[int, ...]:
        """Block indices of the per-joint names, in order (entry i of block b: b n + i)."""
        return tuple(range(self.nblocks))

    def scalar_index(self) -> tuple[int, ...]:
        """Indices of the scalars relative to :meth:`scalar_base`, in order."""
        return tuple(range(len(self.scalars)))

    def slices(self, n: int) -> dict[str, slice]:
        """name -> slice of the vector for ``n`` joints."""
        out = {nm: slice(b * n, (b + 1) * n) for b, nm in enumerate(self.per_joint)}
        base = self.scalar_base(n)
        out.update({nm: slice(base + j, base + j + 1) for j, nm in enumerate(self.scalars)})
        return out

    def pack(self, n: int, values: Mapping[str, object]) -> np.ndarray:
        """The vector for ``n`` joints from ``values`` (every name, each of the right size)."""
        missing = set(self.per_joint + self.scalars) - set(values)
        extra = set(values) - set(self.per_joint + self.scalars)
        if missing or extra:
            raise ValueError(f"layout values: missing {sorted(missing)}, unknown {sorted(extra)}")
        out = np.empty(self.size(n))
        for nm, sl in self.slices(n).items():
            v = np.asarray(values[nm], dtype=float).reshape(-1)
            if v.shape[0] != sl.stop - sl.start:
                raise ValueError(f"layout entry {nm!r} needs {sl.stop - sl.start} values, "
                                 f"got {v.shape[0]}")
            out[sl] = v
        return out

    def unpack(self, n: int, vec: np.ndarray) -> dict[str, np.ndarray]:
        """name -> view of ``vec`` (per-joint blocks as arrays, scalars as 1-element arrays)."""
        return {nm: vec[sl] for nm, sl in self.slices(n).items()}
