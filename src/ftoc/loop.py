"""The closed loop's compiled model/data pair and the controller step every engine shares.

As in MuJoCo and Pinocchio, what a run needs is split into an immutable *model* and a mutable
*data*, both named bundles that numba compiles (``typing.NamedTuple`` of arrays):

* :class:`LoopModel`: every parameter vector and table of a scenario (true and nominal robot,
  plant, noise, reference, bounds, controller, observer), built by :func:`prepare`;
* :class:`LoopData`: the state and every work buffer, allocated once per run by
  :func:`new_data` (kernels never allocate).

:func:`control_at` evaluates the controller at one instant (law, saturation, observer
derivative) and :func:`sample_controller` takes one controller sample; the native engine's
continuous and sampled timings, the MuJoCo engine and :class:`ftoc.stepping.SteppingController`
all run these same kernels.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, cast

import numpy as np

from ftoc._jit import Kind, kernel, kernel_inline, kind_tag, static_kind
from ftoc.actuators import IdealActuator
from ftoc.config import LOG_SIGNALS, Scenario, Timebase, resolve_integrator, validate_scenario
from ftoc.controllers import CONTROLLERS
from ftoc.controllers.dispatch import control_eval
from ftoc.controllers.proposed import CTRL_PROPOSED
from ftoc.discrete import ObserverDiscretisation, neso_step, new_work
from ftoc.funnel import funnel_eval
from ftoc.observers import NESO, OBS_NESO, OBS_NONE, observer_derivative
from ftoc.plant import saturate
from ftoc.record import PD_NOMINAL, SIGNALS, STATS
from ftoc.reference import reference_eval
from ftoc.robots.model import robot_joints
from ftoc.sensors import Encoder, measure

assert len(SIGNALS) == LOG_SIGNALS, "ftoc.config.LOG_SIGNALS must count ftoc.record.SIGNALS"

#: the ``timing`` of a :class:`LoopModel`: the controller evaluated at every RK4 stage with its
#: observer integrated, or sampled with a zero-order hold (``sim.timing``); or sampled with
#: the command set by the caller between chunks (software in the loop, ftoc.codegen.check)
TIMING_CONTINUOUS, TIMING_SAMPLED, TIMING_EXTERNAL = 0, 1, 2


class LoopModel(NamedTuple):
    """The compiled form of a scenario: read-only parameter vectors and tables."""

    # kinds are ftoc._jit.Kind tags: the loop is compiled per kind (docs/design.md)
    true_kind: Kind  # the plant's true robot: kind, integer and float parameters
    true_ip: np.ndarray
    true_fp: np.ndarray
    nom_kind: Kind  # the controller's nominal robot
    nom_ip: np.ndarray
    nom_fp: np.ndarray
    plant_p: np.ndarray  # ftoc.plant.PLANT_PARAMS
    force_t: np.ndarray  # force switch times (s) and values (N, base frame)
    force_v: np.ndarray
    noise: np.ndarray  # measurement noise samples (rad), one row per hold
    ref_kind: int  # reference: kind, parameters, half-step table
    ref_ip: np.ndarray
    ref_fp: np.ndarray
    ref_tab: np.ndarray
    fun_kind: int  # bounds: kind, parameters, half-step table
    fun_fp: np.ndarray
    fun_tab: np.ndarray
    ctrl_kind: Kind  # controller: kind and parameters (its module's layout)
    ctrl_p: np.ndarray
    obs_p: np.ndarray  # observer parameters (ftoc.observers.NESO_PARAMS)
    has_obs: bool  # obs_kind != OBS_NONE (the cheap run-time branches read this)
    obs_kind: Kind  # OBS_NONE or OBS_NESO (ftoc.observers; a tag, as the kinds above)
    # --- the actuator (ftoc.actuators; the Section V bench) ---
    act_kind: Kind  # ACT_IDEAL, ACT_LAG or ACT_HYDRAULIC
    act_p: np.ndarray  # its packed parameters (IDEAL_PARAMS, LAG_PARAMS, HYD_PARAMS)
    act_off: int  # index of its first state in X: [q, qd, xhat, actuator state]
    # the digital controller (docs/digital.md)
    disc_p: np.ndarray  # the observer's step over a sample (ftoc.discrete.DISC_PARAMS)
    euler_obs: bool  # one forward-Euler step per sample: xh += Ts dxh (the default)
    enc_p: np.ndarray  # the encoders (ftoc.sensors.ENCODER_PARAMS; delta 0: unquantised)
    delay_steps: int  # computation delay in steps dt (sampled timing)
    timing: Kind  # TIMING_CONTINUOUS or TIMING_SAMPLED (a tag, as the kinds above)
    # the implementability metrics' window (docs/metrics.md): its first and last step and
    # the first step after the start-up (int64), and the same times in s (the
    # error-controlled integrators)
    met_k: np.ndarray
    met_t: np.ndarray
    # stop the run at the first step with a joint error outside its bounds (``sim.stop_on =
    # "violation"``: the inside/outside verdict is then decided; docs/studies.md)
    stop_viol: bool = False


class LoopData(NamedTuple):
    """The mutable state and work buffers of one run (allocated by :func:`new_data`)."""

    X: np.ndarray  # integrated state [q, qd, xhat]
    Xs: np.ndarray  # stage state
    K: np.ndarray  # (4, nx) RK4 stage derivatives
    usat_hold: np.ndarray  # sampled timing: the held (saturated) command
    ucmd_hold: np.ndarray  # and the held raw command
    f: np.ndarray  # end-effector force at the step start
    mem: np.ndarray  # (2, n + 1) backward-difference memory of alpha1
    ref: np.ndarray  # (4, n) xd and its derivatives
    bnd: np.ndarray  # (6, n) bounds and their derivatives
    q: np.ndarray
    qd: np.ndarray
    xh: np.ndarray  # observer state (3n)
    dxh: np.ndarray  # its derivative
    y: np.ndarray  # measured position
    ucmd: np.ndarray
    usat: np.ndarray
    tau: np.ndarray  # applied torque
    qdd: np.ndarray
    M: np.ndarray  # true robot
    C: np.ndarray
    G: np.ndarray
    p: np.ndarray
    J: np.ndarray
    L: np.ndarray  # Cholesky scratch
    rhs: np.ndarray
    acc: np.ndarray
    M0: np.ndarray  # nominal robot at the measurement
    C0: np.ndarray
    G0: np.ndarray
    Mt: np.ndarray  # nominal robot at the true state (logged disturbance)
    Ct: np.ndarray
    Gt: np.ndarray
    v: np.ndarray  # the velocity the law uses
    z: np.ndarray
    phi: np.ndarray
    alpha: np.ndarray
    alphad: np.ndarray
    gflag: np.ndarray  # per joint: the last evaluation guarded it
    prog: np.ndarray  # int64 progress (PROG_*)
    fprog: np.ndarray  # float progress of the error-controlled integrators: [t, h]
    # scratch of the error-controlled integrators (ftoc.engines.adaptive)
    Ka: np.ndarray  # (7, nx) stage derivatives (Dormand-Prince) or increments (Rosenbrock)
    Jac: np.ndarray  # (nx, nx) Jacobian of the closed loop
    Gm: np.ndarray  # (nx, nx) its LU-factorised Rosenbrock matrix I / (h gamma) - J
    piv: np.ndarray  # (nx,) pivots
    Xn: np.ndarray  # new state
    Xe: np.ndarray  # error estimate
    Xt: np.ndarray  # trial / interpolated state
    F0: np.ndarray  # f(t, X) at the step start
    F1: np.ndarray  # f(t + h, X_new)
    Fw: np.ndarray  # work
    dFdt: np.ndarray  # df/dt at the step start
    satw: np.ndarray  # (n,) 1 where the command at the step start exceeds the limit
    # --- the actuator (the Section V bench) ---
    volts: np.ndarray  # (n,) the voltage sent: clip(usat / k_tv, +-v_max)
    tau_act: np.ndarray  # (n,) the actuator's torque, before the efficiency fault
    # the digital controller
    uq: np.ndarray  # (slots, n) commands computed and not yet applied (delay), raw
    sq: np.ndarray  # (slots, n) and saturated
    ys: np.ndarray  # (n,) the measurement of the last sample
    ov: np.ndarray  # (n,) scratch of the observer step (ftoc.discrete.neso_step)
    ow: np.ndarray  # (WORK_ROWS, 3n) its work rows
    # the implementability metrics and the envelopes (docs/metrics.md)
    cprev: np.ndarray  # (2, n) the previous command sample and the previous change
    effw: np.ndarray  # (3, n) u_sat^2, tau^2 and |tau qd| at the step start
    env: np.ndarray  # (6, n) the running envelope (ftoc.record.ENV_*) since the last row


#: entries of ``LoopData.prog``: next step (rk4), logged rows, status, failing step and
#: component, then (error-controlled integrators) the breakpoint interval, accepted and
#: rejected steps, right-hand-side evaluations, Jacobians, steps taken at the step floor;
#: last, 1 when the run stopped at its first violation (``LoopModel.stop_viol``)
(PROG_NEXT, PROG_LOGGED, PROG_STATUS, PROG_FAIL_STEP, PROG_FAIL_INDEX, PROG_BP, PROG_ACCEPTED,
 PROG_REJECTED, PROG_RHS, PROG_JAC, PROG_FLOORED, PROG_STOPPED) = range(12)


def new_data(n: int, nx: int, x0: np.ndarray | None = None, delay_slots: int = 1
              ) -> LoopData:
    """Zeroed work buffers for ``n`` joints and an integrated state of size ``nx``.

    ``delay_slots`` commands can be in flight between their sample and the plant
    (:func:`delay_slots`)."""
    e = np.empty
    mem = np.zeros((2, n + 1))
    mem[0, 0] = -np.inf
    X = np.zeros(nx) if x0 is None else np.array(x0, dtype=float)
    prog = np.zeros(12, dtype=np.int64)
    prog[PROG_FAIL_STEP] = -1
    prog[PROG_FAIL_INDEX] = -1
    return LoopData(
        X=X, Xs=e(nx), K=np.zeros((4, nx)), usat_hold=np.zeros(n), ucmd_hold=np.zeros(n),
        f=np.zeros(3), mem=mem, ref=e((4, n)), bnd=e((6, n)), q=e(n), qd=e(n),
        xh=np.zeros(3 * n), dxh=np.zeros(3 * n), y=e(n), ucmd=np.zeros(n), usat=np.zeros(n),
        tau=np.zeros(n), qdd=np.zeros(n), M=e((n, n)), C=e((n, n)), G=e(n), p=e(3),
        J=e((3, n)), L=np.zeros((n, n)), rhs=e(n), acc=e(n), M0=e((n, n)), C0=e((n, n)),
        G0=e(n), Mt=e((n, n)), Ct=e((n, n)), Gt=e(n), v=e(n), z=np.full(n, np.nan),
        phi=e(n), alpha=np.full(n, np.nan), alphad=e(n), gflag=np.zeros(n, dtype=np.bool_),
        prog=prog, fprog=np.zeros(2), Ka=np.zeros((7, nx)), Jac=np.zeros((nx, nx)),
        Gm=np.zeros((nx, nx)), piv=np.zeros(nx, dtype=np.int64), Xn=np.zeros(nx),
        Xe=np.zeros(nx), Xt=np.zeros(nx), F0=np.zeros(nx), F1=np.zeros(nx), Fw=np.zeros(nx),
        dFdt=np.zeros(nx), satw=np.zeros(n),
        volts=np.zeros(n), tau_act=np.zeros(n), uq=np.zeros((delay_slots, n)),
        sq=np.zeros((delay_slots, n)), ys=np.zeros(n), ov=np.zeros(n), ow=new_work(n),
        cprev=np.zeros((2, n)), effw=np.zeros((3, n)), env=new_envelope(n))


@kernel_inline
def sized(m, d):  # pragma: no cover - compiled
    """Whether the per-joint buffers of ``d`` have the joint count the plant's robot fixes
    (:func:`ftoc.robots.model.robot_joints`; True when the robot fixes none).

    The loop refuses to run otherwise, so that the code after the check may take n = 3 as
    known: given the robot's kind as a :class:`ftoc._jit.Kind`, the compiler then unrolls
    the per-joint loops of the 3-DOF arm and folds their indices into the packed parameter
    vectors, as if n were a compile-time constant (docs/performance.md, "The C floor").
    """
    n = robot_joints(m.true_kind)
    if n == 0:
        return True
    return (d.q.shape[0] == n and d.qd.shape[0] == n and d.y.shape[0] == n
            and d.ys.shape[0] == n and d.ucmd.shape[0] == n and d.usat.shape[0] == n
            and d.tau.shape[0] == n and d.qdd.shape[0] == n and d.G.shape[0] == n
            and d.G0.shape[0] == n and d.Gt.shape[0] == n and d.rhs.shape[0] == n
            and d.acc.shape[0] == n and d.v.shape[0] == n and d.z.shape[0] == n
            and d.phi.shape[0] == n and d.alpha.shape[0] == n and d.alphad.shape[0] == n
            and d.gflag.shape[0] == n and d.satw.shape[0] == n and d.volts.shape[0] == n
            and d.tau_act.shape[0] == n and d.usat_hold.shape[0] == n
            and d.ucmd_hold.shape[0] == n and d.ov.shape[0] == n
            and d.xh.shape[0] == 3 * n and d.dxh.shape[0] == 3 * n
            and d.ref.shape[1] == n and d.bnd.shape[1] == n and d.J.shape[1] == n
            and d.env.shape[1] == n and d.effw.shape[1] == n and d.cprev.shape[1] == n
            and d.uq.shape[1] == n and d.sq.shape[1] == n and d.mem.shape[1] == n + 1
            and m.noise.shape[1] == n
            and d.M.shape[0] == n and d.M.shape[1] == n and d.C.shape[0] == n
            and d.C.shape[1] == n and d.M0.shape[0] == n and d.M0.shape[1] == n
            and d.C0.shape[0] == n and d.C0.shape[1] == n and d.Mt.shape[0] == n
            and d.Mt.shape[1] == n and d.Ct.shape[0] == n and d.Ct.shape[1] == n
            and d.L.shape[0] == n and d.L.shape[1] == n)


def new_envelope(n: int) -> np.ndarray:
    """An empty running envelope: minima at +inf, maxima at -inf (rows ``ENV_*``)."""
    env = np.empty((6, n))
    env[0::2] = np.inf
    env[1::2] = -np.inf
    return env


def delay_slots(delay_steps: int, sub: int) -> int:
    """Commands in flight with a delay of ``delay_steps`` at ``sub`` steps per sample.

    The command of sample j is applied at step j sub + D; when it is, the samples up to
    floor((j sub + D) / sub) = j + D // sub have been computed: D // sub + 1 slots.
    """
    return delay_steps // sub + 1 if sub > 0 else 1


@kernel_inline
def control_at(t, y, qd, xh, m, d, ucmd, usat):  # pragma: no cover - compiled
    """The controller on (y, qd, xh) with ``d.ref``/``d.bnd`` already at time t.

    Torque into ``ucmd``, its saturation into ``usat``, the observer's derivative into
    ``d.dxh``.  Returns (status, guarded joints, bad joint).
    """
    guarded = control_eval(m.ctrl_kind, m.ctrl_p, t, y, qd, xh, d.mem, d.ref, d.bnd,
                           m.nom_kind, m.nom_ip, m.nom_fp, d.M0, d.C0, d.G0, d.v, d.z,
                           d.phi, d.alpha, d.alphad, d.gflag, ucmd)
    for i in range(y.shape[0]):
        if not math.isfinite(ucmd[i]):
            return 3, guarded, i
    saturate(m.plant_p, ucmd, usat)
    if not observer_derivative(m.obs_kind, m.obs_p, y, xh, usat, d.M0, d.C0, d.G0, d.L,
                               d.rhs, d.acc, d.dxh):
        return 2, guarded, PD_NOMINAL
    return 0, guarded, -1


@kernel
def sample_controller(t, h, y, qd, xh, m, d, ucmd, usat):  # pragma: no cover - compiled
    """One controller sample: torque from the measurement (y, qd) and the observer state xh.

    Writes the command into ``ucmd`` and its saturation into ``usat``, the observer's
    derivative into ``d.dxh`` (the caller steps xh by Euler), and commits the
    backward-difference memory.  ``h`` is the half-step index of tabulated references and
    bounds.  Returns (status, guarded joints, bad joint).
    """
    n = y.shape[0]
    reference_eval(m.ref_kind, m.ref_ip, m.ref_fp, m.ref_tab, t, h, d.ref)
    funnel_eval(m.fun_kind, m.fun_fp, m.fun_tab, t, h, d.bnd)
    st, guarded, bad = control_at(t, y, qd, xh, m, d, ucmd, usat)
    if st != 0:
        return st, guarded, bad
    for i in range(n + 1):
        d.mem[0, i] = d.mem[1, i]
    return 0, guarded, -1


@static_kind
@kernel_inline
def observer_step(kind, Ts, y, xh, usat, m, d):  # pragma: no cover - compiled
    """Advance the observer state ``xh`` (3n) over one sample, after :func:`sample_controller`.

    ``kind`` is ``m.obs_kind``: nothing to do without an observer (and, with the tag,
    nothing compiled).

    The default (``m.euler_obs``) is one forward-Euler step with the derivative the sample
    left in ``d.dxh``, ``xh += Ts dxh``; otherwise :func:`ftoc.discrete.neso_step` with the
    held measurement ``y`` and input ``usat`` (the proposed controller left the nominal
    model at (y, x^2) in ``d.M0``, ``d.C0``, ``d.G0``; they and ``d.L``, ``d.rhs``,
    ``d.acc`` are overwritten).  Returns False if a nominal mass matrix was not positive
    definite.
    """
    if kind == OBS_NONE:
        return True
    if m.euler_obs:
        for i in range(xh.shape[0]):
            xh[i] += Ts * d.dxh[i]
        return True
    return neso_step(m.disc_p, m.obs_p, y, xh, usat, m.nom_kind, m.nom_ip, m.nom_fp,
                     m.ctrl_kind == CTRL_PROPOSED, d.M0, d.C0, d.G0, d.ov, d.L, d.rhs, d.acc,
                     d.ow)


@kernel
def sample_and_observe(t, h, y, qd, xh, Ts, m, d, ucmd, usat):  # pragma: no cover
    """:func:`sample_controller`, then the observer stepped over ``Ts`` in place.

    Returns (status, guarded joints, bad joint); status 2 if the observer step met a
    nominal mass matrix that was not positive definite.
    """
    st, guarded, bad = sample_controller(t, h, y, qd, xh, m, d, ucmd, usat)
    if st != 0:
        return st, guarded, bad
    if not observer_step(m.obs_kind, Ts, y, xh, usat, m, d):
        return 2, guarded, PD_NOMINAL
    return 0, guarded, -1


@kernel
def measure_and_sample(t, q, qd, xh, Ts, m, d, ucmd, usat):  # pragma: no cover
    """The encoders (``m.enc_p``, noise row 0) on ``q`` into ``d.ys``, then
    :func:`sample_and_observe` at ``t`` (the entry point of
    :class:`ftoc.stepping.SteppingController`)."""
    measure(m.enc_p, q, m.noise[0], d.ys)
    return sample_and_observe(t, 0, d.ys, qd, xh, Ts, m, d, ucmd, usat)


#: the values of ``FTOC_STATIC_KINDS`` (:func:`kind_mode`)
KIND_MODES = ("1", "plant", "robot", "0")


def kind_mode() -> str:
    """Which kinds :func:`controller_model` gives as compile-time tags
    (:class:`ftoc._jit.Kind`), so that a run compiles only their branches.

    Set by the environment variable ``FTOC_STATIC_KINDS``: ``robot`` (the default) tags
    the robots only, and leaves the timing's, the actuator's, the controller's and the
    observer's kinds run-time integers: one specialisation of the loop serves every
    controller, timing and actuator of one robot (both sections of ``ftoc reproduce`` and
    every cell of the quick study share one loop; docs/performance.md, "First run");
    ``plant`` also tags the timing and the actuator (one loop per plant, every controller
    sharing it);
    ``1`` tags every kind: one specialisation per kind combination, the fastest first run
    of a single controller; ``0`` gives integer kinds throughout, one specialisation with
    every kind's branch, which is faster when a process runs many robots (the test suite
    sets it; docs/design.md, "Compile only what a run uses").  All run the same code body,
    bit for bit (tests/test_kinds.py).
    """
    value = os.environ.get("FTOC_STATIC_KINDS", "robot")
    if value not in KIND_MODES:
        raise ValueError(f"the environment variable FTOC_STATIC_KINDS must be 0, 1, plant or "
                         f"robot, got {value!r}")
    return value


def static_kinds() -> bool:
    """Whether the robots' kinds are compile-time tags (:func:`kind_mode` ``1``, ``plant``
    or ``robot``)."""
    return kind_mode() != "0"


def controller_model(controller, robot, reference, funnel, saturation, *, n: int,
                     true_robot=None, plant_p=None, force=None, noise=None, grid=None,
                     actuator=None, sample_period: float | None = None,
                     encoder: Encoder | None = None, delay_steps: int = 0,
                     metrics_window=None, stop_viol: bool = False) -> LoopModel:
    """A :class:`LoopModel` from its parts (the plant parts default to an ideal actuator).

    ``actuator`` is ``(kind, packed parameters, offset of its state in X)``; default: the
    pass-through :class:`~ftoc.actuators.IdealActuator` (tau = sat(u)) with no state.
    ``sample_period`` (s) is the period over which the observer is stepped (sampled timing;
    ``None``: continuous, the observer's discretisation must then be the default);
    ``encoder`` quantises the measurement; ``delay_steps`` is the computation delay.
    ``metrics_window`` is ``(steps, times)``: the implementability metrics' first and last
    step and first step after the start-up, and the same in s (default: the whole run).
    ``stop_viol`` ends the run at its first step outside the bounds (``sim.stop_on``).
    """
    from ftoc.plant import PLANT_PARAMS

    if type(controller) not in CONTROLLERS.values():
        raise TypeError(f"controller must be one of {sorted(CONTROLLERS)} "
                        f"({', '.join(c.__name__ for c in CONTROLLERS.values())}), got "
                        f"{type(controller).__name__}")
    cp = controller.compile(n)
    op = controller.observer_params(n) if controller.has_observer else np.zeros(1)
    if plant_p is None:
        plant_p = PLANT_PARAMS.pack(n, {"b": np.zeros(n), "c": np.zeros(n),
                                        "psi": np.ones(n), "kappa": np.ones(n),
                                        "umax": saturation, "onset": 0.0, "sign": 1.0})
    ft, fv = force if force is not None else (np.array([np.inf]), np.zeros((1, 3)))
    rk, rip, rfp, rtab = reference.compile(grid if grid is not None else np.zeros(1))
    fk, ffp, ftab = funnel.compile(n, grid if grid is not None else np.zeros(1))
    tr = true_robot if true_robot is not None else robot
    if actuator is None:
        ideal = IdealActuator()
        actuator = (ideal.kind, ideal.compile(n), 2 * n + (3 * n if controller.has_observer
                                                           else 0))
    obs = getattr(controller, "observer", None) if controller.has_observer else None
    euler_obs = obs is None or obs.is_default_step
    if obs is not None and sample_period is not None:
        disc_p = ObserverDiscretisation.of(obs).compile(op, n, sample_period)
    elif not euler_obs:  # a non-default step, of an observer
        step = ObserverDiscretisation.of(cast(NESO, obs))
        raise ValueError(f"controller.observer.discretisation = {step.discretisation!r}, "
                         f"rate = {step.rate}: the observer's step over a sample needs "
                         f"sim.timing = 'sampled' (continuous timing integrates the observer "
                         f"with the plant)")
    else:
        disc_p = np.zeros(1)
    enc_p = (encoder if encoder is not None else Encoder(counts_per_rev=math.inf)).compile(n)
    mode = kind_mode()
    tag: Callable[[int], Any] = kind_tag if mode != "0" else int  # the robots'
    # the timing's and the actuator's
    plant: Callable[[int], Any] = kind_tag if mode in ("1", "plant") else int
    law: Callable[[int], Any] = kind_tag if mode == "1" else int  # the controller's, observer's
    if metrics_window is None:
        big = np.iinfo(np.int64).max
        metrics_window = ((0, big, 0), (0.0, math.inf, 0.0))
    met_k = np.array(metrics_window[0], dtype=np.int64)
    met_t = np.array(metrics_window[1], dtype=float)
    return LoopModel(
        true_kind=tag(tr.kind), true_ip=tr.iparams, true_fp=tr.fparams,
        nom_kind=tag(robot.kind),
        nom_ip=robot.iparams, nom_fp=robot.fparams, plant_p=plant_p, force_t=ft, force_v=fv,
        noise=noise if noise is not None else np.zeros((1, n)), ref_kind=rk, ref_ip=rip,
        ref_fp=rfp, ref_tab=rtab, fun_kind=fk, fun_fp=ffp, fun_tab=ftab,
        ctrl_kind=law(controller.kind), ctrl_p=cp, obs_p=op,
        has_obs=controller.has_observer,
        obs_kind=law(OBS_NESO if controller.has_observer else OBS_NONE),
        act_kind=plant(int(actuator[0])), act_p=actuator[1], act_off=int(actuator[2]),
        disc_p=disc_p, euler_obs=euler_obs, enc_p=enc_p, delay_steps=int(delay_steps),
        timing=plant(TIMING_CONTINUOUS if sample_period is None else TIMING_SAMPLED),
        met_k=met_k, met_t=met_t, stop_viol=bool(stop_viol))


@dataclass(frozen=True)
class Prepared:
    """A validated scenario in the form every engine runs.

    Attributes
    ----------
    model : the compiled parameters.
    x0 : initial integrated state [q0, qd0] (+ the NESO's [y(0), 0, 0]) (+ the actuator's
        initial state, from ``model.act_off`` on).
    timebase : the run's steps of ``dt`` and its sample period (:class:`ftoc.config.Timebase`;
        ``nsteps``, ``dt`` and ``sub`` read it).
    log_every, nlog : logging decimation and the number of logged rows of a complete run.
    hold_steps : steps per noise sample.
    rms_k0, rms_k1 : first and last step of the RMS window.
    rms_t0, rms_t1 : the RMS window in s.
    integrator, rtol, atol, max_step, min_step : the integrator and its settings
        (``max_step`` inf for none); ``integrator_requested`` is ``sim.integrator``
        (``"auto"`` resolved into ``integrator``: :func:`ftoc.config.resolve_integrator`).
    """

    model: LoopModel
    x0: np.ndarray
    n: int
    timebase: Timebase
    log_every: int
    nlog: int
    hold_steps: int
    rms_k0: int
    rms_k1: int
    rms_t0: float = 0.0
    rms_t1: float = 0.0
    integrator: str = "rk4"
    rtol: float = 1e-6
    atol: float = 1e-8
    max_step: float = math.inf
    min_step: float = 0.0
    delay_steps: int = 0
    integrator_requested: str = "rk4"  # sim.integrator ("auto" resolved into integrator)

    @property
    def nsteps(self) -> int:
        """Steps of the run."""
        return self.timebase.nsteps

    @property
    def dt(self) -> float:
        """The step (s)."""
        return self.timebase.dt

    @property
    def sub(self) -> int:
        """Steps per controller sample (0: continuous timing)."""
        return self.timebase.sub

    def new_data(self) -> LoopData:
        """Fresh buffers for a run, the integrated state at ``x0``."""
        return new_data(self.n, self.x0.shape[0], self.x0,
                        delay_slots(self.delay_steps, self.sub))

    def new_log(self) -> np.ndarray:
        return np.full((self.nlog, 1 + len(SIGNALS) * self.n), np.nan)

    def new_stats(self) -> np.ndarray:
        return np.zeros(STATS.size(self.n))


def prepare(sc: Scenario) -> Prepared:
    """Validate a scenario (:func:`ftoc.config.validate_scenario`, the same check as
    :func:`ftoc.scenario.check_scenario`) and compile it, once.

    Raises
    ------
    ScenarioError
        Naming the key at fault.
    """
    checked = validate_scenario(sc)
    n = sc.robot.n
    tb = checked.timebase
    nsteps, dt, delay_steps = tb.nsteps, tb.dt, checked.delay_steps
    q0 = np.asarray(sc.q0, dtype=float)
    qd0 = np.zeros(n) if sc.qd0 is None else np.asarray(sc.qd0, dtype=float)
    pfp, ft, fv = sc.plant.compile()
    noise = sc.plant.noise
    hold_steps = checked.hold_steps
    # noise off: one row of zeros serves the whole run
    noise_tab = noise.table(n, sc.sim.duration) if noise.power > 0 else np.zeros((1, n))
    needs_grid = sc.reference.kind != 0 or sc.funnel.kind != 0
    grid = np.arange(2 * nsteps + 1) * (dt / 2) if needs_grid else None
    act = sc.plant.actuator
    act_off = 2 * n + (3 * n if sc.controller.has_observer else 0)
    mt0, mt1 = sc.sim.metrics_window_s()
    mts = max(mt0, sc.sim.startup_s())
    met_k = (tb.first_step(mt0), tb.last_step(mt1), tb.first_step(mts))
    model = controller_model(sc.controller, sc.robot, sc.reference, sc.funnel, None, n=n,
                             true_robot=sc.plant.robot, plant_p=pfp, force=(ft, fv),
                             noise=noise_tab, grid=grid,
                             actuator=(act.kind, sc.plant.compile_actuator(), act_off),
                             sample_period=tb.sample_period,
                             encoder=sc.plant.encoder, delay_steps=delay_steps,
                             metrics_window=(met_k, (mt0, mt1, mts)),
                             stop_viol=sc.sim.stop_on == "violation")
    sim = sc.sim
    x0 = np.concatenate([q0, qd0])
    if model.has_obs:  # NESO starts at the measured position, zero velocity and disturbance
        y0 = q0 + noise_tab[0]
        if sc.plant.encoder is not None:  # (without encoders: y0 as it always was)
            measure(model.enc_p, q0, np.ascontiguousarray(noise_tab[0]), y0)
        x0 = np.concatenate([x0, y0, np.zeros(n), np.zeros(n)])
    # the actuator's state follows: spool at rest and null pressures, or the lag
    # at zero; none for the ideal actuator
    x0 = np.concatenate([x0, act.initial_state(n)])
    assert x0.shape[0] == act_off + act.state_size(n)
    t0, t1 = sc.sim.rms_window
    t1 = sc.sim.duration if t1 is None else t1
    return Prepared(model=model, x0=x0, n=n, timebase=tb,
                    log_every=int(sc.sim.log_every),
                    nlog=nsteps // int(sc.sim.log_every) + 1, hold_steps=hold_steps,
                    rms_k0=tb.first_step(t0), rms_k1=tb.last_step(t1), rms_t0=float(t0),
                    rms_t1=float(t1), integrator=resolve_integrator(sc), rtol=float(sim.rtol),
                    atol=float(sim.atol),
                    max_step=math.inf if sim.max_step is None else float(sim.max_step),
                    min_step=float(sim.dt if sim.min_step is None else sim.min_step),
                    delay_steps=delay_steps, integrator_requested=sim.integrator)




def loop_key(sc: Scenario) -> str:
    """Which compiled loop a run of ``sc`` needs: its engine, integrator and the numba type
    of its loop model (by :func:`kind_mode`, the kinds that are compile-time tags).  Two
    scenarios with one key share one compile; building the key compiles nothing."""
    from numba import typeof

    pr = prepare(sc)
    return f"{sc.plant.engine}|{pr.integrator}|{typeof(pr.model)}"
