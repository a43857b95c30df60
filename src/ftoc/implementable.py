"""Implementability limits: when a run's command is one an actuator can produce.

A run is *implementable* when it finished inside its bounds and, on every joint, the
command's RMS change per command sample (``command_change_rms``, N.m), its saturated
fraction after the start-up (``saturation_after_startup``) and, when that limit is set,
its largest change in one sample after the start-up (``command_change_max``, N.m; off by
default) are at most their limits
(docs/metrics.md, docs/studies.md "Implementable").  The limits are an ``[implementable]``
table of a scenario, of a study, or a tuning's ``[constraints]``; a study's or a tuning's
override the scenario's key by key.  :func:`parse_limits` reads the table (named errors),
:meth:`Limits.resolve` turns the defaults into numbers, :func:`joint_verdicts` gives a run's
verdict per joint.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ftoc.errors import ScenarioError
from ftoc.schema import Table, number

__all__ = ["LIMITS", "CHANGE_LIMITS", "DEFAULT_CHANGE_FRACTION",
           "DEFAULT_SATURATION_AFTER_STARTUP", "Limits", "ResolvedLimits", "parse_limits",
           "joint_verdicts", "SCENARIO_DEFAULT"]

#: the implementability limits of ``[implementable]`` (a scenario, a
#: study) and ``[constraints]`` (a tuning), with their defaults (docs/studies.md, "Implementable")
LIMITS = ("command_change_rms", "saturation_after_startup", "command_change_max")
#: the limits on a change per command sample, N.m (one number, or one per joint)
CHANGE_LIMITS = ("command_change_rms", "command_change_max")
#: ``command_change_rms``'s default limit: this fraction of the joint's ``plant.saturation``
#: per command sample (20 N.m per sample on the paper's 2000 N.m arm)
DEFAULT_CHANGE_FRACTION = 0.01
#: ``saturation_after_startup``'s default limit: no saturated step after the start-up
DEFAULT_SATURATION_AFTER_STARTUP = 0.0



@dataclass(frozen=True)
class Limits:
    """The implementability limits of a study's ``[implementable]`` (or a tuning's
    ``[constraints]``), as written: ``"default"``, ``None`` (off), a number or, for
    ``command_change_rms`` and ``command_change_max``, one number per joint.

    The same table in a scenario file (``[implementable]``) sets the limits of that
    scenario's runs (``metrics.json``'s ``implementable`` verdict per joint); a study's or a
    tuning's limits override it key by key (``"default"``: the scenario's).

    A run is *implementable* when it finished inside its bounds on every joint, its
    ``command_change_rms`` (N.m per command sample) is at most the limit on every joint and
    its ``saturation_after_startup`` (a fraction) at most the limit on every joint and, when
    that limit is set (it is off by default), its ``command_change_max`` (the largest change
    in one command sample after the start-up, N.m) at most the limit on every joint
    (docs/studies.md, "Implementable").  :meth:`resolve` turns the defaults into numbers.
    """

    command_change_rms: Any = "default"
    saturation_after_startup: Any = "default"
    command_change_max: Any = "default"

    def to_dict(self) -> dict:
        """The file form (``false`` for a limit that is off).  ``command_change_max`` at its
        default (off) is left out, so that the scenarios and tunings written before it had
        a limit keep their form and fingerprint."""
        return {k: (False if v is None else list(v) if isinstance(v, tuple) else v)
                for k, v in self.__dict__.items()
                if not (k == "command_change_max" and v == "default")}

    def resolve(self, base: Mapping, error: Callable[..., ValueError] = ScenarioError,
                where: str = "implementable") -> ResolvedLimits:
        """The limits in numbers for the base scenario ``base`` (a scenario dict).  A limit
        written ``"default"`` is the scenario's own (its ``[implementable]`` table), else the
        library's default: ``command_change_rms`` is :data:`DEFAULT_CHANGE_FRACTION` of each joint's
        ``plant.saturation`` (no limit on a joint without one), the default
        ``saturation_after_startup`` :data:`DEFAULT_SATURATION_AFTER_STARTUP`, the default
        ``command_change_max`` none (off)."""
        own = base.get("implementable")
        if own:  # a limit written "default": the scenario's own
            sc = parse_limits(own, "implementable", ScenarioError)
            inherited = {k: getattr(sc, k) if getattr(self, k) == "default" else getattr(
                self, k) for k in LIMITS}
            return Limits(**inherited).resolve_own(base, error, where)
        return self.resolve_own(base, error, where)

    def resolve_own(self, base: Mapping, error: Callable[..., ValueError] = ScenarioError,
                    where: str = "implementable") -> ResolvedLimits:
        """:meth:`resolve` without the scenario's ``[implementable]``."""
        n = len(base["initial"]["q0"])
        ccr = self.command_change_rms
        if ccr == "default":
            sat = base.get("plant", {}).get("saturation", math.inf)
            sat = [float(sat)] * n if not isinstance(sat, list) else [float(x) for x in sat]
            vals = tuple(DEFAULT_CHANGE_FRACTION * x for x in sat)
            ccr = None if all(math.isinf(v) for v in vals) else vals
            ccr_how = (f"default: {100 * DEFAULT_CHANGE_FRACTION:g} % of plant.saturation"
                       if ccr is not None else "none (the plant has no saturation limit; "
                       "set it in [" + where + "])")
        elif ccr is not None:
            vals = tuple(ccr) if isinstance(ccr, tuple) else (float(ccr),) * n
            if len(vals) != n:
                raise error(f"{where}.command_change_rms: needs one limit or {n} (one per "
                            f"joint), got {len(vals)}", key=f"{where}.command_change_rms")
            ccr, ccr_how = vals, "set"
        else:
            ccr_how = "off"
        sas = self.saturation_after_startup
        sas_how = "default" if sas == "default" else ("off" if sas is None else "set")
        if sas == "default":
            sas = DEFAULT_SATURATION_AFTER_STARTUP
        ccm = self.command_change_max
        if ccm == "default" or ccm is None:
            ccm, ccm_how = None, "off"
        else:
            vals = tuple(ccm) if isinstance(ccm, tuple) else (float(ccm),) * n
            if len(vals) != n:
                raise error(f"{where}.command_change_max: needs one limit or {n} (one per "
                            f"joint), got {len(vals)}", key=f"{where}.command_change_max")
            ccm, ccm_how = vals, "set"
        return ResolvedLimits(command_change_rms=ccr, saturation_after_startup=sas,
                              command_change_max=ccm,
                              how={"command_change_rms": ccr_how,
                                   "saturation_after_startup": sas_how,
                                   "command_change_max": ccm_how})


