"""What one run needs: the scenario (model, plant, reference, bounds, controller) and the
integration settings, as immutable, serialisable configuration objects (as in Drake).

Engines (:mod:`ftoc.engines`) take a :class:`Scenario`; :func:`ftoc.simulate` runs one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from ftoc.controllers import Controller
from ftoc.funnel import Funnel
from ftoc.plant import Plant
from ftoc.reference import Reference
from ftoc.robots.base import RobotModel


def multiple_of_dt(name: str, value: float, dt: float) -> int:
    r = value / dt
    k = round(r)
    if k < 1 or abs(r - k) > 1e-6 * max(1.0, r):
        raise ValueError(f"{name} = {value} must be a positive multiple of the step dt = {dt}")
    return int(k)


#: the integrators of the native engine (``sim.integrator``)
INTEGRATORS = ("rk4", "dopri5", "rodas4")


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
        5(4), error-controlled) or ``"rodas4"`` (Hairer-Wanner's L-stable Rosenbrock method of
        order 4, error-controlled); see docs/integrators.md.
    rtol, atol : relative and absolute tolerances of the error-controlled integrators
        (0 < tol <= 1).
    max_step : largest step of the error-controlled integrators in s (> 0; ``None``: no
        limit but the breakpoints).
    min_step : the step floor of the error-controlled integrators in s (>= 0; ``None``:
        ``dt``).  Where the error control asks for a shorter step (at the zero crossings of
        the |x|^beta terms of the finite-time laws, where the right-hand side is not
        Lipschitz), the step is taken at the floor and counted (``floored_steps``).
    """

    duration: float = 30.0
    dt: float = 1e-4
    timing: str = "continuous"
    sample_period: float | None = None
    log_every: int = 10
    rms_window: tuple[float, float | None] = (0.1, None)
    integrator: str = "rk4"
    rtol: float = 1e-6
    atol: float = 1e-8
    max_step: float | None = None
    min_step: float | None = None

    def validate(self) -> tuple[int, int]:
        """Check the settings; return ``(nsteps, sub)``."""
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"sim.dt must be finite and > 0, got {self.dt}")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"sim.duration must be finite and > 0, got {self.duration}")
        nsteps = multiple_of_dt("sim.duration", self.duration, self.dt)
        if self.timing not in ("continuous", "sampled"):
            raise ValueError(f"sim.timing must be 'continuous' or 'sampled', got {self.timing!r}")
        sub = 0
        if self.timing == "sampled":
            if self.sample_period is None:
                raise ValueError("sim.sample_period is required with timing = 'sampled'")
            if not (math.isfinite(self.sample_period) and self.sample_period > 0):
                raise ValueError(f"sim.sample_period must be > 0, got {self.sample_period}")
            sub = multiple_of_dt("sim.sample_period", self.sample_period, self.dt)
        elif self.sample_period is not None:
            raise ValueError("sim.sample_period is only used with timing = 'sampled'")
        if int(self.log_every) != self.log_every or self.log_every < 1:
            raise ValueError(f"sim.log_every must be an integer >= 1, got {self.log_every}")
        t0, t1 = self.rms_window
        t1 = self.duration if t1 is None else t1
        if not (0 <= t0 < t1 <= self.duration + 1e-12):
            raise ValueError(f"sim.rms_window must satisfy 0 <= start < end <= duration, "
                             f"got {self.rms_window}")
        self.validate_integrator()
        return nsteps, sub

    def validate_integrator(self) -> None:
        """Check ``integrator``, ``rtol``, ``atol`` and ``max_step``."""
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"sim.integrator must be one of {INTEGRATORS}, "
                             f"got {self.integrator!r}")
        for key in ("rtol", "atol"):
            v = getattr(self, key)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0 < v <= 1):
                raise ValueError(f"sim.{key} must satisfy 0 < {key} <= 1, got {v!r}")
        if self.max_step is not None and not (math.isfinite(self.max_step)
                                              and self.max_step > 0):
            raise ValueError(f"sim.max_step must be finite and > 0, got {self.max_step}")
        if self.min_step is not None and not (math.isfinite(self.min_step)
                                              and self.min_step >= 0):
            raise ValueError(f"sim.min_step must be finite and >= 0, got {self.min_step}")
        if (self.min_step is not None and self.max_step is not None
                and self.min_step > self.max_step):
            raise ValueError(f"sim.min_step = {self.min_step} must not exceed "
                             f"sim.max_step = {self.max_step}")
        for key in ("max_step", "min_step"):
            if self.integrator == "rk4" and getattr(self, key) is not None:
                raise ValueError(f"sim.{key} is only used by the error-controlled integrators "
                                 "(sim.integrator = 'dopri5' or 'rodas4'); rk4 steps by "
                                 "sim.dt")

    def to_dict(self) -> dict:
        return {"duration": self.duration, "dt": self.dt, "timing": self.timing,
                "sample_period": self.sample_period, "log_every": self.log_every,
                "rms_window": list(self.rms_window), "integrator": self.integrator,
                "rtol": self.rtol, "atol": self.atol, "max_step": self.max_step,
                "min_step": self.min_step}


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
                "sim": self.sim.to_dict()}
