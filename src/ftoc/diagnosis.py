"""What went wrong in a run, read from the engine's record (:mod:`ftoc.record`).

:func:`verdict` separates the numerical outcome (``numerics``: ``ok``/``diverged``) from the
constraint verdict (``constraint``: ``inside``/``violated``) and flags runs that are outside
their bounds by far (``meaningless``: :data:`MEANINGLESS_RATIO`, :data:`MEANINGLESS_RMS`);
:func:`failing_model` names the model whose numbers failed (the true robot's or the
observer's nominal one), re-evaluating the mass matrices at the last logged state when the
engine's status code does not say which.  :meth:`ftoc.result.Result.from_run` writes both
into the metrics.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ftoc.record import (
    PD_NOMINAL,
    PD_TRUE,
    STATUS_NONFINITE_STATE,
    STATUS_NONFINITE_U,
    STATUS_NOT_PD,
    STATUS_OK,
    STATUS_TEXT,
)

__all__ = ["MEANINGLESS_RATIO", "MEANINGLESS_RMS", "failing_model", "verdict"]

#: a run is *meaningless* when its error exceeds its bound by more than this factor ...
MEANINGLESS_RATIO = 10.0
#: ... or when its RMS error on some joint reaches this many rad (half a revolution)
MEANINGLESS_RMS = math.pi


def verdict(status: int, rms: np.ndarray, ratio: np.ndarray, viol: np.ndarray) -> dict:
    """The numerics outcome, the constraint verdict and the meaningless flag of a run."""
    numerics = "ok" if status == STATUS_OK else "diverged"
    reasons = []
    if status == STATUS_OK:
        worst = float(np.max(ratio)) if len(ratio) else 0.0
        if not math.isfinite(worst) or worst > MEANINGLESS_RATIO:
            j = int(np.nanargmax(ratio)) if np.any(np.isfinite(ratio)) else 0
            reasons.append(f"max |e|/bound = {worst:.3g} on joint {j + 1} exceeds "
                           f"{MEANINGLESS_RATIO:g}")
        big = [i for i, r in enumerate(rms) if not (math.isnan(r) or r < MEANINGLESS_RMS)]
        if big:
            reasons.append(f"rms = {float(rms[big[0]]):.3g} rad on joint {big[0] + 1} reaches "
                           f"pi rad")
    meaningless = bool(reasons)
    constraint = "violated" if np.any(np.asarray(viol) > 0) else "inside"
    if numerics == "diverged":
        verdict = "diverged"
    elif meaningless:
        verdict = "meaningless"
    else:
        verdict = "ok" if constraint == "inside" else "violated"
    out = {"verdict": verdict, "numerics": numerics,
           "numerics_reason": None if status == STATUS_OK else STATUS_TEXT[status],
           "constraint": constraint, "meaningless": meaningless,
           "meaningless_reasons": reasons}
    if meaningless:
        out["status"] = "meaningless"
    return out


def _is_pd(M: ArrayLike) -> bool:
    M = np.asarray(M, dtype=float)
    if not np.all(np.isfinite(M)):
        return False
    try:
        np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return False
    return True


def failing_model(sc: Any, status: int, index: int, sig: dict) -> dict:
    """Which model failed (``true``, ``nominal`` or both candidates), as far as the Python side
    can tell from the scenario and the last logged state."""
    n = sc.robot.n
    has_obs = hasattr(sc.controller, "observer")
    if status == STATUS_NONFINITE_STATE:
        if 0 <= index < 2 * n:
            return {"failing_model": "true",
                    "failing_component": f"the true robot's state "
                                         f"{'q' if index < n else 'qd'}[{index % n + 1}]"}
        if index >= 2 * n:
            return {"failing_model": "nominal",
                    "failing_component": f"the observer's state (nominal model) "
                                         f"xhat{(index - 2 * n) // n + 1}[{index % n + 1}]"}
    if status == STATUS_NONFINITE_U:
        return {"failing_model": "nominal",
                "failing_component": f"the controller (nominal model), joint {index + 1}"}
    if status == STATUS_NOT_PD:
        if index == PD_TRUE:  # the engine says which (runs of older versions: index -1)
            return {"failing_model": "true",
                    "failing_component": "the true robot's mass matrix M(q)"}
        if index == PD_NOMINAL:
            return {"failing_model": "nominal",
                    "failing_component": "the nominal mass matrix M0 of the observer"}
        if sc.plant.engine == "ftoc" and not has_obs:
            return {"failing_model": "true",
                    "failing_component": "the true robot's mass matrix M(q) (the nominal M0 "
                                         "is not factorised without an observer)"}
        # both are factorised: look at the last logged state
        bad = []
        rows = (np.flatnonzero(np.all(np.isfinite(sig["q"]), axis=1)) if len(sig["t"])
                else np.zeros(0, dtype=int))
        if len(rows):
            r = rows[-1]
            with contextlib.suppress(Exception):
                if not _is_pd(sc.plant.robot.mass(sig["q"][r])):
                    bad.append("true")
            with contextlib.suppress(Exception):
                if not _is_pd(sc.robot.mass(sig["y"][r])):
                    bad.append("nominal")
        if len(bad) == 1:
            which = bad[0]
            comp = ("the true robot's mass matrix M(q)" if which == "true"
                    else "the nominal mass matrix M0(y) of the observer")
            return {"failing_model": which, "failing_component": comp}
        return {"failing_model": "true or nominal",
                "failing_component": "the true M(q) or the observer's nominal M0(y): the "
                                     "engine does not say which"}
    return {"failing_model": None, "failing_component": None}
