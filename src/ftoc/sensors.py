"""Joint position sensors: incremental encoder quantisation (Section V's E40H6-5000 encoders).

The test bench of Section V measures each joint with an Autonics E40H6-5000-3-V-5 rotary
incremental encoder: 5000 pulses per revolution on each of two channels in quadrature.
Decoding both edges of both channels ("x4" quadrature decoding, what a DAQ counter such as
the PCIe-6363 of the paper does in its X4 mode) gives 4 x 5000 = 20000 counts per
revolution, a resolution of 2 pi / 20000 = 3.14e-4 rad = 0.018 deg.  This is the default
here; ``counts_per_rev`` sets any other decoding (x1: 5000, x2: 10000) per joint.

An incremental counter counts whole increments from its zero (the position at which it was
reset, ``zero``), so the position it reports is the count *below* the true angle:

    y = zero + delta floor((x - zero) / delta),    delta = 2 pi / counts_per_rev     (floor)

with ``rounding = "nearest"`` as an option (y = zero + delta round(...), a centred
quantiser: error within half a count).  The error of ``floor`` lies in (-delta, 0], of
``nearest`` in [-delta/2, delta/2].

Noise and quantisation.  ``order = "noise_then_quantise"`` (the default) quantises the
noisy angle: the measurement noise then models a physical disturbance of the angle the
encoder sees (vibration, backlash), and every measurement lies on the count grid.
``order = "quantise_then_noise"`` adds the noise to the counted position (an analogue
channel after the counter, or a Simulink-style noise block after the quantiser): the
measurements are then off the grid by the noise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ftoc._jit import kernel
from ftoc.errors import ScenarioError
from ftoc.layout import Layout
from ftoc.schema import Table, field_names, read_fields

#: counts per revolution of the E40H6-5000 with x4 quadrature decoding
E40H6_5000_X4 = 20000

ROUNDINGS = ("floor", "nearest")
ORDERS = ("noise_then_quantise", "quantise_then_noise")

#: the packed encoder vector: per joint the count width delta (rad; 0 = not quantised) and
#: the counter's zero (rad); then the rounding (0 floor, 1 nearest) and the order (0 noise
#: then quantise, 1 quantise then noise)
ENCODER_PARAMS = Layout(per_joint=("delta", "zero"), scalars=("rounding", "order"))
E_DELTA, E_ZERO = ENCODER_PARAMS.blocks()
E_ROUNDING, E_ORDER = ENCODER_PARAMS.scalar_index()
_ENB = ENCODER_PARAMS.nblocks
_ENS = len(ENCODER_PARAMS.scalars)


@dataclass(frozen=True)
class Encoder:
    """Incremental encoders on the joints (module docstring).

    Parameters
    ----------
    counts_per_rev : counts per revolution after decoding, a positive integer per joint
        (default 20000: 5000 pulses, x4 quadrature); ``inf`` for an unquantised joint.
    zero : the position (rad) at which each counter reads zero (default 0).
    rounding : ``"floor"`` (an incremental counter: the count below) or ``"nearest"``.
    order : ``"noise_then_quantise"`` or ``"quantise_then_noise"``.

    Scenario keys: the table ``[plant.encoder]`` (``Plant.encoder``; sampled timing), with
    ``counts_per_rev``, ``zero``, ``rounding``, ``order``; the errors name them.
    """

    counts_per_rev: float | Sequence[float] = E40H6_5000_X4
    zero: float | Sequence[float] = 0.0
    rounding: str = field(default="floor", metadata={"options": ROUNDINGS})
    order: str = field(default="noise_then_quantise", metadata={"options": ORDERS})

    @classmethod
    def quadrature(cls, pulses_per_rev: int = 5000, decoding: int = 4, **kw) -> Encoder:
        """An encoder of ``pulses_per_rev`` lines decoded x1, x2 or x4."""
        if decoding not in (1, 2, 4):
            raise ScenarioError(f"plant.encoder.decoding must be 1, 2 or 4, got {decoding!r}",
                                key="plant.encoder.decoding")
        return cls(counts_per_rev=pulses_per_rev * decoding, **kw)

    @classmethod
    def from_dict(cls, d: Mapping | Table) -> Encoder:
        """The ``[plant.encoder]`` table (the inverse of :meth:`to_dict`)."""
        t = Table(d, "plant.encoder").only(field_names(cls))
        return cls(**read_fields(t, cls))

    def _arrays(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(delta, zero)`` per joint, checked (errors name ``plant.encoder.*``)."""
        k = "plant.encoder.counts_per_rev"
        c = np.asarray(self.counts_per_rev, dtype=float)
        c = np.full(n, float(c)) if c.ndim == 0 else c
        if c.shape != (n,):
            raise ScenarioError(f"{k} must be a scalar or {n} values, got "
                                f"{self.counts_per_rev}", key=k)
        if np.any(np.isnan(c)) or np.any(c <= 0):
            raise ScenarioError(f"{k} must be a positive integer (or inf), got "
                                f"{self.counts_per_rev}", key=k)
        fin = np.isfinite(c)
        if np.any(c[fin] != np.floor(c[fin])):
            raise ScenarioError(f"{k} must be a positive integer (whole counts), got "
                                f"{self.counts_per_rev}", key=k)
        z = np.asarray(self.zero, dtype=float)
        z = np.full(n, float(z)) if z.ndim == 0 else z
        if z.shape != (n,) or not np.all(np.isfinite(z)):
            raise ScenarioError(f"plant.encoder.zero must be finite, a scalar or {n} values, "
                                f"got {self.zero}", key="plant.encoder.zero")
        if self.rounding not in ROUNDINGS:
            raise ScenarioError(f"plant.encoder.rounding must be one of {ROUNDINGS}, got "
                                f"{self.rounding!r}", key="plant.encoder.rounding")
        if self.order not in ORDERS:
            raise ScenarioError(f"plant.encoder.order must be one of {ORDERS}, got "
                                f"{self.order!r}", key="plant.encoder.order")
        return np.where(fin, 2.0 * math.pi / np.where(fin, c, 1.0), 0.0), z

    def validate(self, n: int) -> None:
        """Check the values for ``n`` joints."""
        self._arrays(n)

    def compile(self, n: int) -> np.ndarray:
        delta, z = self._arrays(n)
        return ENCODER_PARAMS.pack(n, {"delta": delta, "zero": z,
                                       "rounding": float(ROUNDINGS.index(self.rounding)),
                                       "order": float(ORDERS.index(self.order))})

    def resolution(self, n: int) -> np.ndarray:
        """The count width delta per joint (rad; 0 for an unquantised joint)."""
        return ENCODER_PARAMS.unpack(n, self.compile(n))["delta"].copy()

    def to_dict(self) -> dict:
        c = np.asarray(self.counts_per_rev, dtype=float)
        z = np.asarray(self.zero, dtype=float)
        return {"counts_per_rev": float(c) if c.ndim == 0 else c.tolist(),
                "zero": float(z) if z.ndim == 0 else z.tolist(),
                "rounding": self.rounding, "order": self.order}


# --- compiled kernels ----------------------------------------------------------------------
@kernel
def quantise(ep, i, x):  # pragma: no cover - compiled
    """Joint i's encoder reading of the angle x (``ep`` laid out by ENCODER_PARAMS)."""
    n = (ep.shape[0] - _ENS) // _ENB
    d = ep[E_DELTA * n + i]
    if d == 0.0:
        return x
    z = ep[E_ZERO * n + i]
    r = (x - z) / d
    k = math.floor(r) if ep[_ENB * n + E_ROUNDING] == 0.0 else math.floor(r + 0.5)
    return z + k * d


@kernel
def measure(ep, q, noise, y):  # pragma: no cover - compiled
    """The measured positions y (n) of the true positions q with the noise sample ``noise``.

    ``y = Q(q + noise)`` or ``y = Q(q) + noise`` (``order``); Q the encoder of each joint.
    """
    n = q.shape[0]
    after = ep[_ENB * n + E_ORDER] != 0.0
    for i in range(n):
        if after:
            y[i] = quantise(ep, i, q[i]) + noise[i]
        else:
            y[i] = quantise(ep, i, q[i] + noise[i])
