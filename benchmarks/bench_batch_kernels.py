"""Which form should the batched loop take?  A measurement on BC's RK4 step (the paper's arm).

The question (the batched loop of docs/design.md, "The batched loop: the measured choice"):
B scenario points advanced in lockstep, the batch the innermost, vectorisable dimension,
the kernels written once.  Each form is a whole RK4 step of BC on the Section IV 3-DOF
arm (the reference's sum of sines, the nominal M0, C0, G0, ``bc_law``, the saturation, the
true arm with friction and the efficiency fault, the 3 x 3 Cholesky solve; no force, no
statistics, no log: the work every continuous RK4 step shares):

* **Form A** ("scalar kernels per lane"): ftoc's own kernels (``reference_eval``,
  ``robot_dynamics``, ``bc_law``, ``saturate``, ``plant_accel``, ``cholesky_solve``),
  called for each lane in a ``for b in range(B)`` loop over lane-major arrays (X[b] is a
  lane's state).  Does LLVM vectorise anything across the lanes?
* **Form B** ("lane-generic kernels"): the same arithmetic in the same order, written once
  with a trailing lane axis (X[i, b]) and the lane loop innermost in every kernel, so that
  B = 1 is the scalar run.  The Cholesky solve's early return becomes a per-lane flag.
* **Form B1**: Form B with its lane loops folded away at B = 1 (the lane kernels inlined
  by LLVM, the step's body behind a check that every lane axis is 1, as
  ``ftoc.loop.sized`` makes n = 3 known): does the scalar run pay for the lane loops?
* **Form C**: Form B with its sin, cos and tanh through a vector math library (glibc's
  libmvec; Intel's SVML when the ``icc_rt`` package is installed), 8 lanes per call.

Measured, for each form and B in 1, 4, 8, 16, 32, 64:

* **bit-identity** of every lane's state after ``--steps`` steps against the same point
  run alone by ftoc's kernels (Form A at B = 1; Form C against itself at B = 1, and a
  point over the whole 30 s against ftoc's): ``np.array_equal``, else the largest
  difference in ulp;
* **CPU time per lane-step** (thread CPU time, the forms alternated, ``--rounds`` rounds;
  the host's AVX-512);
* **vectorisation evidence**: the packed double vectors in each driver's LLVM IR
  (``<4 x double>``, ``<8 x double>``), the packed arithmetic on ymm/zmm registers in its
  assembly, its libm call sites and its calls into a vector math library;
* **one kernel at a time** (ns per lane and call) at B = 1 and 16;
* **transcendentals** (sin, cos, exp, tanh, log, pow) over a lane array: time per value and
  bit-identity against the scalar libm call, as numba compiles them and, in C, through each
  vector math library.

Each configuration runs in its own child process with a fresh numba cache
(``NUMBA_CACHE_DIR``): with SVML off (``NUMBA_DISABLE_INTEL_SVML=1``) and, when the
``icc_rt`` package is installed, SVML asked of LLVM by hand.  ``--callgrind`` also counts
instructions per lane-step of Forms A, B and B1 under valgrind (compiled for ``--cg-isa``,
default haswell: AVX2, as valgrind runs no AVX-512).

    PYTHONPATH=src nice -n 10 python benchmarks/bench_batch_kernels.py [--callgrind]
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from callgrind_dumps import callgrind_windows  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
BS = (1, 4, 8, 16, 32, 64)
N = 3  # the arm's joints
NX = 2 * N

TOGGLE_C = r"""
#include <valgrind/callgrind.h>
void bench_start(void) { CALLGRIND_START_INSTRUMENTATION; }
void bench_toggle(void) { CALLGRIND_TOGGLE_COLLECT; }
void bench_dump(const char *name) { CALLGRIND_DUMP_STATS_AT(name); }
"""


# ------------------------------------------------------------------------------ the kernels
def define_kernels():
    """Compile-time definitions (imported in the child only, after its numba environment)."""
    from ftoc._jit import kernel, kernel_flat, kind_tag
    from ftoc.controllers.bc import K1, K2, bc_law
    from ftoc.plant import _NB, FB, FC, FPSI, KAPPA, ONSET, UMAX, plant_accel, saturate
    from ftoc.reference import reference_eval
    from ftoc.robots.model import robot_dynamics

    ARM = kind_tag(0)  # noqa: N806 - the arm's kind tag: its branch only

    # ---------------------------------------------------------------- Form A: ftoc's kernels
    @kernel
    def rhs_a(t, t0, Xs, ks, do_ref, nom_fp, true_fp, pfp, cp, ref_ip, ref_fp, tab, arm,
              ref, q, qd, M0, C0, G0, alpha, alphad, u, usat, tau, M, C, G, p, J, L, rhs,
              qdd, f):
        n = q.shape[0]
        for i in range(n):
            q[i] = Xs[i]
            qd[i] = Xs[n + i]
        if do_ref:
            reference_eval(0, ref_ip, ref_fp, tab, t, 0, ref)
        robot_dynamics(arm, ref_ip, nom_fp, q, qd, M0, C0, G0)
        bc_law(cp, q, qd, ref, M0, C0, G0, alpha, alphad, u)
        saturate(pfp, u, usat)
        ok = plant_accel(arm, ref_ip, true_fp, pfp, t0, f, q, qd, usat, tau, M, C, G, p, J,
                         L, rhs, qdd)
        for i in range(n):
            ks[i] = qd[i]
            ks[n + i] = qdd[i]
        return ok

    @kernel
    def step_a(t, dt, X, K, Xs, nom_fp, true_fp, pfp, cp, ref_ip, ref_fp, tab, arm, ref, q,
               qd, M0, C0, G0, alpha, alphad, u, usat, tau, M, C, G, p, J, L, rhs, qdd, f):
        """One RK4 step of one lane, the native engine's stage times and combination."""
        nx = X.shape[0]
        ok = True
        for r in range(4):
            cs = 0.0 if r == 0 else (1.0 if r == 3 else 0.5)
            for i in range(nx):
                Xs[i] = X[i] + cs * dt * K[r - 1, i] if r > 0 else X[i]
            ok &= rhs_a(t + cs * dt, t, Xs, K[r], r != 2, nom_fp, true_fp, pfp, cp, ref_ip,
                        ref_fp, tab, arm, ref, q, qd, M0, C0, G0, alpha, alphad, u, usat,
                        tau, M, C, G, p, J, L, rhs, qdd, f)
        for i in range(nx):
            X[i] += dt / 6.0 * (K[0, i] + 2.0 * K[1, i] + 2.0 * K[2, i] + K[3, i])
        return ok

    @kernel
    def run_a(nsteps, t0, dt, X, K, Xs, nom_fp, true_fp, pfp, cp, ref_ip, ref_fp, tab, arm,
              ref, q, qd, M0, C0, G0, alpha, alphad, u, usat, tau, M, C, G, p, J, L, rhs,
              qdd, f):
        """Form A: ``nsteps`` steps of B lanes, lane-major arrays, the lanes in lockstep."""
        B = X.shape[0]
        # the arm's n = 3 known to the compiler, as ftoc.loop.sized does for the loop
        if not (X.shape[1] == 6 and q.shape[1] == 3 and qd.shape[1] == 3 and M.shape[1] == 3
                and M.shape[2] == 3 and M0.shape[1] == 3 and M0.shape[2] == 3
                and C.shape[1] == 3 and C.shape[2] == 3 and C0.shape[1] == 3
                and C0.shape[2] == 3 and L.shape[1] == 3 and L.shape[2] == 3
                and G.shape[1] == 3 and G0.shape[1] == 3 and ref.shape[2] == 3
                and alpha.shape[1] == 3 and alphad.shape[1] == 3 and u.shape[1] == 3
                and usat.shape[1] == 3 and tau.shape[1] == 3 and rhs.shape[1] == 3
                and qdd.shape[1] == 3 and K.shape[2] == 6 and Xs.shape[1] == 6
                and J.shape[2] == 3):
            return -1
        bad = 0
        for k in range(nsteps):
            t = t0 + k * dt
            for b in range(B):
                if not step_a(t, dt, X[b], K[b], Xs[b], nom_fp[b], true_fp[b], pfp[b], cp[b],
                              ref_ip, ref_fp, tab, arm, ref[b], q[b], qd[b], M0[b], C0[b],
                              G0[b], alpha[b], alphad[b], u[b], usat[b], tau[b], M[b],
                              C[b], G[b], p[b], J[b], L[b], rhs[b], qdd[b], f):
                    bad += 1
        return bad

    # -------------------------------------------------- Form B: lane-generic, lane innermost
    def lane_kernels(dec):
        """Form B's kernels, compiled with the decorator ``dec`` (B: ``kernel``; B1:
        ``kernel_flat``, so that LLVM inlines them and may fold their lane loops)."""
        @dec
        def reference_l(fp, t, ref):
            """reference_eval's sum of sines (one term per joint), lanes innermost; fp (10, B)."""
            B = ref.shape[2]
            for i in range(3):
                for b in range(B):
                    x0 = fp[i, b]
                    A = fp[3 + i, b]
                    w = fp[6 + i, b]
                    ph = fp[9 + i, b]
                    s = math.sin(w * t + ph)
                    c = math.cos(w * t + ph)
                    ref[0, i, b] = x0 + A * s
                    ref[1, i, b] = 0.0 + A * w * c
                    ref[2, i, b] = 0.0 - A * w * w * s
                    ref[3, i, b] = 0.0 - A * w * w * w * c

        @dec
        def arm3_l(fp, q, qd, M, C, G):
            """arm3_dynamics, lanes innermost: fp (8, B), q, qd (3, B), M, C (3, 3, B)."""
            B = q.shape[1]
            for b in range(B):
                c2 = math.cos(q[1, b])
                s2 = math.sin(q[1, b])
                c3 = math.cos(q[2, b])
                s3 = math.sin(q[2, b])
                c23 = c2 * c3 - s2 * s3
                s23 = s2 * c3 + c2 * s3
                a = fp[0, b]
                bb = fp[1, b]
                c = fp[2, b]
                M[0, 0, b] = a * c2 * c2 + 2.0 * bb * c2 * c23 + c * c23 * c23
                M[0, 1, b] = 0.0
                M[0, 2, b] = 0.0
                M[1, 0, b] = 0.0
                M[2, 0, b] = 0.0
                M[1, 1, b] = a + c + 2.0 * bb * c3
                M[1, 2, b] = c + bb * c3
                M[2, 1, b] = c + bb * c3
                M[2, 2, b] = c
                d11_2 = -2.0 * a * c2 * s2 - 2.0 * bb * (s2 * c23 + c2 * s23) \
                    - 2.0 * c * c23 * s23
                d11_3 = -2.0 * bb * c2 * s23 - 2.0 * c * c23 * s23
                d22_3 = -2.0 * bb * s3
                d23_3 = -bb * s3
                w1 = qd[0, b]
                w2 = qd[1, b]
                w3 = qd[2, b]
                C[0, 0, b] = 0.5 * (d11_2 * w2 + d11_3 * w3)
                C[0, 1, b] = 0.5 * d11_2 * w1
                C[0, 2, b] = 0.5 * d11_3 * w1
                C[1, 0, b] = -0.5 * d11_2 * w1
                C[1, 1, b] = 0.5 * d22_3 * w3
                C[1, 2, b] = 0.5 * d22_3 * w2 + d23_3 * w3
                C[2, 0, b] = -0.5 * d11_3 * w1
                C[2, 1, b] = -0.5 * d22_3 * w2
                C[2, 2, b] = 0.0
                G[0, b] = 0.0
                G[1, b] = fp[3, b] * c2 + fp[4, b] * c23
                G[2, b] = fp[4, b] * c23

        @dec
        def bc_law_l(cp, y, v, ref, M0, C0, G0, alpha, alphad, u):
            """bc_law, lanes innermost: cp (6, B)."""
            B = y.shape[1]
            for i in range(3):
                for b in range(B):
                    k1 = cp[K1 * 3 + i, b]
                    e1 = y[i, b] - ref[0, i, b]
                    alpha[i, b] = ref[1, i, b] - k1 * e1
                    alphad[i, b] = ref[2, i, b] - k1 * (v[i, b] - ref[1, i, b])
            for i in range(3):
                for b in range(B):
                    e1 = y[i, b] - ref[0, i, b]
                    s = -cp[K2 * 3 + i, b] * (v[i, b] - alpha[i, b]) - e1 + G0[i, b]
                    for j in range(3):
                        s += C0[i, j, b] * alpha[j, b] + M0[i, j, b] * alphad[j, b]
                    u[i, b] = s

        @dec
        def accel_l(pfp, t0, q, qd, u, usat, tau, M, C, G, L, rhs, qdd, ok):
            """saturate and plant_accel (no force) with the 3 x 3 Cholesky solve, lanes
            innermost; pfp (17, B); a lane whose M is not positive definite gets ok[b] = 0."""
            B = q.shape[1]
            for i in range(3):
                for b in range(B):
                    lim = pfp[UMAX * 3 + i, b]
                    ui = u[i, b]
                    usat[i, b] = lim if ui > lim else (-lim if ui < -lim else ui)
            for i in range(3):
                for b in range(B):
                    kap = pfp[KAPPA * 3 + i, b] if t0 >= pfp[_NB * 3 + ONSET, b] else 1.0
                    tau[i, b] = kap * usat[i, b]
                    fr = pfp[FB * 3 + i, b] * qd[i, b] + pfp[FC * 3 + i, b] * math.tanh(
                        qd[i, b] / pfp[FPSI * 3 + i, b])
                    s = tau[i, b] - G[i, b] - fr
                    for j in range(3):
                        s -= C[i, j, b] * qd[j, b]
                    rhs[i, b] = s
            # _cholesky_solve_n for n = 3, the same operations in the same order
            for b in range(B):
                good = True
                for j in range(3):
                    s = M[j, j, b]
                    for k in range(j):
                        s -= L[j, k, b] * L[j, k, b]
                    good = good and s > 0.0
                    d = np.sqrt(s if s > 0.0 else 1.0)
                    L[j, j, b] = d
                    for i in range(j + 1, 3):
                        s = M[i, j, b]
                        for k in range(j):
                            s -= L[i, k, b] * L[j, k, b]
                        L[i, j, b] = s / d
                for i in range(3):
                    s = rhs[i, b]
                    for k in range(i):
                        s -= L[i, k, b] * qdd[k, b]
                    qdd[i, b] = s / L[i, i, b]
                for i in range(2, -1, -1):
                    s = qdd[i, b]
                    for k in range(i + 1, 3):
                        s -= L[k, i, b] * qdd[k, b]
                    qdd[i, b] = s / L[i, i, b]
                if not good:
                    ok[b] = 0

        @dec
        def run_b(nsteps, t0, dt, X, K, q, qd, nom_fp, true_fp, pfp, cp, ref_fp, ref, M0, C0, G0,
                  alpha, alphad, u, usat, tau, M, C, G, L, rhs, qdd, ok):
            """Form B: ``nsteps`` steps of B lanes; X (6, B), K (4, 6, B)."""
            B = X.shape[1]
            for k in range(nsteps):
                t = t0 + k * dt
                for r in range(4):
                    cs = 0.0 if r == 0 else (1.0 if r == 3 else 0.5)
                    for i in range(3):  # the stage state, positions and velocities apart
                        for b in range(B):
                            q[i, b] = X[i, b] + cs * dt * K[r - 1, i, b] if r > 0 else X[i, b]
                            qd[i, b] = X[3 + i, b] + cs * dt * K[r - 1, 3 + i, b] if r > 0 \
                                else X[3 + i, b]
                    if r != 2:
                        reference_l(ref_fp, t + cs * dt, ref)
                    arm3_l(nom_fp, q, qd, M0, C0, G0)
                    bc_law_l(cp, q, qd, ref, M0, C0, G0, alpha, alphad, u)
                    arm3_l(true_fp, q, qd, M, C, G)
                    accel_l(pfp, t, q, qd, u, usat, tau, M, C, G, L, rhs, qdd, ok)
                    for i in range(3):
                        for b in range(B):
                            K[r, i, b] = qd[i, b]
                            K[r, 3 + i, b] = qdd[i, b]
                for i in range(6):
                    for b in range(B):
                        X[i, b] += dt / 6.0 * (K[0, i, b] + 2.0 * K[1, i, b] + 2.0 * K[2, i, b]
                                               + K[3, i, b])
            bad = 0
            for b in range(B):
                bad += 1 - ok[b]
            return bad
        return reference_l, arm3_l, bc_law_l, accel_l, run_b

    reference_l, arm3_l, bc_law_l, accel_l, run_b = lane_kernels(kernel)
    steps_b1 = lane_kernels(kernel_flat)[4]

    @kernel
    def run_b1(nsteps, t0, dt, X, K, q, qd, nom_fp, true_fp, pfp, cp, ref_fp, ref, M0, C0,
               G0, alpha, alphad, u, usat, tau, M, C, G, L, rhs, qdd, ok):
        """Form B1: Form B's step, its lane loops folded away at B = 1: the same inlined
        body twice, once where every lane axis is known to be 1 (as ftoc.loop.sized
        makes n = 3 known)."""
        if (X.shape[1] == 1 and K.shape[2] == 1 and q.shape[1] == 1 and qd.shape[1] == 1
                and nom_fp.shape[1] == 1 and true_fp.shape[1] == 1 and pfp.shape[1] == 1
                and cp.shape[1] == 1 and ref_fp.shape[1] == 1 and ref.shape[2] == 1
                and M0.shape[2] == 1 and C0.shape[2] == 1 and G0.shape[1] == 1
                and alpha.shape[1] == 1 and alphad.shape[1] == 1 and u.shape[1] == 1
                and usat.shape[1] == 1 and tau.shape[1] == 1 and M.shape[2] == 1
                and C.shape[2] == 1 and G.shape[1] == 1 and L.shape[2] == 1
                and rhs.shape[1] == 1 and qdd.shape[1] == 1 and ok.shape[0] == 1):
            return steps_b1(nsteps, t0, dt, X, K, q, qd, nom_fp, true_fp, pfp, cp, ref_fp,
                            ref, M0, C0, G0, alpha, alphad, u, usat, tau, M, C, G, L, rhs,
                            qdd, ok)
        return steps_b1(nsteps, t0, dt, X, K, q, qd, nom_fp, true_fp, pfp, cp, ref_fp, ref,
                        M0, C0, G0, alpha, alphad, u, usat, tau, M, C, G, L, rhs, qdd, ok)


    # ------------------------------------------------------------ transcendentals, per lane
    @kernel
    def lanes_sin(x, y, reps):
        for _ in range(reps):
            for b in range(x.shape[0]):
                y[b] = math.sin(x[b])

    @kernel
    def lanes_cos(x, y, reps):
        for _ in range(reps):
            for b in range(x.shape[0]):
                y[b] = math.cos(x[b])

    @kernel
    def lanes_exp(x, y, reps):
        for _ in range(reps):
            for b in range(x.shape[0]):
                y[b] = math.exp(x[b])

    @kernel
    def lanes_tanh(x, y, reps):
        for _ in range(reps):
            for b in range(x.shape[0]):
                y[b] = math.tanh(x[b])

    @kernel
    def lanes_log(x, y, reps):
        for _ in range(reps):
            for b in range(x.shape[0]):
                y[b] = math.log(x[b])

    @kernel
    def lanes_pow(x, y, reps):  # |x|^0.6, spow's fractional power
        for _ in range(reps):
            for b in range(x.shape[0]):
                y[b] = abs(x[b]) ** 0.6

    trans = {"sin": (lanes_sin, math.sin), "cos": (lanes_cos, math.cos),
             "exp": (lanes_exp, math.exp), "tanh": (lanes_tanh, math.tanh),
             "log": (lanes_log, math.log), "pow": (lanes_pow, lambda v: abs(v) ** 0.6)}
    # ---------------------------------------------- one kernel at a time, ``reps`` calls
    @kernel
    def pa_ref(reps, ip, fp, tab, ref):
        if ref.shape[2] != 3:
            return
        for r in range(reps):
            for b in range(ref.shape[0]):
                reference_eval(0, ip, fp, tab, 1e-4 * r, 0, ref[b])

    @kernel
    def pa_arm(reps, arm, ip, fp, q, qd, M, C, G):
        if not (q.shape[1] == 3 and qd.shape[1] == 3 and M.shape[1] == 3 and M.shape[2] == 3
                and C.shape[1] == 3 and C.shape[2] == 3 and G.shape[1] == 3):
            return
        for _ in range(reps):
            for b in range(q.shape[0]):
                robot_dynamics(arm, ip, fp[b], q[b], qd[b], M[b], C[b], G[b])

    @kernel
    def pa_law(reps, cp, q, qd, ref, M0, C0, G0, alpha, alphad, u):
        if not (q.shape[1] == 3 and qd.shape[1] == 3 and M0.shape[1] == 3
                and M0.shape[2] == 3 and C0.shape[1] == 3 and C0.shape[2] == 3
                and G0.shape[1] == 3 and ref.shape[2] == 3 and alpha.shape[1] == 3
                and alphad.shape[1] == 3 and u.shape[1] == 3):
            return
        for _ in range(reps):
            for b in range(q.shape[0]):
                bc_law(cp[b], q[b], qd[b], ref[b], M0[b], C0[b], G0[b], alpha[b], alphad[b],
                       u[b])

    @kernel
    def pa_plant(reps, arm, ip, fp, pfp, q, qd, u, usat, tau, M, C, G, p, J, L, rhs, qdd, f):
        if not (q.shape[1] == 3 and qd.shape[1] == 3 and M.shape[1] == 3 and M.shape[2] == 3
                and C.shape[1] == 3 and C.shape[2] == 3 and G.shape[1] == 3
                and L.shape[1] == 3 and L.shape[2] == 3 and u.shape[1] == 3
                and usat.shape[1] == 3 and tau.shape[1] == 3 and rhs.shape[1] == 3
                and qdd.shape[1] == 3 and J.shape[2] == 3):
            return
        for _ in range(reps):
            for b in range(q.shape[0]):
                saturate(pfp[b], u[b], usat[b])
                plant_accel(arm, ip, fp[b], pfp[b], 0.0, f, q[b], qd[b], usat[b], tau[b],
                            M[b], C[b], G[b], p[b], J[b], L[b], rhs[b], qdd[b])

    @kernel
    def pb_ref(reps, fp, ref):
        for r in range(reps):
            reference_l(fp, 1e-4 * r, ref)

    @kernel
    def pb_arm(reps, fp, q, qd, M, C, G):
        for _ in range(reps):
            arm3_l(fp, q, qd, M, C, G)

    @kernel
    def pb_law(reps, cp, q, qd, ref, M0, C0, G0, alpha, alphad, u):
        for _ in range(reps):
            bc_law_l(cp, q, qd, ref, M0, C0, G0, alpha, alphad, u)

    @kernel
    def pb_plant(reps, fp, pfp, q, qd, u, usat, tau, M, C, G, L, rhs, qdd, ok):
        for _ in range(reps):
            arm3_l(fp, q, qd, M, C, G)
            accel_l(pfp, 0.0, q, qd, u, usat, tau, M, C, G, L, rhs, qdd, ok)

    prof = {"A": (pa_ref, pa_arm, pa_law, pa_plant), "B": (pb_ref, pb_arm, pb_law, pb_plant)}
    return run_a, run_b, run_b1, trans, ARM, prof


