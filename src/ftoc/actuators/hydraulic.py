"""The valve-controlled hydraulic actuator (Merritt 1967; Jelali & Kroll 2003).

:class:`ServoValve` (one per joint, or one for all), :class:`HydraulicJoint` (a rotary vane
actuator or a cylinder on a lever) and :class:`HydraulicActuator`, whose docstring gives the
equations in full (docs/digital.md every parameter with its source or the reason for its
value); its optional inner torque loop is :mod:`ftoc.actuators.force_loop`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ftoc.actuators.common import fail, plain, positive, scalar
from ftoc.actuators.force_loop import (
    ForceLoop,
    ForceLoopDesign,
    _flow_gains,
    _linear,
    _loop_figures,
    _rule_gain,
)
from ftoc.actuators.kernels import ACT_HYDRAULIC, HYD_PARAMS, HYD_STATE
from ftoc.actuators.simple import read_gains
from ftoc.schema import Table, field_names

__all__ = ["HydraulicActuator", "HydraulicJoint", "ServoValve"]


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

    @classmethod
    def from_dict(cls, t: Table) -> ServoValve:
        """``[plant.actuator.valve]`` (or one table of an array of them)."""
        t.only(field_names(cls))
        return cls(**{k: t.number(k) for k in t})

    def validate(self, key: str) -> None:
        for nm in ("rated_flow", "rated_drop", "natural_frequency_hz", "damping",
                   "rated_volts"):
            scalar(f"{key}.{nm}", getattr(self, nm))
        nl = scalar(f"{key}.null_leakage", self.null_leakage, positive=False)
        if not 0.0 <= nl < 2.0 * self.rated_flow:
            raise fail(f"{key}.null_leakage", f"must be >= 0 and < 2 rated_flow (m^3/s at "
                                              f"the rated drop; it is modelled as an underlap "
                                              f"of null_leakage / (2 rated_flow) of the "
                                              f"stroke), got {nl}")

    @property
    def flow_coefficient(self) -> float:
        """k_q = Q_N / sqrt(dp_N / 2), m^3/s/sqrt(Pa)."""
        return self.rated_flow / math.sqrt(self.rated_drop / 2.0)

    @property
    def underlap(self) -> float:
        """u = Q_l / (2 Q_N), the fraction of full opening each land is open at null."""
        return self.null_leakage / (2.0 * self.rated_flow)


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

    @classmethod
    def from_dict(cls, t: Table) -> HydraulicJoint:
        """One table of ``[[plant.actuator.joints]]``."""
        t.only(field_names(cls))
        return cls(**{k: (t.string(k, options=("rotary", "cylinder")) if k == "type"
                          else t.number(k)) for k in t})

    def arrays(self, key: str) -> dict[str, float]:
        """This joint's entries of :data:`HYD_PARAMS` (without the valve, k_tv, v_max)."""
        if self.type not in ("rotary", "cylinder"):
            raise fail(f"{key}.type", f"must be 'rotary' or 'cylinder', got {self.type!r}")
        vd = scalar(f"{key}.dead_volume", self.dead_volume)
        ci = scalar(f"{key}.leak_internal", self.leak_internal, positive=False)
        ce = scalar(f"{key}.leak_external", self.leak_external, positive=False)
        for name, value in (("leak_internal", ci), ("leak_external", ce)):
            if value < 0:
                raise fail(f"{key}.{name}", f"must be >= 0, got {value}")
        qmid = scalar(f"{key}.q_mid", self.q_mid, positive=False)
        if self.type == "rotary":
            d = scalar(f"{key}.displacement", self.displacement)
            rng = scalar(f"{key}.angle_range", self.angle_range)
            a1 = a2 = d
            lever = 1.0
            half1 = half2 = d * rng / 2
        else:
            a1 = scalar(f"{key}.area_a", self.area_a)
            a2 = scalar(f"{key}.area_b", self.area_b)
            if a2 >= a1:
                raise fail(f"{key}.area_b", f"(rod side) must be < area_a, got {a2} >= {a1}")
            stroke = scalar(f"{key}.stroke", self.stroke)
            lever = scalar(f"{key}.lever", self.lever)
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

    @classmethod
    def from_dict(cls, t: Table) -> HydraulicActuator:
        """``[plant.actuator]`` of ``type = "hydraulic"`` (its keys checked by the caller)."""
        kw: dict[str, Any] = read_gains(t, cls)
        for key in ("supply_pressure", "tank_pressure", "bulk_modulus", "transition_pressure",
                    "cavitation_pressure", "relief_pressure", "relief_override"):
            if t.get(key) is not None:  # relief_pressure None: the supply pressure
                kw[key] = t.number(key)
        if "force_loop" in t:
            kw["force_loop"] = ForceLoop.from_dict(t.table("force_loop"))
        if "valve" in t:  # one table for every joint, or an array of tables (one per joint)
            kw["valve"] = (tuple(ServoValve.from_dict(v) for v in t.tables("valve"))
                           if isinstance(t["valve"], list | tuple)
                           else ServoValve.from_dict(t.table("valve")))
        if "joints" in t:
            kw["joints"] = tuple(HydraulicJoint.from_dict(j) for j in t.tables("joints"))
        return cls(**kw)

    def _valves(self, n: int) -> tuple[ServoValve, ...]:
        vs = self.valve if isinstance(self.valve, tuple) else (self.valve,) * n
        if len(vs) != n:
            raise fail("plant.actuator.valve", f"must be one valve or {n}, got {len(vs)}")
        for i, v in enumerate(vs):
            v.validate(f"plant.actuator.valve[{i}]" if isinstance(self.valve, tuple)
                       else "plant.actuator.valve")
        return vs

    def _base(self, n: int) -> dict:
        """Every entry of :data:`HYD_PARAMS` but the force loop's (validated)."""
        if len(self.joints) != n:
            raise fail("plant.actuator.joints", f"must have {n} entries, got "
                                               f"{len(self.joints)}")
        beta = scalar("plant.actuator.bulk_modulus", self.bulk_modulus)
        ps = scalar("plant.actuator.supply_pressure", self.supply_pressure)
        pt = scalar("plant.actuator.tank_pressure", self.tank_pressure, positive=False)
        if not 0 <= pt < ps:
            raise fail("plant.actuator.tank_pressure", f"must be >= 0 and < supply_pressure, "
                                                       f"got {pt}")
        ptr = scalar("plant.actuator.transition_pressure", self.transition_pressure)
        pcav = scalar("plant.actuator.cavitation_pressure", self.cavitation_pressure,
                       positive=False)
        if not -1.01325e5 <= pcav < pt:
            raise fail("plant.actuator.cavitation_pressure", f"must be >= -1.01325e5 Pa "
                                                             f"(vacuum, gauge) and < "
                                                             f"tank_pressure, got {pcav}")
        if self.relief_pressure is None:
            prv = ps
        else:
            prv = scalar("plant.actuator.relief_pressure", self.relief_pressure,
                          positive=False)
            if not (prv > 0 and pt < prv <= ps):
                raise fail("plant.actuator.relief_pressure",
                           f"must be > 0, above tank_pressure ({pt:g} Pa) and at most "
                           f"supply_pressure ({ps:g} Pa), got {prv:g} Pa")
        override = scalar("plant.actuator.relief_override", self.relief_override)
        rows = [j.arrays(f"plant.actuator.joints[{i}]") for i, j in enumerate(self.joints)]
        vals: dict[str, Any] = {k: np.array([r[k] for r in rows]) for k in rows[0]}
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
            vals["ktv"] = positive("plant.actuator.torque_per_volt", self.torque_per_volt, n)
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
                raise fail("plant.actuator.torque_per_volt",
                           "has no meaning with plant.actuator.force_loop: the controller "
                           "commands torque (N.m) and the inner loop drives the valves; "
                           "remove torque_per_volt")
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
                gains = [_rule_gain(*lin[sd], pms[i]) for sd in sides]
                kf = min(gains)
                if not all(math.isfinite(g) for g in gains):
                    raise fail("plant.actuator.force_loop.phase_margin_deg",
                               f"of joint {i + 1} ({pms[i]:g} deg) cannot be met: the inner "
                               f"loop's phase never reaches {pms[i] - 180.0:g} deg; give "
                               f"plant.actuator.force_loop.gain instead")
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
            raise fail("plant.actuator.force_loop", "is not set: there is no inner loop")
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
             "torque_per_volt": plain(self.torque_per_volt)}
        if self.force_loop is not None:
            d["force_loop"] = self.force_loop.to_dict()
        return d
