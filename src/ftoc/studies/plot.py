"""Plots of a study: ECDFs per cell and controller of the worst error ratio over the RMS
window and of the command's change per sample, and scatter plots of the error ratio against
each ``[random]`` key (PNG and PDF)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from ftoc.plots import save
from ftoc.studies.report import open_store, study_limits, summarise

__all__ = ["plot_study"]

_STYLES = ("-", "--", ":", "-.")
_MARKERS = ("o", "^", "s", "D", "v", "P", "X", "*")
#: units of the usual random keys, for the axis labels
_KEY_UNITS = {"plant.robot.payload": "kg", "plant.force.values": "N", "plant.fault.factor": "1",
              "plant.noise.power": "rad^2 or deg^2", "sim.sample_period": "s",
              "plant.robot.mass_scale": "1", "controller.observer.gamma": "1/s"}


def _short(g) -> str:
    """The legend text of a group: its controller and the cell label without the
    ``controller.type`` axis (the controller is already named)."""
    rest = re.sub(r'controller\.type="[^"]*";?\s*', "", g.label).strip(" ;")
    return f"{g.controller}, {rest}" if rest else g.controller


def _styles(groups) -> dict:
    """One colour per controller, one line style and marker per other grid cell."""
    import matplotlib.pyplot as plt

    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ctrl = list(dict.fromkeys(g.controller for g in groups))
    rest = list(dict.fromkeys(_short(g)[len(g.controller):] for g in groups))
    out = {}
    for g in groups:
        k = rest.index(_short(g)[len(g.controller):])
        out[id(g)] = (colours[ctrl.index(g.controller) % len(colours)],
                      _STYLES[k % len(_STYLES)], _MARKERS[k % len(_MARKERS)], k)
    return out


def _key_label(key: str) -> str:
    base = re.sub(r"\[\d+\]", "", key)
    unit = _KEY_UNITS.get(base)
    return f"{key} ({unit})" if unit else key


def _ecdf(ax, groups, style, values, label_of) -> None:
    for g in groups:
        x = np.sort(np.asarray(values(g), dtype=float))
        x = np.concatenate([x, np.full(g.diverged, np.inf)])  # diverged: never reached
        if x.size == 0:
            continue
        y = np.arange(1, x.size + 1) / x.size
        colour, ls = style[id(g)][:2]
        fin = np.isfinite(x)
        if fin.any():
            ax.step(np.concatenate([[x[fin][0]], x[fin]]), np.concatenate([[0.0], y[fin]]),
                    where="post", color=colour, ls=ls, lw=1.4, label=label_of(g))


def plot_study(out_dir: str | Path, dest: str | Path | None = None) -> list[Path]:
    """Write ``ecdf.png/.pdf`` and ``scatter.png/.pdf`` for the study in ``out_dir``.

    The error ratio is ``window_max_error_over_bound`` (over ``study.window``, by default
    each point's RMS window: after the initial transient) when the study recorded it, else
    ``max_error_over_bound`` (the whole run).  Returns the files written (no scatter plot
    when the study has no ``[random]`` keys).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = Path(dest) if dest is not None else Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    with open_store(out_dir) as store:
        spec = store.spec()
        limits = study_limits(spec)
        groups = summarise(store, limits=limits)
    windowed = "window_max_error_over_bound" in spec.metrics
    ratio = "window_max_error_over_bound" if windowed else "max_error_over_bound"
    where = ((f"t in [{spec.window[0]:g}, {'end' if spec.window[1] is None else spec.window[1]}]"
              f" s" if spec.window else "over the RMS window") if windowed
             else "over the whole run")
    written: list[Path] = []
    style = _styles(groups)
    has_du = any(g.metric("command_change_rms") for g in groups)
    fig, axes = plt.subplots(1, 2 if has_du else 1, figsize=(12 if has_du else 7, 4.6),
                             squeeze=False)
    ax = axes[0][0]
    _ecdf(ax, groups, style, lambda g: g.metric(ratio),
          lambda g: f"{_short(g)} (n = {g.n}: inside {g.inside}, implementable "
                    f"{'-' if g.unjudged else g.implementable})")
    ax.axvline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_xlabel(f"max over joints of max |e| / bound, {where} (1; log scale; 1 = the bound)")
    ax.set_ylabel("fraction of points (1)")
    ax.set_title("worst error ratio", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    if has_du:
        ax2 = axes[0][1]
        _ecdf(ax2, groups, style, lambda g: g.metric("command_change_rms"),
              lambda g: _short(g))
        lim = limits.command_change_rms
        if lim is not None and all(math.isfinite(v) for v in lim):
            for v in sorted(set(lim)):
                ax2.axvline(v, color="k", lw=0.8, ls="--")
            ax2.text(min(lim), 0.02, " limit", fontsize=7, va="bottom")
        ax2.set_xscale("log")
        ax2.set_xlabel("max over joints of the RMS command change per sample (N.m; log scale)")
        ax2.set_ylabel("fraction of points (1)")
        ax2.set_title("command change per sample (metrics window)", fontsize=10)
        ax2.grid(alpha=0.3, which="both")
    handles, labels = ax.get_legend_handles_labels()
    fig.suptitle(f"study {spec.name}: ECDF per cell and controller", fontsize=11)
    fig.tight_layout(rect=(0, 0.04 + 0.035 * math.ceil(len(labels) / 3), 1, 1))
    fig.legend(handles, labels, loc="lower center", ncol=min(3, max(1, len(labels))),
               fontsize=7, frameon=False)
    written += save(fig, d / "ecdf", tight=True)
    keys = [k for k, dist in spec.random.items() if type(dist).__name__ != "Seed"]
    if keys:
        fig, axes = plt.subplots(1, len(keys), figsize=(4.4 * len(keys), 4.0), squeeze=False)
        for ax, key in zip(axes[0], keys, strict=True):
            for g in groups:
                pts = [(r["params"][key], max(r["metrics"][ratio]))
                       for r in g.rows if r["status"] == "ok" and key in r["params"]
                       and ratio in r["metrics"]]
                if pts and not isinstance(pts[0][0], str):
                    a = np.asarray(pts, dtype=float)
                    colour, _, marker, k = style[id(g)]
                    # hollow, and larger for each further cell: points that coincide across
                    # cells (the same draw) show as nested markers
                    ax.scatter(a[:, 0], a[:, 1], s=16 + 22 * k, marker=marker,
                               facecolors="none",
                               edgecolors=colour, linewidths=0.9, alpha=0.8, label=_short(g))
            ax.axhline(1.0, color="k", lw=0.8, ls="--")
            ax.set_yscale("log")
            ax.set_xlabel(_key_label(key))
            ax.set_ylabel(f"max |e| / bound, {where} (log)")
            ax.grid(alpha=0.3, which="both")
        handles, labels = axes[0][0].get_legend_handles_labels()
        fig.tight_layout(rect=(0, 0.04 + 0.04 * math.ceil(len(labels) / 3), 1, 1))
        fig.legend(handles, labels, loc="lower center", ncol=min(3, max(1, len(labels))),
                   fontsize=7, frameon=False)
        written += save(fig, d / "scatter", tight=True)
    return written
