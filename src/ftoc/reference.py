"""Desired joint trajectories xd(t) with analytic derivatives up to the third.

Two compiled kinds:

* ``SINES``: per joint ``xd_i(t) = offset_i + sum_k A_ik sin(w_ik t + phi_ik)``; the paper's
  Section IV reference is one such sum (:meth:`Reference.paper`).
* ``TABLE``: a user callable returning xd and its three derivatives, tabulated on the
  simulator's half-step grid (every RK4 stage time is a grid point: no interpolation).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from ftoc._jit import kernel_inline
from ftoc.errors import ScenarioError
from ftoc.layout import Layout
from ftoc.schema import Table

REF_SINES = 0
REF_TABLE = 1

#: the sum of sines' parameter vector: the offset per joint, then amplitude, angular
#: frequency (rad/s) and phase of each of the K terms per joint (joint-major)
SINES_PARAMS = Layout(per_joint=("offset",), per_term=("amplitude", "omega", "phase"))
(OFFSET,) = SINES_PARAMS.blocks()
AMPLITUDE, OMEGA, PHASE = SINES_PARAMS.term_blocks()
_NB = SINES_PARAMS.nblocks
#: the integer parameter vector: the number of terms K
IP_TERMS = 0


@kernel_inline
def reference_eval(kind, ip, fp, tab, t, h, out):  # pragma: no cover - compiled
    """Write xd, xd', xd'', xd''' at time t (half-step index h) into rows 0..3 of ``out``."""
    n = out.shape[1]
    if kind == REF_SINES:  # fp laid out by SINES_PARAMS
        K = ip[IP_TERMS]
        base = _NB * n
        for i in range(n):
            x0 = fp[OFFSET * n + i]
            x1 = 0.0
            x2 = 0.0
            x3 = 0.0
            for k in range(K):
                A = fp[base + (AMPLITUDE * n + i) * K + k]
                w = fp[base + (OMEGA * n + i) * K + k]
                ph = fp[base + (PHASE * n + i) * K + k]
                s = math.sin(w * t + ph)
                c = math.cos(w * t + ph)
                x0 += A * s
                x1 += A * w * c
                x2 -= A * w * w * s
                x3 -= A * w * w * w * c
            out[0, i] = x0
            out[1, i] = x1
            out[2, i] = x2
            out[3, i] = x3
    else:
        for r in range(4):
            for i in range(n):
                out[r, i] = tab[h, r, i]


class Reference:
    """A desired joint trajectory with derivatives up to the third (immutable).

    Use :meth:`sines` / :meth:`paper` for the analytic sum-of-sines form and
    :meth:`from_callable` for anything else.
    """

    def __init__(self, kind: int, n: int, fparams=None, K: int = 0, func=None, spec=None):
        self.kind = kind
        self.n = n
        self._fp = fparams
        self._K = K
        self.func = func
        self._spec = spec

    @classmethod
    def sines(cls, offset: Sequence[float], amplitude, frequency_hz, phase=None,
              unit: str = "rad") -> Reference:
        """Sum of sines per joint.

        Parameters
        ----------
        offset : (n,) constant part of each joint's reference, in ``unit``.
        amplitude : (n, K) amplitudes in ``unit`` (a (n,) vector means K = 1; a scalar, the
            same single term on every joint).
        frequency_hz : (n, K) frequencies in Hz (> 0), or a scalar for all terms.
        phase : (n, K) phases in rad (inside the sine), default 0.
        unit : ``"rad"`` or ``"deg"``: the unit of ``offset`` and ``amplitude``.
        """
        if unit not in ("rad", "deg"):
            raise ScenarioError(f"reference.unit must be 'rad' or 'deg', got {unit!r}",
                                key="reference.unit")
        off = np.asarray(offset, dtype=float)
        if off.ndim != 1:
            raise ScenarioError(f"reference.offset must be a 1-D vector, got shape "
                                f"{off.shape}", key="reference.offset")
        n = off.shape[0]
        amp = np.asarray(amplitude, dtype=float)
        if amp.ndim == 0:  # one amplitude for every joint, one term
            amp = np.full((n, 1), float(amp))
        if amp.ndim == 1:
            amp = amp.reshape(n, 1) if amp.shape[0] == n else amp
        if amp.ndim != 2 or amp.shape[0] != n:
            raise ScenarioError(f"reference.amplitude must have shape ({n}, K), got "
                                f"{amp.shape}", key="reference.amplitude")
        K = amp.shape[1]

        def full(name, v, default):
            a = np.asarray(default if v is None else v, dtype=float)
            if a.ndim == 0:
                a = np.full((n, K), float(a))
            elif a.ndim == 1 and a.shape[0] == n:
                a = np.repeat(a.reshape(n, 1), K, axis=1)
            if a.shape != (n, K):
                raise ScenarioError(f"reference.{name} must have shape ({n}, {K}), got "
                                    f"{a.shape}", key=f"reference.{name}")
            return a

        f = full("frequency_hz", frequency_hz, 0.0)
        ph = full("phase", phase, 0.0)
        for name, a in (("offset", off), ("amplitude", amp), ("frequency_hz", f),
                        ("phase", ph)):
            if not np.all(np.isfinite(a)):
                raise ScenarioError(f"reference.{name} must be finite",
                                    key=f"reference.{name}")
        if np.any(f < 0):
            raise ScenarioError("reference.frequency_hz must be >= 0",
                                key="reference.frequency_hz")
        scale = math.pi / 180.0 if unit == "deg" else 1.0
        fp = SINES_PARAMS.pack(n, {"offset": off * scale, "amplitude": amp * scale,
                                   "omega": 2 * math.pi * f, "phase": ph}, terms=K)
        spec = {"type": "sines", "unit": unit, "offset": off.tolist(),
                "amplitude": amp.tolist(), "frequency_hz": f.tolist(), "phase": ph.tolist()}
        return cls(REF_SINES, n, fparams=fp, K=K, spec=spec)

    @classmethod
    def from_dict(cls, d: Mapping | Table, n: int) -> Reference:
        """The ``[reference]`` table of a robot of ``n`` joints (the inverse of
        :meth:`to_dict`): ``type = "sines"`` (the default) with ``offset`` (one per joint),
        ``amplitude``, ``frequency_hz``, ``phase`` and ``unit``."""
        t = Table(d, "reference")
        typ = t.string("type", "sines")
        if typ == "callable":
            t.fail("reference.type = 'callable' cannot be loaded: the run used a Python "
                   "function for its reference, which a file cannot hold", "type")
        if typ != "sines":
            t.string("type", options=("sines",))
        t.only(("type", "unit", "offset", "amplitude", "frequency_hz", "phase"))
        offset = t.vector("offset")
        if len(offset) != n:
            t.fail(f"reference.offset must have {n} entries (one per joint), got "
                   f"{len(offset)}", "offset")
        return cls.sines(offset=offset, amplitude=t.array("amplitude"),
                         frequency_hz=t.array("frequency_hz"), phase=t.array("phase", None),
                         unit=t.string("unit", "rad", options=("rad", "deg")))

    @classmethod
    def paper(cls, frequency_hz: float = 0.5) -> Reference:
        """Section IV: xd = [45 sin(wt), 22.5 sin(wt + 0.5) + 30, 30 sin(wt + 0.5) + 45] deg."""
        return cls.sines(offset=[0.0, 30.0, 45.0], amplitude=[[45.0], [22.5], [30.0]],
                         frequency_hz=frequency_hz, phase=[[0.0], [0.5], [0.5]], unit="deg")

    @classmethod
    def from_callable(cls, func: Callable, n: int) -> Reference:
        """``func(t) -> (xd, xd', xd'', xd''')``, each (len(t), n) in rad, for a 1-D array t."""
        if not callable(func):
            raise TypeError("Reference.from_callable: func must be callable")
        return cls(REF_TABLE, n, func=func, spec={"type": "callable", "func": repr(func),
                                                  "repeatable": False})

    def compile(self, t_grid: np.ndarray | None = None):
        """Return ``(kind, iparams, fparams, table)`` for :func:`reference_eval`."""
        if self.kind == REF_SINES:
            ip = np.zeros(IP_TERMS + 1, dtype=np.int64)
            ip[IP_TERMS] = self._K
            return (REF_SINES, ip, self._fp,
                    np.zeros((1, 4, self.n)))
        if t_grid is None:
            raise ValueError("a tabulated reference needs the simulation grid")
        vals = self.func(np.asarray(t_grid, dtype=float))
        tab = np.stack([np.asarray(v, dtype=float).reshape(len(t_grid), self.n) for v in vals],
                       axis=1)
        if tab.shape != (len(t_grid), 4, self.n):
            raise ValueError("reference callable must return 4 arrays of shape (len(t), n)")
        if not np.all(np.isfinite(tab)):
            raise ValueError("reference callable returned non-finite values")
        return REF_TABLE, np.zeros(1, dtype=np.int64), np.zeros(1), np.ascontiguousarray(tab)

    def evaluate(self, t) -> np.ndarray:
        """Return array (len(t), 4, n): xd and its first three derivatives at times t."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        kind, ip, fp, tab = self.compile(t)
        out = np.empty((len(t), 4, self.n))
        buf = np.empty((4, self.n))
        for k, tk in enumerate(t):
            reference_eval(kind, ip, fp, tab, tk, k if kind == REF_TABLE else 0, buf)
            out[k] = buf
        return out

    def to_dict(self) -> dict:
        return dict(self._spec)
