"""Scoring a design on the uncertainty set: its objective(s), its constraints and its
verdict (:func:`evaluate_samples`), and what a tuning found (:class:`TuneResult`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np

from ftoc._files import json_safe
from ftoc.studies.points import apply_params, base_doc, get_key
from ftoc.tuning.spec import TuneSpec

__all__ = ["FAIL_VALUE", "FAIL_RATIO", "Evaluation", "evaluate_samples", "joint_max",
           "TuneResult", "design_doc", "pareto_front", "parameter_value", "STAT_METRICS"]

#: the metrics summarised in :attr:`Evaluation.stats` (and report.md)
STAT_METRICS = ("rms", "peak_u", "saturation_fraction", "max_abs_error", "command_change_rms",
                "saturation_after_startup", "command_reversal_fraction",
                "command_change_max")

#: objective value of a sample whose run did not finish (diverged, or raised)
FAIL_VALUE = 1e6
#: worst ratio max |e|/bound of a sample whose run did not finish with a finite ratio
FAIL_RATIO = 1e6


@dataclass
class Evaluation:
    """The score of one design on the uncertainty set.

    Attributes
    ----------
    values : list of float
        The objective(s) (finite: a sample that did not finish counts :data:`FAIL_VALUE`).
    constraints : dict
        Name -> value, feasible when <= 0: ``inside`` is ``worst_ratio - 1``, the others
        ``worst / limit - 1`` (``saturation_fraction`` and ``saturation_after_startup``:
        ``worst - limit``); a sample that did not finish breaks every one.
    worst_ratio : float
        The largest max |e|/bound over samples and joints (finite: :data:`FAIL_RATIO` for a
        sample that did not finish without a finite ratio).
    n, inside, diverged, errors : int
        Samples run, samples inside their bounds for the whole run, diverged, raised.
    stats : dict
        ``rms_max``, ``rms_q95``, ``peak_u_max``, ``peak_u_q95``, ``saturation_fraction_max``,
        ``command_change_rms_max``, ``command_change_max_max``,
        ``saturation_after_startup_max`` and the others of
        :data:`STAT_METRICS` (when recorded): over the finished samples, largest joint per
        sample.
    verdicts : list of [bool, bool]
        Per sample, in sample order: inside its bounds, and implementable (inside and within
        the implementability limits); the paired comparison of two designs on the same
        samples (McNemar's test, ``report.md``) reads them.
    screened : bool
        True for a trial that failed ``tune.screen`` (only the screening samples ran: its
        worst ratio is a lower bound of the one over all samples).
    """

    values: list
    constraints: dict
    worst_ratio: float
    n: int
    inside: int
    diverged: int
    errors: int
    stats: dict
    screened: bool = False
    verdicts: list = field(default_factory=list)

    @property
    def feasible(self) -> bool:
        """All constraints hold (<= 0)."""
        return all(v <= 0 for v in self.constraints.values())

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["feasible"] = self.feasible
        return json_safe(d)


def joint_max(metrics: Mapping | None, name: str) -> float:
    """The largest joint's value of metric ``name`` of a sample (nan when not recorded)."""
    if metrics is None or metrics.get(name) is None:
        return math.nan
    v = metrics[name]
    vals = [float(x) for x in (v if isinstance(v, list) else [v])]
    vals = [x for x in vals if x is not None]
    return max(vals) if vals else math.nan


def evaluate_samples(outcomes: Sequence[Mapping], spec: TuneSpec,
                     params: Mapping[str, float] | None = None) -> Evaluation:
    """Score a design from the outcomes of its samples (:func:`ftoc.studies.outcome.
    run_point` results, or store rows), in sample order; ``params``: the design's tuned
    values (an objective on a tuned parameter reads them; missing: the base scenario's)."""
    obj, cons = spec.objective, spec.constraints
    skip = obj.replaced()
    n = len(outcomes)
    ok = [o for o in outcomes if o.get("status") == "ok"]
    diverged = sum(o.get("status") == "diverged" for o in outcomes)
    errors = sum(o.get("status") not in ("ok", "diverged") for o in outcomes)
    limits = spec.limits()
    ratios, inside, verdicts = [], 0, []
    for o in outcomes:
        m = o.get("metrics")
        r = joint_max(m, "max_error_over_bound")
        ins = impl = False
        if o.get("status") != "ok":
            r = r if math.isfinite(r) and r > 1.0 else FAIL_RATIO
        elif max(cast(Mapping, m)["violation_time"]) == 0.0:  # a finished run has metrics
            inside += 1
            ins = True
            impl = bool(limits.holds(cast(Mapping, m)))
        ratios.append(r)
        verdicts.append([ins, impl])
    worst_ratio = float(max(ratios)) if ratios else FAIL_RATIO

    def per_sample(name: str) -> list[float]:
        out = []
        for o in outcomes:
            v = joint_max(o.get("metrics"), name) if o.get("status") == "ok" else math.nan
            out.append(v if math.isfinite(v) else FAIL_VALUE)
        return out

    def value(name: str) -> float:
        kind = obj.kind(name)
        if kind == "probability":
            k = 0 if name == "p_inside" else 1
            return sum(bool(v[k]) for v in verdicts) / n if n else 0.0
        if kind == "parameter":
            return parameter_value(spec, name, params)
        return obj.reduce(per_sample(name))

    values = [value(name) for name in obj.names]
    constraints: dict[str, float] = {}
    if cons.inside and "inside" not in skip:
        constraints["inside"] = worst_ratio - 1.0 if inside < n else min(worst_ratio - 1.0,
                                                                           0.0)
        if inside < n and constraints["inside"] <= 0:  # outside for a moment, ratio ~ 1
            constraints["inside"] = 1e-12
    if cons.peak_u is not None and "peak_u" not in skip:
        constraints["peak_u"] = max(per_sample("peak_u")) / spec.saturation() - 1.0
    if cons.saturation_fraction is not None and "saturation_fraction" not in skip:
        constraints["saturation_fraction"] = (max(per_sample("saturation_fraction"))
                                              - cons.saturation_fraction)
    margins = [limits.margins(o["metrics"]) if o.get("status") == "ok" else None
               for o in outcomes]
    for name in ("command_change_rms", "saturation_after_startup", "command_change_max"):
        if getattr(limits, name) is None or name in skip:
            continue
        vals = [FAIL_VALUE if mg is None or not math.isfinite(mg.get(name, math.nan))
                else mg[name] for mg in margins]
        constraints[name] = max(vals) if vals else 0.0
    stats = {}
    for name in STAT_METRICS:
        vals = [joint_max(o.get("metrics"), name) for o in ok]
        vals = [v for v in vals if math.isfinite(v)]
        if vals:
            stats[f"{name}_max"] = float(np.max(vals))
            stats[f"{name}_q95"] = float(np.quantile(vals, 0.95))
    return Evaluation(values=values, constraints=constraints, worst_ratio=worst_ratio, n=n,
                      inside=inside, diverged=diverged, errors=errors, stats=stats,
                      verdicts=verdicts)


def parameter_value(spec: TuneSpec, key: str, params: Mapping[str, float] | None) -> float:
    """A design's value of tuned key ``key``: ``params[key]``, else the base scenario's
    (with ``[set]``; the largest entry of a per-joint list)."""
    if params is not None and key in params:
        return float(params[key])
    v = get_key(base_doc(spec.study), key)
    return float(max(v)) if isinstance(v, list) else float(v)


@dataclass
class TuneResult:
    """What :func:`run_tuning` found.

    ``best``: the best feasible trial (``None`` if none), as ``{"number", "params",
    "evaluation"}``; ``baseline``: the base design's evaluation; ``trials``: every trial in
    order; ``front``: the Pareto front (Pareto mode), feasible trials only; ``files``: the
    files written.
    """

    out_dir: Path
    best: dict | None
    baseline: Evaluation
    trials: list
    front: list = field(default_factory=list)
    files: list = field(default_factory=list)
    elapsed: float = 0.0
    ran: int = 0


def design_doc(spec: TuneSpec, params: Mapping[str, float]) -> dict:
    """The scenario dict of a design: the base with ``[set]`` and the tuned values."""
    return apply_params(base_doc(spec.study), dict(params))


def pareto_front(trials: Sequence[Mapping], directions: Sequence[str] | None = None) -> list:
    """The trials no other trial dominates (no worse in every objective, better in one;
    ``directions``: ``"minimize"`` (default) or ``"maximize"`` per objective), sorted by
    the first objective (best first), then the next ones."""
    vals = [tuple(r["evaluation"]["values"]) for r in trials]
    if not vals:
        return []
    sign = [(-1.0 if d == "maximize" else 1.0) for d in (directions or ["minimize"]
                                                          * len(vals[0]))]
    keys = [tuple(s * x for s, x in zip(sign, v, strict=True)) for v in vals]
    front = []
    for i, v in enumerate(keys):
        dominated = any(all(w[k] <= v[k] for k in range(len(v))) and w != v
                        for j, w in enumerate(keys) if j != i)
        if not dominated:
            front.append((v, trials[i]))
    return [r for _, r in sorted(front, key=lambda x: x[0])]
