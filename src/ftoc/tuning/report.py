"""What a tuning writes: ``best.toml``, ``trials.json``, the history and Pareto plots, and
``report.md`` (the base and the tuned design on the same samples, the paper's stability
conditions of every design, every trial's verdict)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np

from ftoc._files import atomic_write, json_safe
from ftoc.plots import save
from ftoc.tuning.evaluate import TuneResult, design_doc
from ftoc.tuning.spec import TuneSpec

__all__ = ["write_outputs", "plot_history", "plot_pareto", "format_report"]


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return f"{v:.{digits}g}" if isinstance(v, float) else str(v)


def write_outputs(spec: TuneSpec, result: TuneResult) -> list[Path]:
    """``best.toml`` (if a feasible design was found), ``trials.json``, ``history.png/pdf``,
    ``pareto.png/pdf`` (Pareto mode) and ``report.md`` in ``result.out_dir``."""
    from ftoc.analysis import stability_conditions
    from ftoc.scenario import scenario_from_dict, scenario_to_toml

    out = result.out_dir
    files: list[Path] = []
    conds: dict[int, dict] = {}
    for r in result.trials:  # the paper's conditions of every design, beside its verdict
        try:
            conds[r["number"]] = stability_conditions(scenario_from_dict(design_doc(
                spec, r["params"])))
        except ValueError as err:
            conds[r["number"]] = {"error": {"text": str(err), "value": math.nan,
                                            "holds": None}}
    if result.best is not None:
        doc = design_doc(spec, result.best["params"])
        doc["name"] = f"{spec.name}_best"
        ev = result.best["evaluation"]
        obj = spec.objective
        what = (f"{obj.describe()} = {ev['values'][0]:.6g}" if not obj.terms else
                "best in the first objective of the Pareto front: " + ", ".join(
                    f"{obj.label(nm)} = {v:.6g}" for nm, v in zip(obj.names, ev["values"],
                                                                   strict=True)))
        head = (f"# best feasible design of tuning {spec.name!r}: trial {result.best['number']}"
                f", {what}\n"
                f"# inside the bounds on {ev['inside']}/{ev['n']} samples, worst max |e|/bound "
                f"{ev['worst_ratio']:.4g}\n"
                f"# tuned: {json.dumps(result.best['params'])}\n")
        p = out / "best.toml"
        atomic_write(p, (head + scenario_to_toml(doc)).encode("utf-8"))
        files.append(p)
    p = out / "trials.json"
    atomic_write(p, json.dumps(json_safe({
        "tuning": spec.name, "fingerprint": spec.fingerprint(),
        "baseline": result.baseline.to_dict(), "best": result.best,
        "front": [r["number"] for r in result.front],
        "trials": [{**r, "conditions": conds[r["number"]]} for r in result.trials]}),
        indent=1).encode("utf-8"))
    files.append(p)
    files += plot_history(spec, result)
    if spec.pareto:
        files += plot_pareto(spec, result)
    p = out / "report.md"
    atomic_write(p, format_report(spec, result, conds).encode("utf-8"))
    files.append(p)
    return files


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_history(spec: TuneSpec, result: TuneResult) -> list[Path]:
    """``history.png/.pdf``: the objective of every trial (feasible and infeasible), the
    best feasible so far, the base design, and every trial's worst max |e|/bound."""
    plt = _pyplot()
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    num = np.array([r["number"] for r in result.trials])
    val = np.array([r["evaluation"]["values"][0] for r in result.trials])
    ratio = np.array([r["evaluation"]["worst_ratio"] for r in result.trials])
    feas = np.array([r["evaluation"]["feasible"] for r in result.trials], dtype=bool)
    up = spec.objective.directions[0] == "maximize"
    plot1 = ax.plot if up else ax.semilogy
    if len(num):
        plot1(num[feas], val[feas], "o", color="tab:blue", label="feasible")
        plot1(num[~feas], val[~feas], "x", color="tab:red", label="infeasible")
        best = (np.maximum.accumulate(np.where(feas, val, -np.inf)) if up
                else np.minimum.accumulate(np.where(feas, val, np.inf)))
        ok = np.isfinite(best)
        if ok.any():
            ax.step(num[ok], best[ok], where="post", color="k", label="best feasible so far")
        ax2.semilogy(num[feas], ratio[feas], "o", color="tab:blue")
        ax2.semilogy(num[~feas], ratio[~feas], "x", color="tab:red")
    b = result.baseline
    ax.axhline(b.values[0], color="tab:gray", ls="--",
               label="base design" + ("" if b.feasible else " (infeasible)"))
    ax2.axhline(b.worst_ratio, color="tab:gray", ls="--")
    ax2.axhline(1.0, color="k", lw=0.8)
    ax.set_ylabel(spec.objective.label(spec.objective.names[0]))
    ax.set_title(f"tuning {spec.name}: {spec.sampler}, {len(result.trials)} trials x "
                 f"{spec.n_samples} samples", fontsize=10)
    ax.legend(fontsize=8)
    ax2.set_ylabel("worst max |e|/bound")
    ax2.set_xlabel("trial")
    fig.tight_layout()
    return save(fig, result.out_dir / "history")


