"""Verify generated C against the kernels: the replay of a run, and the software in the loop.

Two oracles, both on the scenario's own configuration:

* :func:`replay`: the compiled controller is driven with the measurements (y, qd) of a
  sampled ``simulate`` run logged at every sample (:func:`logged_at_every_sample`), and its
  commands are compared with the run's at every sample.  This isolates the controller: the
  same inputs, so any difference is the C's or the kernels' arithmetic.
* :func:`software_in_the_loop`: the compiled controller (loaded with ctypes) closes the loop
  on ftoc's own plant.  The native engine runs in sample-long chunks with the timing
  ``TIMING_EXTERNAL`` (:func:`ftoc.engines.stage.take_sample`): at each sample this module
  measures the plant (the same :func:`ftoc.sensors.measure` and noise table), calls
  ``ftoc_step``, and hands its command, guard flags and observer state to the loop.  The
  plant, its integration, the statistics and the log are the engine's, so the metrics must
  equal those of the native run.

:func:`check` runs both (``ftoc codegen --check``); the tolerance is 1e-9 relative, or
1e-9 N.m absolute for commands below 1 N.m (:data:`RTOL`).
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ftoc._jit import Kind, kind_tag
from ftoc.codegen.build import Controller, shared_library
from ftoc.codegen.emit import Generated
from ftoc.config import Scenario
from ftoc.engines.native import entry, start
from ftoc.loop import (
    PROG_FAIL_INDEX,
    PROG_FAIL_STEP,
    PROG_LOGGED,
    PROG_STATUS,
    TIMING_EXTERNAL,
    prepare,
)
from ftoc.record import PD_NOMINAL
from ftoc.result import Result
from ftoc.run import simulate
from ftoc.sensors import measure

#: the agreement asked of the C: relative, with commands below 1 N.m compared absolutely
RTOL = 1e-9
#: ftoc_step's status codes (ftoc_controller.h)
FTOC_OK, FTOC_GUARDED, FTOC_ERR_INPUT, FTOC_ERR_NONFINITE, FTOC_ERR_SINGULAR = range(5)
#: the metrics compared by :func:`compare_metrics` (the numerical ones; not the timings)
METRICS = ("status_code", "rms", "max_abs_error", "violation_time", "max_error_over_bound",
           "peak_u_cmd", "peak_u_applied", "saturation_fraction", "guarded_evaluations",
           "guarded_evaluations_per_joint", "first_guard_time", "controller_evaluations",
           "steps", "end_time")


def logged_at_every_sample(sc: Scenario) -> Scenario:
    """The scenario with ``sim.log_every`` = one sample period (a row per sample)."""
    nsteps, sub = sc.sim.validate()
    return sc.with_(sim=dataclasses.replace(sc.sim, log_every=int(sub)))


@dataclass
class Replay:
    """The replay's outcome: the largest error of the raw and saturated commands,
    ``|u_C - u| / max(|u|, 1 N.m)``, where it was, and how many samples."""

    samples: int
    max_error: float
    max_error_sat: float
    worst_time: float
    worst_joint: int
    statuses: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.max_error <= RTOL and self.max_error_sat <= RTOL


def replay(ctrl: Controller, res: Result) -> Replay:
    """Drive ``ctrl`` with the logged measurements of the sampled run ``res`` (a row per
    sample) and compare its commands with the run's at every sample."""
    sig = res.signals
    t, y, qd = sig["t"], sig["y"], sig["qd"]
    ucmd, usat = sig["u_cmd"], sig["u_sat"]
    ctrl.reset(y[0])
    uc = ctrl.view("u_cmd")
    worst = worst_sat = 0.0
    wt, wj = 0.0, -1
    statuses: dict[int, int] = {}
    needs_qd = ctrl.gen.needs_velocity
    for k in range(len(t)):
        st = ctrl.step(float(t[k]), y[k], qd[k] if needs_qd else None)
        statuses[st] = statuses.get(st, 0) + 1
        if st >= FTOC_ERR_INPUT:
            worst = worst_sat = math.inf
            wt, wj = float(t[k]), -1
            break
        e = np.abs(uc - ucmd[k]) / np.maximum(np.abs(ucmd[k]), 1.0)
        es = np.abs(ctrl.u - usat[k]) / np.maximum(np.abs(usat[k]), 1.0)
        j = int(np.argmax(e))
        if e[j] > worst:
            worst, wt, wj = float(e[j]), float(t[k]), j
        worst_sat = max(worst_sat, float(es.max()))
    return Replay(samples=len(t), max_error=worst, max_error_sat=worst_sat, worst_time=wt,
                  worst_joint=wj, statuses=statuses)


