"""Dispatch kernels of the robot models: the only robot entry points the compiled loop uses.

Each robot model (see :mod:`ftoc.robots.base`, which imports this module) compiles to
``(kind, iparams, fparams)``; these kernels branch on ``kind`` so that one compiled loop
serves every robot.  :func:`robot_dynamics` and :func:`robot_all` take the kind as an integer
(all branches) or as a :class:`ftoc._jit.Kind` (``LoopModel.true_kind``/``nom_kind``): compiled
code then gets that robot's branch only, so a run of the closed-form arm does not compile the
URDF tree kernels (:func:`ftoc._jit.static_kind`).
"""

from __future__ import annotations

import numpy as np

from ftoc._jit import kernel, kernel_inline, static_kind
from ftoc.robots.elbow import arm3_all, arm3_dynamics, arm3_end_effector
from ftoc.robots.tree import tree_all, tree_dynamics, tree_end_effector

KIND_ARM3 = 0  # closed-form 3-DOF arm (ftoc.robots.arm3, kernels in ftoc.robots.elbow)
KIND_TREE = 1  # kinematic tree parsed from a URDF (ftoc.robots.urdf, kernels in .tree)

# --- dispatch kernels: the only entry points the compiled loop uses ------------------------


@static_kind
@kernel_inline
def robot_dynamics(kind, ip, fp, q, qd, M, C, G):  # pragma: no cover - compiled
    """Write M(q), C(q, qd) (Christoffel form) and G(q) of robot ``kind`` into M, C, G."""
    if kind == KIND_ARM3:
        arm3_dynamics(fp, q, qd, M, C, G)
    elif kind == KIND_TREE:
        tree_dynamics(ip, fp, q, qd, M, C, G)
    else:
        raise ValueError("unknown robot kind")


@kernel
def robot_dynamics_of(kind, ip, fp, q, qd, M, C, G):  # pragma: no cover - compiled
    """:func:`robot_dynamics` for Python callers (:meth:`ftoc.robots.base.Robot.dynamics`):
    given the kind as a :class:`ftoc._jit.Kind`, it compiles that robot's branch only (the
    closed-form arm's in about a second, where the integer kind compiles the URDF tree's
    kernels too: 7.6 s of CPU in a cold ``ftoc reproduce``, for Fig. 7's -M0 x3^)."""
    robot_dynamics(kind, ip, fp, q, qd, M, C, G)


@static_kind
@kernel_inline
def robot_joints(kind):  # pragma: no cover - compiled
    """The joint count that robot ``kind`` fixes (3 for the closed-form arm), or 0 when it
    is the model's (a URDF tree).  Given a :class:`ftoc._jit.Kind`, a constant."""
    if kind == KIND_ARM3:
        return 3
    return 0


@kernel
def robot_end_effector(kind, ip, fp, q, p, J):  # pragma: no cover - compiled
    """Write the end-effector position p(q) and linear Jacobian J(q) into p, J."""
    if kind == KIND_ARM3:
        arm3_end_effector(fp, q, p, J)
    elif kind == KIND_TREE:
        tree_end_effector(ip, fp, q, p, J)
    else:
        raise ValueError("unknown robot kind")


@static_kind
@kernel_inline
def robot_all(kind, ip, fp, q, qd, M, C, G, p, J):  # pragma: no cover - compiled
    """Both :func:`robot_dynamics` and :func:`robot_end_effector`, sharing work."""
    if kind == KIND_ARM3:
        arm3_all(fp, q, qd, M, C, G, p, J)
    elif kind == KIND_TREE:
        tree_all(ip, fp, q, qd, M, C, G, p, J)
    else:
        raise ValueError("unknown robot kind")


@kernel
def cholesky_solve(A, b, L, x):  # pragma: no cover - compiled
    """Solve A x = b for symmetric positive definite A by Cholesky, using L as scratch.

    Returns False (and leaves x undefined) when A is not numerically positive definite.
    The size is passed on as a literal for 3 x 3 (the 3-DOF arm), so that the compiler
    unrolls the loops of that case; both cases run :func:`_cholesky_solve_n`, the same
    operations in the same order (docs/performance.md, "The C floor").
    """
    if A.shape[0] == 3:
        return _cholesky_solve_n(A, b, L, x, 3)
    return _cholesky_solve_n(A, b, L, x, A.shape[0])


@kernel_inline
def _cholesky_solve_n(A, b, L, x, n):  # pragma: no cover - compiled
    """:func:`cholesky_solve` for an ``n x n`` matrix (``n`` = ``A.shape[0]``)."""
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return True
