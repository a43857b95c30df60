"""Reports of a study store: the probabilities of holding the bounds and of being
implementable (Wilson intervals), quantiles of the metrics, the worst point (as a scenario
TOML), paired comparisons of cells on the same draws (McNemar's exact test) and the export
to a table.

Statistics use the ``grid``/``random`` points only (a sample of the study's distribution);
the ``worst_case`` points (chosen by the search) count only for the worst point.  A point is
*inside* when its run finished (``ok``) with zero time outside the bounds on every joint; a
``diverged`` run counts as outside; an ``error`` point (the run raised) is left out of the
statistics and counted apart.  A point is *implementable* when it is inside and meets the
study's implementability limits (``[implementable]``, :class:`ftoc.studies.spec.Limits`).
Each cell's counts are its own: cells share their draws (common random numbers), so two
cells are compared by pairing their points sample by sample (:func:`paired`), never by
pooling their counts as if they were independent.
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
from ftoc.studies.points import base_doc
from ftoc.studies.spec import (
    IMPLEMENTABILITY_METRICS,
    PER_JOINT_METRICS,
    ResolvedLimits,
    StudyError,
    StudySpec,
)
from ftoc.studies.store import STORE_NAME, StudyStore

__all__ = ["wilson", "quantiles", "Group", "summarise", "format_report", "worst_point",
           "write_worst", "to_frame", "export", "open_store", "Z95", "mcnemar_exact",
           "Paired", "paired", "format_compare", "study_limits", "verdicts"]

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


def mcnemar_exact(b: int, c: int) -> float:
    """McNemar's exact test: the two-sided p-value of ``b`` pairs that changed one way and
    ``c`` the other, under the hypothesis that both ways are equally likely.

    It is the binomial test of ``b`` successes in ``b + c`` trials with probability 1/2:
    ``min(1, 2 P(X <= min(b, c)))``, ``X ~ Binomial(b + c, 1/2)``; 1 when ``b + c = 0``.
    """
    if b < 0 or c < 0:
        raise ValueError(f"mcnemar_exact: needs b, c >= 0, got b = {b}, c = {c}")
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    # sum of C(n, i) / 2^n for i <= k, in exact integers
    tail = sum(math.comb(n, i) for i in range(k + 1))
    return min(1.0, 2.0 * tail / 2.0 ** n)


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
    implementable: int = 0
    #: points whose implementability could not be judged (a limited metric not recorded)
    unjudged: int = 0
    #: points that stopped at their first violation (``study.stop_on``; truncated metrics)
    truncated: int = 0
    rows: list = field(default_factory=list)

    @property
    def probability(self) -> float:
        """The fraction of points inside the bounds."""
        return self.inside / self.n if self.n else math.nan

    @property
    def interval(self) -> tuple[float, float]:
        """Its Wilson 95 % interval."""
        return wilson(self.inside, self.n)

    @property
    def p_implementable(self) -> float:
        """The fraction of points inside the bounds and within the limits (``nan`` when a
        point could not be judged)."""
        return self.implementable / self.n if self.n and not self.unjudged else math.nan

    @property
    def implementable_interval(self) -> tuple[float, float]:
        """Its Wilson 95 % interval."""
        if self.unjudged:
            return (math.nan, math.nan)
        return wilson(self.implementable, self.n)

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


def study_limits(spec: StudySpec) -> ResolvedLimits:
    """The study's implementability limits in numbers (defaults resolved on its base)."""
    return spec.limits.resolve(base_doc(spec))


def verdicts(row: dict, limits: ResolvedLimits) -> tuple[bool | None, bool | None]:
    """``(inside, implementable)`` of a finished point (``None``: not judged: an ``error`` or
    pending point, or a limited metric not recorded); a diverged run is neither."""
    if row["status"] == "diverged":
        return False, False
    if row["status"] != "ok":
        return None, None
    inside = _inside(row["metrics"])
    ok = limits.holds(row["metrics"])
    return inside, (None if ok is None else inside and ok)