def software_in_the_loop(sc: Scenario, ctrl: Controller) -> Result:
    """The closed loop of ``sc`` on ftoc's plant with the compiled controller ``ctrl``.

    The result is built as :func:`ftoc.run.simulate` builds it (``Result.from_run``), its
    metrics directly comparable with the native run's.
    """
    pr = prepare(sc)
    if pr.integrator != "rk4":
        raise ValueError(f"sim.integrator = {pr.integrator!r}: the software-in-the-loop run "
                         f"uses the rk4 loop (set sim.integrator = 'rk4')")
    # the external timing, a tag if the model's timing is one (ftoc.loop.kind_mode)
    tag: Callable[[int], Any] = kind_tag if isinstance(pr.model.timing, Kind) else int
    model = pr.model._replace(timing=tag(TIMING_EXTERNAL), delay_steps=0)
    pr = dataclasses.replace(pr, model=model, delay_steps=0)
    d, log, stats = start(pr)
    run = entry(pr, d, log, stats)
    n, sub, nsteps, dt = pr.n, pr.sub, pr.nsteps, pr.dt
    X = d.X
    q = np.empty(n)
    y = np.empty(n)
    enc, noise = model.enc_p, model.noise
    q[:] = X[:n]
    measure(enc, q, noise[0], y)
    ctrl.reset(y)
    uc, z, alpha, guard = (ctrl.view(k) for k in ("u_cmd", "z", "alpha1", "guard"))
    xhat = ctrl.view("xhat") if ctrl.gen.has_observer else None
    k = 0
    t0 = time.perf_counter()
    while k <= nsteps:
        q[:] = X[:n]
        measure(enc, q, noise[k // pr.hold_steps], y)
        st = ctrl.step(k * dt, y, X[n:2 * n])
        if st >= FTOC_ERR_INPUT:  # the controller failed: the run stops here, as natively
            d.prog[PROG_STATUS] = 2 if st == FTOC_ERR_SINGULAR else 3
            d.prog[PROG_FAIL_STEP] = k
            d.prog[PROG_FAIL_INDEX] = PD_NOMINAL if st == FTOC_ERR_SINGULAR else -1
            run(d, log, stats, 0)  # writes the status into the statistics
            break
        d.ucmd_hold[:] = uc
        d.usat_hold[:] = ctrl.u
        d.gflag[:] = guard != 0
        d.z[:] = z
        d.alpha[:] = alpha
        if xhat is not None:
            d.xh[:] = xhat
        k1 = min(k + sub, nsteps + 1)
        run(d, log, stats, k1 - k)
        if d.prog[PROG_STATUS] != 0:
            break
        k = k1
    wall = time.perf_counter() - t0
    res = Result.from_run(sc, log[: int(d.prog[PROG_LOGGED])], stats, wall)
    res.metrics.update({"engine": "ftoc", "controller_code": "C (ctypes)"})
    return res


def _flat(v) -> list[float]:
    return [float(x) for x in np.atleast_1d(np.asarray(v, dtype=float)).ravel()]


def compare_metrics(a: dict, b: dict, rtol: float = RTOL) -> list[tuple[str, float, bool]]:
    """Per metric of :data:`METRICS`: (name, largest relative difference, within ``rtol``).

    Relative to the larger magnitude (two zeros, or two NaNs, agree)."""
    out = []
    for key in METRICS:
        xa, xb = _flat(a.get(key, math.nan)), _flat(b.get(key, math.nan))
        if len(xa) != len(xb):
            out.append((key, math.inf, False))
            continue
        worst = 0.0
        for u, v in zip(xa, xb, strict=True):
            if math.isnan(u) and math.isnan(v) or u == v:
                continue
            scale = max(abs(u), abs(v))
            worst = max(worst, abs(u - v) / scale if scale > 0 else math.inf)
        out.append((key, worst, worst <= rtol))
    return out


@dataclass
class CheckReport:
    """What ``check`` found: the replay (``replay``), the metrics compared (``metrics``: a list
    of (name, largest relative difference, within tolerance)), the native and the
    software-in-the-loop results; ``ok`` when both oracles agree within 1e-9."""

    replay: Replay
    metrics: list
    native: Result
    sil: Result
    seconds: float

    @property
    def ok(self) -> bool:
        return self.replay.ok and all(ok for _, _, ok in self.metrics)

    def lines(self) -> list[str]:
        r = self.replay
        sts = ", ".join(f"{k}: {v}" for k, v in sorted(r.statuses.items()))
        out = [f"replay of the sampled run, {r.samples} samples: largest command error "
               f"{r.max_error:.3g} (saturated {r.max_error_sat:.3g}) of |u| or 1 N.m"
               + (f", at t = {r.worst_time:.6g} s, joint {r.worst_joint + 1}"
                  if r.max_error > 0 else "") + f" (statuses {sts}) "
               + ("ok" if r.ok else f"FAILED (tolerance {RTOL:g})"),
               "software in the loop on ftoc's plant, metrics against the native run:"]
        for key, rel, ok in self.metrics:
            out.append(f"  {key:<30} {rel:10.3g}  {'ok' if ok else 'FAILED'}")
        return out


def check(sc: Scenario, gen: Generated, code_dir: Path, *, cc: str | None = None
          ) -> CheckReport:
    """Verify generated C against the kernels: the replay and the software in the loop.

    Parameters
    ----------
    sc : the (sampled) scenario the code was generated from; its duration is the runs'.
    gen : what ``generate`` made of ``sc``.
    code_dir : the folder holding ``ftoc_controller.c`` and ``.h`` (compiled as they are).
    cc : the C compiler (default: ``$CC``, else ``cc``, ``gcc`` or ``clang``).

    Returns
    -------
    CheckReport
        The replay's largest command error and every metric's difference; ``ok`` when both
        are within 1e-9.

    Notes
    -----
    The plant is ftoc's own (the scenario's ``plant.engine`` is not used).
    """
    t0 = time.perf_counter()
    sc = sc.with_(plant=dataclasses.replace(sc.plant, engine="ftoc"))
    native = simulate(logged_at_every_sample(sc), raise_on_failure=False)
    with tempfile.TemporaryDirectory(prefix="ftoc-codegen-") as tmp:
        lib = shared_library(Path(code_dir), Path(tmp) / "libftoc_controller.so", cc=cc)
        ctrl = Controller(lib, gen)
        rep = replay(ctrl, native)
        sil = software_in_the_loop(sc, ctrl)
    # the native run's statistics do not depend on log_every: one run serves both oracles
    metrics = compare_metrics(native.metrics, sil.metrics)
    return CheckReport(replay=rep, metrics=metrics, native=native, sil=sil,
                       seconds=time.perf_counter() - t0)