#: the 8-lane entry points of each vector math library, by function (AVX-512 calling
#: convention: the argument and the result in one zmm register)
VEC_SYMBOLS = {
    "mvec": {f: f"_ZGVeN8v_{f}" for f in ("sin", "cos", "tanh")},
    "svml_ha": {f: f"__svml_{f}8_ha" for f in ("sin", "cos", "tanh")},
}


def load_veclib(name: str) -> None:
    """Make the library's symbols visible to numba's JIT."""
    import llvmlite.binding as ll
    if name == "mvec":
        ll.load_library_permanently("libmvec.so.1")
    else:
        d = Path(sys.prefix) / "lib"
        ll.load_library_permanently(str(d / "libintlc.so.5"))
        ll.load_library_permanently(str(d / "libsvml.so"))


def define_vector_kernels(veclib: str):
    """Form C: Form B with its transcendentals through a vector math library.

    Each transcendental of a lane loop becomes a call on a lane array (:func:`lanes`):
    8 lanes per call of the library's AVX-512 entry point, the last partial group padded,
    so that a lane's value does not depend on B (B = 1 is one padded call).
    """
    from llvmlite import ir
    from numba import njit, types
    from numba.core import cgutils
    from numba.extending import intrinsic

    from ftoc._jit import kernel
    from ftoc.controllers.bc import K1, K2
    from ftoc.plant import _NB, FB, FC, FPSI, KAPPA, ONSET, UMAX

    load_veclib(veclib)
    syms = VEC_SYMBOLS[veclib]

    def vec8(sym):
        @intrinsic
        def call8(typingctx, x, y, i):
            sig = types.void(x, y, types.intp)

            def codegen(context, builder, signature, args):
                xa = context.make_array(signature.args[0])(context, builder, args[0])
                ya = context.make_array(signature.args[1])(context, builder, args[1])
                vt = ir.VectorType(ir.DoubleType(), 8)
                px = builder.bitcast(builder.gep(xa.data, [args[2]]), vt.as_pointer())
                py = builder.bitcast(builder.gep(ya.data, [args[2]]), vt.as_pointer())
                fn = cgutils.get_or_insert_function(builder.module,
                                                    ir.FunctionType(vt, [vt]), sym)
                builder.store(builder.call(fn, [builder.load(px, align=8)]), py, align=8)
                return context.get_dummy_value()

            return sig, codegen

        return call8

    def lanes(sym):
        call8 = vec8(sym)

        @njit(_nrt=False, forceinline=True)
        def f(x, y, tmp):
            n = x.shape[0]
            m = n - n % 8
            for i in range(0, m, 8):
                call8(x, y, i)
            if m < n:
                for k in range(8):
                    tmp[0, k] = x[m + k] if m + k < n else 0.5
                call8(tmp[0], tmp[1], 0)
                for k in range(n - m):
                    y[m + k] = tmp[1, k]

        return f

    vsin, vcos, vtanh = lanes(syms["sin"]), lanes(syms["cos"]), lanes(syms["tanh"])

    @kernel
    def reference_c(fp, t, ref, S, tmp):
        B = ref.shape[2]
        for i in range(3):
            for b in range(B):
                S[0, b] = fp[6 + i, b] * t + fp[9 + i, b]
            vsin(S[0], S[1], tmp)
            vcos(S[0], S[2], tmp)
            for b in range(B):
                A = fp[3 + i, b]
                w = fp[6 + i, b]
                s = S[1, b]
                c = S[2, b]
                ref[0, i, b] = fp[i, b] + A * s
                ref[1, i, b] = 0.0 + A * w * c
                ref[2, i, b] = 0.0 - A * w * w * s
                ref[3, i, b] = 0.0 - A * w * w * w * c

    @kernel
    def arm3_c(fp, q, qd, M, C, G, S, tmp):
        B = q.shape[1]
        vcos(q[1], S[3], tmp)
        vsin(q[1], S[4], tmp)
        vcos(q[2], S[5], tmp)
        vsin(q[2], S[6], tmp)
        for b in range(B):
            c2 = S[3, b]
            s2 = S[4, b]
            c3 = S[5, b]
            s3 = S[6, b]
            c23 = c2 * c3 - s2 * s3
            s23 = s2 * c3 + c2 * s3
            a = fp[0, b]
            bb = fp[1, b]
            c = fp[2, b]
            M[0, 0, b] = a * c2 * c2 + 2.0 * bb * c2 * c23 + c * c23 * c23
            M[0, 1, b] = 0.0
            M[0, 2, b] = 0.0
            M[1, 0, b] = 0.0
            M[2, 0, b] = 0.0
            M[1, 1, b] = a + c + 2.0 * bb * c3
            M[1, 2, b] = c + bb * c3
            M[2, 1, b] = c + bb * c3
            M[2, 2, b] = c
            d11_2 = -2.0 * a * c2 * s2 - 2.0 * bb * (s2 * c23 + c2 * s23) \
                - 2.0 * c * c23 * s23
            d11_3 = -2.0 * bb * c2 * s23 - 2.0 * c * c23 * s23
            d22_3 = -2.0 * bb * s3
            d23_3 = -bb * s3
            w1 = qd[0, b]
            w2 = qd[1, b]
            w3 = qd[2, b]
            C[0, 0, b] = 0.5 * (d11_2 * w2 + d11_3 * w3)
            C[0, 1, b] = 0.5 * d11_2 * w1
            C[0, 2, b] = 0.5 * d11_3 * w1
            C[1, 0, b] = -0.5 * d11_2 * w1
            C[1, 1, b] = 0.5 * d22_3 * w3
            C[1, 2, b] = 0.5 * d22_3 * w2 + d23_3 * w3
            C[2, 0, b] = -0.5 * d11_3 * w1
            C[2, 1, b] = -0.5 * d22_3 * w2
            C[2, 2, b] = 0.0
            G[0, b] = 0.0
            G[1, b] = fp[3, b] * c2 + fp[4, b] * c23
            G[2, b] = fp[4, b] * c23

    @kernel
    def bc_law_c(cp, y, v, ref, M0, C0, G0, alpha, alphad, u):
        B = y.shape[1]
        for i in range(3):
            for b in range(B):
                k1 = cp[K1 * 3 + i, b]
                e1 = y[i, b] - ref[0, i, b]
                alpha[i, b] = ref[1, i, b] - k1 * e1
                alphad[i, b] = ref[2, i, b] - k1 * (v[i, b] - ref[1, i, b])
        for i in range(3):
            for b in range(B):
                e1 = y[i, b] - ref[0, i, b]
                s = -cp[K2 * 3 + i, b] * (v[i, b] - alpha[i, b]) - e1 + G0[i, b]
                for j in range(3):
                    s += C0[i, j, b] * alpha[j, b] + M0[i, j, b] * alphad[j, b]
                u[i, b] = s

    @kernel
    def accel_c(pfp, t0, q, qd, u, usat, tau, M, C, G, L, rhs, qdd, ok, S, tmp):
        B = q.shape[1]
        for i in range(3):
            for b in range(B):
                lim = pfp[UMAX * 3 + i, b]
                ui = u[i, b]
                usat[i, b] = lim if ui > lim else (-lim if ui < -lim else ui)
        for i in range(3):
            for b in range(B):
                S[0, b] = qd[i, b] / pfp[FPSI * 3 + i, b]
            vtanh(S[0], S[1], tmp)
            for b in range(B):
                kap = pfp[KAPPA * 3 + i, b] if t0 >= pfp[_NB * 3 + ONSET, b] else 1.0
                tau[i, b] = kap * usat[i, b]
                fr = pfp[FB * 3 + i, b] * qd[i, b] + pfp[FC * 3 + i, b] * S[1, b]
                s = tau[i, b] - G[i, b] - fr
                for j in range(3):
                    s -= C[i, j, b] * qd[j, b]
                rhs[i, b] = s
        for b in range(B):
            good = True
            for j in range(3):
                s = M[j, j, b]
                for k in range(j):
                    s -= L[j, k, b] * L[j, k, b]
                good = good and s > 0.0
                d = np.sqrt(s if s > 0.0 else 1.0)
                L[j, j, b] = d
                for i in range(j + 1, 3):
                    s = M[i, j, b]
                    for k in range(j):
                        s -= L[i, k, b] * L[j, k, b]
                    L[i, j, b] = s / d
            for i in range(3):
                s = rhs[i, b]
                for k in range(i):
                    s -= L[i, k, b] * qdd[k, b]
                qdd[i, b] = s / L[i, i, b]
            for i in range(2, -1, -1):
                s = qdd[i, b]
                for k in range(i + 1, 3):
                    s -= L[k, i, b] * qdd[k, b]
                qdd[i, b] = s / L[i, i, b]
            if not good:
                ok[b] = 0

    @kernel
    def run_c(nsteps, t0, dt, X, K, q, qd, nom_fp, true_fp, pfp, cp, ref_fp, ref, M0, C0,
              G0, alpha, alphad, u, usat, tau, M, C, G, L, rhs, qdd, ok, S, tmp):
        """Form C: Form B's step, its sin, cos and tanh 8 lanes per call."""
        B = X.shape[1]
        for k in range(nsteps):
            t = t0 + k * dt
            for r in range(4):
                cs = 0.0 if r == 0 else (1.0 if r == 3 else 0.5)
                for i in range(3):
                    for b in range(B):
                        q[i, b] = X[i, b] + cs * dt * K[r - 1, i, b] if r > 0 else X[i, b]
                        qd[i, b] = X[3 + i, b] + cs * dt * K[r - 1, 3 + i, b] if r > 0 \
                            else X[3 + i, b]
                if r != 2:
                    reference_c(ref_fp, t + cs * dt, ref, S, tmp)
                arm3_c(nom_fp, q, qd, M0, C0, G0, S, tmp)
                bc_law_c(cp, q, qd, ref, M0, C0, G0, alpha, alphad, u)
                arm3_c(true_fp, q, qd, M, C, G, S, tmp)
                accel_c(pfp, t, q, qd, u, usat, tau, M, C, G, L, rhs, qdd, ok, S, tmp)
                for i in range(3):
                    for b in range(B):
                        K[r, i, b] = qd[i, b]
                        K[r, 3 + i, b] = qdd[i, b]
            for i in range(6):
                for b in range(B):
                    X[i, b] += dt / 6.0 * (K[0, i, b] + 2.0 * K[1, i, b] + 2.0 * K[2, i, b]
                                           + K[3, i, b])
        bad = 0
        for b in range(B):
            bad += 1 - ok[b]
        return bad

    @kernel
    def pc_ref(reps, fp, ref, S, tmp):
        for r in range(reps):
            reference_c(fp, 1e-4 * r, ref, S, tmp)

    @kernel
    def pc_arm(reps, fp, q, qd, M, C, G, S, tmp):
        for _ in range(reps):
            arm3_c(fp, q, qd, M, C, G, S, tmp)

    @kernel
    def pc_law(reps, cp, q, qd, ref, M0, C0, G0, alpha, alphad, u):
        for _ in range(reps):
            bc_law_c(cp, q, qd, ref, M0, C0, G0, alpha, alphad, u)

    @kernel
    def pc_plant(reps, fp, pfp, q, qd, u, usat, tau, M, C, G, L, rhs, qdd, ok, S, tmp):
        for _ in range(reps):
            arm3_c(fp, q, qd, M, C, G, S, tmp)
            accel_c(pfp, 0.0, q, qd, u, usat, tau, M, C, G, L, rhs, qdd, ok, S, tmp)

    return run_c, (pc_ref, pc_arm, pc_law, pc_plant)


