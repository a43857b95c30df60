"""Compiled dynamics of a kinematic tree of 1-DOF joints (robot kind ``KIND_TREE``).

The kernels evaluate M(q) (composite rigid-body algorithm), the Christoffel-form Coriolis
matrix C(q, qd), G(q), the end-effector position p(q) and its linear Jacobian J(q), all from
the packed parameter arrays described below.  They are what :class:`ftoc.robots.UrdfRobot`
compiles to; any model whose joints are revolute or prismatic can be packed this way.

Conventions
-----------
Every quantity inside the kernels is expressed in the world (base) frame, with spatial
vectors at the world origin, linear part first (Pinocchio's ordering): a motion is
``(v, w)``, a force ``(f, n)``.  The joint frames are *re-oriented* at packing time so that
every joint moves about (revolute) or along (prismatic) its own local ``z`` axis: joint ``k``
at position ``q_k`` has the pose

    X_k = X_parent(k) * (R0_k, p0_k) * Z_k(q_k),

with ``(R0_k, p0_k)`` the fixed placement of joint ``k`` in its parent's joint frame and
``Z_k`` a rotation about ``z`` by ``q_k`` or a translation along ``z`` by ``q_k``.  Joints are
numbered so that a parent precedes its children (``parent[k] < k``; ``-1`` is the fixed base).

Packing
-------
``iparams`` (int64), ``n`` = number of joints::

    ip[0]                  n
    ip[1]                  joint carrying the end-effector frame (-1: the fixed base)
    ip[2 + k]              parent joint of joint k (-1: the fixed base), parent[k] < k
    ip[2 + n + k]          type of joint k: 0 revolute (about local z), 1 prismatic (along z)

``fparams`` (float64, read-only model data; nothing is ever written into it)::

    fp[0:3]                gravity acceleration in the world frame (e.g. [0, 0, -9.81])
    fp[3:6]                end-effector frame origin in the frame of joint ip[1]
    fp[6 + 22 k + 0:9]     R0_k, rotation of joint k's rest frame in its parent's (row-major)
    fp[6 + 22 k + 9:12]    p0_k, origin of joint k's frame in its parent's frame
    fp[6 + 22 k + 12]      mass of body k (everything rigidly attached to joint k)
    fp[6 + 22 k + 13:16]   centre of mass of body k in joint k's frame
    fp[6 + 22 k + 16:22]   rotational inertia of body k about its centre of mass, in joint
                           k's frame: Ixx, Iyy, Izz, Ixy, Ixz, Iyz

Algorithm
---------
One forward pass computes the joint poses, the world-frame motion subspaces ``S_k``, the body
velocities ``v_k`` and ``Sdot_k = v_k x S_k``, and for each body its spatial inertia at the
world origin (10 numbers: mass, first moment ``m c``, rotational inertia about the origin),
the time derivative of that inertia and the body momentum ``I_k v_k``.  In world coordinates
composite inertias are plain sums, so one backward pass accumulates all three over the
subtrees and, as the sums of each joint ``a`` complete (joints in descending order), fills
``G_a`` and the entries of M and C that involve ``a`` and its ancestors.  With ``Ic_a`` the
composite inertia of the subtree of joint ``a``, ``hc_a`` its momentum and ``Idc_a`` the time
derivative of ``Ic_a``:

    F_a  = Ic_a S_a,
    Ft_a = Ic_a Sdot_a + (Idc_a S_a + S_a x* hc_a) / 2,
    H_a  = (Idc_a S_a - S_a x* hc_a) / 2,

and for every ancestor-or-self ``b`` of ``a``

    M_ab = M_ba = S_b . F_a,    C_ba = S_b . Ft_a,    C_ab = Sdot_b . F_a + S_b . H_a  (b != a),

which is ``C = sum_k J_k^T (I_k Jdot_k + B_k J_k)`` with Echeandia and Wensing's body
Coriolis matrix ``B(I, v) = ((v x*) I - I (v x) + (I v) xbar*) / 2 = Idot / 2 + (I v) xbar* / 2``
(``(f xbar*) v = v x* f``; the latter form is linear in the body quantities, hence summable
over a subtree): the
factorisation built from the Christoffel symbols of M, the one Pinocchio's
``computeCoriolisMatrix`` returns.  ``G_a = -S_a . (m_a g, mc_a x g)`` from the composite
mass and first moment.  Pairs of joints on different branches have ``M_ab = C_ab = 0``.

Scratch memory
--------------
The kernels need 55 floats per joint of workspace.  It lives on the machine stack: each
public kernel reserves a fixed block of ``TREE_MAX_JOINTS * _W_STRIDE`` float64 with
``alloca`` (:func:`_workspace`, a numba intrinsic), so nothing is allocated on the heap, the
model arrays stay read-only, and calls are reentrant (two threads may share a model).  The
price is a fixed limit on the number of joints, :data:`TREE_MAX_JOINTS` (the block is 28 KB;
only ``55 n`` floats of it are touched), checked when a model is built and by the kernels.
"""

