"""The Section IV closed loop in plain numpy: the peers' side of ``bench_peers.py``.

An independent implementation of what ftoc simulates (``ftoc.paper.reproduction_scenario``),
written from the paper's geometry and laws (``../shared/paper/notes.md``) the way a scipy user
would write it, as ``f(t, x)``:

* arm: two point masses, ``m2`` at the end of link 2 and ``m3 + payload`` at the end of link
  3 (``m1`` sits on the yaw axis); M from the kinetic energy in cylindrical coordinates
  (yaw radius ``r``, height ``h``), C from the Christoffel symbols of M, G from the potential,
  J the linear end-effector Jacobian of ``p = [r cos q1, r sin q1, l1 + h]``;
* plant: friction ``b qd + c tanh(qd / psi)``, ``+J^T f`` with f = [0, 0, 100] N from 15 s,
  0.8 efficiency, saturation at 2000 N.m;
* measurement: the position plus ftoc's noise samples (``MeasurementNoise.table``, the same
  numbers), each held 0.1 s;
* the three laws (BC, FBCST, proposed) with the guard and the ``z_reg`` floor, and the NESO.

Only the noise table is taken from ftoc; everything else is written here.
"""

from __future__ import annotations

import math

import numpy as np

# --- Section IV constants (the paper, notes.md) --------------------------------------------
L1, L2, L3 = 0.1, 0.5, 0.2
M2, M3 = 0.5, 0.5
GRAV = 9.81
PAYLOAD = 0.25
FRIC_B, FRIC_C, FRIC_PSI = 5.0, 5.0, 50.0
KAPPA = 0.8
UMAX = 2000.0
FORCE_Z = 100.0
FORCE_ONSET = 15.0
HOLD = 0.1
DEG = math.pi / 180.0
XD_OFF = np.array([0.0, 30.0, 45.0]) * DEG
XD_AMP = np.array([45.0, 22.5, 30.0]) * DEG
XD_PH = np.array([0.0, 0.5, 0.5])
OMEGA = 2.0 * math.pi * 0.5
RHO0, RHO_INF, RATE = 0.805, 5e-3, 0.4
Q0 = np.array([0.0, 22.9, 28.6]) * DEG
BC_K1 = np.array([45.0, 75.0, 60.0])
BC_K2 = 75.0
K10 = np.array([15.0, 25.0, 20.0])
K11 = np.array([30.0, 50.0, 40.0])
K20, K21 = 15.0, 60.0
BETA = 7.0 / 9.0
Z_REG = 1e-6
GUARD = 1e-3
GAMMA, EPS, LAM = 500.0, 2.8, 0.91


class Diverged(RuntimeError):
    """The closed loop left the finite numbers (or the wall-clock budget ran out)."""


def arm(q, qd, payload):
    """M, Christoffel-form C and G of the arm with ``payload`` kg at the end effector.

    Parameters
    ----------
    q, qd : ndarray (3,)
        Joint positions and velocities.
    payload : float
        Point mass (kg) at the end effector.

    Returns
    -------
    M, C : ndarray (3, 3)
    G : ndarray (3,)
    """
    m3 = M3 + payload
    s2, c2 = math.sin(q[1]), math.cos(q[1])
    s3, c3 = math.sin(q[2]), math.cos(q[2])
    s23, c23 = math.sin(q[1] + q[2]), math.cos(q[1] + q[2])
    r = L2 * c2 + L3 * c23
    h = L2 * s2 + L3 * s23
    # T = 1/2 sum m (r^2 q1'^2 + r'^2 + h'^2); the elbow pair is a planar 2-link arm.
    M = np.zeros((3, 3))
    M[0, 0] = M2 * (L2 * c2) ** 2 + m3 * r * r
    M[1, 1] = M2 * L2 * L2 + m3 * (L2 * L2 + L3 * L3 + 2 * L2 * L3 * c3)
    M[1, 2] = M[2, 1] = m3 * (L3 * L3 + L2 * L3 * c3)
    M[2, 2] = m3 * L3 * L3
    dM = np.zeros((3, 3, 3))  # dM[k] = dM / dq_k
    dM[1, 0, 0] = -2 * M2 * L2 * L2 * c2 * s2 - 2 * m3 * r * h  # dr/dq2 = -h
    dM[2, 0, 0] = -2 * m3 * r * L3 * s23
    dM[2, 1, 1] = -2 * m3 * L2 * L3 * s3
    dM[2, 1, 2] = dM[2, 2, 1] = -m3 * L2 * L3 * s3
    # C_kj = sum_i Gamma_ijk qd_i, Gamma_ijk = (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) / 2
    gam = 0.5 * (dM + dM.transpose(2, 1, 0) - dM.transpose(1, 0, 2))
    C = np.tensordot(qd, gam, axes=(0, 0))
    G = np.array([0.0, GRAV * (M2 * L2 * c2 + m3 * r), GRAV * m3 * L3 * c23])
    return M, C, G


