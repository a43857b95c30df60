"""The paper's analysis, made computable: finite-time bounds (Theorem 2) and the NESO's
Lyapunov conditions (Theorem 1, Appendix A).

Everything here is plain numpy/scipy on small matrices; nothing runs in the loop.  The
derivations and the paper's typos they correct are in ``docs/analysis.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_lyapunov


# --- finite-time convergence -----------------------------------------------------------------
def settling_time(V0: float, a: float, b: float, p: float) -> float:
    """Time for V' = -a V - b V^p (a >= 0, b > 0, 0 < p < 1) to reach 0 from V(0) = V0.

    With W = V^(1-p): W' = -(1-p)(a W + b), hence the exact value
    T = ln(1 + a V0^(1-p) / b) / (a (1-p)), and V0^(1-p) / (b (1-p)) for a = 0.  By the
    comparison lemma this bounds the settling time of any V with V' <= -a V - b V^p.
    """
    if not (b > 0 and 0 < p < 1 and a >= 0 and V0 >= 0):
        raise ValueError("settling_time needs b > 0, 0 < p < 1, a >= 0, V0 >= 0")
    w0 = V0 ** (1.0 - p)
    if a == 0:
        return w0 / (b * (1.0 - p))
    return math.log1p(a * w0 / b) / (a * (1.0 - p))


def comparison_solution(t, V0: float, a: float, b: float, p: float) -> np.ndarray:
    """The solution W(t) of W' = -a W - b W^p, W(0) = V0 (zero after the settling time)."""
    t = np.asarray(t, dtype=float)
    w0 = V0 ** (1.0 - p)
    if a == 0:
        w = w0 - b * (1.0 - p) * t
    else:
        w = (w0 + b / a) * np.exp(-(1.0 - p) * a * t) - b / a
    return np.maximum(w, 0.0) ** (1.0 / (1.0 - p))


@dataclass(frozen=True)
class FiniteTimeBound:
    """Theorem 2 with the settling-time lemma applied correctly (see docs/analysis.md).

    ``residual``: the set V <= residual the errors reach; ``T``: the time to reach it;
    ``T_paper``: eq. (32) as printed, for comparison.
    """

    residual: float
    T: float
    T_paper: float


def theorem2_bound(V0: float, kappa1: float, kappa2: float, beta: float, delta0: float,
                   phi0: float = 0.5) -> FiniteTimeBound:
    """Residual set (31) and reaching time (32) of Theorem 2.

    From (46), V' <= -kappa1 V - kappa2 V^p + delta0 with p = (1 + beta) / 2.  Above
    delta0 / ((1 - phi0) kappa1), V' <= -phi0 kappa1 V - kappa2 V^p (47); above
    (delta0 / ((1 - phi0) kappa2))^(1/p), V' <= -kappa1 V - phi0 kappa2 V^p (49).  V keeps
    decreasing while it is above either threshold, so it reaches the smaller one, within the
    larger of the two settling times.
    """
    if not (0 < beta < 1 and 0 < phi0 < 1 and kappa1 > 0 and kappa2 > 0 and delta0 >= 0):
        raise ValueError("theorem2_bound needs 0 < beta < 1, 0 < phi0 < 1, kappa1, kappa2 > 0, "
                         "delta0 >= 0")
    p = 0.5 * (1.0 + beta)
    r1 = delta0 / ((1.0 - phi0) * kappa1)
    r2 = (delta0 / ((1.0 - phi0) * kappa2)) ** (1.0 / p)
    T = max(settling_time(V0, phi0 * kappa1, kappa2, p),
            settling_time(V0, kappa1, phi0 * kappa2, p))
    # eq. (32) as printed: prefactor without kappa1 in case 1, exponent (1 + beta)/2
    vp = V0 ** p
    T_paper = max(2.0 / (phi0 * (1.0 - beta)) * math.log((phi0 * kappa1 * vp + kappa2) / kappa2),
                  2.0 / (kappa1 * (1.0 - beta))
                  * math.log((kappa1 * vp + phi0 * kappa2) / (phi0 * kappa2)))
    return FiniteTimeBound(residual=min(r1, r2), T=T, T_paper=T_paper)