# ------------------------------------------------------------------------------ the data
def scenario_vectors():
    """The paper's BC scenario, packed by ftoc: (nom_fp, true_fp, plant_p, ctrl_p, ref_ip,
    ref_fp, ref_tab, X0)."""
    from ftoc.loop import prepare
    from ftoc.paper import paper_scenario

    pr = prepare(paper_scenario("BC"))
    m = pr.model
    assert m.ref_ip[-1] == 1, "one sine term per joint"
    from ftoc.engines.native import start
    d, _, _ = start(pr)
    X0 = d.X[:NX].copy()
    return (m.nom_fp.copy(), m.true_fp.copy(), m.plant_p.copy(), m.ctrl_p.copy(),
            m.ref_ip.copy(), m.ref_fp.copy(), m.ref_tab, X0, pr.dt)


def lane_points(B: int, base):
    """B scenario points: the paper's, with the true arm's constants scaled by 1 + 0.02 b
    (a payload study's variation) and K2 by 1 + 0.05 b, the initial state shifted."""
    nom_fp, true_fp, pfp, cp, ref_ip, ref_fp, tab, X0, dt = base
    lanes = []
    for b in range(B):
        tf = true_fp.copy()
        tf[:5] *= 1.0 + 0.02 * b
        c = cp.copy()
        c[3:6] *= 1.0 + 0.05 * b
        x = X0.copy()
        x[:3] += 1e-3 * b
        lanes.append((nom_fp.copy(), tf, pfp.copy(), c, x))
    return lanes


