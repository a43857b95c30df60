"""The hydraulic actuator's inner torque loop: its configuration, and its design by rule.

:class:`ForceLoop` is the loop of ``[plant.actuator.force_loop]``; :class:`ForceLoopDesign`
what its gains give, computed (plain numpy and scipy, at configuration time only) from the
blocked actuator's linear model below, by
:meth:`ftoc.actuators.HydraulicActuator.force_loop_design` (docs/digital.md, "The inner
force loop").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ftoc.actuators.common import fail, plain, positive, scalar
from ftoc.checks import vector
from ftoc.schema import Table, field_names

__all__ = ["ForceLoop", "ForceLoopDesign"]


@dataclass(frozen=True)
class ForceLoop:
    """The inner load-pressure (torque) loop of each joint, closed around the valve.

        v = K_f (tau_cmd - tau_p) + K_v q',    tau_p = r (a1 P1m - a2 P2m)

    (a load-pressure loop with velocity feedforward, the usual inner loop of hydraulic
    manipulators: Mattila et al., IEEE/ASME Trans. Mechatronics 22(2), 2017, and Jelali &
    Kroll 2003, pressure and force control): ``tau_cmd`` is the outer controller's
    saturated command in N.m, ``P1m, P2m`` the chamber pressures as the transducers read
    them (quantised to ``pressure_resolution``), and K_v q' the valve command whose flow
    follows the joint's motion at the actuator's null (D q' / K_q: the displacement over the
    valve's flow gain).  The loop is continuous-time (evaluated at every derivative
    evaluation of the plant: faster than any sampled valve command) and its output is
    clipped to the valve's rated volts.

    Parameters
    ----------
    gain : K_f, V/(N.m) (finite, > 0), per joint; ``None`` (default): the rule of
        :meth:`HydraulicActuator.force_loop_design`, the gain that gives the linearised
        blocked actuator's loop the phase margin ``phase_margin_deg``.
    phase_margin_deg : the rule's phase margin, deg, in (0, 90), per joint.
    velocity_feedforward : add K_v q' (default) or not.
    pressure_resolution : the pressure transducers' resolution, Pa (>= 0; 0: exact), each
        chamber's reading rounded to it.  Default 305 Pa: a 0-100 bar transducer with a
        0-10 V output read with 16 bits over +-10 V (the paper's PCIe-6363 card), 2.1e-3
        N.m of torque on the bench's rotary actuators.
    """

    gain: float | Sequence[float] | None = None
    phase_margin_deg: float | Sequence[float] = 60.0
    velocity_feedforward: bool = True
    pressure_resolution: float = 305.0

    def margins(self, key: str, n: int) -> np.ndarray:
        """The rule's phase margins per joint (deg), checked; errors name ``key``."""
        pm = vector(f"{key}.phase_margin_deg", self.phase_margin_deg, n)
        if not np.all((pm > 0.0) & (pm < 90.0)):
            raise fail(f"{key}.phase_margin_deg", f"must be in (0, 90) deg, got "
                                                  f"{self.phase_margin_deg}")
        return pm

    def validate(self, key: str, n: int) -> np.ndarray | None:
        """The given gains (or None for the rule), checked; errors name ``key``."""
        self.margins(key, n)
        if not isinstance(self.velocity_feedforward, bool | np.bool_):
            raise fail(f"{key}.velocity_feedforward", f"must be true or false, got "
                                                      f"{self.velocity_feedforward!r}")
        res = scalar(f"{key}.pressure_resolution", self.pressure_resolution, positive=False)
        if res < 0:
            raise fail(f"{key}.pressure_resolution", f"must be >= 0 (Pa), got {res}")
        if self.gain is None:
            return None
        g = np.asarray(self.gain, dtype=float)
        if not np.all(np.isfinite(g)):
            raise fail(f"{key}.gain", f"(the inner loop's K_f, V/(N.m)) must be finite, got "
                                      f"{self.gain}")
        return positive(f"{key}.gain", self.gain, n)

    @classmethod
    def from_dict(cls, t: Table) -> ForceLoop:
        """``[plant.actuator.force_loop]`` (docs/digital.md)."""
        t.only(field_names(cls))
        kw: dict = {}
        if t.get("gain") is not None:
            kw["gain"] = t.array("gain", max_depth=1)
        if "phase_margin_deg" in t:
            kw["phase_margin_deg"] = t.array("phase_margin_deg", max_depth=1)
        if "pressure_resolution" in t:
            kw["pressure_resolution"] = t.number("pressure_resolution")
        if "velocity_feedforward" in t:
            kw["velocity_feedforward"] = t.boolean("velocity_feedforward")
        return cls(**kw)

    def to_dict(self) -> dict:
        return {"gain": plain(self.gain), "phase_margin_deg": plain(self.phase_margin_deg),
                "velocity_feedforward": bool(self.velocity_feedforward),
                "pressure_resolution": self.pressure_resolution}


@dataclass(frozen=True)
class ForceLoopDesign:
    """The inner loop's gains and what they give, per joint (linearised at the null,
    blocked, at mid-travel; :meth:`HydraulicActuator.force_loop_design`).

    Attributes
    ----------
    gain : K_f, V/(N.m) (the rule's, or the given one).
    feedforward : (2, n) K_v, V/(rad/s), for q' >= 0 and q' < 0.
    crossover : the open loop's gain crossover, rad/s.
    phase_margin_deg, gain_margin : the loop's margins (gain margin as a factor).
    bandwidth : where |T(jw)| = |T(0)| / sqrt(2), rad/s (T the closed loop tau / tau_cmd).

    A critically centred valve has a flow gain on each side of its null (towards P1 or
    P2), equal on a rotary actuator, 14 % apart on the bench's single-rod cylinder: the
    crossover and margins are those of the side with the smaller phase margin (the faster
    side), the bandwidth that of the slower side (the loop's is at least that).
    static_gain : T(0) (below 1 by the leakage: the blocked steady-state torque per N.m).
    stable : every closed-loop eigenvalue in the left half plane (and the margins > 0).
    poles : (n, 4) the closed-loop eigenvalues (spool, spool rate, P1, P2), 1/s.
    stall_torque : (2, n) the blocked torque at full opening, N.m: r (a1 P_s - a2 P_t)
        and -r (a2 P_s - a1 P_t).
    torque_resolution : r (a1 + a2) delta / 2, N.m: the torque error of two pressure
        readings each within delta / 2 of the truth.
    """

    gain: np.ndarray
    feedforward: np.ndarray
    crossover: np.ndarray
    phase_margin_deg: np.ndarray
    gain_margin: np.ndarray
    bandwidth: np.ndarray
    static_gain: np.ndarray
    stable: np.ndarray
    poles: np.ndarray
    stall_torque: np.ndarray
    torque_resolution: np.ndarray


# --- the inner loop's linear model (plain numpy: configuration time only) -------------------
def _s(dp: float, ptr: float) -> float:
    return dp / (dp * dp + ptr * ptr) ** 0.25


def _ds(dp: float, ptr: float) -> float:
    """d S / d dp."""
    return (0.5 * dp * dp + ptr * ptr) / (dp * dp + ptr * ptr) ** 1.25


def _flow_gains(v: dict, i: int, p1: float, p2: float, side: float,
                lap: float | None = None) -> tuple[float, float]:
    """dQ1/dx_v, dQ2/dx_v at x_v = 0 (+0 for side > 0, -0 below), chambers at p1, p2."""
    ps, pt, ptr, kq = v["ps"], v["pt"], v["ptr"], v["kq"][i]
    u = v["lap"][i] if lap is None else lap
    if u > 0.0:  # inside the underlap both lands of each chamber meter
        return (kq * (_s(ps - p1, ptr) + _s(p1 - pt, ptr)),
                -kq * (_s(ps - p2, ptr) + _s(p2 - pt, ptr)))
    if side > 0:
        return kq * _s(ps - p1, ptr), -kq * _s(p2 - pt, ptr)
    return kq * _s(p1 - pt, ptr), -kq * _s(ps - p2, ptr)


def _linear(v: dict, i: int, p1: float, p2: float,
            side: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of joint i's blocked actuator at mid-travel, linearised at the null:
    states (x_v, x_v', P1, P2), input the valve command (V), output the torque (N.m)."""
    beta, ptr, pt, ps = v["beta"], v["ptr"], v["pt"], v["ps"]
    wv, zeta, vr = v["wv"][i], v["zeta"][i], v["vr"][i]
    a1, a2, r = v["a1"][i], v["a2"][i], v["lever"][i]
    v1, v2 = v["v1mid"][i], v["v2mid"][i]
    ci, ce, u, kq = v["ci"][i], v["ce"][i], v["lap"][i], v["kq"][i]
    dq1, dq2 = _flow_gains(v, i, p1, p2, side)
    kc1 = kq * u * (_ds(ps - p1, ptr) + _ds(p1 - pt, ptr))  # -dQ1/dP1 (underlap only)
    kc2 = kq * u * (_ds(ps - p2, ptr) + _ds(p2 - pt, ptr))
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-wv * wv, -2.0 * zeta * wv, 0.0, 0.0],
        [beta / v1 * dq1, 0.0, -beta / v1 * (kc1 + ci + ce), beta / v1 * ci],
        [beta / v2 * dq2, 0.0, beta / v2 * ci, -beta / v2 * (kc2 + ci + ce)]])
    B = np.array([0.0, wv * wv / vr, 0.0, 0.0])
    C = np.array([0.0, 0.0, r * a1, -r * a2])
    return A, B, C