def plot_pareto(spec: TuneSpec, result: TuneResult) -> list[Path]:
    """``pareto.png/.pdf``: the first objective against each other one (one panel each),
    every trial (feasible and infeasible), the Pareto front of the feasible ones (ringed, and
    joined when there are two objectives), the base design; with three objectives or more,
    the colour is the third (the second's in the panel of the third)."""
    plt = _pyplot()
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.ticker import NullFormatter

    obj = spec.objective
    names = obj.names
    n = len(names) - 1
    fig, axes = plt.subplots(1, n, figsize=(6.0 * n + 0.5, 4.8), squeeze=False)
    vals = np.array([r["evaluation"]["values"] for r in result.trials], dtype=float)
    feas = np.array([r["evaluation"]["feasible"] for r in result.trials], dtype=bool)
    front = {r["number"] for r in result.front}
    on_front = np.array([r["number"] in front for r in result.trials], dtype=bool)
    b = result.baseline.values

    def positive(k: int) -> bool:
        col = np.r_[vals[:, k] if len(vals) else [], b[k]]
        return obj.kind(names[k]) != "probability" and bool(np.all(col > 0))

    for i, ax in enumerate(axes[0], start=1):
        c_k = (2 if i != 2 else 1) if len(names) > 2 else None
        sc = None
        if len(vals):
            if c_k is None:
                ax.plot(vals[feas, i], vals[feas, 0], "o", color="tab:blue", alpha=0.6,
                        label="feasible")
            else:
                norm = (LogNorm() if positive(c_k) else Normalize())
                sc = ax.scatter(vals[feas, i], vals[feas, 0], c=vals[feas, c_k], norm=norm,
                                cmap="viridis", marker="o", label="feasible")
            ax.plot(vals[~feas, i], vals[~feas, 0], "x", color="tab:red", alpha=0.6,
                    label="infeasible")
            if on_front.any():
                f = vals[on_front]
                if n == 1:
                    order = np.argsort(f[:, 1])
                    ax.plot(f[order, 1], f[order, 0], "-", color="k", lw=1)
                ax.plot(f[:, i], f[:, 0], "o", mfc="none", mec="k", ms=10, mew=1.5,
                        label="Pareto front (feasible)")
        ax.plot([b[i]], [b[0]], "s", color="tab:gray", ms=9, label="base design")
        if sc is not None and c_k is not None:
            fig.colorbar(sc, ax=ax, label=obj.label(names[c_k]))
        if names[i] in ("command_change_rms", "command_change_max"):
            lim = getattr(spec.limits(), names[i])
            if lim is not None:
                ax.axvline(max(lim), color="k", ls=":", lw=1,
                           label=f"implementability limit ({max(lim):g} N.m)")
        if positive(i):
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
        if positive(0):
            ax.set_yscale("log")
            ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(obj.label(names[i]) + (" (N.m)" if names[i] in (
            "command_change_rms", "command_change_max", "peak_u", "u_rms", "tau_rms")
            else ""))
        ax.set_ylabel(obj.label(names[0]))
        ax.legend(fontsize=8)
    fig.suptitle(f"tuning {spec.name}: Pareto front, {len(result.trials)} trials x "
                 f"{spec.n_samples} samples", fontsize=10)
    fig.tight_layout()
    return save(fig, result.out_dir / "pareto")