def make_a(lanes, base):
    """Form A's lane-major buffers."""
    B = len(lanes)
    z = np.zeros
    nom = np.array([ln[0] for ln in lanes])
    tru = np.array([ln[1] for ln in lanes])
    pfp = np.array([ln[2] for ln in lanes])
    cp = np.array([ln[3] for ln in lanes])
    X = np.array([ln[4] for ln in lanes])
    return [X, z((B, 4, NX)), z((B, NX)), nom, tru, pfp, cp, base[4], base[5], base[6],
            None, z((B, 4, N)), z((B, N)), z((B, N)), z((B, N, N)), z((B, N, N)), z((B, N)),
            z((B, N)), z((B, N)), z((B, N)), z((B, N)), z((B, N)), z((B, N, N)),
            z((B, N, N)), z((B, N)), z((B, 3)), z((B, 3, N)), z((B, N, N)), z((B, N)),
            z((B, N)), z(3)]


def make_b(lanes, base):
    """Form B's buffers, the lane axis last (every array C-contiguous)."""
    B = len(lanes)
    z = np.zeros
    ref_fp = base[5]  # offset (3), then amplitude, omega, phase per joint (one term)
    rf = np.ascontiguousarray(np.repeat(ref_fp[:12, None], B, axis=1))

    def lanes_of(k):
        return np.ascontiguousarray(np.array([ln[k] for ln in lanes]).T)

    return [lanes_of(4), z((4, NX, B)), z((N, B)), z((N, B)), lanes_of(0), lanes_of(1), lanes_of(2),
            lanes_of(3), rf, z((4, N, B)), z((N, N, B)), z((N, N, B)), z((N, B)), z((N, B)),
            z((N, B)), z((N, B)), z((N, B)), z((N, B)), z((N, N, B)), z((N, N, B)),
            z((N, B)), z((N, N, B)), z((N, B)), z((N, B)), np.ones(B, dtype=np.int64)]