def _response(A, B, C, w):
    """C (jw I - A)^-1 B at the frequencies w (rad/s).

    One batched solve (LAPACK's gesv on each matrix, as one solve per frequency did, in a
    fortieth of the time), then each row's product with C as before: the same numbers, bit
    for bit."""
    w = np.atleast_1d(w)
    n = A.shape[0]
    x = np.linalg.solve(1j * w[:, None, None] * np.eye(n) - A,
                        np.broadcast_to(np.asarray(B, dtype=complex), (w.shape[0], n))[..., None])
    return np.array([C @ xi for xi in x[..., 0]])


def _phase_crossing(A, B, C, target_deg: float) -> float:
    """The first frequency at which the open loop's (unwrapped) phase reaches target (NaN
    when it does not, between 0.01 and 1e6 rad/s)."""
    from scipy.optimize import brentq

    w = np.logspace(-2, 6, 1601)
    ph = np.degrees(np.unwrap(np.angle(_response(A, B, C, w))))
    k = np.nonzero(ph <= target_deg)[0]
    if k.size == 0 or k[0] == 0:
        return math.nan
    lo, hi = w[k[0] - 1], w[k[0]]
    ref = ph[k[0] - 1]

    def f(x):
        p = np.degrees(np.angle(_response(A, B, C, x)[0]))
        return (p - ref + 180.0) % 360.0 - 180.0 + ref - target_deg

    return brentq(f, lo, hi, xtol=1e-12 * hi)


