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
    a valve-controlled actuator after Merritt (1967) and Jelali & Kroll (2003), with spool
    stops, port relief valves, an optional valve underlap (null leakage) and an optional
    inner torque loop (:class:`ForceLoop`): the docstring of :class:`HydraulicActuator`
    gives the equations in full and docs/digital.md every parameter with its source or the
    reason for its value.

:func:`actuator_limit` applies the state's hard limits (the spool's stops, the cavitation
floor) after every integration step; :func:`chamber_pressures` reads the pressures for the
log.

Every parameter vector starts with the per-joint blocks ``ktv`` (the controller's assumed
torque per volt, N.m/V) and ``vmax`` (the command limit, V), so that
:func:`command_volts` converts a torque command to the voltage for any model.
"""

from __future__ import annotations

import json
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
    """A matched and symmetric four-way servo valve (one per joint), critically centred by
    default or with a small underlap.

    Spool: x_v'' = w_v^2 (v / v_rated - x_v) - 2 zeta w_v x_v' (x_v in [-1, 1], the
    fraction of full opening, held there by hard stops: :func:`actuator_limit`): the usual
    second-order model of the servo valve's response (Jelali & Kroll 2003, servo-valve
    modelling).  Flow per metering land, the turbulent orifice equation (Merritt 1967,
    control valves): Q = k_q w sqrt(dp), k_q = Q_N / sqrt(dp_N / 2), Q_N the rated flow at
    the rated total valve drop dp_N (two lands in series, no load), w the land's opening:
    w_PA = w_BT = max(u + x_v, 0) and w_AT = w_PB = max(u - x_v, 0) for an underlap u
    (Merritt's underlapped valve; u = 0, the critically centred valve, is the least damped
    case: its flow-pressure coefficient is zero at null).

    Parameters
    ----------
    rated_flow : Q_N, m^3/s (> 0).
    rated_drop : dp_N, Pa (> 0).
    natural_frequency_hz : w_v / (2 pi), Hz (> 0).
    damping : zeta (> 0).
    rated_volts : command at full opening, V (> 0); also the command limit.
    null_leakage : Q_l, m^3/s (>= 0, < 2 Q_N): the valve's total leakage at null with its
        control ports blocked, at the rated drop (a datasheet's "internal leakage"),
        modelled as the underlap u = Q_l / (2 Q_N) (two paths, P-A-T and P-B-T, each
        through two lands of opening u in series); 0 (default): critically centred.
    """

    rated_flow: float = 4.0e-3 / 60.0  # 4 L/min
    rated_drop: float = 70e5  # 70 bar
    natural_frequency_hz: float = 80.0
    damping: float = 0.7
    rated_volts: float = 10.0
    null_leakage: float = 0.0

    def validate(self, key: str) -> None:
        for nm in ("rated_flow", "rated_drop", "natural_frequency_hz", "damping",
                   "rated_volts"):
            _scalar(f"{key}.{nm}", getattr(self, nm))
        nl = _scalar(f"{key}.null_leakage", self.null_leakage, positive=False)
        if not 0.0 <= nl < 2.0 * self.rated_flow:
            raise ValueError(f"{key}.null_leakage must be >= 0 and < 2 rated_flow (m^3/s at "
                             f"the rated drop; it is modelled as an underlap of "
                             f"null_leakage / (2 rated_flow) of the stroke), got {nl}")

    @property
    def flow_coefficient(self) -> float:
        """k_q = Q_N / sqrt(dp_N / 2), m^3/s/sqrt(Pa)."""
        return self.rated_flow / math.sqrt(self.rated_drop / 2.0)

    @property
    def underlap(self) -> float:
        """u = Q_l / (2 Q_N), the fraction of full opening each land is open at null."""
        return self.null_leakage / (2.0 * self.rated_flow)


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
            raise ValueError(f"{key}.phase_margin_deg must be in (0, 90) deg, got "
                             f"{self.phase_margin_deg}")
        return pm

    def validate(self, key: str, n: int) -> np.ndarray | None:
        """The given gains (or None for the rule), checked; errors name ``key``."""
        self.margins(key, n)
        if not isinstance(self.velocity_feedforward, bool | np.bool_):
            raise ValueError(f"{key}.velocity_feedforward must be true or false, got "
                             f"{self.velocity_feedforward!r}")
        res = _scalar(f"{key}.pressure_resolution", self.pressure_resolution, positive=False)
        if res < 0:
            raise ValueError(f"{key}.pressure_resolution must be >= 0 (Pa), got {res}")
        if self.gain is None:
            return None
        g = np.asarray(self.gain, dtype=float)
        if not np.all(np.isfinite(g)):
            raise ValueError(f"{key}.gain (the inner loop's K_f, V/(N.m)) must be finite, got "
                             f"{self.gain}")
        return _pos(f"{key}.gain", self.gain, n)

    def to_dict(self) -> dict:
        return {"gain": _plain(self.gain), "phase_margin_deg": _plain(self.phase_margin_deg),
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


#: compiled parameter vectors of actuators with an inner force loop, by (serialised actuator,
#: n): :meth:`HydraulicActuator.compile` returns a copy
_COMPILED: dict[tuple[str, int], np.ndarray] = {}


@dataclass(frozen=True)
class HydraulicActuator:
    """Valve-controlled hydraulic actuators (Merritt 1967; Jelali & Kroll 2003).

    Per joint, with the spool x_v (ServoValve), the actuator's generalised area a1, a2 and
    lever r (HydraulicJoint; a rotary actuator has a1 = a2 = D, r = 1), s = r (q - q_mid)
    and s' = r q', the lands' openings w_PA = w_BT = max(u + x_v, 0), w_AT = w_PB =
    max(u - x_v, 0) (u the valve's underlap, 0 for a critically centred valve):

        Q1 = k_q (w_PA S(P_s - P1) - w_AT S(P1 - P_t))
        Q2 = k_q (w_PB S(P_s - P2) - w_BT S(P2 - P_t))
        P1' = beta / V1 (Q1 - a1 s' - C_i (P1 - P2) - C_e (P1 - P_t) - K_rv [P1 - P_rv]+)
        P2' = beta / V2 (Q2 + a2 s' + C_i (P1 - P2) - C_e (P2 - P_t) - K_rv [P2 - P_rv]+)
        tau = r (a1 P1 - a2 P2)

    (the valve-controlled actuator of Merritt 1967, "hydraulic power elements", and Jelali
    & Kroll 2003, cylinder and motor models: orifice flow, the continuity equation of each
    chamber with the effective bulk modulus, internal and external leakage; [x]+ =
    max(x, 0)), with x_v clipped to [-1, 1] in the flows and held there by the spool's hard
    stops (:func:`actuator_limit`, after every integration step), V1 = max(V1_mid + a1 s,
    V_dead), V2 = max(V2_mid - a2 s, V_dead) (floored at the dead volume should the joint
    leave its travel) and the sign-aware square root regularised over a transition
    pressure p_tr (a laminar region near zero drop, as in Simscape's orifice blocks, so the
    flow stays differentiable):

        S(dp) = dp / (dp^2 + p_tr^2)^(1/4)   (-> sign(dp) sqrt(|dp|) for |dp| >> p_tr).

    **Relief valves**: each chamber has a port relief valve to the tank, cracking at P_rv
    with a linear override, K_rv = Q_N / ``relief_override`` (it passes the servo valve's
    rated flow ``relief_override`` Pa above P_rv).  **Cavitation**, crudely: the equations
    use max(P, p_cav) for each chamber pressure, a chamber at or below p_cav does not fall
    further (P' = max(P', 0) there) and the state is held at p_cav after each step.

    With ``force_loop`` (:class:`ForceLoop`) the joints' valves are driven by an inner
    torque loop and the controller's command is a torque: v = K_f (tau_cmd - tau_p) + K_v q'
    replaces the assumed map (k_tv = 1, no volt limit at the command; the valve's rated
    volts clip v).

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
    relief_pressure : P_rv, Pa, in (P_t, P_s]: the port relief valves' cracking pressure;
        ``None`` (default): the supply pressure.
    relief_override : Pa (> 0): the pressure rise above P_rv at which a relief valve
        passes the servo valve's rated flow (default 3.5e5 Pa, 5 % of the 70 bar supply).
    torque_per_volt : the controller's assumed k_tv, N.m/V; ``None``: each joint's stall
        torque at full opening with no leakage, r (a1 P_s - a2 P_t), over the rated volts.
        Not with ``force_loop`` (the controller then commands torque).
    force_loop : the inner torque loop (:class:`ForceLoop`), or ``None`` (default: the
        valves take the controller's volts).
    """

    joints: tuple[HydraulicJoint, ...] = field(default_factory=_bench_joints)
    valve: ServoValve | tuple[ServoValve, ...] = field(default_factory=ServoValve)
    supply_pressure: float = 70e5
    tank_pressure: float = 0.0
    bulk_modulus: float = 7.0e8
    transition_pressure: float = 1.0e5
    cavitation_pressure: float = -0.95e5
    relief_pressure: float | None = None
    relief_override: float = 3.5e5
    torque_per_volt: float | Sequence[float] | None = None
    force_loop: ForceLoop | None = None
    kind: int = field(default=ACT_HYDRAULIC, init=False, repr=False)

    def _valves(self, n: int) -> tuple[ServoValve, ...]:
        vs = self.valve if isinstance(self.valve, tuple) else (self.valve,) * n
        if len(vs) != n:
            raise ValueError(f"plant.actuator.valve must be one valve or {n}, got {len(vs)}")
        for i, v in enumerate(vs):
            v.validate(f"plant.actuator.valve[{i}]" if isinstance(self.valve, tuple)
                       else "plant.actuator.valve")
        return vs

    def _base(self, n: int) -> dict:
        """Every entry of :data:`HYD_PARAMS` but the force loop's (validated)."""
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
        if self.relief_pressure is None:
            prv = ps
        else:
            prv = _scalar("plant.actuator.relief_pressure", self.relief_pressure,
                          positive=False)
            if not (prv > 0 and pt < prv <= ps):
                raise ValueError(f"plant.actuator.relief_pressure must be > 0, above "
                                 f"tank_pressure ({pt:g} Pa) and at most supply_pressure "
                                 f"({ps:g} Pa), got {prv:g} Pa")
        override = _scalar("plant.actuator.relief_override", self.relief_override)
        rows = [j.arrays(f"plant.actuator.joints[{i}]") for i, j in enumerate(self.joints)]
        vals = {k: np.array([r[k] for r in rows]) for k in rows[0]}
        valves = self._valves(n)
        vals["kq"] = np.array([v.flow_coefficient for v in valves])
        vals["wv"] = np.array([2 * math.pi * v.natural_frequency_hz for v in valves])
        vals["zeta"] = np.array([v.damping for v in valves])
        vals["vr"] = np.array([v.rated_volts for v in valves])
        vals["vmax"] = vals["vr"].copy()
        vals["lap"] = np.array([v.underlap for v in valves])
        vals["krv"] = np.array([v.rated_flow for v in valves]) / override
        if self.torque_per_volt is None:
            vals["ktv"] = vals["lever"] * (vals["a1"] * ps - vals["a2"] * pt) / vals["vr"]
        else:
            vals["ktv"] = _pos("plant.actuator.torque_per_volt", self.torque_per_volt, n)
        vals.update(ps=ps, pt=pt, beta=beta, ptr=ptr, pcav=pcav, prv=prv)
        return vals

    def compile(self, n: int) -> np.ndarray:
        if self.force_loop is None:
            return self._compile(n)
        # the inner loop's rule (a linearisation and a root search, about 0.5 s) runs once per
        # actuator and n: a run compiles its actuator several times (build, checks, records)
        key = (json.dumps(self.to_dict(), sort_keys=True, default=repr), n)
        hit = _COMPILED.get(key)
        if hit is None:
            if len(_COMPILED) >= 64:
                _COMPILED.clear()
            hit = _COMPILED[key] = self._compile(n)
        return hit.copy()

    def _compile(self, n: int) -> np.ndarray:
        vals = self._base(n)
        vals.update(fl=0.0, pres=0.0, kf=np.zeros(n), kffp=np.zeros(n), kffn=np.zeros(n))
        if self.force_loop is not None:
            if self.torque_per_volt is not None:
                raise ValueError("plant.actuator.torque_per_volt has no meaning with "
                                 "plant.actuator.force_loop: the controller commands torque "
                                 "(N.m) and the inner loop drives the valves; remove "
                                 "torque_per_volt")
            des = self.force_loop_design(n)
            vals.update(fl=1.0, pres=float(self.force_loop.pressure_resolution),
                        kf=des.gain, kffp=des.feedforward[0], kffn=des.feedforward[1],
                        ktv=np.ones(n), vmax=np.full(n, np.inf))
        return HYD_PARAMS.pack(n, vals)

    def state_size(self, n: int) -> int:
        return HYD_STATE.size(n)

    def null_pressures(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The chamber pressures at the actuator's null: zero torque, a1 P1 = a2 P2, and the
        valve's two metering flows in the ratio of the areas (a1 : a2) for a slow extension,
        i.e. P_t + alpha^2 (P_s - P1) = P2 with alpha = a2 / a1:

            P1 = alpha (alpha^2 P_s + P_t) / (1 + alpha^3),   P2 = P1 / alpha

        ((P_s + P_t) / 2 in both chambers of a rotary actuator, alpha = 1; 0.297 P_s and
        0.396 P_s in the bench's 20/10 mm cylinder, alpha = 0.75, P_t = 0)."""
        v = self._base(n)
        a = v["a2"] / v["a1"]
        p1 = a * (a * a * v["ps"] + v["pt"]) / (1.0 + a ** 3)
        return p1, p1 / a

    def initial_state(self, n: int) -> np.ndarray:
        """Spool centred and at rest, the chambers at :meth:`null_pressures`: zero torque at
        t = 0.  (With an underlapped valve this is not a rest state of a single-rod
        cylinder: the open lands drive both chambers towards (P_s + P_t) / 2.)"""
        p1, p2 = self.null_pressures(n)
        return HYD_STATE.pack(n, {"xv": np.zeros(n), "vv": np.zeros(n), "p1": p1, "p2": p2})

    def force_loop_design(self, n: int) -> ForceLoopDesign:
        """The inner loop's gains by the documented rule and its margins and bandwidth.

        The rule (docs/digital.md, "The inner force loop"): linearise each blocked actuator
        at mid-travel and at its null (:meth:`null_pressures`, spool centred): states
        (x_v, x_v', P1, P2), input the valve command v, output tau = r (a1 P1 - a2 P2); the
        open loop L1(s) = C (sI - A)^-1 B is the valve's second-order response times the
        chambers' compliance (an integrator, made a lag by the leakage).  Find the frequency
        w_c where its phase is -180 deg + ``phase_margin_deg`` and take K_f = 1 / |L1(jw_c)|
        (so w_c is the gain crossover).  A critically centred valve has two flow gains at
        null (opening towards P1 or towards P2): K_f is the smaller of the two sides'
        (both then have at least the phase margin).  The feedforward K_v = v_r K_h / g_x
        cancels the compressibility flow of the motion: K_h = beta r^2 (a1^2 / V1 + a2^2 /
        V2) the hydraulic stiffness, g_x the torque rate per unit opening on that side,
        with the land's full-opening flow gain (one land, also for an underlapped valve).
        """
        v = self._base(n)
        fl = self.force_loop if self.force_loop is not None else ForceLoop()
        given = fl.validate("plant.actuator.force_loop", n)
        pms = fl.margins("plant.actuator.force_loop", n)
        out = {k: np.zeros(n) for k in ("gain", "crossover", "pm", "gm", "bw", "t0")}
        ff = np.zeros((2, n))
        stable = np.zeros(n, dtype=bool)
        poles = np.zeros((n, 4), dtype=complex)
        p10, p20 = self.null_pressures(n)
        for i in range(n):
            sides = (1.0, -1.0) if v["lap"][i] == 0.0 else (1.0,)
            lin = {sd: _linear(v, i, p10[i], p20[i], sd) for sd in sides}
            if given is None:
                kf = min(_rule_gain(*lin[sd], pms[i]) for sd in sides)
            else:
                kf = float(given[i])
            # margins and bandwidth on the side with the smallest phase margin
            res = [_loop_figures(*lin[sd], kf) for sd in sides]
            r = min(res, key=lambda x: x["pm"])
            out["gain"][i] = kf
            out["crossover"][i] = r["wc"]
            out["pm"][i] = r["pm"]
            out["gm"][i] = r["gm"]
            out["bw"][i] = min(x["bw"] for x in res)  # the slower side's: at least this
            out["t0"][i] = r["t0"]
            stable[i] = all(x["stable"] for x in res)
            poles[i] = r["poles"]
            if fl.velocity_feedforward:
                for k, sd in enumerate((1.0, -1.0)):
                    a1, a2, rr = v["a1"][i], v["a2"][i], v["lever"][i]
                    v1, v2 = v["v1mid"][i], v["v2mid"][i]
                    kh = v["beta"] * rr * rr * (a1 * a1 / v1 + a2 * a2 / v2)
                    dq1, dq2 = _flow_gains(v, i, p10[i], p20[i], sd, lap=0.0)
                    gx = v["beta"] * rr * (a1 * dq1 / v1 - a2 * dq2 / v2)
                    ff[k, i] = v["vr"][i] * kh / gx
        lev, a1, a2, ps, pt = v["lever"], v["a1"], v["a2"], v["ps"], v["pt"]
        stall = np.array([lev * (a1 * ps - a2 * pt), -lev * (a2 * ps - a1 * pt)])
        return ForceLoopDesign(gain=out["gain"], feedforward=ff, crossover=out["crossover"],
                               phase_margin_deg=out["pm"], gain_margin=out["gm"],
                               bandwidth=out["bw"], static_gain=out["t0"], stable=stable,
                               poles=poles, stall_torque=stall,
                               torque_resolution=lev * (a1 + a2) * fl.pressure_resolution / 2)

    def blocked_torque_error(self, tau_cmd) -> np.ndarray:
        """The stated steady-state error |tau - tau_cmd| of a blocked actuator under the
        inner force loop, N.m (tau_cmd of shape (..., n)).

        Blocked, the valve must feed the leakage; its opening is the loop's error times
        K_f / v_r.  The leakage is at most Q = C_i dP + C_e (P_s - P_t), dP = |tau| / (r a1)
        + (1 - a2 / a1) (P_s - p_cav) the largest pressure difference across the piston at
        the torque tau (|tau| / D on a rotary actuator), and the metering land's drop at
        least dp = (P_s - P_t) (1 - |tau| / tau_stall) / 2 (exact for a rotary actuator),
        so that

            e(tau_cmd) = v_r Q / (K_f k_q S(dp)) + r (a1 + a2) delta / 2

        with tau_stall on the command's side (:class:`ForceLoopDesign`), S the regularised
        square root and the transducers' resolution delta last.  (Taken at |tau| =
        |tau_cmd|; infinite at and beyond the stall torque.)  Its range: every torque below
        the stall torque on a rotary actuator; on a single-rod cylinder up to half its
        stall torque, beyond which the return land's drop (the low chamber's pressure above
        the tank's, which the chambers' common mode sets) can be the smaller one (measured:
        0.255 N.m at -30 N.m retracting on the bench's cylinder, against 0.226 stated).
        """
        if self.force_loop is None:
            raise ValueError("plant.actuator.force_loop is not set: there is no inner loop")
        n = len(self.joints)
        v = self._base(n)
        des = self.force_loop_design(n)
        t = np.abs(np.asarray(tau_cmd, dtype=float))
        stall = np.where(np.asarray(tau_cmd) >= 0, des.stall_torque[0], -des.stall_torque[1])
        dpl = v["ps"] - v["pt"]
        dp = v["ci"] * (t / (v["lever"] * v["a1"]) + (1 - v["a2"] / v["a1"])
                        * (v["ps"] - v["pcav"])) + v["ce"] * dpl
        land = dpl * (1.0 - np.clip(t / stall, 0.0, 1.0)) / 2.0
        with np.errstate(divide="ignore"):
            e = v["vr"] * dp / (des.gain * v["kq"] * (land / (land * land + v["ptr"] ** 2)
                                                       ** 0.25))
        return np.where(land > 0, e, np.inf) + des.torque_resolution

    def to_dict(self) -> dict:
        valve = ([v.__dict__ for v in self.valve] if isinstance(self.valve, tuple)
                 else dict(self.valve.__dict__))
        d = {"type": "hydraulic", "joints": [j.to_dict() for j in self.joints],
             "valve": valve, "supply_pressure": self.supply_pressure,
             "tank_pressure": self.tank_pressure, "bulk_modulus": self.bulk_modulus,
             "transition_pressure": self.transition_pressure,
             "cavitation_pressure": self.cavitation_pressure,
             "relief_pressure": self.relief_pressure,
             "relief_override": self.relief_override,
             "torque_per_volt": _plain(self.torque_per_volt)}
        if self.force_loop is not None:
            d["force_loop"] = self.force_loop.to_dict()
        return d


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


def _linear(v: dict, i: int, p1: float, p2: float, side: float):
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
    """C (jw I - A)^-1 B at the frequencies w (rad/s)."""
    eye = np.eye(A.shape[0])
    return np.array([C @ np.linalg.solve(1j * x * eye - A, B) for x in np.atleast_1d(w)])


def _phase_crossing(A, B, C, target_deg: float) -> float:
    """The first frequency at which the open loop's (unwrapped) phase reaches target."""
    from scipy.optimize import brentq

    w = np.logspace(-2, 6, 1601)
    ph = np.degrees(np.unwrap(np.angle(_response(A, B, C, w))))
    k = np.nonzero(ph <= target_deg)[0]
    if k.size == 0 or k[0] == 0:
        raise ValueError(f"the inner loop's phase never reaches {target_deg:g} deg")
    lo, hi = w[k[0] - 1], w[k[0]]
    ref = ph[k[0] - 1]

    def f(x):
        p = np.degrees(np.angle(_response(A, B, C, x)[0]))
        return (p - ref + 180.0) % 360.0 - 180.0 + ref - target_deg

    return brentq(f, lo, hi, xtol=1e-12 * hi)


def _rule_gain(A, B, C, pm_deg: float) -> float:
    wc = _phase_crossing(A, B, C, -180.0 + pm_deg)
    return 1.0 / abs(_response(A, B, C, wc)[0])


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
    gm = 1.0 / mag(w180)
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


def _plain(v):
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    return float(a) if a.ndim == 0 else a.tolist()


Actuator = IdealActuator | LagActuator | HydraulicActuator


def volts_sent(actuator: Actuator, u_sat: np.ndarray) -> np.ndarray:
    """The voltage the loop sends for logged saturated commands ``u_sat`` (rows of n, N.m).

    The loop converts sat(u) by :func:`command_volts` (a static map), so the volts of every
    logged row follow from the logged ``u_sat`` through the same kernel (the run also logs
    them: signal ``volts``).  Not for an inner force loop, whose valve command depends on
    the state (a ValueError: read the logged ``volts``).
    """
    if getattr(actuator, "force_loop", None) is not None:
        raise ValueError("the valve command of plant.actuator.force_loop depends on the "
                         "actuator's state, not on u_sat alone: read the run's logged "
                         "signal 'volts'")
    u = np.ascontiguousarray(np.atleast_2d(u_sat), dtype=float)
    n = u.shape[1]
    ap = actuator.compile(n)
    out = np.empty_like(u)
    for k in range(u.shape[0]):
        command_volts(ap, u[k], out[k])
    return out.reshape(np.shape(u_sat))


def valve_limit_fraction(t: np.ndarray, volts: np.ndarray, rated_volts, t0: float = 0.0
                         ) -> np.ndarray:
    """Per joint, the fraction of the logged rows with ``t >= t0`` at which the valve
    command ``volts`` (the run's logged signal, rows of n) is at its limit: ``|v| >=
    rated_volts`` (a scalar or one per joint), to a relative 1e-9.  NaN for a joint when no
    row is at or after ``t0``.

    The rows are the run's log (every ``sim.log_every`` plant steps): with the valve-only
    bench's 1 ms zero-order hold and a log at every sample that is every command the valve
    received; an inner force loop changes the command between the rows too.
    """
    t = np.asarray(t, dtype=float)
    v = np.atleast_2d(np.asarray(volts, dtype=float))
    n = v.shape[1]
    sel = t >= t0
    if not sel.any():
        return np.full(n, np.nan)
    lim = np.broadcast_to(np.asarray(rated_volts, dtype=float), (n,))
    return (np.abs(v[sel]) >= lim * (1.0 - 1e-9)).mean(axis=0)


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