@dataclass(frozen=True)
class ResolvedLimits:
    """:class:`Limits` in numbers (``None``: the limit is off); ``how`` says where each
    came from (``default``, ``set``, ``off``)."""

    command_change_rms: tuple | None
    saturation_after_startup: float | None
    command_change_max: tuple | None = None
    how: dict = field(default_factory=dict)

    def margins(self, metrics: Mapping) -> dict[str, float]:
        """Per limit, ``max over joints of value / limit - 1`` (``command_change_rms``,
        ``command_change_max``) or ``max over joints of value - limit``
        (``saturation_after_startup``): <= 0 when it holds; ``nan`` when the run did not
        record the metric, ``inf`` for a NaN value (no sample in the window)."""
        out: dict[str, float] = {}
        for name in CHANGE_LIMITS:
            lims = getattr(self, name)
            if lims is None:
                continue
            v = metrics.get(name)
            if v is None:
                out[name] = math.nan
            else:
                r = [math.inf if x is None or math.isnan(x) else x / lim - 1.0
                     for x, lim in zip(v, lims, strict=True)]
                out[name] = max(r)
        if self.saturation_after_startup is not None:
            v = metrics.get("saturation_after_startup")
            if v is None:
                out["saturation_after_startup"] = math.nan
            else:
                out["saturation_after_startup"] = max(
                    math.inf if x is None or math.isnan(x) else x - self.saturation_after_startup
                    for x in v)
        return out

    def holds(self, metrics: Mapping) -> bool | None:
        """True when every limit holds for a run's ``metrics`` (the bounds not included),
        ``None`` when a limited metric was not recorded."""
        m = self.margins(metrics)
        if any(math.isnan(v) for v in m.values()):
            return None
        return all(v <= 0 for v in m.values())

    def describe(self) -> str:
        """``command_change_rms <= 20 / 20 / 20 N.m per sample, ...``-style text."""
        parts = []
        c = self.command_change_rms
        if c is not None:
            vals = "/".join(f"{v:g}" for v in c) if len(set(c)) > 1 else f"{c[0]:g}"
            parts.append(f"command_change_rms <= {vals} N.m per sample"
                         + (f" ({self.how['command_change_rms']})"
                            if "default" in self.how.get("command_change_rms", "") else ""))
        elif self.how.get("command_change_rms", "off") != "off":
            parts.append(f"command_change_rms: {self.how['command_change_rms']}")
        if self.saturation_after_startup is not None:
            parts.append(f"saturation_after_startup <= {self.saturation_after_startup:g}"
                         + (" (default)" if self.how.get("saturation_after_startup")
                            == "default" else ""))
        c = self.command_change_max
        if c is not None:
            vals = "/".join(f"{v:g}" for v in c) if len(set(c)) > 1 else f"{c[0]:g}"
            parts.append(f"command_change_max <= {vals} N.m per sample")
        return ", ".join(parts) if parts else "no limit"


