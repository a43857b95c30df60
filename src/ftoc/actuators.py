"""Actuator models between the controller's command (a voltage) and the joint torque.

The controller of Section V outputs a voltage and assumes a linear torque-voltage map
``tau = k_tv v`` (the paper: "we consider that this relationship is a linear function");
the real map of the hydraulic bench is nonlinear and dynamic, and the mismatch is modelling
error that the NESO must absorb.  Three models, each a frozen configuration with a packed
parameter vector (a :class:`~ftoc.layout.Layout`), a state of :meth:`state_size` entries and
one compiled kernel, :func:`actuator_derivative`:

``IdealActuator`` (:data:`ACT_IDEAL`, no state)
    tau = k_tv clip(v, +-v_max): today's tau = sat(u) written in volts.
``LagActuator`` (:data:`ACT_LAG`, one state per joint: the lagged command x, V)
    T x' = clip(v, +-v_max) - x,   tau = N(x),
    N(x) = k_tv g+ (x - d) for x > d,  k_tv g- (x + d) for x < -d,  0 otherwise
    (a first-order lag, then a static deadband d with asymmetric gains g+, g-).
``HydraulicActuator`` (:data:`ACT_HYDRAULIC`, four states per joint: spool position x_v
    (fraction of full opening), spool velocity, chamber pressures P1, P2 in Pa)
    a valve-controlled actuator after Merritt (1967) and Jelali & Kroll (2003): the
    docstring of :class:`HydraulicActuator` gives the equations in full and docs/digital.md
    every parameter with its source or the reason for its value.

Every parameter vector starts with the per-joint blocks ``ktv`` (the controller's assumed
torque per volt, N.m/V) and ``vmax`` (the command limit, V), so that
:func:`command_volts` converts a torque command to the voltage for any model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ftoc._jit import kernel, kernel_inline, static_kind
from ftoc.checks import vector
from ftoc.layout import Layout

ACT_IDEAL, ACT_LAG, ACT_HYDRAULIC = range(3)

#: ideal: torque per volt and the command limit
IDEAL_PARAMS = Layout(per_joint=("ktv", "vmax"))
#: first-order lag + deadband + asymmetric gains
LAG_PARAMS = Layout(per_joint=("ktv", "vmax", "tc", "dead", "gpos", "gneg"))
#: valve-controlled hydraulic actuator (see :class:`HydraulicActuator`)
HYD_PARAMS = Layout(
    per_joint=("ktv", "vmax", "a1", "a2", "lever", "qmid", "v1mid", "v2mid", "vd1", "vd2",
               "kq", "wv", "zeta", "ci", "ce"),
    scalars=("ps", "pt", "beta", "ptr", "pcav"))
A_KTV, A_VMAX = IDEAL_PARAMS.blocks()
_, _, L_TC, L_DEAD, L_GPOS, L_GNEG = LAG_PARAMS.blocks()
(_, _, H_A1, H_A2, H_LEVER, H_QMID, H_V1MID, H_V2MID, H_VD1, H_VD2, H_KQ, H_WV, H_ZETA, H_CI,
 H_CE) = HYD_PARAMS.blocks()
H_PS, H_PT, H_BETA, H_PTR, H_PCAV = HYD_PARAMS.scalar_index()
_HNB = HYD_PARAMS.nblocks
for _lay in (LAG_PARAMS, HYD_PARAMS):  # the common head of every actuator vector
    assert _lay.per_joint[:2] == ("ktv", "vmax")

#: state layouts: the lag's lagged command; the hydraulic spool and chamber pressures
LAG_STATE = Layout(per_joint=("x",))
HYD_STATE = Layout(per_joint=("xv", "vv", "p1", "p2"))
S_XV, S_VV, S_P1, S_P2 = HYD_STATE.blocks()


def _pos(name, value, n, allow_inf=False):
    return vector(name, value, n, positive=True, allow_inf=allow_inf)


def _scalar(name: str, value, *, positive: bool = True) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value}")
    if positive and v <= 0:
        raise ValueError(f"{name} must be > 0, got {value}")
    return v


@dataclass(frozen=True)
class IdealActuator:
    """tau = k_tv clip(v, +-v_max): the linear map the controller assumes, exactly.

    Parameters
    ----------
    torque_per_volt : k_tv, N.m/V (> 0), per joint.
    volt_limit : v_max, V (> 0, ``inf`` for none), per joint.
    """

    torque_per_volt: float | Sequence[float] = 1.0
    volt_limit: float | Sequence[float] = math.inf
    kind: int = field(default=ACT_IDEAL, init=False, repr=False)

    def compile(self, n: int) -> np.ndarray:
        return IDEAL_PARAMS.pack(n, {
            "ktv": _pos("plant.actuator.torque_per_volt", self.torque_per_volt, n),
            "vmax": _pos("plant.actuator.volt_limit", self.volt_limit, n, allow_inf=True)})

    def state_size(self, n: int) -> int:
        return 0

    def initial_state(self, n: int) -> np.ndarray:
        return np.zeros(0)

    def to_dict(self) -> dict:
        return {"type": "ideal", "torque_per_volt": _plain(self.torque_per_volt),
                "volt_limit": _plain(self.volt_limit)}


@dataclass(frozen=True)
class LagActuator:
    """First-order lag plus a static nonlinearity (module docstring).

    Parameters
    ----------
    torque_per_volt : k_tv, N.m/V (> 0): the controller's assumed linear map; the true
        gains are ``gain_pos`` k_tv and ``gain_neg`` k_tv.
    volt_limit : v_max, V (> 0).
    time_constant : T, s (> 0).
    deadband : d, V (>= 0, < v_max).
    gain_pos, gain_neg : g+, g- (> 0): true slope over the assumed one for positive and
        negative commands (a single-rod cylinder's area ratio, a valve's asymmetry).
    """

    torque_per_volt: float | Sequence[float] = 5.0
    volt_limit: float | Sequence[float] = 10.0
    time_constant: float | Sequence[float] = 0.01
    deadband: float | Sequence[float] = 0.2
    gain_pos: float | Sequence[float] = 1.0
    gain_neg: float | Sequence[float] = 0.75
    kind: int = field(default=ACT_LAG, init=False, repr=False)

    def compile(self, n: int) -> np.ndarray:
        tc = vector("plant.actuator.time_constant", self.time_constant, n)
        if np.any(tc <= 0):
            raise ValueError(f"plant.actuator.time_constant must be > 0 (a lag; use "
                             f"IdealActuator for none), got {self.time_constant}")
        vmax = _pos("plant.actuator.volt_limit", self.volt_limit, n)
        dead = vector("plant.actuator.deadband", self.deadband, n, nonneg=True)
        if np.any(dead >= vmax):
            raise ValueError(f"plant.actuator.deadband must be < volt_limit, got "
                             f"{self.deadband}")
        return LAG_PARAMS.pack(n, {
            "ktv": _pos("plant.actuator.torque_per_volt", self.torque_per_volt, n),
            "vmax": vmax, "tc": tc, "dead": dead,
            "gpos": _pos("plant.actuator.gain_pos", self.gain_pos, n),
            "gneg": _pos("plant.actuator.gain_neg", self.gain_neg, n)})

    def state_size(self, n: int) -> int:
        return LAG_STATE.size(n)

    def initial_state(self, n: int) -> np.ndarray:
        return np.zeros(self.state_size(n))

    def to_dict(self) -> dict:
        return {"type": "lag", **{k: _plain(getattr(self, k)) for k in (
            "torque_per_volt", "volt_limit", "time_constant", "deadband", "gain_pos",
            "gain_neg")}}


@dataclass(frozen=True)
class ServoValve:
    """A critically centred, matched and symmetric four-way servo valve (one per joint).

    Spool: x_v'' = w_v^2 (v / v_rated - x_v) - 2 zeta w_v x_v' (x_v in [-1, 1], the
    fraction of full opening): the usual second-order model of the servo valve's response
    (Jelali & Kroll 2003, servo-valve modelling).  Flow per metering land, the turbulent
    orifice equation (Merritt 1967, control valves): Q = k_q x_v sqrt(dp),
    k_q = Q_N / sqrt(dp_N / 2), Q_N the rated flow at the rated total valve drop dp_N
    (two lands in series, no load).

    Parameters
    ----------
    rated_flow : Q_N, m^3/s (> 0).
    rated_drop : dp_N, Pa (> 0).
    natural_frequency_hz : w_v / (2 pi), Hz (> 0).
    damping : zeta (> 0).
    rated_volts : command at full opening, V (> 0); also the command limit.
    """

    rated_flow: float = 4.0e-3 / 60.0  # 4 L/min
    rated_drop: float = 70e5  # 70 bar
    natural_frequency_hz: float = 80.0
    damping: float = 0.7
    rated_volts: float = 10.0

    def validate(self, key: str) -> None:
        for nm in ("rated_flow", "rated_drop", "natural_frequency_hz", "damping",
                   "rated_volts"):
            _scalar(f"{key}.{nm}", getattr(self, nm))

    @property
    def flow_coefficient(self) -> float:
        """k_q = Q_N / sqrt(dp_N / 2), m^3/s/sqrt(Pa)."""
        return self.rated_flow / math.sqrt(self.rated_drop / 2.0)


@dataclass(frozen=True)
class HydraulicJoint:
    """The actuator of one joint: a rotary vane actuator or a cylinder on a lever.

    ``type = "rotary"``: displacement D (m^3/rad); chamber volumes
    V1,2 = V_dead + D (range / 2 +- (q - q_mid)); torque D (P1 - P2).
    ``type = "cylinder"``: cap and rod areas A1 > A2 (m^2), stroke L (m), a *constant*
    lever arm r (m/rad, documented simplification of the joint's linkage r(q)); piston
    position from mid-stroke s = r (q - q_mid); V1 = V_dead + A1 (L/2 + s),
    V2 = V_dead + A2 (L/2 - s); torque r (A1 P1 - A2 P2).

    Parameters
    ----------
    type : ``"rotary"`` or ``"cylinder"``.
    displacement : D (rotary), m^3/rad.
    angle_range : the rotary actuator's travel, rad.
    area_a, area_b : A1, A2 (cylinder), m^2, A2 < A1.
    stroke : L (cylinder), m.
    lever : r (cylinder), m/rad.
    q_mid : the joint angle at mid-travel, rad.
    dead_volume : valve port + hose + end volume of each chamber, m^3 (> 0).
    leak_internal : C_i, m^3/s/Pa (>= 0), across the piston or vanes.
    leak_external : C_e, m^3/s/Pa (>= 0), from each chamber to the drain.
    """

    type: str = "rotary"
    displacement: float = 7.0e-6
    angle_range: float = math.pi
    area_a: float = math.pi / 4 * 0.020 ** 2
    area_b: float = math.pi / 4 * (0.020 ** 2 - 0.010 ** 2)
    stroke: float = 0.10
    lever: float = 0.025
    q_mid: float = 0.0
    dead_volume: float = 1.6e-5
    leak_internal: float = 1.0e-13
    leak_external: float = 1.0e-15

    def arrays(self, key: str) -> dict[str, float]:
        """This joint's entries of :data:`HYD_PARAMS` (without the valve, k_tv, v_max)."""
        if self.type not in ("rotary", "cylinder"):
            raise ValueError(f"{key}.type must be 'rotary' or 'cylinder', got {self.type!r}")
        vd = _scalar(f"{key}.dead_volume", self.dead_volume)
        ci = _scalar(f"{key}.leak_internal", self.leak_internal, positive=False)
        ce = _scalar(f"{key}.leak_external", self.leak_external, positive=False)
        if ci < 0 or ce < 0:
            raise ValueError(f"{key}.leak_internal and leak_external must be >= 0, got "
                             f"{ci}, {ce}")
        qmid = _scalar(f"{key}.q_mid", self.q_mid, positive=False)
        if self.type == "rotary":
            d = _scalar(f"{key}.displacement", self.displacement)
            rng = _scalar(f"{key}.angle_range", self.angle_range)
            a1 = a2 = d
            lever = 1.0
            half1 = half2 = d * rng / 2
        else:
            a1 = _scalar(f"{key}.area_a", self.area_a)
            a2 = _scalar(f"{key}.area_b", self.area_b)
            if a2 >= a1:
                raise ValueError(f"{key}.area_b (rod side) must be < area_a, got {a2} >= {a1}")
            stroke = _scalar(f"{key}.stroke", self.stroke)
            lever = _scalar(f"{key}.lever", self.lever)
            half1, half2 = a1 * stroke / 2, a2 * stroke / 2
        return {"a1": a1, "a2": a2, "lever": lever, "qmid": qmid, "v1mid": vd + half1,
                "v2mid": vd + half2, "vd1": vd, "vd2": vd, "ci": ci, "ce": ce}

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _bench_joints() -> tuple[HydraulicJoint, ...]:
    """Section V's bench: rotary actuators on joints 1-2, a cylinder on joint 3."""
    return (HydraulicJoint("rotary", q_mid=0.0),
            HydraulicJoint("rotary", q_mid=math.radians(30.0)),
            HydraulicJoint("cylinder", q_mid=math.radians(40.0), leak_internal=1.0e-14))


@dataclass(frozen=True)
class HydraulicActuator:
    """Valve-controlled hydraulic actuators (Merritt 1967; Jelali & Kroll 2003).

    Per joint, with the spool x_v (ServoValve), the actuator's generalised area a1, a2 and
    lever r (HydraulicJoint; a rotary actuator has a1 = a2 = D, r = 1), s = r (q - q_mid)
    and s' = r q':

        Q1 = k_q x_v S(P_s - P1),  Q2 = -k_q x_v S(P2 - P_t)        (x_v >= 0)
        Q1 = k_q x_v S(P1 - P_t),  Q2 = -k_q x_v S(P_s - P2)        (x_v < 0)
        P1' = beta / V1 (Q1 - a1 s' - C_i (P1 - P2) - C_e (P1 - P_t))
        P2' = beta / V2 (Q2 + a2 s' + C_i (P1 - P2) - C_e (P2 - P_t))
        tau = r (a1 P1 - a2 P2)

    (the valve-controlled actuator of Merritt 1967, "hydraulic power elements", and Jelali
    & Kroll 2003, cylinder and motor models: orifice flow, the continuity equation of each
    chamber with the effective bulk modulus, internal and external leakage), with x_v
    clipped to [-1, 1], V1 = max(V1_mid + a1 s, V_dead), V2 = max(V2_mid - a2 s, V_dead)
    (floored at the dead volume should the joint leave its travel) and the
    sign-aware square root regularised over a transition pressure p_tr (a laminar region
    near zero drop, as in Simscape's orifice blocks, so the flow stays differentiable):

        S(dp) = dp / (dp^2 + p_tr^2)^(1/4)   (-> sign(dp) sqrt(|dp|) for |dp| >> p_tr).

    Cavitation, crudely: the equations use max(P, p_cav) for each chamber pressure, and a
    chamber at or below p_cav does not fall further (P' = max(P', 0) there).

    Parameters
    ----------
    joints : one :class:`HydraulicJoint` per joint (default: the Section V bench).
    valve : one :class:`ServoValve` for every joint, or one per joint.
    supply_pressure, tank_pressure : P_s > P_t >= 0, Pa (gauge).
    bulk_modulus : effective beta, Pa (> 0).
    transition_pressure : p_tr, Pa (> 0).
    cavitation_pressure : p_cav, Pa gauge, in [-1.01325e5, P_t): the floor of the chamber
        pressures (-0.95e5 Pa gauge is about 6 kPa absolute, near the oil's vapour
        pressure; air release, which starts at higher pressures, is not modelled).
    torque_per_volt : the controller's assumed k_tv, N.m/V; ``None``: each joint's stall
        torque at full opening with no leakage, r (a1 P_s - a2 P_t), over the rated volts.
    """

    joints: tuple[HydraulicJoint, ...] = field(default_factory=_bench_joints)
    valve: ServoValve | tuple[ServoValve, ...] = field(default_factory=ServoValve)
    supply_pressure: float = 70e5
    tank_pressure: float = 0.0
    bulk_modulus: float = 7.0e8
    transition_pressure: float = 1.0e5
    cavitation_pressure: float = -0.95e5
    torque_per_volt: float | Sequence[float] | None = None
    kind: int = field(default=ACT_HYDRAULIC, init=False, repr=False)

    def _valves(self, n: int) -> tuple[ServoValve, ...]:
        vs = self.valve if isinstance(self.valve, tuple) else (self.valve,) * n
        if len(vs) != n:
            raise ValueError(f"plant.actuator.valve must be one valve or {n}, got {len(vs)}")
        for i, v in enumerate(vs):
            v.validate(f"plant.actuator.valve[{i}]" if isinstance(self.valve, tuple)
                       else "plant.actuator.valve")
        return vs

    def compile(self, n: int) -> np.ndarray:
        if len(self.joints) != n:
            raise ValueError(f"plant.actuator.joints must have {n} entries, got "
                             f"{len(self.joints)}")
        beta = _scalar("plant.actuator.bulk_modulus", self.bulk_modulus)
        ps = _scalar("plant.actuator.supply_pressure", self.supply_pressure)
        pt = _scalar("plant.actuator.tank_pressure", self.tank_pressure, positive=False)
        if not 0 <= pt < ps:
            raise ValueError(f"plant.actuator.tank_pressure must be >= 0 and < "
                             f"supply_pressure, got {pt}")
        ptr = _scalar("plant.actuator.transition_pressure", self.transition_pressure)
        pcav = _scalar("plant.actuator.cavitation_pressure", self.cavitation_pressure,
                       positive=False)
        if not -1.01325e5 <= pcav < pt:
            raise ValueError(f"plant.actuator.cavitation_pressure must be >= -1.01325e5 Pa "
                             f"(vacuum, gauge) and < tank_pressure, got {pcav}")
        rows = [j.arrays(f"plant.actuator.joints[{i}]") for i, j in enumerate(self.joints)]
        vals = {k: np.array([r[k] for r in rows]) for k in rows[0]}
        valves = self._valves(n)
        vals["kq"] = np.array([v.flow_coefficient for v in valves])
        vals["wv"] = np.array([2 * math.pi * v.natural_frequency_hz for v in valves])
        vals["zeta"] = np.array([v.damping for v in valves])
        vals["vmax"] = np.array([v.rated_volts for v in valves])
        if self.torque_per_volt is None:
            vals["ktv"] = vals["lever"] * (vals["a1"] * ps - vals["a2"] * pt) / vals["vmax"]
        else:
            vals["ktv"] = _pos("plant.actuator.torque_per_volt", self.torque_per_volt, n)
        vals.update(ps=ps, pt=pt, beta=beta, ptr=ptr, pcav=pcav)
        return HYD_PARAMS.pack(n, vals)

    def state_size(self, n: int) -> int:
        return HYD_STATE.size(n)

    def initial_state(self, n: int) -> np.ndarray:
        """Spool centred and at rest, both chambers at the null pressure (P_s + P_t) / 2
        (a matched, critically centred valve at null, Merritt 1967)."""
        p0 = 0.5 * (self.supply_pressure + self.tank_pressure)
        return HYD_STATE.pack(n, {"xv": np.zeros(n), "vv": np.zeros(n),
                                  "p1": np.full(n, p0), "p2": np.full(n, p0)})

    def to_dict(self) -> dict:
        valve = ([v.__dict__ for v in self.valve] if isinstance(self.valve, tuple)
                 else dict(self.valve.__dict__))
        return {"type": "hydraulic", "joints": [j.to_dict() for j in self.joints],
                "valve": valve, "supply_pressure": self.supply_pressure,
                "tank_pressure": self.tank_pressure, "bulk_modulus": self.bulk_modulus,
                "transition_pressure": self.transition_pressure,
                "cavitation_pressure": self.cavitation_pressure,
                "torque_per_volt": _plain(self.torque_per_volt)}


def _plain(v):
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    return float(a) if a.ndim == 0 else a.tolist()


Actuator = IdealActuator | LagActuator | HydraulicActuator


def volts_sent(actuator: Actuator, u_sat: np.ndarray) -> np.ndarray:
    """The voltage the loop sends for logged saturated commands ``u_sat`` (rows of n, N.m).

    The loop converts sat(u) by :func:`command_volts` (a static map), so the volts of every
    logged row follow from the logged ``u_sat`` through the same kernel (Fig. 10).
    """
    u = np.ascontiguousarray(np.atleast_2d(u_sat), dtype=float)
    n = u.shape[1]
    ap = actuator.compile(n)
    out = np.empty_like(u)
    for k in range(u.shape[0]):
        command_volts(ap, u[k], out[k])
    return out.reshape(np.shape(u_sat))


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
    u_volts : the command, V (n), clipped here to +-v_max.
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
        for i in range(n):
            xv = xa[S_XV * n + i]
            vv = xa[S_VV * n + i]
            p1 = max(xa[S_P1 * n + i], pcav)
            p2 = max(xa[S_P2 * n + i], pcav)
            wv = ap[H_WV * n + i]
            vmax = ap[A_VMAX * n + i]
            cmd = _clip(u_volts[i], vmax) / vmax
            dxa[S_XV * n + i] = vv
            dxa[S_VV * n + i] = wv * wv * (cmd - xv) - 2.0 * ap[H_ZETA * n + i] * wv * vv
            a1 = ap[H_A1 * n + i]
            a2 = ap[H_A2 * n + i]
            r = ap[H_LEVER * n + i]
            s = r * (q[i] - ap[H_QMID * n + i])
            sd = r * qd[i]
            v1 = max(ap[H_V1MID * n + i] + a1 * s, ap[H_VD1 * n + i])
            v2 = max(ap[H_V2MID * n + i] - a2 * s, ap[H_VD2 * n + i])
            kx = ap[H_KQ * n + i] * _clip(xv, 1.0)
            if kx >= 0.0:
                q1 = kx * _ssqrt(ps - p1, ptr)
                q2 = -kx * _ssqrt(p2 - pt, ptr)
            else:
                q1 = kx * _ssqrt(p1 - pt, ptr)
                q2 = -kx * _ssqrt(ps - p2, ptr)
            li = ap[H_CI * n + i] * (p1 - p2)
            ce = ap[H_CE * n + i]
            d1 = beta / v1 * (q1 - a1 * sd - li - ce * (p1 - pt))
            d2 = beta / v2 * (q2 + a2 * sd + li - ce * (p2 - pt))
            # cavitation: a chamber at the floor does not fall further (it fills with vapour)
            dxa[S_P1 * n + i] = 0.0 if (xa[S_P1 * n + i] <= pcav and d1 < 0.0) else d1
            dxa[S_P2 * n + i] = 0.0 if (xa[S_P2 * n + i] <= pcav and d2 < 0.0) else d2
            tau[i] = r * (a1 * p1 - a2 * p2)
    else:
        raise ValueError("unknown actuator kind")
