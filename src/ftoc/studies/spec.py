"""Study files: parsing, checking and the distributions of ``[random]``.

A study file is a TOML document (``docs/studies.md``)::

    [study]
    name = "quick"
    base = "paper_reproduction"      # a shipped scenario by name, or a path
    metrics = ["rms", "max_error_over_bound"]   # optional; default: DEFAULT_METRICS
    signals = ["e", "u_sat"]         # optional; logged signals stored per point
    window = [15.0]                  # optional; adds window_max_error_over_bound (t >= 15 s)

    [set]                            # fixed overrides of the base scenario
    "sim.duration" = 2.0

    [grid]                           # axes, combined as a product
    "controller.type" = ["bc", "fbcst", "proposed"]
    timing = [{"sim.timing" = "continuous"},
              {"sim.timing" = "sampled", "sim.sample_period" = 1e-4}]

    [random]                         # samples per grid cell
    samples = 20
    seed = 2022
    "plant.robot.payload" = {dist = "uniform", low = 0.0, high = 1.5}
    "plant.noise.seed" = {dist = "seed"}

    [worst_case]                     # CMA-ES over a box, per grid cell
    budget = 40
    "plant.robot.payload" = [0.0, 1.5]

Every error is a :class:`StudyError` (a ``ValueError``) naming the file and the key.
:func:`ftoc.studies.study.load_study` reads a file, parses it here and checks every point.
"""

from __future__ import annotations

import difflib
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ftoc._files import json_safe
from ftoc._optional import MissingExtra as MissingDependency
from ftoc.errors import TOP_KEYS
from ftoc.implementable import (
    DEFAULT_CHANGE_FRACTION,
    DEFAULT_SATURATION_AFTER_STARTUP,
    LIMITS,
    Limits,
    ResolvedLimits,
    parse_limits,
)
from ftoc.record import IMPLEMENTABILITY
from ftoc.schema import Table, integer, number

__all__ = ["StudyError", "MissingDependency", "require", "Distribution", "Uniform",
           "LogUniform", "Normal", "Choice", "Integer", "Seed", "WorstCaseSpec", "StudySpec",
           "parse_study", "resolve_base", "DEFAULT_METRICS",
           "PER_JOINT_METRICS", "SCALAR_METRICS", "SIGNAL_NAMES", "SCENARIO_DIR", "Limits",
           "ResolvedLimits", "parse_limits", "LIMITS", "IMPLEMENTABILITY_METRICS",
           "DEFAULT_CHANGE_FRACTION", "DEFAULT_SATURATION_AFTER_STARTUP", "REPLACED_METRICS"]

#: the implementability metrics of every run (``ftoc.record.IMPLEMENTABILITY``,
#: docs/metrics.md): per joint, from every step of the engine, over ``sim.metrics_window``
IMPLEMENTABILITY_METRICS = tuple(IMPLEMENTABILITY)
#: per-joint metrics of a run that a study can record (one value per joint)
PER_JOINT_METRICS = ("rms", "rms_deg", "max_abs_error", "violation_time",
                     "max_error_over_bound", "peak_u", "saturation_fraction",
                     "window_max_error_over_bound",
                     # computed by the study from the logged valve command (hydraulic)
                     "volts_limit_fraction") + IMPLEMENTABILITY_METRICS
#: computed by the study from the logged envelopes of the error over ``study.window``
#: (each point's RMS window, ``sim.rms_window``, when the study gives none)
WINDOW_METRIC = "window_max_error_over_bound"
#: the metrics that replaced ones a study or tuning file may still name
REPLACED_METRICS = {"du_rms": "command_change_rms (N.m per sample, from every step of the "
                              "engine; docs/metrics.md)"}
#: scalar metrics that a study can record
SCALAR_METRICS = ("guarded_fraction", "guarded_evaluations", "controller_evaluations", "steps")
#: recorded when ``study.metrics`` is not given
DEFAULT_METRICS = ("rms", "max_abs_error", "violation_time", "max_error_over_bound", "peak_u",
                   "saturation_fraction", "guarded_fraction", WINDOW_METRIC
                   ) + IMPLEMENTABILITY_METRICS
#: logged signals of a run (``Result.signals``) that ``study.signals`` may name
SIGNAL_NAMES = ("t", "q", "qd", "y", "xd", "e", "el", "eu", "u_cmd", "u_sat", "tau", "delta",
                "x3", "z", "alpha1", "xhat1", "xhat2", "xhat3")
