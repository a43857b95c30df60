"""MuJoCo as an independent plant engine, for every robot ftoc runs.

ftoc's own plant (:mod:`ftoc.plant`) integrates eq. (1) with its compiled ``M, C, G, J``.
This engine lets MuJoCo's rigid-body engine compute the dynamics instead, on a model built by
:mod:`ftoc.engines.mujoco_model` with ``mujoco.MjSpec``: the paper's Arm3 from its
parameters, a URDF robot through MuJoCo's own URDF parser (locked joints welded, payload at the
end-effector point, ``mass_scale``).  Only the plant model's *inputs* are shared with ftoc:

* torque ``tau = kappa(t) sat(u)``: the controller's saturated command, times the actuators'
  remaining efficiency from the fault onset on;
* friction ``b q' + c tanh(q' / psi)``: with ``friction="damping"`` (default) the viscous
  part is MuJoCo joint damping (a passive force, evaluated at every RK4 stage like ftoc's) and
  the ``tanh`` part is added to ``qfrc_applied`` at the start of each step; with
  ``friction="applied"`` both parts go to ``qfrc_applied`` and are held over the step.  The
  default agrees better with ftoc.  Measured on the 30 s Section IV runs (sampled at 0.1 ms):
  max |q_mujoco - q_ftoc| = 1.6e-6 to 5.3e-6 rad and RMS equal to 3e-6 (relative), against
  8.7e-5 to 2.8e-4 rad and 1.1e-4 with ``"applied"``; with the ``tanh`` term off, the
  damping path is ftoc's RK4 to rounding error (6e-14 rad over 0.5 s).  Why: MuJoCo's RK4
  evaluates passive forces at every stage, as ftoc evaluates its friction, whereas
  ``qfrc_applied`` is an input held over the step; holding ``b q'`` (``b dt / M33 ~ 2e-2``
  on joint 3) is a first-order error, the held ``tanh`` part (slope ``c / psi = 0.1``) is
  fifty times smaller;
* the end-effector force: ftoc's convention is ``M q'' + C q' + G + s J^T f + fric = tau``,
  so the physical force on the end effector is ``F = -s f``.  It is applied through
  ``xfrc_applied`` to the body ``ftoc_ee`` at the end-effector point, whose centre of mass is
  that point (its only mass is the payload, at its origin), so no moment term is needed;
* measurement noise: the same table as ftoc's (:meth:`ftoc.plant.MeasurementNoise.table`),
  sample ``k // hold_steps`` at step ``k``.

Piecewise-constant inputs (force steps, fault onset) switch at the first step starting at or
after their time, like ftoc's.  The integrator is MuJoCo's RK4 (``mjINT_RK4``) at the step
``dt``, with collisions and the constraint solver disabled and no joint armature.

MuJoCo can only run a *sampled* controller: the controller runs through
:class:`ftoc.stepping.SteppingController` at the scenario's sample period with a zero-order
hold.  A scenario with ``timing = "continuous"`` is run with the sample period equal to the
step ``dt`` (recorded in the result's metrics as ``controller_period``).

Small bodies: MuJoCo refuses a moving body whose mass or rotational inertia is below 1e-15,
so point masses (and the longitudinal axis of a slender rod) get 2e-15 kg m^2
(:data:`ftoc.engines.mujoco_model.POINT_INERTIA`); ``M`` then differs from the closed form by
about 1e-14 (docs/design.md, "MuJoCo models").
"""

from __future__ import annotations

import math
import time as _time

import numpy as np
from numba import njit

from ftoc._jit import kernel
from ftoc.config import Scenario
from ftoc.engines.mujoco_model import build_model, mujoco_module
from ftoc.errors import ScenarioError
from ftoc.funnel import funnel_eval
from ftoc.loop import prepare
from ftoc.plant import PLANT_PARAMS, Plant
from ftoc.record import ENVELOPES, SIGNALS, STATUS_OK, RawRun, new_stats, stats_layout
from ftoc.reference import reference_eval
from ftoc.robots.model import cholesky_solve, robot_dynamics
from ftoc.sensors import measure

