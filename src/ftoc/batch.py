"""Batch studies: run a scenario over a grid of parameter values, in parallel.

    from ftoc.batch import sweep
    table = sweep(scenario, {"controller.observer.gamma": [100, 500, 1000],
                             "plant.robot.payload": [0.0, 0.25]}, workers=2)
    table.save("results/sweep")            # sweep.csv + sweep.json, written atomically
    print(table.format())

Parameters are named by their dotted key in the scenario's serialised form (the keys of
``docs/scenarios.md``, as :meth:`Scenario.to_dict` writes them); each grid point is rebuilt
through :func:`ftoc.scenario.scenario_from_dict`, so it gets the same validation as a file.
Every point is checked before any simulation runs.  A point whose run stops on numerical
trouble is recorded with its status, not dropped.
"""

from __future__ import annotations

import copy
import csv
import io
import itertools
import json
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from ftoc.config import Scenario
from ftoc.record import SimulationError
from ftoc.result import _clean, atomic_write_bytes
from ftoc.run import simulate

#: per-joint metrics copied into each row (one column per joint)
ROW_METRICS = ("rms", "max_abs_error", "violation_time", "max_error_over_bound", "peak_u",
               "saturation_fraction")


def set_key(doc: Mapping, dotted: str, value) -> dict:
    """A deep copy of the nested mapping ``doc`` with ``dotted`` (e.g. ``"plant.noise.power"``)
    set to ``value``.  Every key on the path but the last must exist."""
    out = copy.deepcopy(dict(doc))
    *path, last = dotted.split(".")
    node = out
    for i, key in enumerate(path):
        if not isinstance(node, dict) or key not in node:
            raise ValueError(f"unknown key '{'.'.join(path[:i + 1])}' in sweep parameter "
                             f"'{dotted}'")
        node = node[key]
    if not isinstance(node, dict):
        raise ValueError(f"sweep parameter '{dotted}': '{'.'.join(path)}' is not a table")
    node[last] = value
    return out


def grid(params: Mapping[str, Sequence]) -> list[dict]:
    """The Cartesian product of the parameter values, as a list of {key: value}."""
    for key, values in params.items():
        if isinstance(values, str | bytes) or not isinstance(values, Sequence) or not values:
            raise ValueError(f"sweep parameter '{key}' needs a non-empty list of values")
    keys = list(params)
    return [dict(zip(keys, combo, strict=True))
            for combo in itertools.product(*(params[k] for k in keys))]


def _run_point(doc: dict) -> dict:
    """Worker: rebuild and run one scenario; return its metrics (no signals)."""
    from ftoc.scenario import scenario_from_dict

    sc = scenario_from_dict(doc)
    try:
        res = simulate(sc)
    except SimulationError as err:
        res = err.result
    return res.metrics


@dataclass
class SweepTable:
    """The rows of a sweep: the parameter values of each point and its metrics."""

    params: list[str]
    points: list[dict]
    metrics: list[dict]
    scenario: dict

    def rows(self) -> list[dict]:
        """Flat rows: parameters, status, then one column per metric and joint."""
        out = []
        for point, m in zip(self.points, self.metrics, strict=True):
            row = {k: point[k] for k in self.params}
            row["status"] = m["status"]
            for name in ROW_METRICS:
                for j, v in enumerate(m[name]):
                    row[f"{name}_{j + 1}"] = v
            row["wall_time_s"] = m["wall_time_s"]
            out.append(row)
        return out

    def to_csv(self) -> str:
        rows = self.rows()
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: json.dumps(_clean(v)) if isinstance(v, list | tuple) else v
                        for k, v in r.items()})
        return buf.getvalue()

    def save(self, out_dir) -> Path:
        """Write ``sweep.csv`` and ``sweep.json`` (points, metrics, base scenario)."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(out / "sweep.csv", self.to_csv().encode())
        doc = {"params": self.params, "points": self.points, "metrics": self.metrics,
               "scenario": self.scenario}
        atomic_write_bytes(out / "sweep.json", json.dumps(_clean(doc), indent=2).encode())
        return out

    def format(self) -> str:
        """A plain-text table: parameters, status, RMS per joint, time outside the bounds."""
        lines = []
        for point, m in zip(self.points, self.metrics, strict=True):
            par = ", ".join(f"{k}={point[k]}" for k in self.params)
            rms = " ".join(f"{x:.3e}" for x in m["rms"])
            viol = " ".join(f"{x:.2f}" for x in m["violation_time"])
            lines.append(f"{par}: {m['status']}; rms (rad) {rms}; outside (s) {viol}")
        return "\n".join(lines)


def sweep(scenario: Scenario | Mapping, params: Mapping[str, Sequence], *, workers: int = 1,
          progress: Callable[[int, int, dict], None] | None = None) -> SweepTable:
    """Run ``scenario`` at every point of the grid ``params`` (dotted key -> values).

    ``workers > 1`` runs points in that many processes (each loads the compiled loop from
    numba's cache).  ``progress(done, total, point)`` is called as points finish.
    """
    from ftoc.scenario import scenario_from_dict

    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers}")
    base = scenario.to_dict() if isinstance(scenario, Scenario) else dict(scenario)
    base = json.loads(json.dumps(_clean(base)))  # plain JSON types, as a file would give
    points = grid(params)
    docs = []
    for point in points:
        doc = base
        for key, value in point.items():
            doc = set_key(doc, key, value)
        try:
            scenario_from_dict(doc)  # validate every point before running any
        except ValueError as err:
            raise ValueError(f"sweep point {point}: {err}") from None
        docs.append(doc)
    metrics: list[dict | None] = [None] * len(docs)
    if workers == 1:
        for i, doc in enumerate(docs):
            metrics[i] = _run_point(doc)
            if progress:
                progress(i + 1, len(docs), points[i])
    else:
        with ProcessPoolExecutor(max_workers=int(workers)) as pool:
            futures = {pool.submit(_run_point, doc): i for i, doc in enumerate(docs)}
            done = 0
            from concurrent.futures import as_completed

            for fut in as_completed(futures):
                i = futures[fut]
                metrics[i] = fut.result()
                done += 1
                if progress:
                    progress(done, len(docs), points[i])
    return SweepTable(params=list(params), points=points, metrics=metrics, scenario=base)