def _design_rows(spec: TuneSpec, name: str, ev: Mapping) -> str:
    from ftoc.studies.report import wilson

    lo, hi = wilson(ev["inside"], ev["n"])
    if ev.get("screened"):
        name += f" (screened: {ev['n']} samples)"
    st = ev["stats"]
    verdicts = ev.get("verdicts") or []
    if len(verdicts) == ev["n"] and ev["n"]:
        k = sum(bool(v[1]) for v in verdicts)
        ilo, ihi = wilson(k, ev["n"])
        impl = f"{k}/{ev['n']} = {k / ev['n']:.2f} [{ilo:.2f}, {ihi:.2f}]"
    else:
        impl = "-"
    return (f"| {name} | {ev['inside']}/{ev['n']} = {ev['inside'] / ev['n']:.2f} "
            f"[{lo:.2f}, {hi:.2f}] | {impl} | {_fmt(st.get('rms_max'))} | "
            f"{_fmt(st.get('rms_q95'))} | {_fmt(st.get('peak_u_max'))} | "
            f"{_fmt(st.get('command_change_rms_max'))} | "
            f"{_fmt(st.get('command_change_max_max'))} | "
            f"{_fmt(st.get('saturation_after_startup_max'))} | {_fmt(ev['worst_ratio'])} | "
            f"{'yes' if ev['feasible'] else 'no'} | {ev['diverged']} |")


def _mcnemar_lines(base: Mapping, other: Mapping, name: str) -> list[str]:
    """McNemar's exact test of the base design against ``other`` on the same samples."""
    from ftoc.studies.report import mcnemar_exact

    va, vb = base.get("verdicts") or [], other.get("verdicts") or []
    if not va or len(va) != len(vb):
        return []
    out = ["", f"Paired on the same {len(va)} samples (McNemar's exact test, two-sided; "
           f"the base against the {name}):", "",
           "| verdict | both hold | base only | " + name + " only | neither | p |",
           "|---|---|---|---|---|---|"]
    for k, what in ((0, "inside"), (1, "implementable")):
        t = [0, 0, 0, 0]
        for x, y in zip(va, vb, strict=True):
            t[{(True, True): 0, (True, False): 1, (False, True): 2,
               (False, False): 3}[(bool(x[k]), bool(y[k]))]] += 1
        out.append(f"| {what} | {t[0]} | {t[1]} | {t[2]} | {t[3]} | "
                   f"{mcnemar_exact(t[1], t[2]):.3g} |")
    return out


