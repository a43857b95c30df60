"""The gain rule of the Section V benches: the linearised sampled loop at the final bound.

Near e = 0 and at the final bound rho_inf the laws are PD laws on each joint (the NESO's
compensation and the fractional terms aside):

    proposed:  u = -Kp e - Kd e',  Kp = Phi^2 + K20 K10,  Kd = K20 + M0 K10,  Phi = 1 / rho_inf
    BC:        u = -Kp e - Kd e',  Kp = K2 K1 + 1,        Kd = K2 + M0 K1

(docs/digital.md, section 6).  Each joint i is linearised alone: its hydraulic actuator at
the null (blocked linearisation of ``ftoc.actuators.actuator_derivative`` by finite
differences, spool on its positive side, at mid-travel) driven by the command (volts through
the assumed map on the valve-only bench; the torque command through the inner loop on the
force-loop bench), the link's nominal inertia M_i at the reference's centre, q'' = tau /
M_i; zero-order hold at the sample period Ts; the PD law on the true position and velocity.
The figure of merit is rho, the spectral radius of the sampled loop (the chambers' common
mode, an eigenvalue at 1 - 3e-5 which the torque does not see, left out): rho < 1 is stable,
and 1 - rho the decay per sample.

The rule (docs/digital.md, "Gains for the benches"):

* **the proposed controller**: Kp is at least Phi^2 = 2713 N.m/rad whatever its gains; per
  joint, the damping Kd (and, with the inner loop, the inner loop's phase margin) that
  minimise rho at Kp = Phi^2 + K20 K10, with K10 kept at 0.7 x Section IV's (the position
  loop's rate of the bench file), so K20 = Kd - M0 K10; the fractional gains K11, K21 set
  so that their local gain beta K |x|^(beta - 1) equals the linear gain's at |z| = 1e-4
  and |e2| = 1e-4 rad/s (K11 = K10 x, K21 = K20 x, x = 1e-4^(1 - beta) / beta = 0.166):
  larger, their local gain near zero (infinite at zero) makes the sampled command chatter.
  The NESO's gamma is not in this analysis (it takes the true velocity): 150, about 0.4 of
  the inner loop's bandwidth, measured in closed loop (docs/digital.md);
* **BC**: the stiffest (K1, K2) of a log grid whose loop decays by 3 % per sample at least
  (rho <= 0.97; the inner loop at its own rule's 60 deg); where none does, the (K1, K2) of
  the smallest rho on a wider grid.

With the inner loop the margins can be scanned too (``--margins``): on joint 3 a slower
inner loop (85 deg) lets the true-velocity PD decay, but the proposed controller, whose
NESO then sees a 37 rad/s actuator, diverges in closed loop; the bench keeps 60 deg.

    PYTHONPATH=src python benchmarks/section_v_gain_rule.py [--bench force|valve]
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np
from scipy.linalg import expm

from ftoc.actuators import ACT_HYDRAULIC, HydraulicActuator, actuator_derivative
from ftoc.scenario import load_scenario

BENCHES = {"valve": "scenarios/paper_experiment.toml",
           "force": "scenarios/paper_experiment_force_loop.toml"}
#: the bench file's K10 (0.7 x Section IV's): the position loop's rate is kept
K10 = np.array([10.5, 17.5, 14.0])
BETA = 7.0 / 9.0


def linearise(act: HydraulicActuator, i: int, M: float, q_mid: np.ndarray) -> tuple:
    """(A, B) of joint i alone: states (x_v, x_v', P1, P2, q, q'), input the command."""
    n = 3
    if act.force_loop is not None:  # exact transducers: the quantiser has no derivative
        act = dataclasses.replace(act, force_loop=dataclasses.replace(
            act.force_loop, pressure_resolution=0.0))
    ap = act.compile(n)
    x0 = act.initial_state(n)
    idx = [i, n + i, 2 * n + i, 3 * n + i]

    def f(z, u):
        x = x0.copy()
        x[idx] = z[:4]
        q = q_mid.copy()
        q[i] = z[4]
        qd = np.zeros(n)
        qd[i] = z[5]
        uu = np.zeros(n)
        uu[i] = u
        dx = np.zeros_like(x)
        tau = np.zeros(n)
        actuator_derivative(ACT_HYDRAULIC, ap, x, uu, q, qd, dx, tau)
        return np.array([*dx[idx], z[5], tau[i] / M])

    z0 = np.array([0.0, 0.0, x0[2 * n + i], x0[3 * n + i], q_mid[i], 0.0])
    steps = (1e-9, 1e-6, 1.0, 1.0, 1e-7, 1e-7)
    A = np.zeros((6, 6))
    for j, h in enumerate(steps):
        e = np.zeros(6)
        e[j] = h
        A[:, j] = ((f(z0 + e, 0.0) - f(z0, 0.0)) / h if j == 0  # the spool's + side
                   else (f(z0 + e, 0.0) - f(z0 - e, 0.0)) / (2 * h))
    du = 1e-4
    B = (f(z0, du) - f(z0, -du)) / (2 * du)
    return A, B


def discretise(A, B, ts):
    aug = np.zeros((7, 7))
    aug[:6, :6] = A
    aug[:6, 6] = B
    E = expm(aug * ts)
    return E[:6, :6], E[:6, 6]


def rho(Ad, Bd, kp, kd, scale=1.0) -> float:
    """Spectral radius of the PD loop u = -(kp e + kd e') / scale, the common mode left out."""
    K = np.zeros(6)
    K[4], K[5] = kp / scale, kd / scale
    ev = np.linalg.eigvals(Ad - np.outer(Bd, K))
    ev = ev[~((np.abs(ev.imag) < 1e-9) & (np.abs(ev.real - 1.0) < 1e-3))]
    return float(np.max(np.abs(ev)))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", default="force", choices=BENCHES)
    ap.add_argument("--margins", type=float, nargs="+",
                    default=[60.0])
    ap.add_argument("--rho-bc", type=float, default=0.97,
                    help="BC: the largest spectral radius accepted (0.97: 3 %% per sample)")
    a = ap.parse_args()
    sc = load_scenario(BENCHES[a.bench])
    act = sc.plant.actuator
    ts = sc.sim.sample_period
    centre = np.asarray(sc.reference.evaluate(0.0)[0][0], float)  # xd(0) lies on the centre
    q_mid = np.array([j.q_mid for j in act.joints])
    Mn = np.diag(sc.robot.mass(q_mid))
    rho_inf = sc.funnel.bounds(1e3, 3)[0, 3, 0]
    phi2 = 1.0 / rho_inf ** 2
    force = act.force_loop is not None
    print(f"{a.bench} bench, Ts = {ts * 1e3:g} ms, rho_inf = {math.degrees(rho_inf):.2f} deg, "
          f"Phi^2 = {phi2:.0f} N.m/rad, M0 at mid-travel = {np.round(Mn, 4).tolist()} "
          f"(xd(0) = {np.round(np.degrees(centre), 1).tolist()} deg)")
    kds = np.geomspace(0.3, 300.0, 160)
    margins = a.margins if force else [None]
    best = []
    for i in range(3):
        rows = []
        for pm in margins:
            if force:
                pms = np.full(3, 60.0)
                pms[i] = pm
                ai = dataclasses.replace(act, force_loop=dataclasses.replace(
                    act.force_loop, phase_margin_deg=tuple(pms)))
                scale = 1.0
            else:
                ai = act
                scale = float(act.compile(3)[i])  # k_tv: u / k_tv volts
            Ad, Bd = discretise(*linearise(ai, i, Mn[i], q_mid), ts)
            r = np.array([rho(Ad, Bd, phi2 + max(kd - Mn[i] * K10[i], 0.0) * K10[i], kd,
                              scale) for kd in kds])
            k = int(np.argmin(r))
            ok = kds[r < 1.0]
            rows.append((r[k], kds[k], pm, ok, Ad, Bd, scale))
            print(f"  joint {i + 1}" + (f", inner phase margin {pm:4.1f} deg" if force else "")
                  + f": min rho {r[k]:.4f} at Kd = {kds[k]:6.2f} N.m.s/rad; stable for Kd in "
                  + (f"[{ok.min():.1f}, {ok.max():.1f}]" if ok.size else "none"))
        best.append(min(rows, key=lambda x: x[0]))
    x = 1e-4 ** (1 - BETA) / BETA
    print("\nthe rule's proposed controller:")
    kd = np.array([b[1] for b in best])
    k20 = np.maximum(kd - Mn * K10, 0.0)
    print(f"  inner phase margins (deg): {[b[2] for b in best]}")
    print(f"  rho at the final bound: {np.round([b[0] for b in best], 4).tolist()}")
    print(f"  K10 = {K10.tolist()}, K11 = {np.round(K10 * x, 3).tolist()}, "
          f"K20 = {np.round(k20, 3).tolist()}, K21 = {np.round(k20 * x, 3).tolist()}")
    print(f"\nthe rule's BC (the stiffest with rho <= {a.rho_bc:g}):")
    grid = np.geomspace(0.01, 200.0, 90)
    k1s, k2s, rs = [], [], []
    for i, b in enumerate(best):
        _, _, _, _, Ad, Bd, scale = b
        cand = [(k2 * k1 + 1.0, k1, k2, r) for k1 in grid for k2 in grid
                for r in [rho(Ad, Bd, k2 * k1 + 1.0, k2 + Mn[i] * k1, scale)] if r <= a.rho_bc]
        if not cand:  # none decays as fast: the least unstable of a wider grid
            wide = np.geomspace(1e-3, 200.0, 90)
            r, k1, k2 = min((rho(Ad, Bd, k2 * k1 + 1.0, k2 + Mn[i] * k1, scale), k1, k2)
                            for k1 in wide for k2 in wide)
            kp = k2 * k1 + 1.0
            print(f"  joint {i + 1}: no (K1, K2) with rho <= {a.rho_bc:g}; the smallest rho:")
        else:
            kp, k1, k2, r = max(cand)
        k1s.append(k1)
        k2s.append(k2)
        rs.append(r)
        print(f"  joint {i + 1}: K1 = {k1:.3f}, K2 = {k2:.3f} (Kp = {kp:.1f} N.m/rad, "
              f"Kd = {k2 + Mn[i] * k1:.2f}, rho {r:.4f})")
    print(f"  K1 = {np.round(k1s, 3).tolist()}, K2 = {np.round(k2s, 3).tolist()}")


if __name__ == "__main__":
    main()