def summarise(store: StudyStore, rows: list[dict] | None = None,
              limits: ResolvedLimits | None = None) -> list[Group]:
    """One :class:`Group` per (grid cell, controller), from the grid/random points
    (``rows``: the store's rows, if already read; the points of ``ftoc tune``'s trials,
    phase ``tune``, are left out like the worst-case search's; ``limits``: the
    implementability limits, default the study's)."""
    if limits is None:
        limits = study_limits(store.spec())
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
        inside, impl = verdicts(r, limits)
        g.diverged += r["status"] == "diverged"
        g.truncated += bool(r.get("truncated"))
        g.inside += bool(inside)
        if impl is None:
            g.unjudged += 1
        else:
            g.implementable += impl
    return [groups[k] for k in sorted(groups)]


@dataclass
class Paired:
    """Two groups compared on the same draws (their points paired by sample index).

    ``both``, ``only_a``, ``only_b``, ``neither``: pairs by verdict (``only_a``: A holds, B
    does not); ``p``: McNemar's exact two-sided p-value of ``only_a`` against ``only_b``;
    ``n``: the pairs judged on both sides.
    """

    a: Group
    b: Group
    what: str
    both: int
    only_a: int
    only_b: int
    neither: int

    @property
    def n(self) -> int:
        return self.both + self.only_a + self.only_b + self.neither

    @property
    def p(self) -> float:
        return mcnemar_exact(self.only_a, self.only_b)


def paired(a: Group, b: Group, limits: ResolvedLimits) -> list[Paired]:
    """McNemar's tables of ``a`` against ``b`` for ``inside`` and ``implementable``: their
    points paired by ``sample`` (the draws they share); a sample judged on one side only
    (an error point, a metric not recorded) is left out of that table."""
    out = []
    for k, what in ((0, "inside"), (1, "implementable")):
        va = {r["sample"]: verdicts(r, limits)[k] for r in a.rows}
        vb = {r["sample"]: verdicts(r, limits)[k] for r in b.rows}
        t = {(True, True): 0, (True, False): 0, (False, True): 0, (False, False): 0}
        for s_, x in va.items():
            y = vb.get(s_)
            if x is None or y is None:
                continue
            t[(bool(x), bool(y))] += 1
        out.append(Paired(a, b, what, t[(True, True)], t[(True, False)], t[(False, True)],
                          t[(False, False)]))
    return out


