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

The package: :mod:`~ftoc.actuators.kernels` (the layouts and compiled kernels),
:mod:`~ftoc.actuators.common` (checked parameters naming their scenario key),
:mod:`~ftoc.actuators.simple` (ideal, lag), :mod:`~ftoc.actuators.force_loop` (the inner
torque loop and its design), :mod:`~ftoc.actuators.hydraulic` (valve, joints, actuator);
this module re-exports their names and holds :func:`actuator_from_dict` (the table's
``type``, then the class's ``from_dict``) and :func:`volts_sent`, :func:`valve_limit_fraction`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ftoc.actuators.common import fail
from ftoc.actuators.force_loop import ForceLoop, ForceLoopDesign
from ftoc.actuators.hydraulic import HydraulicActuator, HydraulicJoint, ServoValve
from ftoc.actuators.kernels import (
    A_KTV,
    A_VMAX,
    ACT_HYDRAULIC,
    ACT_IDEAL,
    ACT_LAG,
    HYD_PARAMS,
    HYD_STATE,
    IDEAL_PARAMS,
    LAG_PARAMS,
    LAG_STATE,
    _ssqrt,
    actuator_derivative,
    actuator_limit,
    chamber_pressures,
    command_volts,
)
from ftoc.actuators.simple import IdealActuator, LagActuator
from ftoc.schema import Table, field_names

__all__ = ["ACT_HYDRAULIC", "ACT_IDEAL", "ACT_LAG", "A_KTV", "A_VMAX", "HYD_PARAMS",
           "HYD_STATE", "IDEAL_PARAMS", "LAG_PARAMS", "LAG_STATE", "Actuator", "ForceLoop",
           "ForceLoopDesign", "HydraulicActuator", "HydraulicJoint", "IdealActuator",
           "LagActuator", "ServoValve", "_ssqrt", "actuator_derivative", "actuator_limit",
           "actuator_from_dict", "chamber_pressures", "command_volts", "valve_limit_fraction",
           "volts_sent"]


Actuator = IdealActuator | LagActuator | HydraulicActuator


def volts_sent(actuator: Actuator, u_sat: np.ndarray) -> np.ndarray:
    """The voltage the loop sends for logged saturated commands ``u_sat`` (rows of n, N.m).

    The loop converts sat(u) by :func:`command_volts` (a static map), so the volts of every
    logged row follow from the logged ``u_sat`` through the same kernel (the run also logs
    them: signal ``volts``).  Not for an inner force loop, whose valve command depends on
    the state (a :class:`~ftoc.errors.ScenarioError`: read the logged ``volts``).
    """
    if getattr(actuator, "force_loop", None) is not None:
        raise fail("plant.actuator.force_loop", "is set: the valve command of the inner loop "
                   "depends on the actuator's state, not on u_sat alone; read the run's "
                   "logged signal 'volts'")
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

#: the actuator classes by the scenario's ``plant.actuator.type``
ACTUATOR_TYPES: dict[str, type[IdealActuator] | type[LagActuator] | type[HydraulicActuator]] = {
    "ideal": IdealActuator, "lag": LagActuator, "hydraulic": HydraulicActuator}


def actuator_from_dict(d: Mapping | Table) -> Actuator:
    """``[plant.actuator]``: ``type`` = "ideal" (default), "lag" or "hydraulic"
    (docs/scenarios.md); the keys of each type are its class's fields, read by its
    ``from_dict``; value ranges are checked by the classes (``compile``)."""
    path = "plant.actuator"
    t = Table(d, path)
    typ = t.string("type", "ideal", options=tuple(ACTUATOR_TYPES))
    if "force_loop" in t and typ != "hydraulic":
        t.fail(f"{path}.force_loop needs {path}.type = 'hydraulic' (the inner torque loop "
               f"closes on the chamber pressures); the {typ!r} actuator has none"
               + (" and is already the torque source the controller assumes"
                  if typ == "ideal" else ""), "force_loop")
    cls = ACTUATOR_TYPES[typ]
    t.only(("type", *field_names(cls)))
    return cls.from_dict(t)