def parse_limits(t: Mapping, where: str, error: Callable[..., ValueError] = ScenarioError,
                 extra: tuple[str, ...] = ()) -> Limits:
    """The limits of a table (``[implementable]``; a tuning's ``[constraints]``, whose other
    keys are ``extra``): each a number, ``command_change_rms`` and ``command_change_max``
    also a list (one per joint), or ``false`` to turn it off; missing: the default
    (``command_change_max``: off).  Named errors for a limit that is not
    positive and finite (``saturation_after_startup``: not in [0, 1))."""
    Table(t, where, error).only((*LIMITS, *extra))
    out: dict[str, Any] = {}
    for key in LIMITS:
        v = t.get(key, "default")
        name = f"{where}.{key}"
        if v is False:
            out[key] = None
            continue
        if v == "default":
            out[key] = v
            continue
        if key in CHANGE_LIMITS and isinstance(v, list):
            if not v:
                raise error(f"{name} must be a number or one per joint, got []", key=name)
            vals = tuple(_limit(x, f"{name}[{i}]", error) for i, x in enumerate(v))
            out[key] = vals
            continue
        if key in CHANGE_LIMITS:
            out[key] = _limit(v, name, error)
        else:
            x = number(v, name, error, finite=True) if not isinstance(v, bool) else v
            if isinstance(x, bool) or not 0 <= x < 1:
                raise error(f"{name} must be a fraction in [0, 1) (or false: no limit), got "
                            f"{v!r}", key=name)
            out[key] = float(x)
    return Limits(**out)


def _limit(v: Any, name: str, error: Callable[..., ValueError]) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
        raise error(f"{name} must be positive and finite (N.m per command sample), got {v!r}",
                    key=name)
    return float(v)


#: the limits of a scenario without an ``[implementable]`` table (every limit its default)
SCENARIO_DEFAULT = Limits()


def joint_verdicts(metrics: Mapping, limits: ResolvedLimits) -> list[bool] | None:
    """Per joint: inside its bounds for the whole run (``violation_time`` 0) and within
    every limit (``None`` when a limited metric or the violation time was not recorded,
    e.g. a run that diverged before its metrics window)."""
    viol = metrics.get("violation_time")
    if viol is None:
        return None
    n = len(viol)
    ok = [v is not None and v == 0.0 for v in viol]
    checks: list[tuple[Any, Sequence[float]]] = []
    for name in CHANGE_LIMITS:
        if getattr(limits, name) is not None:
            checks.append((metrics.get(name), getattr(limits, name)))
    if limits.saturation_after_startup is not None:
        checks.append((metrics.get("saturation_after_startup"),
                       [limits.saturation_after_startup] * n))
    for vals, lims in checks:
        if vals is None or len(vals) != n:
            return None
        ok = [o and x is not None and not math.isnan(x) and x <= lim
              for o, x, lim in zip(ok, vals, lims, strict=True)]
    return ok
