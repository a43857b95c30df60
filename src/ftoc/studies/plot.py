"""Plots of a study: the ECDF of max |e|/bound per cell and controller, and scatter plots of
max |e|/bound against each ``[random]`` key (PNG and PDF)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ftoc.studies.report import open_store, summarise

__all__ = ["plot_study"]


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
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for g in groups:
        x = np.sort(np.asarray(g.metric("max_error_over_bound"), dtype=float))
        x = np.concatenate([x, np.full(g.diverged, np.inf)])  # diverged: never reached
        if x.size == 0:
            continue
        y = np.arange(1, x.size + 1) / x.size
        ax.step(x[np.isfinite(x)], y[np.isfinite(x)], where="post",
                label=f"{g.controller} | {g.label} (n={g.n})")
    ax.axvline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("max over joints of max |e| / bound")
    ax.set_ylabel("fraction of points")
    ax.set_title(f"study {spec.name}: ECDF (bound at 1)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    for ext in ("png", "pdf"):
        p = d / f"ecdf.{ext}"
        fig.savefig(p, dpi=120, bbox_inches="tight")
        written.append(p)
    plt.close(fig)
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
                    ax.scatter(a[:, 0], a[:, 1], s=8, label=f"{g.controller} | {g.label}")
            ax.axhline(1.0, color="k", lw=0.8, ls="--")
            ax.set_xlabel(key)
            ax.set_ylabel("max |e| / bound")
            ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=6)
        fig.tight_layout()
        for ext in ("png", "pdf"):
            p = d / f"scatter.{ext}"
            fig.savefig(p, dpi=120, bbox_inches="tight")
            written.append(p)
        plt.close(fig)
    return written
