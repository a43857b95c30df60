"""Tuning files: parsing and checking (``[tune]``, ``[parameters]``, ``[objective]``,
``[constraints]``; the uncertainty set is a study's ``[set]``, ``[grid]`` and ``[random]``).

Every error is a :class:`TuneError` naming the file and the key, raised before anything
runs; the tables are read by the one reader of :mod:`ftoc.schema`, the uncertainty set by the
study parser (:func:`ftoc.studies.study.study_from_dict`), and every sample and both ends of
every parameter's interval are built by the scenario parser.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from ftoc._files import json_safe
from ftoc.schema import Table, integer, number, read_toml
from ftoc.studies.points import apply_params, base_doc, cells, get_key, n_points
from ftoc.studies.spec import (
    IMPLEMENTABILITY_METRICS,
    LIMITS,
    PER_JOINT_METRICS,
    REPLACED_METRICS,
    Limits,
    ResolvedLimits,
    StudyError,
    StudySpec,
    check_tables,
    parse_limits,
)
from ftoc.studies.study import check_size, load_study, study_from_dict

__all__ = ["TuneError", "Parameter", "Objective", "Constraints", "TuneSpec", "parse_tuning",
           "load_tuning", "SAMPLERS", "BASE_METRICS", "CONSTRAINTS", "PROBABILITY_OBJECTIVES"]

#: the samplers of ``tune.sampler`` (``nsga2``: Pareto mode only)
SAMPLERS = ("tpe", "cmaes", "random", "nsga2")
#: objectives that are the fraction of the samples with a verdict (maximised): inside the
#: bounds for the whole run, and implementable (inside and within the limits)
PROBABILITY_OBJECTIVES = ("p_inside", "p_implementable")
#: metrics every tuning records (the objective's and the constraints' come on top)
BASE_METRICS = ("rms", "max_abs_error", "violation_time", "max_error_over_bound", "peak_u",
                "saturation_fraction") + IMPLEMENTABILITY_METRICS
#: the constraints of ``[constraints]`` and the metric each bounds (the implementability
#: limits, :data:`ftoc.studies.spec.LIMITS`, are on by default)
CONSTRAINTS = {"peak_u": "peak_u", "saturation_fraction": "saturation_fraction",
               **{k: k for k in LIMITS}}
class TuneError(StudyError):
    """Bad tuning input: the message names the file and the key."""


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
    returns the Pareto front of accuracy against effort.  ``terms`` (``objectives = [...]``,
    Pareto mode with any number of objectives) lists the objectives in order, each a
    per-joint metric (``statistic`` over the samples of its largest joint, minimised), a
    probability of :data:`PROBABILITY_OBJECTIVES` (the fraction of the samples, maximised)
    or a tuned parameter's key (its value, minimised: e.g. the observer gain).
    """

    metric: str = "rms"
    statistic: str = "max"
    q: float = 0.95
    effort: str | None = None
    terms: tuple[str, ...] = ()
    parameters: tuple[str, ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        """The objectives (one, or two or more in Pareto mode)."""
        if self.terms:
            return self.terms
        return (self.metric,) if self.effort is None else (self.metric, self.effort)

    def kind(self, name: str) -> str:
        """``"probability"``, ``"parameter"`` or ``"metric"``."""
        if name in PROBABILITY_OBJECTIVES:
            return "probability"
        return "parameter" if name in self.parameters else "metric"

    @property
    def directions(self) -> tuple[str, ...]:
        """``"maximize"`` for a probability, ``"minimize"`` otherwise, per objective."""
        return tuple("maximize" if self.kind(n) == "probability" else "minimize"
                     for n in self.names)

    @property
    def metrics(self) -> tuple[str, ...]:
        """The objectives that are per-joint metrics."""
        return tuple(n for n in self.names if self.kind(n) == "metric")

    def replaced(self) -> frozenset[str]:
        """The constraints an objective measures, so not also applied as constraints: a
        probability (``p_inside``, ``p_implementable``) replaces ``inside`` and the
        implementability limits (a design that fails some samples is on the front with its
        fraction; the limits still define every sample's implementable verdict); a metric
        objective replaces the constraint on that metric."""
        out: set[str] = set()
        for n in self.terms:
            if n in PROBABILITY_OBJECTIVES:
                out |= {"inside", *LIMITS}
            elif self.kind(n) == "metric":
                out.add(n)
        return frozenset(out)

    def label(self, name: str) -> str:
        """A short axis or column label of objective ``name``."""
        kind = self.kind(name)
        if kind == "probability":
            return {"p_inside": "P(inside)", "p_implementable": "P(implementable)"}[name]
        if kind == "parameter":
            return name
        st = {"max": "max", "mean": "mean", "quantile": f"q{100 * self.q:g}"}[self.statistic]
        return f"{st} {name}"

    def describe(self, metric: str | None = None) -> str:
        """``"max over samples of max_j rms_j"``-style text."""
        m = metric or self.metric
        if self.kind(m) == "probability":
            return ("the fraction of the samples inside their bounds for the whole run"
                    if m == "p_inside" else "the fraction of the samples implementable "
                    "(inside, and within the implementability limits)") + " (maximised)"
        if self.kind(m) == "parameter":
            return f"the value of `{m}` (minimised)"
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
    ``saturation_fraction``: the largest fraction of the whole run at the limit.
    ``limits``: the implementability limits (:class:`ftoc.studies.spec.Limits`, on by
    default): ``command_change_rms`` (N.m per command sample, per joint; default 1 % of
    ``plant.saturation``) and ``saturation_after_startup`` (default 0), from every step of
    the engine (docs/metrics.md).
    """

    inside: bool = True
    peak_u: float | str | None = None
    saturation_fraction: float | None = None
    limits: Limits = field(default_factory=Limits)

    def active(self, resolved: ResolvedLimits | None = None,
               replaced: frozenset[str] = frozenset()) -> list[str]:
        """The names of the constraints that apply, ``inside`` first (``resolved``: the
        limits in numbers, to leave out one whose default resolves to none; ``replaced``:
        those an objective measures, :meth:`Objective.replaced`)."""
        out = ["inside"] if self.inside else []
        out += [k for k in ("peak_u", "saturation_fraction") if getattr(self, k) is not None]
        src = resolved if resolved is not None else self.limits
        out += [k for k in LIMITS if getattr(src, k) is not None]
        return [k for k in out if k not in replaced]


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
        return len(self.objective.names) > 1

    def active_constraints(self) -> list[str]:
        """The constraints that apply (:meth:`Constraints.active`, without those an
        objective replaces)."""
        return self.constraints.active(self.limits(), self.objective.replaced())

    def limits(self) -> ResolvedLimits:
        """The implementability limits in numbers (defaults resolved on the base)."""
        return self.constraints.limits.resolve(base_doc(self.study), TuneError, "constraints")

    def saturation(self) -> float:
        """The limit of ``constraints.peak_u`` in N.m."""
        lim = self.constraints.peak_u
        if lim == "saturation":
            sat = base_doc(self.study)["plant"].get("saturation")
            return math.inf if sat is None else float(sat)
        return float(cast(float, lim))

    def to_dict(self) -> dict:
        """The tuning as a JSON-able dict (its hash is the fingerprint)."""
        return json_safe({
            "study": self.study.to_dict(),
            "parameters": {p.key: {"low": p.low, "high": p.high, "scale": p.scale}
                           for p in self.parameters},
            "objective": self.objective.__dict__,
            "constraints": {**{k: v for k, v in self.constraints.__dict__.items()
                               if k != "limits"}, **self.constraints.limits.to_dict()},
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


def _number(v: Any, key: str) -> float:
    return number(v, key, TuneError, finite=True)


def _integer(v: Any, key: str, minimum: int) -> int:
    return integer(v, key, TuneError, minimum=minimum)


def _parse_parameter(key: str, v: Any) -> Parameter:
    where = f"parameters '{key}'"
    if isinstance(v, list):
        if len(v) != 2:
            raise TuneError(f"{where} must be [low, high] or {{low, high, scale}}, got {v!r}")
        v = {"low": v[0], "high": v[1]}
    if not isinstance(v, Mapping):
        raise TuneError(f"{where} must be a table {{low = ..., high = ..., scale = \"log\"}}, "
                        f"got {v!r}")
    Table(v, where, TuneError).only(("low", "high", "scale"))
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
                 text: str | None = None, max_points: int | None = None) -> TuneSpec:
    """Parse and check a tuning document (every error is a :class:`TuneError` naming the
    file and the key; every sample and both ends of every parameter's interval are built
    and checked by the scenario parser before anything runs)."""
    prefix = f"{source}: " if source is not None else ""
    try:
        return _parse(d, source, text, max_points)
    except TuneError as err:
        raise TuneError(prefix + str(err)) from None
    except StudyError as err:  # already prefixed by the study loader when it had a file
        msg = str(err)
        raise TuneError(msg if source is not None and msg.startswith(str(source))
                        else prefix + msg) from None


def _parse(d: Mapping, source: str | Path | None, text: str | None,
           max_points: int | None = None) -> TuneSpec:
    if not isinstance(d, Mapping):
        raise TuneError("a tuning file must be a table", key="")
    if "study" in d and "tune" not in d:
        raise TuneError("this is a study file, not a tuning file: a tuning file has a [tune] "
                        "table, which may name a study as its uncertainty set (tune.study = "
                        "\"FILE\"; docs/design-tuning.md); run a study with 'ftoc study run'",
                        key="")
    check_tables(d, ("tune", "set", "grid", "random", "parameters", "objective",
                     "constraints"), "a tuning", "a tuning file names its scenario in a "
                 "[tune] table (base = \"NAME_OR_FILE\") and the keys it tunes in "
                 "[parameters] (docs/design-tuning.md)", TuneError)
    t = d.get("tune")
    if not isinstance(t, Mapping):
        raise TuneError("missing table '[tune]' (with 'base' or 'study')", key="tune")
    t = Table(t, "tune", TuneError).only(("name", "base", "study", "trials", "batch",
                                           "sampler", "seed", "startup", "sigma0", "window",
                                           "screen"))
    src = Path(source) if source is not None else None
    name = t.get("name", src.stem if src is not None else "tune")
    if not isinstance(name, str) or not name:
        raise TuneError(f"tune.name must be a non-empty string, got {name!r}")
    if ("base" in t) == ("study" in t):
        raise TuneError("tune needs exactly one of 'base' (a scenario) and 'study' (a study "
                        "file whose [set], [grid] and [random] are the uncertainty set)")

    p = d.get("parameters")
    if not isinstance(p, Mapping) or not p:
        raise TuneError("[parameters] names no key: add e.g. "
                        "\"controller.K20\" = {low = 5.0, high = 200.0, scale = \"log\"}")
    params = tuple(_parse_parameter(k, v) for k, v in p.items())
    obj = _parse_objective(d.get("objective", {}), tuple(x.key for x in params))
    cons = _parse_constraints(d.get("constraints", {}))
    metrics = list(BASE_METRICS)
    for m in (*obj.metrics, *[CONSTRAINTS[k] for k in cons.active() if k != "inside"]):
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
    trials = _integer(t.get("trials", 40), "tune.trials", 1)
    study = study_from_dict(doc, source=source, base_doc=base_doc_, max_points=max_points)
    if n_points(study) < 1:
        raise TuneError("the uncertainty set is empty")
    try:
        check_size((trials + 1) * n_points(study), f"(tune.trials {trials:,} + the base "
                   f"design) x {n_points(study):,} samples", max_points)
    except StudyError as err:
        raise TuneError(str(err)) from None

    _check_parameters(study, params)

    batch = _integer(t.get("batch", 4), "tune.batch", 1)
    sampler = t.get("sampler", "tpe")
    if sampler not in SAMPLERS:
        raise TuneError(f"tune.sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    if sampler == "cmaes" and len(obj.names) > 1:
        raise TuneError("tune.sampler = \"cmaes\" minimises one objective: use \"tpe\" or "
                        "\"nsga2\" for the Pareto mode (objective.effort or objectives)")
    if sampler == "nsga2" and len(obj.names) < 2:
        raise TuneError("tune.sampler = \"nsga2\" is for the Pareto mode (two objectives or "
                        "more: objective.objectives); use \"tpe\" or \"cmaes\" for one")
    screen = _integer(t.get("screen", 0), "tune.screen", 0)
    probs = [n for n in obj.names if obj.kind(n) == "probability"]
    if screen and probs:
        raise TuneError(f"tune.screen: the objective {probs[0]!r} is a fraction of all the "
                        f"samples, which a screened-out candidate never runs: remove "
                        f"tune.screen")
    sigma0 = _number(t.get("sigma0", 0.3), "tune.sigma0")
    if not 0 < sigma0 <= 1:
        raise TuneError(f"tune.sigma0 must be in (0, 1] (interval widths), got {sigma0}")
    spec = TuneSpec(name=name, study=study, parameters=params, objective=obj,
                    constraints=cons, trials=trials, batch=batch, sampler=sampler,
                    seed=_integer(t.get("seed", 1), "tune.seed", 0),
                    startup=_integer(t.get("startup", 10), "tune.startup", 1),
                    sigma0=sigma0, screen=screen,
                    source=str(source) if source is not None else None,
                    text=text)
    spec.limits()  # a per-joint limit list of the wrong length: a named error, now
    return spec


def _per_joint(m: Any, key: str) -> str:
    allowed = [x for x in PER_JOINT_METRICS if x != "window_max_error_over_bound"] + [
        "window_max_error_over_bound"]
    if isinstance(m, str) and m in REPLACED_METRICS:  # (a list is not a name either)
        raise TuneError(f"{key}: {m!r} was replaced by {REPLACED_METRICS[m]}")
    if m not in allowed:
        hint = difflib.get_close_matches(str(m), allowed, n=1)
        raise TuneError(f"{key}: unknown metric {m!r}" + (
            f" (did you mean {hint[0]!r}?)" if hint else f" (expected one of: "
                                                        f"{', '.join(allowed)})"))
    return m


def _parse_objective(o: Any, keys: tuple[str, ...] = ()) -> Objective:
    if not isinstance(o, Mapping):
        raise TuneError("[objective] must be a table", key="objective")
    o = Table(o, "objective", TuneError).only(("metric", "statistic", "q", "effort",
                                                "objectives"))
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
    if "objectives" in o:
        return _parse_objectives(o, stat, q, keys)
    metric = _per_joint(o.get("metric", "rms"), "objective.metric")
    effort = o.get("effort")
    if effort is not None:
        effort = _per_joint(effort, "objective.effort")
        if effort == metric:
            raise TuneError("objective.effort must differ from objective.metric")
    return Objective(metric=metric, statistic=stat, q=q, effort=effort, parameters=keys)


def _parse_objectives(o: Mapping, stat: str, q: float, keys: tuple[str, ...]) -> Objective:
    """``objective.objectives``: the Pareto mode's list (metrics, probabilities, tuned
    parameters)."""
    for k in ("metric", "effort"):
        if k in o:
            raise TuneError(f"objective.{k} and objective.objectives exclude each other: "
                            f"list every objective in objective.objectives")
    terms = o["objectives"]
    if not isinstance(terms, list) or len(terms) < 2:
        raise TuneError(f"objective.objectives must list two objectives or more (Pareto "
                        f"mode), got {terms!r}")
    out: list[str] = []
    for i, t in enumerate(terms):
        where = f"objective.objectives[{i}]"
        if not isinstance(t, str):
            raise TuneError(f"{where} must be a string, got {t!r}")
        if t in out:
            raise TuneError(f"{where}: {t!r} is listed twice")
        if t not in PROBABILITY_OBJECTIVES and t not in keys:
            if "." in t or "[" in t:
                raise TuneError(f"{where}: {t!r} is not a tuned parameter (a key of "
                                f"[parameters]: {', '.join(keys)})")
            try:
                _per_joint(t, where)
            except TuneError as err:
                raise TuneError(f"{err} (or one of {', '.join(PROBABILITY_OBJECTIVES)}, or a "
                                f"key of [parameters])") from None
        out.append(t)
    first = next((t for t in out if t not in PROBABILITY_OBJECTIVES and t not in keys), "rms")
    return Objective(metric=first, statistic=stat, q=q, terms=tuple(out), parameters=keys)


def _parse_constraints(c: Any) -> Constraints:
    if not isinstance(c, Mapping):
        raise TuneError("[constraints] must be a table", key="constraints")
    if "du_rms" in c:
        raise TuneError(f"constraints.du_rms was replaced by constraints."
                        f"{REPLACED_METRICS['du_rms']}")
    limits = parse_limits(c, "constraints", TuneError,
                          extra=("inside", "peak_u", "saturation_fraction"))
    c = Table(c, "constraints", TuneError)
    inside = c.boolean("inside", True)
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
    return Constraints(inside=inside, peak_u=peak, saturation_fraction=frac, limits=limits)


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


def load_tuning(path: str | Path, max_points: int | None = None) -> TuneSpec:
    """Read and check a tuning file (:func:`parse_tuning`), or the shipped tuning of that
    name (``payload``: ``ftoc scenarios`` lists them); errors start with its path."""
    from ftoc.catalog import find_tuning, shipped_tunings

    doc, text, p = read_toml(path, TuneError, "tuning", find_tuning, shipped_tunings)
    return parse_tuning(doc, source=p, text=text, max_points=max_points)
