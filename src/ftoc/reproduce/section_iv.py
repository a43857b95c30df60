"""Section IV of the paper: the three controllers (and the PPC peer) on the Section IV
scenario, Table 1 beside the paper's, and the constraint verdicts.

The scenario is :func:`ftoc.paper.reproduction_scenario` with its documented defaults
(``docs/reproduction.md``); Figures 3-7 of these runs are drawn by
:mod:`ftoc.reproduce.drawing`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ftoc.paper import CONTROLLERS, FORCE_ONSET, PAPER_TABLE1, reproduction_scenario
from ftoc.result import Result
from ftoc.run import simulate


def run_all(out_dir: Path | None = None, progress=print, scenario=None, *,
            save: Callable[[Result, Path], object] | None = None,
            **overrides) -> dict[str, Result]:
    """Run the three controllers; save each run under ``out_dir/runs/<name>`` if given
    (through ``save(result, folder)`` if given, else :meth:`~ftoc.result.Result.save`).

    ``scenario`` (a :class:`~ftoc.config.Scenario`, any robot): run the three controllers on
    it instead of the paper's (its own controller is replaced through
    :func:`ftoc.scenario.controller_for`, keeping the gains FBCST and the proposed controller
    share); default: :func:`ftoc.paper.reproduction_scenario` with ``overrides``.
    """
    results = {}
    for i, name in enumerate(CONTROLLERS, 1):
        progress(f"[{i}/{len(CONTROLLERS)}] {name:8s} ... ", end="")
        t0 = time.perf_counter()
        if scenario is None:
            sc = reproduction_scenario(name, **overrides)
        else:
            from ftoc.scenario import controller_for

            sc = scenario.with_(controller=controller_for(name, scenario.controller,
                                                          n=scenario.robot.n))
        res = simulate(sc)
        progress(f"done in {time.perf_counter() - t0:5.1f} s "
                 f"({res.metrics['steps']} steps, {res.metrics['loop_time_s']:.2f} s in the loop)")
        if out_dir is not None:
            (save or Result.save)(res, Path(out_dir) / "runs" / name)
        results[name] = res
    return results


def violation_split(res: Result, t_split: float = FORCE_ONSET) -> tuple[np.ndarray, np.ndarray]:
    """Seconds outside the bounds before and after ``t_split``, per joint (logged samples)."""
    s = res.signals
    t = s["t"]
    dt_log = t[1] - t[0]
    out = (s["e"] <= s["el"]) | (s["e"] >= s["eu"])
    return out[t < t_split].sum(axis=0) * dt_log, out[t >= t_split].sum(axis=0) * dt_log


def table1(results: dict[str, Result]) -> dict:
    """Table 1 beside the paper's, and the constraint verdicts, as a plain dict."""
    rows = {}
    for name, res in results.items():
        before, after = violation_split(res)
        m = res.metrics
        in_paper = name in PAPER_TABLE1
        paper = (list(PAPER_TABLE1[name]) if in_paper
                 and len(m["rms"]) == len(PAPER_TABLE1[name]) else None)
        nan = [math.nan] * len(m["rms"])  # another robot than the paper's: no paper numbers
        rows[name] = {
            "rms_rad": m["rms"], "rms_deg": m["rms_deg"], "paper": paper or nan,
            "ratio_rad": [o / p for o, p in zip(m["rms"], paper, strict=True)] if paper else nan,
            "ratio_deg": ([o / p for o, p in zip(m["rms_deg"], paper, strict=True)] if paper
                          else nan),
            "violation_time": m["violation_time"], "violation_before_force": before.tolist(),
            "violation_after_force": after.tolist(),
            "max_error_over_bound": m["max_error_over_bound"],
            "max_error_over_bound_after_5s": _ratio_after(res, 5.0).tolist(),
            "guarded_evaluations": m["guarded_evaluations"],
            "in_paper": in_paper,
        }
    return rows


def _ratio_after(res: Result, t0: float) -> np.ndarray:
    s = res.signals
    sel = s["t"] >= t0
    if not sel.any():  # a run shorter than t0
        return np.full(s["e"].shape[1], np.nan)
    e = s["e"][sel]
    r = np.where(e >= 0, e / s["eu"][sel], e / s["el"][sel])
    return r.max(axis=0)


def format_table(rows: dict) -> str:
    """Plain-text Table 1 and verdicts."""
    lines = ["Table 1: RMS tracking error, 0.1 to 30 s (ours in rad and deg; paper's unit not "
             "stated)", ""]
    hdr = f"{'controller':10s} {'joint':>5s} {'ours (rad)':>11s} {'ours (deg)':>11s} " \
          f"{'paper':>10s} {'rad/paper':>10s} {'deg/paper':>10s}"
    lines += [hdr, "-" * len(hdr)]
    lines += _per_joint(rows, lambda r, j: f"{r['rms_rad'][j]:11.3e} {r['rms_deg'][j]:11.3e} "
                        f"{r['paper'][j]:10.3e} {r['ratio_rad'][j]:10.3f} "
                        f"{r['ratio_deg'][j]:10.3f}")
    if not all(r.get("in_paper", True) for r in rows.values()):
        lines += ["", "* not in the paper: the low-complexity prescribed-performance controller "
                  "of Bechlioulis and Rovithakis (Automatica 2014), its ftoc defaults, on the "
                  "same scenario (docs/scenarios.md)"]
    lines += ["", "Constraint verdicts (true error against its bounds)", ""]
    hdr = f"{'controller':10s} {'joint':>5s} {'outside (s)':>12s} {'before 15 s':>12s} " \
          f"{'after 15 s':>11s} {'max|e|/bound':>13s} {'(t >= 5 s)':>11s}"
    lines += [hdr, "-" * len(hdr)]
    lines += _per_joint(rows, lambda r, j: f"{r['violation_time'][j]:12.4f} "
                        f"{r['violation_before_force'][j]:12.3f} "
                        f"{r['violation_after_force'][j]:11.3f} "
                        f"{r['max_error_over_bound'][j]:13.3f} "
                        f"{r['max_error_over_bound_after_5s'][j]:11.3f}")
    return "\n".join(lines)


def _per_joint(rows: dict, cells: Callable[[dict, int], str]) -> list[str]:
    """One line per controller and joint: the controller (starred when not in the paper),
    the joint, then ``cells(row, joint)``."""
    lines = []
    for name, r in rows.items():
        label = name if r.get("in_paper", True) else name + " *"
        for j in range(len(r["rms_rad"])):
            lines.append(f"{label:10s} {j + 1:5d} " + cells(r, j))
    return lines

