"""Named layouts of the flat parameter and statistics vectors the compiled kernels read.

A :class:`Layout` is defined once per vector: per-joint blocks (``n`` entries each) followed
by scalars, or by per-term blocks (``n K`` entries each, joint-major: entry ``i K + k`` is
term k of joint i, for a vector of K terms per joint such as a sum of sines).  Python code
reads and writes by name (:meth:`Layout.pack`, :meth:`Layout.unpack`, :meth:`Layout.slices`);
compiled kernels read through the integer constants the layout generates
(:meth:`Layout.blocks`, :meth:`Layout.scalar_index`, :meth:`Layout.term_blocks`), bound at
module level so that numba folds them:

    FB = Layout(per_joint=("K10", "K11"), scalars=("z_reg",))
    K10, K11 = FB.blocks()          # block indices: cp[K10 * n + i]
    Z_REG, = FB.scalar_index()      # scalar index: cp[FB.nblocks * n + Z_REG]
    SN = Layout(per_joint=("offset",), per_term=("amp", "omega"))
    AMP, OMEGA = SN.term_blocks()   # fp[SN.nblocks * n + (AMP * n + i) * K + k]

No kernel counts offsets by hand.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


class Layout:
    """Per-joint blocks, then scalars or per-term blocks, of a flat float64 vector.

    Parameters
    ----------
    per_joint : names of the blocks of ``n`` entries, in order.
    scalars : names of the single entries after the blocks, in order.
    per_term : names of the blocks of ``n * terms`` entries after the per-joint blocks, in
        order (joint-major); a layout has scalars or per-term blocks, not both.
    """

    def __init__(self, per_joint: tuple[str, ...] = (), scalars: tuple[str, ...] = (),
                 per_term: tuple[str, ...] = ()):
        names = tuple(per_joint) + tuple(scalars) + tuple(per_term)
        if len(set(names)) != len(names):
            raise ValueError(f"layout names must be unique, got {names}")
        if scalars and per_term:
            raise ValueError("a layout has scalars or per-term blocks, not both")
        self.per_joint = tuple(per_joint)
        self.scalars = tuple(scalars)
        self.per_term = tuple(per_term)

    @property
    def names(self) -> tuple[str, ...]:
        return self.per_joint + self.scalars + self.per_term

    @property
    def nblocks(self) -> int:
        return len(self.per_joint)

    def size(self, n: int, terms: int = 0) -> int:
        """Length of the vector for ``n`` joints (and ``terms`` terms per joint)."""
        return self.nblocks * n + len(self.scalars) + len(self.per_term) * n * terms

    def scalar_base(self, n: int) -> int:
        """Index of the first scalar for ``n`` joints."""
        return self.nblocks * n

    def blocks(self) -> tuple[int, ...]:
        """Block indices of the per-joint names, in order (entry i of block b: b n + i)."""
        return tuple(range(self.nblocks))

    def scalar_index(self) -> tuple[int, ...]:
        """Indices of the scalars relative to :meth:`scalar_base`, in order."""
        return tuple(range(len(self.scalars)))

    def term_blocks(self) -> tuple[int, ...]:
        """Indices of the per-term blocks (entry k of joint i of block b, K terms:
        ``nblocks n + (b n + i) K + k``)."""
        return tuple(range(len(self.per_term)))

    def slices(self, n: int, terms: int = 0) -> dict[str, slice]:
        """name -> slice of the vector for ``n`` joints (and ``terms`` terms per joint)."""
        out = {nm: slice(b * n, (b + 1) * n) for b, nm in enumerate(self.per_joint)}
        base = self.scalar_base(n)
        out.update({nm: slice(base + j, base + j + 1) for j, nm in enumerate(self.scalars)})
        w = n * terms
        out.update({nm: slice(base + b * w, base + (b + 1) * w)
                    for b, nm in enumerate(self.per_term)})
        return out

    def pack(self, n: int, values: Mapping[str, object], terms: int = 0) -> np.ndarray:
        """The vector for ``n`` joints from ``values`` (every name, each of the right size;
        a per-term block as ``n x terms`` values, joint-major)."""
        missing = set(self.names) - set(values)
        extra = set(values) - set(self.names)
        if missing or extra:
            raise ValueError(f"layout values: missing {sorted(missing)}, unknown {sorted(extra)}")
        out = np.empty(self.size(n, terms))
        for nm, sl in self.slices(n, terms).items():
            v = np.asarray(values[nm], dtype=float).reshape(-1)
            if v.shape[0] != sl.stop - sl.start:
                raise ValueError(f"layout entry {nm!r} needs {sl.stop - sl.start} values, "
                                 f"got {v.shape[0]}")
            out[sl] = v
        return out

    def unpack(self, n: int, vec: np.ndarray, terms: int = 0) -> dict[str, np.ndarray]:
        """name -> view of ``vec`` (per-joint blocks as arrays, scalars as 1-element arrays,
        per-term blocks as ``(n, terms)`` arrays)."""
        if vec.shape != (self.size(n, terms),):
            raise ValueError(f"layout vector for n = {n}, terms = {terms} has "
                             f"{self.size(n, terms)} entries, got shape {vec.shape}")
        out = {nm: vec[sl] for nm, sl in self.slices(n, terms).items()}
        for nm in self.per_term:
            out[nm] = out[nm].reshape(n, terms)
        return out
