"""Extended state observers: the switching NESO of eqs. (17)-(18) and the linear ESO.

With y the measured position, x~1 = y - x^1, and the nominal model's
F(x1, x2) = -M0^-1 (C0 x2 + G0), H = M0^-1 (eq. 15, sign as in eq. 2):

    x^1' = x^2 + 3 gamma g(x~1)
    x^2' = F(y, x^2) + H(y) u + x^3 + 3 gamma^2 g(x~1)                          (17)
    x^3' = gamma^3 g(x~1)

    g(x~) = 0.5 (x~ + |x~|^lambda sign(x~))  if |x~| > eps,   x~  otherwise.   (18)

The input ``u`` is the saturated command ``sat(u)``: the controller knows its actuators'
limits but not their loss of efficiency, which therefore shows up in x3.  With
``eps = inf`` the switch never fires and the NESO is the linear ESO.  In continuous timing
the simulator integrates these equations with the plant (RK4); in sampled timing it steps them
once per period by forward Euler (what a digital implementation does).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ftoc._jit import kernel, kernel_inline, static_kind
from ftoc.checks import vector
from ftoc.errors import ScenarioError
from ftoc.layout import Layout
from ftoc.robots.model import cholesky_solve
from ftoc.schema import Table, field_names, read_fields

#: the NESO's parameter vector: per-joint bandwidth, switching threshold, exponent
NESO_PARAMS = Layout(per_joint=("gamma", "eps", "lam"))
GAMMA, EPS, LAM = NESO_PARAMS.blocks()

#: how a sampled controller steps the observer over a sample (:mod:`ftoc.discrete`); the
#: kind tags of ``ftoc.discrete`` are the indices
DISCRETISATIONS = ("euler", "rk4", "zoh")


@kernel
def g_fal(x, lam, eps):  # pragma: no cover - compiled
    """The switching function of eq. (18), with the sign-preserving power of eq. (3)."""
    if abs(x) > eps:
        return 0.5 * (x + math.copysign(abs(x) ** lam, x))
    return x


@kernel_inline
def eso_derivative(op, y, xh, usat, M0, C0, G0, L, rhs, acc, dxh):  # pragma: no cover
    """Observer right-hand side of eq. (17) into dxh (3n), given M0(y), C0(y, x^2), G0(y).

    ``op`` is laid out by :data:`NESO_PARAMS`.
    """
    n = y.shape[0]
    for i in range(n):
        s = usat[i] - G0[i]
        for j in range(n):
            s -= C0[i, j] * xh[n + j]
        rhs[i] = s
    ok = cholesky_solve(M0, rhs, L, acc)
    for i in range(n):
        gam = op[GAMMA * n + i]
        g = g_fal(y[i] - xh[i], op[LAM * n + i], op[EPS * n + i])
        dxh[i] = xh[n + i] + 3.0 * gam * g
        dxh[n + i] = acc[i] + xh[2 * n + i] + 3.0 * gam * gam * g
        dxh[2 * n + i] = gam * gam * gam * g
    return ok


#: observer kinds of a loop (``LoopModel.obs_kind``): none (BC, FBCST, PPC) or the NESO
OBS_NONE, OBS_NESO = 0, 1


@static_kind
@kernel_inline
def observer_derivative(kind, op, y, xh, usat, M0, C0, G0, L, rhs, acc, dxh):
    # pragma: no cover - compiled
    """The observer's derivative into ``dxh`` (:func:`eso_derivative` for :data:`OBS_NESO`,
    nothing for :data:`OBS_NONE`).  Given a :class:`ftoc._jit.Kind`, compiled code keeps
    that branch only: a loop without observer does not compile the NESO.  Returns False if
    the nominal mass matrix was not positive definite."""
    if kind == OBS_NONE:
        return True
    return eso_derivative(op, y, xh, usat, M0, C0, G0, L, rhs, acc, dxh)


@dataclass(frozen=True)
class NESO:
    """Switching nonlinear extended state observer, eqs. (17)-(18).

    Parameters
    ----------
    gamma : bandwidth (> 0), scalar or per joint; Gamma = [3 gamma, 3 gamma^2, gamma^3].
    eps : switching threshold on |x~1| in rad (> 0; ``inf`` gives the linear ESO).
    lam : exponent lambda of eq. (18), 0 < lambda < 1.
    discretisation : how a *sampled* controller advances the observer over a sample:
        ``"euler"`` (forward Euler, the default), ``"rk4"`` or ``"zoh"``
        (:mod:`ftoc.discrete`, docs/digital.md).  Continuous timing integrates (17) with
        the plant and refuses anything but the default.
    rate : observer substeps per controller period (an integer >= 1, the NESO rate m;
        sampled timing only).
    """

    gamma: float | Sequence[float] = 500.0
    eps: float | Sequence[float] = 2.8
    lam: float | Sequence[float] = 0.91
    discretisation: str = field(default="euler", metadata={"options": DISCRETISATIONS})
    rate: int = 1

    @property
    def is_default_step(self) -> bool:
        """True for one forward-Euler step per sample (the sampled loop's historical path)."""
        return self.discretisation == "euler" and self.rate == 1

    @classmethod
    def from_dict(cls, d: Mapping | Table, base: NESO | None = None) -> NESO:
        """The ``[controller.observer]`` table (the inverse of :meth:`to_dict`): ``type =
        "neso"`` (the default) or ``"linear"`` (:func:`LinearESO`: ``gamma`` only), the
        other keys taken from ``base`` (default: the class defaults)."""
        path = "controller.observer"
        t = Table(d, path).only(("type", *field_names(cls)))
        typ = t.string("type", "neso", options=("neso", "linear"))
        kw = read_fields(t, cls)
        base = cls() if base is None else base
        if typ == "linear":
            for k in ("eps", "lam"):
                if k in kw:
                    t.fail(f"{path}.{k} is not used with {path}.type = 'linear' (the linear "
                           f"ESO never switches)", k)
            return LinearESO(gamma=kw.pop("gamma", base.gamma), **kw)
        return replace(base, **kw)

    def _arrays(self, n: int) -> dict[str, np.ndarray]:
        """The checked parameters (errors name ``controller.observer.*``)."""
        p = "controller.observer"
        if not isinstance(self.discretisation, str) or \
                self.discretisation not in DISCRETISATIONS:
            raise ScenarioError(f"{p}.discretisation must be one of {DISCRETISATIONS}, got "
                                f"{self.discretisation!r}", key=f"{p}.discretisation")
        r = self.rate
        if (isinstance(r, bool) or not isinstance(r, int | float | np.integer | np.floating)
                or not math.isfinite(r) or int(r) != r or r < 1):
            raise ScenarioError(f"{p}.rate must be an integer >= 1 (substeps per controller "
                                f"period), got {r!r}", key=f"{p}.rate")
        g = vector(f"{p}.gamma", self.gamma, n, positive=True)
        e = vector(f"{p}.eps", self.eps, n, positive=True, allow_inf=True)
        lam = vector(f"{p}.lam", self.lam, n, positive=True)
        if np.any(lam >= 1.0):
            raise ScenarioError(f"{p}.lam must satisfy 0 < lam < 1, got {self.lam}",
                                key=f"{p}.lam")
        return {"gamma": g, "eps": e, "lam": lam}

    def validate(self, n: int) -> None:
        """Check the values for ``n`` joints."""
        self._arrays(n)

    def compile(self, n: int) -> np.ndarray:
        return NESO_PARAMS.pack(n, self._arrays(n))

    def to_dict(self) -> dict:
        def plain(v):
            a = np.asarray(v, dtype=float)
            return float(a) if a.ndim == 0 else a.tolist()
        return {"type": "neso", "gamma": plain(self.gamma), "eps": plain(self.eps),
                "lam": plain(self.lam), "discretisation": self.discretisation,
                "rate": int(self.rate)}


def LinearESO(gamma: float | Sequence[float] = 500.0, discretisation: str = "euler",
              rate: int = 1) -> NESO:
    """The linear ESO: the NESO with a switching threshold that is never crossed."""
    return NESO(gamma=gamma, eps=math.inf, lam=0.5, discretisation=discretisation, rate=rate)
