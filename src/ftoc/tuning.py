"""Robust, constraint-aware controller design: ``ftoc tune`` (docs/design-tuning.md).

A tuning file (TOML) names a base scenario (or a study), the parameters to tune (dotted
scenario keys with bounds and a log or linear scale), an uncertainty set (a study's
``[random]`` and/or ``[grid]`` with a fixed seed: every candidate meets the same samples,
common random numbers), an objective (a statistic over the samples of a tracking metric)
and constraints::

    [tune]
    base = "paper_reproduction"     # or: study = "studies/quick.toml"
    trials = 40                     # candidates in all
    batch = 4                       # candidates evaluated at a time (in parallel)
    sampler = "tpe"                 # "tpe" | "cmaes" | "random"
    seed = 1

    [set]                           # fixed changes of the base, as in a study
    "sim.timing" = "sampled"

    [parameters]
    "controller.K20" = {low = 5.0, high = 200.0, scale = "log"}

    [random]                        # the uncertainty set
    samples = 50
    seed = 2022
    "plant.robot.payload" = {dist = "uniform", low = 0.0, high = 1.5}

    [objective]
    metric = "rms"                  # a per-joint metric; its largest joint value per sample
    statistic = "max"               # "max" (worst case) | "quantile" (with q) | "mean"
    effort = "peak_u"               # optional second objective: Pareto mode

    [constraints]                   # "no sample outside the bounds" always holds
    peak_u = "saturation"           # peak |u_cmd| <= the plant's limit (or a number, N.m)
    saturation_fraction = 0.05      # largest saturated fraction <= 0.05
    du_rms = 1e6                    # RMS command rate <= 1e6 N.m/s (noise sensitivity)

:func:`load_tuning` parses and checks everything (named errors) before anything runs;
:func:`run_tuning` evaluates the candidates on a Dask cluster (each candidate's samples are
points of the study engine, all candidates of a batch at once), records every sample run in
``DIR/study.sqlite`` and every candidate in the optuna study ``DIR/optuna.db``, and writes
``best.toml``, ``report.md`` and the plots.  ``resume=True`` continues an interrupted tuning
and gives the same designs as an uninterrupted one (see :func:`run_tuning`).
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import json
import math
import time
import tomllib
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ftoc._files import atomic_write, json_safe
from ftoc._optional import require
from ftoc.plots import save
from ftoc.studies.points import Point, apply_params, base_doc, cells, get_key, n_points
from ftoc.studies.spec import PER_JOINT_METRICS, StudyError, StudySpec
from ftoc.studies.study import load_study, study_from_dict

__all__ = ["TuneError", "Parameter", "Objective", "Constraints", "TuneSpec", "Evaluation",
           "TuneResult", "parse_tuning", "load_tuning", "evaluate_samples", "run_tuning",
           "design_doc", "pareto_front", "FAIL_VALUE", "FAIL_RATIO", "SAMPLERS"]

#: objective value of a sample whose run did not finish (diverged, or raised)
FAIL_VALUE = 1e6
#: worst ratio max |e|/bound of a sample whose run did not finish with a finite ratio
FAIL_RATIO = 1e6
#: the samplers of ``tune.sampler``
SAMPLERS = ("tpe", "cmaes", "random")
#: metrics every tuning records (the objective's and the constraints' come on top)
BASE_METRICS = ("rms", "max_abs_error", "violation_time", "max_error_over_bound", "peak_u",
                "saturation_fraction")
#: the constraints of ``[constraints]`` and the metric each bounds
CONSTRAINTS = {"peak_u": "peak_u", "saturation_fraction": "saturation_fraction",
               "du_rms": "du_rms"}
#: the storage file of the optuna study, and its study name
OPTUNA_DB = "optuna.db"
OPTUNA_NAME = "ftoc-tune"


class TuneError(StudyError):
    """Bad tuning input: the message names the file and the key."""


def _optuna():
    return require("optuna", "tuning", "ftoc tune")


# --- the tuning file ---------------------------------------------------------------------
@dataclass(frozen=True)
class Parameter:
    """One tuned parameter: a dotted scenario key, its interval and scale."""

    key: str
    low: float
    high: float
    scale: str = "log"

    def to_unit(self, v: float) -> float:
        """``v`` mapped to [0, 1] (in log space for ``scale = "log"``)."""
        if self.scale == "log":
            return (math.log(v) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        return (v - self.low) / (self.high - self.low)

    def from_unit(self, u: float) -> float:
        """The value at ``u`` in [0, 1] (inverse of :meth:`to_unit`)."""
        u = min(max(float(u), 0.0), 1.0)
        if self.scale == "log":
            return float(math.exp(math.log(self.low) + u * (math.log(self.high)
                                                            - math.log(self.low))))
        return float(self.low + u * (self.high - self.low))


@dataclass(frozen=True)
class Objective:
    """``[objective]``: minimise ``statistic`` over the samples of ``max_j metric_j``.

    ``effort`` (optional) is a second objective with the same statistic: the tuning then
    returns the Pareto front of accuracy against effort.
    """

    metric: str = "rms"
    statistic: str = "max"
    q: float = 0.95
    effort: str | None = None

    @property
    def names(self) -> tuple[str, ...]:
        """The objectives' metrics (one, or two in Pareto mode)."""
        return (self.metric,) if self.effort is None else (self.metric, self.effort)

    def describe(self, metric: str | None = None) -> str:
        """``"max over samples of max_j rms_j"``-style text."""
        m = metric or self.metric
        st = {"max": "worst case (max)", "mean": "mean",
              "quantile": f"{100 * self.q:g} % quantile"}[self.statistic]
        return f"{st} over the samples of the largest per-joint {m}"

    def reduce(self, values: Sequence[float]) -> float:
        """The statistic of per-sample values."""
        a = np.asarray(values, dtype=float)
        if self.statistic == "max":
            return float(np.max(a))
        if self.statistic == "mean":
            return float(np.mean(a))
        return float(np.quantile(a, self.q))


@dataclass(frozen=True)
class Constraints:
    """``[constraints]``: upper limits, each ``None`` when not set.

    ``inside`` (always on unless set false): no sample leaves its bounds.  ``peak_u``: the
    largest commanded |u| (N.m, or ``"saturation"``: the plant's limit).
    ``saturation_fraction``: the largest fraction of time at the limit.  ``du_rms``: the
    largest RMS command rate (N.m/s, :func:`ftoc.studies.execute._du_rms`).
    """

    inside: bool = True
    peak_u: float | str | None = None
    saturation_fraction: float | None = None
    du_rms: float | None = None

    def active(self) -> list[str]:
        """The names of the constraints that apply, ``inside`` first."""
        out = ["inside"] if self.inside else []
        return out + [k for k in CONSTRAINTS if getattr(self, k) is not None]