from __future__ import annotations

import math

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

from ftoc._jit import kernel

TREE_MAX_JOINTS = 64
"""Largest number of joints a tree model may have (the size of the stack workspace)."""

JOINT_REVOLUTE = 0
JOINT_PRISMATIC = 1

# --- iparams layout ----------------------------------------------------------------------
IP_N = 0
IP_EE = 1
IP_HEAD = 2  # parents at IP_HEAD + k, types at IP_HEAD + n + k

# --- fparams layout ----------------------------------------------------------------------
FP_GRAVITY = 0
FP_EE = 3
FP_HEAD = 6
FP_STRIDE = 22
FP_R0 = 0
FP_P0 = 9
FP_MASS = 12
FP_COM = 13
FP_INERTIA = 16

# --- workspace layout (per joint) --------------------------------------------------------
_W_R = 0  # world rotation of the joint frame, row-major (9)
_W_O = 9  # world origin of the joint frame (3)
_W_S = 12  # motion subspace S (6)
_W_SD = 18  # dS/dt = v x S (6)
_W_V = 24  # body spatial velocity (6)
_W_M = 30  # composite: mass (1)
_W_MC = 31  # composite: first moment m c (3)
_W_IO = 34  # composite: rotational inertia about the world origin (6, xx yy zz xy xz yz)
_W_MCD = 40  # composite: d(m c)/dt (3)
_W_IOD = 43  # composite: d(I_O)/dt (6)
_W_H = 49  # composite: spatial momentum (6)
_W_STRIDE = 55
_W_SIZE = TREE_MAX_JOINTS * _W_STRIDE

_WS_TYPE = types.Array(types.float64, 1, "C")


@intrinsic
def _workspace(typingctx):
    """A C-contiguous float64 array of ``_W_SIZE`` entries on the caller's stack frame.

    The memory is uninitialised and valid until the calling kernel returns; it must not be
    returned or stored.  (``alloca`` in the function's entry block: no heap, no NRT.)
    """
    sig = _WS_TYPE()

    def codegen(context, builder, signature, args):
        intp = context.get_value_type(types.intp)
        data = cgutils.alloca_once(builder, ir.DoubleType(), size=ir.Constant(intp, _W_SIZE))
        ary = make_array(_WS_TYPE)(context, builder)
        populate_array(ary, data=data, shape=[ir.Constant(intp, _W_SIZE)],
                       strides=[ir.Constant(intp, 8)], itemsize=ir.Constant(intp, 8),
                       meminfo=None)
        return ary._getvalue()

    return sig, codegen