def ulp_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Elementwise distance in units in the last place between finite doubles."""
    ia = np.ascontiguousarray(a, dtype=np.float64).view(np.int64)
    ib = np.ascontiguousarray(b, dtype=np.float64).view(np.int64)
    ia = np.where(ia < 0, -(ia & 0x7FFFFFFFFFFFFFFF), ia)
    ib = np.where(ib < 0, -(ib & 0x7FFFFFFFFFFFFFFF), ib)
    return np.abs(ia - ib)


def ulp_max(a: np.ndarray, b: np.ndarray) -> int:
    return int(np.max(ulp_dist(a, b)))


def evidence(disp) -> dict:
    """Vector types in the LLVM IR, packed ops in the assembly, SVML calls, of a dispatcher."""
    llvm = "\n".join(disp.inspect_llvm().values())
    asm = "\n".join(disp.inspect_asm().values())
    return {"ir_4xdouble": llvm.count("<4 x double>"), "ir_8xdouble": llvm.count("<8 x double>"),
            "asm_packed_ymm": len(re.findall(r"\bv\w+pd\s[^\n]*%ymm", asm)),
            "asm_packed_zmm": len(re.findall(r"\bv\w+pd\s[^\n]*%zmm", asm)),
            "asm_scalar_sd": len(re.findall(r"\bv\w+sd\s", asm)),
            "svml_calls": sorted(set(re.findall(r"(?:__svml_|_ZGV)\w+", asm))),
            "libm_sites": len(re.findall(r"movabsq\s+\$(?:sin|cos|tanh|exp|log|pow)\b", asm))}


# ------------------------------------------------------------------------------ the child
def child(a) -> None:
    import numba

    if a.force_svml:  # upstream LLVM's SVML mapping, asked for by hand (numba's check said no)
        import llvmlite.binding as ll
        load_veclib("svml_ha")
        ll.set_option("SVML", "-vector-library=SVML")
    if a.llvm_opts:  # LLVM's own options, e.g. the loop vectoriser's limits
        import llvmlite.binding as ll
        for opt in a.llvm_opts.split():
            ll.set_option("bench", opt)
    run_a, run_b, run_b1, trans, arm, prof = define_kernels()
    veclibs = [v for v in a.veclibs.split(",") if v] if not a.cg_toggle else []
    run_c = {}
    for v in veclibs:
        run_c[v], prof[f"C:{v}"] = define_vector_kernels(v)
    forms = ["A", "B", "B1", *(f"C:{v}" for v in veclibs)]
    cforms = [f for f in forms if f.startswith("C:")]
    base = scenario_vectors()
    dt = base[8]
    out: dict = {"svml": bool(getattr(numba.config, "USING_SVML", False)),
                 "forced_svml": a.force_svml, "cpu": numba.config.CPU_NAME or "host",
                 "forms": forms}
    steps = a.steps if not a.cg_toggle else 10  # under valgrind: the counts, not the check

    def form_args(form, B):
        lanes = lane_points(B, base)
        if form == "A":
            args = make_a(lanes, base)
            args[10] = arm
            return args
        if form in ("B", "B1"):
            return make_b(lanes, base)
        return [*make_b(lanes, base), np.zeros((8, B)), np.zeros((2, 8))]

    def run(form, args, nsteps, t0=0.0):
        if form == "A":
            r = run_a(nsteps, t0, dt, *args)
        elif form == "B":
            r = run_b(nsteps, t0, dt, *args)
        elif form == "B1":
            r = run_b1(nsteps, t0, dt, *args)
        else:
            r = run_c[form[2:]](nsteps, t0, dt, *args)
        if r != 0:
            raise RuntimeError(f"form {form}: {r} lanes failed")

    def state(form, args):
        return args[0].copy() if form == "A" else args[0].T.copy()

    # bit-identity: each lane against the same point run alone (B = 1), by ftoc's kernels
    # (Form A) for A and B, by the same form for C (and C's point alone against ftoc's)
    Bmax = max(BS)
    alone = {}
    for form in ["A", *cforms]:
        rows = []
        for pt in lane_points(Bmax, base):
            args = make_a([pt], base) if form == "A" else \
                [*make_b([pt], base), np.zeros((8, 1)), np.zeros((2, 8))]
            if form == "A":
                args[10] = arm
            run(form, args, steps)
            rows.append(state(form, args)[0])
        alone[form] = np.array(rows)
    ident = {}
    for form in forms:
        ref = alone[form if form in cforms else "A"]
        for B in BS:
            args = form_args(form, B)
            run(form, args, steps)
            st = state(form, args)
            ident[f"{form}{B}"] = (bool(np.array_equal(st, ref[:B])), ulp_max(st, ref[:B]))
    out["identity"] = ident
    out["vs_ftoc"] = {f: [ulp_max(alone[f], alone["A"]),
                          float(np.max(np.abs(alone[f] - alone["A"])
                                       / np.maximum(np.abs(alone["A"]), 1e-300)))]
                      for f in cforms}
    if not a.cg_toggle and cforms:  # the whole 30 s run of one point: C against ftoc's
        long = {}
        pt = lane_points(1, base)
        fa = make_a(pt, base)
        fa[10] = arm
        run("A", fa, a.long_steps)
        for form in cforms:
            fc = [*make_b(pt, base), np.zeros((8, 1)), np.zeros((2, 8))]
            run(form, fc, a.long_steps)
            xa, xc = fa[0][0], fc[0][:, 0]
            long[form] = [ulp_max(xc, xa),
                          float(np.max(np.abs(xc - xa) / np.maximum(np.abs(xa), 1e-300)))]
        out["long"] = [a.long_steps, long]
    out["evidence"] = {"A": evidence(run_a), "B": evidence(run_b), "B1": evidence(run_b1),
                       **{f"C:{v}": evidence(run_c[v]) for v in veclibs}}

    if a.cg_toggle:  # instruction counts: one window of cg_steps per form and B
        tg = ctypes.CDLL(a.cg_toggle)
        tg.bench_dump.argtypes = [ctypes.c_char_p]
        prepared = {}
        for form in ("A", "B", "B1"):
            for B in BS:
                args = form_args(form, B)
                run(form, args, 10)  # warm
                prepared[(form, B)] = args
        tg.bench_start()
        tg.bench_dump(b"startup")
        for (form, B), args in prepared.items():
            tg.bench_toggle()
            run(form, args, a.cg_steps, 10 * dt)
            tg.bench_toggle()
            tg.bench_dump(f"{form}|{B}".encode())
        print(json.dumps(out))
        return

    # time per lane-step, the forms and the sizes alternated, thread CPU time
    times: dict = {}
    for _ in range(a.rounds):
        for B in BS:
            for form in forms:
                args = form_args(form, B)  # every round integrates the same 0 .. nst dt
                nst = max(a.time_steps // B, 10)
                c0 = time.thread_time()
                run(form, args, nst, 0.0)
                times.setdefault(f"{form}{B}", []).append((time.thread_time() - c0) / (nst * B))
    out["ns_per_lane_step"] = {k: [1e9 * min(v), 1e9 * float(np.median(v))]
                               for k, v in times.items()}

    # one kernel at a time, B = 1 and 16: ns per lane and call (best of the rounds)
    kern: dict = {}
    for B in (1, 16):
        reps = max(a.time_steps // B, 10)
        for form in [f for f in forms if f in prof]:
            g = form_args(form, B)
            pref, parm, plaw, pplant = prof[form]
            rng = np.random.default_rng(3)
            if form == "A":
                (X, K, Xs, nom, tru, pfp, cp, rip, rfp, tab, arm_, ref, q, qd, M0, C0, G0,
                 al, ald, u, usat, tau, M, C, G, p, J, L, rhs, qdd, f) = g
                q[:] = rng.uniform(-1, 1, q.shape)
                qd[:] = rng.uniform(-1, 1, qd.shape)
                u[:] = rng.uniform(-100, 100, u.shape)
                calls = {"reference": (pref, (reps, rip, rfp, tab, ref)),
                         "arm M, C, G": (parm, (reps, arm, rip, nom, q, qd, M0, C0, G0)),
                         "bc_law": (plaw, (reps, cp, q, qd, ref, M0, C0, G0, al, ald, u)),
                         "plant (arm, friction, solve)": (pplant, (
                             reps, arm, rip, tru, pfp, q, qd, u, usat, tau, M, C, G, p, J, L,
                             rhs, qdd, f))}
            else:
                (X, K, q, qd, nom, tru, pfp, cp, rfp, ref, M0, C0, G0, al, ald, u, usat,
                 tau, M, C, G, L, rhs, qdd, ok) = g[:25]
                extra = tuple(g[25:])
                q[:] = rng.uniform(-1, 1, q.shape)
                qd[:] = rng.uniform(-1, 1, qd.shape)
                u[:] = rng.uniform(-100, 100, u.shape)
                calls = {"reference": (pref, (reps, rfp, ref, *extra)),
                         "arm M, C, G": (parm, (reps, nom, q, qd, M0, C0, G0, *extra)),
                         "bc_law": (plaw, (reps, cp, q, qd, ref, M0, C0, G0, al, ald, u)),
                         "plant (arm, friction, solve)": (pplant, (
                             reps, tru, pfp, q, qd, u, usat, tau, M, C, G, L, rhs, qdd, ok,
                             *extra))}
            for name, (fn, fargs) in calls.items():
                fn(*fargs)  # compile
                best = math.inf
                for _ in range(max(a.rounds, 2)):
                    c0 = time.thread_time()
                    fn(*fargs)
                    best = min(best, (time.thread_time() - c0) / (reps * B))
                kern[f"{form}|{B}|{name}"] = 1e9 * best
    out["kernels"] = kern

    # transcendentals over a lane array, as numba compiles them
    rng = np.random.default_rng(1)
    tr = {}
    for name, (fn, fref) in trans.items():
        x = rng.uniform(0.05, 2.0, 64) if name in ("log", "pow") else rng.uniform(-2, 2, 64)
        row = {}
        for B in (1, 8, 64):
            xb = x[:B].copy()
            y = np.empty(B)
            fn(xb, y, 1)
            exact = np.array([fref(float(v)) for v in xb])
            reps = max(200_000 // B, 1)
            best = math.inf
            for _ in range(3):
                c0 = time.thread_time()
                fn(xb, y, reps)
                best = min(best, (time.thread_time() - c0) / (reps * B))
            row[str(B)] = [1e9 * best, bool(np.array_equal(y, exact)), ulp_max(y, exact)]
        ev = evidence(fn)
        row["svml_calls"] = ev["svml_calls"]
        row["packed"] = ev["ir_4xdouble"] + ev["ir_8xdouble"]
        tr[name] = row
    out["transcendentals"] = tr
    print(json.dumps(out))


# ------------------------------------------------------------------ vector math libraries, in C
VECMATH_C = r"""
#include <immintrin.h>
#include <math.h>
#ifndef PFX2
#define PFX2(f) PFX(f)
#endif
#define ONE(name, vf) \
  extern __m512d vf(__m512d); \
  void vec_##name(const double *x, double *y, long n, long reps) { \
    for (long r = 0; r < reps; r++) \
      for (long i = 0; i + 8 <= n; i += 8) _mm512_storeu_pd(y + i, vf(_mm512_loadu_pd(x + i))); }
