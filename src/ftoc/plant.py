"""The true robot and what the controller does not know (eq. 1 and Section IV).

    M(q) q'' + C(q, q') q' + G(q) + s_f J(q)^T f(t) + tau_fric(q') = tau,            (1)
    tau = kappa(t) A(v, x_a, q, q'),   v = clip(sat(u) / k_tv, +-v_max),
    tau_fric = b q' + c tanh(q' / psi),

with ``M, C, G, J`` of the *true* robot (which may differ from the controller's nominal
model), ``f(t)`` a piecewise-constant Cartesian force at the end effector, ``s_f = +1`` the
paper's convention (+J^T f on the left-hand side of eq. 1; ``-1`` for a force applied *to*
the robot), ``kappa`` the actuators' remaining efficiency after the fault onset (1 before),
and ``sat`` the input saturation of eq. (35).  ``A`` is the actuator (``Plant.actuator``,
:mod:`ftoc.actuators`) with its own state x_a, driven by the voltage v the controller sends
through its assumed linear map ``k_tv``: the default :class:`~ftoc.actuators.IdealActuator`
(k_tv = 1, no volt limit) gives A = sat(u) exactly, i.e. tau = kappa sat(u).  Only the
measured position carries noise.

The lumped disturbance of eq. (2), seen from the controller's nominal model and the input it
believes reaches the joints (``sat(u)``: the controller knows its limits, not the fault), is

    Delta = sat(u) - M0 q'' - C0 q' - G0,   x3 = -M0^-1 Delta   (eq. 15).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ftoc._jit import kernel, kernel_inline
from ftoc.actuators import (
    A_VMAX,
    ACT_IDEAL,
    Actuator,
    IdealActuator,
    actuator_derivative,
    actuator_from_dict,
    command_volts,
)
from ftoc.checks import vector
from ftoc.errors import ScenarioError
from ftoc.layout import Layout
from ftoc.robots import robot_from_dict
from ftoc.robots.base import RobotModel
from ftoc.robots.model import cholesky_solve, robot_all, robot_dynamics
from ftoc.schema import Table, field_names, read_fields
from ftoc.sensors import Encoder


def _plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


@dataclass(frozen=True)
class Friction:
    """tau_fric = b q' + c tanh(q' / psi), per joint (Section IV: b = c = 5, psi = 50)."""

    b: float | Sequence[float] = 0.0
    c: float | Sequence[float] = 0.0
    psi: float | Sequence[float] = 1.0

    def arrays(self, n: int):
        """``(b, c, psi)`` for ``n`` joints, checked (errors name ``plant.friction.*``)."""
        return (vector("plant.friction.b", self.b, n, nonneg=True),
                vector("plant.friction.c", self.c, n, nonneg=True),
                vector("plant.friction.psi", self.psi, n, positive=True))

    def validate(self, n: int) -> None:
        """Check the values for ``n`` joints."""
        self.arrays(n)

    @classmethod
    def from_dict(cls, d: Mapping | Table) -> Friction:
        """The ``[plant.friction]`` table (the inverse of :meth:`to_dict`)."""
        t = Table(d, "plant.friction").only(field_names(cls))
        return cls(**read_fields(t, cls))

    def to_dict(self) -> dict:
        return {"b": _plain(self.b), "c": _plain(self.c), "psi": _plain(self.psi)}


@dataclass(frozen=True)
class ForceProfile:
    """Piecewise-constant end-effector force: ``values[k]`` (N, base frame) from ``times[k]``.

    Zero before ``times[0]``.  ``sign = +1`` puts ``+J^T f`` on the left of eq. (1) (the
    paper's convention: f = [0, 0, 100] N then loads the arm like a weight); ``sign = -1``
    applies f to the robot.  A switch takes effect at the first integration step starting at
    or after its time (exact when the time is a multiple of the step).
    """

    times: Sequence[float] = ()
    values: Sequence[Sequence[float]] = ()
    sign: float = 1.0

    def arrays(self):
        """``(times, values)`` for the compiled lookup, checked (errors name
        ``plant.force.*``)."""
        t = np.asarray(self.times, dtype=float).reshape(-1)
        v = np.asarray(self.values, dtype=float).reshape(-1, 3) if len(t) else np.zeros((0, 3))
        if v.shape[0] != t.shape[0]:
            raise ScenarioError(f"plant.force.values must have one 3-vector per time: "
                                f"{len(t)} times, {v.shape[0]} values", key="plant.force.values")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ScenarioError("plant.force.times and plant.force.values must be finite",
                                key="plant.force.times")
        if np.any(np.diff(t) <= 0):
            raise ScenarioError("plant.force.times must be strictly increasing",
                                key="plant.force.times")
        if self.sign not in (1.0, -1.0, 1, -1):
            raise ScenarioError(f"plant.force.sign must be +1 or -1, got {self.sign}",
                                key="plant.force.sign")
        if t.shape[0] == 0:  # the compiled lookup wants one row
            t, v = np.array([np.inf]), np.zeros((1, 3))
        return t, np.ascontiguousarray(v)

    def validate(self) -> None:
        """Check the profile."""
        self.arrays()

    @classmethod
    def from_dict(cls, d: Mapping | Table) -> ForceProfile:
        """The ``[plant.force]`` table: ``times`` (s), one ``[fx, fy, fz]`` (N) per time in
        ``values``, and ``sign`` (the inverse of :meth:`to_dict`)."""
        p = "plant.force"
        t = Table(d, p).only(field_names(cls))
        times = t.vector("times", [])
        values = t.array("values", [])
        if not isinstance(values, list) or any(not isinstance(v, list) or len(v) != 3
                                               for v in values):
            t.fail(f"{p}.values must be a list of [fx, fy, fz] vectors (N), got "
                   f"{t.get('values')!r}", "values")
        if len(values) != len(times):
            t.fail(f"{p}.values must have one [fx, fy, fz] per entry of {p}.times: "
                   f"{len(times)} times, {len(values)} values", "values")
        return cls(times=times, values=values, sign=t.number("sign", 1.0))

    @classmethod
    def step(cls, value: Sequence[float], start: float, sign: float = 1.0) -> ForceProfile:
        return cls(times=(float(start),), values=(tuple(float(x) for x in value),), sign=sign)

    def to_dict(self) -> dict:
        return {"times": _plain(list(self.times)),
                "values": [list(map(float, v)) for v in self.values], "sign": self.sign}


@dataclass(frozen=True)
class ActuatorFault:
    """Loss of efficiency: the joints receive ``factor * sat(u)`` from time ``onset`` on."""

    factor: float | Sequence[float] = 1.0
    onset: float = 0.0

    def arrays(self, n: int):
        """The efficiency per joint, checked (errors name ``plant.fault.*``)."""
        k = vector("plant.fault.factor", self.factor, n, positive=True)
        if np.any(k > 1.0):
            raise ScenarioError(f"plant.fault.factor must be in (0, 1], got {self.factor}",
                                key="plant.fault.factor")
        if not (math.isfinite(self.onset) and self.onset >= 0):
            raise ScenarioError(f"plant.fault.onset must be finite and >= 0, got "
                                f"{self.onset}", key="plant.fault.onset")
        return k

    def validate(self, n: int) -> None:
        """Check the values for ``n`` joints."""
        self.arrays(n)

    @classmethod
    def from_dict(cls, d: Mapping | Table) -> ActuatorFault:
        """The ``[plant.fault]`` table (the inverse of :meth:`to_dict`)."""
        t = Table(d, "plant.fault").only(field_names(cls))
        return cls(**read_fields(t, cls))

    def to_dict(self) -> dict:
        return {"factor": _plain(self.factor), "onset": self.onset}


@dataclass(frozen=True)
class MeasurementNoise:
    """Band-limited white noise on the measured joint positions (Simulink semantics).

    Each joint gets independent Gaussian samples of variance ``power / hold``, each held for
    ``hold`` seconds.  ``unit`` says whether the samples are in rad or deg (the paper does not
    say; see ``docs/reproduction.md``).  ``power = 0`` turns the noise off.
    """

    power: float = 0.0
    hold: float = 0.1
    seed: int = 0
    unit: str = field(default="rad", metadata={"options": ("rad", "deg")})

    def validate(self) -> None:
        """Check the values (errors name ``plant.noise.*``)."""
        if not (math.isfinite(self.power) and self.power >= 0):
            raise ScenarioError(f"plant.noise.power must be finite and >= 0, got {self.power}",
                                key="plant.noise.power")
        if not (math.isfinite(self.hold) and self.hold > 0):
            raise ScenarioError(f"plant.noise.hold must be finite and > 0, got {self.hold}",
                                key="plant.noise.hold")
        if self.unit not in ("rad", "deg"):
            raise ScenarioError(f"plant.noise.unit must be 'rad' or 'deg', got {self.unit!r}",
                                key="plant.noise.unit")
        if (isinstance(self.seed, bool) or not isinstance(self.seed, int | float | np.integer)
                or not math.isfinite(self.seed) or int(self.seed) != self.seed):
            raise ScenarioError(f"plant.noise.seed must be an integer, got {self.seed!r}",
                                key="plant.noise.seed")

    @classmethod
    def from_dict(cls, d: Mapping | Table) -> MeasurementNoise:
        """The ``[plant.noise]`` table (the inverse of :meth:`to_dict`)."""
        t = Table(d, "plant.noise").only(field_names(cls))
        return cls(**read_fields(t, cls))

    @property
    def sigma_rad(self) -> float:
        """Standard deviation of each held sample, in rad."""
        s = math.sqrt(self.power / self.hold)
        return s * math.pi / 180.0 if self.unit == "deg" else s

    def table(self, n: int, duration: float) -> np.ndarray:
        """Samples (rad) for a run of ``duration`` s: shape (floor(duration / hold) + 1, n)."""
        self.validate()
        count = int(math.floor(duration / self.hold + 1e-9)) + 1
        rng = np.random.default_rng(_seed_entropy(int(self.seed)))
        return rng.standard_normal((count, n)) * self.sigma_rad

    def to_dict(self) -> dict:
        return {"power": self.power, "hold": self.hold, "seed": int(self.seed),
                "unit": self.unit}


def _seed_entropy(seed: int) -> int:
    """A non-negative entropy for numpy from any integer seed (negative seeds are valid).

    Non-negative seeds are used as they are (so existing runs are unchanged); a negative seed
    is taken modulo 2**128.
    """
    return seed if seed >= 0 else seed % (1 << 128)


#: what can integrate the true robot (``Plant.engine``)
ENGINES = ("ftoc", "mujoco")


#: the packed plant parameter vector: friction b, c, psi; efficiency kappa; saturation umax
#: (per joint); fault onset and force sign
PLANT_PARAMS = Layout(per_joint=("b", "c", "psi", "kappa", "umax"), scalars=("onset", "sign"))
FB, FC, FPSI, KAPPA, UMAX = PLANT_PARAMS.blocks()
ONSET, FSIGN = PLANT_PARAMS.scalar_index()
_NB = PLANT_PARAMS.nblocks


@dataclass(frozen=True)
class Plant:
    """The true robot and its disturbances.

    Parameters
    ----------
    robot : the true robot model (it may differ from the controller's nominal model).
    friction, force, fault, noise : see the classes above; defaults switch each off.
    saturation : per-joint limit on |u| in N.m (> 0; ``inf`` for none). Eq. (35).
    engine : what integrates the true robot: ``"ftoc"`` (the compiled loop's closed-form
        model) or ``"mujoco"`` (MuJoCo, :mod:`ftoc.engines.mujoco`; an Arm3 only).
    actuator : between the saturated command and the joint torque (:mod:`ftoc.actuators`):
        ``IdealActuator()`` (default: tau = sat(u)), ``LagActuator`` or
        ``HydraulicActuator``; its state joins the integrated state.  The MuJoCo engine
        takes the default only.
    encoder : joint encoders quantising the measured position (:class:`ftoc.sensors.Encoder`,
        sampled timing only); ``None`` (default): the measurement is q + noise.
    """

    robot: RobotModel
    friction: Friction = field(default_factory=Friction)
    force: ForceProfile = field(default_factory=ForceProfile)
    fault: ActuatorFault = field(default_factory=ActuatorFault)
    saturation: float | Sequence[float] = math.inf
    noise: MeasurementNoise = field(default_factory=MeasurementNoise)
    engine: str = field(default="ftoc", metadata={"options": ENGINES})
    actuator: Actuator = field(default_factory=IdealActuator)
    encoder: Encoder | None = None

    @classmethod
    def from_dict(cls, d: Mapping | Table, nominal: RobotModel) -> Plant:
        """The ``[plant]`` table of a scenario whose nominal robot is ``nominal`` (the
        inverse of :meth:`to_dict`).  Without ``[plant.robot]`` the true robot is the nominal
        one; with it, the nominal robot's table with the keys it gives
        (:func:`ftoc.robots.robot_from_dict`).  Types and shapes are checked here, the
        values' ranges by :meth:`validate`."""
        t = Table(d, "plant").only(field_names(cls))
        kw: dict[str, Any] = read_fields(t, cls, skip=("robot", "friction", "force", "fault",
                                                       "noise", "actuator", "encoder"))
        kw["robot"] = (robot_from_dict(t["robot"], "plant.robot", base=nominal.to_dict())
                       if "robot" in t else nominal)
        for name, part in (("friction", Friction), ("force", ForceProfile),
                           ("fault", ActuatorFault), ("noise", MeasurementNoise)):
            if name in t:
                kw[name] = part.from_dict(t.table(name))
        if "actuator" in t:
            kw["actuator"] = actuator_from_dict(t.table("actuator"))
        if "encoder" in t:
            kw["encoder"] = Encoder.from_dict(t.table("encoder"))
        plant = cls(**kw)
        same_joints(nominal.n, plant.robot.n)
        return plant

    def validate(self) -> None:
        """Check every part for the true robot's joints (errors name ``plant.*``), without
        compiling them (but the actuator, whose checks are its ``compile``)."""
        if self.engine not in ENGINES:
            raise ScenarioError(f"plant.engine must be one of {ENGINES}, got {self.engine!r}",
                                key="plant.engine")
        n = self.robot.n
        self.compile_actuator()
        self.friction.validate(n)
        self.fault.validate(n)
        vector("plant.saturation", self.saturation, n, positive=True, allow_inf=True)
        self.force.validate()
        self.noise.validate()
        if self.encoder is not None:
            self.encoder.validate(n)

    def compile(self):
        """Return ``(fparams, force_times, force_values)`` for the compiled loop."""
        self.validate()
        n = self.robot.n
        b, c, psi = self.friction.arrays(n)
        kappa = self.fault.arrays(n)
        umax = vector("plant.saturation", self.saturation, n, positive=True, allow_inf=True)
        ft, fv = self.force.arrays()
        fp = PLANT_PARAMS.pack(n, {"b": b, "c": c, "psi": psi, "kappa": kappa, "umax": umax,
                                   "onset": self.fault.onset, "sign": float(self.force.sign)})
        return fp, ft, fv

    def compile_actuator(self) -> np.ndarray:
        """The actuator's packed parameters (validated; errors name ``plant.actuator.*``).

        The MuJoCo engine applies sat(u) itself: it takes only the pass-through ideal
        actuator (no volt limit), and refuses any other with a named error.
        """
        act = self.actuator
        if not isinstance(act, Actuator):
            raise ScenarioError(f"plant.actuator must be an IdealActuator, LagActuator or "
                                f"HydraulicActuator, got {type(act).__name__}",
                                key="plant.actuator")
        n = self.robot.n
        ap = act.compile(n)  # its errors name their full key (ftoc.actuators.common)
        if self.engine == "mujoco" and (act.kind != ACT_IDEAL
                                        or np.any(np.isfinite(ap[A_VMAX * n:(A_VMAX + 1) * n]))):
            name = act.to_dict()["type"]
            raise ScenarioError(f"plant.actuator.type = {name!r} (with its own dynamics or "
                                f"volt limit) cannot run with plant.engine = 'mujoco', which "
                                f"applies sat(u) directly; use plant.engine = 'ftoc' or the "
                                f"default ideal actuator", key="plant.actuator.type")
        return ap

    def to_dict(self) -> dict:
        """The plant as a scenario table; ``actuator`` only when it is not the default
        (so that the files and results of runs without one are as they were)."""
        d = {"robot": self.robot.to_dict(), "friction": self.friction.to_dict(),
             "force": self.force.to_dict(), "fault": self.fault.to_dict(),
             "saturation": _plain(self.saturation), "noise": self.noise.to_dict(),
             "engine": self.engine}
        if self.actuator != IdealActuator():
            d["actuator"] = self.actuator.to_dict()
        if self.encoder is not None:  # (none: the key is absent, as in files)
            d["encoder"] = self.encoder.to_dict()
        return d


def same_joints(nominal: int, true: int) -> None:
    """Refuse a true robot (``plant.robot``) whose joints are not the nominal robot's."""
    if true != nominal:
        raise ScenarioError(f"plant.robot: the nominal robot has {nominal} joints, the "
                            f"plant's true robot {true} (robot and plant.robot must have the "
                            f"same joints)", key="plant.robot")


# --- compiled kernels ----------------------------------------------------------------------
@kernel
def force_at(ft, fv, t, f):  # pragma: no cover - compiled
    """Write the piecewise-constant force at time t into f (zero before ft[0])."""
    f[0] = 0.0
    f[1] = 0.0
    f[2] = 0.0
    for k in range(ft.shape[0]):
        if ft[k] <= t:
            f[0] = fv[k, 0]
            f[1] = fv[k, 1]
            f[2] = fv[k, 2]
        else:
            break


@kernel
def saturate(pfp, u, usat):  # pragma: no cover - compiled
    """usat = sat(u) of eq. (35), per joint. Returns the number of joints at their limit."""
    n = u.shape[0]
    hit = 0
    for i in range(n):
        lim = pfp[UMAX * n + i]
        if u[i] > lim:
            usat[i] = lim
            hit += 1
        elif u[i] < -lim:
            usat[i] = -lim
            hit += 1
        else:
            usat[i] = u[i]
    return hit


@kernel_inline
def plant_accel(rk, rip, rfp, pfp, t, f, q, qd, usat, tau, M, C, G, p, J, L, rhs, qdd):
    # pragma: no cover - compiled
    """True joint acceleration of eq. (1) for the actuator torque ``usat`` (before the fault;
    the saturated command itself with the ideal actuator).

    ``t`` is the start of the integration step: the fault onset is read there, like the force.

    Writes the applied torque (after the efficiency fault) into ``tau`` and q'' into ``qdd``;
    leaves the true M, C, G (and J when a force acts) in their buffers.  Returns False if M is
    not positive definite.
    """
    n = q.shape[0]
    loaded = f[0] != 0.0 or f[1] != 0.0 or f[2] != 0.0
    if loaded:
        robot_all(rk, rip, rfp, q, qd, M, C, G, p, J)
    else:
        robot_dynamics(rk, rip, rfp, q, qd, M, C, G)
    onset = pfp[_NB * n + ONSET]
    sgn = pfp[_NB * n + FSIGN]
    for i in range(n):
        kap = pfp[KAPPA * n + i] if t >= onset else 1.0
        tau[i] = kap * usat[i]
        fr = pfp[FB * n + i] * qd[i] + pfp[FC * n + i] * math.tanh(qd[i] / pfp[FPSI * n + i])
        s = tau[i] - G[i] - fr
        for j in range(n):
            s -= C[i, j] * qd[j]
        if loaded:
            s -= sgn * (J[0, i] * f[0] + J[1, i] * f[1] + J[2, i] * f[2])
        rhs[i] = s
    return cholesky_solve(M, rhs, L, qdd)


@kernel_inline
def plant_derivative(rk, rip, rfp, pfp, ak, ap, t, f, q, qd, usat, volts, xa, dxa, tau_a, tau,
                     M, C, G, p, J, L, rhs, qdd):  # pragma: no cover - compiled
    """The plant's derivative with its actuator: q'' of eq. (1) and the actuator state's.

    The saturated command ``usat`` (N.m) becomes the voltage ``volts`` = clip(usat / k_tv,
    +-v_max) through the controller's assumed linear map (:func:`command_volts`); the
    actuator (kind ``ak``, parameters ``ap``) at its state ``xa`` writes its state
    derivative into ``dxa`` and its torque into ``tau_a``; :func:`plant_accel` then applies
    ``tau_a`` (after the efficiency fault) to the robot.  With the default ideal actuator
    (k_tv = 1, v_max = inf) tau_a = usat to the bit.  Returns False if M is not positive
    definite.
    """
    command_volts(ap, usat, volts)
    actuator_derivative(ak, ap, xa, volts, q, qd, dxa, tau_a)
    return plant_accel(rk, rip, rfp, pfp, t, f, q, qd, tau_a, tau, M, C, G, p, J, L, rhs, qdd)
