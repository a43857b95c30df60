"""Time-varying output constraints and the transformation of eqs. (9)-(14), (24)-(27).

The tracking error e = x1 - xd (eq. 6) of joint i must stay inside lower and upper bounds
``el(t) < e(t) < eu(t)`` with ``el < 0 < eu`` (eqs. 7-8).  With s = e / eu and
eta = el / eu, the transformation (9) with T(z, eta) = (e^z + eta e^-z) / (e^z + e^-z)
has the inverse

    z = T^-1(s, eta) = 0.5 ln((s - eta) / (1 - s)) = 0.5 ln((e - el) / (eu - e)),       (11)

which is finite exactly when the error is inside its bounds.  Differentiating (eq. 14, in the
general case of time-varying, asymmetric bounds; the printed eq. (24) is garbled, see
``docs/reproduction.md``) gives ``z' = Phi x2 + Psi`` with, per joint,

    Phi  = 0.5 (1 / (e - el) + 1 / (eu - e)),
    Psi  = -Phi xd' + Psi0,   Psi0 = -0.5 (el' / (e - el) + eu' / (eu - e)).

For symmetric bounds (el = -eu) this is Phi = (1/eu) / (1 - s^2), z = atanh(s).

Bounds are evaluated by compiled kernels from a small parameter vector (kind ``EXPONENTIAL``:
rho(t) = (rho0 - rho_inf) exp(-l t) + rho_inf per side, eq. of Section IV) or from a table on
the simulator's half-step grid (kind ``TABLE``: user-supplied bounds, exact at every
integration stage, no interpolation).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from ftoc._jit import kernel, kernel_inline
from ftoc.errors import ScenarioError
from ftoc.layout import Layout
from ftoc.schema import Table, field_names

FUNNEL_EXPONENTIAL = 0
FUNNEL_TABLE = 1

#: the exponential funnel's parameter vector: rho0, rho_inf, rate of the lower side, then of
#: the upper side (one entry per joint each)
FUNNEL_PARAMS = Layout(per_joint=("rho0_lower", "rho_inf_lower", "rate_lower",
                                  "rho0_upper", "rho_inf_upper", "rate_upper"))
RHO0_L, RINF_L, RATE_L, RHO0_U, RINF_U, RATE_U = FUNNEL_PARAMS.blocks()


# --- transformation kernels (scalar, per joint) --------------------------------------------
@kernel
def T_map(z, eta):  # pragma: no cover - compiled
    """T(z, eta) = (e^z + eta e^-z) / (e^z + e^-z): maps R onto (eta, 1) (eq. 9)."""
    # Written with tanh for overflow safety: T = (1 + eta)/2 + (1 - eta)/2 tanh(z).
    return 0.5 * (1.0 + eta) + 0.5 * (1.0 - eta) * math.tanh(z)


@kernel
def T_inv(s, eta):  # pragma: no cover - compiled
    """z = T^-1(s, eta) = 0.5 ln((s - eta) / (1 - s)) for eta < s < 1 (eq. 11)."""
    return 0.5 * math.log((s - eta) / (1.0 - s))


@kernel
def transform(e, el, eu, eld, eud):  # pragma: no cover - compiled
    """Return ``(z, Phi, Psi0)`` for error e inside (el, eu) with bound rates eld, eud.

    ``z' = Phi (x2 - xd') + Psi0``, i.e. Psi = Psi0 - Phi xd' in the paper's eq. (24).
    """
    a = e - el
    b = eu - e
    z = 0.5 * math.log(a / b)
    phi = 0.5 * (1.0 / a + 1.0 / b)
    psi0 = -0.5 * (eld / a + eud / b)
    return z, phi, psi0


@kernel
def guard_error(e, el, eu, margin):  # pragma: no cover - compiled
    """Keep e at least ``margin * (eu - el)`` inside the bounds.

    Returns ``(e_used, guarded)``: the error fed to the transformation and whether it was moved.
    A measured error (with noise) may leave the bounds while the true error is inside; moving
    it keeps z, Phi and the torque finite.  The simulator counts every guarded evaluation.
    """
    w = margin * (eu - el)
    lo = el + w
    hi = eu - w
    if e < lo:
        return lo, True
    if e > hi:
        return hi, True
    if not (e == e):  # NaN passes through, to be caught by the loop
        return e, False
    return e, False


# --- bound evaluation kernels --------------------------------------------------------------
@kernel_inline
def funnel_eval(kind, fp, tab, t, h, out):  # pragma: no cover - compiled
    """Evaluate lower and upper bounds with two derivatives at time t (half-step index h).

    ``out`` has shape (6, n): rows el, el', el'', eu, eu', eu''.
    """
    n = out.shape[1]
    if kind == FUNNEL_EXPONENTIAL:
        # fp laid out by FUNNEL_PARAMS
        lam_last = np.nan
        decay = 0.0
        for side in range(2):
            sgn = -1.0 if side == 0 else 1.0
            b_r0 = RHO0_L if side == 0 else RHO0_U
            b_ri = RINF_L if side == 0 else RINF_U
            b_lam = RATE_L if side == 0 else RATE_U
            for i in range(n):
                r0 = fp[b_r0 * n + i]
                ri = fp[b_ri * n + i]
                lam = fp[b_lam * n + i]
                if lam != lam_last:  # bounds usually share one rate: one exp per rate
                    decay = math.exp(-lam * t)
                    lam_last = lam
                ex = (r0 - ri) * decay
                out[3 * side, i] = sgn * (ex + ri)
                out[3 * side + 1, i] = -sgn * lam * ex
                out[3 * side + 2, i] = sgn * lam * lam * ex
    else:
        for r in range(6):
            for i in range(n):
                out[r, i] = tab[h, r, i]


# --- configuration objects -----------------------------------------------------------------
def _vec(name: str, value, n: int | None) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        if n is None:
            arr = arr.reshape(1)
        else:
            arr = np.full(n, float(arr))
    if arr.ndim != 1:
        raise ScenarioError(f"{name} must be a scalar or a 1-D vector, got shape {arr.shape}",
                            key=name)
    if n is not None and arr.shape[0] not in (1, n):
        raise ScenarioError(f"{name} must have {n} entries (one per joint), got "
                            f"{arr.shape[0]}", key=name)
    if n is not None and arr.shape[0] == 1:
        arr = np.full(n, arr[0])
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{name} must be finite, got {value}", key=name)
    return arr


@dataclass(frozen=True)
class ExponentialBound:
    """One side of a funnel: rho(t) = (rho0 - rho_inf) exp(-rate t) + rho_inf (> 0).

    For the upper side the bound is +rho(t); for the lower side it is -rho(t).
    ``rho0``, ``rho_inf`` (> 0) and ``rate`` (>= 0) are scalars or per-joint sequences.
    """

    rho0: float | Sequence[float]
    rho_inf: float | Sequence[float]
    rate: float | Sequence[float]

    def arrays(self, n: int, side: str) -> dict[str, np.ndarray]:
        """``{"rho0", "rho_inf", "rate"}`` for ``n`` joints, checked (errors name
        ``funnel.<side>.<key>``): what :meth:`Funnel.compile` packs."""
        return self._checked(n, side)

    def _checked(self, n: int, side: str) -> dict[str, np.ndarray]:
        r0 = _vec(f"funnel.{side}.rho0", self.rho0, n)
        ri = _vec(f"funnel.{side}.rho_inf", self.rho_inf, n)
        lam = _vec(f"funnel.{side}.rate", self.rate, n)
        if np.any(r0 <= 0):
            raise ScenarioError(f"funnel.{side}.rho0 must be > 0, got {self.rho0}",
                                key=f"funnel.{side}.rho0")
        if np.any(ri <= 0):
            raise ScenarioError(f"funnel.{side}.rho_inf must be > 0, got {self.rho_inf}",
                                key=f"funnel.{side}.rho_inf")
        if np.any(lam < 0):
            raise ScenarioError(f"funnel.{side}.rate must be >= 0, got {self.rate}",
                                key=f"funnel.{side}.rate")
        return {"rho0": r0, "rho_inf": ri, "rate": lam}

    def validate(self, n: int, side: str) -> None:
        """Check the values for ``n`` joints (errors name ``funnel.<side>.<key>``)."""
        self._checked(n, side)

    @classmethod
    def from_dict(cls, d: Mapping | Table, side: str = "upper") -> ExponentialBound:
        """The ``[funnel.<side>]`` table (the inverse of :meth:`to_dict`): ``rho0``,
        ``rho_inf`` and ``rate``, each a number or one per joint."""
        t = Table(d, f"funnel.{side}").only(field_names(cls))
        return cls(**{k: t.array(k, max_depth=1) for k in field_names(cls)})

    def to_dict(self) -> dict:
        return {"rho0": _jsonable(self.rho0), "rho_inf": _jsonable(self.rho_inf),
                "rate": _jsonable(self.rate)}


def _jsonable(v):
    arr = np.asarray(v, dtype=float)
    return float(arr) if arr.ndim == 0 else arr.tolist()


class Funnel:
    """Lower and upper error bounds per joint, with first and second time derivatives.

    Build one with :meth:`exponential` (the paper's form, symmetric or asymmetric) or
    :meth:`from_callable` (user-supplied bounds).  Python-level methods evaluate the bounds
    and the transformation with the same compiled kernels the simulator uses.
    """

    def __init__(self, kind: int, lower=None, upper=None, func: Callable | None = None,
                 n: int | None = None):
        self.kind = kind
        self.lower = lower
        self.upper = upper
        self.func = func
        self.n = n

    # constructors
    @classmethod
    def exponential(cls, upper: ExponentialBound, lower: ExponentialBound | None = None,
                    ) -> Funnel:
        """Exponential bounds; ``lower=None`` mirrors the upper side (el = -eu)."""
        return cls(FUNNEL_EXPONENTIAL, lower=lower if lower is not None else upper, upper=upper)

    @classmethod
    def from_dict(cls, d: Mapping | Table) -> Funnel:
        """The ``[funnel]`` table (the inverse of :meth:`to_dict`): ``type =
        "exponential"`` (the default), ``[funnel.upper]`` and optionally ``[funnel.lower]``
        (mirrored from the upper side when absent)."""
        t = Table(d, "funnel")
        typ = t.string("type", "exponential")
        if typ == "callable":
            t.fail("funnel.type = 'callable' cannot be loaded: the run used a Python "
                   "function for its bounds, which a file cannot hold", "type")
        if typ != "exponential":
            t.string("type", options=("exponential",))
        t.only(("type", "upper", "lower"))
        upper = ExponentialBound.from_dict(t.table("upper"), "upper")
        lower = ExponentialBound.from_dict(t.table("lower"), "lower") if "lower" in t else None
        return cls.exponential(upper=upper, lower=lower)

    def validate(self, n: int) -> None:
        """Check the bounds for ``n`` joints (errors name ``funnel.*``), without compiling."""
        if self.kind == FUNNEL_EXPONENTIAL:
            self.upper.validate(n, "upper")
            self.lower.validate(n, "lower")
        elif self.n != n:
            raise ScenarioError(f"funnel has {self.n} joints, the robot {n}", key="funnel")

    @classmethod
    def paper(cls) -> Funnel:
        """Section IV: ebar(t) = 0.8 exp(-0.4 t) + 5e-3 rad on every joint, lower = -ebar."""
        return cls.exponential(ExponentialBound(rho0=0.805, rho_inf=5e-3, rate=0.4))

    @classmethod
    def from_callable(cls, func: Callable, n: int) -> Funnel:
        """User bounds: ``func(t) -> (el, el', el'', eu, eu', eu'')``, each of shape (len(t), n).

        ``t`` is a 1-D array; the simulator tabulates ``func`` on its half-step grid, where
        every integration stage falls, so no interpolation is involved.
        """
        if not callable(func):
            raise TypeError("Funnel.from_callable: func must be callable")
        return cls(FUNNEL_TABLE, func=func, n=n)

    # compiled form
    def compile(self, n: int, t_grid: np.ndarray | None = None):
        """Return ``(kind, fparams, table)`` for the kernels; tabulate user bounds on t_grid."""
        if self.kind == FUNNEL_EXPONENTIAL:
            fp = FUNNEL_PARAMS.pack(n, {f"{k}_{side}": v for side, b in
                                        (("lower", self.lower), ("upper", self.upper))
                                        for k, v in b.arrays(n, side).items()})
            return FUNNEL_EXPONENTIAL, fp, np.zeros((1, 6, n))
        if self.n != n:
            raise ScenarioError(f"funnel has {self.n} joints, the robot {n}", key="funnel")
        if t_grid is None:
            raise ValueError("a tabulated funnel needs the simulation grid")
        vals = cast(Callable, self.func)(np.asarray(t_grid, dtype=float))  # a TABLE has one
        tab = np.stack([np.asarray(v, dtype=float).reshape(len(t_grid), n) for v in vals],
                       axis=1)
        if tab.shape != (len(t_grid), 6, n):
            raise ValueError("funnel callable must return 6 arrays of shape (len(t), n)")
        if not np.all(np.isfinite(tab)):
            raise ValueError("funnel callable returned non-finite values")
        if np.any(tab[:, 0] >= 0) or np.any(tab[:, 3] <= 0):
            raise ValueError("funnel callable must give lower < 0 < upper at every time")
        return FUNNEL_TABLE, np.zeros(1), np.ascontiguousarray(tab)

    def bounds(self, t, n: int) -> np.ndarray:
        """Bounds at times t: array (len(t), 6, n) of el, el', el'', eu, eu', eu''."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        kind, fp, tab = self.compile(n, t)
        out = np.empty((len(t), 6, n))
        buf = np.empty((6, n))
        for k, tk in enumerate(t):
            funnel_eval(kind, fp, tab, tk, k if kind == FUNNEL_TABLE else 0, buf)
            out[k] = buf
        return out

    def to_dict(self) -> dict:
        if self.kind == FUNNEL_EXPONENTIAL:
            return {"type": "exponential", "upper": self.upper.to_dict(),
                    "lower": self.lower.to_dict()}
        return {"type": "callable", "func": repr(self.func), "repeatable": False}


def transform_error(e, el, eu, eld, eud) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised ``(z, Phi, Psi0)`` of :func:`transform` (Python convenience, same kernel)."""
    e, el, eu, eld, eud = np.broadcast_arrays(*(np.asarray(x, dtype=float)
                                                for x in (e, el, eu, eld, eud)))
    z = np.empty(e.shape)
    phi = np.empty(e.shape)
    psi0 = np.empty(e.shape)
    for idx in np.ndindex(e.shape):
        z[idx], phi[idx], psi0[idx] = transform(e[idx], el[idx], eu[idx], eld[idx], eud[idx])
    return z, phi, psi0