def format_compare(store: StudyStore, a: int | None = None, b: int | None = None) -> str:
    """The text of ``ftoc study compare``: cells ``a`` and ``b`` in detail, or (neither
    given) one line per pair of cells, each with McNemar's exact test on the paired
    verdicts."""
    spec = store.spec()
    limits = study_limits(spec)
    groups = summarise(store, limits=limits)
    by_cell: dict[int, Group] = {}
    for g in groups:
        by_cell.setdefault(g.cell, g)
    lines = [f"study {spec.name!r}: paired comparisons on the same draws (points paired by "
             f"sample index; McNemar's exact test, two-sided)",
             f"implementable: inside the bounds and {limits.describe()}"]
    if a is not None or b is not None:
        for c in (a, b):
            if c not in by_cell:
                raise StudyError(f"study compare: no cell {c} (cells: "
                                 f"{', '.join(str(i) for i in sorted(by_cell))})")
        assert a is not None and b is not None  # neither is a cell key otherwise
        ga, gb = by_cell[a], by_cell[b]
        lines += ["", f"A = [cell {a}] {ga.label} | controller {ga.controller}",
                  f"B = [cell {b}] {gb.label} | controller {gb.controller}"]
        for t in paired(ga, gb, limits):
            lines += ["", f"{t.what}: {t.n} pairs",
                      f"  {'':>14} {'B holds':>9} {'B fails':>9}",
                      f"  {'A holds':>14} {t.both:>9} {t.only_a:>9}",
                      f"  {'A fails':>14} {t.only_b:>9} {t.neither:>9}",
                      f"  discordant pairs {t.only_a} (A only) against {t.only_b} (B only): "
                      f"exact p = {t.p:.3g}"]
        return "\n".join(lines)
    lines += ["", f"{'A':>3} {'B':>3} {'pairs':>6} | inside: {'A only':>6} {'B only':>6} "
              f"{'p':>8} | implementable: {'A only':>6} {'B only':>6} {'p':>8}"]
    cs = sorted(by_cell)
    for i, ca in enumerate(cs):
        for cb in cs[i + 1:]:
            ti, tm = paired(by_cell[ca], by_cell[cb], limits)
            lines.append(f"{ca:>3} {cb:>3} {ti.n:>6} | inside: {ti.only_a:>6} {ti.only_b:>6} "
                         f"{ti.p:>8.3g} | implementable: {tm.only_a:>6} {tm.only_b:>6} "
                         f"{tm.p:>8.3g}")
    lines += ["", "cells: " + "; ".join(f"{c} = {by_cell[c].label}" for c in cs),
              "A small p says the two cells' verdicts differ on the same draws by more than "
              "chance; with many pairs compared, some small p are expected by chance alone "
              "(at 0.05, one in twenty)."]
    return "\n".join(lines)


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
    limits = study_limits(spec)
    lines = [f"study {spec.name!r}: {total} points; " + ", ".join(
        f"{v} {k}" for k, v in sorted(counts.items())),
        f"implementable: inside the bounds and {limits.describe()}",
        "metrics over each point's RMS window unless named otherwise; paired comparisons "
        "of cells on the same draws: ftoc study compare DIR"]
    if (stop_on := getattr(spec, "stop_on", "end")) != "end":
        lines.append(f"stop_on = {stop_on!r}: a grid/random point stops at its first step "
                     f"outside the bounds (truncated); its RMS, fractions and rates are NaN and "
                     f"left out of the quantiles, its maxima are those up to the stop (lower "
                     f"bounds)")
    for g in summarise(store, all_rows, limits):
        lo, hi = g.interval
        # the joints: the length of any per-joint metric the study records (not only rms)
        n_joints = max((len(v) for r in g.rows if r["metrics"]
                        for k, v in r["metrics"].items()
                        if k in PER_JOINT_METRICS and isinstance(v, list)), default=0)
        lines.append("")
        lines.append(f"[cell {g.cell}] {g.label} | controller {g.controller}")
        extra = []
        if g.diverged:
            extra.append(f"{g.diverged} diverged")
        if g.truncated:
            extra.append(f"{g.truncated} truncated")
        if g.errors:
            extra.append(f"{g.errors} errors (not counted)")
        if g.pending:
            extra.append(f"{g.pending} pending")
        pf = series_format((g.probability, lo, hi))
        lines.append(f"  inside the bounds: {g.inside}/{g.n} = {pf(g.probability)}  "
                     f"Wilson 95 % [{pf(lo)}, {pf(hi)}]"
                     + (f"  ({', '.join(extra)})" if extra else ""))
        if g.unjudged:
            lines.append(f"  implementable: not judged ({g.unjudged} points did not record "
                         f"the limited metrics)")
        else:
            ilo, ihi = g.implementable_interval
            pi = series_format((g.p_implementable, ilo, ihi))
            lines.append(f"  implementable:     {g.implementable}/{g.n} = "
                         f"{pi(g.p_implementable)}  Wilson 95 % [{pi(ilo)}, {pi(ihi)}]")
        lines.append(f"  {'quantile 50 / 95 / max':<28}" + "".join(
            f" {'joint ' + str(j + 1):>29}" for j in range(n_joints)))
        for name, label in (("rms", "rms (rad)"), ("max_error_over_bound", "max |e|/bound"),
                            ("window_max_error_over_bound",
                             f"max |e|/bound {_window_text(spec.window)}"),
                            ("peak_u", "peak |u| (N.m)"),
                            ("saturation_fraction", "saturated fraction"),
                            *_IMPL_LABELS):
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


#: the implementability metrics' rows in ``study show``: (metric, label with its unit)
_IMPL_LABELS = tuple((k, lab) for k, lab in (
    ("command_change_rms", "du per sample rms (N.m)"),
    ("command_change_max", "largest du after start-up (N.m)"),
    ("command_variation_rate", "variation rate (N.m/s)"),
    ("command_reversal_fraction", "reversal fraction"),
    ("command_rms", "command rms (N.m)"),
    ("torque_rms", "torque rms (N.m)"),
    ("mechanical_work", "mechanical work (J)"),
    ("saturation_after_startup", "saturated after start-up")) if k in IMPLEMENTABILITY_METRICS)


def _window_text(window) -> str:
    if not window:
        return "(RMS window)"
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
    limits = study_limits(store.spec())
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
                    "attempts": r["attempts"],
                    "truncated": None if r.get("truncated") is None else bool(r["truncated"])})
        m = r["metrics"] or {}
        rec["controller"] = m.get("controller")
        rec["inside"], rec["implementable"] = verdicts(r, limits)
        for name, v in m.items():
            if name in ("controller", "status", "status_code", "failure", "truncated"):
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
