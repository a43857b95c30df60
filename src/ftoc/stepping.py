"""A stepping controller for a user's own loop: a robot driver, another simulator.

    ctrl = SteppingController(Proposed(), robot, reference, funnel, sample_period=1e-3,
                              saturation=2000.0)
    ctrl.reset(q0)
    while running:
        u = ctrl.step(t, q_measured)          # (+ qd_measured for BC and FBCST)

Each call runs the same compiled kernel the sampled simulator uses
(:func:`ftoc.loop.sample_controller`): the law on the measurement, the saturation, and
one forward-Euler step of the NESO over the declared period.  The object holds the
controller's state (observer, backward-difference memory); the configuration stays immutable.
"""

from __future__ import annotations

import math

import numpy as np

from ftoc._jit import entry_point
from ftoc.checks import vector
from ftoc.controllers import Controller
from ftoc.funnel import FUNNEL_TABLE, Funnel
from ftoc.loop import controller_model, new_data, sample_controller
from ftoc.reference import REF_TABLE, Reference
from ftoc.robots.base import RobotModel


class SteppingController:
    """Run a controller one sample at a time at a declared period.

    Parameters
    ----------
    controller : BC, FBCST or Proposed configuration.
    robot : the nominal model the controller uses.
    reference : desired trajectory (a tabulated one is evaluated at each call's time).
    funnel : error bounds.
    sample_period : the period at which :meth:`step` will be called (s, > 0); the NESO is
        stepped by forward Euler over it.
    saturation : actuator limit the controller knows (N.m per joint, > 0; inf for none).
    """

    def __init__(self, controller: Controller, robot: RobotModel, reference: Reference,
                 funnel: Funnel, sample_period: float, saturation=math.inf):
        if not (math.isfinite(sample_period) and sample_period > 0):
            raise ValueError(f"sample_period must be finite and > 0, got {sample_period}")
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
        self._model = controller_model(controller, robot, reference, funnel, umax, n=n)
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
        self._kernel = None  # the compiled sample_controller, resolved at the first step
        self.xhat = np.zeros(3 * n)
        self.u_cmd = np.zeros(n)
        self.u = np.zeros(n)
        self._qd0 = np.zeros(n)
        self.guarded_steps = 0
        self.steps = 0
        self._t_last = -math.inf
        self._ready = False

    def reset(self, q0, t0: float = 0.0, xhat0=None) -> None:
        """Start from measured position ``q0`` (rad); the NESO starts at (q0, 0, 0)."""
        q0 = np.asarray(q0, dtype=float)
        if q0.shape != (self.n,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"q0 must be {self.n} finite values, got {q0}")
        self.xhat[:] = 0.0
        self.xhat[: self.n] = q0
        if xhat0 is not None:
            xh = np.asarray(xhat0, dtype=float)
            if xh.shape != (3 * self.n,):
                raise ValueError(f"xhat0 must have {3 * self.n} entries")
            self.xhat[:] = xh
        self._mem[:] = 0.0
        self._mem[0, 0] = -math.inf
        self.guarded_steps = 0
        self.steps = 0
        self._t_last = float(t0) - self.sample_period
        self._ready = True

    def _tabulate(self, t: float) -> None:
        if self._ref_table:
            vals = self.reference.func(np.array([t]))
            for r in range(4):
                self._rtab[0, r] = np.asarray(vals[r], dtype=float).reshape(self.n)
        if self._fun_table:
            vals = self.funnel.func(np.array([t]))
            for r in range(6):
                self._ftab[0, r] = np.asarray(vals[r], dtype=float).reshape(self.n)

    def step(self, t: float, q_measured, qd_measured=None) -> np.ndarray:
        """Return the saturated torque for time ``t`` and the measurements.

        ``qd_measured`` is required by the full-state controllers (BC, FBCST) and ignored by
        the proposed output-feedback controller.  Raises ``RuntimeError`` on a non-finite
        command (the state is then left as it was before the call).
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
        args = (float(t), 0, y, qd, self.xhat, self._model, self._data, self.u_cmd, self.u)
        if self._kernel is None:
            self._kernel = entry_point(sample_controller, args)
        status, guarded, bad = self._kernel(*args)
        if status != 0:
            raise RuntimeError(f"controller failed at t = {t} (status {status}, joint {bad})")
        if self._has_obs:
            self.xhat += self.sample_period * self._dxh
        self.guarded_steps += guarded > 0
        self.steps += 1
        self._t_last = t
        return self.u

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