#define TWO(name, vf) \
  extern __m512d vf(__m512d, __m512d); \
  void vec_##name(const double *x, double *y, long n, long reps) { \
    __m512d e = _mm512_set1_pd(0.6); \
    for (long r = 0; r < reps; r++) \
      for (long i = 0; i + 8 <= n; i += 8) _mm512_storeu_pd(y + i, vf(_mm512_loadu_pd(x + i), e)); }
ONE(sin, PFX(sin)) ONE(cos, PFX(cos)) ONE(exp, PFX(exp)) ONE(tanh, PFX(tanh)) ONE(log, PFX(log))
TWO(pow, PFX2(pow))
"""
LIBM_C = r"""
#include <math.h>
#define ONE(name) void sc_##name(const double *x, double *y, long n, long reps) { \
  for (long r = 0; r < reps; r++) for (long i = 0; i < n; i++) y[i] = name(x[i]); }
ONE(sin) ONE(cos) ONE(exp) ONE(tanh) ONE(log)
void sc_pow(const double *x, double *y, long n, long reps) {
  for (long r = 0; r < reps; r++) for (long i = 0; i < n; i++) y[i] = pow(x[i], 0.6); }
"""
#: the vector math libraries: (label, symbol prefix macro, link flags)
VECLIBS = (("glibc libmvec (AVX-512)", ("_ZGVeN8v_##f", "_ZGVeN8vv_##f"), ["-lmvec"]),
           ("Intel SVML (icc_rt), default accuracy", ("__svml_##f##8",) * 2, ["svml"]),
           ("Intel SVML (icc_rt), _ha (high accuracy)", ("__svml_##f##8_ha",) * 2,
            ["svml"]))
VM_FUNCS = ("sin", "cos", "exp", "tanh", "log", "pow")


def vm_inputs(name: str, n: int) -> np.ndarray:
    """Inputs in the ranges a step sees: angles, bounded rates, the bounds' decay, ratios."""
    rng = np.random.default_rng(7)
    if name in ("sin", "cos"):
        return rng.uniform(-4.0, 4.0, n)
    if name == "exp":
        return rng.uniform(-12.0, 0.0, n)
    if name == "tanh":
        return rng.uniform(-20.0, 20.0, n)
    return np.exp(rng.uniform(-8.0, 4.0, n))  # log and pow: positive, over decades


