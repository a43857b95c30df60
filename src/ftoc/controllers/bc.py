"""Backstepping baseline (BC) of Section IV.B (the printed law is garbled; docs/decisions.md):

    e1 = x1 - xd,  alpha1 = xd' - K1 e1,  e2 = x2 - alpha1,
    u  = -K2 e2 - e1 + C0(x1, x2) alpha1 + G0(x1) + M0(x1) alpha1',
    alpha1' = xd'' - K1 (x2 - xd')   (exact: alpha1 depends on t and x1 only).

Full-state feedback: x1 is the measured position, x2 the measured velocity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ftoc._jit import kernel_flat
from ftoc.controllers.common import Gain, LawConfig, plain, vector
from ftoc.layout import Layout

#: BC's parameter vector: per-joint K1, K2
BC_PARAMS = Layout(per_joint=("K1", "K2"))
K1, K2 = BC_PARAMS.blocks()
#: the kind tag of the dispatch kernel (:func:`ftoc.controllers.dispatch.control_eval`)
CTRL_BC = 0


@dataclass(frozen=True)
class BC(LawConfig):
    """Backstepping baseline; the paper's gains K1 = 15 diag(3, 5, 4), K2 = 75 I by default."""

    K1: Gain = (45.0, 75.0, 60.0)
    K2: Gain = 75.0
    kind: int = field(default=CTRL_BC, init=False, repr=False)
    name: str = field(default="BC", init=False, repr=False)

    def _arrays(self, n: int) -> dict[str, np.ndarray]:
        return {"K1": vector("controller.K1", self.K1, n, positive=True),
                "K2": vector("controller.K2", self.K2, n, positive=True)}

    def validate(self, n: int) -> None:
        self._arrays(n)

    def compile(self, n: int) -> np.ndarray:
        return BC_PARAMS.pack(n, self._arrays(n))

    @property
    def uses_funnel(self) -> bool:
        return False

    def to_dict(self) -> dict:
        return {"type": "bc", "K1": plain(self.K1), "K2": plain(self.K2)}



@kernel_flat
def bc_law(cp, y, v, ref, M0, C0, G0, alpha, alphad, u):  # pragma: no cover - compiled
    """BC torque into u; ``cp`` laid out by :data:`BC_PARAMS`; M0, C0, G0 at (y, v)."""
    n = y.shape[0]
    for i in range(n):
        k1 = cp[K1 * n + i]
        e1 = y[i] - ref[0, i]
        alpha[i] = ref[1, i] - k1 * e1
        alphad[i] = ref[2, i] - k1 * (v[i] - ref[1, i])
    for i in range(n):
        e1 = y[i] - ref[0, i]
        s = -cp[K2 * n + i] * (v[i] - alpha[i]) - e1 + G0[i]
        for j in range(n):
            s += C0[i, j] * alpha[j] + M0[i, j] * alphad[j]
        u[i] = s
