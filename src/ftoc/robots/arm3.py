"""The paper's 3-DOF elbow arm (Section IV) in closed form.

Geometry (``../shared/paper/notes.md``): joint 1 is a yaw about the vertical z axis, joint 2
an elevation about a horizontal axis at height ``l1``, joint 3 a parallel elbow at the end of
link 2, measured relative to link 2.  End-effector position

    p = [r cos q1, r sin q1, l1 + l2 sin q2 + l3 sin(q2 + q3)],  r = l2 cos q2 + l3 cos(q2 + q3).

Whatever the mass model (point masses at the distal ends, uniform slender rods, a payload at
the end effector, per-link mass scaling), the dynamics of eq. (1) reduce to five constants
``a, b, c, g2, g3``:

    M11 = a c2^2 + 2 b c2 c23 + c c23^2,  M22 = a + c + 2 b c3,  M23 = c + b c3,  M33 = c,
    M12 = M13 = 0,  G = [0, g2 c2 + g3 c23, g3 c23],

and the Coriolis matrix C is built from the Christoffel symbols of M (Property 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ftoc._jit import kernel
from ftoc.robots.base import KIND_ARM3, RobotModel, _check_positive

# Layout of the float parameter vector of an ARM3 model (see `arm3_constants`).
_A, _B, _C, _G2, _G3, _L1, _L2, _L3 = range(8)
ARM3_NPAR = 8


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


@dataclass(frozen=True)
class Arm3(RobotModel):
    """The paper's 3-DOF elbow arm.

    Parameters
    ----------
    lengths : (l1, l2, l3) in m; the paper's values (0.1, 0.5, 0.2) by default.
    masses : (m1, m2, m3) in kg; 0.5 each by default.
    g : gravitational acceleration, m/s^2.
    mass_model : ``"point"`` (default: point masses at the distal link ends) or ``"rod"``.
    payload : extra point mass at the end effector, kg (>= 0).
    mass_scale : per-link factors applied to ``masses`` (a modelling-error knob).
    """

    lengths: tuple[float, float, float] = (0.1, 0.5, 0.2)
    masses: tuple[float, float, float] = (0.5, 0.5, 0.5)
    g: float = 9.81
    mass_model: str = "point"
    payload: float = 0.0
    mass_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    _fp: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("lengths", "masses", "mass_scale"):
            val = tuple(float(x) for x in np.asarray(getattr(self, name), dtype=float).ravel())
            if len(val) != 3:
                raise ValueError(f"Arm3.{name} must have 3 entries, got {len(val)}")
            object.__setattr__(self, name, val)
        _check_positive("Arm3.lengths", self.lengths)
        _check_positive("Arm3.masses", self.masses)
        _check_positive("Arm3.mass_scale", self.mass_scale)
        _check_positive("Arm3.g", (self.g,), allow_zero=True)
        if not (np.isfinite(self.payload) and self.payload >= 0.0):
            raise ValueError(f"Arm3.payload must be finite and >= 0, got {self.payload}")
        if self.mass_model not in ("point", "rod"):
            raise ValueError(f"Arm3.mass_model must be 'point' or 'rod', got {self.mass_model!r}")
        m = tuple(mi * si for mi, si in zip(self.masses, self.mass_scale, strict=True))
        fp = arm3_constants(self.lengths, m, self.g, self.mass_model, self.payload)
        fp.setflags(write=False)
        object.__setattr__(self, "_fp", fp)

    @property
    def n(self) -> int:
        return 3

    @property
    def kind(self) -> int:
        return KIND_ARM3

    @property
    def iparams(self) -> np.ndarray:
        return np.zeros(1, dtype=np.int64)

    @property
    def fparams(self) -> np.ndarray:
        return self._fp

    def to_dict(self) -> dict:
        return {
            "type": "arm3",
            "lengths": list(self.lengths),
            "masses": list(self.masses),
            "g": self.g,
            "mass_model": self.mass_model,
            "payload": self.payload,
            "mass_scale": list(self.mass_scale),
        }
