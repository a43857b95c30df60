"""Compiled kernels of the paper's closed-form 3-DOF elbow arm (:class:`ftoc.robots.arm3.Arm3`).

The arm's dynamics reduce to five constants ``a, b, c, g2, g3`` (see :mod:`ftoc.robots.arm3`
and :func:`arm3_constants`); these kernels evaluate M, the Christoffel-form C, G, the
end-effector position and its linear Jacobian from them.  They import nothing of the robot
classes, so that the dispatch (:mod:`ftoc.robots.model`) sits between kernels and classes.
"""

from __future__ import annotations

import math

import numpy as np

from ftoc._jit import kernel

# Layout of the float parameter vector of an ARM3 model (see `arm3_constants`).
_A, _B, _C, _G2, _G3, _L1, _L2, _L3 = range(8)
ARM3_NPAR = 8
#: the same indices, for code outside this package (ftoc.codegen's constants)
FP_A, FP_B, FP_C, FP_G2, FP_G3, FP_L1, FP_L2, FP_L3 = _A, _B, _C, _G2, _G3, _L1, _L2, _L3


def arm3_constants(
    l: tuple[float, float, float],
    m: tuple[float, float, float],
    g: float,
    mass_model: str,
    payload: float,
) -> np.ndarray:
    """Reduce link lengths and masses to the float parameter vector of the compiled kernels.

    Parameters
    ----------
    l, m : lengths l1..l3 (m) and masses m1..m3 (kg) of the three links.
    g : gravitational acceleration (m/s^2).
    mass_model : ``"point"`` (mass at the distal end of each link) or ``"rod"`` (uniform
        slender rod).
    payload : point mass (kg) at the end effector.

    Returns
    -------
    ndarray of shape (8,): ``[a, b, c, g2, g3, l1, l2, l3]``.
    """
    l1, l2, l3 = l
    _, m2, m3 = m  # m1 sits on the yaw axis in both models: it never enters M or G.
    if mass_model == "point":
        d2, k2 = l2, 0.0  # link-2 mass at distance d2 from joint 2, rotational inertia k2
        d3, k3 = l3, 0.0
    elif mass_model == "rod":
        d2, k2 = l2 / 2.0, m2 * l2**2 / 12.0
        d3, k3 = l3 / 2.0, m3 * l3**2 / 12.0
    else:
        raise ValueError(f"mass_model must be 'point' or 'rod', got {mass_model!r}")
    mass3 = m3 + payload  # everything carried by link 3
    s1 = m3 * d3 + payload * l3  # first moment of link 3 about joint 3
    s2 = m3 * d3**2 + payload * l3**2  # second moment
    a = m2 * d2**2 + k2 + mass3 * l2**2
    b = s1 * l2
    c = s2 + k3
    g2 = g * (m2 * d2 + mass3 * l2)
    g3 = g * s1
    return np.array([a, b, c, g2, g3, l1, l2, l3], dtype=np.float64)


@kernel
def _arm3_mcg(fp, c2, s2, c3, s3, c23, s23, qd, M, C, G):  # pragma: no cover - compiled
    """M, Christoffel-form C and G from the joint angles' sines and cosines."""
    a = fp[_A]
    b = fp[_B]
    c = fp[_C]
    M[0, 0] = a * c2 * c2 + 2.0 * b * c2 * c23 + c * c23 * c23
    M[0, 1] = 0.0
    M[0, 2] = 0.0
    M[1, 0] = 0.0
    M[2, 0] = 0.0
    M[1, 1] = a + c + 2.0 * b * c3
    M[1, 2] = c + b * c3
    M[2, 1] = M[1, 2]
    M[2, 2] = c
    # Partial derivatives of M: only M11 (w.r.t. q2, q3), M22 and M23 (w.r.t. q3) vary.
    d11_2 = -2.0 * a * c2 * s2 - 2.0 * b * (s2 * c23 + c2 * s23) - 2.0 * c * c23 * s23
    d11_3 = -2.0 * b * c2 * s23 - 2.0 * c * c23 * s23
    d22_3 = -2.0 * b * s3
    d23_3 = -b * s3
    w1 = qd[0]
    w2 = qd[1]
    w3 = qd[2]
    # C_kj = sum_i c_ijk qd_i with c_ijk = (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) / 2.
    C[0, 0] = 0.5 * (d11_2 * w2 + d11_3 * w3)
    C[0, 1] = 0.5 * d11_2 * w1
    C[0, 2] = 0.5 * d11_3 * w1
    C[1, 0] = -0.5 * d11_2 * w1
    C[1, 1] = 0.5 * d22_3 * w3
    C[1, 2] = 0.5 * d22_3 * w2 + d23_3 * w3
    C[2, 0] = -0.5 * d11_3 * w1
    C[2, 1] = -0.5 * d22_3 * w2
    C[2, 2] = 0.0
    G[0] = 0.0
    G[1] = fp[_G2] * c2 + fp[_G3] * c23
    G[2] = fp[_G3] * c23


@kernel
def _arm3_ee(fp, c1, s1, c2, s2, c23, s23, p, J):  # pragma: no cover - compiled
    """End-effector position and linear Jacobian from the sines and cosines."""
    l1 = fp[_L1]
    l2 = fp[_L2]
    l3 = fp[_L3]
    r = l2 * c2 + l3 * c23
    h = l2 * s2 + l3 * s23
    p[0] = r * c1
    p[1] = r * s1
    p[2] = l1 + h
    J[0, 0] = -r * s1
    J[1, 0] = r * c1
    J[2, 0] = 0.0
    J[0, 1] = -h * c1
    J[1, 1] = -h * s1
    J[2, 1] = r
    J[0, 2] = -l3 * s23 * c1
    J[1, 2] = -l3 * s23 * s1
    J[2, 2] = l3 * c23


@kernel
def arm3_dynamics(fp, q, qd, M, C, G):  # pragma: no cover - compiled
    """M(q), Christoffel-form C(q, qdot) and G(q) of the arm, written into M, C, G."""
    c2 = math.cos(q[1])
    s2 = math.sin(q[1])
    c3 = math.cos(q[2])
    s3 = math.sin(q[2])
    # angle addition for q2 + q3: two fewer transcendental calls per evaluation
    _arm3_mcg(fp, c2, s2, c3, s3, c2 * c3 - s2 * s3, s2 * c3 + c2 * s3, qd, M, C, G)


@kernel
def arm3_end_effector(fp, q, p, J):  # pragma: no cover - compiled
    """End-effector position p(q) and linear Jacobian J(q) (3 x 3), written into p, J."""
    q23 = q[1] + q[2]
    _arm3_ee(fp, math.cos(q[0]), math.sin(q[0]), math.cos(q[1]), math.sin(q[1]),
             math.cos(q23), math.sin(q23), p, J)


@kernel
def arm3_all(fp, q, qd, M, C, G, p, J):  # pragma: no cover - compiled
    """Both of the above, sharing the trigonometry (the plant's case with a force)."""
    c2 = math.cos(q[1])
    s2 = math.sin(q[1])
    c3 = math.cos(q[2])
    s3 = math.sin(q[2])
    c23 = c2 * c3 - s2 * s3
    s23 = s2 * c3 + c2 * s3
    _arm3_mcg(fp, c2, s2, c3, s3, c23, s23, qd, M, C, G)
    _arm3_ee(fp, math.cos(q[0]), math.sin(q[0]), c2, s2, c23, s23, p, J)