__all__ = ["FRICTION_MODES", "MujocoPlant", "run",
           "step_statistics", "envelopes"]

#: how the friction of eq. (1) is applied: viscous part as MuJoCo joint damping (per RK4
#: stage) plus the tanh part in ``qfrc_applied``, or everything in ``qfrc_applied``
FRICTION_MODES = ("damping", "applied")


@kernel
def _joint_forces(kappa, usat, b, c, psi, qvel, tau, out):  # pragma: no cover - compiled
    """tau = kappa usat; out = tau - b qvel - c tanh(qvel / psi), the force MuJoCo is given."""
    for i in range(tau.shape[0]):
        tau[i] = kappa[i] * usat[i]
        out[i] = tau[i] - b[i] * qvel[i] - c[i] * math.tanh(qvel[i] / psi[i])


class MujocoPlant:
    """A MuJoCo model of the plant's true robot (any ftoc robot) and its inputs.

    The model is built with :func:`ftoc.engines.mujoco_model.build_model` (``mujoco.MjSpec``:
    the Arm3 from its parameters, a URDF robot through MuJoCo's URDF parser with locked
    joints welded, the payload at the end-effector point, ``mass_scale``).

    Parameters
    ----------
    plant : Plant
        The true robot with friction, end-effector force, fault and saturation.
    dt : float
        MuJoCo's RK4 step (s).
    friction : {"damping", "applied"}
        How ``b q'`` is applied (see :data:`FRICTION_MODES` and the module docstring).
    meshes : {"drop", "keep"}
        URDF mesh geoms (visual only: they carry no mass and never collide).

    Attributes
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
    mm : the :class:`~ftoc.engines.mujoco_model.MujocoModel` (ids, joint map, spec).
    qpos, qvel, qacc : views of ``data``'s arrays (stable for the object's life).
    """

    def __init__(self, plant: Plant, dt: float, friction: str = "damping",
                 meshes: str = "drop"):
        mujoco = mujoco_module()

        if friction not in FRICTION_MODES:
            raise ValueError(f"friction must be one of {FRICTION_MODES}, got {friction!r}")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt}")
        self._mj = mujoco
        self.plant = plant
        self.friction = friction
        self.dt = float(dt)
        n = plant.robot.n
        pfp, self.force_times, self.force_values = plant.compile()
        lay = PLANT_PARAMS.slices(n)
        b = pfp[lay["b"]].copy()
        self.c = pfp[lay["c"]].copy()
        self.psi = pfp[lay["psi"]].copy()
        self.kappa = pfp[lay["kappa"]].copy()
        self.umax = pfp[lay["umax"]].copy()
        self.onset = float(pfp[lay["onset"]][0])
        self.sign = float(pfp[lay["sign"]][0])
        self.b = np.zeros(n) if friction == "damping" else b
        self.mm = build_model(plant.robot, dt=dt, damping=b if friction == "damping" else None,
                              meshes=meshes)
        if not self.mm.identity_order:
            raise ValueError("plant.engine = 'mujoco': MuJoCo orders this robot's joints "
                             f"differently from ftoc ({self.mm.joint_names}); not supported")
        self.model = self.mm.model
        self.data = mujoco.MjData(self.model)
        self.ee_body = self.mm.ee_body
        self.ee_site = self.mm.ee_site
        d = self.data
        self.qpos = d.qpos
        self.qvel = d.qvel
        self.qacc = d.qacc
        self._qfrc = d.qfrc_applied
        self._xfrc = d.xfrc_applied[self.ee_body]
        self.tau = np.zeros(n)  # the torque reaching the joints, kappa(t) sat(u)
        self.force = np.zeros(3)  # ftoc's f(t) (base frame, N)

    # -- state and inputs ------------------------------------------------------------------
    def reset(self, q0, qd0=None) -> None:
        """Set the state (rad, rad/s), clear the inputs and the time."""
        self._mj.mj_resetData(self.model, self.data)
        self.qpos[:] = np.asarray(q0, dtype=float)
        self.qvel[:] = 0.0 if qd0 is None else np.asarray(qd0, dtype=float)
        self.tau[:] = 0.0
        self.set_force(np.zeros(3))

    def kappa_at(self, t: float) -> np.ndarray:
        """The actuators' efficiency factor at the step starting at ``t``."""
        return self.kappa if t >= self.onset else np.ones_like(self.kappa)

    def force_at(self, t: float) -> np.ndarray:
        """ftoc's force f at the step starting at ``t`` (zero before the first switch)."""
        f = np.zeros(3)
        for tk, fk in zip(self.force_times, self.force_values, strict=True):
            if tk <= t:
                f = fk
            else:
                break
        return np.array(f, dtype=float)

    def set_force(self, f) -> None:
        """Apply ftoc's force ``f`` (base frame): the end effector feels ``F = -sign f``."""
        self.force[:] = f
        self._xfrc[:3] = -self.sign * self.force
        self._xfrc[3:] = 0.0

    def set_torque(self, usat, kappa) -> None:
        """Apply ``tau = kappa * usat`` plus the friction at the current velocity.

        ``qfrc_applied`` is held over the next step: call again at each step start.
        """
        _joint_forces(np.asarray(kappa, dtype=float), np.asarray(usat, dtype=float), self.b,
                      self.c, self.psi, self.qvel, self.tau, self._qfrc)

    def apply(self, t: float, usat) -> None:
        """All plant inputs for the step starting at ``t`` with the saturated command."""
        self.set_force(self.force_at(t))
        self.set_torque(usat, self.kappa_at(t))

    def forward(self) -> None:
        """``mj_forward``: qacc (and all derived quantities) at the current state/inputs."""
        self._mj.mj_forward(self.model, self.data)

    def step(self) -> None:
        """One RK4 step of ``dt`` with the inputs held (``mj_step``)."""
        self._mj.mj_step(self.model, self.data)

    # -- oracles (tests, diagnostics) -----------------------------------------------------
    def dynamics(self, q, qd) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """MuJoCo's ``M`` (mj_fullM), bias ``C q' + G`` (qfrc_bias), tip ``p`` and ``J``.

        Sets the state to ``(q, qd)``.
        """
        mj = self._mj
        self.qpos[:] = q
        self.qvel[:] = qd
        mj.mj_forward(self.model, self.data)
        M = np.zeros((self.model.nv, self.model.nv))
        try:
            mj.mj_fullM(self.model, self.data, M)  # the signature of MuJoCo 4
        except TypeError:  # pragma: no cover - older MuJoCo
            mj.mj_fullM(self.model, M, self.data.qM)
        jacp = np.zeros((3, self.model.nv))
        mj.mj_jacSite(self.model, self.data, jacp, None, self.ee_site)
        return M, self.data.qfrc_bias.copy(), self.data.site_xpos[self.ee_site].copy(), jacp

    def accel(self, t: float, q, qd, usat) -> np.ndarray:
        """The true joint acceleration at ``(t, q, qd)`` for the saturated command."""
        self.qpos[:] = q
        self.qvel[:] = qd
        self.apply(t, usat)
        self.forward()
        return self.qacc.copy()


