"""A stepping controller for a user's own loop: a robot driver, another simulator.

    ctrl = SteppingController(Proposed(), robot, reference, funnel, sample_period=1e-3,
                              saturation=2000.0)
    ctrl.reset(q0)
    u = np.empty(robot.n)
    while running:
        ctrl.step(t, q_measured, out=u)       # (+ qd_measured for BC and FBCST)

Each call runs the same compiled kernel the sampled simulator uses
(:func:`ftoc.loop.sample_and_observe`): the law on the measurement, the saturation, and the
NESO's step over the declared period (forward Euler by default; the observer's
``discretisation`` and ``rate``, :mod:`ftoc.discrete`).  Optionally the measured position
is quantised by encoders first (``encoder``, :func:`ftoc.sensors.measure`) and the command
returned ``delay`` calls after it was computed (a computation delay of whole samples, as
``sim.delay`` in the simulator).  The object holds the controller's state (observer,
backward-difference memory, commands in flight); the configuration stays immutable.

``step`` returns a new array unless ``out=`` names the caller's own (no allocation, as in
numpy); the controller's array attributes are live views of its buffers, read-only but for the
observer state ``xhat`` (the class docstring lists them; docs/stepping.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, cast

import numpy as np

from ftoc._jit import entry_point
from ftoc.checks import vector
from ftoc.controllers import Controller
from ftoc.funnel import FUNNEL_TABLE, Funnel
from ftoc.loop import controller_model, measure_and_sample, new_data, sample_and_observe
from ftoc.reference import REF_TABLE, Reference
from ftoc.robots.base import RobotModel
from ftoc.sensors import Encoder, measure

_F8 = np.dtype(np.float64)


def _readonly(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a``: it follows ``a``'s contents and refuses writes."""
    v = a.view()
    v.flags.writeable = False
    return v


