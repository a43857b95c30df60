"""Plots of a study: the ECDF of max |e|/bound per cell and controller, and scatter plots of
max |e|/bound against each ``[random]`` key (PNG and PDF)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ftoc.plots import save
from ftoc.studies.report import open_store, summarise

__all__ = ["plot_study"]

_STYLES = ("-", "--", ":", "-.")


def _short(g) -> str:
    """The legend text of a group: its controller and the cell label without the
    ``controller.type`` axis (the controller is already named)."""
    rest = re.sub(r'controller\.type="[^"]*";?\s*', "", g.label).strip(" ;")
    return f"{g.controller}, {rest}" if rest else g.controller


def _styles(groups) -> dict:
    """One colour per controller, one line style per other grid cell."""
    import matplotlib.pyplot as plt

    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ctrl = list(dict.fromkeys(g.controller for g in groups))
    rest = list(dict.fromkeys(_short(g)[len(g.controller):] for g in groups))
    return {id(g): (colours[ctrl.index(g.controller) % len(colours)],
                    _STYLES[rest.index(_short(g)[len(g.controller):]) % len(_STYLES)])
            for g in groups}


def plot_study(out_dir: str | Path, dest: str | Path | None = None) -> list[Path]:
    """Write ``ecdf.png/.pdf`` and ``scatter.png/.pdf`` for the study in ``out_dir``.

    Returns the files written (no scatter plot when the study has no ``[random]`` keys).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = Path(dest) if dest is not None else Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    with open_store(out_dir) as store:
        spec = store.spec()
        groups = summarise(store)
    written: list[Path] = []
    style = _styles(groups)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for g in groups:
        x = np.sort(np.asarray(g.metric("max_error_over_bound"), dtype=float))
        x = np.concatenate([x, np.full(g.diverged, np.inf)])  # diverged: never reached
        if x.size == 0:
            continue
        y = np.arange(1, x.size + 1) / x.size
        colour, ls = style[id(g)]
        ax.step(x[np.isfinite(x)], y[np.isfinite(x)], where="post", color=colour, ls=ls,
                label=f"{_short(g)} (n = {g.n})")
    ax.axvline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_xlabel("max over joints of max |e| / bound (log scale; 1 = the bound)")
    ax.set_ylabel("fraction of points")
    ax.set_title(f"study {spec.name}: ECDF of the worst error ratio")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    ax.grid(alpha=0.3, which="both")
    written += save(fig, d / "ecdf", tight=True)
    keys = [k for k, dist in spec.random.items() if type(dist).__name__ != "Seed"]
    if keys:
        fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.8), squeeze=False)
        for ax, key in zip(axes[0], keys, strict=True):
            for g in groups:
                pts = [(r["params"][key], max(r["metrics"]["max_error_over_bound"]))
                       for r in g.rows if r["status"] == "ok" and key in r["params"]
                       and "max_error_over_bound" in r["metrics"]]
                if pts and not isinstance(pts[0][0], str):
                    a = np.asarray(pts, dtype=float)
                    colour, ls = style[id(g)]
                    marker = {"-": "o", "--": "^", ":": "s", "-.": "D"}[ls]
                    ax.scatter(a[:, 0], a[:, 1], s=8, color=colour, marker=marker,
                               label=_short(g))
            ax.axhline(1.0, color="k", lw=0.8, ls="--")
            ax.set_yscale("log")
            ax.set_xlabel(key)
            ax.set_ylabel("max |e| / bound (log scale)")
            ax.grid(alpha=0.3, which="both")
        handles, labels = axes[0][0].get_legend_handles_labels()
        fig.tight_layout(rect=(0, 0.12, 1, 1))
        fig.legend(handles, labels, loc="lower center", ncol=min(3, max(1, len(labels))),
                   fontsize=7, frameon=False)
        written += save(fig, d / "scatter", tight=True)
    return written
