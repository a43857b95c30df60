"""Finite-time backstepping control based on the new state transformation (FBCST).

Virtual control and law, eqs. (29)-(30), per joint with Phi, Psi from :mod:`ftoc.funnel`:

    alpha1 = Phi^-1 (-K10 e_z - K11 e_z^beta - Psi) = xd' + (-K10 z - K11 z^beta - Psi0) / Phi
    u = -Phi e_z - K20 e2 - K21 e2^beta + C0(x1, x2) alpha1 + G0(x1) + M0(x1) alpha1'

with e_z = z, e2 = x2 - alpha1 (eq. 28) and y^c = |y|^c sign(y) (eq. 3).

alpha1' (eq. 30) is the per-joint chain rule through z(t, x1), Phi(t, x1), Psi0(t, x1) with the
velocity v (measured for FBCST, estimated for the proposed controller).  The term
beta |z|^(beta - 1) z' of d(z^beta)/dt is singular at z = 0; it is regularised as
beta max(|z|, z_reg)^(beta - 1) z' (``z_reg`` default 1e-6, see docs/reproduction.md).
``alpha_dot = "backward"`` replaces the chain rule by a backward difference of alpha1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ftoc._jit import kernel, kernel_inline
from ftoc.controllers.common import Gain, LawConfig, plain, vector
from ftoc.errors import ScenarioError
from ftoc.funnel import guard_error, transform
from ftoc.layout import Layout

#: FBCST's (and the proposed controller's) parameter vector
FBCST_PARAMS = Layout(per_joint=("K10", "K11", "K20", "K21", "beta"),
                      scalars=("z_reg", "guard", "alpha_mode"))
K10, K11, K20, K21, BETA = FBCST_PARAMS.blocks()
Z_REG, GUARD, ALPHA_MODE = FBCST_PARAMS.scalar_index()
_NB = FBCST_PARAMS.nblocks

#: values of ``alpha_mode``
ALPHA_ANALYTIC = 0
ALPHA_BACKWARD = 1
#: the kind tag of the dispatch kernel
CTRL_FBCST = 1


@dataclass(frozen=True)
class FBCST(LawConfig):
    """Full-state finite-time controller of eqs. (29)-(30) with the paper's gains by default.

    Parameters
    ----------
    K10, K11, K20, K21 : positive gains (per joint).
    beta : fractional exponent, 0 < beta < 1 (scalar or per joint).
    z_reg : floor on |z| in the singular term beta |z|^(beta-1) z' of alpha1' (> 0).
    guard : the measured error is kept at least ``guard`` times the funnel width inside the
        bounds before the transformation (0 < guard < 0.5); every such evaluation is counted.
    alpha_dot : ``"analytic"`` (chain rule) or ``"backward"`` (backward difference).
    """

    K10: Gain = (15.0, 25.0, 20.0)
    K11: Gain = (30.0, 50.0, 40.0)
    K20: Gain = 15.0
    K21: Gain = 60.0
    beta: Gain = 7.0 / 9.0
    z_reg: float = 1e-6
    guard: float = 1e-3
    alpha_dot: str = "analytic"
    kind: int = field(default=CTRL_FBCST, init=False, repr=False)
    name: str = field(default="FBCST", init=False, repr=False)

    def _arrays(self, n: int) -> dict:
        """The checked entries of :data:`FBCST_PARAMS` (errors name ``controller.*``)."""
        b = vector("controller.beta", self.beta, n, positive=True)
        if np.any(b >= 1.0):
            raise ScenarioError(f"controller.beta must satisfy 0 < beta < 1, got {self.beta}",
                                key="controller.beta")
        if not (math.isfinite(self.z_reg) and self.z_reg > 0):
            raise ScenarioError(f"controller.z_reg must be finite and > 0, got {self.z_reg}",
                                key="controller.z_reg")
        if not (0.0 < self.guard < 0.5):
            raise ScenarioError(f"controller.guard must satisfy 0 < guard < 0.5, got "
                                f"{self.guard}", key="controller.guard")
        modes = {"analytic": ALPHA_ANALYTIC, "backward": ALPHA_BACKWARD}
        if self.alpha_dot not in modes:
            raise ScenarioError(f"controller.alpha_dot must be 'analytic' or 'backward', "
                                f"got {self.alpha_dot!r}", key="controller.alpha_dot")
        vals = {k: vector(f"controller.{k}", getattr(self, k), n, positive=True)
                for k in ("K10", "K11", "K20", "K21")}
        return {**vals, "beta": b, "z_reg": self.z_reg, "guard": self.guard,
                "alpha_mode": modes[self.alpha_dot]}

    def validate(self, n: int) -> None:
        self._arrays(n)

    def compile(self, n: int) -> np.ndarray:
        return FBCST_PARAMS.pack(n, self._arrays(n))

    def to_dict(self) -> dict:
        return {"type": "fbcst", "K10": plain(self.K10), "K11": plain(self.K11),
                "K20": plain(self.K20), "K21": plain(self.K21), "beta": plain(self.beta),
                "z_reg": self.z_reg, "guard": self.guard, "alpha_dot": self.alpha_dot}



@kernel
def spow(x, c):  # pragma: no cover - compiled
    """x^c = |x|^c sign(x), eq. (3)."""
    return math.copysign(abs(x) ** c, x) if x != 0.0 else 0.0


@kernel_inline
def virtual_control(cp, t, y, v, ref, bnd, mem, z, phi, alpha, alphad, gflag):  # noqa: E501
    # pragma: no cover - compiled
    """alpha1 of eq. (29) and its derivative, per joint. Returns the number of guarded joints.

    ``bnd`` rows: el, el', el'', eu, eu', eu''. ``mem`` (2, n+1): row 0 the committed
    (t, alpha1) of the previous step (backward difference), row 1 the candidate.
    """
    n = y.shape[0]
    zreg = cp[_NB * n + Z_REG]
    margin = cp[_NB * n + GUARD]
    mode = cp[_NB * n + ALPHA_MODE]
    guarded = 0
    for i in range(n):
        k10 = cp[K10 * n + i]
        k11 = cp[K11 * n + i]
        beta = cp[BETA * n + i]
        xdd = ref[1, i]
        el = bnd[0, i]
        eld = bnd[1, i]
        eldd = bnd[2, i]
        eu = bnd[3, i]
        eud = bnd[4, i]
        eudd = bnd[5, i]
        e, g = guard_error(y[i] - ref[0, i], el, eu, margin)
        gflag[i] = g
        if g:
            guarded += 1
        zi, ph, p0 = transform(e, el, eu, eld, eud)
        a = e - el
        b = eu - e
        az = abs(zi)
        pz = az**beta  # one pow serves z^beta and the derivative's |z|^(beta - 1)
        N = -k10 * zi - k11 * math.copysign(pz, zi) - p0
        al = xdd + N / ph
        z[i] = zi
        phi[i] = ph
        alpha[i] = al
        if mode == ALPHA_BACKWARD:
            if t > mem[0, 0]:
                alphad[i] = (al - mem[0, 1 + i]) / (t - mem[0, 0])
            else:
                alphad[i] = 0.0
        else:
            ed = v[i] - xdd
            ad = ed - eld
            bd = eud - ed
            zd = 0.5 * (ad / a - bd / b)
            phd = -0.5 * (ad / (a * a) + bd / (b * b))
            p0d = -0.5 * (eldd / a - eld * ad / (a * a) + eudd / b - eud * bd / (b * b))
            # beta max(|z|, z_reg)^(beta - 1): the regularised derivative of |z|^beta sign(z)
            dpow = pz / az if az >= zreg else zreg ** (beta - 1.0)
            Nd = -k10 * zd - k11 * beta * dpow * zd - p0d
            alphad[i] = ref[2, i] + (Nd * ph - N * phd) / (ph * ph)
        mem[1, 1 + i] = al
    mem[1, 0] = t
    return guarded


@kernel
def fbcst_law(cp, v, z, phi, alpha, alphad, M0, C0, G0, u):  # pragma: no cover - compiled
    """Torque of eq. (30) into u, with M0, C0 = C0(x1, v), G0 from the nominal model."""
    n = v.shape[0]
    for i in range(n):
        e2 = v[i] - alpha[i]
        s = -phi[i] * z[i] - cp[K20 * n + i] * e2 - cp[K21 * n + i] * spow(e2, cp[BETA * n + i])
        s += G0[i]
        for j in range(n):
            s += C0[i, j] * alpha[j] + M0[i, j] * alphad[j]
        u[i] = s
