"""The proposed finite-time output-feedback controller, eqs. (33)-(34):

    alpha1 = Phi^-1 (-K10 e_z - K11 e_z^beta - Psi)                                  (33)
    u = -Phi e_z - K20 e2^ - K21 (e2^)^beta + C0(x1, x2^) alpha1 + G0(x1)
        + M0(x1) alpha1' - M0(x1) x3^                                               (34)

with e2^ = x2^ - alpha1, and x2^, x3^ from the NESO (17); alpha1' uses x2^ in the chain rule.
Only the measured position x1 is fed back.
"""

from __future__ import annotations

from ftoc._jit import kernel
from ftoc.controllers.fbcst import fbcst_law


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