@kernel
def _tree_fk(ip, fp, q, w):  # pragma: no cover - compiled
    """Forward kinematics: world rotation and origin of every joint frame into ``w``."""
    n = ip[IP_N]
    for k in range(n):
        par = ip[IP_HEAD + k]
        b = FP_HEAD + FP_STRIDE * k
        wk = _W_STRIDE * k
        r00 = fp[b + 0]
        r01 = fp[b + 1]
        r02 = fp[b + 2]
        r10 = fp[b + 3]
        r11 = fp[b + 4]
        r12 = fp[b + 5]
        r20 = fp[b + 6]
        r21 = fp[b + 7]
        r22 = fp[b + 8]
        px = fp[b + FP_P0]
        py = fp[b + FP_P0 + 1]
        pz = fp[b + FP_P0 + 2]
        if par < 0:
            a00, a01, a02 = r00, r01, r02
            a10, a11, a12 = r10, r11, r12
            a20, a21, a22 = r20, r21, r22
            ox, oy, oz = px, py, pz
        else:
            wp = _W_STRIDE * par
            b00 = w[wp + 0]
            b01 = w[wp + 1]
            b02 = w[wp + 2]
            b10 = w[wp + 3]
            b11 = w[wp + 4]
            b12 = w[wp + 5]
            b20 = w[wp + 6]
            b21 = w[wp + 7]
            b22 = w[wp + 8]
            a00 = b00 * r00 + b01 * r10 + b02 * r20
            a01 = b00 * r01 + b01 * r11 + b02 * r21
            a02 = b00 * r02 + b01 * r12 + b02 * r22
            a10 = b10 * r00 + b11 * r10 + b12 * r20
            a11 = b10 * r01 + b11 * r11 + b12 * r21
            a12 = b10 * r02 + b11 * r12 + b12 * r22
            a20 = b20 * r00 + b21 * r10 + b22 * r20
            a21 = b20 * r01 + b21 * r11 + b22 * r21
            a22 = b20 * r02 + b21 * r12 + b22 * r22
            ox = w[wp + _W_O] + b00 * px + b01 * py + b02 * pz
            oy = w[wp + _W_O + 1] + b10 * px + b11 * py + b12 * pz
            oz = w[wp + _W_O + 2] + b20 * px + b21 * py + b22 * pz
        qk = q[k]
        if ip[IP_HEAD + n + k] == JOINT_REVOLUTE:
            c = math.cos(qk)
            s = math.sin(qk)
            w[wk + 0] = a00 * c + a01 * s
            w[wk + 1] = a01 * c - a00 * s
            w[wk + 3] = a10 * c + a11 * s
            w[wk + 4] = a11 * c - a10 * s
            w[wk + 6] = a20 * c + a21 * s
            w[wk + 7] = a21 * c - a20 * s
        else:
            w[wk + 0] = a00
            w[wk + 1] = a01
            w[wk + 3] = a10
            w[wk + 4] = a11
            w[wk + 6] = a20
            w[wk + 7] = a21
            ox += qk * a02
            oy += qk * a12
            oz += qk * a22
        w[wk + 2] = a02
        w[wk + 5] = a12
        w[wk + 8] = a22
        w[wk + _W_O] = ox
        w[wk + _W_O + 1] = oy
        w[wk + _W_O + 2] = oz


@kernel
def _tree_ee(ip, fp, w, p, J):  # pragma: no cover - compiled
    """End-effector position and linear Jacobian from the joint frames in ``w``."""
    n = ip[IP_N]
    e = ip[IP_EE]
    ex = fp[FP_EE]
    ey = fp[FP_EE + 1]
    ez = fp[FP_EE + 2]
    for i in range(3):
        for j in range(n):
            J[i, j] = 0.0
    if e < 0:
        p[0] = ex
        p[1] = ey
        p[2] = ez
        return
    we = _W_STRIDE * e
    px = w[we + _W_O] + w[we + 0] * ex + w[we + 1] * ey + w[we + 2] * ez
    py = w[we + _W_O + 1] + w[we + 3] * ex + w[we + 4] * ey + w[we + 5] * ez
    pz = w[we + _W_O + 2] + w[we + 6] * ex + w[we + 7] * ey + w[we + 8] * ez
    p[0] = px
    p[1] = py
    p[2] = pz
    a = e
    while a >= 0:
        wa = _W_STRIDE * a
        zx = w[wa + 2]
        zy = w[wa + 5]
        zz = w[wa + 8]
        if ip[IP_HEAD + n + a] == JOINT_REVOLUTE:
            dx = px - w[wa + _W_O]
            dy = py - w[wa + _W_O + 1]
            dz = pz - w[wa + _W_O + 2]
            J[0, a] = zy * dz - zz * dy
            J[1, a] = zz * dx - zx * dz
            J[2, a] = zx * dy - zy * dx
        else:
            J[0, a] = zx
            J[1, a] = zy
            J[2, a] = zz
        a = ip[IP_HEAD + a]


