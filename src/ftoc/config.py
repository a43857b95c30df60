"""What one run needs: the scenario (model, plant, reference, bounds, controller) and the
integration settings, as immutable, serialisable configuration objects (as in Drake).

Engines (:mod:`ftoc.engines`) take a :class:`Scenario`; :func:`ftoc.simulate` runs one.
"""

from __future__ import annotations

import decimal
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np

from ftoc._files import available_memory
from ftoc.controllers import Controller
from ftoc.errors import ScenarioError
from ftoc.funnel import Funnel
from ftoc.implementable import Limits
from ftoc.plant import Plant, same_joints
from ftoc.record import STOP_ON
from ftoc.reference import Reference
from ftoc.robots.base import RobotModel
from ftoc.schema import Table, field_names, read_fields

#: absolute tolerance of "a multiple of dt", in units of dt (at most 1e-9 dt)
MULTIPLE_TOL = 1e-9
#: the most steps (and the largest ``sim.log_every``) a run may have: the compiled loop
#: counts in int64 (beyond it numba types the count as uint64 and compiles another loop, or
#: refuses it with "Int value is too large", naming no key)
MAX_STEPS = 2 ** 63 - 1


def multiple_of_dt(name: str, value: float, dt: float) -> int:
    """The number ``k >= 1`` of steps ``dt`` in ``value``, which must be ``k dt`` exactly.

    Both numbers are read as the decimals they print as (``repr``), so ``30.0 / 1e-4`` is
    exactly 300000 steps while ``100.00005 / 1e-4`` is refused rather than rounded; the
    tolerance is absolute, ``|value - k dt| <= MULTIPLE_TOL dt``, at any ``k``.

    Raises
    ------
    ScenarioError
        Naming ``name`` when ``value`` is not a positive multiple of ``dt``.
    """
    try:
        with decimal.localcontext() as ctx:
            ctx.prec = 60
            r = decimal.Decimal(repr(float(value))) / decimal.Decimal(repr(float(dt)))
            k = int(r.to_integral_value(rounding=decimal.ROUND_HALF_EVEN))
            off = abs(r - k)
    except (decimal.InvalidOperation, ValueError, OverflowError, ZeroDivisionError):
        k, off, r = 0, decimal.Decimal(1), decimal.Decimal("nan")
    if k < 1 or off > decimal.Decimal(repr(MULTIPLE_TOL)):
        raise ScenarioError(f"{name} = {value} must be a positive multiple of the step "
                            f"dt = {dt} (it is {float(r):.12g} steps; durations and periods "
                            f"are never rounded)", key=name)
    return k


