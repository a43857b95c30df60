"""The worst-case phase of a study: CMA-ES per grid cell, on the runner.

After the grid and random points, ``[worst_case]`` maximises ``metric`` (its largest value
over the joints, :func:`ftoc.studies.outcome.metric_value`) over a box of keys in every grid
cell (:class:`ftoc.studies.search.CmaSearch`), all cells' populations in parallel.  Each
asked point is stored before it runs; on ``resume`` the stored results are replayed to the
searches, which therefore ask the same points again.
"""

from __future__ import annotations

import math
from typing import cast

from ftoc.studies.outcome import metric_value
from ftoc.studies.points import Point, cells, n_points
from ftoc.studies.runner import Runner
from ftoc.studies.spec import StudyError, StudySpec, WorstCaseSpec
from ftoc.studies.store import StudyStore

__all__ = ["run_worst_case", "worst_case_pending"]


def worst_case_pending(spec: StudySpec, store: StudyStore) -> int:
    """The worst-case runs of ``spec`` not yet finished in ``store``."""
    if spec.worst_case is None:
        return 0
    done = store.conn.execute("SELECT COUNT(*) FROM points WHERE phase = 'worst_case' AND "
                              "status != 'pending'").fetchone()[0]
    return len(cells(spec)) * spec.worst_case.budget - done


def run_worst_case(spec: StudySpec, store: StudyStore, runner: Runner) -> dict:
    """CMA-ES per grid cell, all cells' populations in parallel; replays stored results."""
    import json

    from ftoc.studies.search import CmaSearch

    wc = cast(WorstCaseSpec, spec.worst_case)  # (called for a study with [worst_case])
    first = n_points(spec)
    searches = {c.index: CmaSearch(wc.box, wc.budget, sigma0=wc.sigma0, popsize=wc.popsize,
                                   seed=wc.seed) for c in cells(spec)}
    cell_params = {c.index: c.params for c in cells(spec)}
    while any(not s.done for s in searches.values()):
        asked: dict[int, list[tuple[int, dict]]] = {}
        todo = []
        for ci, s in searches.items():
            if s.done:
                continue
            pts = []
            for k, x in enumerate(s.ask()):
                index = first + ci * wc.budget + s.used + k
                params = {**cell_params[ci], **x}
                pts.append((index, params))
                row = store.get(index)
                if row is None:
                    store.add_points([Point(index=index, phase="worst_case", cell=ci,
                                            params=params, sample=s.used + k)])
                elif row["status"] != "pending":
                    if json.dumps(row["params"]) != json.dumps(json.loads(
                            json.dumps(params))):
                        raise StudyError(f"{store.path}: stored worst-case point {index} has "
                                         f"other parameters than this run's search")
                    continue
                todo.append((index, ci, params))
            asked[ci] = pts
        runner.run_all(todo)
        for ci, pts in asked.items():
            values = [metric_value(store.get(i), wc.metric) for i, _ in pts]
            searches[ci].tell([0.0 if math.isnan(v) else v for v in values])
    out = {}
    for ci, s in searches.items():
        r = s.result()
        out[ci] = {"x": r.x, "value": r.value}
    return out
