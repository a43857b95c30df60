"""Controller configuration objects and the dispatch kernel the compiled loop calls.

Every controller compiles to ``(kind, params)``: ``CTRL_BC`` (backstepping baseline),
``CTRL_FBCST`` (eqs. 29-30) or ``CTRL_PROPOSED`` (eqs. 33-34 with the NESO of eq. 17).
Gains are per-joint vectors (a scalar or a diagonal matrix is accepted).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ftoc._jit import kernel_inline
from ftoc.controllers.bc import bc_law
from ftoc.controllers.fbcst import ALPHA_ANALYTIC, ALPHA_BACKWARD, fbcst_law, virtual_control
from ftoc.controllers.proposed import proposed_law
from ftoc.observers import NESO
from ftoc.plant import vector
from ftoc.robots.model import robot_dynamics

CTRL_BC = 0
CTRL_FBCST = 1
CTRL_PROPOSED = 2

Gain = float | Sequence[float] | Sequence[Sequence[float]]


def _plain(v):
    a = np.asarray(v, dtype=float)
    return float(a) if a.ndim == 0 else a.tolist()


@dataclass(frozen=True)
class BC:
    """Backstepping baseline; the paper's gains K1 = 15 diag(3, 5, 4), K2 = 75 I by default."""

    K1: Gain = (45.0, 75.0, 60.0)
    K2: Gain = 75.0
    kind: int = field(default=CTRL_BC, init=False, repr=False)
    name: str = field(default="BC", init=False, repr=False)

    def compile(self, n: int) -> np.ndarray:
        return np.concatenate([vector("controller.K1", self.K1, n, positive=True),
                               vector("controller.K2", self.K2, n, positive=True)])

    def state_size(self, n: int) -> int:
        return 0

    @property
    def uses_funnel(self) -> bool:
        return False

    def to_dict(self) -> dict:
        return {"type": "bc", "K1": _plain(self.K1), "K2": _plain(self.K2)}


@dataclass(frozen=True)
class FBCST:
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
    beta: float | Sequence[float] = 7.0 / 9.0
    z_reg: float = 1e-6
    guard: float = 1e-3
    alpha_dot: str = "analytic"
    kind: int = field(default=CTRL_FBCST, init=False, repr=False)
    name: str = field(default="FBCST", init=False, repr=False)

    def compile(self, n: int) -> np.ndarray:
        b = vector("controller.beta", self.beta, n, positive=True)
        if np.any(b >= 1.0):
            raise ValueError(f"controller.beta must satisfy 0 < beta < 1, got {self.beta}")
        if not (math.isfinite(self.z_reg) and self.z_reg > 0):
            raise ValueError(f"controller.z_reg must be finite and > 0, got {self.z_reg}")
        if not (0.0 < self.guard < 0.5):
            raise ValueError(f"controller.guard must satisfy 0 < guard < 0.5, got {self.guard}")
        modes = {"analytic": ALPHA_ANALYTIC, "backward": ALPHA_BACKWARD}
        if self.alpha_dot not in modes:
            raise ValueError(f"controller.alpha_dot must be 'analytic' or 'backward', "
                             f"got {self.alpha_dot!r}")
        gains = [vector(f"controller.{k}", getattr(self, k), n, positive=True)
                 for k in ("K10", "K11", "K20", "K21")]
        return np.concatenate(gains + [b, [self.z_reg, self.guard, modes[self.alpha_dot]]])

    def state_size(self, n: int) -> int:
        return 0

    @property
    def uses_funnel(self) -> bool:
        return True

    def to_dict(self) -> dict:
        return {"type": "fbcst", "K10": _plain(self.K10), "K11": _plain(self.K11),
                "K20": _plain(self.K20), "K21": _plain(self.K21), "beta": _plain(self.beta),
                "z_reg": self.z_reg, "guard": self.guard, "alpha_dot": self.alpha_dot}


@dataclass(frozen=True)
class Proposed(FBCST):
    """Output-feedback controller of eqs. (33)-(34): FBCST's law on the NESO's estimates."""

    observer: NESO = field(default_factory=NESO)
    kind: int = field(default=CTRL_PROPOSED, init=False, repr=False)
    name: str = field(default="Proposed", init=False, repr=False)

    def compile(self, n: int) -> np.ndarray:
        return np.concatenate([super().compile(n), self.observer.compile(n)])

    def state_size(self, n: int) -> int:
        return 3 * n

    def to_dict(self) -> dict:
        d = super().to_dict()
        d["type"] = "proposed"
        d["observer"] = self.observer.to_dict()
        return d


Controller = BC | FBCST | Proposed


@kernel_inline
def control_eval(ck, cp, t, y, qdm, xh, mem, ref, bnd, nk, nip, nfp, M0, C0, G0, v,
                 z, phi, alpha, alphad, gflag, u):  # pragma: no cover - compiled
    """Evaluate controller ``ck`` at time t: torque into u. Returns the guarded-joint count.

    Leaves M0(y), C0(y, v), G0(y) of the nominal model in their buffers (the observer reuses
    them), with v the velocity the law uses (measured, or the NESO's x2^).
    """
    n = y.shape[0]
    for i in range(n):
        v[i] = xh[n + i] if ck == CTRL_PROPOSED else qdm[i]
    robot_dynamics(nk, nip, nfp, y, v, M0, C0, G0)
    if ck == CTRL_BC:
        bc_law(cp, y, v, ref, M0, C0, G0, alpha, alphad, u)
        for i in range(n):
            z[i] = np.nan
            gflag[i] = False
        return 0
    guarded = virtual_control(cp, t, y, v, ref, bnd, mem, z, phi, alpha, alphad, gflag)
    if ck == CTRL_FBCST:
        fbcst_law(cp, v, z, phi, alpha, alphad, M0, C0, G0, u)
    else:
        proposed_law(cp, xh, v, z, phi, alpha, alphad, M0, C0, G0, u)
    return guarded


def observer_offset(n: int) -> int:
    """Start of the observer parameters in a Proposed controller's parameter vector."""
    return 5 * n + 3