@dataclass(frozen=True)
class TuneSpec:
    """A parsed, checked tuning (see the module docstring)."""

    name: str
    study: StudySpec
    parameters: tuple[Parameter, ...]
    objective: Objective = field(default_factory=Objective)
    constraints: Constraints = field(default_factory=Constraints)
    trials: int = 40
    batch: int = 4
    sampler: str = "tpe"
    seed: int = 1
    startup: int = 10
    sigma0: float = 0.3
    screen: int = 0
    source: str | None = None
    text: str | None = None

    @property
    def keys(self) -> list[str]:
        """The tuned keys, in file order."""
        return [p.key for p in self.parameters]

    @property
    def n_samples(self) -> int:
        """Samples per candidate (grid cells x random samples)."""
        return n_points(self.study)

    @property
    def pareto(self) -> bool:
        """True in multi-objective (Pareto) mode."""
        return self.objective.effort is not None

    def saturation(self) -> float:
        """The limit of ``constraints.peak_u`` in N.m."""
        lim = self.constraints.peak_u
        if lim == "saturation":
            sat = base_doc(self.study)["plant"].get("saturation")
            return math.inf if sat is None else float(sat)
        return float(lim)

    def to_dict(self) -> dict:
        """The tuning as a JSON-able dict (its hash is the fingerprint)."""
        return json_safe({
            "study": self.study.to_dict(),
            "parameters": {p.key: {"low": p.low, "high": p.high, "scale": p.scale}
                           for p in self.parameters},
            "objective": self.objective.__dict__, "constraints": self.constraints.__dict__,
            "tune": {"trials": self.trials, "batch": self.batch, "sampler": self.sampler,
                     "seed": self.seed, "startup": self.startup, "sigma0": self.sigma0,
                     "screen": self.screen}})

    def fingerprint(self) -> str:
        """A hash of everything that determines the candidates and their scores (not the
        name, nor ``trials``: a tuning may be resumed with a larger budget)."""
        d = self.to_dict()
        d["study"]["study"] = {k: v for k, v in d["study"]["study"].items()
                               if k not in ("name", "base")}
        d["tune"] = {k: v for k, v in d["tune"].items() if k != "trials"}
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def _keys(d: Mapping, path: str, allowed: Sequence[str]) -> None:
    for key in d:
        if key not in allowed:
            hint = difflib.get_close_matches(str(key), list(allowed), n=1)
            raise TuneError(f"unknown key '{path}.{key}'" + (
                f" (did you mean '{hint[0]}'?)" if hint else
                f" (expected one of: {', '.join(allowed)})"))


