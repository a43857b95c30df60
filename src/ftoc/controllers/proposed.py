"""The proposed finite-time output-feedback controller, eqs. (33)-(34):

    alpha1 = Phi^-1 (-K10 e_z - K11 e_z^beta - Psi)                                  (33)
    u = -Phi e_z - K20 e2^ - K21 (e2^)^beta + C0(x1, x2^) alpha1 + G0(x1)
        + M0(x1) alpha1' - M0(x1) x3^                                               (34)

with e2^ = x2^ - alpha1, and x2^, x3^ from the NESO (17); alpha1' uses x2^ in the chain rule.
Only the measured position x1 is fed back.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ftoc._jit import kernel
from ftoc.controllers.fbcst import FBCST, fbcst_law
from ftoc.observers import NESO
from ftoc.schema import Table

#: the kind tag of the dispatch kernel
CTRL_PROPOSED = 2


@dataclass(frozen=True)
class Proposed(FBCST):
    """Output-feedback controller of eqs. (33)-(34): FBCST's law on the NESO's estimates."""

    observer: NESO = field(default_factory=NESO)
    kind: int = field(default=CTRL_PROPOSED, init=False, repr=False)
    name: str = field(default="Proposed", init=False, repr=False)

    @classmethod
    def from_dict(cls, d, base=None) -> Proposed:
        """FBCST's keys and the ``[controller.observer]`` table
        (:meth:`ftoc.observers.NESO.from_dict`, on ``base``'s observer)."""
        t = Table(d, "controller")
        ctrl = super().from_dict({k: v for k, v in t.items() if k != "observer"}, base)
        if "observer" not in t:
            return ctrl
        return replace(ctrl, observer=NESO.from_dict(t.table("observer"), ctrl.observer))

    def validate(self, n: int) -> None:
        self.observer.validate(n)
        super().validate(n)

    def compile(self, n: int) -> np.ndarray:
        """FBCST's parameter vector (the observer is validated too; see observer_params)."""
        self.observer.validate(n)
        return super().compile(n)

    def observer_params(self, n: int) -> np.ndarray:
        """The NESO's parameter vector (:data:`ftoc.observers.NESO_PARAMS`)."""
        return self.observer.compile(n)

    @property
    def has_observer(self) -> bool:
        return True

    def state_size(self, n: int) -> int:
        return 3 * n

    def to_dict(self) -> dict:
        d = super().to_dict()
        d["type"] = "proposed"
        d["observer"] = self.observer.to_dict()
        return d



@kernel
def proposed_law(cp, xh, v, z, phi, alpha, alphad, M0, C0, G0, u):  # pragma: no cover
    """Torque of eq. (34) into u; xh = [x1^, x2^, x3^], v = x2^; C0 at (x1, x2^)."""
    n = z.shape[0]
    fbcst_law(cp, v, z, phi, alpha, alphad, M0, C0, G0, u)
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M0[i, j] * xh[2 * n + j]
        u[i] -= s