def nominal_kappas(K10, K11, K20, K21, beta: float, lam_max_M: float) -> tuple[float, float]:
    """kappa1, kappa2 with V2' <= -kappa1 V2 - kappa2 V2^p for the undisturbed loop.

    With V2 = z'z/2 + e2' M e2/2 and no model error or disturbance, Appendix B gives
    V2' = -z'K10 z - z'K11 z^beta - e2'K20 e2 - e2'K21 e2^beta exactly (the Phi and C terms
    cancel).  Then kappa1 = min(2 min K10, 2 min K20 / lam_max(M)) and, since
    sum |x_i|^(1+beta) >= |x|^(1+beta) and a^p + b^p >= (a + b)^p for p < 1,
    kappa2 = min(2^p min K11, (2 / lam_max(M))^p min K21).
    """
    p = 0.5 * (1.0 + beta)
    k1 = min(2.0 * np.min(K10), 2.0 * np.min(K20) / lam_max_M)
    k2 = min(2.0**p * np.min(K11), (2.0 / lam_max_M) ** p * np.min(K21))
    return float(k1), float(k2)


def lyapunov_V2(result, robot) -> np.ndarray:
    """V2(t) = z'z/2 + e2' M e2/2 (eq. 42) along a FBCST or proposed run, M of ``robot``.

    e2 = qd - alpha1 uses the true velocity.
    """
    s = result.signals
    z = s["z"]
    e2 = s["qd"] - s["alpha1"]
    V = 0.5 * np.sum(z * z, axis=1)
    for k in range(len(V)):
        V[k] += 0.5 * e2[k] @ robot.mass(s["q"][k]) @ e2[k]
    return V


# --- the NESO (Appendix A) -------------------------------------------------------------------
def neso_error_matrix(mu: float = 1.0) -> np.ndarray:
    """A_n1 of eq. (22) for one joint: [[-3 mu, mu, 0], [-3, 0, 1], [-1, 0, 0]].

    mu = 1 on the linear branch of g_fal (|x~1| <= eps), mu = 0.5 (1 + lambda |x~1|^(lambda-1))
    on the other (eq. 23).
    """
    return np.array([[-3.0 * mu, mu, 0.0], [-3.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class NesoAnalysis:
    """Eqs. (36)-(38) for one joint.

    Attributes
    ----------
    A : A_n1;  P : the solution of A'P + PA = -2I (eq. 37);  eigenvalues : of A;
    hurwitz : all eigenvalues in the open left half-plane;  negative_definite : A + A' < 0
    (the paper's claim);  lam_max_P : largest eigenvalue of P.
    """

    A: np.ndarray
    P: np.ndarray
    eigenvalues: np.ndarray
    hurwitz: bool
    negative_definite: bool
    lam_max_P: float

    def gamma_min(self, c: float) -> float:
        """Smallest bandwidth with gamma - c lam_max(P) / gamma > 0 (Appendix A, C)."""
        return math.sqrt(max(c, 0.0) * self.lam_max_P)

    def sigma_bound(self, gamma: float, c: float, delta_bar: float) -> float:
        """Ultimate bound on ||sigma||: delta_bar lam_max(P) / (gamma (gamma^2 - c lam_max(P)))."""
        den = gamma * (gamma * gamma - c * self.lam_max_P)
        if den <= 0:
            return math.inf
        return delta_bar * self.lam_max_P / den

    def error_bounds(self, gamma: float, c: float, delta_bar: float) -> np.ndarray:
        """Bounds on |x~1|, |x~2|, |x~3| implied by ||sigma|| (sigma_i = x~i / gamma^(i-1))."""
        s = self.sigma_bound(gamma, c, delta_bar)
        return np.array([s, gamma * s, gamma * gamma * s])


def neso_analysis(mu: float = 1.0) -> NesoAnalysis:
    """Solve the NESO's Lyapunov equation (37) and test the paper's claims on A_n1."""
    A = neso_error_matrix(mu)
    P = solve_continuous_lyapunov(A.T, -2.0 * np.eye(3))
    P = 0.5 * (P + P.T)
    ev = np.linalg.eigvals(A)
    sym = np.linalg.eigvalsh(A + A.T)
    return NesoAnalysis(A=A, P=P, eigenvalues=ev, hurwitz=bool(np.all(ev.real < 0)),
                        negative_definite=bool(np.all(sym < 0)),
                        lam_max_P=float(np.max(np.linalg.eigvalsh(P))))