def _number(v: Any, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise TuneError(f"{key} must be a finite number, got {v!r}")
    return float(v)


def _integer(v: Any, key: str, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise TuneError(f"{key} must be an integer >= {minimum}, got {v!r}")
    return int(v)


def _parse_parameter(key: str, v: Any) -> Parameter:
    where = f"parameters '{key}'"
    if isinstance(v, list):
        if len(v) != 2:
            raise TuneError(f"{where} must be [low, high] or {{low, high, scale}}, got {v!r}")
        v = {"low": v[0], "high": v[1]}
    if not isinstance(v, Mapping):
        raise TuneError(f"{where} must be a table {{low = ..., high = ..., scale = \"log\"}}, "
                        f"got {v!r}")
    _keys(v, where, ("low", "high", "scale"))
    for f in ("low", "high"):
        if f not in v:
            raise TuneError(f"{where}: missing '{f}'")
    lo, hi = _number(v["low"], f"{where}.low"), _number(v["high"], f"{where}.high")
    if not lo < hi:
        raise TuneError(f"{where}: needs low < high, got low = {lo:g}, high = {hi:g}")
    scale = v.get("scale", "log")
    if scale not in ("log", "linear"):
        raise TuneError(f"{where}.scale must be \"log\" or \"linear\", got {scale!r}")
    if scale == "log" and lo <= 0:
        raise TuneError(f"{where}: scale = \"log\" needs 0 < low < high, got low = {lo:g} "
                        f"(use scale = \"linear\" for an interval through zero)")
    return Parameter(key, lo, hi, scale)


def parse_tuning(d: Mapping, source: str | Path | None = None,
                 text: str | None = None) -> TuneSpec:
    """Parse and check a tuning document (every error is a :class:`TuneError` naming the
    file and the key; every sample and both ends of every parameter's interval are built
    and checked by the scenario parser before anything runs)."""
    prefix = f"{source}: " if source is not None else ""
    try:
        return _parse(d, source, text)
    except TuneError as err:
        raise TuneError(prefix + str(err)) from None
    except StudyError as err:  # already prefixed by the study loader when it had a file
        msg = str(err)
        raise TuneError(msg if source is not None and msg.startswith(str(source))
                        else prefix + msg) from None


def _parse(d: Mapping, source, text) -> TuneSpec:
    top = ("tune", "set", "grid", "random", "parameters", "objective", "constraints")
    if not isinstance(d, Mapping):
        raise TuneError("a tuning file must be a table")
    for key in d:
        if key not in top:
            hint = difflib.get_close_matches(str(key), list(top), n=1)
            raise TuneError(f"unknown table '[{key}]'" + (
                f" (did you mean '[{hint[0]}]'?)" if hint else f" (expected: {', '.join(top)})"))
    t = d.get("tune")
    if not isinstance(t, Mapping):
        raise TuneError("missing table '[tune]' (with 'base' or 'study')")
    _keys(t, "tune", ("name", "base", "study", "trials", "batch", "sampler", "seed",
                      "startup", "sigma0", "window", "screen"))
    src = Path(source) if source is not None else None
    name = t.get("name", src.stem if src is not None else "tune")
    if not isinstance(name, str) or not name:
        raise TuneError(f"tune.name must be a non-empty string, got {name!r}")
    if ("base" in t) == ("study" in t):
        raise TuneError("tune needs exactly one of 'base' (a scenario) and 'study' (a study "
                        "file whose [set], [grid] and [random] are the uncertainty set)")

    obj = _parse_objective(d.get("objective", {}))
    cons = _parse_constraints(d.get("constraints", {}))
    metrics = list(BASE_METRICS)
    for m in (*obj.names, *[CONSTRAINTS[k] for k in cons.active() if k != "inside"]):
        if m not in metrics:
            metrics.append(m)

    if "study" in t:
        if not isinstance(t["study"], str):
            raise TuneError("tune.study must be the path of a study file")
        for tab in ("grid", "random"):
            if tab in d:
                raise TuneError(f"[{tab}]: with tune.study the uncertainty set is the study's;"
                                f" remove [{tab}] here or use tune.base")
        sp = Path(t["study"])
        if not sp.is_absolute() and src is not None and (src.parent / sp).exists():
            sp = src.parent / sp
        st = load_study(sp)
        doc = st.to_dict()
        doc.pop("worst_case", None)
        doc["set"] = {**doc.get("set", {}), **dict(d.get("set", {}))}
        doc["study"]["metrics"] = [*doc["study"]["metrics"],
                                   *[m for m in metrics if m not in doc["study"]["metrics"]]]
        base_doc_ = doc.pop("base_scenario")
    else:
        if not isinstance(t["base"], str):
            raise TuneError("tune.base must name a scenario (a path or a shipped name)")
        doc = {"study": {"name": name, "base": t["base"], "metrics": metrics}}
        for tab in ("set", "grid", "random"):
            if tab in d:
                doc[tab] = d[tab]
        base_doc_ = None
    if "window" in t:
        doc["study"]["window"] = t["window"]
    if "grid" not in doc and "random" not in doc:
        raise TuneError("the uncertainty set is empty: give [random] (samples, seed and at "
                        "least one key) and/or [grid]")
    if "random" in doc and "seed" not in doc["random"]:
        raise TuneError("random.seed is required: every candidate must meet the same samples")
    study = study_from_dict(doc, source=source, base_doc=base_doc_)
    if n_points(study) < 1:
        raise TuneError("the uncertainty set is empty")

    p = d.get("parameters")
    if not isinstance(p, Mapping) or not p:
        raise TuneError("[parameters] names no key: add e.g. "
                        "\"controller.K20\" = {low = 5.0, high = 200.0, scale = \"log\"}")
    params = tuple(_parse_parameter(k, v) for k, v in p.items())
    _check_parameters(study, params)

    trials = _integer(t.get("trials", 40), "tune.trials", 1)
    batch = _integer(t.get("batch", 4), "tune.batch", 1)
    sampler = t.get("sampler", "tpe")
    if sampler not in SAMPLERS:
        raise TuneError(f"tune.sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    if sampler == "cmaes" and obj.effort is not None:
        raise TuneError("tune.sampler = \"cmaes\" minimises one objective: use \"tpe\" for the "
                        "Pareto mode (objective.effort)")
    sigma0 = _number(t.get("sigma0", 0.3), "tune.sigma0")
    if not 0 < sigma0 <= 1:
        raise TuneError(f"tune.sigma0 must be in (0, 1] (interval widths), got {sigma0}")
    return TuneSpec(name=name, study=study, parameters=params, objective=obj,
                    constraints=cons, trials=trials, batch=batch, sampler=sampler,
                    seed=_integer(t.get("seed", 1), "tune.seed", 0),
                    startup=_integer(t.get("startup", 10), "tune.startup", 1),
                    sigma0=sigma0, screen=_integer(t.get("screen", 0), "tune.screen", 0),
                    source=str(source) if source is not None else None,
                    text=text)


def _per_joint(m: Any, key: str) -> str:
    allowed = [x for x in PER_JOINT_METRICS if x != "window_max_error_over_bound"] + [
        "window_max_error_over_bound"]
    if m not in allowed:
        hint = difflib.get_close_matches(str(m), allowed, n=1)
        raise TuneError(f"{key}: unknown metric {m!r}" + (
            f" (did you mean {hint[0]!r}?)" if hint else f" (expected one of: "
                                                        f"{', '.join(allowed)})"))
    return m


def _parse_objective(o: Any) -> Objective:
    if not isinstance(o, Mapping):
        raise TuneError("[objective] must be a table")
    _keys(o, "objective", ("metric", "statistic", "q", "effort"))
    metric = _per_joint(o.get("metric", "rms"), "objective.metric")
    stat = o.get("statistic", "max")
    if stat not in ("max", "quantile", "mean"):
        raise TuneError(f"objective.statistic must be \"max\", \"quantile\" or \"mean\", "
                        f"got {stat!r}")
    q = 0.95
    if "q" in o:
        if stat != "quantile":
            raise TuneError("objective.q applies to statistic = \"quantile\" only")
        q = _number(o["q"], "objective.q")
        if not 0 < q <= 1:
            raise TuneError(f"objective.q must be in (0, 1], got {q}")
    effort = o.get("effort")
    if effort is not None:
        effort = _per_joint(effort, "objective.effort")
        if effort == metric:
            raise TuneError("objective.effort must differ from objective.metric")
    return Objective(metric=metric, statistic=stat, q=q, effort=effort)


def _parse_constraints(c: Any) -> Constraints:
    if not isinstance(c, Mapping):
        raise TuneError("[constraints] must be a table")
    _keys(c, "constraints", ("inside", "peak_u", "saturation_fraction", "du_rms"))
    inside = c.get("inside", True)
    if not isinstance(inside, bool):
        raise TuneError(f"constraints.inside must be true or false, got {inside!r}")
    peak = c.get("peak_u")
    if peak is not None and peak != "saturation":
        peak = _number(peak, "constraints.peak_u")
        if peak <= 0:
            raise TuneError(f"constraints.peak_u must be > 0 N.m or \"saturation\", got {peak}")
    frac = c.get("saturation_fraction")
    if frac is not None:
        frac = _number(frac, "constraints.saturation_fraction")
        if not 0 <= frac < 1:
            raise TuneError(f"constraints.saturation_fraction must be in [0, 1), got {frac}")
    du = c.get("du_rms")
    if du is not None:
        du = _number(du, "constraints.du_rms")
        if du <= 0:
            raise TuneError(f"constraints.du_rms must be > 0 N.m/s, got {du}")
    return Constraints(inside=inside, peak_u=peak, saturation_fraction=frac, du_rms=du)


def _check_parameters(study: StudySpec, params: Sequence[Parameter]) -> None:
    """Every key exists in the base scenario, holds a number (or a list of numbers that a
    number may replace) and both ends of its interval give a valid scenario."""
    from ftoc.scenario import scenario_from_dict

    base = base_doc(study)
    random_keys = set(study.random) | {k for c in cells(study) for k in c.params}
    seen = set()
    for p in params:
        where = f"parameters '{p.key}'"
        if p.key in seen:
            raise TuneError(f"{where} is given twice")
        seen.add(p.key)
        if p.key in random_keys:
            raise TuneError(f"{where} is also a key of the uncertainty set")
        try:
            cur = get_key(base, p.key)
        except KeyError:
            cur = None
            try:  # a missing last key: the scenario parser names it (unknown key ...)
                scenario_from_dict(apply_params(base, {p.key: p.low}))
            except ValueError as err:
                raise TuneError(f"{where}: {err}") from None
        if cur is not None:
            vals = cur if isinstance(cur, list) else [cur]
            if not vals or any(isinstance(v, bool) or not isinstance(v, int | float)
                               for v in vals):
                raise TuneError(f"{where}: the scenario's value {cur!r} is not numeric: only "
                                f"numbers can be tuned")
        for end in (p.low, p.high):
            try:
                scenario_from_dict(apply_params(base, {p.key: end}))
            except ValueError as err:
                raise TuneError(f"{where} = {end:g}: {err}") from None


def load_tuning(path: str | Path) -> TuneSpec:
    """Read and check a tuning file (:func:`parse_tuning`); errors start with its path."""
    p = Path(path)
    if not p.is_file():
        raise TuneError(f"{p}: no such tuning file")
    try:
        text = p.read_text(encoding="utf-8")
        doc = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise TuneError(f"{p}: not valid TOML: {err}") from None
    return parse_tuning(doc, source=p, text=text)


# --- scoring a candidate -------------------------------------------------------------------
@dataclass
class Evaluation:
    """The score of one design on the uncertainty set.

    Attributes
    ----------
    values : list of float
        The objective(s) (finite: a sample that did not finish counts :data:`FAIL_VALUE`).
    constraints : dict
        Name -> value, feasible when <= 0: ``inside`` is ``worst_ratio - 1``, the others
        ``worst / limit - 1`` (``saturation_fraction``: ``worst - limit``).
    worst_ratio : float
        The largest max |e|/bound over samples and joints (finite: :data:`FAIL_RATIO` for a
        sample that did not finish without a finite ratio).
    n, inside, diverged, errors : int
        Samples run, samples inside their bounds for the whole run, diverged, raised.
    stats : dict
        ``rms_max``, ``rms_q95``, ``peak_u_max``, ``peak_u_q95``, ``saturation_fraction_max``,
        ``du_rms_max`` (when recorded): over the finished samples, largest joint per sample.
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

    @property
    def feasible(self) -> bool:
        """All constraints hold (<= 0)."""
        return all(v <= 0 for v in self.constraints.values())

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["feasible"] = self.feasible
        return json_safe(d)


def _joint_max(metrics: Mapping | None, name: str) -> float:
    if metrics is None or metrics.get(name) is None:
        return math.nan
    v = metrics[name]
    vals = [float(x) for x in (v if isinstance(v, list) else [v])]
    vals = [x for x in vals if x is not None]
    return max(vals) if vals else math.nan


def evaluate_samples(outcomes: Sequence[Mapping], spec: TuneSpec) -> Evaluation:
    """Score a design from the outcomes of its samples (:func:`ftoc.studies.execute.
    run_point` results, or store rows), in sample order."""
    obj, cons = spec.objective, spec.constraints
    n = len(outcomes)
    ok = [o for o in outcomes if o.get("status") == "ok"]
    diverged = sum(o.get("status") == "diverged" for o in outcomes)
    errors = sum(o.get("status") not in ("ok", "diverged") for o in outcomes)
    ratios, inside = [], 0
    for o in outcomes:
        m = o.get("metrics")
        r = _joint_max(m, "max_error_over_bound")
        if o.get("status") != "ok":
            r = r if math.isfinite(r) and r > 1.0 else FAIL_RATIO
        elif max(m["violation_time"]) == 0.0:
            inside += 1
        ratios.append(r)
    worst_ratio = float(max(ratios)) if ratios else FAIL_RATIO

    def per_sample(name: str) -> list[float]:
        out = []
        for o in outcomes:
            v = _joint_max(o.get("metrics"), name) if o.get("status") == "ok" else math.nan
            out.append(v if math.isfinite(v) else FAIL_VALUE)
        return out

    values = [obj.reduce(per_sample(name)) for name in obj.names]
    constraints: dict[str, float] = {}
    if cons.inside:
        constraints["inside"] = worst_ratio - 1.0 if inside < n else min(worst_ratio - 1.0,
                                                                           0.0)
        if inside < n and constraints["inside"] <= 0:  # outside for a moment, ratio ~ 1
            constraints["inside"] = 1e-12
    if cons.peak_u is not None:
        constraints["peak_u"] = max(per_sample("peak_u")) / spec.saturation() - 1.0
    if cons.saturation_fraction is not None:
        constraints["saturation_fraction"] = (max(per_sample("saturation_fraction"))
                                              - cons.saturation_fraction)
    if cons.du_rms is not None:
        constraints["du_rms"] = max(per_sample("du_rms")) / cons.du_rms - 1.0
    stats = {}
    for name in ("rms", "peak_u", "saturation_fraction", "du_rms", "max_abs_error"):
        vals = [_joint_max(o.get("metrics"), name) for o in ok]
        vals = [v for v in vals if math.isfinite(v)]
        if vals:
            stats[f"{name}_max"] = float(np.max(vals))
            stats[f"{name}_q95"] = float(np.quantile(vals, 0.95))
    return Evaluation(values=values, constraints=constraints, worst_ratio=worst_ratio, n=n,
                      inside=inside, diverged=diverged, errors=errors, stats=stats)


# --- running -------------------------------------------------------------------------------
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


def _trial_seed(seed: int, number: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(number)]).generate_state(1)[0])


def _constraints_of(trial) -> list[float]:
    return list(trial.user_attrs.get("constraints", [0.0]))


class _Tuner:
    """The loop of :func:`run_tuning` (the optuna study, the store and the cluster)."""

    def __init__(self, spec: TuneSpec, out: Path, store, runner, progress):
        self.spec = spec
        self.out = out
        self.store = store
        self.runner = runner
        self.progress = progress
        self.S = spec.n_samples
        self.points = list(_sample_points(spec))
        self.ran = 0

    # the optuna study -------------------------------------------------------------------
    def open_study(self, resume: bool):
        optuna = _optuna()
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        storage = f"sqlite:///{(self.out / OPTUNA_DB).resolve()}"
        kw = ({"directions": ["minimize"] * len(self.spec.objective.names)}
              if self.spec.pareto else {"direction": "minimize"})
        self.study = optuna.create_study(storage=storage, study_name=OPTUNA_NAME,
                                         load_if_exists=True, sampler=self.sampler(0), **kw)
        fp = self.study.user_attrs.get("ftoc_fingerprint")
        if fp is None:
            self.study.set_user_attr("ftoc_fingerprint", self.spec.fingerprint())
            self.study.set_user_attr("ftoc_tuning", self.spec.to_dict())
        elif fp != self.spec.fingerprint():
            raise TuneError(f"{self.out / OPTUNA_DB}: --resume with a different tuning "
                            f"definition (stored fingerprint {fp}, this tuning "
                            f"{self.spec.fingerprint()})")
        self.distributions = {p.key: optuna.distributions.FloatDistribution(
            p.low, p.high, log=p.scale == "log") for p in self.spec.parameters}

    def sampler(self, number: int):
        """A sampler seeded by (seed, trial number): a trial's suggestion depends only on
        the trials stored before it, so a resumed tuning asks what an uninterrupted one
        asks."""
        optuna = _optuna()
        seed = _trial_seed(self.spec.seed, number)
        if self.spec.sampler == "random":
            return optuna.samplers.RandomSampler(seed=seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # constraints_func is "experimental"
            return optuna.samplers.TPESampler(seed=seed, n_startup_trials=self.spec.startup,
                                              constraints_func=_constraints_of,
                                              multivariate=True, constant_liar=True)

    # evaluation on the cluster ----------------------------------------------------------
    def run_designs(self, designs: Sequence[tuple[int, Mapping[str, float]]],
                    samples: Sequence[int]) -> list[Evaluation]:
        """Run samples ``samples`` of every design (``(slot, params)``; slot -1 is the base
        design, slot k >= 0 trial k) on the cluster at once, reusing the stored ones; the
        designs' evaluations on those samples."""
        todo, new = [], []
        for slot, params in designs:
            for j in samples:
                pt = self.points[j]
                idx = (slot + 1) * self.S + j
                full = {**pt.params, **dict(params)}
                row = self.store.get(idx)
                if row is None:
                    new.append(Point(index=idx, phase="random" if slot < 0 else "tune",
                                     cell=pt.cell, params=full, sample=pt.sample))
                    todo.append((idx, pt.cell, full))
                elif row["status"] == "pending":
                    todo.append((idx, pt.cell, full))
                elif json.dumps(row["params"], sort_keys=True) != json.dumps(
                        json.loads(json.dumps(json_safe(full))), sort_keys=True):
                    raise TuneError(f"{self.store.path}: stored sample {idx} has other "
                                    f"parameters than this tuning's (a changed study?)")
        if new:
            self.store.add_points(new)
        self.runner.run_all(todo, keep=False)
        self.ran += len(todo)
        return [evaluate_samples([self.store.get((slot + 1) * self.S + j) for j in samples],
                                 self.spec) for slot, _ in designs]

    def screen_samples(self) -> list[int] | None:
        """The ``tune.screen`` samples a candidate runs first (``None``: no screening): those
        the base design failed, largest max |e|/bound first, then the others by the base
        design's objective metric, largest first (ties: sample order)."""
        k = self.spec.screen
        if k <= 0 or k >= self.S:
            return None
        metric = self.spec.objective.metric
        keyed = []
        for j in range(self.S):
            row = self.store.get(j)
            ev = evaluate_samples([row], self.spec)
            outside = ev.inside == 0
            val = _joint_max(row.get("metrics"), metric)
            keyed.append((0 if outside else 1, -ev.worst_ratio if outside else
                          -(val if math.isfinite(val) else FAIL_VALUE), j))
        return sorted(j for *_, j in sorted(keyed)[:k])

    def evaluate(self, designs: Sequence[tuple[int, Mapping[str, float]]]) -> list[Evaluation]:
        """Evaluate designs on the uncertainty set.  With ``tune.screen``, a trial runs its
        screening samples first and the rest only if it is feasible on them; a trial that
        fails the screen is recorded infeasible with its evaluation on the screening samples
        (``screened = True``).  Deterministic: the screen depends on the base design only."""
        everything = list(range(self.S))
        screen = self.screen_samples() if all(slot >= 0 for slot, _ in designs) else None
        if screen is None:
            return self.run_designs(designs, everything)
        first = self.run_designs(designs, screen)
        passed = [d for d, ev in zip(designs, first, strict=True) if ev.feasible]
        full = dict(zip([d[0] for d in passed], self.run_designs(passed, everything),
                        strict=True)) if passed else {}
        out = []
        for (slot, _), ev in zip(designs, first, strict=True):
            if slot in full:
                out.append(full[slot])
            else:
                ev.screened = True
                out.append(ev)
        return out

    def tell(self, trial, ev: Evaluation) -> None:
        optuna = _optuna()
        trial.set_user_attr("evaluation", ev.to_dict())
        trial.set_user_attr("constraints", [float(v) for v in ev.constraints.values()]
                            or [0.0])
        values = ev.values if self.spec.pareto else ev.values[0]
        self.study.tell(trial, values, state=optuna.trial.TrialState.COMPLETE)

    # the search -------------------------------------------------------------------------
    def run_tpe(self) -> None:
        """TPE (or random) trials, ``batch`` at a time: batch ``b`` is the trials numbered
        ``b B .. (b + 1) B - 1``, all asked before any is told."""
        optuna = _optuna()
        RUNNING = optuna.trial.TrialState.RUNNING
        B = self.spec.batch
        while True:
            trials = self.study.get_trials(deepcopy=False)
            n = len(trials)
            running = [t for t in trials if t.state == RUNNING]
            start = (min(t.number for t in running) // B * B) if running else n
            end = min(start + B, self.spec.trials) if running or n < self.spec.trials else n
            # a trial asked before an interruption: optuna.trial.Trial(study, trial_id) is
            # how optuna itself reopens a stored trial
            batch = [optuna.trial.Trial(self.study, t._trial_id) for t in running]
            for number in range(n, end):
                self.study.sampler = self.sampler(number)
                t = self.study.ask(dict(self.distributions))
                assert t.number == number, (t.number, number)
                batch.append(t)
            if not batch:
                return
            self._report()
            evs = self.evaluate([(t.number, dict(t.params)) for t in batch])
            for t, ev in zip(batch, evs, strict=True):
                self.tell(t, ev)
            self._report()

    def run_cmaes(self) -> None:
        """CMA-ES (the ``cma`` package, :class:`ftoc.studies.search.CmaSearch`) in the unit
        cube of the parameters (log scale where asked); an infeasible candidate is told
        ``PENALTY + sum of positive constraint values`` so that any feasible one ranks
        better and a less infeasible one better than a more infeasible one.  Replayed on
        ``--resume``: the same seed asks for the same points, whose stored trials are reused."""
        optuna = _optuna()
        from ftoc.studies.search import CmaSearch

        box = {p.key: (0.0, 1.0) for p in self.spec.parameters}
        s = CmaSearch(box, self.spec.trials, sigma0=self.spec.sigma0,
                      popsize=self.spec.batch if self.spec.batch >= 2 else None,
                      seed=self.spec.seed)
        stored = {t.number: t for t in self.study.get_trials(deepcopy=False)
                  if t.state == optuna.trial.TrialState.COMPLETE}
        while not s.done:
            asked = s.ask()
            first = s.used
            designs = []
            for k, u in enumerate(asked):
                params = {p.key: p.from_unit(u[p.key]) for p in self.spec.parameters}
                designs.append((first + k, params))
            self._report()
            evs = self.evaluate(designs)
            scores = []
            for (number, params), ev in zip(designs, evs, strict=True):
                if number not in stored:
                    self.study.add_trial(optuna.trial.create_trial(
                        params=params, distributions=self.distributions,
                        value=ev.values[0],
                        user_attrs={"evaluation": ev.to_dict(),
                                    "constraints": list(ev.constraints.values()) or [0.0]}))
                viol = sum(max(v, 0.0) for v in ev.constraints.values())
                scores.append(ev.values[0] if ev.feasible else _CMA_PENALTY + viol)
            s.tell([-v for v in scores])  # CmaSearch maximises
            self._report()

    def _report(self) -> None:
        if self.progress is not None:
            trials = self.study.get_trials(deepcopy=False)
            feas = [t for t in trials if t.user_attrs.get("evaluation", {}).get("feasible")]
            best = min((t.values[0] for t in feas), default=math.nan)
            self.progress({"trials": sum(t.state.is_finished() for t in trials),
                           "feasible": len(feas), "best": best})


#: what CMA-ES is told for an infeasible candidate, plus its total constraint violation
_CMA_PENALTY = 1e3


def _sample_points(spec: TuneSpec):
    from ftoc.studies.points import generate_points

    return generate_points(spec.study)


def run_tuning(spec: TuneSpec, out_dir: str | Path, *, workers: int | None = None,
               scheduler: str | None = None, resume: bool = False,
               progress: Callable[[dict], None] | None = None,
               point_progress: Callable[[dict], None] | None = None, client=None,
               write: bool = True) -> TuneResult:
    """Tune ``spec`` on a Dask cluster; write the results in ``out_dir``.

    The base design (the base scenario with ``[set]``) runs first on every sample (points
    ``0 .. S-1`` of ``DIR/study.sqlite``), then the candidates, ``batch`` at a time: trial
    ``k``'s sample ``j`` is point ``(k + 1) S + j``.  Each candidate's samples are points of
    the study engine, all candidates of a batch in flight together.

    Determinism: every trial is asked with a sampler seeded by (``tune.seed``, trial
    number), and a batch is asked in full before any of it is told, so a trial's
    suggestion depends only on the trials before it.  ``resume=True`` evaluates the
    trials asked but not told (their stored samples are reused), completes the batch and
    goes on: the trials, and the best design, are those of an uninterrupted run.

    Parameters
    ----------
    spec : TuneSpec
        From :func:`load_tuning`.
    out_dir : path
        ``study.sqlite`` (every sample run), ``optuna.db`` (every candidate), and with
        ``write``: ``best.toml``, ``report.md``, ``history.png/.pdf``, ``pareto.png/.pdf``
        (Pareto mode), ``trials.json``.
    workers, scheduler, client :
        As for :func:`ftoc.studies.execute.run_study`.
    resume : bool
        Continue the tuning in ``out_dir``.
    progress : callable, optional
        Called with ``{"start": True, "total": trials}`` and then ``{"trials", "feasible",
        "best"}`` before and after each batch.
    point_progress : callable, optional
        A :class:`ftoc.studies.progress.StudyProgress`-style callable for the sample runs
        (``total``: (trials + 1) x samples).

    Returns
    -------
    TuneResult

    Raises
    ------
    TuneError
        A store of another tuning, ``resume`` without one, an existing one without
        ``resume``.
    StudyInterrupted
        SIGINT/SIGTERM (the cluster is shut down; ``resume`` continues).
    """
    from ftoc.studies.execute import _Runner, _shutdown, _Signals, open_client, warmup_plugin
    from ftoc.studies.store import StudyStore, check_out_dir

    _optuna()
    out = Path(out_dir)
    check_out_dir(out)
    if not resume and (out / OPTUNA_DB).exists():
        raise TuneError(f"{out / OPTUNA_DB} already exists: pass --resume to continue that "
                        f"tuning, or choose another --out")
    if resume and not (out / OPTUNA_DB).exists():
        raise TuneError(f"--resume: no tuning in {out} (no {OPTUNA_DB})")
    t0 = time.perf_counter()
    with _Signals() as stop:
        own = client is None
        cluster = None
        if own:
            client, cluster = open_client(workers, scheduler)
        try:
            store = StudyStore.open_for_run(out, spec.study, resume=resume,
                                            study_text=spec.text)
            try:
                with client.as_current():
                    store.add_cells(cells(spec.study))
                    client.register_plugin(warmup_plugin(base_doc(spec.study)),
                                           name="ftoc-warmup")
                    runner = _Runner(client, store, spec.study, stop, point_progress, None)
                    if point_progress is not None:
                        stored = store.conn.execute("SELECT COUNT(*) FROM points WHERE "
                                                    "status != 'pending'").fetchone()[0]
                        point_progress({"start": True, "total": (spec.trials + 1)
                                        * spec.n_samples, "skipped": stored, "done": 0,
                                        "failed": 0, "in_flight": 0})
                    tuner = _Tuner(spec, out, store, runner, progress)
                    tuner.open_study(resume)
                    if progress is not None:
                        progress({"start": True, "total": spec.trials})
                    baseline = tuner.evaluate([(-1, {})])[0]
                    if spec.sampler == "cmaes":
                        tuner.run_cmaes()
                    else:
                        tuner.run_tpe()
                    result = _result(spec, out, tuner, baseline)
                    result.ran = tuner.ran
            finally:
                store.close()
        finally:
            if own:
                _shutdown(client, cluster)
    result.elapsed = time.perf_counter() - t0
    if write:
        result.files = write_outputs(spec, result)
    return result


def _result(spec: TuneSpec, out: Path, tuner: _Tuner, baseline: Evaluation) -> TuneResult:
    optuna = _optuna()
    trials = []
    for t in tuner.study.get_trials(deepcopy=False):
        if t.state != optuna.trial.TrialState.COMPLETE:
            continue
        trials.append({"number": t.number, "params": dict(t.params),
                       "evaluation": t.user_attrs["evaluation"]})
    trials.sort(key=lambda r: r["number"])
    feasible = [r for r in trials if r["evaluation"]["feasible"]]
    best = min(feasible, key=lambda r: (r["evaluation"]["values"][0], r["number"]),
               default=None)
    front = pareto_front(feasible) if spec.pareto else []
    return TuneResult(out_dir=out, best=best, baseline=baseline, trials=trials, front=front)


def pareto_front(trials: Sequence[Mapping]) -> list:
    """The trials no other trial dominates (all objectives <= and one <), by the first
    objective."""
    vals = [tuple(r["evaluation"]["values"]) for r in trials]
    front = []
    for i, v in enumerate(vals):
        dominated = any(all(w[k] <= v[k] for k in range(len(v))) and w != v
                        for j, w in enumerate(vals) if j != i)
        if not dominated:
            front.append(trials[i])
    return sorted(front, key=lambda r: tuple(r["evaluation"]["values"]))


def copy_doc(doc: Mapping) -> dict:
    """A plain deep copy of a scenario dict."""
    return copy.deepcopy(dict(doc))


# --- outputs -------------------------------------------------------------------------------
def _fmt(v: Any, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return f"{v:.{digits}g}" if isinstance(v, float) else str(v)


def atomic_write_text(path: Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, text.encode("utf-8"))


def write_outputs(spec: TuneSpec, result: TuneResult) -> list[Path]:
    """``best.toml`` (if a feasible design was found), ``trials.json``, ``history.png/pdf``,
    ``pareto.png/pdf`` (Pareto mode) and ``report.md`` in ``result.out_dir``."""
    from ftoc.analysis import stability_conditions
    from ftoc.scenario import scenario_from_dict, scenario_to_toml

    out = result.out_dir
    files: list[Path] = []
    conds: dict[int, dict] = {}
    for r in result.trials:  # the paper's conditions of every design, beside its verdict
        try:
            conds[r["number"]] = stability_conditions(scenario_from_dict(design_doc(
                spec, r["params"])))
        except ValueError as err:
            conds[r["number"]] = {"error": {"text": str(err), "value": math.nan,
                                            "holds": None}}
    if result.best is not None:
        doc = design_doc(spec, result.best["params"])
        doc["name"] = f"{spec.name}_best"
        ev = result.best["evaluation"]
        head = (f"# best feasible design of tuning {spec.name!r}: trial {result.best['number']}"
                f", {spec.objective.describe()} = {ev['values'][0]:.6g}\n"
                f"# inside the bounds on {ev['inside']}/{ev['n']} samples, worst max |e|/bound "
                f"{ev['worst_ratio']:.4g}\n"
                f"# tuned: {json.dumps(result.best['params'])}\n")
        p = out / "best.toml"
        atomic_write_text(p, head + scenario_to_toml(doc))
        files.append(p)
    p = out / "trials.json"
    atomic_write_text(p, json.dumps(json_safe({
        "tuning": spec.name, "fingerprint": spec.fingerprint(),
        "baseline": result.baseline.to_dict(), "best": result.best,
        "front": [r["number"] for r in result.front],
        "trials": [{**r, "conditions": conds[r["number"]]} for r in result.trials]}),
        indent=1))
    files.append(p)
    files += plot_history(spec, result)
    if spec.pareto:
        files += plot_pareto(spec, result)
    p = out / "report.md"
    atomic_write_text(p, format_report(spec, result, conds))
    files.append(p)
    return files


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_history(spec: TuneSpec, result: TuneResult) -> list[Path]:
    """``history.png/.pdf``: the objective of every trial (feasible and infeasible), the
    best feasible so far, the base design, and every trial's worst max |e|/bound."""
    plt = _pyplot()
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    num = np.array([r["number"] for r in result.trials])
    val = np.array([r["evaluation"]["values"][0] for r in result.trials])
    ratio = np.array([r["evaluation"]["worst_ratio"] for r in result.trials])
    feas = np.array([r["evaluation"]["feasible"] for r in result.trials], dtype=bool)
    if len(num):
        ax.semilogy(num[feas], val[feas], "o", color="tab:blue", label="feasible")
        ax.semilogy(num[~feas], val[~feas], "x", color="tab:red", label="infeasible")
        best = np.minimum.accumulate(np.where(feas, val, np.inf))
        ok = np.isfinite(best)
        if ok.any():
            ax.step(num[ok], best[ok], where="post", color="k", label="best feasible so far")
        ax2.semilogy(num[feas], ratio[feas], "o", color="tab:blue")
        ax2.semilogy(num[~feas], ratio[~feas], "x", color="tab:red")
    b = result.baseline
    ax.axhline(b.values[0], color="tab:gray", ls="--",
               label="base design" + ("" if b.feasible else " (infeasible)"))
    ax2.axhline(b.worst_ratio, color="tab:gray", ls="--")
    ax2.axhline(1.0, color="k", lw=0.8)
    ax.set_ylabel(f"{spec.objective.statistic} {spec.objective.metric}")
    ax.set_title(f"tuning {spec.name}: {spec.sampler}, {len(result.trials)} trials x "
                 f"{spec.n_samples} samples", fontsize=10)
    ax.legend(fontsize=8)
    ax2.set_ylabel("worst max |e|/bound")
    ax2.set_xlabel("trial")
    fig.tight_layout()
    return save(fig, result.out_dir / "history")


def plot_pareto(spec: TuneSpec, result: TuneResult) -> list[Path]:
    """``pareto.png/.pdf``: accuracy against effort of every trial, the Pareto front of the
    feasible ones, and the base design."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.8))
    for feas, style, lab in ((True, dict(color="tab:blue", marker="o", ls=""), "feasible"),
                             (False, dict(color="tab:red", marker="x", ls=""), "infeasible")):
        pts = [r["evaluation"]["values"] for r in result.trials
               if r["evaluation"]["feasible"] == feas]
        if pts:
            a = np.array(pts)
            ax.plot(a[:, 1], a[:, 0], alpha=0.5, label=lab, **style)
    if result.front:
        a = np.array([r["evaluation"]["values"] for r in result.front])
        ax.plot(a[:, 1], a[:, 0], "-o", color="k", label="Pareto front (feasible)")
    b = result.baseline.values
    ax.plot([b[1]], [b[0]], "s", color="tab:gray", ms=9, label="base design")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(f"{spec.objective.statistic} {spec.objective.effort}")
    ax.set_ylabel(f"{spec.objective.statistic} {spec.objective.metric}")
    ax.set_title(f"tuning {spec.name}: accuracy against effort", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, result.out_dir / "pareto")


def _design_rows(spec: TuneSpec, name: str, ev: Mapping) -> str:
    from ftoc.studies.report import wilson

    lo, hi = wilson(ev["inside"], ev["n"])
    if ev.get("screened"):
        name += f" (screened: {ev['n']} samples)"
    st = ev["stats"]
    return (f"| {name} | {ev['inside']}/{ev['n']} = {ev['inside'] / ev['n']:.2f} "
            f"[{lo:.2f}, {hi:.2f}] | {_fmt(st.get('rms_max'))} | {_fmt(st.get('rms_q95'))} | "
            f"{_fmt(st.get('peak_u_max'))} | {_fmt(ev['worst_ratio'])} | "
            f"{'yes' if ev['feasible'] else 'no'} | {ev['diverged']} |")


def format_report(spec: TuneSpec, result: TuneResult,
                  trial_conditions: Mapping[int, dict] | None = None) -> str:
    """The text of ``DIR/report.md`` (``trial_conditions``: each trial's
    :func:`ftoc.analysis.stability_conditions`, by trial number)."""
    from ftoc.analysis import stability_conditions
    from ftoc.scenario import scenario_from_dict

    b = result.baseline.to_dict()
    lines = [f"# Tuning `{spec.name}`", ""]
    lines += [f"- source: `{spec.source}`" if spec.source else "- source: (in memory)",
              f"- base scenario: `{spec.study.base}`, {spec.n_samples} samples per design "
              f"(seed {spec.study.seed}: the same samples for every design)",
              "- tuned: " + ", ".join(f"`{p.key}` in [{p.low:g}, {p.high:g}] ({p.scale})"
                                       for p in spec.parameters),
              f"- objective: {spec.objective.describe()}"
              + (f"; effort: {spec.objective.describe(spec.objective.effort)} (Pareto mode)"
                 if spec.pareto else ""),
              "- constraints: " + ", ".join(_constraint_text(spec, k)
                                               for k in spec.constraints.active()),
              f"- search: {spec.sampler}, {len(result.trials)} trials in batches of "
              f"{spec.batch}, seed {spec.seed}; {result.ran} runs in this call, "
              f"{result.elapsed:.0f} s", ""]
    n_feas = sum(r["evaluation"]["feasible"] for r in result.trials)
    lines += [f"{n_feas} of {len(result.trials)} trials feasible.", ""]
    lines += ["## Base design against the tuned design, on the same samples", "",
              "| design | inside the bounds (Wilson 95 %) | worst RMS (rad) | 95 % RMS (rad) | "
              "peak \\|u\\| (N.m) | worst max \\|e\\|/bound | feasible | diverged |",
              "|---|---|---|---|---|---|---|---|", _design_rows(spec, "base", b)]
    if result.best is not None:
        lines.append(_design_rows(spec, f"tuned (trial {result.best['number']})",
                                  result.best["evaluation"]))
    else:
        least = min(result.trials, key=lambda r: r["evaluation"]["worst_ratio"], default=None)
        if least is not None:
            lines.append(_design_rows(spec, f"least infeasible (trial {least['number']})",
                                      least["evaluation"]))
    lines += ["", "RMS: the largest joint's RMS per sample; peak \\|u\\|: the largest "
              "commanded torque over samples and joints (before saturation).", ""]
    if result.best is None:
        lines += ["**No feasible design was found**: every trial left the bounds on at "
                  "least one sample (or broke another constraint); no best.toml written.",
                  ""]
    else:
        lines += ["Tuned values (best.toml):", ""]
        lines += [f"- `{k}` = {v:.6g}" for k, v in result.best["params"].items()]
        lines += [""]
    if spec.pareto and result.front:
        lines += ["## Pareto front (feasible trials)", "",
                  f"| trial | {spec.objective.metric} | {spec.objective.effort} | "
                  + " | ".join(f"`{k}`" for k in spec.keys) + " |",
                  "|---|---|---|" + "---|" * len(spec.keys)]
        for r in result.front:
            v = r["evaluation"]["values"]
            lines.append(f"| {r['number']} | {_fmt(v[0])} | {_fmt(v[1])} | "
                         + " | ".join(_fmt(r["params"][k]) for k in spec.keys) + " |")
        lines += ["", "![Pareto front](pareto.png)", ""]
    lines += ["## Stability conditions (ftoc.analysis, docs/analysis.md)", ""]
    designs = [("base", {})] + ([("tuned", result.best["params"])] if result.best else [])
    conds = []
    for _, params in designs:
        try:
            conds.append(stability_conditions(scenario_from_dict(design_doc(spec, params))))
        except ValueError as err:
            conds.append({"error": {"text": str(err), "value": math.nan, "holds": None}})
    names = list(conds[0])
    lines += ["| condition | " + " | ".join(n for n, _ in designs) + " |",
              "|---|" + "---|" * len(designs)]
    for key in names:
        cells_ = []
        for c in conds:
            e = c.get(key)
            if e is None:
                cells_.append("-")
                continue
            hold = "" if e["holds"] is None else (" (holds)" if e["holds"] else " (**fails**)")
            cells_.append(f"{_fmt(e['value'])}{hold}")
        lines.append(f"| {conds[0][key]['text']} | " + " | ".join(cells_) + " |")
    lines += ["", "The conditions are sufficient, not necessary: a design may hold its bounds "
              "on every sample while failing them (and the simulated verdicts above are "
              "what was measured).", ""]
    lines += ["## Every trial: simulated verdict and conditions", "",
              "| trial | feasible | inside | worst max \\|e\\|/bound | objective | "
              + " | ".join(k for k in conds[0] if k != "L") + " | "
              + " | ".join(f"`{k}`" for k in spec.keys) + " |",
              "|---|---|---|---|---|" + "---|" * (len(conds[0]) - ("L" in conds[0]))
              + "---|" * len(spec.keys)]
    for r in result.trials:
        ev = r["evaluation"]
        c = (trial_conditions or {}).get(r["number"], {})
        cells_ = [_fmt(c[k]["value"]) if k in c else "-" for k in conds[0] if k != "L"]
        lines.append(f"| {r['number']} | {'yes' if ev['feasible'] else 'no'} | "
                     f"{ev['inside']}/{ev['n']}{' (screened)' if ev.get('screened') else ''}"
                     f" | {_fmt(ev['worst_ratio'])} | {_fmt(ev['values'][0])} | "
                     + " | ".join(cells_) + " | "
                     + " | ".join(_fmt(r["params"][k]) for k in spec.keys) + " |")
    lines += ["", "## Optimisation history", "", "![history](history.png)", ""]
    return "\n".join(lines)


def _constraint_text(spec: TuneSpec, k: str) -> str:
    c = spec.constraints
    if k == "inside":
        return "every sample inside its bounds for the whole run"
    if k == "peak_u":
        return f"peak \\|u_cmd\\| <= {spec.saturation():g} N.m"
    if k == "saturation_fraction":
        return f"saturated fraction <= {c.saturation_fraction:g}"
    return f"RMS command rate du_rms <= {c.du_rms:g} N.m/s"
