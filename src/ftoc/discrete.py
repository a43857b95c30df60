"""Discretisations of the NESO (eqs. 17-18) over one controller sample.

A digital controller samples the measurement y_k and computes u_k at t_k = k Ts, then holds
both until the next sample.  The observer is advanced from t_k to t_k + Ts with y and the
(saturated) input u held, in ``m >= 1`` substeps of length ``h = Ts / m`` (``m`` is the
"NESO rate": the observer runs m times faster than the control law).  With the switching
function in its linear branch (g(x~) = x~, |x~| <= eps) the observer (17) of joint i is

    x^' = A_i x^ + B w_i + L_i y_i,     w = F(y, x^2) + H(y) u                     (17)

    A_i = [[-3 g, 1, 0], [-3 g^2, 0, 1], [-g^3, 0, 0]],  B = [0, 1, 0]^T,
    L_i = [3 g, 3 g^2, g^3]^T,                           g = gamma_i,

whose eigenvalues are all -gamma_i (the characteristic polynomial is (s + gamma_i)^3).  The
discretisations (:data:`DISCRETISATIONS`):

``"euler"``
    forward Euler, x^ <- x^ + h f(x^) per substep, f the right-hand side of eq. (17)
    (:func:`ftoc.observers.eso_derivative`).  With m = 1 this is the sampled observer of
    :func:`ftoc.loop.sample_controller` bit for bit.  Global order 1 in h; one model
    evaluation per substep; the linear part is stable for gamma h < 2 (beyond 1 the error
    oscillates from sample to sample).
``"rk4"``
    classical fourth-order Runge-Kutta per substep, the nominal model F(y, x^2) + H(y) u
    re-evaluated at each stage (y and u held).  Global order 4 in h; four model evaluations
    (robot dynamics and one Cholesky solve each) per substep; the linear part is stable for
    gamma h < 2.785 (the RK4 stability interval on the negative real axis).
``"zoh"``
    exact zero-order-hold discretisation of the linear error dynamics: per joint

        x^+ = Phi_i x^ + Gw_i w + Gy_i y,   [Phi Gw Gy] = the first 3 rows of
        expm([[A_i, B, L_i], [0, 0, 0], [0, 0, 0]] h),

    precomputed at configuration time with :func:`scipy.linalg.expm`.  The model term
    w = F(y, x^2) + H(y) u is *held* over each substep at its value at the substep's start
    (one model evaluation per substep, like Euler): it depends on x^2 through C0(y, x^2)
    x^2, so holding it is the approximation of this scheme, global order 1 in h in general
    and exact when w does not change over the substep (the linear ESO with a held input:
    then the update is the matrix exponential, to round-off).  The linear part is stable
    for every h.  *Nonlinear branch*: a joint whose |x~1| = |y - x^1| exceeds its eps at
    the start of a substep takes, instead, one classical RK4 step of its own three
    equations (17) with the switching g of eq. (18) and the same held w; the branch is
    decided at the start of each substep.

The kernel :func:`neso_step` advances the observer state in place and never allocates: the
caller passes the nominal robot's dispatch triple ``(nk, nip, nfp)`` (as
:func:`ftoc.controllers.dispatch.control_eval` receives it) and the scratch buffers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ftoc._jit import kernel
from ftoc.errors import ScenarioError
from ftoc.layout import Layout
from ftoc.observers import (
    DISCRETISATIONS,
    EPS,
    GAMMA,
    LAM,
    NESO,
    NESO_PARAMS,
    eso_derivative,
    g_fal,
)
from ftoc.robots.model import robot_dynamics

#: the discretisations (:data:`ftoc.observers.DISCRETISATIONS`); their kind tags:
DISC_EULER, DISC_RK4, DISC_ZOH = range(3)

#: the packed parameter vector: per joint the ZOH transition Phi (row-major 3x3), the input
#: columns Gw (of w) and Gy (of y); then the kind, the rate m and the substep h = Ts / m.
#: Euler and RK4 leave the ZOH blocks at zero.
DISC_PARAMS = Layout(
    per_joint=("p00", "p01", "p02", "p10", "p11", "p12", "p20", "p21", "p22",
               "gw0", "gw1", "gw2", "gy0", "gy1", "gy2"),
    scalars=("kind", "rate", "h"))
(P00, P01, P02, P10, P11, P12, P20, P21, P22,
 GW0, GW1, GW2, GY0, GY1, GY2) = DISC_PARAMS.blocks()
D_KIND, D_RATE, D_H = DISC_PARAMS.scalar_index()
_DNB = DISC_PARAMS.nblocks

#: rows of the scratch ``work`` array of :func:`neso_step` (shape (WORK_ROWS, 3 n))
WORK_ROWS = 5


def eso_matrices(gamma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, L)`` of one joint's observer (17) in its linear branch (module docstring)."""
    g = float(gamma)
    A = np.array([[-3.0 * g, 1.0, 0.0], [-3.0 * g * g, 0.0, 1.0], [-g ** 3, 0.0, 0.0]])
    B = np.array([0.0, 1.0, 0.0])
    L = np.array([3.0 * g, 3.0 * g * g, g ** 3])
    return A, B, L