def _christoffel_check():
    """gam[i, k, j] as written above equals the textbook index form (run once at import)."""
    rng = np.random.default_rng(0)
    dM = rng.standard_normal((3, 3, 3))
    dM = dM + dM.transpose(0, 2, 1)
    gam = 0.5 * (dM + dM.transpose(2, 1, 0) - dM.transpose(1, 0, 2))
    for i in range(3):
        for k in range(3):
            for j in range(3):
                ref = 0.5 * (dM[i, k, j] + dM[j, k, i] - dM[k, i, j])
                assert abs(gam[i, k, j] - ref) < 1e-12


_christoffel_check()


def jacobian(q):
    """Linear end-effector Jacobian (3 x 3) of ``p = [r cos q1, r sin q1, l1 + h]``."""
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s2, c2 = math.sin(q[1]), math.cos(q[1])
    s23, c23 = math.sin(q[1] + q[2]), math.cos(q[1] + q[2])
    r = L2 * c2 + L3 * c23
    h = L2 * s2 + L3 * s23
    return np.array([[-r * s1, -h * c1, -L3 * s23 * c1],
                     [r * c1, -h * s1, -L3 * s23 * s1],
                     [0.0, r, L3 * c23]])


def reference(t):
    """xd and its first two derivatives at time t (rad)."""
    a = OMEGA * t + XD_PH
    s, c = np.sin(a), np.cos(a)
    return XD_OFF + XD_AMP * s, XD_AMP * OMEGA * c, -XD_AMP * OMEGA**2 * s


def bounds(t):
    """Upper bound ebar(t) and its two derivatives (the lower bound is -ebar)."""
    ex = (RHO0 - RHO_INF) * math.exp(-RATE * t)
    return ex + RHO_INF, -RATE * ex, RATE * RATE * ex


def spow(x, c):
    """|x|^c sign(x), elementwise (eq. 3)."""
    return np.sign(x) * np.abs(x) ** c


