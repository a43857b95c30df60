"""Figures 3-7 of the paper (Section IV), and the drawing helpers the Section V figures share.

Every figure is a grid of joints (:func:`ftoc.plots.joint_grid`), written as PNG (200 dpi)
and PDF (and SVG) beside the arrays behind it (NPZ); a figure whose files are up to date with
its data and the drawing code is not drawn again (:func:`draw_or_reuse`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ftoc._files import atomic_write
from ftoc.paper import FORCE_ONSET
from ftoc.plots import (
    BAND_LABEL,
    BOUND_STYLE,
    CONTROLLER_STYLE,
    NM,
    band_handle,
    color_of,
    draw_signal,
    envelope,
    figure_digest,
    joint_grid,
    legend_outside,
    save,
    style,
    suptitle,
    up_to_date,
)
from ftoc.result import Result

STYLE = {name: dict(kw) for name, kw in CONTROLLER_STYLE.items()}
#: rad to deg, as a scale of :func:`ftoc.plots.draw_signal`
DEG = 180.0 / np.pi


def save_with_data(fig, path: Path, data: dict, svg: bool = False,
                   digest: str | None = None) -> list[Path]:
    """Write ``fig`` as PNG (200 dpi) and PDF (and SVG), and the arrays behind it as NPZ."""
    import io

    dbuf = io.BytesIO()
    np.savez_compressed(dbuf, **data)
    atomic_write(path.with_suffix(".npz"), dbuf.getvalue())
    return save(fig, path, svg=svg, digest=digest)  # (the figure last: it carries the digest)


#: this module's source: part of its figures' digests (:func:`ftoc.plots.figure_digest`)
SOURCE = Path(__file__).read_bytes()


def draw_or_reuse(path: Path, digest: str, build, svg: bool = False) -> list[Path]:
    """The files of a figure and its data when they are up to date with ``digest``, else
    ``build()`` (which returns the figure and its data) saved (skip unchanged work)."""
    files = up_to_date(path, digest, svg=svg)
    if files is not None and path.with_suffix(".npz").is_file():
        return files
    fig, data = build()
    return save_with_data(fig, path, data, svg=svg, digest=digest)


def late_limits(t, arrays, t0: float, pad: float = 0.08, scale: float = 1.0):
    """y limits holding every array from ``t0`` on (scaled), with a margin."""
    sel = t >= t0
    vals = np.concatenate([scale * np.ravel(a[sel]) for a in arrays])
    vals = vals[np.isfinite(vals)]
    lo, hi = float(vals.min()), float(vals.max())
    d = pad * (hi - lo) if hi > lo else max(abs(hi), 1e-12)
    return lo - d, hi + d


def _focus(ax, t, *arrays, t0: float = 0.5) -> None:
    """Scale the y axis to the data after t0 (the start-up transient is off the chart)."""
    ax.set_ylim(*late_limits(t, arrays, t0))


def _nominal_of(res: Result):
    from ftoc.scenario import scenario_from_dict

    return scenario_from_dict(res.scenario).robot


def _legend(fig, axes, key, spare, banded: bool = False) -> None:
    h, lab = axes[key].get_legend_handles_labels()
    if banded:
        h, lab = [*h, band_handle()], [*lab, BAND_LABEL]
    legend_outside(fig, h, lab, spare)


def figures(results: dict[str, Result], out_dir: Path, nominal=None, *,
            svg: bool = False) -> list[Path]:
    """Write Figures 3-7 as PNG (200 dpi) and PDF (and SVG), with the arrays behind each (NPZ).

    Any number of joints: each figure is a grid of joints that wraps after
    :data:`ftoc.plots.MAX_ROWS` rows.  ``results`` maps controller names (``BC``, ``FBCST``,
    ``Proposed``; Figs. 5-7 need ``Proposed``) to runs of the same scenario.  ``nominal`` is
    the controller's model (for the estimate -M0 x3^ of Fig. 7); default: the nominal robot of
    the proposed run's scenario.  Returns the PNG paths.

    * Fig. 3, positions and references (deg), beside each the absolute tracking error on a
      log scale, which is where the controllers differ.
    * Fig. 4, errors against the bounds: the whole run, and from 5 s on (mrad) with limits
      that hold every controller's excursion (BC's included).
    * Fig. 5, NESO velocity estimate against the true velocity, and the estimation error.
    * Fig. 6, the extended state x3 and its NESO estimate.
    * Fig. 7, the lumped uncertainty Delta and its estimate -M0 x3^, and the estimation error.
    """
    out_dir = Path(out_dir)
    paths: list[Path] = []
    if "Proposed" not in results:
        raise ValueError("figures needs the proposed controller's run (Figs. 5-7)")
    res_p = results["Proposed"].signals
    t = res_p["t"]
    n = res_p["q"].shape[1]
    styles = {name: STYLE.get(name, color_of(i)) for i, name in enumerate(results)}

    if nominal is None:
        nominal = _nominal_of(results["Proposed"])
    base = figure_digest("figures", SOURCE, [(name, res.signals) for name, res in
                                              results.items()],
                         getattr(nominal, "to_dict", lambda: repr(nominal))())

    def add(stem, build):
        paths.append(draw_or_reuse(out_dir / stem, figure_digest(base, stem), build,
                                    svg=svg)[0])

    with style():

        def fig3():
            # Figure 3: positions against the references, and |e| on a log scale
            fig, axes, spare = joint_grid(n, ("q", "err"), panel=(3.6, 1.9))
            data = {"t": t, "xd": res_p["xd"], "el": res_p["el"], "eu": res_p["eu"]}
            banded = False
            for j in range(n):
                ax = axes[(j, "q")]
                draw_signal(ax, t, res_p["xd"][:, j], scale=DEG, color="0.1", ls=":", lw=1.6,
                            label="reference xd")
                for name, res in results.items():
                    s = res.signals
                    draw_signal(ax, s["t"], s["q"][:, j], scale=DEG, lw=0.9, label=name,
                                **styles[name])
                    data[f"q_{name}"] = s["q"]
                ax.set_ylabel(f"q{j + 1} (deg)")
                ax.set_title(f"joint {j + 1}: position", loc="left")
                ax = axes[(j, "err")]
                for name, res in reversed(results.items()):  # the noisiest (smallest) first, below
                    s = res.signals
                    lo, hi = envelope(s, "e", j)
                    banded |= draw_signal(ax, s["t"], s["q"][:, j] - s["xd"][:, j], lo, hi,
                                          scale=DEG, semilog_floor=1e-5, lw=0.7, label=name,
                                          **styles[name])
                # the bounds on |e|: the upper bound and minus the lower one
                draw_signal(ax, t, res_p["eu"][:, j], scale=DEG, semilog_floor=1e-5,
                            **BOUND_STYLE, label="bounds")
                if not np.array_equal(res_p["el"][:, j], -res_p["eu"][:, j]):
                    draw_signal(ax, t, res_p["el"][:, j], scale=DEG, semilog_floor=1e-5,
                                **BOUND_STYLE)
                ax.set_ylabel(f"|q{j + 1} - xd{j + 1}| (deg)")
                ax.set_ylim(bottom=max(1e-4, ax.get_ylim()[0]))
                ax.axvline(FORCE_ONSET, color="0.5", lw=0.6)
                ax.set_title(f"joint {j + 1}: tracking error and bounds", loc="left")
            h1, l1 = axes[(0, "q")].get_legend_handles_labels()
            legend_outside(fig, h1 + [axes[(0, "err")].get_legend_handles_labels()[0][-1]]
                           + ([band_handle()] if banded else []),
                           l1 + ["bounds"] + ([BAND_LABEL] if banded else []), spare)
            suptitle(fig, f"Fig. 3: joint positions and references; tracking errors and their "
                         f"bounds on a log scale (force from {FORCE_ONSET:g} s)")
            return fig, data

        add("fig3_positions", fig3)

        def fig4():

            # Figure 4: errors against the bounds, whole run and from 5 s on (mrad), unclipped
            t_zoom = 5.0
            fig, axes, spare = joint_grid(n, ("all", "zoom"), panel=(3.6, 1.9))
            data = {"t": t, "el": res_p["el"], "eu": res_p["eu"]}
            banded = False
            for j in range(n):
                for col, (t0, scale) in (("all", (0.0, 1.0)), ("zoom", (t_zoom, 1e3))):
                    ax = axes[(j, col)]
                    sel = t >= t0
                    for name, res in results.items():
                        s = res.signals
                        ss = s["t"] >= t0
                        lo, hi = envelope(s, "e", j)
                        banded |= draw_signal(ax, s["t"][ss], s["e"][ss, j],
                                              None if lo is None else lo[ss],
                                              None if hi is None else hi[ss], scale=scale, lw=0.8,
                                              label=name, **styles[name])
                        data[f"e_{name}"] = s["e"]
                    draw_signal(ax, t[sel], res_p["eu"][sel, j], scale=scale, **BOUND_STYLE,
                                label="bounds")
                    draw_signal(ax, t[sel], res_p["el"][sel, j], scale=scale, **BOUND_STYLE)
                    if col == "zoom":
                        final = scale * max(abs(res_p["eu"][-1, j]), abs(res_p["el"][-1, j]))
                        lo, hi = late_limits(t, [r.signals["e"][:, j] for r in results.values()]
                                              + [x for r in results.values()
                                                 for x in envelope(r.signals, "e", j)
                                                 if x is not None]
                                              + [res_p["el"][:, j] * 0 - final / scale,
                                                 res_p["eu"][:, j] * 0 + final / scale],
                                              t0, pad=0.12, scale=scale)
                        ax.set_ylim(lo, hi)
                        ax.set_xlim(t0, t[-1])
                    ax.axvline(FORCE_ONSET, color="0.5", lw=0.6)
                    ax.set_ylabel(f"e{j + 1} ({'rad' if scale == 1 else 'mrad'})")
                    ax.set_title(f"joint {j + 1}: " + ("whole run" if col == "all" else
                                                       f"t >= {t_zoom:g} s"), loc="left")
            _legend(fig, axes, (0, "all"), spare, banded)
            suptitle(fig, "Fig. 4: tracking errors and the time-varying bounds "
                         f"(force from {FORCE_ONSET:g} s)")
            return fig, data

        add("fig4_errors", fig4)

        # Figs. 5-7: a true signal against its NESO estimate (and the estimation error)
        prop = STYLE["Proposed"]["color"]
        add("fig5_velocities", lambda: estimate_figure(
            t, res_p["qd"], res_p["xhat2"], ("true velocity qd", "NESO estimate xhat2",
                                             "estimation error xhat2 - qd"),
            ylabels=("qd{j} (rad/s)", "xhat2{j} - qd{j} (rad/s)"),
            titles=("velocity", "estimation error"), color=prop,
            title="Fig. 5: velocities estimated by the NESO (proposed controller; y axes fit "
                  "t >= 0.5 s)", data={"qd": res_p["qd"], "xhat2": res_p["xhat2"]}))
        add("fig6_disturbance_estimates", lambda: estimate_figure(
            t, res_p["x3"], res_p["xhat3"], ("true x3", "NESO estimate xhat3", None),
            ylabels=("x3, joint {j} (rad/s$^2$)", None), titles=("", None), color=prop,
            title="Fig. 6: disturbance x3 = -M0^-1 Delta estimated by the NESO (y axes fit "
                  "t >= 0.5 s)", data={"xhat3": res_p["xhat3"], "x3": res_p["x3"]},
            mark=FORCE_ONSET))

        def fig7():
            # the lumped uncertainty Delta against its estimate -M0 x3^ (eq. 2)
            delta_hat = lumped_estimate(nominal, res_p["q"], res_p["xhat3"])
            return estimate_figure(
                t, res_p["delta"], delta_hat, ("lumped Delta (true)", "estimate -M0 xhat3",
                                               "estimation error"),
                ylabels=(f"Delta{{j}} ({NM})", f"estimate - Delta{{j}} ({NM})"),
                titles=("lumped uncertainty", "estimation error"), color=prop,
                title="Fig. 7: lumped uncertainty Delta (eq. 2) and its NESO estimate (y axes "
                      "fit t >= 0.5 s)", data={"delta": res_p["delta"], "delta_hat": delta_hat})

        add("fig7_uncertainty", fig7)
    return paths


def lumped_estimate(nominal, q, xhat3) -> np.ndarray:
    """The NESO's estimate of the lumped uncertainty, -M0(q) x3^ (eq. 2), row by row."""
    return np.array([-nominal.mass(qk) @ x3 for qk, x3 in zip(q, xhat3, strict=True)])