class StudyError(ValueError):
    """Bad study input: the message names the file and the key (``.key``, when known)."""

    def __init__(self, message: str, key: str | None = None):
        super().__init__(message)
        self.key = key


def require(module: str, what: str = "ftoc studies"):
    """Import ``module`` or raise :class:`MissingDependency` (``pip install 'ftoc[studies]'``).

    Parameters
    ----------
    module : str
        The module to import (``"distributed"``, ``"cma"``, ``"pandas"``, ``"rich"``).
    what : str
        What needs it, for the message.

    Returns
    -------
    module
    """
    from ftoc._optional import require as _require

    return _require(module, "studies", what)


def _num(v: Any, key: str) -> float:
    return number(v, key, StudyError, finite=True)


def _int(v: Any, key: str, minimum: int | None = None) -> int:
    return integer(v, key, StudyError, minimum=minimum)


def check_tables(d: Mapping, allowed: tuple[str, ...], what: str, hint: str,
                 error: type[StudyError] = StudyError, shown: int | None = None) -> None:
    """Refuse a document whose top-level tables are not ``allowed`` (a study's, a
    tuning's): a scenario file given instead is named as one.

    ``what`` is the document (``"a study"``), ``hint`` how it names its scenario.
    """
    if not any(k in allowed for k in d) and any(k in TOP_KEYS for k in d):
        raise error(f"this is a scenario file, not {what} file: {hint}; run a scenario with "
                    f"'ftoc simulate', or vary one with 'ftoc sweep'", key="")
    for key in d:
        if key not in allowed:
            near = difflib.get_close_matches(str(key), list(allowed), n=1)
            raise error(f"unknown table '[{key}]'"
                        + (f" (did you mean '[{near[0]}]'?)" if near else
                           f" (expected: {', '.join(allowed[:shown])})"), key=str(key))


# --- distributions -------------------------------------------------------------------------
@dataclass(frozen=True)
class Distribution:
    """A distribution of ``[random]``; :meth:`sample` draws one value from ``rng``."""

    def sample(self, rng: np.random.Generator) -> Any:  # pragma: no cover - abstract
        """One draw (a plain Python value)."""
        raise NotImplementedError

    def to_dict(self) -> dict:
        """The file form, ``{"dist": ..., ...}``."""
        d: dict[str, Any] = {"dist": _DIST_NAMES[type(self)]}
        d.update({k: (list(v) if isinstance(v, tuple) else v)
                  for k, v in self.__dict__.items() if v is not None})
        return d


@dataclass(frozen=True)
class Uniform(Distribution):
    """Uniform on ``[low, high)``."""

    low: float
    high: float

    def sample(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.low, self.high))


@dataclass(frozen=True)
class LogUniform(Distribution):
    """``exp(U(log low, log high))``, ``0 < low < high``."""

    low: float
    high: float

    def sample(self, rng: np.random.Generator) -> float:
        return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))


@dataclass(frozen=True)
class Normal(Distribution):
    """Normal ``N(mean, std**2)``, optionally truncated to ``[low, high]`` (inverse CDF)."""

    mean: float
    std: float
    low: float | None = None
    high: float | None = None

    def sample(self, rng: np.random.Generator) -> float:
        if self.low is None and self.high is None:
            return float(rng.normal(self.mean, self.std))
        from scipy.stats import truncnorm

        a = -math.inf if self.low is None else (self.low - self.mean) / self.std
        b = math.inf if self.high is None else (self.high - self.mean) / self.std
        return float(truncnorm.ppf(rng.random(), a, b, loc=self.mean, scale=self.std))


@dataclass(frozen=True)
class Choice(Distribution):
    """One of ``values`` (with optional ``weights``, normalised)."""

    values: tuple
    weights: tuple | None = None

    def sample(self, rng: np.random.Generator) -> Any:
        p = None if self.weights is None else np.asarray(self.weights) / sum(self.weights)
        return self.values[int(rng.choice(len(self.values), p=p))]


@dataclass(frozen=True)
class Integer(Distribution):
    """A uniform integer in ``[low, high]`` (both included)."""

    low: int
    high: int

    def sample(self, rng: np.random.Generator) -> int:
        return int(rng.integers(self.low, self.high, endpoint=True))


@dataclass(frozen=True)
class Seed(Distribution):
    """A random seed in ``[0, 2**31)``: for ``plant.noise.seed``."""

    def sample(self, rng: np.random.Generator) -> int:
        return int(rng.integers(0, 2**31))


