"""Reports of a study store: probability of holding the bounds (Wilson interval), quantiles,
peak torque and saturation, the worst point (as a scenario TOML), and the export to a table.

Statistics use the ``grid``/``random`` points only (a sample of the study's distribution);
the ``worst_case`` points (chosen by the search) count only for the worst point.  A point is
*inside* when its run finished (``ok``) with zero time outside the bounds on every joint; a
``diverged`` run counts as outside; an ``error`` point (the run raised) is left out of the
statistics and counted apart.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ftoc._format import series_format
from ftoc.studies.spec import PER_JOINT_METRICS, StudyError
from ftoc.studies.store import STORE_NAME, StudyStore

__all__ = ["wilson", "quantiles", "Group", "summarise", "format_report", "worst_point",
           "write_worst", "to_frame", "export", "open_store", "Z95"]

#: the standard normal quantile of 97.5 %
Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a proportion ``k / n`` (95 % for the default ``z``).

    Returns ``(nan, nan)`` when ``n == 0``.
    """
    if n <= 0:
        return (math.nan, math.nan)
    if not 0 <= k <= n:
        raise ValueError(f"wilson: need 0 <= k <= n, got k = {k}, n = {n}")
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    # exactly 0 (k = 0) and 1 (k = n) in exact arithmetic; rounding leaves ~1e-18 there
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (lo, hi)