def vector_math(tmp: Path) -> None:
    """Each vector library's time per value and its ulp distance from glibc's scalar libm."""
    flags = open("/proc/cpuinfo").read()
    if " avx512f" not in flags:
        print("\n(vector math libraries: skipped, the host has no AVX-512)")
        return
    c = tmp / "vm.c"
    c.write_text(VECMATH_C)
    (tmp / "libm.c").write_text(LIBM_C)
    base = ["gcc", "-O2", "-mavx512f", "-ffp-contract=off", "-fPIC", "-shared"]
    subprocess.run([*base, "-o", str(tmp / "sc.so"), str(tmp / "libm.c"), "-lm"], check=True)
    sc = ctypes.CDLL(str(tmp / "sc.so"))
    svml_dir = Path(sys.prefix) / "lib"
    n = 4096
    dp = ctypes.POINTER(ctypes.c_double)
    print("\n### Vector math libraries against glibc's scalar libm (C, AVX-512, 8 lanes; "
          f"{n} inputs per function in a step's ranges)")
    print("ns per value (best of 3); the largest distance from glibc's result in ulp, and "
          "how many of the results differ from it:")
    print("| library | " + " | ".join(VM_FUNCS) + " |")
    print("|---|" + "---|" * len(VM_FUNCS))

    def timed(fn, x, y, reps):
        best = math.inf
        for _ in range(3):
            c0 = time.thread_time()
            fn(x.ctypes.data_as(dp), y.ctypes.data_as(dp), n, reps)
            best = min(best, (time.thread_time() - c0) / (reps * n))
        return 1e9 * best

    exact = {}
    cells = []
    for f in VM_FUNCS:
        x = vm_inputs(f, n)
        y = np.empty(n)
        fn = getattr(sc, f"sc_{f}")
        fn.restype = None
        t = timed(fn, x, y, 200)
        exact[f] = y.copy()
        cells.append(f"{t:.1f}")
    print("| glibc libm, scalar | " + " | ".join(cells) + " |")
    for label, pfx, link in VECLIBS:
        so = tmp / f"vm_{abs(hash(pfx))}.so"
        if link == ["svml"]:
            if not (svml_dir / "libsvml.so").exists():
                print(f"| {label} | " + " | ".join(["not installed"] * len(VM_FUNCS)) + " |")
                continue
            link = [f"-L{svml_dir}", "-lsvml", "-lintlc", f"-Wl,-rpath,{svml_dir}"]
            # libsvml's own dependency, found by its path (its RUNPATH names none)
            ctypes.CDLL(str(svml_dir / "libintlc.so.5"), mode=ctypes.RTLD_GLOBAL)
        r = subprocess.run([*base, f"-DPFX(f)={pfx[0]}", f"-DPFX2(f)={pfx[1]}", "-o", str(so),
                            str(c), *link, "-lm"], capture_output=True, text=True)
        if r.returncode != 0:
            print(f"| {label} | build failed: {r.stderr.strip().splitlines()[-1][:80]} |")
            continue
        lib = ctypes.CDLL(str(so))
        cells = []
        for f in VM_FUNCS:
            x = vm_inputs(f, n)
            y = np.empty(n)
            fn = getattr(lib, f"vec_{f}")
            fn.restype = None
            t = timed(fn, x, y, 200)
            u = ulp_dist(y, exact[f])
            cells.append(f"{t:.1f} ns, max {u.max()} ulp, {np.count_nonzero(u)} of {n} "
                         "differ")
        print(f"| {label} | " + " | ".join(cells) + " |")


# ------------------------------------------------------------------------------ the parent
def child_env(svml: bool, cache: Path, isa: str | None = None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), NUMBA_CACHE_DIR=str(cache),
               NUMBA_DISABLE_INTEL_SVML="0" if svml else "1")
    if isa:
        env.update(NUMBA_CPU_NAME=isa, NUMBA_CPU_FEATURES="")
    return env


def run_child(env: dict, extra: list[str], a, prefix: list[str] | None = None) -> dict:
    cmd = [*(prefix or []), sys.executable, __file__, "--child", "--steps", str(a.steps),
           "--long-steps", str(a.long_steps),
           "--rounds", str(a.rounds), "--time-steps", str(a.time_steps), *extra]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"child failed ({' '.join(cmd[:4])} ...):\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def svml_available() -> bool:
    try:
        import numba
        return bool(getattr(numba.config, "USING_SVML", False))
    except ImportError:
        return False