def estimate_figure(t, truth, estimate, labels, *, ylabels, titles, color, title, data,
                    mark: float | None = None):
    """A true signal against its estimate per joint (``truth`` black, ``estimate`` dashed in
    ``color``) and, when ``labels[2]`` is given, the estimation error ``estimate - truth``
    beside it; the y axes fit t >= 0.5 s (the start-up transient off the chart).

    ``labels``: (truth, estimate, error or None); ``ylabels``, ``titles``: (signal panel,
    error panel), with ``{j}`` for the joint's number; ``mark``: a time marked by a vertical
    line (the force's onset).  Returns the figure and its data (``t`` added to ``data``).
    """
    n = truth.shape[1]
    cols = ("v", "err") if labels[2] is not None else ("v",)
    fig, axes, spare = joint_grid(n, cols, panel=(3.6, 1.9) if len(cols) == 2 else (7.2, 1.9))
    for j in range(n):
        ax = axes[(j, "v")]
        draw_signal(ax, t, truth[:, j], color="0.1", lw=1.5, label=labels[0])
        draw_signal(ax, t, estimate[:, j], color=color, ls="--", lw=0.8, label=labels[1])
        if mark is not None:
            ax.axvline(mark, color="0.5", lw=0.6)
        _focus(ax, t, truth[:, j], estimate[:, j])
        ax.set_ylabel(ylabels[0].format(j=j + 1))
        ax.set_title(f"joint {j + 1}" + (f": {titles[0]}" if titles[0] else ""), loc="left")
        if labels[2] is None:
            continue
        ax = axes[(j, "err")]
        err = estimate[:, j] - truth[:, j]
        draw_signal(ax, t, err, color="#009E73", lw=0.7, label=labels[2])
        _focus(ax, t, err)
        ax.set_ylabel(ylabels[1].format(j=j + 1))
        ax.set_title(f"joint {j + 1}: {titles[1]}", loc="left")
    h: list = []
    lab: list[str] = []
    for col in cols:
        hc, lc = axes[(0, col)].get_legend_handles_labels()
        h, lab = h + hc, lab + lc
    legend_outside(fig, h, lab, spare)
    suptitle(fig, title)
    return fig, {"t": t, **data}
