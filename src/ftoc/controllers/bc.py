"""Backstepping baseline (BC) of Section IV.B (the printed law is garbled; notes.md):

    e1 = x1 - xd,  alpha1 = xd' - K1 e1,  e2 = x2 - alpha1,
    u  = -K2 e2 - e1 + C0(x1, x2) alpha1 + G0(x1) + M0(x1) alpha1',
    alpha1' = xd'' - K1 (x2 - xd')   (exact: alpha1 depends on t and x1 only).

Full-state feedback: x1 is the measured position, x2 the measured velocity.
"""

from __future__ import annotations

from ftoc._jit import kernel


@kernel
def bc_law(cp, y, v, ref, M0, C0, G0, alpha, alphad, u):  # pragma: no cover - compiled
    """BC torque into u; cp = [K1(n), K2(n)]; M0, C0, G0 evaluated at (y, v)."""
    n = y.shape[0]
    for i in range(n):
        k1 = cp[i]
        e1 = y[i] - ref[0, i]
        alpha[i] = ref[1, i] - k1 * e1
        alphad[i] = ref[2, i] - k1 * (v[i] - ref[1, i])
    for i in range(n):
        e1 = y[i] - ref[0, i]
        s = -cp[n + i] * (v[i] - alpha[i]) - e1 + G0[i]
        for j in range(n):
            s += C0[i, j] * alpha[j] + M0[i, j] * alphad[j]
        u[i] = s
