"""Tuning: search controller (or any scenario) parameters for the smallest tracking error.

    from ftoc.tuning import tune
    best = tune(scenario, {"controller.observer.gamma": (50.0, 3000.0)})
    best.point, best.value, best.metrics

Parameters are dotted scenario keys (as :mod:`ftoc.studies` uses them) with an interval
``(low, high)``, both > 0; the search runs in log space (gains and bandwidths span decades).
The objective is a function of a run's metrics (default: the largest per-joint RMS); a point
whose run leaves the bounds (``require_inside``) or stops on numerical trouble is infeasible
and scores ``inf``.  One parameter: bounded Brent search (``minimize_scalar``); several:
bounded Powell.  Every evaluation is kept in ``history``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from ftoc._files import json_safe
from ftoc.config import Scenario
from ftoc.studies.execute import run_point
from ftoc.studies.points import set_key


def _run_point(doc: dict) -> dict:
    """Run one scenario dict (:func:`ftoc.studies.execute.run_point`); its metrics."""
    out = run_point(doc, metrics=("rms", "violation_time", "max_error_over_bound",
                                  "max_abs_error", "peak_u", "saturation_fraction"))
    if out["status"] == "error":
        raise ValueError(f"tune: a run raised: {out['error']}")
    return out["metrics"]


OBJECTIVES: dict[str, Callable[[dict], float]] = {
    "max_rms": lambda m: max(m["rms"]),
    "sum_rms": lambda m: sum(m["rms"]),
}


@dataclass
class TuneResult:
    """The best point found, its objective value and metrics, and every evaluation."""

    point: dict
    value: float
    metrics: dict
    history: list[tuple[dict, float]] = field(default_factory=list)

    @property
    def evaluations(self) -> int:
        return len(self.history)


def tune(scenario: Scenario | Mapping, params: Mapping[str, tuple[float, float]],
         objective: str | Callable[[dict], float] = "max_rms", *, require_inside: bool = True,
         maxiter: int = 40, xatol: float = 0.01) -> TuneResult:
    """Minimise ``objective`` over the box ``params`` (see the module docstring).

    ``xatol`` is the tolerance in log10 units (0.01: about 2.3 % of the parameter).
    """
    from ftoc.scenario import scenario_from_dict

    if isinstance(objective, str):
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {sorted(OBJECTIVES)} or a callable, "
                             f"got {objective!r}")
        objective = OBJECTIVES[objective]
    if not params:
        raise ValueError("tune needs at least one parameter")
    keys = list(params)
    lo = np.empty(len(keys))
    hi = np.empty(len(keys))
    for i, k in enumerate(keys):
        a, b = params[k]
        if not (math.isfinite(a) and math.isfinite(b) and 0 < a < b):
            raise ValueError(f"tune parameter '{k}' needs 0 < low < high, got ({a}, {b})")
        lo[i], hi[i] = math.log10(a), math.log10(b)
    base = scenario.to_dict() if isinstance(scenario, Scenario) else dict(scenario)
    base = json.loads(json.dumps(json_safe(base)))
    for k in keys:  # the keys must exist and take a number: fail before any run
        scenario_from_dict(set_key(base, k, float(params[k][0])))

    history: list[tuple[dict, float]] = []
    runs: list[dict] = []  # metrics of history[i]
    cache: dict[tuple, float] = {}

    def evaluate(x) -> float:
        x = np.asarray(x, dtype=float).reshape(-1)
        point = {k: float(10.0 ** x[i]) for i, k in enumerate(keys)}
        key = tuple(round(v, 12) for v in x)
        if key in cache:
            return cache[key]
        doc = base
        for k, v in point.items():
            doc = set_key(doc, k, v)
        m = _run_point(doc)
        feasible = m["status"] == "ok" and (not require_inside or max(m["violation_time"]) == 0)
        val = float(objective(m)) if feasible else math.inf
        cache[key] = val
        history.append((point, val))
        runs.append(m)
        return val

    if len(keys) == 1:
        res = minimize_scalar(lambda x: evaluate([x]), bounds=(lo[0], hi[0]), method="bounded",
                              options={"xatol": xatol, "maxiter": maxiter})
        x_best = np.array([res.x])
    else:
        x0 = 0.5 * (lo + hi)
        res = minimize(evaluate, x0, method="Powell", bounds=list(zip(lo, hi, strict=True)),
                       options={"xtol": xatol, "maxiter": maxiter})
        x_best = np.asarray(res.x)
    evaluate(x_best)
    best = min(range(len(history)), key=lambda i: history[i][1])
    if not math.isfinite(history[best][1]):
        raise ValueError("tune found no feasible point: every run left the bounds or failed")
    return TuneResult(point=history[best][0], value=history[best][1], metrics=runs[best],
                      history=history)