def _size(nbytes: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if nbytes < 1024 or unit == "PiB":
            return f"{nbytes:.3g} {unit}"
        nbytes /= 1024
    return f"{nbytes:.3g} PiB"  # pragma: no cover


#: the number of logged signals (``len(ftoc.record.SIGNALS)``, checked by :mod:`ftoc.loop`):
#: 20 signals and the 6 envelopes
LOG_SIGNALS = 26

#: the integrators of the native engine (``sim.integrator``); ``"auto"`` picks one of the
#: others by :func:`resolve_integrator`'s rule (docs/integrators.md, "auto")
INTEGRATORS = ("rk4", "dopri5", "rodas4", "auto")


class Timebase(NamedTuple):
    """The run's clock, made once from the settings (:meth:`SimConfig.timebase`): every
    engine and kernel reads its steps and periods here, and none converts between seconds
    and steps on its own.

    A NamedTuple of scalars, so that compiled kernels take it as one argument.

    Attributes
    ----------
    dt : the step in s.
    nsteps : steps of the run (its duration is ``nsteps * dt``).
    sub : steps per controller sample; 0 for continuous timing (no samples).
    ts : the sample period ``sub * dt`` in s (0.0 for continuous timing), the one product
        every kernel and the observer's discretisation use.
    """

    dt: float
    nsteps: int
    sub: int
    ts: float

    @classmethod
    def of(cls, dt: float, nsteps: int, sub: int) -> Timebase:
        """The timebase of ``nsteps`` steps of ``dt`` with ``sub`` steps per sample."""
        return cls(float(dt), int(nsteps), int(sub), sub * dt if sub > 0 else 0.0)

    @property
    def sample_period(self) -> float | None:
        """The controller's period in s, or None for continuous timing."""
        return self.ts if self.sub > 0 else None

    @property
    def controller_steps(self) -> int:
        """Steps per controller evaluation of a stepping controller (the MuJoCo engine's):
        ``sub``, or every step for continuous timing."""
        return max(self.sub, 1)

    @property
    def controller_period(self) -> float:
        """``controller_steps * dt`` in s (``ts`` for sampled timing)."""
        return self.controller_steps * self.dt

    def first_step(self, t: float) -> int:
        """The first step k with k dt >= t (a window's start)."""
        return int(math.ceil(t / self.dt - 1e-9))

    def last_step(self, t: float) -> int:
        """The last step k with k dt <= t (a window's end)."""
        return int(math.floor(t / self.dt + 1e-9))


#: the default start-up (s) after which the saturation fraction ``saturation_after_startup``
#: is counted (``sim.startup``; docs/metrics.md)
STARTUP_DEFAULT = 0.5


@dataclass(frozen=True)
class SimConfig:
    """Integration and logging settings.

    Parameters
    ----------
    duration : simulated time in s (a multiple of ``dt``).
    dt : RK4 step in s (> 0).
    timing : ``"continuous"`` or ``"sampled"`` (zero-order hold at ``sample_period``).
    sample_period : controller period in s for sampled timing (a multiple of ``dt``).
    log_every : keep every ``log_every``-th step in the logged signals (the log's interval is
        ``log_every * dt`` whatever the integrator).
    rms_window : (start, end) of the RMS window in s; ``end = None`` means the end of the run.
    integrator : ``"rk4"`` (fixed step ``dt``, the reference), ``"dopri5"`` (Dormand-Prince
        5(4), error-controlled), ``"rodas4"`` (Hairer-Wanner's L-stable Rosenbrock method of
        order 4, error-controlled) or ``"auto"`` (the fastest of them for the run at
        ``rtol``/``atol``, by the measured rule of :func:`resolve_integrator`; the metrics
        name the one that ran); see docs/integrators.md.
    rtol, atol : relative and absolute tolerances of the error-controlled integrators
        (0 < tol <= 1).
    max_step : largest step of the error-controlled integrators in s (> 0; ``None``: no
        limit but the breakpoints).
    min_step : the step floor of the error-controlled integrators in s (>= 0; ``None``:
        ``dt``).  Where the error control asks for a shorter step (at the zero crossings of
        the |x|^beta terms of the finite-time laws, where the right-hand side is not
        Lipschitz), the step is taken at the floor and counted (``floored_steps``).
    metrics_window : (start, end) in s of the implementability metrics (docs/metrics.md);
        ``None`` (the default): the RMS window; ``end = None``: the end of the run.
    startup : the start-up in s (>= 0): ``saturation_after_startup`` counts the part of the
        metrics window from ``startup`` on.  ``None`` (the default):
        :data:`STARTUP_DEFAULT`, or the metrics window's start for a window that ends
        before it.
    delay : computation delay of the sampled controller, in sample periods (>= 0; default
        0): the command computed at the sample t_k = k Ts reaches the plant at
        t_k + delay Ts, the plant keeping the previous command until then (zero before the
        first one arrives).  An integer, or any number whose delay * Ts is a whole number
        of steps dt (0.3 at Ts = 10 dt is 3 steps); sampled timing and ``rk4`` only.  The
        controller (law and observer) does not know about it (docs/digital.md).
    stop_on : ``"end"`` (the default: the run ends at ``duration``) or ``"violation"``: it
        ends at its first step with a joint error outside its bounds, where its
        inside/outside verdict is decided; its metrics are then ``truncated`` (averages over
        the run NaN, maxima those of the completed part: docs/studies.md, "stop_on").
    """

    duration: float = 30.0
    dt: float = 1e-4
    timing: str = field(default="continuous", metadata={"options": ("continuous", "sampled")})
    sample_period: float | None = None
    log_every: int = 10
    rms_window: tuple[float, float | None] = (0.1, None)
    integrator: str = field(default="rk4", metadata={"options": INTEGRATORS})
    rtol: float = 1e-6
    atol: float = 1e-8
    max_step: float | None = None
    min_step: float | None = None
    delay: float = 0
    metrics_window: tuple[float, float | None] | None = None
    startup: float | None = None
    stop_on: str = field(default="end", metadata={"options": STOP_ON})

    def metrics_window_s(self) -> tuple[float, float]:
        """The metrics window (start, end) in s, ``None`` entries resolved (unvalidated)."""
        t0, t1 = self.rms_window if self.metrics_window is None else self.metrics_window
        return float(t0), float(self.duration if t1 is None else t1)

    def startup_s(self) -> float:
        """The start-up in s, the default resolved (unvalidated)."""
        if self.startup is not None:
            return float(self.startup)
        t0, t1 = self.metrics_window_s()
        return STARTUP_DEFAULT if STARTUP_DEFAULT < t1 else t0

    def retimed(self, timing: str | None = None, sample_period: float | None = None, *,
                names: tuple[str, str] = ("sim.timing", "sim.sample_period")) -> SimConfig:
        """These settings with the timing and the sample period changed by the rule
        :meth:`validate` checks: a sample period given alone means sampled timing;
        continuous timing has no sample period (the one here is dropped); sampled timing
        keeps this one when none is given.  Nothing given: unchanged.

        ``names`` are the two settings as the caller's user spells them (the command
        line's ``--timing``, ``--sample-period``), for the message.

        Raises
        ------
        ScenarioError
            With key ``sim.sample_period``: a period with continuous timing, or sampled
            timing without one.
        """
        tname, pname = names
        if timing is None and sample_period is not None:
            timing = "sampled"
        if timing == "continuous":
            if sample_period is not None:
                raise ScenarioError(f"{pname} is only used with {tname} sampled",
                                    key="sim.sample_period")
            return replace(self, timing="continuous", sample_period=None)
        if timing == "sampled":
            period = sample_period if sample_period is not None else self.sample_period
            if period is None:
                raise ScenarioError(f"{tname} sampled needs {pname} (the scenario has none)",
                                    key="sim.sample_period")
            return replace(self, timing="sampled", sample_period=period)
        return self if timing is None else replace(self, timing=timing)

    def timebase(self) -> Timebase:
        """The run's :class:`Timebase` (validated: the one place the timing's rule, a sample
        period exactly for ``timing = 'sampled'``, becomes steps)."""
        nsteps, sub = self.validate()
        return Timebase.of(self.dt, nsteps, sub)

    def delay_steps(self) -> int:
        """The computation delay in steps dt (validated; 0 without a delay)."""
        return self._delay(self.validate()[1])

    def _delay(self, sub: int) -> int:
        v = self.delay
        if (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
                or v < 0):
            raise ScenarioError(f"sim.delay must be a number of samples >= 0, got {v!r}",
                                key="sim.delay")
        if v == 0:
            return 0
        if sub == 0:
            raise ScenarioError(f"sim.delay = {v} needs sim.timing = 'sampled' (a "
                                f"continuous controller has no samples to delay)",
                                key="sim.delay")
        if self.integrator not in ("rk4", "auto"):  # ("auto" is rk4 in sampled timing)
            raise ScenarioError(f"sim.delay = {v} needs sim.integrator = 'rk4', got "
                                f"{self.integrator!r}", key="sim.delay")
        with decimal.localcontext() as ctx:
            ctx.prec = 60
            r = decimal.Decimal(repr(float(v))) * sub
            k = int(r.to_integral_value(rounding=decimal.ROUND_HALF_EVEN))
            off = abs(r - k)
        if k < 1 or off > decimal.Decimal(repr(MULTIPLE_TOL)):
            raise ScenarioError(f"sim.delay = {v} samples is {float(r):.12g} steps of "
                                f"dt = {self.dt}: it must be a whole number of steps (an "
                                f"integer number of samples always is)", key="sim.delay")
        return k

    def validate(self) -> tuple[int, int]:
        """Check the settings; return ``(nsteps, sub)``."""
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ScenarioError(f"sim.dt must be finite and > 0, got {self.dt}", key="sim.dt")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ScenarioError(f"sim.duration must be finite and > 0, got {self.duration}",
                                key="sim.duration")
        nsteps = multiple_of_dt("sim.duration", self.duration, self.dt)
        if nsteps > MAX_STEPS:
            raise ScenarioError(f"sim.duration = {self.duration} is {nsteps:.3e} steps of "
                                f"dt = {self.dt}: more than the {MAX_STEPS:.3e} the loop can "
                                f"count", key="sim.duration")
        if self.timing not in ("continuous", "sampled"):
            raise ScenarioError(f"sim.timing must be 'continuous' or 'sampled', "
                                f"got {self.timing!r}", key="sim.timing")
        sub = 0
        if self.timing == "sampled":
            if self.sample_period is None:
                raise ScenarioError("sim.sample_period is required with timing = 'sampled'",
                                    key="sim.sample_period")
            if not (math.isfinite(self.sample_period) and self.sample_period > 0):
                raise ScenarioError(f"sim.sample_period must be > 0, got {self.sample_period}",
                                    key="sim.sample_period")
            sub = multiple_of_dt("sim.sample_period", self.sample_period, self.dt)
        elif self.sample_period is not None:
            raise ScenarioError("sim.sample_period is only used with timing = 'sampled'",
                                key="sim.sample_period")
        le = self.log_every
        if (isinstance(le, bool) or not isinstance(le, int | float) or not math.isfinite(le)
                or int(le) != le or not 1 <= le <= MAX_STEPS):
            raise ScenarioError(f"sim.log_every must be an integer >= 1 and <= {MAX_STEPS}, "
                                f"got {self.log_every}", key="sim.log_every")
        t0, t1 = self.rms_window
        t1 = self.duration if t1 is None else t1
        if not (0 <= t0 < t1 <= self.duration + 1e-12):
            raise ScenarioError(f"sim.rms_window must satisfy 0 <= start < end <= duration, "
                                f"got {self.rms_window}", key="sim.rms_window")
        self._validate_metrics_window()
        self.validate_integrator()
        if self.stop_on not in STOP_ON:
            raise ScenarioError(f"sim.stop_on must be {' or '.join(map(repr, STOP_ON))}, got "
                                f"{self.stop_on!r}", key="sim.stop_on")
        self._delay(sub)
        return nsteps, sub

    def _validate_metrics_window(self) -> None:
        """``sim.metrics_window`` and ``sim.startup`` lie inside the run."""
        w = self.metrics_window
        if w is not None:
            if not (isinstance(w, tuple | list) and len(w) == 2):
                raise ScenarioError(f"sim.metrics_window must be [start, end] in s, got {w!r}",
                                    key="sim.metrics_window")
            for x in w:
                if x is not None and (isinstance(x, bool) or not isinstance(x, int | float)
                                      or not math.isfinite(x)):
                    raise ScenarioError(f"sim.metrics_window must hold finite times in s, "
                                        f"got {list(w)}", key="sim.metrics_window")
            t0, t1 = self.metrics_window_s()
            if not (0 <= t0 < t1 <= self.duration + 1e-12):
                raise ScenarioError(f"sim.metrics_window = {list(w)} is not inside the run: it "
                                    f"must satisfy 0 <= start < end <= sim.duration = "
                                    f"{self.duration}", key="sim.metrics_window")
        ts = self.startup
        if ts is not None:
            if (isinstance(ts, bool) or not isinstance(ts, int | float)
                    or not math.isfinite(ts) or ts < 0):
                raise ScenarioError(f"sim.startup must be a finite time >= 0 in s, got {ts!r}",
                                    key="sim.startup")
            t0, t1 = self.metrics_window_s()
            if not ts < t1:
                raise ScenarioError(f"sim.startup = {ts} s leaves nothing of the metrics window "
                                    f"({t0:g} to {t1:g} s) after the start-up: it must be "
                                    f"less than {t1:g} s", key="sim.startup")

    def validate_integrator(self) -> None:
        """Check ``integrator``, ``rtol``, ``atol`` and ``max_step``."""
        if self.integrator not in INTEGRATORS:
            raise ScenarioError(f"sim.integrator must be one of {INTEGRATORS}, "
                                f"got {self.integrator!r}", key="sim.integrator")
        for key in ("rtol", "atol"):
            v = getattr(self, key)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0 < v <= 1):
                raise ScenarioError(f"sim.{key} must satisfy 0 < {key} <= 1, got {v!r}",
                                    key=f"sim.{key}")
        if self.max_step is not None and not (math.isfinite(self.max_step)
                                              and self.max_step > 0):
            raise ScenarioError(f"sim.max_step must be finite and > 0, got {self.max_step}",
                                key="sim.max_step")
        if self.min_step is not None and not (math.isfinite(self.min_step)
                                              and self.min_step >= 0):
            raise ScenarioError(f"sim.min_step must be finite and >= 0, got {self.min_step}",
                                key="sim.min_step")
        if (self.min_step is not None and self.max_step is not None
                and self.min_step > self.max_step):
            raise ScenarioError(f"sim.min_step = {self.min_step} must not exceed "
                                f"sim.max_step = {self.max_step}", key="sim.min_step")
        for key in ("max_step", "min_step"):
            if self.integrator == "rk4" and getattr(self, key) is not None:
                raise ScenarioError(f"sim.{key} is only used by the error-controlled "
                                    "integrators (sim.integrator = 'dopri5' or 'rodas4'); "
                                    "rk4 steps by sim.dt", key=f"sim.{key}")

    def log_bytes(self, n: int) -> int:
        """Estimated bytes of the logged signals of a run of ``n`` joints.

        ``(steps // log_every + 1) x (1 + 26 n) x 8``: the time column and the 26 signals of
        :data:`ftoc.record.SIGNALS` (the envelopes included), ``n`` columns each, as float64.
        """
        nsteps, _ = self.validate()
        rows = nsteps // int(self.log_every) + 1
        return rows * (1 + LOG_SIGNALS * int(n)) * 8

    def check_memory(self, n: int, available: int | None = None) -> int:
        """Refuse a run whose logged signals cannot fit in memory; return the estimate.

        The run needs the log once (the result's signals are views of it) plus a margin of
        25 % for the copies made while saving; that must fit in ``available`` bytes
        (default: :func:`available_memory`).

        Raises
        ------
        ScenarioError
            Naming ``sim.log_every`` (and the smallest value that fits) when it does not fit.
        """
        need = self.log_bytes(n)
        avail = available_memory() if available is None else available
        if avail is None or need * 1.25 <= avail:
            return need
        nsteps, _ = self.validate()
        per_row = (1 + LOG_SIGNALS * int(n)) * 8 * 1.25
        rows_ok = max(int(avail / per_row) - 1, 1)
        hint = (f"raise sim.log_every (now {self.log_every}) to at least "
                f"{-(-nsteps // rows_ok)}" if rows_ok > 1 else "shorten sim.duration")
        raise ScenarioError(
            f"sim.log_every: the logged signals of this run need {_size(need)} "
            f"({nsteps // int(self.log_every) + 1} rows x {1 + LOG_SIGNALS * int(n)} columns "
            f"x 8 bytes) "
            f"and {_size(avail)} of memory is available; {hint}, or shorten sim.duration",
            key="sim.log_every")

    @classmethod
    def from_dict(cls, d: Mapping | Table) -> SimConfig:
        """The ``[sim]`` table (every key optional; ``rms_window``: ``[start]`` or
        ``[start, end]``, ``end`` may be ``"end"``), validated (:meth:`validate`)."""
        t = Table(d, "sim").only(field_names(cls))
        kw = read_fields(t, cls, skip=("rms_window", "metrics_window"))
        if "rms_window" in t:
            kw["rms_window"] = _rms_window(t["rms_window"], "sim.rms_window")
        if t.get("metrics_window") is not None:
            kw["metrics_window"] = _rms_window(t["metrics_window"], "sim.metrics_window")
        sim = cls(**kw)
        sim.validate()
        return sim

    def to_dict(self) -> dict:
        return {"duration": self.duration, "dt": self.dt, "timing": self.timing,
                "sample_period": self.sample_period, "log_every": self.log_every,
                "rms_window": list(self.rms_window), "integrator": self.integrator,
                "rtol": self.rtol, "atol": self.atol, "max_step": self.max_step,
                "min_step": self.min_step, "delay": self.delay,
                "metrics_window": (None if self.metrics_window is None
                                   else list(self.metrics_window)),
                "startup": self.startup, **({} if self.stop_on == "end" else
                                            {"stop_on": self.stop_on})}


