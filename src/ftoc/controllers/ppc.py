"""Low-complexity prescribed-performance control (PPC) of Bechlioulis and Rovithakis.

C. P. Bechlioulis, G. A. Rovithakis, "A low-complexity global approximation-free control
scheme with prescribed performance for unknown pure feedback systems", Automatica 50(4),
1217-1226, 2014.  Its form for second-order (Euler-Lagrange) systems, per joint i:

    xi1 = (2 e - (eu + el)) / (eu - el),   e = x1 - xd            normalised error in (-1, 1)
    eps1 = T(xi1) = ln((1 + xi1) / (1 - xi1)),    alpha = -k1 eps1      (velocity demand)
    xi2 = (x2 - alpha) / rho2(t),  rho2(t) = (rho2_0 - rho2_inf) exp(-l2 t) + rho2_inf
    u = -k2 T(xi2)

with the funnel's bounds ``el(t) < e < eu(t)`` as the first performance function (for the
symmetric bounds of Section IV, ``xi1 = e / rho1``) and ``rho2`` the second one, on the
velocity error.  It needs no model, no observer and no derivative of the bounds: it is the
best-known peer of the paper's method for the same constraint problem.  Full-state feedback:
x1 is the measured position, x2 the measured velocity.  As in the original, there is no
feedforward of xd'.

If noise or a finite step pushes a normalised error to the edge of (-1, 1), it is kept
``guard`` inside it before the logarithm (``|xi| <= 1 - guard``); every such evaluation is
counted, as for FBCST.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ftoc._jit import kernel
from ftoc.controllers.common import Gain, LawConfig, plain, vector
from ftoc.errors import ScenarioError
from ftoc.layout import Layout

#: PPC's parameter vector
PPC_PARAMS = Layout(per_joint=("k1", "k2", "rho2_0", "rho2_inf", "l2"), scalars=("guard",))
PK1, PK2, RHO2_0, RHO2_INF, L2 = PPC_PARAMS.blocks()
(PGUARD,) = PPC_PARAMS.scalar_index()
_NB = PPC_PARAMS.nblocks
#: the kind tag of the dispatch kernel
CTRL_PPC = 3


@dataclass(frozen=True)
class PPC(LawConfig):
    """Low-complexity prescribed-performance controller (Bechlioulis and Rovithakis, 2014).

    Parameters
    ----------
    k1 : gain of the velocity demand alpha = -k1 T(xi1) (> 0, per joint), in rad/s.
    k2 : gain of the torque u = -k2 T(xi2) (> 0, per joint), in N.m.
    rho2_0, rho2_inf : initial and final width of the velocity-error bound rho2(t), rad/s
        (0 < rho2_inf <= rho2_0); rho2_0 must exceed the initial |x2 - alpha|.
    l2 : decay rate of rho2 (>= 0), 1/s.
    guard : normalised errors are kept within 1 - guard of the edge (0 < guard < 0.5).
    """

    k1: Gain = 5.0
    k2: Gain = 100.0
    rho2_0: Gain = 20.0
    rho2_inf: Gain = 2.0
    l2: Gain = 1.0
    guard: float = 1e-3
    kind: int = field(default=CTRL_PPC, init=False, repr=False)
    name: str = field(default="PPC", init=False, repr=False)

    def _arrays(self, n: int) -> dict:
        """The checked entries of :data:`PPC_PARAMS` (errors name ``controller.*``)."""
        vals = {k: vector(f"controller.{k}", getattr(self, k), n, positive=True)
                for k in ("k1", "k2", "rho2_0", "rho2_inf")}
        vals["l2"] = vector("controller.l2", self.l2, n, nonneg=True)
        if np.any(vals["rho2_inf"] > vals["rho2_0"]):
            raise ScenarioError(f"controller.rho2_inf must be <= controller.rho2_0, got "
                                f"{self.rho2_inf} > {self.rho2_0}", key="controller.rho2_inf")
        if not (0.0 < self.guard < 0.5):
            raise ScenarioError(f"controller.guard must satisfy 0 < guard < 0.5, got "
                                f"{self.guard}", key="controller.guard")
        return {**vals, "guard": self.guard}

    def validate(self, n: int) -> None:
        self._arrays(n)

    def compile(self, n: int) -> np.ndarray:
        return PPC_PARAMS.pack(n, self._arrays(n))

    def check_initial(self, q0, qd0, ref0, bnd0) -> None:
        """The second performance function must contain the initial velocity error:
        ``|x2(0) - alpha(0)| < rho2_0`` on every joint (Bechlioulis and Rovithakis' condition
        on rho2(0)), alpha(0) from the law's kernel."""
        n = len(q0)
        q0, qd0 = np.asarray(q0, dtype=float), np.asarray(qd0, dtype=float)
        cp = self.compile(n)
        z, alpha, u = np.zeros(n), np.zeros(n), np.zeros(n)
        gflag = np.zeros(n, dtype=np.bool_)
        ppc_law(cp, 0.0, q0, qd0, np.ascontiguousarray(ref0, dtype=float),
                np.ascontiguousarray(bnd0, dtype=float), z, alpha, gflag, u)
        rho2_0 = PPC_PARAMS.unpack(n, cp)["rho2_0"]
        for i in range(n):
            dv = abs(qd0[i] - alpha[i])
            if not dv < rho2_0[i]:
                raise ScenarioError(
                    f"controller.rho2_0 must exceed the initial velocity error |x2(0) - "
                    f"alpha(0)| on every joint: joint {i + 1} has {dv:.6g} rad/s and "
                    f"rho2_0 = {rho2_0[i]:.6g} rad/s", key="controller.rho2_0")

    def to_dict(self) -> dict:
        return {"type": "ppc", "k1": plain(self.k1), "k2": plain(self.k2),
                "rho2_0": plain(self.rho2_0), "rho2_inf": plain(self.rho2_inf),
                "l2": plain(self.l2), "guard": self.guard}


@kernel
def log_transform(xi):  # pragma: no cover - compiled
    """T(xi) = ln((1 + xi) / (1 - xi)), the transformation of the normalised error."""
    return math.log((1.0 + xi) / (1.0 - xi))


@kernel
def _guard(xi, lim):  # pragma: no cover - compiled
    """A normalised error kept within [-lim, lim]; and whether it had to be."""
    if xi > lim:
        return lim, True
    if xi < -lim:
        return -lim, True
    return xi, False


@kernel
def ppc_law(cp, t, y, v, ref, bnd, z, alpha, gflag, u):  # pragma: no cover - compiled
    """PPC torque into u; ``cp`` laid out by :data:`PPC_PARAMS`. Returns the guarded count.

    ``z`` receives eps1 = T(xi1) and ``alpha`` the velocity demand, for the log.
    """
    n = y.shape[0]
    lim = 1.0 - cp[_NB * n + PGUARD]
    guarded = 0
    for i in range(n):
        el = bnd[0, i]
        eu = bnd[3, i]
        e = y[i] - ref[0, i]
        xi1, g1 = _guard((2.0 * e - (eu + el)) / (eu - el), lim)
        eps1 = log_transform(xi1)
        al = -cp[PK1 * n + i] * eps1
        r0 = cp[RHO2_0 * n + i]
        ri = cp[RHO2_INF * n + i]
        rho2 = (r0 - ri) * math.exp(-cp[L2 * n + i] * t) + ri
        xi2, g2 = _guard((v[i] - al) / rho2, lim)
        g = g1 or g2
        gflag[i] = g
        if g:
            guarded += 1
        z[i] = eps1
        alpha[i] = al
        u[i] = -cp[PK2 * n + i] * log_transform(xi2)
    return guarded