def format_report(spec: TuneSpec, result: TuneResult,
                  trial_conditions: Mapping[int, dict] | None = None) -> str:
    """The text of ``DIR/report.md`` (``trial_conditions``: each trial's
    :func:`ftoc.analysis.stability_conditions`, by trial number)."""
    from ftoc.analysis import stability_conditions
    from ftoc.scenario import scenario_from_dict

    b = result.baseline.to_dict()
    lines = [f"# Tuning `{spec.name}`", ""]
    lines += [f"- source: `{spec.source}`" if spec.source else "- source: (in memory)",
              f"- base scenario: `{spec.study.base}`, {spec.n_samples} samples per design "
              f"(seed {spec.study.seed}: the same samples for every design)",
              "- tuned: " + ", ".join(f"`{p.key}` in [{p.low:g}, {p.high:g}] ({p.scale})"
                                       for p in spec.parameters),
              (f"- objective: {spec.objective.describe()}"
               + (f"; effort: {spec.objective.describe(spec.objective.effort)} (Pareto mode)"
                  if spec.objective.effort else "")) if not spec.objective.terms else
              "- objectives (Pareto mode): " + "; ".join(spec.objective.describe(n)
                                                        for n in spec.objective.names)
              + (" (each replaces its constraint)" if spec.objective.replaced() else ""),
              "- constraints: " + (", ".join(_constraint_text(spec, k)
                                                for k in spec.active_constraints())
                                      or "none"),
              f"- search: {spec.sampler}, {len(result.trials)} trials in batches of "
              f"{spec.batch}, seed {spec.seed}; {result.ran} runs in this call, "
              f"{result.elapsed:.0f} s", ""]
    n_feas = sum(r["evaluation"]["feasible"] for r in result.trials)
    lines += [f"{n_feas} of {len(result.trials)} trials feasible.", ""]
    lines += ["## Base design against the tuned design, on the same samples", "",
              "| design | inside the bounds (Wilson 95 %) | implementable (Wilson 95 %) | "
              "worst RMS (rad) | 95 % RMS (rad) | peak \\|u\\| (N.m) | worst command change "
              "per sample, RMS (N.m) | worst largest change in one sample after start-up "
              "(N.m) | worst saturated fraction after start-up | "
              "worst max \\|e\\|/bound | feasible | diverged |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|", _design_rows(spec, "base", b)]
    other, other_name = None, ""
    if result.best is not None:
        other, other_name = result.best["evaluation"], "tuned"
        lines.append(_design_rows(spec, f"tuned (trial {result.best['number']})", other))
    else:
        least = min(result.trials, key=lambda r: r["evaluation"]["worst_ratio"], default=None)
        if least is not None:
            other, other_name = least["evaluation"], "least infeasible"
            lines.append(_design_rows(spec, f"least infeasible (trial {least['number']})",
                                      other))
    lines += ["", "RMS: the largest joint's RMS per sample; peak \\|u\\|: the largest "
              "commanded torque over samples and joints (before saturation); the command "
              "change and the saturated fraction after start-up are the engine's "
              "`command_change_rms` and `saturation_after_startup` over the metrics window "
              "(the largest change: `command_change_max`, after the start-up), "
              "largest joint (docs/metrics.md).  Implementable: inside the bounds and "
              f"{spec.limits().describe()}."]
    if other is not None and not other.get("screened") and not b.get("screened"):
        lines += _mcnemar_lines(b, other, other_name)
    lines += [""]
    if result.best is None:
        lines += ["**No feasible design was found**: every trial left the bounds on at "
                  "least one sample (or broke another constraint); no best.toml written.",
                  ""]
    else:
        lines += ["Tuned values (best.toml):", ""]
        lines += [f"- `{k}` = {v:.6g}" for k, v in result.best["params"].items()]
        lines += [""]
    if spec.pareto:
        lines += _front_lines(spec, result)
    lines += ["## Stability conditions (ftoc.analysis, docs/analysis.md)", ""]
    designs: list[tuple[str, Mapping[str, float]]] = [("base", {})] + (
        [("tuned", result.best["params"])] if result.best else [])
    conds = []
    for _, params in designs:
        try:
            conds.append(stability_conditions(scenario_from_dict(design_doc(spec, params))))
        except ValueError as err:
            conds.append({"error": {"text": str(err), "value": math.nan, "holds": None}})
    names = list(conds[0])
    lines += ["| condition | " + " | ".join(n for n, _ in designs) + " |",
              "|---|" + "---|" * len(designs)]
    for key in names:
        cells_ = []
        for c in conds:
            e = c.get(key)
            if e is None:
                cells_.append("-")
                continue
            hold = "" if e["holds"] is None else (" (holds)" if e["holds"] else " (**fails**)")
            cells_.append(f"{_fmt(e['value'])}{hold}")
        lines.append(f"| {conds[0][key]['text']} | " + " | ".join(cells_) + " |")
    lines += ["", "The conditions are sufficient, not necessary: a design may hold its bounds "
              "on every sample while failing them (and the simulated verdicts above are "
              "what was measured).", ""]
    lines += ["## Every trial: simulated verdict and conditions", "",
              "| trial | feasible | inside | worst max \\|e\\|/bound | objective | "
              + " | ".join(k for k in conds[0] if k != "L") + " | "
              + " | ".join(f"`{k}`" for k in spec.keys) + " |",
              "|---|---|---|---|---|" + "---|" * (len(conds[0]) - ("L" in conds[0]))
              + "---|" * len(spec.keys)]
    for r in result.trials:
        ev = r["evaluation"]
        c = (trial_conditions or {}).get(r["number"], {})
        cells_ = [_fmt(c[k]["value"]) if k in c else "-" for k in conds[0] if k != "L"]
        lines.append(f"| {r['number']} | {'yes' if ev['feasible'] else 'no'} | "
                     f"{ev['inside']}/{ev['n']}{' (screened)' if ev.get('screened') else ''}"
                     f" | {_fmt(ev['worst_ratio'])} | {_fmt(ev['values'][0])} | "
                     + " | ".join(cells_) + " | "
                     + " | ".join(_fmt(r["params"][k]) for k in spec.keys) + " |")
    lines += ["", "## Optimisation history", "", "![history](history.png)", ""]
    return "\n".join(lines)