def report(res: dict, brief: bool = False) -> None:
    forms = res["forms"]
    how = ("SVML asked for by hand (llvmlite.binding.set_option('-vector-library=SVML'), "
           "libsvml loaded)" if res["forced_svml"] else
           f"numba's own SVML {'on' if res['svml'] else 'off'}")
    print(f"\n### {how}; numba compiles for {res['cpu']}")
    print("\nVectorisation evidence in the step drivers (A: run_a, B: run_b, C: run_c):")
    print("| form | `<4 x double>` in IR | `<8 x double>` in IR | packed ymm ops | packed zmm "
          "ops | scalar sd ops | libm call sites | vector-math calls |")
    print("|---|---|---|---|---|---|---|---|")
    for form in forms:
        e = res["evidence"][form]
        print(f"| {form} | {e['ir_4xdouble']} | {e['ir_8xdouble']} | {e['asm_packed_ymm']} | "
              f"{e['asm_packed_zmm']} | {e['asm_scalar_sd']} | {e['libm_sites']} | "
              f"{', '.join(e['svml_calls']) or 'none'} |")
    if brief:
        print("\nTranscendental loops: vector-math calls "
              + "; ".join(f"{k}: {', '.join(v['svml_calls']) or 'none'}"
                          for k, v in res["transcendentals"].items()))
        return
    print("\nBit-identity after the check's steps, each lane against the same point run "
          "alone (A, B: by ftoc's kernels, Form A at B = 1; C: by Form C at B = 1):")
    print("| form | " + " | ".join(f"B = {B}" for B in BS) + " |")
    print("|---|" + "---|" * len(BS))
    for form in forms:
        cells = []
        for B in BS:
            same, u = res["identity"][f"{form}{B}"]
            cells.append("bit-identical" if same else f"DIFFERS ({u} ulp)")
        print(f"| {form} | " + " | ".join(cells) + " |")
    for form, (u, rel) in res["vs_ftoc"].items():
        print(f"{form}: a point run alone against ftoc's kernels: largest difference {u} ulp, "
              f"{rel:.1e} relative, in the state after the check's steps")
    if "long" in res:
        ns, long = res["long"]
        for form, (u, rel) in long.items():
            print(f"{form}: the paper's point over {ns} steps against ftoc's kernels: final "
                  f"state differs by {u} ulp, {rel:.1e} relative")
    t = res["ns_per_lane_step"]
    print("\nCPU time per lane-step (ns; best / median of the rounds) and the speed-up per "
          "core against Form A at the same B (ftoc's kernels, the lanes one after the other: "
          "the scalar loop's work per point, timed next to each form), by the best rounds:")
    print("| B | " + " | ".join(forms) + " | "
          + " | ".join(f"{f} speed-up" for f in forms[1:]) + " |")
    print("|---|" + "---|" * (2 * len(forms) - 1))
    for B in BS:
        cells = [f"{t[f'{f}{B}'][0]:.0f} / {t[f'{f}{B}'][1]:.0f}" for f in forms]
        ups = [f"{t[f'A{B}'][0] / t[f'{f}{B}'][0]:.2f}x" for f in forms[1:]]
        print(f"| {B} | " + " | ".join(cells) + " | " + " | ".join(ups) + " |")
    kern = res["kernels"]
    names = list(dict.fromkeys(k.split("|")[2] for k in kern))
    forms = [f for f in forms if f"{f}|1|{names[0]}" in kern]
    print("\nOne kernel at a time (ns per lane and call, best of the rounds; the same "
          "calls per stage in every form; the plant includes the true arm):")
    print("| kernel | " + " | ".join(f"{f}, B = {B}" for B in (1, 16) for f in forms) + " |")
    print("|---|" + "---|" * (2 * len(forms)))
    for nm in names:
        print(f"| {nm} | " + " | ".join(f"{kern[f'{f}|{B}|{nm}']:.1f}" for B in (1, 16)
                                        for f in forms) + " |")
    print("\nTranscendentals over a lane array as numba compiles them: ns per value at "
          "B = 1 / 8 / 64, and the results against the scalar libm call:")
    print("| function | B = 1 | B = 8 | B = 64 | identical to libm (B = 64) | "
          "largest ulp | packed IR types | vector-math calls |")
    print("|---|---|---|---|---|---|---|---|")
    for name, row in res["transcendentals"].items():
        print(f"| {name} | {row['1'][0]:.1f} | {row['8'][0]:.1f} | {row['64'][0]:.1f} | "
              f"{'yes' if row['64'][1] else 'no'} | {row['64'][2]} | {row['packed']} | "
              f"{', '.join(row['svml_calls']) or 'none'} |")


def callgrind(a, tmp: Path) -> None:
    (tmp / "toggle.c").write_text(TOGGLE_C)
    subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-o", str(tmp / "toggle.so"),
                    str(tmp / "toggle.c")], check=True)
    cache = tmp / "cache_cg"
    env = child_env(False, cache, a.cg_isa)
    run_child(env, ["--cg-warm"], a)  # compile natively for the ISA, into the cache
    out = tmp / "cg.out"
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    res = run_child(env, ["--cg-toggle", str(tmp / "toggle.so"), "--cg-steps",
                          str(a.cg_steps)], a,
                    ["valgrind", "--tool=callgrind", "--instr-atstart=no",
                     "--collect-atstart=no", f"--callgrind-out-file={out}"])
    ir = {}
    for (form, B), count in callgrind_windows(f"{out}*"):
        ir[(form, int(B))] = count / (a.cg_steps * int(B))
    print(f"\n### Instructions per lane-step (callgrind, {a.cg_steps} steps per window, "
          f"-march={a.cg_isa}: AVX2, SVML off; valgrind's wall time "
          f"{time.perf_counter() - t0:.0f} s, load average before "
          f"{' '.join(f'{x:.2f}' for x in load0)})")
    print("| B | Form A | Form B | Form B1 | B against A | B1 against A |")
    print("|---|---|---|---|---|---|")
    for B in BS:
        fa, fb, fb1 = (ir[(f, B)] for f in ("A", "B", "B1"))
        print(f"| {B} | {fa:.0f} | {fb:.0f} | {fb1:.0f} | {fa / fb:.2f}x | {fa / fb1:.2f}x |")
    print("(against Form A at the same B)")
    print(f"(vector evidence for {a.cg_isa}: A {res['evidence']['A']}, "
          f"B {res['evidence']['B']}, B1 {res['evidence']['B1']})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2000, help="steps of the identity check")
    ap.add_argument("--time-steps", type=int, default=40_000,
                    help="lane-steps per timing (divided among the lanes)")
    ap.add_argument("--rounds", type=int, default=5, help="alternated timing rounds")
    ap.add_argument("--callgrind", action="store_true", help="instructions per lane-step")
    ap.add_argument("--cg-steps", type=int, default=200, help="steps per callgrind window")
    ap.add_argument("--cg-isa", default="haswell")
    ap.add_argument("--no-svml", action="store_true", help="skip the SVML configuration")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--cg-warm", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--cg-toggle", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--veclibs", default="", help=argparse.SUPPRESS)
    ap.add_argument("--force-svml", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--llvm-opts", default="", help=argparse.SUPPRESS)
    ap.add_argument("--long-steps", type=int, default=300_000,
                    help="steps of the one-point run of Form C against ftoc's kernels")
    a = ap.parse_args()
    if a.child:
        if a.cg_warm:
            a.rounds, a.time_steps = 1, 100
        child(a)
        return
    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    c0 = os.times()
    print(f"bench_batch_kernels: BC's RK4 step on the paper's arm, dt = 0.1 ms; numba "
          f"children with fresh caches in {tmp}")
    avx512 = " avx512f" in open("/proc/cpuinfo").read()
    svml_lib = (Path(sys.prefix) / "lib" / "libsvml.so").exists()
    veclibs = ["mvec", *(["svml_ha"] if svml_lib else [])] if avx512 else []
    if not svml_lib:
        print("(Intel SVML: not installed here: `pip install icc_rt` to measure it)")
    report(run_child(child_env(False, tmp / "cache_main"), ["--veclibs", ",".join(veclibs)],
                     a))
    if svml_lib and not a.no_svml:
        report(run_child(child_env(True, tmp / "cache_svml"), ["--force-svml"],
                         argparse.Namespace(**{**vars(a), "rounds": 1, "time_steps": 100})),
               brief=True)
    vector_math(tmp)
    if a.callgrind:
        callgrind(a, tmp)
    c1 = os.times()
    print(f"\nwall {time.perf_counter() - t0:.0f} s, children's CPU "
          f"{c1.children_user - c0.children_user:.0f} s user + "
          f"{c1.children_system - c0.children_system:.0f} s sys; load average before "
          f"{' '.join(f'{x:.2f}' for x in load0)}, after "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
