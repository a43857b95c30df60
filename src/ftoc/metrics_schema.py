"""The schema of a run's ``metrics.json``: the entries its readers rely on, and their types.

:func:`check_metrics` checks a parsed document and names the first entry at fault
(``metrics.rms``) with the file, as a :class:`~ftoc.errors.ResultError`; :func:`read_metrics`
parses and checks a file.  ``ftoc show``, :meth:`ftoc.result.Result.load` and the studies'
store read runs through it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, NoReturn

from ftoc.errors import ResultError
from ftoc.record import IMPLEMENTABILITY

__all__ = ["check_metrics", "read_metrics"]

_PER_JOINT = ("rms", "rms_deg", "max_abs_error", "violation_time", "max_error_over_bound",
              "peak_u", "peak_u_cmd", "peak_u_applied", "saturation_fraction",
              *IMPLEMENTABILITY)
_NUMBERS = ("loop_time_s", "compile_time_s", "guarded_fraction", "first_guard_time", "end_time",
            "startup")
_INTEGERS = ("status_code", "guarded_evaluations", "controller_evaluations", "steps", "rows",
             "command_samples")
_STRINGS = ("controller", "status", "verdict", "numerics", "constraint", "run_id")


def _is_number(v: Any) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, int | float):
        return True
    return isinstance(v, str) and v.strip().lower() in ("nan", "inf", "-inf", "+inf")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_metrics(doc: Any, file: str | os.PathLike[str] | None = None) -> dict:
    """Check a parsed ``metrics.json``: the entries ``ftoc show`` reads have their types.

    Returns the document. Raises :class:`~ftoc.errors.ResultError` naming the entry
    (``metrics.rms``) and the file.
    """
    def bad(key: str, what: str) -> NoReturn:
        raise ResultError(f"{key} {what}", key=key, file=file)

    if not isinstance(doc, dict) or "metrics" not in doc:
        raise ResultError("not a run's metrics.json (no 'metrics' entry)", key="metrics",
                          file=file)
    m = doc["metrics"]
    if not isinstance(m, dict):
        bad("metrics", f"must be a table, got {type(m).__name__}")
    rms = m.get("rms")
    if not isinstance(rms, list) or not rms or not all(_is_number(x) for x in rms):
        bad("metrics.rms", f"must be a non-empty list of numbers, got {_short(rms)}")
    n = len(rms)
    for key in _PER_JOINT:
        if key in m:
            v = m[key]
            if not (isinstance(v, list) and len(v) == n and all(_is_number(x) for x in v)):
                bad(f"metrics.{key}", f"must be a list of {n} numbers (one per joint), "
                    f"got {_short(v)}")
    for key in _NUMBERS:
        if key in m and m[key] is not None and not _is_number(m[key]):
            bad(f"metrics.{key}", f"must be a number, got {_short(m[key])}")
    for key in _INTEGERS:
        if key in m and not _is_int(m[key]):
            bad(f"metrics.{key}", f"must be an integer, got {_short(m[key])}")
    for key in _STRINGS:
        if key in m and not isinstance(m[key], str):
            bad(f"metrics.{key}", f"must be a string, got {_short(m[key])}")
    if "guarded_evaluations_per_joint" in m:
        v = m["guarded_evaluations_per_joint"]
        if not (isinstance(v, list) and all(_is_number(x) for x in v)):
            bad("metrics.guarded_evaluations_per_joint", f"must be a list of numbers, "
                f"got {_short(v)}")
    for key in ("rms_window", "rms_window_requested", "metrics_window",
                "metrics_window_requested"):
        w = m.get(key)
        if w is not None and not (isinstance(w, list) and len(w) == 2
                                  and all(x is None or _is_number(x) for x in w)):
            bad(f"metrics.{key}", f"must be [start, end] in s, got {_short(w)}")
    if "failure" in m:
        f = m["failure"]
        if not isinstance(f, dict):
            bad("metrics.failure", f"must be a table, got {_short(f)}")
        for key, check in (("time", _is_number), ("step", _is_int), ("index", _is_int)):
            if key in f and not check(f[key]):
                bad(f"metrics.failure.{key}", f"has the wrong type: {_short(f[key])}")
    for key in ("mass_model", "failing_model", "numerics_reason", "rms_note"):
        if key in m and m[key] is not None and not isinstance(m[key], str):
            bad(f"metrics.{key}", f"must be a string, got {_short(m[key])}")
    if "implementable" in m:
        v = m["implementable"]
        if not (isinstance(v, list) and len(v) == n and all(isinstance(x, bool) for x in v)):
            bad("metrics.implementable", f"must be a list of {n} booleans (one per joint), "
                f"got {_short(v)}")
    if "implementable_limits" in m and not isinstance(m["implementable_limits"], dict):
        bad("metrics.implementable_limits", f"must be a table, got "
            f"{_short(m['implementable_limits'])}")
    if "meaningless" in m and not isinstance(m["meaningless"], bool):
        bad("metrics.meaningless", f"must be true or false, got {_short(m['meaningless'])}")
    sc = doc.get("scenario")
    if sc is not None:
        if not isinstance(sc, dict):
            bad("scenario", f"must be a table, got {type(sc).__name__}")
        if "name" in sc and not isinstance(sc["name"], str | int | float):
            bad("scenario.name", f"must be a string, got {_short(sc['name'])}")
        sim = sc.get("sim", {})
        if not isinstance(sim, dict):
            bad("scenario.sim", f"must be a table, got {type(sim).__name__}")
        for key in ("duration", "dt", "sample_period"):
            if sim.get(key) is not None and not _is_number(sim[key]):
                bad(f"scenario.sim.{key}", f"must be a number, got {_short(sim[key])}")
        if "timing" in sim and not isinstance(sim["timing"], str):
            bad("scenario.sim.timing", f"must be a string, got {_short(sim['timing'])}")
    return doc


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def read_metrics(path: str | os.PathLike[str]) -> tuple[dict, Path]:
    """Parse and check a run's ``metrics.json`` (a file or a run folder); return (doc, file)."""
    p = Path(path)
    if p.is_dir():
        p = p / "metrics.json"
    try:
        data = p.read_bytes()
    except IsADirectoryError:  # pragma: no cover - raced
        raise ResultError("is a folder, not a metrics.json", key="metrics", file=p) from None
    try:
        doc = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        msg = " ".join(str(err).split())
        raise ResultError(f"not valid JSON ({msg})", key="metrics", file=p) from None
    except RecursionError:
        raise ResultError("not valid JSON (nested too deeply)", key="metrics",
                          file=p) from None
    return check_metrics(doc, p), p