def _front_lines(spec: TuneSpec, result: TuneResult) -> list[str]:
    """The Pareto front's section of report.md: every front trial's objectives, verdicts
    and tuned values."""
    obj = spec.objective
    lines = ["## Pareto front (feasible trials)", ""]
    if not result.front:
        return lines + ["No feasible trial: the front is empty.", "",
                        "![Pareto front](pareto.png)", ""]
    lines += [f"{len(result.front)} of {len(result.trials)} trials are on the front (no "
              f"other feasible trial is as good in every objective and better in one; "
              + ", ".join(f"{obj.label(nm)} {'maximised' if d == 'maximize' else 'minimised'}"
                          for nm, d in zip(obj.names, obj.directions, strict=True)) + ").",
              "", "| trial | " + " | ".join(obj.label(nm) for nm in obj.names)
              + " | inside | implementable | worst command change per sample, RMS (N.m) | "
              "worst largest change in one sample (N.m) | "
              + " | ".join(f"`{k}`" for k in spec.keys if k not in obj.names) + " |",
              "|---|" + "---|" * (len(obj.names) + 4)
              + "---|" * len([k for k in spec.keys if k not in obj.names])]
    for r in result.front:
        ev = r["evaluation"]
        impl = sum(bool(v[1]) for v in ev.get("verdicts") or [])
        lines.append(f"| {r['number']} | "
                     + " | ".join(_fmt(v) for v in ev["values"])
                     + f" | {ev['inside']}/{ev['n']} | {impl}/{ev['n']} | "
                     f"{_fmt(ev['stats'].get('command_change_rms_max'))} | "
                     f"{_fmt(ev['stats'].get('command_change_max_max'))} | "
                     + " | ".join(_fmt(r["params"][k]) for k in spec.keys
                                  if k not in obj.names) + " |")
    return lines + ["", "![Pareto front](pareto.png)", ""]


def _constraint_text(spec: TuneSpec, k: str) -> str:
    c = spec.constraints
    if k == "inside":
        return "every sample inside its bounds for the whole run"
    if k == "peak_u":
        return f"peak \\|u_cmd\\| <= {spec.saturation():g} N.m"
    if k == "saturation_fraction":
        return f"saturated fraction <= {c.saturation_fraction:g}"
    lim = spec.limits()
    if k == "command_change_rms":
        v = cast(tuple, lim.command_change_rms)
        vals = "/".join(f"{x:g}" for x in v) if len(set(v)) > 1 else f"{v[0]:g}"
        return (f"command change per sample (RMS, every joint) <= {vals} N.m ("
                f"{lim.how['command_change_rms']})")
    if k == "command_change_max":
        v = cast(tuple, lim.command_change_max)
        vals = "/".join(f"{x:g}" for x in v) if len(set(v)) > 1 else f"{v[0]:g}"
        return (f"largest command change in one sample after the start-up (every joint) "
                f"<= {vals} N.m ({lim.how['command_change_max']})")
    return (f"saturated fraction after the start-up <= {lim.saturation_after_startup:g} "
            f"({lim.how['saturation_after_startup']})")