def _rms_window(value: Any, key: str) -> tuple[float, float | None]:
    from ftoc.schema import number

    if not isinstance(value, list | tuple) or len(value) not in (1, 2):
        raise ScenarioError(f"{key} must be [start] or [start, end] in s (end may be \"end\"), "
                            f"got {value!r}", key=key)
    start = number(value[0], f"{key}[0]")
    if len(value) == 1 or value[1] is None or value[1] == "end":
        return start, None
    return start, number(value[1], f"{key}[1]")


@dataclass(frozen=True)
class Scenario:
    """Everything a run needs: nominal model, plant, reference, bounds, controller, settings.

    ``q0`` and ``qd0`` are in rad and rad/s.  Use :func:`dataclasses.replace` (or
    :meth:`with_`) to vary one part.
    """

    robot: RobotModel
    plant: Plant
    reference: Reference
    funnel: Funnel
    controller: Controller
    q0: tuple[float, ...]
    qd0: tuple[float, ...] | None = None
    sim: SimConfig = field(default_factory=SimConfig)
    name: str = "scenario"
    implementable: Limits = field(default_factory=Limits)

    def describe(self) -> str:
        """A one-line summary: controller, timing, step, duration, plant options."""
        pl = self.plant
        parts = [f"{self.controller.name}", f"{self.sim.timing}"
                 + (f" Ts={self.sim.sample_period:g}s" if self.sim.timing == "sampled" else ""),
                 f"dt={self.sim.dt:g}s", f"T={self.sim.duration:g}s",
                 f"noise={pl.noise.power:g}({pl.noise.unit})" if pl.noise.power else "noise off",
                 f"true robot={pl.robot.to_dict()}"]
        return ", ".join(parts)

    def with_(self, **changes) -> Scenario:
        """A copy with some fields replaced."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return {"name": self.name, "robot": self.robot.to_dict(), "plant": self.plant.to_dict(),
                "reference": self.reference.to_dict(), "funnel": self.funnel.to_dict(),
                "controller": self.controller.to_dict(),
                "initial": {"q0": list(map(float, self.q0)),
                            "qd0": list(map(float, self.qd0)) if self.qd0 is not None
                            else [0.0] * len(self.q0)},
                "sim": self.sim.to_dict(), "implementable": self.implementable.to_dict()}


def check_digital(sc: Scenario) -> None:
    """The digital controller's keys (``plant.encoder``, a non-default
    ``controller.observer.discretisation`` or ``rate``) need the sampled timing and the
    ``rk4`` loop; ``sim.delay`` is checked by :meth:`SimConfig.validate`.

    Raises
    ------
    ScenarioError
        Naming the key otherwise.
    """
    sub = sc.sim.validate()[1]
    obs = getattr(sc.controller, "observer", None) if sc.controller.has_observer else None
    used = []
    if sc.plant.encoder is not None:
        used.append("plant.encoder")
    if obs is not None and not obs.is_default_step:
        used.append(f"controller.observer.discretisation = {obs.discretisation!r} / "
                    f"rate = {obs.rate}")
    if not used:
        return
    if sub == 0:
        raise ScenarioError(f"{used[0]} needs sim.timing = 'sampled' (the encoders and the "
                            f"observer's discretisation belong to a digital controller; "
                            f"continuous timing measures q + noise and integrates the "
                            f"observer with the plant)", key=used[0].split(" ")[0])
    if sc.sim.integrator not in ("rk4", "auto"):
        raise ScenarioError(f"{used[0]} needs sim.integrator = 'rk4', got "
                            f"{sc.sim.integrator!r}", key=used[0].split(" ")[0])


class Checked(NamedTuple):
    """What :func:`validate_scenario` counted: the run's steps of ``dt`` (its ``timebase``;
    :class:`ftoc.loop.Prepared` reads ``nsteps``, ``dt`` and ``sub`` from it)."""

    timebase: Timebase  # the run's steps and sample period
    delay_steps: int  # the computation delay
    hold_steps: int  # steps per noise sample (nsteps + 1 without noise)


def validate_scenario(sc: Scenario) -> Checked:
    """Check a whole scenario before any computation: the one check of every run.

    :func:`ftoc.scenario.check_scenario` (the command line, before anything runs) and
    :func:`ftoc.loop.prepare` (every engine, before compiling) both call it, so a scenario
    is refused the same way, with the same message, wherever it comes from.  It checks:

    * the true and nominal robots and the reference have the same joints;
    * the settings (:meth:`SimConfig.validate`) and the digital controller's keys
      (:func:`check_digital`);
    * every part's own ranges (``Plant.validate``, ``Funnel.validate``, the law's
      ``validate``), without compiling any of them;
    * the initial state: finite, of the robot's size, its error strictly inside the bounds
      at t = 0, and what the law itself needs of it (``check_initial``);
    * the noise's hold (a multiple of ``sim.dt``) and what the error-controlled integrators
      cannot do (tabulated references or bounds, ``controller.alpha_dot = 'backward'``).

    Returns
    -------
    Checked
        The step counts the compiled form needs.

    Raises
    ------
    ScenarioError
        Naming the key at fault (``initial.q0``, ``plant.noise.hold``, ...).
    """
    n = sc.robot.n
    same_joints(n, sc.plant.robot.n)
    if sc.reference.n != n:
        raise ScenarioError(f"reference has {sc.reference.n} joints and robot {n}",
                            key="reference")
    tb = sc.sim.timebase()
    nsteps = tb.nsteps
    delay_steps = sc.sim._delay(tb.sub)
    check_digital(sc)
    sc.plant.validate()
    sc.funnel.validate(n)
    sc.controller.validate(n)
    q0 = np.asarray(sc.q0, dtype=float)
    qd0 = np.zeros(n) if sc.qd0 is None else np.asarray(sc.qd0, dtype=float)
    for key, a in (("initial.q0", q0), ("initial.qd0", qd0)):
        if a.shape != (n,):
            raise ScenarioError(f"{key} must have {n} entries, got {a.size}", key=key)
        if not np.all(np.isfinite(a)):
            raise ScenarioError(f"{key} must be finite, got {a.tolist()}", key=key)
    noise = sc.plant.noise
    hold_steps = (multiple_of_dt("plant.noise.hold", noise.hold, sc.sim.dt)
                  if noise.power > 0 else nsteps + 1)
    sim = sc.sim
    if sim.integrator not in ("rk4", "auto"):  # what the error-controlled ones cannot do
        if sc.reference.kind != 0 or sc.funnel.kind != 0:
            raise ScenarioError(f"sim.integrator = {sim.integrator!r} needs analytic "
                                "references and bounds (a tabulated reference or funnel is "
                                "defined on the rk4 half-step grid only); use "
                                "sim.integrator = 'rk4'", key="sim.integrator")
        if getattr(sc.controller, "alpha_dot", "analytic") == "backward":
            raise ScenarioError(f"controller.alpha_dot = 'backward' differences alpha1 over "
                                f"the rk4 step; it cannot be combined with sim.integrator = "
                                f"{sim.integrator!r}", key="controller.alpha_dot")
    # the initial true error strictly inside the bounds at t = 0
    r0 = np.asarray(sc.reference.evaluate(0.0))[0]  # (4, n): xd and its derivatives
    b0 = np.asarray(sc.funnel.bounds(0.0, n))[0]  # (6, n): el, el', el'', eu, eu', eu''
    e0 = q0 - r0[0]
    for i in range(n):
        if not (b0[0, i] < e0[i] < b0[3, i]):
            raise ScenarioError(
                f"initial.q0: the initial error of joint {i + 1} is {e0[i]:.6g} rad, "
                f"outside its bounds ({b0[0, i]:.6g}, {b0[3, i]:.6g}) at t = 0",
                key="initial.q0")
    # what the law itself needs of the initial state (PPC: its second performance function)
    sc.controller.check_initial(q0, qd0, r0, b0)
    return Checked(timebase=tb, delay_steps=delay_steps, hold_steps=hold_steps)


#: ``sim.integrator = "auto"`` in continuous timing: per controller, the tightest ``sim.rtol``
#: from which on Rodas4 at that tolerance was measured faster than RK4 at ``sim.dt`` and at
#: the stated accuracy (its RMS within 10 rtol of a fine RK4's, or no further off than RK4 at
#: ``dt``: docs/integrators.md, "auto"); a tighter ``rtol`` runs RK4
AUTO_RODAS4_RTOL = {"BC": 1e-6, "PPC": 1e-5, "FBCST": 1e-4, "Proposed": 1e-3}


def resolve_integrator(sc: Scenario) -> str:
    """The integrator a run of ``sc`` uses: ``sim.integrator``, or for ``"auto"`` the rule
    measured in docs/integrators.md ("auto").

    ``"auto"`` is ``"rk4"`` (at ``sim.dt``) wherever only RK4 runs (sampled timing,
    ``plant.engine = "mujoco"``, tabulated references or bounds, ``controller.alpha_dot =
    "backward"``) or RK4 was measured the fastest; it is ``"rodas4"`` at the run's
    ``sim.rtol`` and ``sim.atol`` (the stated accuracy) in continuous timing for a
    controller whose ``rtol`` is at least its entry of :data:`AUTO_RODAS4_RTOL`.
    """
    sim = sc.sim
    if sim.integrator != "auto":
        return sim.integrator
    if (sim.timing != "continuous" or sc.plant.engine != "ftoc" or sc.reference.kind != 0
            or sc.funnel.kind != 0
            or getattr(sc.controller, "alpha_dot", "analytic") == "backward"):
        return "rk4"
    floor = AUTO_RODAS4_RTOL.get(sc.controller.name)
    # (a relative margin: an rtol written as 1e-4 meets the listed 1e-4)
    return "rodas4" if floor is not None and sim.rtol >= floor * (1 - 1e-9) else "rk4"