_DIST_NAMES = {Uniform: "uniform", LogUniform: "loguniform", Normal: "normal", Choice: "choice",
               Integer: "integer", Seed: "seed"}


def parse_distribution(v: Any, key: str) -> Distribution:
    """A :class:`Distribution` from its table ``{dist = ..., ...}``; errors name ``key``."""
    if not isinstance(v, Mapping):
        raise StudyError(f"{key} must be a table like {{dist = \"uniform\", low = 0, high = 1}}"
                         f", got {v!r}")
    dist = v.get("dist")
    names = {name: cls for cls, name in _DIST_NAMES.items()}
    if dist not in names:
        raise StudyError(f"{key}.dist must be one of {', '.join(names)}, got {dist!r}")
    fields = {"uniform": ("low", "high"), "loguniform": ("low", "high"),
              "normal": ("mean", "std", "low", "high"), "choice": ("values", "weights"),
              "integer": ("low", "high"), "seed": ()}[dist]
    Table(v, key, StudyError).only(("dist", *fields))
    required = {"normal": ("mean", "std"), "choice": ("values",)}.get(dist, fields)
    for f in required:
        if f not in v:
            raise StudyError(f"{key}: missing '{f}' for dist = \"{dist}\"")
    if dist in ("uniform", "loguniform"):
        lo, hi = _num(v["low"], f"{key}.low"), _num(v["high"], f"{key}.high")
        if not lo < hi:
            raise StudyError(f"{key}: needs low < high, got low = {lo}, high = {hi}")
        if dist == "loguniform" and lo <= 0:
            raise StudyError(f"{key}: loguniform needs 0 < low, got low = {lo}")
        return names[dist](lo, hi)
    if dist == "normal":
        mean, std = _num(v["mean"], f"{key}.mean"), _num(v["std"], f"{key}.std")
        if std <= 0:
            raise StudyError(f"{key}.std must be > 0, got {std}")
        nlo = _num(v["low"], f"{key}.low") if "low" in v else None
        nhi = _num(v["high"], f"{key}.high") if "high" in v else None
        if nlo is not None and nhi is not None and not nlo < nhi:
            raise StudyError(f"{key}: needs low < high, got low = {nlo}, high = {nhi}")
        return Normal(mean, std, nlo, nhi)
    if dist == "choice":
        vals = v["values"]
        if not isinstance(vals, list) or not vals:
            raise StudyError(f"{key}.values must be a non-empty list, got {vals!r}")
        w = v.get("weights")
        if w is not None:
            if not isinstance(w, list) or len(w) != len(vals):
                raise StudyError(f"{key}.weights must be a list of {len(vals)} numbers")
            w = tuple(_num(x, f"{key}.weights[{i}]") for i, x in enumerate(w))
            if min(w) < 0 or sum(w) <= 0:
                raise StudyError(f"{key}.weights must be >= 0 with a positive sum, got {w}")
        return Choice(tuple(vals), w)
    if dist == "integer":
        lo, hi = _int(v["low"], f"{key}.low"), _int(v["high"], f"{key}.high")
        if lo > hi:
            raise StudyError(f"{key}: needs low <= high, got low = {lo}, high = {hi}")
        return Integer(lo, hi)
    return Seed()


# --- the study -----------------------------------------------------------------------------
@dataclass(frozen=True)
class WorstCaseSpec:
    """``[worst_case]``: maximise ``max over joints of metric`` over a box, by CMA-ES.

    Attributes
    ----------
    box : dict
        Dotted key -> (low, high).
    budget : int
        Runs per grid cell.
    metric : str
        A per-joint metric (default ``max_error_over_bound``); its maximum over the joints is
        maximised.
    popsize : int or None
        CMA-ES population (``None``: cma's default ``4 + 3 ln(dim)``).
    sigma0 : float
        Initial step size, in units of the box width.
    seed : int
        CMA-ES seed.
    """

    box: dict
    budget: int
    metric: str = "max_error_over_bound"
    popsize: int | None = None
    sigma0: float = 0.3
    seed: int = 1


