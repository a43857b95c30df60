"""Named layouts of the kernels' flat vectors (ftoc.layout) and the vectors built with them.

The oracle of each layout is its definition: every name's entries land where its slice says,
pack and unpack are inverse, and the index formula the kernels use (``b n + i``, ``nblocks n
+ j``, ``nblocks n + (b n + i) K + k``) addresses the same entry as the slice.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftoc.layout import Layout
from ftoc.reference import SINES_PARAMS, Reference

N = 3


def _values(lay: Layout, n: int, terms: int = 0) -> dict[str, np.ndarray]:
    """Distinct values for every name (entry j of name number b is 100 b + j)."""
    out = {}
    for b, nm in enumerate(lay.names):
        size = 1 if nm in lay.scalars else n if nm in lay.per_joint else n * terms
        v = 100.0 * b + np.arange(size)
        out[nm] = v.reshape(n, terms) if nm in lay.per_term else v
    return out


def test_blocks_and_scalars_land_where_the_kernels_read_them():
    lay = Layout(per_joint=("a", "b", "c"), scalars=("s", "t"))
    vals = _values(lay, N)
    vec = lay.pack(N, vals)
    assert vec.shape == (lay.size(N),) == (3 * N + 2,)
    for b, nm in zip(lay.blocks(), lay.per_joint, strict=True):
        assert [vec[b * N + i] for i in range(N)] == vals[nm].tolist()
    for j, nm in zip(lay.scalar_index(), lay.scalars, strict=True):
        assert vec[lay.scalar_base(N) + j] == vals[nm][0]
    back = lay.unpack(N, vec)
    assert set(back) == set(vals)
    for nm in vals:
        np.testing.assert_array_equal(back[nm], vals[nm])


@pytest.mark.parametrize("terms", [1, 2, 5])
def test_per_term_blocks_are_joint_major(terms):
    lay = Layout(per_joint=("off",), per_term=("amp", "w"))
    vals = _values(lay, N, terms)
    vec = lay.pack(N, vals, terms=terms)
    assert vec.shape == (N + 2 * N * terms,)
    base = lay.nblocks * N
    for b, nm in zip(lay.term_blocks(), lay.per_term, strict=True):
        for i in range(N):
            for k in range(terms):
                assert vec[base + (b * N + i) * terms + k] == vals[nm][i, k]
    back = lay.unpack(N, vec, terms=terms)
    for nm in vals:
        np.testing.assert_array_equal(back[nm], vals[nm])


def test_bad_layouts_and_values_are_refused():
    with pytest.raises(ValueError, match="unique"):
        Layout(per_joint=("a",), scalars=("a",))
    with pytest.raises(ValueError, match="not both"):
        Layout(scalars=("s",), per_term=("p",))
    lay = Layout(per_joint=("a",), scalars=("s",))
    with pytest.raises(ValueError, match=r"missing \['s'\]"):
        lay.pack(N, {"a": np.zeros(N)})
    with pytest.raises(ValueError, match=r"unknown \['z'\]"):
        lay.pack(N, {"a": np.zeros(N), "s": 1.0, "z": 2.0})
    with pytest.raises(ValueError, match="'a' needs 3 values, got 2"):
        lay.pack(N, {"a": np.zeros(2), "s": 1.0})
    with pytest.raises(ValueError, match="has 4 entries"):
        lay.unpack(N, np.zeros(5))


def test_sum_of_sines_vector_and_its_evaluation():
    """Reference.sines packs through SINES_PARAMS, and the kernel that reads it gives the sum
    of sines and its three derivatives, written out in numpy (2 terms, per-joint values)."""
    off = np.array([0.1, -0.2, 0.3])
    amp = np.array([[0.5, 0.1], [0.2, 0.05], [0.4, 0.3]])
    f = np.array([[0.5, 1.7], [0.3, 2.0], [0.8, 0.1]])
    ph = np.array([[0.0, 1.0], [0.5, -0.3], [1.5, 2.5]])
    ref = Reference.sines(offset=off, amplitude=amp, frequency_hz=f, phase=ph)
    _, ip, fp, _ = ref.compile()
    got = SINES_PARAMS.unpack(N, fp, terms=2)
    np.testing.assert_array_equal(got["offset"], off)
    np.testing.assert_array_equal(got["amplitude"], amp)
    np.testing.assert_array_equal(got["omega"], 2 * math.pi * f)
    np.testing.assert_array_equal(got["phase"], ph)
    t = np.array([0.0, 0.37, 2.9])
    w = 2 * math.pi * f
    arg = w[None] * t[:, None, None] + ph[None]
    s, c = np.sin(arg), np.cos(arg)
    expect = [off + (amp * s).sum(-1), (amp * w * c).sum(-1), -(amp * w**2 * s).sum(-1),
              -(amp * w**3 * c).sum(-1)]
    x = ref.evaluate(t)
    for r in range(4):
        np.testing.assert_allclose(x[:, r], expect[r], rtol=1e-13, atol=1e-13)