# --- metrics: the compiled loop's statistics vector, from per-step arrays -------------------
def step_statistics(n: int, e, el, eu, u_cmd, umax, rms_k0: int, rms_k1: int,
                    sample_t, sample_guarded, sample_flags, status: int = 0,
                    fail_step: int = -1, fail_index: int = -1,
                    steps_done: int | None = None, tau=None, qd=None, sample_steps=None,
                    met_k=None) -> np.ndarray:
    """Fill :data:`ftoc.record.STATS`' vector from per-step arrays (vectorised).

    Same definitions as the compiled loop (:func:`ftoc.engines.native.integrate`), so that
    :meth:`ftoc.result.Result.from_run` turns either into the same metrics.

    Parameters
    ----------
    n : number of joints.
    e, el, eu : arrays (K, n): true error and its bounds at steps 0..K-1.
    u_cmd : array (K, n): the command held at each step.
    umax : array (n,): saturation limits.
    rms_k0, rms_k1 : first and last step of the RMS window.
    sample_t : array (S,): controller evaluation times; ``sample_guarded`` (S,) bool: the
        evaluation guarded a joint; ``sample_flags`` (S, n) bool: which joints.
    status, fail_step, fail_index : failure record (0, -1, -1 for a complete run).
    steps_done : integration steps completed (default ``K - 1``).
    tau : array (K, n): the torque applied at each step (default: none recorded, zero).
    qd : array (K, n): the velocity at each step (the mechanical work; default: none, zero).
    sample_steps : array (S,) of int: the steps of the controller samples (default: every
        ``len(u_cmd) // len(sample_t)``-th step from 0); the command's changes are taken
        there (docs/metrics.md).
    met_k : (first, last, first after the start-up): steps of the metrics window (default:
        the RMS window, start-up at its start).

    Returns
    -------
    ndarray of the compiled loop's statistics layout.
    """
    lay = stats_layout(n)
    stats = new_stats(n)
    K = e.shape[0]
    if K:
        k = np.arange(K)
        win = (k >= rms_k0) & (k <= rms_k1)
        stats[lay["sum_e2"]] = np.sum(e[win] ** 2, axis=0)
        stats[lay["rms_count"]] = np.count_nonzero(win)
        stats[lay["max_abs_e"]] = np.max(np.abs(e), axis=0)
        stats[lay["viol_steps"]] = np.count_nonzero((e <= el) | (e >= eu), axis=0)
        ratio = np.where(e >= 0.0, e / eu, e / el)
        stats[lay["max_ratio"]] = np.maximum(np.max(ratio, axis=0), 0.0)
        au = np.abs(u_cmd)
        stats[lay["peak_u"]] = np.max(au, axis=0)
        stats[lay["sat_steps"]] = np.count_nonzero(au > umax, axis=0)
        if tau is not None:
            stats[lay["peak_tau"]] = np.max(np.abs(tau), axis=0)
        # implementability over the metrics window (the compiled loop's ftoc.engines.stage)
        k0, k1, ks = (rms_k0, rms_k1, rms_k0) if met_k is None else met_k
        met = (k >= k0) & (k <= k1)
        late = met & (k >= ks)
        usat = np.clip(u_cmd, -umax, umax)
        tq = np.zeros((K, n)) if tau is None else np.asarray(tau)
        stats[lay["met_count"]] = np.count_nonzero(met)
        stats[lay["sum_u2"]] = np.sum(usat[met] ** 2, axis=0)
        stats[lay["sum_tau2"]] = np.sum(tq[met] ** 2, axis=0)
        if qd is not None:
            stats[lay["work"]] = np.sum(np.abs(tq[met] * qd[met]), axis=0)
        stats[lay["late_count"]] = np.count_nonzero(late)
        stats[lay["sat_late"]] = np.count_nonzero(np.abs(u_cmd[late]) > umax, axis=0)
        if sample_steps is None:
            sub = max(K // max(len(sample_t), 1), 1)
            sample_steps = np.arange(0, K, sub)
        ks_ = np.asarray(sample_steps, dtype=np.int64)
        ks_ = ks_[ks_ < K]
        us = usat[ks_]
        du = np.diff(us, axis=0)
        din = (ks_[1:] >= k0) & (ks_[1:] <= k1)
        stats[lay["du_count"]] = np.count_nonzero(din)
        stats[lay["sum_du2"]] = np.sum(du[din] ** 2, axis=0)
        stats[lay["sum_abs_du"]] = np.sum(np.abs(du[din]), axis=0)
        dlate = din & (ks_[1:] >= ks)
        stats[lay["du_late_count"]] = np.count_nonzero(dlate)
        if np.any(dlate):
            stats[lay["du_max_late"]] = np.max(np.abs(du[dlate]), axis=0)
        rin = din[1:]
        stats[lay["rev_count"]] = np.count_nonzero(rin)
        stats[lay["reversals"]] = np.count_nonzero((du[1:] * du[:-1] < 0.0)[rin], axis=0)
        stats[lay["cmd_samples"]] = len(ks_)
    sample_guarded = np.asarray(sample_guarded, dtype=bool)
    stats[lay["evals"]] = len(sample_guarded)
    stats[lay["guard_evals"]] = np.count_nonzero(sample_guarded)
    stats[lay["first_guard_t"]] = (sample_t[np.argmax(sample_guarded)]
                                   if np.any(sample_guarded) else np.nan)
    if len(sample_guarded):
        stats[lay["guard_joint_evals"]] = np.count_nonzero(sample_flags, axis=0)
    stats[lay["status"]] = status
    stats[lay["fail_step"]] = fail_step
    stats[lay["fail_index"]] = fail_index
    stats[lay["steps_done"]] = K - 1 if steps_done is None else steps_done
    return stats


def envelopes(rows, e, u_cmd, tau) -> dict[str, np.ndarray]:
    """The envelopes of logged rows (:data:`ftoc.record.ENVELOPES`) from per-step arrays.

    Row r (at step ``rows[r]``) holds the minimum and maximum over the steps after the
    previous row up to its own, ``rows[r - 1] + 1 .. rows[r]`` (row 0: step 0 alone), as
    the compiled loop's :func:`ftoc.engines.stage.envelope_add`.
    """
    rows = np.asarray(rows, dtype=np.int64)
    out = {}
    if len(rows) == 0:
        return {name: np.empty((0, e.shape[1])) for name in ENVELOPES}
    starts = np.concatenate([[0], rows[:-1] + 1])
    stop = int(rows[-1]) + 1
    for name, x in (("e", e), ("u_cmd", u_cmd), ("tau", tau)):
        x = np.asarray(x)[:stop]
        out[f"{name}_min"] = np.minimum.reduceat(x, starts, axis=0)
        out[f"{name}_max"] = np.maximum.reduceat(x, starts, axis=0)
    return out


@njit(cache=True)
def _tabulate(rk, rip, rfp, rtab, fk, ffp, ftab, dt, K, xd, el, eu):  # pragma: no cover
    """Reference and bounds at the step starts 0..K-1 (half-step index 2k for tables)."""
    n = xd.shape[1]
    ref = np.empty((4, n))
    bnd = np.empty((6, n))
    for k in range(K):
        t = k * dt
        reference_eval(rk, rip, rfp, rtab, t, 2 * k, ref)
        funnel_eval(fk, ffp, ftab, t, 2 * k, bnd)
        for i in range(n):
            xd[k, i] = ref[0, i]
            el[k, i] = bnd[0, i]
            eu[k, i] = bnd[3, i]


@njit(cache=True)
def _disturbance(nk, nip, nfp, q, qd, qdd, usat, delta, x3):  # pragma: no cover
    """Delta = usat - M0 q'' - C0 q' - G0 and x3 = -M0^-1 Delta (eqs. 2, 15), per row."""
    n = q.shape[1]
    M = np.empty((n, n))
    C = np.empty((n, n))
    G = np.empty(n)
    L = np.zeros((n, n))
    rhs = np.empty(n)
    acc = np.empty(n)
    for r in range(q.shape[0]):
        robot_dynamics(nk, nip, nfp, q[r], qd[r], M, C, G)
        for i in range(n):
            s = usat[r, i] - G[i]
            for j in range(n):
                s -= M[i, j] * qdd[r, j] + C[i, j] * qd[r, j]
            rhs[i] = s
            delta[r, i] = s
        cholesky_solve(M, rhs, L, acc)
        for i in range(n):
            x3[r, i] = -acc[i]


def _events(times, dt: float, nsteps: int) -> list[int]:
    """First step k (k dt >= t, in floating point like ftoc's loop) of each switch time."""
    out = []
    for t in times:
        if not math.isfinite(t):
            continue
        k = max(int(math.ceil(t / dt)), 0)
        while k > 0 and (k - 1) * dt >= t:
            k -= 1
        while k * dt < t:
            k += 1
        if k <= nsteps:
            out.append(k)
    return out


class _Records:
    """What the loop keeps: the state at every step, the command at every sample, the rest
    at the logged steps (preallocated; the loop only copies into them)."""

    def __init__(self, nsteps: int, sub: int, nlog: int, n: int):
        self.q = np.empty((nsteps + 1, n))
        self.qd = np.empty((nsteps + 1, n))
        nsamp = nsteps // sub + 1
        self.u_sample = np.empty((nsamp, n))
        self.guarded = np.zeros(nsamp, dtype=bool)
        self.flags = np.zeros((nsamp, n), dtype=bool)
        self.qdd, self.u_cmd, self.u_sat, self.tau, self.z, self.alpha1 = (
            np.full((nlog, n), np.nan) for _ in range(6))
        self.xhat = np.full((nlog, 3 * n), np.nan)


def _loop(arm: MujocoPlant, ctrl, rec: _Records, nsteps: int, sub: int, log_every: int,
          noise_tab: np.ndarray, hold_steps: int, enc_p: np.ndarray | None = None):
    """The fixed-rate loop: controller sample every ``sub`` steps, MuJoCo RK4 at each step.

    Returns ``(last step, status, fail_step, fail_index, samples, logged rows)``; a
    controller failure stops the loop at its step (status 3: non-finite command, 2: the
    observer's nominal mass matrix not positive definite).
    """
    mujoco = mujoco_module()

    n = ctrl.n
    dt = arm.dt
    m, d = arm.model, arm.data
    qpos, qvel, qacc = arm.qpos, arm.qvel, arm.qacc
    tau, b, c, psi, qfrc = arm.tau, arm.b, arm.c, arm.psi, arm._qfrc
    xhat, ucmd, z, alpha, gflags = ctrl.xhat, ctrl.u_cmd, ctrl.z, ctrl.alpha1, ctrl.guard_flags
    step, forward, rk4 = ctrl.step, mujoco.mj_forward, mujoco.mj_RungeKutta
    Q, QD, U = rec.q, rec.qd, rec.u_sample
    # piecewise-constant inputs: the steps where the force or the efficiency switches
    onset_step = (_events([arm.onset], dt, nsteps) or [nsteps + 1])[0]
    events = sorted(set(_events(arm.force_times, dt, nsteps)) | {onset_step})
    kappa = np.ones(n) if onset_step > 0 else arm.kappa.copy()
    ev_i = 0
    next_ev = events[0] if events else -1
    y = np.empty(n)
    usat = np.zeros(n)
    s = li = 0  # samples taken, logged rows
    k = 0
    for k in range(nsteps + 1):
        Q[k] = qpos
        QD[k] = qvel
        if k == next_ev:
            arm.set_force(arm.force_at(k * dt))
            kappa = arm.kappa_at(k * dt).copy()
            ev_i += 1
            next_ev = events[ev_i] if ev_i < len(events) else -1
        logging = k % log_every == 0
        if k % sub == 0:
            if enc_p is None:
                np.add(qpos, noise_tab[k // hold_steps], out=y)
            else:  # the encoders, as in the native loop (ftoc.sensors.measure)
                measure(enc_p, qpos, noise_tab[k // hold_steps], y)
            if logging:
                rec.xhat[li] = xhat  # the observer state at t_k, before its update
            g0 = ctrl.guarded_steps
            try:
                step(k * dt, y, qvel, out=usat)  # into the held buffer: no allocation
            except RuntimeError:
                bad = ~np.isfinite(ucmd)
                return k, (3 if bad.any() else 2), k, (int(np.argmax(bad)) if bad.any()
                                                       else -1), s, li
            U[s] = ucmd
            if ctrl.guarded_steps != g0:  # (no flag is set otherwise)
                rec.guarded[s] = True
                rec.flags[s] = gflags
            s += 1
        _joint_forces(kappa, usat, b, c, psi, qvel, tau, qfrc)
        forward(m, d)  # q'' at t_k: the first RK4 stage, and the logged acceleration
        if logging:
            rec.qdd[li] = qacc
            rec.u_cmd[li] = ucmd
            rec.u_sat[li] = usat
            rec.tau[li] = tau
            rec.z[li] = z
            rec.alpha1[li] = alpha
            li += 1
        if k == nsteps:
            break
        rk4(m, d, 4)
    return k, STATUS_OK, -1, -1, s, li


def run(scenario: Scenario, *, friction: str = "damping") -> RawRun:
    """Run a scenario with MuJoCo as the plant (the engine contract of :mod:`ftoc.engines`).

    The controller runs through :class:`~ftoc.stepping.SteppingController` at the scenario's
    sample period (zero-order hold); ``timing = "continuous"`` runs it at every step ``dt``
    (MuJoCo can only run a sampled controller).  Signals and metrics are those of
    :mod:`ftoc.engines.native` (same keys, same definitions and RMS window); ``delta``
    and ``x3`` use MuJoCo's acceleration at the step start with the nominal model.  The
    metrics add ``engine``, ``mujoco_version``, ``friction_mode`` and ``controller_period``.

    Parameters
    ----------
    scenario : Scenario
        Any scenario the native engine runs (Arm3 or URDF true robot).
    friction : {"damping", "applied"}
        See :class:`MujocoPlant`.

    Returns
    -------
    RawRun
        The log and statistics (a non-finite state or command stops the run; the status says
        so, and :func:`ftoc.simulate` raises or returns the partial result).
    """
    mujoco = mujoco_module()
    from ftoc.stepping import SteppingController

    sc = scenario
    _check_sim(sc)
    # the shared validation, noise table, initial state and log layout
    pr = prepare(sc)
    mdl = pr.model
    log = pr.new_log()
    tb = pr.timebase
    nsteps, dt, log_every = tb.nsteps, tb.dt, pr.log_every
    noise_tab, hold_steps, x0 = mdl.noise, pr.hold_steps, pr.x0
    sub = tb.controller_steps  # continuous timing: the controller samples at every step
    n = sc.robot.n
    if pr.delay_steps % sub:
        raise ScenarioError(f"sim.delay = {sc.sim.delay} samples is not a whole number of "
                            f"samples, which the MuJoCo engine needs (its controller is a "
                            f"SteppingController); use plant.engine = 'ftoc'", key="sim.delay")
    arm = MujocoPlant(sc.plant, dt, friction=friction)
    ctrl = SteppingController(sc.controller, sc.robot, sc.reference, sc.funnel,
                              sample_period=tb.controller_period, saturation=arm.umax,
                              delay=pr.delay_steps // sub)
    arm.reset(x0[:n], x0[n:2 * n])
    # the NESO starts at the measurement (through the encoders), as in ftoc
    ctrl.reset(x0[2 * n:3 * n] if mdl.has_obs else x0[:n] + noise_tab[0])
    rec = _Records(nsteps, sub, log.shape[0], n)
    t_start = _time.perf_counter()
    enc_p = mdl.enc_p if sc.plant.encoder is not None else None
    k, status, fail_step, fail_index, nsamp, nlogged = _loop(arm, ctrl, rec, nsteps, sub,
                                                             log_every, noise_tab, hold_steps,
                                                             enc_p)
    wall = _time.perf_counter() - t_start
    # steps with statistics: 0..K-1.  A non-finite state (checked once, vectorised) stops the
    # run at the step whose integration produced it, as in the compiled loop.
    K = k if status != STATUS_OK else k + 1
    steps_done = K if status != STATUS_OK else nsteps
    finite = np.isfinite(np.hstack([rec.q[:k + 1], rec.qd[:k + 1]]))
    bad_rows = np.flatnonzero(~np.all(finite, axis=1))
    if len(bad_rows):
        r = int(bad_rows[0])
        status, fail_step, K, steps_done = 1, r - 1, r, r
        fail_index = int(np.argmin(finite[r]))
    # statistics over the steps, in the compiled loop's layout
    xd, el, eu = (np.empty((K, n)) for _ in range(3))
    _tabulate(mdl.ref_kind, mdl.ref_ip, mdl.ref_fp, mdl.ref_tab, mdl.fun_kind, mdl.fun_fp,
              mdl.fun_tab, dt, K,
              xd, el, eu)
    e = rec.q[:K] - xd
    ksamp = np.arange(K) // sub
    nsamp = min(nsamp, (K - 1) // sub + 1) if K else 0
    ucmd_k = rec.u_sample[ksamp]
    kap = np.where((np.arange(K) * dt >= arm.onset)[:, None], arm.kappa, 1.0)
    tau_k = kap * np.clip(ucmd_k, -arm.umax, arm.umax)
    stats = step_statistics(n, e, el, eu, ucmd_k, arm.umax, pr.rms_k0,
                            pr.rms_k1, np.arange(nsamp) * sub * dt, rec.guarded[:nsamp],
                            rec.flags[:nsamp], status, fail_step, fail_index, steps_done,
                            tau=tau_k, qd=rec.qd[:K], sample_steps=np.arange(nsamp) * sub,
                            met_k=tuple(int(x) for x in mdl.met_k))
    # logged signals, in the compiled loop's layout
    nrows = min(nlogged, (K - 1) // log_every + 1) if K else 0
    kl = np.arange(nrows) * log_every
    q, qd, qdd, usat = rec.q[kl], rec.qd[kl], rec.qdd[:nrows], rec.u_sat[:nrows]
    delta = np.full((nrows, n), np.nan)
    x3 = np.full((nrows, n), np.nan)
    ok = np.all(np.isfinite(qdd), axis=1)
    if np.any(ok):
        dd, xx = np.empty((int(ok.sum()), n)), np.empty((int(ok.sum()), n))
        _disturbance(mdl.nom_kind, mdl.nom_ip, mdl.nom_fp, q[ok], qd[ok], qdd[ok], usat[ok], dd, xx)
        delta[ok], x3[ok] = dd, xx
    ylog = q + noise_tab[kl // hold_steps]
    if enc_p is not None:
        for r in range(nrows):
            measure(enc_p, q[r], noise_tab[kl[r] // hold_steps], ylog[r])
    env = envelopes(kl, e, ucmd_k, tau_k)
    cols = {"q": q, "qd": qd, "y": ylog, "xd": xd[kl], **env,
            "e": e[kl], "el": el[kl], "eu": eu[kl], "u_cmd": rec.u_cmd[:nrows], "u_sat": usat,
            "tau": rec.tau[:nrows], "delta": delta, "x3": x3, "z": rec.z[:nrows],
            "alpha1": rec.alpha1[:nrows],
            "volts": usat}  # the default ideal actuator only: k_tv = 1, no limit; no chambers
    if mdl.has_obs:
        for r in range(3):
            cols[f"xhat{r + 1}"] = rec.xhat[:nrows, r * n:(r + 1) * n]
    log = log[:nrows]
    log[:, 0] = kl * dt
    for j, name in enumerate(SIGNALS):
        if name in cols:
            log[:, 1 + j * n:1 + (j + 1) * n] = cols[name]
    extra = {"engine": "mujoco", "mujoco_version": mujoco.__version__,
             "friction_mode": friction, "controller_period": tb.controller_period,
             "integrator": "rk4"}  # MuJoCo's own, at sim.dt
    if sc.sim.integrator == "auto":
        extra["integrator_requested"] = "auto"
    return RawRun(log=log, stats=stats, wall=wall, extra=extra)


def _check_sim(sc) -> None:
    """The settings MuJoCo cannot run: an error-controlled integrator (it integrates with its
    own RK4 at sim.dt) and ``sim.stop_on`` (the check lives in the native engine's drivers)."""
    if sc.sim.integrator not in ("rk4", "auto"):  # (auto is rk4 here)
        raise ScenarioError(f"sim.integrator = {sc.sim.integrator!r} cannot run with "
                            f"plant.engine = 'mujoco', which integrates with MuJoCo's RK4 at "
                            f"sim.dt; use sim.integrator = 'rk4' or plant.engine = 'ftoc'",
                            key="sim.integrator")
    if sc.sim.stop_on != "end":
        raise ScenarioError(f"sim.stop_on = {sc.sim.stop_on!r} cannot run with plant.engine = "
                            f"'mujoco'; use sim.stop_on = 'end' or plant.engine = 'ftoc'",
                            key="sim.stop_on")