@kernel
def _tree_mcg(ip, fp, qd, w, M, C, G):  # pragma: no cover - compiled
    """M, Christoffel-form C and G from the joint frames in ``w`` (see the module docstring)."""
    n = ip[IP_N]
    gx = fp[FP_GRAVITY]
    gy = fp[FP_GRAVITY + 1]
    gz = fp[FP_GRAVITY + 2]
    # -- forward pass: S, v, Sdot and the per-body inertia, its derivative and momentum ----
    for k in range(n):
        par = ip[IP_HEAD + k]
        b = FP_HEAD + FP_STRIDE * k
        wk = _W_STRIDE * k
        r00 = w[wk + 0]
        r01 = w[wk + 1]
        r02 = w[wk + 2]
        r10 = w[wk + 3]
        r11 = w[wk + 4]
        r12 = w[wk + 5]
        r20 = w[wk + 6]
        r21 = w[wk + 7]
        r22 = w[wk + 8]
        ox = w[wk + _W_O]
        oy = w[wk + _W_O + 1]
        oz = w[wk + _W_O + 2]
        # motion subspace (the joint axis is the third column of R)
        if ip[IP_HEAD + n + k] == JOINT_REVOLUTE:
            sax = r02
            say = r12
            saz = r22
            slx = oy * saz - oz * say
            sly = oz * sax - ox * saz
            slz = ox * say - oy * sax
        else:
            slx = r02
            sly = r12
            slz = r22
            sax = 0.0
            say = 0.0
            saz = 0.0
        qdk = qd[k]
        if par < 0:
            vlx = slx * qdk
            vly = sly * qdk
            vlz = slz * qdk
            wx = sax * qdk
            wy = say * qdk
            wz = saz * qdk
        else:
            wp = _W_STRIDE * par
            vlx = w[wp + _W_V] + slx * qdk
            vly = w[wp + _W_V + 1] + sly * qdk
            vlz = w[wp + _W_V + 2] + slz * qdk
            wx = w[wp + _W_V + 3] + sax * qdk
            wy = w[wp + _W_V + 4] + say * qdk
            wz = w[wp + _W_V + 5] + saz * qdk
        w[wk + _W_S] = slx
        w[wk + _W_S + 1] = sly
        w[wk + _W_S + 2] = slz
        w[wk + _W_S + 3] = sax
        w[wk + _W_S + 4] = say
        w[wk + _W_S + 5] = saz
        w[wk + _W_V] = vlx
        w[wk + _W_V + 1] = vly
        w[wk + _W_V + 2] = vlz
        w[wk + _W_V + 3] = wx
        w[wk + _W_V + 4] = wy
        w[wk + _W_V + 5] = wz
        # Sdot = v x S = (w x s_l + v_l x s_a, w x s_a)
        w[wk + _W_SD] = wy * slz - wz * sly + vly * saz - vlz * say
        w[wk + _W_SD + 1] = wz * slx - wx * slz + vlz * sax - vlx * saz
        w[wk + _W_SD + 2] = wx * sly - wy * slx + vlx * say - vly * sax
        w[wk + _W_SD + 3] = wy * saz - wz * say
        w[wk + _W_SD + 4] = wz * sax - wx * saz
        w[wk + _W_SD + 5] = wx * say - wy * sax
        # body inertia in world coordinates
        m = fp[b + FP_MASS]
        clx = fp[b + FP_COM]
        cly = fp[b + FP_COM + 1]
        clz = fp[b + FP_COM + 2]
        cx = ox + r00 * clx + r01 * cly + r02 * clz
        cy = oy + r10 * clx + r11 * cly + r12 * clz
        cz = oz + r20 * clx + r21 * cly + r22 * clz
        lxx = fp[b + FP_INERTIA]
        lyy = fp[b + FP_INERTIA + 1]
        lzz = fp[b + FP_INERTIA + 2]
        lxy = fp[b + FP_INERTIA + 3]
        lxz = fp[b + FP_INERTIA + 4]
        lyz = fp[b + FP_INERTIA + 5]
        # T = R Ic, Icw = T R^T
        t00 = r00 * lxx + r01 * lxy + r02 * lxz
        t01 = r00 * lxy + r01 * lyy + r02 * lyz
        t02 = r00 * lxz + r01 * lyz + r02 * lzz
        t10 = r10 * lxx + r11 * lxy + r12 * lxz
        t11 = r10 * lxy + r11 * lyy + r12 * lyz
        t12 = r10 * lxz + r11 * lyz + r12 * lzz
        t20 = r20 * lxx + r21 * lxy + r22 * lxz
        t21 = r20 * lxy + r21 * lyy + r22 * lyz
        t22 = r20 * lxz + r21 * lyz + r22 * lzz
        ixx = t00 * r00 + t01 * r01 + t02 * r02
        iyy = t10 * r10 + t11 * r11 + t12 * r12
        izz = t20 * r20 + t21 * r21 + t22 * r22
        ixy = t00 * r10 + t01 * r11 + t02 * r12
        ixz = t00 * r20 + t01 * r21 + t02 * r22
        iyz = t10 * r20 + t11 * r21 + t12 * r22
        # velocity of the centre of mass
        cdx = vlx + wy * cz - wz * cy
        cdy = vly + wz * cx - wx * cz
        cdz = vlz + wx * cy - wy * cx
        mcx = m * cx
        mcy = m * cy
        mcz = m * cz
        # rotational inertia about the world origin: Icw + m (|c|^2 1 - c c^T)
        cc = cx * cx + cy * cy + cz * cz
        jxx = ixx + m * cc - mcx * cx
        jyy = iyy + m * cc - mcy * cy
        jzz = izz + m * cc - mcz * cz
        jxy = ixy - mcx * cy
        jxz = ixz - mcx * cz
        jyz = iyz - mcy * cz
        # its derivative: N + N^T (N = [w]x Icw) + m (2 c.cd 1 - cd c^T - c cd^T)
        n00 = wy * ixz - wz * ixy
        n01 = wy * iyz - wz * iyy
        n02 = wy * izz - wz * iyz
        n10 = wz * ixx - wx * ixz
        n11 = wz * ixy - wx * iyz
        n12 = wz * ixz - wx * izz
        n20 = wx * ixy - wy * ixx
        n21 = wx * iyy - wy * ixy
        n22 = wx * iyz - wy * ixz
        mcdx = m * cdx
        mcdy = m * cdy
        mcdz = m * cdz
        ccd2 = 2.0 * (cx * mcdx + cy * mcdy + cz * mcdz)
        w[wk + _W_IOD] = 2.0 * n00 + ccd2 - 2.0 * mcdx * cx
        w[wk + _W_IOD + 1] = 2.0 * n11 + ccd2 - 2.0 * mcdy * cy
        w[wk + _W_IOD + 2] = 2.0 * n22 + ccd2 - 2.0 * mcdz * cz
        w[wk + _W_IOD + 3] = n01 + n10 - mcdx * cy - mcdy * cx
        w[wk + _W_IOD + 4] = n02 + n20 - mcdx * cz - mcdz * cx
        w[wk + _W_IOD + 5] = n12 + n21 - mcdy * cz - mcdz * cy
        w[wk + _W_M] = m
        w[wk + _W_MC] = mcx
        w[wk + _W_MC + 1] = mcy
        w[wk + _W_MC + 2] = mcz
        w[wk + _W_IO] = jxx
        w[wk + _W_IO + 1] = jyy
        w[wk + _W_IO + 2] = jzz
        w[wk + _W_IO + 3] = jxy
        w[wk + _W_IO + 4] = jxz
        w[wk + _W_IO + 5] = jyz
        w[wk + _W_MCD] = mcdx
        w[wk + _W_MCD + 1] = mcdy
        w[wk + _W_MCD + 2] = mcdz
        # momentum: (m v_l + w x mc, mc x v_l + I_O w)
        w[wk + _W_H] = m * vlx + wy * mcz - wz * mcy
        w[wk + _W_H + 1] = m * vly + wz * mcx - wx * mcz
        w[wk + _W_H + 2] = m * vlz + wx * mcy - wy * mcx
        w[wk + _W_H + 3] = mcy * vlz - mcz * vly + jxx * wx + jxy * wy + jxz * wz
        w[wk + _W_H + 4] = mcz * vlx - mcx * vlz + jxy * wx + jyy * wy + jyz * wz
        w[wk + _W_H + 5] = mcx * vly - mcy * vlx + jxz * wx + jyz * wy + jzz * wz
    # -- one backward pass: when joint a is reached (descending order) its composite sums
    # are complete; use them for G_a, column/row a of M and C, then add them to the parent.
    for i in range(n):
        for j in range(n):
            M[i, j] = 0.0
            C[i, j] = 0.0
    for a in range(n - 1, -1, -1):
        wa = _W_STRIDE * a
        slx = w[wa + _W_S]
        sly = w[wa + _W_S + 1]
        slz = w[wa + _W_S + 2]
        sax = w[wa + _W_S + 3]
        say = w[wa + _W_S + 4]
        saz = w[wa + _W_S + 5]
        dlx = w[wa + _W_SD]
        dly = w[wa + _W_SD + 1]
        dlz = w[wa + _W_SD + 2]
        dax = w[wa + _W_SD + 3]
        day = w[wa + _W_SD + 4]
        daz = w[wa + _W_SD + 5]
        m = w[wa + _W_M]
        hx = w[wa + _W_MC]
        hy = w[wa + _W_MC + 1]
        hz = w[wa + _W_MC + 2]
        jxx = w[wa + _W_IO]
        jyy = w[wa + _W_IO + 1]
        jzz = w[wa + _W_IO + 2]
        jxy = w[wa + _W_IO + 3]
        jxz = w[wa + _W_IO + 4]
        jyz = w[wa + _W_IO + 5]
        ex = w[wa + _W_MCD]
        ey = w[wa + _W_MCD + 1]
        ez = w[wa + _W_MCD + 2]
        kxx = w[wa + _W_IOD]
        kyy = w[wa + _W_IOD + 1]
        kzz = w[wa + _W_IOD + 2]
        kxy = w[wa + _W_IOD + 3]
        kxz = w[wa + _W_IOD + 4]
        kyz = w[wa + _W_IOD + 5]
        plx = w[wa + _W_H]
        ply = w[wa + _W_H + 1]
        plz = w[wa + _W_H + 2]
        pax = w[wa + _W_H + 3]
        pay = w[wa + _W_H + 4]
        paz = w[wa + _W_H + 5]
        # F = Ic S: (m s_l + s_a x mc, mc x s_l + I_O s_a)
        f0 = m * slx + say * hz - saz * hy
        f1 = m * sly + saz * hx - sax * hz
        f2 = m * slz + sax * hy - say * hx
        f3 = hy * slz - hz * sly + jxx * sax + jxy * say + jxz * saz
        f4 = hz * slx - hx * slz + jxy * sax + jyy * say + jyz * saz
        f5 = hx * sly - hy * slx + jxz * sax + jyz * say + jzz * saz
        # D = Idc S / 2: (s_a x mcd, mcd x s_l + IOd s_a) / 2
        dfx = 0.5 * (say * ez - saz * ey)
        dfy = 0.5 * (saz * ex - sax * ez)
        dfz = 0.5 * (sax * ey - say * ex)
        dnx = 0.5 * (ey * slz - ez * sly + kxx * sax + kxy * say + kxz * saz)
        dny = 0.5 * (ez * slx - ex * slz + kxy * sax + kyy * say + kyz * saz)
        dnz = 0.5 * (ex * sly - ey * slx + kxz * sax + kyz * say + kzz * saz)
        # E = S x* hc / 2: (s_a x h_l, s_a x h_a + s_l x h_l) / 2
        efx = 0.5 * (say * plz - saz * ply)
        efy = 0.5 * (saz * plx - sax * plz)
        efz = 0.5 * (sax * ply - say * plx)
        enx = 0.5 * (say * paz - saz * pay + sly * plz - slz * ply)
        eny = 0.5 * (saz * pax - sax * paz + slz * plx - slx * plz)
        enz = 0.5 * (sax * pay - say * pax + slx * ply - sly * plx)
        # Ft = Ic Sdot + D + E,  H = D - E
        t0 = m * dlx + day * hz - daz * hy + dfx + efx
        t1 = m * dly + daz * hx - dax * hz + dfy + efy
        t2 = m * dlz + dax * hy - day * hx + dfz + efz
        t3 = hy * dlz - hz * dly + jxx * dax + jxy * day + jxz * daz + dnx + enx
        t4 = hz * dlx - hx * dlz + jxy * dax + jyy * day + jyz * daz + dny + eny
        t5 = hx * dly - hy * dlx + jxz * dax + jyz * day + jzz * daz + dnz + enz
        u0 = dfx - efx
        u1 = dfy - efy
        u2 = dfz - efz
        u3 = dnx - enx
        u4 = dny - eny
        u5 = dnz - enz
        # G = -S . (m g, mc x g)
        G[a] = -(m * (slx * gx + sly * gy + slz * gz)
                 + sax * (hy * gz - hz * gy) + say * (hz * gx - hx * gz)
                 + saz * (hx * gy - hy * gx))
        M[a, a] = f0 * slx + f1 * sly + f2 * slz + f3 * sax + f4 * say + f5 * saz
        C[a, a] = t0 * slx + t1 * sly + t2 * slz + t3 * sax + t4 * say + t5 * saz
        # the pairs (a, strict ancestor b)
        bj = ip[IP_HEAD + a]
        while bj >= 0:
            wb = _W_STRIDE * bj
            s0 = w[wb + _W_S]
            s1 = w[wb + _W_S + 1]
            s2 = w[wb + _W_S + 2]
            s3 = w[wb + _W_S + 3]
            s4 = w[wb + _W_S + 4]
            s5 = w[wb + _W_S + 5]
            mab = f0 * s0 + f1 * s1 + f2 * s2 + f3 * s3 + f4 * s4 + f5 * s5
            M[a, bj] = mab
            M[bj, a] = mab
            C[bj, a] = t0 * s0 + t1 * s1 + t2 * s2 + t3 * s3 + t4 * s4 + t5 * s5
            C[a, bj] = (f0 * w[wb + _W_SD] + f1 * w[wb + _W_SD + 1] + f2 * w[wb + _W_SD + 2]
                        + f3 * w[wb + _W_SD + 3] + f4 * w[wb + _W_SD + 4]
                        + f5 * w[wb + _W_SD + 5]
                        + u0 * s0 + u1 * s1 + u2 * s2 + u3 * s3 + u4 * s4 + u5 * s5)
            bj = ip[IP_HEAD + bj]
        # composite sums of the parent
        par = ip[IP_HEAD + a]
        if par >= 0:
            wp = _W_STRIDE * par
            w[wp + _W_M] += m
            w[wp + _W_MC] += hx
            w[wp + _W_MC + 1] += hy
            w[wp + _W_MC + 2] += hz
            w[wp + _W_IO] += jxx
            w[wp + _W_IO + 1] += jyy
            w[wp + _W_IO + 2] += jzz
            w[wp + _W_IO + 3] += jxy
            w[wp + _W_IO + 4] += jxz
            w[wp + _W_IO + 5] += jyz
            w[wp + _W_MCD] += ex
            w[wp + _W_MCD + 1] += ey
            w[wp + _W_MCD + 2] += ez
            w[wp + _W_IOD] += kxx
            w[wp + _W_IOD + 1] += kyy
            w[wp + _W_IOD + 2] += kzz
            w[wp + _W_IOD + 3] += kxy
            w[wp + _W_IOD + 4] += kxz
            w[wp + _W_IOD + 5] += kyz
            w[wp + _W_H] += plx
            w[wp + _W_H + 1] += ply
            w[wp + _W_H + 2] += plz
            w[wp + _W_H + 3] += pax
            w[wp + _W_H + 4] += pay
            w[wp + _W_H + 5] += paz


