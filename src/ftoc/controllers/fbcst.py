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

from ftoc._jit import kernel, kernel_inline
from ftoc.funnel import guard_error, transform

# offsets into the FBCST parameter vector (n = number of joints):
# [K10(n), K11(n), K20(n), K21(n), beta(n), z_reg, guard, alpha_mode]
ALPHA_ANALYTIC = 0
ALPHA_BACKWARD = 1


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
    zreg = cp[5 * n]
    margin = cp[5 * n + 1]
    mode = cp[5 * n + 2]
    guarded = 0
    for i in range(n):
        k10 = cp[i]
        k11 = cp[n + i]
        beta = cp[4 * n + i]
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
        s = -phi[i] * z[i] - cp[2 * n + i] * e2 - cp[3 * n + i] * spow(e2, cp[4 * n + i])
        s += G0[i]
        for j in range(n):
            s += C0[i, j] * alpha[j] + M0[i, j] * alphad[j]
        u[i] = s