class Loop:
    """The Section IV closed loop for one controller, as plain numpy functions.

    Parameters
    ----------
    controller : {"BC", "FBCST", "Proposed"}
    noise : ndarray (rows, 3)
        Measurement noise samples in rad, row ``k`` held on ``[k HOLD, (k + 1) HOLD)``.
    deadline : float, optional
        ``time.perf_counter()`` value after which :meth:`rhs` raises :class:`Diverged`
        (a wall-clock budget for the slow peers).
    """

    def __init__(self, controller, noise, deadline=math.inf):
        self.name = controller
        self.noise = np.asarray(noise, dtype=float)
        self.nx = 15 if controller == "Proposed" else 6
        self.evals = 0
        self.deadline = deadline

    def x0(self):
        """The initial state [q, qd] (+ the NESO's [y(0), 0, 0])."""
        x = np.concatenate([Q0, np.zeros(3)])
        if self.name == "Proposed":
            x = np.concatenate([x, Q0 + self.noise[0], np.zeros(6)])
        return x

    def row(self, t):
        """The noise row in force on the hold interval starting at or before t."""
        return min(int(math.floor(t / HOLD + 1e-9)), self.noise.shape[0] - 1)

    # -- controller ----------------------------------------------------------------------
    def control(self, t, y, qd, xh):
        """Saturated torque and the NESO's derivative at time t (None without observer)."""
        xd, xdd, xddd = reference(t)
        v = xh[3:6] if self.name == "Proposed" else qd
        M0, C0, G0 = arm(y, v, 0.0)
        if self.name == "BC":
            e1 = y - xd
            alpha = xdd - BC_K1 * e1
            alphad = xddd - BC_K1 * (v - xdd)
            u = -BC_K2 * (v - alpha) - e1 + C0 @ alpha + G0 + M0 @ alphad
        else:
            eb, ebd, ebdd = bounds(t)
            el, eu, eld, eud, eldd, eudd = -eb, eb, -ebd, ebd, -ebdd, ebdd
            w = GUARD * (eu - el)
            e = np.clip(y - xd, el + w, eu - w)
            a, b = e - el, eu - e
            z = 0.5 * np.log(a / b)
            phi = 0.5 * (1.0 / a + 1.0 / b)
            psi0 = -0.5 * (eld / a + eud / b)
            num = -K10 * z - K11 * spow(z, BETA) - psi0
            alpha = xdd + num / phi
            ed = v - xdd  # chain rule with the velocity the law uses
            ad, bd = ed - eld, eud - ed
            zd = 0.5 * (ad / a - bd / b)
            phid = -0.5 * (ad / a**2 + bd / b**2)
            psi0d = -0.5 * (eldd / a - eld * ad / a**2 + eudd / b - eud * bd / b**2)
            az = np.abs(z)
            dpow = np.maximum(az, Z_REG) ** (BETA - 1.0)
            numd = -K10 * zd - K11 * BETA * dpow * zd - psi0d
            alphad = xddd + (numd * phi - num * phid) / phi**2
            e2 = v - alpha
            u = -phi * z - K20 * e2 - K21 * spow(e2, BETA) + C0 @ alpha + G0 + M0 @ alphad
            if self.name == "Proposed":
                u = u - M0 @ xh[6:9]
        if not np.all(np.isfinite(u)):
            raise Diverged(f"non-finite command at t = {t}")
        usat = np.clip(u, -UMAX, UMAX)
        if self.name != "Proposed":
            return usat, None
        acc = np.linalg.solve(M0, usat - C0 @ xh[3:6] - G0)
        xt = y - xh[0:3]
        g = np.where(np.abs(xt) > EPS, 0.5 * (xt + spow(xt, LAM)), xt)
        dxh = np.concatenate([xh[3:6] + 3 * GAMMA * g, acc + xh[6:9] + 3 * GAMMA**2 * g,
                              GAMMA**3 * g])
        return usat, dxh

    # -- plant -----------------------------------------------------------------------------
    def accel(self, t, q, qd, usat, force_on):
        """True joint acceleration of eq. (1) for the saturated command."""
        M, C, G = arm(q, qd, PAYLOAD)
        rhs = KAPPA * usat - C @ qd - G - FRIC_B * qd - FRIC_C * np.tanh(qd / FRIC_PSI)
        if force_on:
            rhs = rhs - jacobian(q)[2] * FORCE_Z  # +J^T f on the left, f = [0, 0, Fz]
        return np.linalg.solve(M, rhs)

    def _tick(self, x):
        self.evals += 1
        if self.evals % 512 == 0:
            import time
            if time.perf_counter() > self.deadline:
                raise Diverged("wall-clock budget exhausted")
        if not np.all(np.isfinite(x)):
            raise Diverged("non-finite state")

    def rhs(self, t, x, row, force_on):
        """Continuous timing: the closed loop's derivative on one piecewise-constant interval.

        Parameters
        ----------
        t : float
        x : ndarray (nx,)
        row : int
            The noise row of the interval (read at its start, as ftoc reads it).
        force_on : bool
            Whether the end-effector force acts on the interval.
        """
        self._tick(x)
        q, qd = x[0:3], x[3:6]
        y = q + self.noise[row]
        usat, dxh = self.control(t, y, qd, x[6:] if self.nx == 15 else None)
        out = np.empty(self.nx)
        out[0:3] = qd
        out[3:6] = self.accel(t, q, qd, usat, force_on)
        if dxh is not None:
            out[6:] = dxh
        return out

    def plant_rhs(self, t, x, usat, force_on):
        """Sampled timing: the plant alone (6 states) under a held command."""
        self._tick(x)
        out = np.empty(6)
        out[0:3] = x[3:6]
        out[3:6] = self.accel(t, x[0:3], x[3:6], usat, force_on)
        return out
