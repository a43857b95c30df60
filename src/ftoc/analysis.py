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
    ``T_paper``: the larger of eqs. (48) and (50) as printed, for comparison
    (:func:`paper_reaching_times` gives each printed variant, and (32)'s).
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
    T_paper = max(paper_reaching_times(V0, kappa1, kappa2, beta, phi0)[k]
                  for k in ("(48)", "(50)"))
    return FiniteTimeBound(residual=min(r1, r2), T=T, T_paper=T_paper)


def paper_reaching_times(V0: float, kappa1: float, kappa2: float, beta: float,
                         phi0: float = 0.5) -> dict:
    """The reaching times of Theorem 2 as the paper prints them (t0 = 0), by equation.

    * ``"(48)"``: 2/(phi0 (1 - beta)) ln((phi0 kappa1 V0^((1+beta)/2) + kappa2) / kappa2);
    * ``"(50)"``: 2/(kappa1 (1 - beta)) ln((kappa1 V0^((1+beta)/2) + phi0 kappa2)
      / (phi0 kappa2));
    * ``"(32)"``: max of (48) and of (50) with V0^(1-beta) in place of V0^((1+beta)/2)
      (the two printed forms of the second case differ);
    * ``"(48) corrected"``, ``"(50) corrected"``: the settling times of (47) and (49),
      2/(phi0 kappa1 (1 - beta)) ln((phi0 kappa1 V0^((1-beta)/2) + kappa2) / kappa2) and
      2/(kappa1 (1 - beta)) ln((kappa1 V0^((1-beta)/2) + phi0 kappa2) / (phi0 kappa2))
      (:func:`settling_time`).
    """
    vp = V0 ** (0.5 * (1.0 + beta))
    t48 = 2.0 / (phi0 * (1.0 - beta)) * math.log((phi0 * kappa1 * vp + kappa2) / kappa2)
    t50 = 2.0 / (kappa1 * (1.0 - beta)) * math.log((kappa1 * vp + phi0 * kappa2)
                                                   / (phi0 * kappa2))
    t50_32 = 2.0 / (kappa1 * (1.0 - beta)) * math.log((kappa1 * V0 ** (1.0 - beta)
                                                       + phi0 * kappa2) / (phi0 * kappa2))
    p = 0.5 * (1.0 + beta)
    return {"(48)": t48, "(50)": t50, "(32)": max(t48, t50_32),
            "(48) corrected": settling_time(V0, phi0 * kappa1, kappa2, p),
            "(50) corrected": settling_time(V0, kappa1, phi0 * kappa2, p)}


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
    A : ndarray
        A_n1 (eq. 22).
    P : ndarray
        The solution of A'P + PA = -2I (eq. 37).
    eigenvalues : ndarray
        The eigenvalues of A.
    hurwitz : bool
        All eigenvalues in the open left half-plane.
    negative_definite : bool
        A + A' < 0 (the paper's claim).
    lam_max_P, lam_min_P : float
        The largest and smallest eigenvalues of P.
    """

    A: np.ndarray
    P: np.ndarray
    eigenvalues: np.ndarray
    hurwitz: bool
    negative_definite: bool
    lam_max_P: float

    lam_min_P: float

    def gamma_min(self, L: float) -> float:
        """Smallest bandwidth of Theorem 1: gamma > lam_max(P) L (Appendix A, corrected).

        The paper's c of (20) bounds |phi~| <= c |sigma|; with sigma2 = x~2 / gamma and L the
        Lipschitz constant of F in x2 (Assumption 4), |phi~| <= L |x~2| = gamma L |sigma2|,
        so c = gamma L.  (38)'s condition gamma - c lam_max(P) / gamma > 0 is then linear in
        gamma: gamma > lam_max(P) L, not gamma > sqrt(lam_max(P) c).
        """
        return max(float(L), 0.0) * self.lam_max_P

    def gamma_min_54(self, L: float) -> float:
        """Smallest bandwidth of the first condition of (54) as printed, gamma - c lam_max(P) /
        gamma - c / 2 > 0 with c = gamma L: gamma (1 - L / 2) > lam_max(P) L (``inf`` for
        L >= 2, L in 1/s).  As printed the condition compares 1/s with 1/s^2 (the unweighted
        Young's inequality of Appendix C), so this value is that of the misprint, with time
        in seconds; docs/analysis.md gives the weighted form."""
        L = max(float(L), 0.0)
        return math.inf if L >= 2.0 else self.lam_max_P * L / (1.0 - 0.5 * L)

    def decrease_radius(self, gamma: float, L: float, delta_bar: float) -> float:
        """Radius of ||sigma|| outside which V0 decreases, from (38) with c = gamma L:
        delta_bar lam_max(P) / (gamma^2 (gamma - lam_max(P) L)) (``inf`` if gamma <=
        lam_max(P) L).  This is the paper's delta_bar lam_max(P) / (gamma (gamma^2 - c
        lam_max(P))) with c = gamma L; it is not yet the ultimate bound
        (:meth:`sigma_bound`)."""
        den = gamma * gamma * (gamma - self.lam_max_P * max(float(L), 0.0))
        if den <= 0:
            return math.inf
        return delta_bar * self.lam_max_P / den

    def sigma_bound(self, gamma: float, L: float, delta_bar: float) -> float:
        """Ultimate bound on ||sigma||: sqrt(lam_max(P) / lam_min(P)) times
        :meth:`decrease_radius`.  V0 = sigma' P sigma / 2 decreases outside the ball of
        that radius r, so sigma ends in the smallest level set of V0 holding the ball,
        V0 <= lam_max r^2 / 2, whose points have ||sigma|| <= sqrt(lam_max / lam_min) r."""
        return math.sqrt(self.lam_max_P / self.lam_min_P) * self.decrease_radius(
            gamma, L, delta_bar)

    def error_bounds(self, gamma: float, L: float, delta_bar: float) -> np.ndarray:
        """Bounds on |x~1|, |x~2|, |x~3| implied by ||sigma|| (sigma_i = x~i / gamma^(i-1))."""
        s = self.sigma_bound(gamma, L, delta_bar)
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
                        lam_max_P=float(np.max(np.linalg.eigvalsh(P))),
                        lam_min_P=float(np.min(np.linalg.eigvalsh(P))))


# --- conditions of a design ------------------------------------------------------------------
#: the bound on gamma h under which each NESO discretisation's linear part is stable
#: (ftoc.discrete: forward Euler |1 - gamma h| < 1; RK4's interval on the negative real axis;
#: the exact zero-order hold is stable for every h)
_DISC_LIMIT = {"euler": 2.0, "rk4": 2.785, "zoh": None}

def lipschitz_F_x2(robot, q, qd, h: float = 1e-6) -> float:
    """The Lipschitz constant L of F(x1, x2) = -M^-1 (C(x1, x2) x2 + G) in x2 (Assumption
    4, eq. 15) over the points ``(q[k], qd[k])``: the largest spectral norm of dF/dx2,
    by central differences of step ``h`` (F is quadratic in x2, so they are exact up to
    rounding)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    qd = np.atleast_2d(np.asarray(qd, dtype=float))
    n = q.shape[1]
    L = 0.0
    for qk, vk in zip(q, qd, strict=True):
        Minv = np.linalg.inv(robot.mass(qk))
        J = np.empty((n, n))
        for i in range(n):
            d = np.zeros(n)
            d[i] = h
            fp = robot.coriolis(qk, vk + d) @ (vk + d)
            fm = robot.coriolis(qk, vk - d) @ (vk - d)
            J[:, i] = -Minv @ (fp - fm) / (2.0 * h)
        L = max(L, float(np.linalg.norm(J, 2)))
    return L


