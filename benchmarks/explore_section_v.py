"""Preview of the Section V bench before the wiring: SteppingController + actuator + encoder.

Not the simulator: a stand-alone closed loop that uses the building blocks of
docs/digital.md (``ftoc.discrete``, ``ftoc.sensors``, ``ftoc.actuators``) around
:class:`ftoc.SteppingController`, with the arm and its friction integrated by RK4 at dt
together with the actuator state (the command held over each sample).  The NESO is stepped
by ``neso_step`` in place of the stepping controller's own Euler step.

    PYTHONPATH=src python benchmarks/explore_section_v.py --actuator hydraulic --disc zoh
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np
from numba import njit

from ftoc import SteppingController
from ftoc.actuators import (
    HydraulicActuator,
    IdealActuator,
    LagActuator,
    actuator_derivative,
    actuator_limit,
)
from ftoc.controllers import BC
from ftoc.discrete import ObserverDiscretisation, neso_step, new_work
from ftoc.robots.model import cholesky_solve, robot_dynamics
from ftoc.scenario import load_scenario
from ftoc.sensors import Encoder, measure


@njit(cache=False)
def _advance(nsub, dt, rk, rip, rfp, fb, fc, fpsi, akind, ap, X, volts, K, Xs, M, C, G, L,
             rhs, qdd, tau, dxa, q, qd):
    """nsub RK4 steps of [q, qd, xa] with the volts held (the actuator state's limits
    applied after each step, as in the engines)."""
    n = q.shape[0]
    nx = X.shape[0]
    for _ in range(nsub):
        for s in range(4):
            c = 0.0 if s == 0 else (1.0 if s == 3 else 0.5)
            for i in range(nx):
                Xs[i] = X[i] + c * dt * K[s - 1, i] if s > 0 else X[i]
            for i in range(n):
                q[i] = Xs[i]
                qd[i] = Xs[n + i]
            actuator_derivative(akind, ap, Xs[2 * n:], volts, q, qd, dxa, tau)
            robot_dynamics(rk, rip, rfp, q, qd, M, C, G)
            for i in range(n):
                r = tau[i] - G[i] - fb[i] * qd[i] - fc[i] * math.tanh(qd[i] / fpsi[i])
                for j in range(n):
                    r -= C[i, j] * qd[j]
                rhs[i] = r
            cholesky_solve(M, rhs, L, qdd)
            for i in range(n):
                K[s, i] = qd[i]
                K[s, n + i] = qdd[i]
            for i in range(nx - 2 * n):
                K[s, 2 * n + i] = dxa[i]
        for i in range(nx):
            X[i] += dt / 6.0 * (K[0, i] + 2.0 * K[1, i] + 2.0 * K[2, i] + K[3, i])
        actuator_limit(akind, ap, X[2 * n:])  # the spool's stops, the cavitation floor


def run(actuator: str = "hydraulic", disc: str = "euler", rate: int = 1, encoder: bool = True,
        controller: str = "proposed", duration: float = 20.0, ts: float = 1e-3,
        dt: float = 1e-4, gain_scale: float = 1.0, gamma: float | None = None,
        kp: float = 20.0) -> dict:
    sc = load_scenario("scenarios/paper_experiment.toml")
    c = sc.controller
    obs = c.observer if gamma is None else dataclasses.replace(c.observer, gamma=gamma)
    c = dataclasses.replace(c, K10=np.asarray(c.K10) * gain_scale,
                            K11=np.asarray(c.K11) * gain_scale,
                            K20=np.asarray(c.K20) * gain_scale,
                            K21=np.asarray(c.K21) * gain_scale, observer=obs)
    sc = dataclasses.replace(sc, controller=c)
    n = 3
    hyd = HydraulicActuator()
    ktv = np.asarray(sc.plant.saturation, float) / 10.0  # N.m/V: the limit over 10 V
    act = {"hydraulic": hyd, "lag": LagActuator(torque_per_volt=ktv),
           "ideal": IdealActuator(torque_per_volt=ktv, volt_limit=10.0)}[actuator]
    ap = act.compile(n)
    ktv_assumed = ap[:n].copy()  # the ktv block
    ctrl = sc.controller if controller in ("proposed", "p") else BC()
    sat = np.asarray(sc.plant.saturation, float)
    sc_ctrl = SteppingController(ctrl, sc.robot, sc.reference, sc.funnel, sample_period=ts,
                                 saturation=sat)
    ep = Encoder(counts_per_rev=20000 if encoder else math.inf).compile(n)
    has_obs = ctrl.has_observer
    op = ctrl.observer_params(n) if has_obs else None
    dp = ObserverDiscretisation(disc, rate).compile(op, n, ts) if has_obs else None
    rob = sc.plant.robot
    fb, fc, fpsi = sc.plant.friction.arrays(n)
    q0 = np.asarray(sc.q0, float)
    X = np.concatenate([q0, np.zeros(n), act.initial_state(n)])
    nx = X.shape[0]
    K, Xs = np.zeros((4, nx)), np.zeros(nx)
    M, C, L = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    G, rhs, qdd, tau, q, qd, v, acc = (np.zeros(n) for _ in range(8))
    dxa = np.zeros(max(nx - 2 * n, 1))
    work = new_work(n)
    y = np.zeros(n)
    volts = np.zeros(n)
    nsub = int(round(ts / dt))
    steps = int(round(duration / ts))
    measure(ep, q0, np.zeros(n), y)
    sc_ctrl.reset(y)
    err = np.zeros((steps, n))
    tt = np.arange(steps) * ts
    xds = sc.reference.evaluate(tt)[:, 0, :]
    ebar = sc.funnel.bounds(tt, n)[:, 3, 0]
    us = np.zeros((steps, n))
    pmin, pmax = np.inf, -np.inf
    for k in range(steps):
        t = k * ts
        measure(ep, X[:n], np.zeros(n), y)
        xh0 = sc_ctrl.xhat.copy()
        u = sc_ctrl.step(t, y, X[n:2 * n])
        if controller == "p":  # a plain proportional position servo in volts (flow control)
            u = np.clip(kp * (xds[k] - y) * ktv_assumed, -sat, sat)
        if has_obs:  # replace the controller's Euler step by the chosen discretisation
            xh = xh0
            d = sc_ctrl._data
            neso_step(dp, op, y, xh, u, rob.kind, rob.iparams, rob.fparams, True, d.M0, d.C0,
                      d.G0, v, L, rhs, acc, work)
            sc_ctrl.xhat[:] = xh
        volts[:] = np.clip(u / ktv_assumed, -10, 10)
        err[k] = X[:n] - xds[k]
        us[k] = volts
        if actuator == "hydraulic":
            pmin, pmax = min(pmin, X[2 * n + 2 * n:].min()), max(pmax, X[2 * n + 2 * n:].max())
        if not np.all(np.isfinite(X)):
            break
        _advance(nsub, dt, rob.kind, rob.iparams, rob.fparams, fb, fc, fpsi, act.kind, ap, X,
                 volts, K, Xs, M, C, G, L, rhs, qdd, tau, dxa, q, qd)
    win = tt >= 0.1
    late = tt >= duration / 2
    ratio = np.abs(err) / ebar[:, None]
    return {"rms_deg": np.degrees(np.sqrt(np.mean(err[win] ** 2, axis=0))),
            "max_over_bound": ratio.max(axis=0),
            "final_abs_deg": np.degrees(np.abs(err[late]).max(axis=0)),
            "sat_frac": (np.abs(us) >= 10 - 1e-9).mean(axis=0),
            "pressure_bar": np.array([pmin, pmax]) / 1e5,
            "finite": bool(np.all(np.isfinite(X)))}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--actuator", default="hydraulic")
    p.add_argument("--disc", default="euler")
    p.add_argument("--rate", type=int, default=1)
    p.add_argument("--no-encoder", action="store_true")
    p.add_argument("--controller", default="proposed", help="proposed, bc or p")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--ts", type=float, default=1e-3)
    p.add_argument("--gain-scale", type=float, default=1.0)
    p.add_argument("--gamma", type=float, default=None)
    p.add_argument("--kp", type=float, default=20.0, help="V/rad of --controller p")
    a = p.parse_args()
    r = run(a.actuator, a.disc, a.rate, not a.no_encoder, a.controller, a.duration, a.ts,
            gain_scale=a.gain_scale, gamma=a.gamma, kp=a.kp)
    for k, v in r.items():
        print(f"{k:15s} {np.round(v, 4) if not isinstance(v, bool) else v}")


if __name__ == "__main__":
    main()