def quantiles(x: Sequence[float], qs: Sequence[float] = (0.5, 0.95, 1.0)) -> list[float]:
    """``numpy.quantile`` (linear interpolation) of the finite values of ``x``; nan if none."""
    a = np.asarray([v for v in x if v is not None], dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return [math.nan] * len(qs)
    return [float(v) for v in np.quantile(a, qs)]


def open_store(out_dir: str | Path) -> StudyStore:
    """The store of a study folder, opened read-only and checked
    (:meth:`StudyStore.open_read`); :class:`StudyError` if there is none, or it is not a
    readable ftoc store."""
    p = Path(out_dir)
    db = p / STORE_NAME if p.is_dir() else p
    if not db.is_file():
        raise StudyError(f"{p}: no {STORE_NAME} here (run 'ftoc study run STUDY.toml --out "
                         f"{p}' first)")
    return StudyStore.open_read(db)


@dataclass
class Group:
    """The statistics of one (grid cell, controller)."""

    cell: int
    label: str
    controller: str
    n: int = 0
    inside: int = 0
    diverged: int = 0
    errors: int = 0
    pending: int = 0
    rows: list = field(default_factory=list)

    @property
    def probability(self) -> float:
        """The fraction of points inside the bounds."""
        return self.inside / self.n if self.n else math.nan

    @property
    def interval(self) -> tuple[float, float]:
        """Its Wilson 95 % interval."""
        return wilson(self.inside, self.n)

    def metric(self, name: str, joint: int | None = None) -> list[float]:
        """A metric over the finished (``ok``) points: joint ``joint`` or the max over them."""
        out = []
        for r in self.rows:
            if r["status"] != "ok" or name not in r["metrics"]:
                continue
            v = r["metrics"][name]
            if isinstance(v, list):
                v = max(v) if joint is None else v[joint]
            out.append(float(v))
        return out


def _inside(metrics: dict) -> bool:
    if "violation_time" in metrics:
        return max(metrics["violation_time"]) == 0.0
    if "max_error_over_bound" in metrics:
        return max(metrics["max_error_over_bound"]) < 1.0
    raise StudyError("the study recorded neither violation_time nor max_error_over_bound: "
                     "no probability of holding the bounds")


def summarise(store: StudyStore, rows: list[dict] | None = None) -> list[Group]:
    """One :class:`Group` per (grid cell, controller), from the grid/random points
    (``rows``: the store's rows, if already read; the points of ``ftoc tune``'s trials,
    phase ``tune``, are left out like the worst-case search's)."""
    cells = store.cells()
    groups: dict[tuple[int, str], Group] = {}
    for r in store.rows() if rows is None else rows:
        if r["phase"] in ("worst_case", "tune"):
            continue
        ctrl = (r["metrics"] or {}).get("controller") or "?"
        label = cells.get(r["cell"], {}).get("label", str(r["cell"]))
        g = groups.get((r["cell"], ctrl))
        if g is None and r["status"] in ("pending", "error"):
            g = next((x for (c, _), x in groups.items() if c == r["cell"]), None)
        if g is None:
            g = groups.setdefault((r["cell"], ctrl), Group(r["cell"], label, ctrl))
        if r["status"] == "pending":
            g.pending += 1
            continue
        if r["status"] == "error":
            g.errors += 1
            continue
        g.n += 1
        g.rows.append(r)
        if r["status"] == "diverged":
            g.diverged += 1
        elif _inside(r["metrics"]):
            g.inside += 1
    return [groups[k] for k in sorted(groups)]


def _score(r: dict) -> float:
    if r["status"] == "diverged":
        return math.inf
    if r["status"] != "ok":
        return -math.inf
    m = r["metrics"]
    if "window_max_error_over_bound" in m:
        return max(m["window_max_error_over_bound"])
    if "max_error_over_bound" in m:
        return max(m["max_error_over_bound"])
    return max(m.get("rms", [-math.inf]))


def worst_point(store: StudyStore, cell: int | None = None,
                rows: list[dict] | None = None) -> dict | None:
    """The row with the largest max |e|/bound (over ``study.window`` if the study has one; a
    diverged run first), of a cell or of all, among every finished point including the
    worst-case search."""
    rows = [r for r in (store.rows() if rows is None else rows)
            if r["status"] in ("ok", "diverged") and (cell is None or r["cell"] == cell)]
    if not rows:
        return None
    return max(rows, key=lambda r: (_score(r), -r["idx"]))


def write_worst(store: StudyStore, row: dict, path: str | Path) -> Path:
    """Write the scenario of ``row`` as TOML (``ftoc simulate`` reproduces its metrics)."""
    from ftoc.scenario import scenario_to_toml
    from ftoc.studies.points import point_doc

    spec = store.spec()
    doc = point_doc(spec, row["params"])
    doc["name"] = f"{spec.name}_point{row['idx']}"
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    head = (f"# worst point of study {spec.name!r}: point {row['idx']} ({row['phase']}, "
            f"cell {row['cell']}), max |e|/bound = {_score(row):.6g}\n"
            f"# parameters: {json.dumps(row['params'])}\n")
    p.write_text(head + scenario_to_toml(doc))
    return p


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _f(v: float, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return f"{v:.{digits}g}"


def format_report(store: StudyStore, worst_dir: str | Path | None = None) -> str:
    """The text of ``ftoc study show``; with ``worst_dir``, the worst point of each cell is
    written there as ``worst_cell<i>.toml``."""
    spec = store.spec()
    counts = store.counts()
    all_rows = store.rows()
    total = sum(counts.values())
    lines = [f"study {spec.name!r}: {total} points; " + ", ".join(
        f"{v} {k}" for k, v in sorted(counts.items()))]
    for g in summarise(store, all_rows):
        lo, hi = g.interval
        n_joints = max((len(r["metrics"].get("rms", [])) for r in g.rows if r["metrics"]),
                       default=0)
        lines.append("")
        lines.append(f"[cell {g.cell}] {g.label} | controller {g.controller}")
        extra = []
        if g.diverged:
            extra.append(f"{g.diverged} diverged")
        if g.errors:
            extra.append(f"{g.errors} errors (not counted)")
        if g.pending:
            extra.append(f"{g.pending} pending")
        pf = series_format((g.probability, lo, hi))
        lines.append(f"  inside the bounds: {g.inside}/{g.n} = {pf(g.probability)}  "
                     f"Wilson 95 % [{pf(lo)}, {pf(hi)}]"
                     + (f"  ({', '.join(extra)})" if extra else ""))
        lines.append(f"  {'quantile 50 / 95 / max':<28}" + "".join(
            f" {'joint ' + str(j + 1):>29}" for j in range(n_joints)))
        for name, label in (("rms", "rms (rad)"), ("max_error_over_bound", "max |e|/bound"),
                            ("window_max_error_over_bound",
                             f"max |e|/bound {_window_text(spec.window)}"),
                            ("peak_u", "peak |u| (N.m)"),
                            ("saturation_fraction", "saturated fraction")):
            if not any(name in (r["metrics"] or {}) for r in g.rows):
                continue
            qs = [quantiles(g.metric(name, j)) for j in range(n_joints)]
            fmt = series_format(v for q in qs for v in q)  # one format for the whole row
            cols = [" / ".join("-" if _missing(v) else fmt(v) for v in q) for q in qs]
            lines.append(f"  {label:<28}" + "".join(f" {c:>29}" for c in cols))
    if spec.worst_case is not None:
        lines.append("")
        lines.append(f"worst-case search (CMA-ES, {spec.worst_case.budget} runs per cell, "
                     f"max over joints of {spec.worst_case.metric}):")
    cells = store.cells()
    by_cell: dict[int, list[dict]] = {}
    for r in all_rows:
        by_cell.setdefault(r["cell"], []).append(r)
    for ci in sorted(cells):
        row = worst_point(store, ci, by_cell.get(ci, []))
        if row is None:
            continue
        where = ""
        if worst_dir is not None:
            where = f" -> {write_worst(store, row, Path(worst_dir) / f'worst_cell{ci}.toml')}"
        wc_rows = [r for r in by_cell.get(ci, []) if r["phase"] == "worst_case"
                   and r["status"] in ("ok", "diverged")]
        best_wc = max((_score(r) for r in wc_rows), default=None)
        lines.append(f"worst point of cell {ci} ({cells[ci]['label']}): point {row['idx']} "
                     f"({row['phase']}), max |e|/bound {_f(_score(row), 4)}"
                     + (f"; search best {_f(best_wc, 4)}" if best_wc is not None else "")
                     + f"; {_params_text(row['params'], cells[ci]['axes'])}{where}")
    return "\n".join(lines)


def _window_text(window) -> str:
    if not window:
        return ""
    return f"t>={window[0]:g}" + (f",<={window[1]:g}" if window[1] is not None else "")


def _params_text(params: dict, axes: dict) -> str:
    shown = {k: v for k, v in params.items() if k not in axes}
    return ", ".join(f"{k}={_f(v, 6) if isinstance(v, float) else v}"
                     for k, v in shown.items()) or "(cell parameters only)"


def to_frame(store: StudyStore):
    """The points as a ``pandas.DataFrame``: one column per parameter, metric and joint."""
    from ftoc.export import pandas_module

    pd = pandas_module("studies", "ftoc study export")
    cells = store.cells()
    recs: list[dict[str, Any]] = []
    for r in store.rows():
        rec: dict[str, Any] = {"index": r["idx"], "phase": r["phase"], "cell": r["cell"],
                               "cell_label": cells.get(r["cell"], {}).get("label"),
                               "sample": r["sample"]}
        for k, v in r["params"].items():
            rec[k] = json.dumps(v) if isinstance(v, list | dict) else v
        rec.update({"status": r["status"], "status_code": r["status_code"],
                    "error": r["error"], "wall_time_s": r["wall_time"],
                    "loop_time_s": r["loop_time"], "worker": r["worker"],
                    "attempts": r["attempts"]})
        m = r["metrics"] or {}
        rec["controller"] = m.get("controller")
        for name, v in m.items():
            if name in ("controller", "status", "status_code", "failure"):
                continue
            if isinstance(v, list):
                for j, x in enumerate(v):
                    rec[f"{name}_{j + 1}"] = x
            else:
                rec[name] = v
        recs.append(rec)
    df = pd.DataFrame.from_records(recs)
    for c in df.columns:  # integer parameters (seeds) stay integers where a row lacks them
        vals = [v for v in df[c] if v is not None and not (isinstance(v, float) and
                                                           math.isnan(v))]
        if vals and all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
            df[c] = df[c].astype("Int64")
    for name in PER_JOINT_METRICS:  # numeric columns stay float even if a row lacks them
        for c in [c for c in df.columns if c.startswith(name + "_") and c[len(name) + 1:]
                  .isdigit()]:
            df[c] = pd.to_numeric(df[c], errors="coerce")
    return df


def export(out_dir: str | Path, dest: str | Path | None = None) -> list[Path]:
    """Write ``points.parquet`` and ``points.csv`` of the study in ``out_dir`` (to ``dest``,
    default ``out_dir``)."""
    from ftoc.export import check_pyarrow

    with open_store(out_dir) as store:
        df = to_frame(store)
    check_pyarrow("studies", "ftoc study export (parquet)")
    d = Path(dest) if dest is not None else Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    pq, csv = d / "points.parquet", d / "points.csv"
    df.to_parquet(pq, index=False)
    df.to_csv(csv, index=False)
    return [pq, csv]