def stability_conditions(scenario, points: int = 400) -> dict:
    """The paper's conditions for a design, evaluated on its nominal model along its
    reference over ``[0, duration]`` (the "practical range" of Assumption 4).

    Returns ``{name: {"text", "value", "holds"}}`` (``holds`` is ``None`` for a value that
    is reported, not a condition):

    * ``kappa1``, ``kappa2`` (Theorem 2, undisturbed, :func:`nominal_kappas`), with
      lam_max(M0) along the reference; both > 0 for positive gains and 0 < beta < 1;
    * ``L``: the Lipschitz constant of F in x2 (:func:`lipschitz_F_x2`);
    * proposed controller only: ``theorem1`` gamma / (lam_max(P) L) > 1 (Theorem 1,
      corrected); ``eq54a`` gamma (1 - L/2) - lam_max(P) L > 0; ``eq54b`` min K20 -
      (gamma L + lam_max(M0)^2) / 2 > 0 (both with c = gamma L; lam_max(M0' M0) =
      lam_max(M0)^2); and, for a sampled controller, ``sampled_neso``: with h = Ts / m
      (``observer.rate`` m), gamma h < 2 for forward Euler (on its linear branch the error
      matrix has the triple eigenvalue 1 - gamma h), < 2.785 for RK4, always for the exact
      zero-order hold (``observer.discretisation``).
    """
    ctrl = scenario.controller
    out: dict[str, dict] = {}
    kind = getattr(ctrl, "kind", None)
    name = getattr(ctrl, "name", type(ctrl).__name__)
    if not hasattr(ctrl, "K10"):
        return {"law": {"text": f"{name}: no condition of Theorems 1-3", "value": math.nan,
                        "holds": None}}
    robot = scenario.robot
    t = np.linspace(0.0, scenario.sim.duration, points)
    ref = scenario.reference.evaluate(t)
    q, qd = ref[:, 0, :], ref[:, 1, :]
    lam_M = max(float(np.max(np.linalg.eigvalsh(robot.mass(qk)))) for qk in q)
    n = robot.n
    from ftoc.checks import vector

    K10, K11, K20, K21 = (np.asarray(vector(k, getattr(ctrl, k), n)) for k in
                          ("K10", "K11", "K20", "K21"))
    beta = float(np.max(np.atleast_1d(ctrl.beta)))
    k1, k2 = nominal_kappas(K10, K11, K20, K21, beta, lam_M)
    out["kappa1"] = {"text": "Theorem 2: kappa1 = min(2 min K10, 2 min K20 / lam_max(M0))",
                     "value": k1, "holds": k1 > 0}
    out["kappa2"] = {"text": "Theorem 2: kappa2 = min(2^p min K11, (2/lam_max(M0))^p min K21)",
                     "value": k2, "holds": k2 > 0}
    L = lipschitz_F_x2(robot, q, qd)
    out["L"] = {"text": "L: Lipschitz constant of F in x2 along the reference (1/s)",
                "value": L, "holds": None}
    obs = getattr(ctrl, "observer", None)
    if obs is not None and hasattr(obs, "gamma"):
        gamma = float(np.min(np.atleast_1d(obs.gamma)))
        a = neso_analysis()
        out["theorem1"] = {"text": "Theorem 1: gamma / (lam_max(P) L) > 1",
                           "value": gamma / a.gamma_min(L) if L > 0 else math.inf,
                           "holds": gamma > a.gamma_min(L)}
        v = gamma * (1.0 - 0.5 * L) - a.lam_max_P * L
        out["eq54a"] = {"text": "(54): gamma (1 - L/2) - lam_max(P) L > 0", "value": v,
                        "holds": v > 0}
        v = float(np.min(K20)) - 0.5 * (gamma * L + lam_M ** 2)
        out["eq54b"] = {"text": "(54): min K20 - (gamma L + lam_max(M0)^2)/2 > 0",
                        "value": v, "holds": v > 0}
        if scenario.sim.timing == "sampled" and scenario.sim.sample_period:
            disc = getattr(obs, "discretisation", "euler")
            m = int(getattr(obs, "rate", 1))
            h = float(scenario.sim.sample_period) / m
            gamma_max = max(float(np.max(np.atleast_1d(obs.gamma))), gamma)
            limit = _DISC_LIMIT.get(disc)
            text = (f"sampled NESO ({disc}, h = Ts/{m}): gamma h < {limit:g}" if limit
                    else f"sampled NESO ({disc}, h = Ts/{m}): stable for every gamma h")
            v = gamma_max * h
            out["sampled_neso"] = {"text": text, "value": v,
                            "holds": True if limit is None else v < limit}
    del kind
    return out