def zoh_matrices(gamma: float, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Phi, Gw, Gy)``: the exact ZOH discretisation of one joint over ``h``.

    ``[Phi Gw Gy]`` is the top of expm(h [[A, B, L], [0, 0, 0], [0, 0, 0]]) (Van Loan's
    augmented-matrix form of Phi = e^(A h), Gamma = int_0^h e^(A s) ds [B L]).
    """
    from scipy.linalg import expm

    A, B, L = eso_matrices(gamma)
    aug = np.zeros((5, 5))
    aug[:3, :3] = A
    aug[:3, 3] = B
    aug[:3, 4] = L
    E = expm(aug * h)
    return E[:3, :3].copy(), E[:3, 3].copy(), E[:3, 4].copy()


@dataclass(frozen=True)
class ObserverDiscretisation:
    """How the sampled controller advances its NESO over one sample period.

    Parameters
    ----------
    discretisation : ``"euler"`` (today's), ``"rk4"`` or ``"zoh"`` (module docstring).
    rate : substeps per controller period, an integer >= 1 (the NESO rate m).

    Scenario keys: ``controller.observer.discretisation`` and ``controller.observer.rate``
    (fields of :class:`ftoc.observers.NESO`; :meth:`of` reads them); the errors name them.
    """

    discretisation: str = "euler"
    rate: int = 1

    @classmethod
    def of(cls, observer: NESO) -> ObserverDiscretisation:
        """The discretisation a NESO configuration asks for."""
        return cls(observer.discretisation, observer.rate)

    def validate(self) -> None:
        if not isinstance(self.discretisation, str) or \
                self.discretisation.lower() not in DISCRETISATIONS:
            raise ScenarioError(f"controller.observer.discretisation must be one of "
                                f"{DISCRETISATIONS}, got {self.discretisation!r}",
                                key="controller.observer.discretisation")
        r = self.rate
        ok = (not isinstance(r, bool) and isinstance(r, (int, float, np.integer, np.floating))
              and math.isfinite(r) and float(r) == int(r) and int(r) >= 1)
        if not ok:
            raise ScenarioError(f"controller.observer.rate must be an integer >= 1 (substeps "
                                f"per controller period), got {r!r}",
                                key="controller.observer.rate")

    @property
    def kind(self) -> int:
        """The kind tag (:data:`DISC_EULER`, :data:`DISC_RK4`, :data:`DISC_ZOH`)."""
        self.validate()
        return DISCRETISATIONS.index(self.discretisation.lower())

    def compile(self, op: np.ndarray, n: int, sample_period: float) -> np.ndarray:
        """The packed vector (:data:`DISC_PARAMS`) for the NESO ``op`` over ``sample_period``.

        ``op`` is the observer's vector (:data:`ftoc.observers.NESO_PARAMS`, e.g.
        ``NESO(...).compile(n)``): the ZOH matrices depend on each joint's gamma.
        """
        self.validate()
        ts = float(sample_period)
        if not (math.isfinite(ts) and ts > 0):
            raise ScenarioError(f"sim.sample_period must be finite and > 0, got "
                                f"{sample_period}", key="sim.sample_period")
        op = np.asarray(op, dtype=float)
        if op.shape != (NESO_PARAMS.size(n),):
            raise ValueError(f"observer parameters must have {NESO_PARAMS.size(n)} entries "
                             f"for {n} joints, got shape {op.shape}")
        m = int(self.rate)
        h = ts / m
        kind = self.kind
        vals: dict[str, Any] = {nm: np.zeros(n) for nm in DISC_PARAMS.per_joint}
        if kind == DISC_ZOH:
            gam = NESO_PARAMS.unpack(n, op)["gamma"]
            for i in range(n):
                phi, gw, gy = zoh_matrices(gam[i], h)
                for r in range(3):
                    for c in range(3):
                        vals[f"p{r}{c}"][i] = phi[r, c]
                    vals[f"gw{r}"][i] = gw[r]
                    vals[f"gy{r}"][i] = gy[r]
        vals.update(kind=float(kind), rate=float(m), h=h)
        return DISC_PARAMS.pack(n, vals)

    def to_dict(self) -> dict:
        return {"discretisation": self.discretisation.lower(), "rate": int(self.rate)}


def new_work(n: int) -> np.ndarray:
    """Scratch for :func:`neso_step`: shape (:data:`WORK_ROWS`, 3 n)."""
    return np.zeros((WORK_ROWS, 3 * n))


# --- compiled kernels ----------------------------------------------------------------------
@kernel
def _model(nk, nip, nfp, y, x, v, M0, C0, G0):  # pragma: no cover - compiled
    """M0(y), C0(y, x^2), G0(y) with x^2 read from the observer state x (3n)."""
    n = y.shape[0]
    for i in range(n):
        v[i] = x[n + i]
    robot_dynamics(nk, nip, nfp, y, v, M0, C0, G0)


@kernel
def _joint_rhs(x1, x2, x3, yi, wi, gam, lam, eps, out):  # pragma: no cover - compiled
    """Eq. (17) of one joint with the model term w held: into out[0:3]."""
    g = g_fal(yi - x1, lam, eps)
    out[0] = x2 + 3.0 * gam * g
    out[1] = wi + x3 + 3.0 * gam * gam * g
    out[2] = gam * gam * gam * g


@kernel
def neso_step(dp, op, y, xh, usat, nk, nip, nfp, have_model, M0, C0, G0, v, L, rhs, acc,
              work):  # pragma: no cover - compiled
    """Advance the NESO state ``xh`` (3n) in place over one controller sample.

    Parameters
    ----------
    dp : the discretisation (:data:`DISC_PARAMS`, :meth:`ObserverDiscretisation.compile`).
    op : the observer (:data:`ftoc.observers.NESO_PARAMS`).
    y, usat : the held measurement and saturated input (n).
    xh : the observer state [x^1, x^2, x^3] (3n), advanced in place by Ts = m h.
    nk, nip, nfp : the nominal robot's dispatch triple (``robot_dynamics``).
    have_model : True if M0, C0, G0 already hold the nominal model at (y, x^2) of the
        current ``xh`` (as :func:`ftoc.loop.control_at` leaves them for the proposed
        controller): the first evaluation then skips the robot dynamics.
    M0, C0, G0 : (n, n), (n, n), (n): overwritten with the model at the last evaluation.
    v, L, rhs, acc : scratch of sizes n, (n, n), n, n.
    work : scratch (:data:`WORK_ROWS`, 3n) (:func:`new_work`).

    Returns False if a nominal mass matrix was not positive definite (``xh`` is then
    partially advanced), True otherwise.
    """
    n = y.shape[0]
    nx = 3 * n
    base = _DNB * n
    kind = int(dp[base + D_KIND])
    m = int(dp[base + D_RATE])
    h = dp[base + D_H]
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xs = work[4]
    for s in range(m):
        if not (have_model and s == 0):
            _model(nk, nip, nfp, y, xh, v, M0, C0, G0)
        if not eso_derivative(op, y, xh, usat, M0, C0, G0, L, rhs, acc, k1):
            return False
        if kind == DISC_EULER:
            for i in range(nx):
                xh[i] += h * k1[i]
        elif kind == DISC_RK4:
            for i in range(nx):
                xs[i] = xh[i] + 0.5 * h * k1[i]
            _model(nk, nip, nfp, y, xs, v, M0, C0, G0)
            if not eso_derivative(op, y, xs, usat, M0, C0, G0, L, rhs, acc, k2):
                return False
            for i in range(nx):
                xs[i] = xh[i] + 0.5 * h * k2[i]
            _model(nk, nip, nfp, y, xs, v, M0, C0, G0)
            if not eso_derivative(op, y, xs, usat, M0, C0, G0, L, rhs, acc, k3):
                return False
            for i in range(nx):
                xs[i] = xh[i] + h * k3[i]
            _model(nk, nip, nfp, y, xs, v, M0, C0, G0)
            if not eso_derivative(op, y, xs, usat, M0, C0, G0, L, rhs, acc, k4):
                return False
            for i in range(nx):
                xh[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        else:  # ZOH; acc holds the model term w = F(y, x^2) + H(y) u at the substep start
            for i in range(n):
                x1 = xh[i]
                x2 = xh[n + i]
                x3 = xh[2 * n + i]
                w = acc[i]
                yi = y[i]
                eps = op[EPS * n + i]
                if abs(yi - x1) <= eps:
                    xh[i] = (dp[P00 * n + i] * x1 + dp[P01 * n + i] * x2
                             + dp[P02 * n + i] * x3 + dp[GW0 * n + i] * w
                             + dp[GY0 * n + i] * yi)
                    xh[n + i] = (dp[P10 * n + i] * x1 + dp[P11 * n + i] * x2
                                 + dp[P12 * n + i] * x3 + dp[GW1 * n + i] * w
                                 + dp[GY1 * n + i] * yi)
                    xh[2 * n + i] = (dp[P20 * n + i] * x1 + dp[P21 * n + i] * x2
                                     + dp[P22 * n + i] * x3 + dp[GW2 * n + i] * w
                                     + dp[GY2 * n + i] * yi)
                else:  # nonlinear branch: one RK4 step of this joint's (17), w held
                    gam = op[GAMMA * n + i]
                    lam = op[LAM * n + i]
                    _joint_rhs(x1, x2, x3, yi, w, gam, lam, eps, k1)
                    _joint_rhs(x1 + 0.5 * h * k1[0], x2 + 0.5 * h * k1[1],
                               x3 + 0.5 * h * k1[2], yi, w, gam, lam, eps, k2)
                    _joint_rhs(x1 + 0.5 * h * k2[0], x2 + 0.5 * h * k2[1],
                               x3 + 0.5 * h * k2[2], yi, w, gam, lam, eps, k3)
                    _joint_rhs(x1 + h * k3[0], x2 + h * k3[1], x3 + h * k3[2], yi, w, gam,
                               lam, eps, k4)
                    xh[i] = x1 + h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
                    xh[n + i] = x2 + h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
                    xh[2 * n + i] = x3 + h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2]
                                                    + k4[2])
    return True