@dataclass(frozen=True)
class StudySpec:
    """A parsed, checked study (see the module docstring).

    ``grid`` maps an axis name to its values; a plain axis is a dotted key with values, a
    compound axis (any name) has tables ``{dotted key: value}`` as values.
    """

    name: str
    base: str
    base_doc: dict
    overrides: dict = field(default_factory=dict)
    grid: dict = field(default_factory=dict)
    random: dict = field(default_factory=dict)
    samples: int = 1
    seed: int = 0
    worst_case: WorstCaseSpec | None = None
    metrics: tuple = DEFAULT_METRICS
    signals: tuple = ()
    window: tuple | None = None
    source: str | None = None
    limits: Limits = field(default_factory=Limits)

    def to_dict(self) -> dict:
        """The study as a JSON-able dict (the store keeps it; :func:`study_from_dict` reads
        it back with the base scenario embedded)."""
        d: dict[str, Any] = {"study": {"name": self.name, "base": self.base,
                                       "metrics": list(self.metrics),
                                       "signals": list(self.signals),
                                       **({"window": [w for w in self.window if w is not None]}
                                          if self.window else {})},
                             "base_scenario": self.base_doc}
        if self.overrides:
            d["set"] = dict(self.overrides)
        if self.grid:
            d["grid"] = {k: list(v) for k, v in self.grid.items()}
        if self.random:
            d["random"] = {"samples": self.samples, "seed": self.seed,
                           **{k: dist.to_dict() for k, dist in self.random.items()}}
        if self.limits != Limits():
            d["implementable"] = self.limits.to_dict()
        if self.worst_case is not None:
            wc = self.worst_case
            d["worst_case"] = {"budget": wc.budget, "metric": wc.metric, "sigma0": wc.sigma0,
                               "seed": wc.seed, **{k: list(v) for k, v in wc.box.items()}}
            if wc.popsize is not None:
                d["worst_case"]["popsize"] = wc.popsize
        return d

    def fingerprint(self) -> str:
        """A hash of what determines the points and their records (not the name, nor how
        the base scenario was named: its content counts): a resumed study must match."""
        import hashlib

        d = self.to_dict()
        d["study"] = {k: v for k, v in d["study"].items() if k not in ("name", "base")}
        d.pop("implementable", None)  # the limits judge the points, they do not change them
        text = json.dumps(d, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def resolve_base(base: str, relative_to: Path | None = None) -> Path:
    """The scenario file of ``study.base``: a path (relative to the study file, then to the
    working folder), or the name of a shipped scenario (``ftoc scenarios`` lists them)."""
    p = Path(base)
    candidates = []
    if p.suffix.lower() in (".toml", ".json") or "/" in base or p.is_dir():
        if not p.is_absolute() and relative_to is not None:
            candidates.append(relative_to / p)
        candidates.append(p)
    else:  # a name: the shipped scenario (ftoc.catalog, inside the installed package)
        from ftoc.catalog import find

        found = find(base)
        if found is not None:
            candidates.append(found)
    for c in candidates:
        if c.exists():
            return c
    from ftoc.catalog import shipped

    raise StudyError(f"study.base: no scenario {base!r} (not a file; shipped scenarios: "
                     f"{', '.join(shipped())})")


#: the shipped scenarios' folder inside the package (``base = "paper_reproduction"``)
SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"

_KEY_RE = re.compile(r"^[A-Za-z_]\w*(\[\d+\])*(\.[A-Za-z_]\w*(\[\d+\])*)*$")


def _dotted(key: str, where: str) -> str:
    if not isinstance(key, str) or not _KEY_RE.match(key):
        raise StudyError(f"{where}: {key!r} is not a dotted scenario key like "
                         f"'plant.robot.payload' or 'plant.force.values[0][2]'")
    return key


def parse_study(d: Mapping, source=None, base_doc: Mapping | None = None) -> StudySpec:
    """Parse a study document into a :class:`StudySpec` (no point is built here: see
    :func:`ftoc.studies.study.study_from_dict`, which also checks every point).  One reader
    a table: ``[study]`` (:func:`_parse_study_table`, with its metrics and signals),
    ``[implementable]``, ``[set]``, ``[grid]``, ``[random]`` and ``[worst_case]``."""
    if not isinstance(d, Mapping):
        raise StudyError("a study must be a table", key="")
    if "tune" in d and "study" not in d:
        raise StudyError("this is a tuning file, not a study: run it with 'ftoc tune' "
                         "(docs/design-tuning.md)", key="")
    check_tables(d, ("study", "set", "grid", "random", "worst_case", "implementable",
                     "base_scenario"),
                 "a study", "a study names its scenario in a [study] table (base = "
                 "\"NAME_OR_FILE\") and varies it with [grid], [random] or [worst_case] "
                 "(docs/studies.md)", shown=5)
    name, base, base_doc, metrics, window, signals = _parse_study_table(d, source, base_doc)
    lim = d.get("implementable", {})
    if not isinstance(lim, Mapping):
        raise StudyError("[implementable] must be a table of limits")
    limits = parse_limits(lim, "implementable", StudyError)
    overrides = d.get("set", {})
    if not isinstance(overrides, Mapping):
        raise StudyError("[set] must be a table of dotted keys")
    overrides = {_dotted(k, "[set]"): v for k, v in overrides.items()}
    grid = _parse_grid(d)
    random, samples, seed = _parse_random(d.get("random"))
    wc = _parse_worst_case(d.get("worst_case"))
    return StudySpec(name=name, base=base, base_doc=dict(base_doc), overrides=overrides,
                     grid=grid,
                     random=random, samples=samples, seed=seed, worst_case=wc,
                     metrics=tuple(metrics), signals=tuple(signals), window=window,
                     source=str(source) if source is not None else None, limits=limits)


def _parse_study_table(d: Mapping, source, base_doc: Mapping | None
                       ) -> tuple[str, str, dict, list, tuple | None, list]:
    """``[study]``: (name, base, the base scenario's dict, metrics, window, signals)."""
    from ftoc.scenario import read_document, scenario_from_dict

    st = d.get("study")
    if not isinstance(st, Mapping):
        raise StudyError("missing table '[study]' (with at least 'base')", key="study")
    st = Table(st, "study", StudyError).only(("name", "base", "metrics", "signals", "window"))
    if "base" not in st or not isinstance(st["base"], str):
        raise StudyError("study.base must name a scenario (a path or a shipped name)")
    base = st["base"]
    src = Path(source) if source is not None else None
    name = st.get("name", src.stem if src is not None else "study")
    if not isinstance(name, str) or not name:
        raise StudyError(f"study.name must be a non-empty string, got {name!r}")
    if base_doc is None:
        base_doc = d.get("base_scenario")
    if base_doc is None:
        path = resolve_base(base, src.parent if src is not None else None)
        try:
            raw = read_document(path)
            sc = scenario_from_dict(raw, default_name=path.stem)
        except ValueError as err:
            raise StudyError(f"study.base = {base!r} ({path}): {err}") from None
        base_doc = sc.to_dict()
    base_doc = json_safe(base_doc)
    metrics, window = _parse_metrics(st)
    return name, base, base_doc, metrics, window, _parse_signals(st)


def _parse_metrics(st: Mapping) -> tuple[list, tuple | None]:
    """``study.metrics`` and ``study.window`` (which adds :data:`WINDOW_METRIC`)."""
    metrics = st.get("metrics", list(DEFAULT_METRICS))
    allowed = PER_JOINT_METRICS + SCALAR_METRICS
    if not isinstance(metrics, list) or not metrics:
        raise StudyError(f"study.metrics must be a non-empty list of: {', '.join(allowed)}")
    for i, m in enumerate(metrics):
        if isinstance(m, str) and m in REPLACED_METRICS:
            raise StudyError(f"study.metrics[{i}]: {m!r} was replaced by "
                             f"{REPLACED_METRICS[m]}")
        if m not in allowed:
            hint = difflib.get_close_matches(str(m), allowed, n=1)
            raise StudyError(f"study.metrics[{i}]: unknown metric {m!r}"
                             + (f" (did you mean {hint[0]!r}?)" if hint else
                                f" (expected one of: {', '.join(allowed)})"))
    window = None
    if "window" in st:
        w = st["window"]
        if not isinstance(w, list) or len(w) not in (1, 2):
            raise StudyError(f"study.window must be [start] or [start, end] in s, got {w!r}")
        t0 = _num(w[0], "study.window[0]")
        t1 = _num(w[1], "study.window[1]") if len(w) == 2 else None
        if t0 < 0 or (t1 is not None and not t0 < t1):
            raise StudyError(f"study.window needs 0 <= start < end, got {w!r}")
        window = (t0, t1)
        if WINDOW_METRIC not in metrics:
            metrics = [*metrics, WINDOW_METRIC]
    return metrics, window


def _parse_signals(st: Mapping) -> list:
    """``study.signals``: names, or true (all) / false (none)."""
    signals = st.get("signals", [])
    if signals is True:
        signals = list(SIGNAL_NAMES)
    elif signals is False:
        signals = []
    if not isinstance(signals, list):
        raise StudyError("study.signals must be a list of signal names or true/false")
    for i, s in enumerate(signals):
        if s not in SIGNAL_NAMES:
            raise StudyError(f"study.signals[{i}]: unknown signal {s!r} "
                             f"(expected one of: {', '.join(SIGNAL_NAMES)})")
    return signals


def _parse_grid(d: Mapping) -> dict[str, list]:
    """``[grid]``: plain axes (a dotted key, its values) and compound ones (tables)."""
    grid: dict[str, list] = {}
    g = d.get("grid", {})
    if not isinstance(g, Mapping):
        raise StudyError("[grid] must be a table")
    if "grid" in d and not g:
        raise StudyError("[grid] is empty: give at least one axis, or remove the table")
    for axis, values in g.items():
        where = f"grid.{axis}" if "." not in axis else f"grid '{axis}'"
        if not isinstance(values, list) or not values:
            raise StudyError(f"{where} needs a non-empty list of values, got {values!r}")
        if all(isinstance(v, Mapping) for v in values):
            for i, entry in enumerate(values):
                if not entry:
                    raise StudyError(f"{where}[{i}] is an empty table")
                for k in entry:
                    _dotted(k, f"{where}[{i}]")
        elif any(isinstance(v, Mapping) for v in values):
            raise StudyError(f"{where}: mixes tables and plain values")
        else:
            _dotted(axis, "[grid]")
        grid[axis] = list(values)
    return grid


def _parse_random(r: Any) -> tuple[dict[str, Distribution], int, int]:
    """``[random]`` (or ``None``): (distributions by dotted key, samples, seed)."""
    random: dict[str, Distribution] = {}
    if r is None:
        return random, 1, 0
    if not isinstance(r, Mapping):
        raise StudyError("[random] must be a table")
    if "samples" not in r:
        raise StudyError("random.samples is required (points per grid cell)")
    samples = _int(r["samples"], "random.samples", 1)
    seed = _int(r.get("seed", 0), "random.seed", 0)
    for k, v in r.items():
        if k in ("samples", "seed"):
            continue
        if "." not in k:
            Table({k: v}, "random", StudyError).only(("samples", "seed"))
        random[_dotted(k, "[random]")] = parse_distribution(v, f"random '{k}'")
    if not random:
        raise StudyError("[random] names no key: add e.g. "
                         "\"plant.robot.payload\" = {dist = \"uniform\", low = 0, high = 1}")
    return random, samples, seed


def _parse_worst_case(w: Any) -> WorstCaseSpec | None:
    """``[worst_case]`` (or ``None``): the CMA-ES search's settings and box."""
    if w is None:
        return None
    if not isinstance(w, Mapping):
        raise StudyError("[worst_case] must be a table")
    reserved = ("budget", "metric", "popsize", "sigma0", "seed")
    if "budget" not in w:
        raise StudyError("worst_case.budget is required (runs per grid cell)")
    budget = _int(w["budget"], "worst_case.budget")
    if budget < 1:
        raise StudyError(f"worst_case.budget must be >= 1 run, got {budget}")
    metric = w.get("metric", "max_error_over_bound")
    if metric not in PER_JOINT_METRICS:
        raise StudyError(f"worst_case.metric must be one of {', '.join(PER_JOINT_METRICS)}"
                         f", got {metric!r}")
    popsize = w.get("popsize")
    if popsize is not None:
        popsize = _int(popsize, "worst_case.popsize", 2)
    sigma0 = _num(w.get("sigma0", 0.3), "worst_case.sigma0")
    if not 0 < sigma0 <= 1:
        raise StudyError(f"worst_case.sigma0 must be in (0, 1] (box widths), got {sigma0}")
    box = {}
    for k, v in w.items():
        if k in reserved:
            continue
        if "." not in k:
            Table({k: v}, "worst_case", StudyError).only(reserved)
        _dotted(k, "[worst_case]")
        if not isinstance(v, list) or len(v) != 2:
            raise StudyError(f"worst_case '{k}' must be [low, high], got {v!r}")
        lo, hi = _num(v[0], f"worst_case '{k}'[0]"), _num(v[1], f"worst_case '{k}'[1]")
        if not lo < hi:
            raise StudyError(f"worst_case '{k}': needs low < high, got [{lo}, {hi}]")
        box[k] = (lo, hi)
    if not box:
        raise StudyError("[worst_case] names no key: add e.g. "
                         "\"plant.robot.payload\" = [0.0, 1.5]")
    return WorstCaseSpec(box=box, budget=budget, metric=metric, popsize=popsize,
                         sigma0=sigma0, seed=_int(w.get("seed", 1), "worst_case.seed", 0))
