"""The actuators' compiled kernels and the layouts of their parameter and state vectors.

Every parameter vector starts with the per-joint blocks ``ktv`` (the controller's assumed
torque per volt, N.m/V) and ``vmax`` (the command limit, V), so that :func:`command_volts`
converts a torque command to the voltage for any model.  :func:`actuator_derivative` is the
one kernel of every model (the equations: the classes' docstrings in
:mod:`ftoc.actuators.simple` and :mod:`ftoc.actuators.hydraulic`); :func:`actuator_limit`
applies the state's hard limits (the spool's stops, the cavitation floor) after every
integration step; :func:`chamber_pressures` reads the pressures for the log.
"""

from __future__ import annotations

import math

import numpy as np

from ftoc._jit import kernel, kernel_inline, static_kind
from ftoc.layout import Layout

ACT_IDEAL, ACT_LAG, ACT_HYDRAULIC = range(3)

#: ideal: torque per volt and the command limit
IDEAL_PARAMS = Layout(per_joint=("ktv", "vmax"))
#: first-order lag + deadband + asymmetric gains
LAG_PARAMS = Layout(per_joint=("ktv", "vmax", "tc", "dead", "gpos", "gneg"))
#: valve-controlled hydraulic actuator (see :class:`HydraulicActuator`)
HYD_PARAMS = Layout(
    per_joint=("ktv", "vmax", "a1", "a2", "lever", "qmid", "v1mid", "v2mid", "vd1", "vd2",
               "kq", "wv", "zeta", "ci", "ce", "vr", "lap", "krv", "kf", "kffp", "kffn"),
    scalars=("ps", "pt", "beta", "ptr", "pcav", "prv", "fl", "pres"))
A_KTV, A_VMAX = IDEAL_PARAMS.blocks()
_, _, L_TC, L_DEAD, L_GPOS, L_GNEG = LAG_PARAMS.blocks()
(_, _, H_A1, H_A2, H_LEVER, H_QMID, H_V1MID, H_V2MID, H_VD1, H_VD2, H_KQ, H_WV, H_ZETA, H_CI,
 H_CE, H_VR, H_LAP, H_KRV, H_KF, H_KFFP, H_KFFN) = HYD_PARAMS.blocks()
H_PS, H_PT, H_BETA, H_PTR, H_PCAV, H_PRV, H_FL, H_PRES = HYD_PARAMS.scalar_index()
_HNB = HYD_PARAMS.nblocks
for _lay in (LAG_PARAMS, HYD_PARAMS):  # the common head of every actuator vector
    assert _lay.per_joint[:2] == ("ktv", "vmax")

#: state layouts: the lag's lagged command; the hydraulic spool and chamber pressures
LAG_STATE = Layout(per_joint=("x",))
HYD_STATE = Layout(per_joint=("xv", "vv", "p1", "p2"))
S_XV, S_VV, S_P1, S_P2 = HYD_STATE.blocks()
_HSB = HYD_STATE.nblocks


# --- compiled kernels ----------------------------------------------------------------------
@kernel
def command_volts(ap, u, v):  # pragma: no cover - compiled
    """The voltage the controller sends for the torque command u: v = clip(u / k_tv, v_max).

    Any actuator vector (they all start with the ``ktv``, ``vmax`` blocks).
    """
    n = u.shape[0]
    for i in range(n):
        lim = ap[A_VMAX * n + i]
        x = u[i] / ap[A_KTV * n + i]
        v[i] = lim if x > lim else (-lim if x < -lim else x)


@kernel
def _clip(x, lim):  # pragma: no cover - compiled
    return lim if x > lim else (-lim if x < -lim else x)


@kernel
def _quantise(p, res):  # pragma: no cover - compiled
    """A transducer's reading of p at resolution res (nearest; res <= 0: exact)."""
    return p if res <= 0.0 else res * math.floor(p / res + 0.5)


@kernel
def _ssqrt(dp, ptr):  # pragma: no cover - compiled
    """Sign-aware square root, regularised over the transition pressure ptr."""
    return dp / math.sqrt(math.sqrt(dp * dp + ptr * ptr))