@kernel
def tree_dynamics(ip, fp, q, qd, M, C, G):  # pragma: no cover - compiled
    """M(q), Christoffel-form C(q, qd) and G(q) of a packed tree, written into M, C, G."""
    if ip[IP_N] > TREE_MAX_JOINTS:
        raise ValueError("tree model has more than TREE_MAX_JOINTS joints")
    w = _workspace()
    _tree_fk(ip, fp, q, w)
    _tree_mcg(ip, fp, qd, w, M, C, G)


@kernel
def tree_end_effector(ip, fp, q, p, J):  # pragma: no cover - compiled
    """End-effector position p(q) and world-aligned linear Jacobian J(q) (3 x n)."""
    if ip[IP_N] > TREE_MAX_JOINTS:
        raise ValueError("tree model has more than TREE_MAX_JOINTS joints")
    w = _workspace()
    _tree_fk(ip, fp, q, w)
    _tree_ee(ip, fp, w, p, J)


@kernel
def tree_all(ip, fp, q, qd, M, C, G, p, J):  # pragma: no cover - compiled
    """Both of the above, sharing the forward kinematics."""
    if ip[IP_N] > TREE_MAX_JOINTS:
        raise ValueError("tree model has more than TREE_MAX_JOINTS joints")
    w = _workspace()
    _tree_fk(ip, fp, q, w)
    _tree_ee(ip, fp, w, p, J)
    _tree_mcg(ip, fp, qd, w, M, C, G)
