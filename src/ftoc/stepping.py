"""A stepping controller for a user's own loop: a robot driver, another simulator.

    ctrl = SteppingController(Proposed(), robot, reference, funnel, sample_period=1e-3,
                              saturation=2000.0)
    ctrl.reset(q0)
    while running:
        u = ctrl.step(t, q_measured)          # (+ qd_measured for BC and FBCST)

Each call runs the same compiled kernel the sampled simulator uses
(:func:`ftoc.loop.sample_and_observe`): the law on the measurement, the saturation, and the
NESO's step over the declared period (forward Euler by default; the observer's
``discretisation`` and ``rate``, :mod:`ftoc.discrete`).  Optionally the measured position
is quantised by encoders first (``encoder``, :func:`ftoc.sensors.measure`) and the command
returned ``delay`` calls after it was computed (a computation delay of whole samples, as
``sim.delay`` in the simulator).  The object holds the controller's state (observer,
backward-difference memory, commands in flight); the configuration stays immutable.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import cast

import numpy as np

from ftoc._jit import entry_point
from ftoc.checks import vector
from ftoc.controllers import Controller
from ftoc.funnel import FUNNEL_TABLE, Funnel
from ftoc.loop import controller_model, measure_and_sample, new_data, sample_and_observe
from ftoc.reference import REF_TABLE, Reference
from ftoc.robots.base import RobotModel
from ftoc.sensors import Encoder, measure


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
    saturation : actuator limit the controller knows (N.m per joint, > 0; inf for none).
    encoder : quantise ``q_measured`` by these encoders before the law sees it
        (:class:`ftoc.sensors.Encoder`; ``None``: use it as given).  The noise-order option
        has no effect here: the measurement given is already noisy (it is quantised).
    delay : computation delay in calls (an integer >= 0): :meth:`step` returns the command
        computed ``delay`` calls earlier (zero for the first ``delay`` calls).  The observer
        is fed the command just computed, as in the simulator (docs/digital.md).
    """

    def __init__(self, controller: Controller, robot: RobotModel, reference: Reference,
                 funnel: Funnel, sample_period: float, saturation=math.inf, *,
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
        umax = vector("saturation", saturation, n, positive=True, allow_inf=True)
        self._model = controller_model(controller, robot, reference, funnel, umax, n=n,
                                       sample_period=self.sample_period, encoder=encoder)
        self.encoder = encoder
        self.delay = int(delay)
        self._quantise = encoder is not None
        self._has_obs = controller.has_observer
        self._needs_velocity = not self._has_obs
        self._ref_table = reference.kind == REF_TABLE
        self._fun_table = funnel.kind == FUNNEL_TABLE
        self._rtab = self._model.ref_tab
        self._ftab = self._model.fun_tab
        self._data = new_data(n, 2 * n)
        self._mem = self._data.mem
        self._dxh = self._data.dxh
        self._z = self._data.z
        self._alpha = self._data.alpha
        self._gflag = self._data.gflag
        # the compiled sample_controller, resolved at the first step
        self._kernel: Callable[..., tuple[int, int, int]] | None = None
        self.xhat = np.zeros(3 * n)
        self.u_cmd = np.zeros(n)
        self.u = np.zeros(n)
        # commands in flight: row j % (delay + 1) holds the command of call j
        self._uq = np.zeros((self.delay + 1, n))
        self._sq = np.zeros((self.delay + 1, n))
        self._qd0 = np.zeros(n)
        self._y_last = np.zeros(n)
        self.guarded_steps = 0
        self.steps = 0
        self._t_last = -math.inf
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
        self.u_cmd[:] = 0.0
        self.u[:] = 0.0
        self.guarded_steps = 0
        self.steps = 0
        self._t_last = float(t0) - self.sample_period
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

    def step(self, t: float, q_measured, qd_measured=None) -> np.ndarray:
        """Return the saturated torque for time ``t`` and the measurements.

        ``qd_measured`` is required by the full-state controllers (BC, FBCST) and ignored by
        the proposed output-feedback controller.  With a ``delay`` the torque returned is
        the one computed ``delay`` calls earlier (:attr:`u_cmd` likewise, unsaturated).
        Raises ``RuntimeError`` on a non-finite command (the observer may then have been
        advanced).
        """
        if not self._ready:
            raise RuntimeError("call reset(q0) before step()")
        if not t > self._t_last:
            raise ValueError(f"t must increase from call to call: {t} after {self._t_last}")
        y = np.ascontiguousarray(q_measured, dtype=np.float64)
        if y.shape != (self.n,):
            raise ValueError(f"q_measured must have shape ({self.n},), got {y.shape}")
        if self._needs_velocity:
            if qd_measured is None:
                raise ValueError(f"{self.controller.name} needs qd_measured")
            qd = np.ascontiguousarray(qd_measured, dtype=np.float64)
            if qd.shape != (self.n,):
                raise ValueError(f"qd_measured must have shape ({self.n},), got {qd.shape}")
        else:
            qd = self._qd0
        if self._ref_table or self._fun_table:
            self._tabulate(t)
        if self.delay == 0:
            ucmd, usat = self.u_cmd, self.u
        else:
            j = self.steps % (self.delay + 1)
            ucmd, usat = self._uq[j], self._sq[j]
        args: tuple
        if self._quantise:
            args = (float(t), y, qd, self.xhat, self.sample_period, self._model, self._data,
                    ucmd, usat)
            if self._kernel is None:
                self._kernel = entry_point(measure_and_sample, args)
        else:
            args = (float(t), 0, y, qd, self.xhat, self.sample_period, self._model,
                    self._data, ucmd, usat)
            if self._kernel is None:
                self._kernel = entry_point(sample_and_observe, args)
        status, guarded, bad = self._kernel(*args)
        if status != 0:
            raise RuntimeError(f"controller failed at t = {t} (status {status}, joint {bad})")
        if not self._quantise:
            self._y_last = y
        if self.delay > 0:  # the command of call steps - delay reaches the output
            if self.steps >= self.delay:
                j = (self.steps - self.delay) % (self.delay + 1)
                self.u_cmd[:] = self._uq[j]
                self.u[:] = self._sq[j]
        self.guarded_steps += guarded > 0
        self.steps += 1
        self._t_last = t
        return self.u

    @property
    def y(self) -> np.ndarray:
        """The measurement the law saw at the last step (quantised by the encoders, if any)."""
        return self._data.ys if self._quantise else self._y_last

    @property
    def z(self) -> np.ndarray:
        """Transformed errors z of the last step (eq. 11); NaN for BC."""
        return self._z

    @property
    def alpha1(self) -> np.ndarray:
        """Virtual control alpha1 of the last step (eq. 29)."""
        return self._alpha

    @property
    def guard_flags(self) -> np.ndarray:
        """Joints whose error the last step kept inside the bounds (bool; all False for BC)."""
        return self._gflag