@static_kind
@kernel_inline
def actuator_derivative(kind, ap, xa, u_volts, q, qd, dxa, tau):  # pragma: no cover
    """State derivative ``dxa`` and joint torque ``tau`` of actuator ``kind`` at state ``xa``.

    Given a :class:`ftoc._jit.Kind` (``LoopModel.act_kind``), compiled code keeps that
    actuator's branch only (:func:`ftoc._jit.static_kind`): a run with the ideal actuator
    does not compile the hydraulic model.

    Parameters
    ----------
    kind : :data:`ACT_IDEAL`, :data:`ACT_LAG` or :data:`ACT_HYDRAULIC`.
    ap : its packed parameters (:data:`IDEAL_PARAMS`, :data:`LAG_PARAMS`,
        :data:`HYD_PARAMS`).
    xa : its state (:data:`LAG_STATE`, :data:`HYD_STATE`; empty for the ideal actuator).
    u_volts : the command (n), V, clipped here to +-v_max; with the hydraulic actuator's
        inner force loop (``fl`` set) the torque command, N.m, and on return the valve's
        command (V) the loop computed (the loop logs it).
    q, qd : joint positions and velocities (n).
    dxa : out, the state derivative (same size as xa).
    tau : out, the joint torque at the current state (n), N.m.
    """
    n = q.shape[0]
    if kind == ACT_IDEAL:
        for i in range(n):
            tau[i] = ap[A_KTV * n + i] * _clip(u_volts[i], ap[A_VMAX * n + i])
    elif kind == ACT_LAG:
        for i in range(n):
            x = xa[i]
            v = _clip(u_volts[i], ap[A_VMAX * n + i])
            dxa[i] = (v - x) / ap[L_TC * n + i]
            d = ap[L_DEAD * n + i]
            k = ap[A_KTV * n + i]
            if x > d:
                tau[i] = k * ap[L_GPOS * n + i] * (x - d)
            elif x < -d:
                tau[i] = k * ap[L_GNEG * n + i] * (x + d)
            else:
                tau[i] = 0.0
    elif kind == ACT_HYDRAULIC:
        b = _HNB * n
        ps = ap[b + H_PS]
        pt = ap[b + H_PT]
        beta = ap[b + H_BETA]
        ptr = ap[b + H_PTR]
        pcav = ap[b + H_PCAV]
        prv = ap[b + H_PRV]
        force_loop = ap[b + H_FL] != 0.0
        pres = ap[b + H_PRES]
        for i in range(n):
            xv = xa[S_XV * n + i]
            vv = xa[S_VV * n + i]
            p1 = max(xa[S_P1 * n + i], pcav)
            p2 = max(xa[S_P2 * n + i], pcav)
            a1 = ap[H_A1 * n + i]
            a2 = ap[H_A2 * n + i]
            r = ap[H_LEVER * n + i]
            vr = ap[H_VR * n + i]
            if force_loop:  # the inner loop: u_volts holds the torque command (N.m)
                tm = r * (a1 * _quantise(p1, pres) - a2 * _quantise(p2, pres))
                kff = ap[H_KFFP * n + i] if qd[i] >= 0.0 else ap[H_KFFN * n + i]
                vc = _clip(ap[H_KF * n + i] * (u_volts[i] - tm) + kff * qd[i], vr)
                u_volts[i] = vc
            else:
                vc = _clip(u_volts[i], vr)
            wv = ap[H_WV * n + i]
            dxa[S_XV * n + i] = vv
            dxa[S_VV * n + i] = wv * wv * (vc / vr - xv) - 2.0 * ap[H_ZETA * n + i] * wv * vv
            s = r * (q[i] - ap[H_QMID * n + i])
            sd = r * qd[i]
            v1 = max(ap[H_V1MID * n + i] + a1 * s, ap[H_VD1 * n + i])
            v2 = max(ap[H_V2MID * n + i] - a2 * s, ap[H_VD2 * n + i])
            xc = _clip(xv, 1.0)
            kq = ap[H_KQ * n + i]
            lap = ap[H_LAP * n + i]
            wpa = max(lap + xc, 0.0)  # = w_BT
            wat = max(lap - xc, 0.0)  # = w_PB
            q1 = kq * wpa * _ssqrt(ps - p1, ptr) - kq * wat * _ssqrt(p1 - pt, ptr)
            q2 = kq * wat * _ssqrt(ps - p2, ptr) - kq * wpa * _ssqrt(p2 - pt, ptr)
            li = ap[H_CI * n + i] * (p1 - p2)
            ce = ap[H_CE * n + i]
            krv = ap[H_KRV * n + i]
            d1 = beta / v1 * (q1 - a1 * sd - li - ce * (p1 - pt) - krv * max(p1 - prv, 0.0))
            d2 = beta / v2 * (q2 + a2 * sd + li - ce * (p2 - pt) - krv * max(p2 - prv, 0.0))
            # cavitation: a chamber at the floor does not fall further (it fills with vapour)
            dxa[S_P1 * n + i] = 0.0 if (xa[S_P1 * n + i] <= pcav and d1 < 0.0) else d1
            dxa[S_P2 * n + i] = 0.0 if (xa[S_P2 * n + i] <= pcav and d2 < 0.0) else d2
            tau[i] = r * (a1 * p1 - a2 * p2)
    else:
        raise ValueError("unknown actuator kind")


@static_kind
@kernel_inline
def actuator_limit(kind, ap, xa):  # pragma: no cover - compiled
    """The hard limits of the actuator state, applied after every integration step.

    The hydraulic spool at its stops (|x_v| <= 1; an inelastic stop: the spool's velocity
    towards the stop is zeroed) and each chamber pressure at the cavitation floor.  Within
    a step the stages may pass a stop (the flows clip x_v); the state at every step's end
    is inside.  Nothing for the other kinds.
    """
    if kind == ACT_HYDRAULIC:
        n = xa.shape[0] // _HSB
        pcav = ap[_HNB * n + H_PCAV]
        for i in range(n):
            x = xa[S_XV * n + i]
            if x >= 1.0:
                xa[S_XV * n + i] = 1.0
                if xa[S_VV * n + i] > 0.0:
                    xa[S_VV * n + i] = 0.0
            elif x <= -1.0:
                xa[S_XV * n + i] = -1.0
                if xa[S_VV * n + i] < 0.0:
                    xa[S_VV * n + i] = 0.0
            if xa[S_P1 * n + i] < pcav:
                xa[S_P1 * n + i] = pcav
            if xa[S_P2 * n + i] < pcav:
                xa[S_P2 * n + i] = pcav


@static_kind
@kernel_inline
def chamber_pressures(kind, xa, n, i):  # pragma: no cover - compiled
    """Joint i's chamber pressures (P1, P2) in Pa, for the log; NaN without chambers."""
    if kind == ACT_HYDRAULIC:
        return xa[S_P1 * n + i], xa[S_P2 * n + i]
    return np.nan, np.nan