def _rule_gain(A, B, C, pm_deg: float) -> float:
    """The rule's K_f (NaN when the loop's phase never reaches -180 + pm_deg)."""
    wc = _phase_crossing(A, B, C, -180.0 + pm_deg)
    return 1.0 / abs(_response(A, B, C, wc)[0]) if math.isfinite(wc) else math.nan


def _loop_figures(A, B, C, kf: float) -> dict:
    """Crossover, margins, closed-loop bandwidth, static gain and poles for the gain kf."""
    from scipy.optimize import brentq

    def mag(x):
        return kf * abs(_response(A, B, C, x)[0])

    w = np.logspace(-2, 6, 1601)
    m = kf * np.abs(_response(A, B, C, w))
    ph = np.degrees(np.unwrap(np.angle(_response(A, B, C, w))))
    k = np.nonzero(m < 1.0)[0]
    wc = brentq(lambda x: mag(x) - 1.0, w[k[0] - 1], w[k[0]]) if k.size and k[0] > 0 \
        else np.nan
    if np.isfinite(wc):  # the phase at w_c, unwrapped like the grid's next to it
        ref = float(np.interp(np.log(wc), np.log(w), ph))
        p = math.degrees(np.angle(_response(A, B, C, wc)[0]))
        pm = 180.0 + (p - ref + 180.0) % 360.0 - 180.0 + ref
    else:
        pm = 180.0
    w180 = _phase_crossing(A, B, C, -180.0)
    gm = 1.0 / mag(w180) if math.isfinite(w180) else math.inf
    Acl = A - kf * np.outer(B, C)
    Bcl = kf * B
    t0 = float(np.real(_response(Acl, Bcl, C, 0.0)[0]))
    tm = np.abs(_response(Acl, Bcl, C, w))
    j = np.nonzero(tm < abs(t0) / math.sqrt(2.0))[0]
    bw = brentq(lambda x: abs(_response(Acl, Bcl, C, x)[0]) - abs(t0) / math.sqrt(2.0),
                w[j[0] - 1], w[j[0]]) if j.size and j[0] > 0 else np.nan
    poles = np.linalg.eigvals(Acl)
    return {"wc": wc, "pm": pm, "gm": gm, "bw": bw, "t0": t0, "poles": poles,
            "stable": bool(np.all(poles.real < 0.0)) and pm > 0 and gm > 1.0}