class SteppingController:
    """Run a controller one sample at a time at a declared period.

    Parameters
    ----------
    controller : BC, FBCST or Proposed configuration.
    robot : the nominal model the controller uses.
    reference : desired trajectory (a tabulated one is evaluated at each call's time).
    funnel : error bounds.
    sample_period : the period at which :meth:`step` will be called (s, > 0); the NESO is
        stepped over it as its ``discretisation`` and ``rate`` say (default: forward Euler).
    saturation : actuator limit the controller knows (N.m, a number or one per joint, > 0).
        ``None`` (the default) or ``math.inf`` (for every joint, or for some) means no
        limit.
    encoder : quantise ``q_measured`` by these encoders before the law sees it
        (:class:`ftoc.sensors.Encoder`; ``None``: use it as given).  The noise-order option
        has no effect here: the measurement given is already noisy (it is quantised).
    delay : computation delay in calls (an integer >= 0): :meth:`step` returns the command
        computed ``delay`` calls earlier (zero for the first ``delay`` calls).  The observer
        is fed the command just computed, as in the simulator (docs/digital.md).

    Attributes
    ----------
    u, u_cmd : ndarray (n,)
        The saturated and the unsaturated torque of the last :meth:`step` (the ones it
        returned, ``delay`` calls after they were computed; zero after :meth:`reset`).
    xhat : ndarray (3 n,)
        The NESO state (x^1, x^2, x^3 of eq. 17), after the last step's update: the state
        the next step starts from.  Writable: writing it sets the observer's state (as
        ``reset(q0, xhat0=...)`` does).
    y, z, alpha1, guard_flags : ndarray (n,)
        The measured position the law saw at the last step (``q_measured`` copied in, or
        quantised by the encoders) and the law's internals: the properties below.
    steps, guarded_steps : int
        Calls since :meth:`reset`, and those whose error the guard kept inside the bounds.

    Every array attribute is a **live view** of a buffer the controller owns and
    overwrites at the next :meth:`step` (or :meth:`reset`): it always shows the latest
    value, so keep one with ``.copy()``.  All are read-only but ``xhat``.  The copies are
    the values :meth:`step` returns: a new array per call, or the caller's ``out``,
    written once and never touched again by the controller.
    """

    def __init__(self, controller: Controller, robot: RobotModel, reference: Reference,
                 funnel: Funnel, sample_period: float, saturation=None, *,
                 encoder: Encoder | None = None, delay: int = 0):
        if not (math.isfinite(sample_period) and sample_period > 0):
            raise ValueError(f"sample_period must be finite and > 0, got {sample_period}")
        if (isinstance(delay, bool) or not isinstance(delay, int | np.integer)
                or delay < 0):
            raise ValueError(f"delay must be an integer number of samples >= 0, got "
                             f"{delay!r}")
        n = robot.n
        if reference.n != n:
            raise ValueError(f"reference has {reference.n} joints, the robot {n}")
        self.controller = controller
        self.robot = robot
        self.reference = reference
        self.funnel = funnel
        self.sample_period = float(sample_period)
        self.n = n
        umax = vector("saturation", math.inf if saturation is None else saturation, n,
                      positive=True, allow_inf=True)
        self._model = controller_model(controller, robot, reference, funnel, umax, n=n,
                                       sample_period=self.sample_period, encoder=encoder)
        self.encoder = encoder
        self.delay = int(delay)
        self._delayed = self.delay > 0
        self._quantise = encoder is not None
        self._has_obs = controller.has_observer
        self._needs_velocity = not self._has_obs
        self._ref_table = reference.kind == REF_TABLE
        self._fun_table = funnel.kind == FUNNEL_TABLE
        self._tabulated = self._ref_table or self._fun_table
        self._rtab = self._model.ref_tab
        self._ftab = self._model.fun_tab
        self._data = new_data(n, 2 * n)
        self._mem = self._data.mem
        self._kernel: Any = None  # the compiled sample, resolved at the first reset
        self._out: Any = None  # the last out= accepted (the same object is not checked again)
        self._out_mv: Any = None  # and a memoryview of it: the cheapest copy from Python
        self._shape = (n,)
        self.xhat = np.zeros(3 * n)
        # the controller's own buffers; the public attributes are read-only views of them
        self._ucmd = np.zeros(n)
        self._u = np.zeros(n)
        # the measurements, copied in; the law sees q_measured, or the encoders' d.ys
        self._qin = np.zeros(n)
        self._y = self._data.ys if self._quantise else self._qin
        self.u_cmd = _readonly(self._ucmd)
        self.u = _readonly(self._u)
        self._views = {"y": _readonly(self._y), "z": _readonly(self._data.z),
                       "alpha1": _readonly(self._data.alpha),
                       "guard_flags": _readonly(self._data.gflag)}
        # commands in flight: row j % (delay + 1) holds the command of call j
        self._uq = np.zeros((self.delay + 1, n))
        self._sq = np.zeros((self.delay + 1, n))
        self._qd = np.zeros(n)  # the measured velocity, copied in (zero: not used)
        self._slots = self.delay + 1
        # memoryviews of the buffers: a copy into one checks the shape and the format
        # (float64) of its source, and costs half of numpy's a[...] = b.  (numpy's stubs
        # give ndarray the buffer protocol for Python >= 3.12 only: the ignores below)
        self._qin_mv = memoryview(self._qin)  # type: ignore[arg-type]
        self._qd_mv = memoryview(self._qd)  # type: ignore[arg-type]
        self._ucmd_mv = memoryview(self._ucmd)  # type: ignore[arg-type]
        self._u_mv = memoryview(self._u)  # type: ignore[arg-type]
        self._uq_mv = [memoryview(r) for r in self._uq]  # type: ignore[arg-type]
        self._sq_mv = [memoryview(r) for r in self._sq]  # type: ignore[arg-type]
        self.guarded_steps = 0
        self.steps = 0
        self._t_last = math.inf  # no t is accepted before reset
        self._ready = False

    def reset(self, q0, t0: float = 0.0, xhat0=None) -> None:
        """Start from measured position ``q0`` (rad); the NESO starts at (q0, 0, 0), q0
        quantised by the encoders if there are any."""
        q0 = np.asarray(q0, dtype=float)
        if q0.shape != (self.n,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"q0 must be {self.n} finite values, got {q0}")
        self.xhat[:] = 0.0
        if self._quantise:
            measure(self._model.enc_p, np.ascontiguousarray(q0), np.zeros(self.n),
                    self.xhat[: self.n])
        else:
            self.xhat[: self.n] = q0
        if xhat0 is not None:
            xh = np.asarray(xhat0, dtype=float)
            if xh.shape != (3 * self.n,):
                raise ValueError(f"xhat0 must have {3 * self.n} entries")
            self.xhat[:] = xh
        self._mem[:] = 0.0
        self._mem[0, 0] = -math.inf
        self._uq[:] = 0.0
        self._sq[:] = 0.0
        self._ucmd[:] = 0.0
        self._u[:] = 0.0
        self._qin[:] = 0.0
        self._y[:] = 0.0
        self._qd[:] = 0.0
        self.guarded_steps = 0
        self.steps = 0
        self._t_last = float(t0) - self.sample_period
        if self._kernel is None:
            self._resolve_kernel()
        self._ready = True

    def _tabulate(self, t: float) -> None:
        if self._ref_table:
            vals = cast(Callable, self.reference.func)(np.array([t]))
            for r in range(4):
                self._rtab[0, r] = np.asarray(vals[r], dtype=float).reshape(self.n)
        if self._fun_table:
            vals = cast(Callable, self.funnel.func)(np.array([t]))
            for r in range(6):
                self._ftab[0, r] = np.asarray(vals[r], dtype=float).reshape(self.n)

    def _resolve_kernel(self) -> None:
        """The compiled entry point for this controller's argument types (once)."""
        if self._quantise:
            self._kernel = entry_point(measure_and_sample, (
                0.0, self._qin, self._qd, self.xhat, self.sample_period, self._model,
                self._data, self._ucmd, self._u))
        else:
            self._kernel = entry_point(sample_and_observe, (
                0.0, 0, self._qin, self._qd, self.xhat, self.sample_period, self._model,
                self._data, self._ucmd, self._u))

    def _refuse_time(self, t) -> None:
        """Raise the error for a ``t`` that does not follow the last (or for no reset)."""
        if not self._ready:
            raise RuntimeError("call reset(q0) before step()")
        raise ValueError(f"t must increase from call to call: {t} after {self._t_last}")

    def _accept_out(self, out) -> None:
        """Check an ``out`` not seen at the last call; raise the error that names what is
        wrong, or remember it (the same array object again is not checked again)."""
        n = self.n
        if not isinstance(out, np.ndarray):
            raise TypeError(f"out must be a numpy array of {n} float64 values, got "
                            f"{type(out).__name__}")
        if out.dtype != _F8:
            raise TypeError(f"out must have dtype float64, got {out.dtype} (step writes "
                            f"float64 torques; np.empty({n}) is one)")
        if out.shape != self._shape:
            raise ValueError(f"out must have shape ({n},), got {out.shape}")
        if not out.flags.c_contiguous:
            raise ValueError(f"out must be contiguous, got strides {out.strides} (a column "
                             f"of a log is not; write into a row, or copy)")
        if not out.flags.writeable:
            raise ValueError("out must be writeable, got a read-only array")
        self._out, self._out_mv = out, memoryview(out)  # type: ignore[arg-type]

    def _measured(self, name: str, value, buf: np.ndarray) -> None:
        """Copy a measurement that is not an (n,) float64 buffer into ``buf``: converted to
        float64, or refused with an error that names it."""
        try:
            v = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{name} must be {self.n} numbers, got {value!r} ({err})") from None
        if v.shape != self._shape:
            raise ValueError(f"{name} must have shape ({self.n},), got {v.shape}")
        buf[...] = v

    def step(self, t: float, q_measured, qd_measured=None, *, out=None) -> np.ndarray:
        """Return the saturated torque for time ``t`` and the measurements.

        Parameters
        ----------
        t : the time of the sample (s); it must increase from call to call.
        q_measured : the measured joint positions (n, rad).
        qd_measured : the measured joint velocities (n, rad/s): required by the full-state
            controllers (BC, FBCST), ignored by the proposed output-feedback controller.
        out : optional ndarray (n,), float64, contiguous, writeable.  The torque is written
            into it and it is returned: no allocation per call, for a loop that keeps its
            own buffer (as numpy's ``out=``).  Checked the first time it is seen: passing
            the same array at every call is the fastest path.

        Returns
        -------
        ndarray (n,)
            sat(u) in N.m: a new array, or ``out``.  Either is the caller's: the controller
            never writes it again (its own copy is the live view :attr:`u`).  With a
            ``delay`` it is the torque computed ``delay`` calls earlier (:attr:`u_cmd`
            likewise, unsaturated).

        Raises
        ------
        ValueError, TypeError
            On bad arguments (named), before the controller's state changes.
        RuntimeError
            On a non-finite command (the observer may then have been advanced).
        """
        if not t > self._t_last:  # (also before reset: _t_last is +inf until then)
            self._refuse_time(t)
        if out is not None and out is not self._out:
            self._accept_out(out)
        # the measurements are copied in: what the law saw is the controller's own.  An (n,)
        # float64 array is copied by the memoryview; anything else is converted or refused.
        # (The velocity first: a refused q_measured then leaves y as it was.)
        if self._needs_velocity:
            try:
                self._qd_mv[:] = qd_measured
            except (TypeError, ValueError):
                if qd_measured is None:
                    raise ValueError(f"{self.controller.name} needs qd_measured") from None
                self._measured("qd_measured", qd_measured, self._qd)
        try:
            self._qin_mv[:] = q_measured
        except (TypeError, ValueError):
            self._measured("q_measured", q_measured, self._qin)
        if self._tabulated:
            self._tabulate(t)
        if self._delayed:
            j = self.steps % self._slots
            ucmd, usat = self._uq[j], self._sq[j]
        else:
            ucmd, usat = self._ucmd, self._u
        if self._quantise:  # the encoders write the law's y into d.ys
            status, guarded, bad = self._kernel(t, self._qin, self._qd, self.xhat,
                                                self.sample_period, self._model, self._data,
                                                ucmd, usat)
        else:
            status, guarded, bad = self._kernel(t, 0, self._qin, self._qd, self.xhat,
                                                self.sample_period, self._model,
                                                self._data, ucmd, usat)
        if status != 0:
            raise RuntimeError(f"controller failed at t = {t} (status {status}, joint {bad})")
        if self._delayed and self.steps >= self.delay:
            # the command of call steps - delay reaches the output
            j = (self.steps - self.delay) % self._slots
            self._ucmd_mv[:] = self._uq_mv[j]
            self._u_mv[:] = self._sq_mv[j]
        if guarded:
            self.guarded_steps += 1
        self.steps += 1
        self._t_last = t
        if out is None:
            return self._u.copy()
        self._out_mv[:] = self._u_mv
        return out

    @property
    def y(self) -> np.ndarray:
        """The measurement the law saw at the last step (quantised by the encoders, if any;
        a live, read-only view)."""
        return self._views["y"]

    @property
    def z(self) -> np.ndarray:
        """Transformed errors z of the last step (eq. 11); NaN for BC (a live, read-only
        view)."""
        return self._views["z"]

    @property
    def alpha1(self) -> np.ndarray:
        """Virtual control alpha1 of the last step (eq. 29; a live, read-only view)."""
        return self._views["alpha1"]

    @property
    def guard_flags(self) -> np.ndarray:
        """Joints whose error the last step kept inside the bounds (bool; all False for BC;
        a live, read-only view)."""
        return self._views["guard_flags"]
