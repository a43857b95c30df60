"""Worst-case search: CMA-ES (the ``cma`` package) maximising a metric over a box.

The search runs in the unit cube (each key scaled to its ``[low, high]``; a sample outside
is evaluated at the nearest point of the cube, with a tiny penalty, so that a maximum on a
face, common for physical parameters, is reached exactly), a fixed seed and an ask/tell
interface (:class:`CmaSearch`), so that a study can evaluate a whole population in parallel
and replay a search on ``--resume``: the same seed asks for the same points, whose stored
results are then reused.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ftoc.studies.spec import StudyError, require

__all__ = ["CmaSearch", "maximize", "SearchResult", "FAIL_VALUE"]

#: the score of a run that diverged (worse than any finite metric value)
FAIL_VALUE = 1e6
#: weight of the squared distance outside the unit box (a sample outside is evaluated at the
#: nearest point of the box, so that the search reaches the box's faces exactly)
PENALTY = 1e-9


@dataclass
class SearchResult:
    """The best point of a search, its value and every evaluation in order."""

    x: dict
    value: float
    history: list[tuple[dict, float]] = field(default_factory=list)


class CmaSearch:
    """CMA-ES maximisation of a function over a box, by ask and tell.

    Parameters
    ----------
    box : mapping
        Name -> (low, high).
    budget : int
        Evaluations in all (the last population is cut to fit; it is not told).
    sigma0 : float
        Initial step, in box widths.
    popsize : int, optional
        Population size (cma's default ``4 + 3 ln(dim)`` when ``None``).
    seed : int
        The seed of cma's sampler (same seed, same points).
    """

    def __init__(self, box: Mapping[str, tuple[float, float]], budget: int, *,
                 sigma0: float = 0.3, popsize: int | None = None, seed: int = 1):
        cma = require("cma", "the worst-case search")
        if budget < 1:
            raise StudyError(f"worst-case budget must be >= 1 run, got {budget}")
        self.keys = list(box)
        self.lo = np.array([box[k][0] for k in self.keys], dtype=float)
        self.hi = np.array([box[k][1] for k in self.keys], dtype=float)
        self.budget = int(budget)
        self.used = 0
        opts = {"seed": int(seed) + 1, "verbose": -9, "CMA_active": True}
        if popsize is not None:
            opts["popsize"] = int(popsize)
        dim = len(self.keys)
        x0 = [0.5] * dim
        if dim == 1:  # cma needs dimension >= 2: add a dummy coordinate
            x0 = [0.5, 0.5]
        self._dummy = dim == 1
        self.es = cma.CMAEvolutionStrategy(x0, sigma0, opts)
        self._asked: list | None = None
        self.best: tuple[dict, float] | None = None
        self.history: list[tuple[dict, float]] = []

    @property
    def done(self) -> bool:
        """True when the budget is spent."""
        return self.used >= self.budget

    def ask(self) -> list[dict]:
        """The next points to evaluate (name -> value), at most the remaining budget."""
        if self.done:
            return []
        xs = self.es.ask()
        self._asked = xs
        n = min(len(xs), self.budget - self.used)
        return [self._point(x) for x in xs[:n]]

    def _point(self, x) -> dict:
        u = np.clip(np.asarray(x, dtype=float)[:len(self.keys)], 0.0, 1.0)
        v = self.lo + u * (self.hi - self.lo)
        return {k: float(v[i]) for i, k in enumerate(self.keys)}

    def tell(self, values: Sequence[float]) -> None:
        """The values of the points of the last :meth:`ask` (same order)."""
        assert self._asked is not None, "tell() without ask()"
        xs = self._asked[:len(values)]
        for x, v in zip(xs, values, strict=True):
            p = self._point(x)
            self.history.append((p, float(v)))
            if self.best is None or v > self.best[1]:
                self.best = (p, float(v))
        self.used += len(values)
        if len(values) == len(self._asked):
            self.es.tell(self._asked, [-_score(v) + PENALTY * _outside(x)
                                       for x, v in zip(xs, values, strict=True)])
        self._asked = None

    def result(self) -> SearchResult:
        """The best point so far."""
        if self.best is None:
            raise StudyError("the search has not evaluated any point")
        return SearchResult(x=self.best[0], value=self.best[1], history=list(self.history))


def _outside(x) -> float:
    u = np.asarray(x, dtype=float)
    return float(np.sum((u - np.clip(u, 0.0, 1.0)) ** 2))


def _score(v: float) -> float:
    return v if math.isfinite(v) else FAIL_VALUE


def maximize(f: Callable[[dict], float], box: Mapping[str, tuple[float, float]], budget: int,
             **kw) -> SearchResult:
    """Maximise ``f(point)`` over ``box`` with at most ``budget`` evaluations (one by one).

    Keywords go to :class:`CmaSearch`.
    """
    s = CmaSearch(box, budget, **kw)
    while not s.done:
        pts = s.ask()
        s.tell([float(f(p)) for p in pts])
    return s.result()
