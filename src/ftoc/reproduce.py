"""``ftoc reproduce``: Sections IV and V of the paper in one command.

Section IV: runs BC, FBCST and the proposed controller on the Section IV scenario with the
defaults of :func:`ftoc.paper.reproduction_scenario` (documented in ``docs/reproduction.md``),
prints Table 1 beside the paper's, the constraint verdicts, and writes Figures 3-7 and their
data.  Section V: runs BC and the proposed controller on both simulated hydraulic benches
(``scenarios/paper_experiment.toml``, valves only, and
``scenarios/paper_experiment_force_loop.toml``, with the inner force loop), prints the
verdicts (inside the bounds, steady-state error against the paper's 1.9 deg, RMS per joint,
the command's RMS and the fraction of samples at the +-10 V limit) and writes Figures 9 and
10 of each bench (:func:`section_v`).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ftoc._files import atomic_write, json_safe
from ftoc.paper import (
    CONTROLLERS,
    EXPERIMENT_BC,
    EXPERIMENT_CONTROLLERS,
    EXPERIMENT_FORCE_LOOP_SCENARIO,
    EXPERIMENT_SCENARIO,
    FORCE_ONSET,
    PAPER_STEADY_STATE_DEG,
    PAPER_TABLE1,
    STEADY_WINDOW_S,
    reproduction_scenario,
)
from ftoc.plots import (
    BAND_LABEL,
    BOUND_STYLE,
    CONTROLLER_STYLE,
    NM,
    band_handle,
    color_of,
    draw_band_mean,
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
from ftoc.record import SimulationError
from ftoc.result import Result
from ftoc.run import simulate


def run_all(out_dir: Path | None = None, progress=print, scenario=None,
            **overrides) -> dict[str, Result]:
    """Run the three controllers; save each run under ``out_dir/runs/<name>`` if given.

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
            res.save(Path(out_dir) / "runs" / name)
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
    for name, r in rows.items():
        label = name if r.get("in_paper", True) else name + " *"
        for j in range(len(r["rms_rad"])):
            lines.append(f"{label:10s} {j + 1:5d} {r['rms_rad'][j]:11.3e} {r['rms_deg'][j]:11.3e} "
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
    for name, r in rows.items():
        label = name if r.get("in_paper", True) else name + " *"
        for j in range(len(r["rms_rad"])):
            lines.append(f"{label:10s} {j + 1:5d} {r['violation_time'][j]:12.4f} "
                         f"{r['violation_before_force'][j]:12.3f} "
                         f"{r['violation_after_force'][j]:11.3f} "
                         f"{r['max_error_over_bound'][j]:13.3f} "
                         f"{r['max_error_over_bound_after_5s'][j]:11.3f}")
    return "\n".join(lines)


# --- figures ---------------------------------------------------------------------------
STYLE = {name: dict(kw) for name, kw in CONTROLLER_STYLE.items()}
#: rad to deg, as a scale of :func:`ftoc.plots.draw_signal`
DEG = 180.0 / np.pi


def _save(fig, path: Path, data: dict, svg: bool = False,
          digest: str | None = None) -> list[Path]:
    """Write ``fig`` as PNG (200 dpi) and PDF (and SVG), and the arrays behind it as NPZ."""
    import io

    dbuf = io.BytesIO()
    np.savez_compressed(dbuf, **data)
    atomic_write(path.with_suffix(".npz"), dbuf.getvalue())
    return save(fig, path, svg=svg, digest=digest)  # (the figure last: it carries the digest)


#: this module's source: part of its figures' digests (:func:`ftoc.plots.figure_digest`)
_SOURCE = Path(__file__).read_bytes()


def _draw_or_reuse(path: Path, digest: str, build, svg: bool = False) -> list[Path]:
    """The files of a figure and its data when they are up to date with ``digest``, else
    ``build()`` (which returns the figure and its data) saved (skip unchanged work)."""
    files = up_to_date(path, digest, svg=svg)
    if files is not None and path.with_suffix(".npz").is_file():
        return files
    fig, data = build()
    return _save(fig, path, data, svg=svg, digest=digest)


def _late_limits(t, arrays, t0: float, pad: float = 0.08, scale: float = 1.0):
    """y limits holding every array from ``t0`` on (scaled), with a margin."""
    sel = t >= t0
    vals = np.concatenate([scale * np.ravel(a[sel]) for a in arrays])
    vals = vals[np.isfinite(vals)]
    lo, hi = float(vals.min()), float(vals.max())
    d = pad * (hi - lo) if hi > lo else max(abs(hi), 1e-12)
    return lo - d, hi + d


def _focus(ax, t, *arrays, t0: float = 0.5) -> None:
    """Scale the y axis to the data after t0 (the start-up transient is off the chart)."""
    ax.set_ylim(*_late_limits(t, arrays, t0))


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
    base = figure_digest("figures", _SOURCE, [(name, res.signals) for name, res in
                                              results.items()],
                         getattr(nominal, "to_dict", lambda: repr(nominal))())

    def add(stem, build):
        paths.append(_draw_or_reuse(out_dir / stem, figure_digest(base, stem), build,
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
                        lo, hi = _late_limits(t, [r.signals["e"][:, j] for r in results.values()]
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

        def fig5():

            # Figure 5: NESO velocity estimates, and their error
            fig, axes, spare = joint_grid(n, ("v", "err"), panel=(3.6, 1.9))
            data = {"t": t, "qd": res_p["qd"], "xhat2": res_p["xhat2"]}
            for j in range(n):
                ax = axes[(j, "v")]
                draw_signal(ax, t, res_p["qd"][:, j], color="0.1", lw=1.5, label="true velocity qd")
                draw_signal(ax, t, res_p["xhat2"][:, j], color=STYLE["Proposed"]["color"], ls="--",
                            lw=0.8, label="NESO estimate xhat2")
                _focus(ax, t, res_p["qd"][:, j], res_p["xhat2"][:, j])
                ax.set_ylabel(f"qd{j + 1} (rad/s)")
                ax.set_title(f"joint {j + 1}: velocity", loc="left")
                ax = axes[(j, "err")]
                draw_signal(ax, t, res_p["xhat2"][:, j] - res_p["qd"][:, j], color="#009E73",
                            lw=0.7, label="estimation error xhat2 - qd")
                _focus(ax, t, res_p["xhat2"][:, j] - res_p["qd"][:, j])
                ax.set_ylabel(f"xhat2{j + 1} - qd{j + 1} (rad/s)")
                ax.set_title(f"joint {j + 1}: estimation error", loc="left")
            h1, l1 = axes[(0, "v")].get_legend_handles_labels()
            h2, l2 = axes[(0, "err")].get_legend_handles_labels()
            legend_outside(fig, h1 + h2, l1 + l2, spare)
            suptitle(fig, "Fig. 5: velocities estimated by the NESO (proposed controller; "
                         "y axes fit t >= 0.5 s)")
            return fig, data

        add("fig5_velocities", fig5)

        def fig6():

            # Figure 6: the extended state x3 and its estimate, per joint
            fig, axes, spare = joint_grid(n, panel=(7.2, 1.9))
            data = {"t": t, "xhat3": res_p["xhat3"], "x3": res_p["x3"]}
            for j in range(n):
                ax = axes[(j, "")]
                draw_signal(ax, t, res_p["x3"][:, j], color="0.1", lw=1.5, label="true x3")
                draw_signal(ax, t, res_p["xhat3"][:, j], color=STYLE["Proposed"]["color"], ls="--",
                            lw=0.8, label="NESO estimate xhat3")
                ax.axvline(FORCE_ONSET, color="0.5", lw=0.6)
                _focus(ax, t, res_p["x3"][:, j], res_p["xhat3"][:, j])
                ax.set_ylabel(f"x3, joint {j + 1} (rad/s$^2$)")
                ax.set_title(f"joint {j + 1}", loc="left")
            _legend(fig, axes, (0, ""), spare)
            suptitle(fig, "Fig. 6: disturbance x3 = -M0^-1 Delta estimated by the NESO "
                         "(y axes fit t >= 0.5 s)")
            return fig, data

        add("fig6_disturbance_estimates", fig6)

        def fig7():

            # Figure 7: lumped uncertainty Delta and its estimate -M0 x3^, and the error
            delta_hat = np.array([-nominal.mass(q) @ x3 for q, x3 in
                                  zip(res_p["q"], res_p["xhat3"], strict=True)])
            fig, axes, spare = joint_grid(n, ("d", "err"), panel=(3.6, 1.9))
            data = {"t": t, "delta": res_p["delta"], "delta_hat": delta_hat}
            for j in range(n):
                ax = axes[(j, "d")]
                draw_signal(ax, t, res_p["delta"][:, j], color="0.1", lw=1.5,
                            label="lumped Delta (true)")
                draw_signal(ax, t, delta_hat[:, j], color=STYLE["Proposed"]["color"], ls="--",
                            lw=0.8, label="estimate -M0 xhat3")
                _focus(ax, t, res_p["delta"][:, j], delta_hat[:, j])
                ax.set_ylabel(f"Delta{j + 1} ({NM})")
                ax.set_title(f"joint {j + 1}: lumped uncertainty", loc="left")
                ax = axes[(j, "err")]
                draw_signal(ax, t, delta_hat[:, j] - res_p["delta"][:, j], color="#009E73", lw=0.7,
                            label="estimation error")
                _focus(ax, t, delta_hat[:, j] - res_p["delta"][:, j])
                ax.set_ylabel(f"estimate - Delta{j + 1} ({NM})")
                ax.set_title(f"joint {j + 1}: estimation error", loc="left")
            h1, l1 = axes[(0, "d")].get_legend_handles_labels()
            h2, l2 = axes[(0, "err")].get_legend_handles_labels()
            legend_outside(fig, h1 + h2, l1 + l2, spare)
            suptitle(fig, "Fig. 7: lumped uncertainty Delta (eq. 2) and its NESO estimate "
                         "(y axes fit t >= 0.5 s)")
            return fig, data

        add("fig7_uncertainty", fig7)
    return paths


# --- Section V: the simulated hydraulic bench -------------------------------------------
#: Section V's two benches, in the order ``ftoc reproduce`` runs them: (key, title, shipped
#: scenario).  The key names the runs' folder (``section_v/runs/<key>``) and the figures.
SECTION_V_BENCHES = (
    ("valve_only", "valve only (the controller's volts drive the servo valves)",
     EXPERIMENT_SCENARIO),
    ("force_loop", "with the inner force loop (the controller commands torque)",
     EXPERIMENT_FORCE_LOOP_SCENARIO),
)


def section_v_scenarios(scenario=None) -> dict:
    """The runs of :func:`run_section_v` by controller name: the bench (default: the shipped
    ``paper_experiment`` scenario) with each of :data:`EXPERIMENT_CONTROLLERS` (BC with the
    bench's gains, :data:`ftoc.paper.EXPERIMENT_BC`, by the scenario's name; the paper's
    Section IV gains for any other scenario)."""
    from ftoc.scenario import controller_for, load_scenario

    base = scenario if scenario is not None else load_scenario(EXPERIMENT_SCENARIO)
    bc = EXPERIMENT_BC.get(base.name)  # the bench's BC gains (docs/digital.md)
    return {name: base if name == "Proposed" else base.with_(
        controller=bc if bc is not None and name == "BC"
        else controller_for(name.lower(), base.controller, n=base.robot.n))
        for name in EXPERIMENT_CONTROLLERS}


def run_section_v(out_dir: Path | None = None, progress=print, scenario=None,
                  bench: str | None = None) -> dict[str, Result]:
    """BC and the proposed controller on one bench (:func:`section_v_scenarios`: default
    the shipped ``paper_experiment`` scenario, whose controller is the proposed one with the
    bench's gains).  A run that fails (non-finite state) keeps its partial result
    (``metrics["status"]`` says why).  Saved under ``out_dir/section_v/runs/<bench>/<name>``
    (``bench`` given) or ``out_dir/section_v/runs/<name>``."""
    results = {}
    runs = section_v_scenarios(scenario)
    for i, (name, sc) in enumerate(runs.items(), 1):
        progress(f"[{i}/{len(runs)}] {name:8s} ... ", end="")
        t0 = time.perf_counter()
        try:
            res = simulate(sc)
        except SimulationError as err:
            res = err.result
        progress(f"done in {time.perf_counter() - t0:5.1f} s ({res.metrics['status']})")
        if out_dir is not None:
            folder = Path(out_dir) / "section_v" / "runs"
            res.save((folder / bench if bench else folder) / name)
        results[name] = res
    return results


def _rated_volts(scenario: dict, n: int) -> np.ndarray:
    """The valves' rated volts (the command limit) of a run's scenario dict."""
    valve = ((scenario.get("plant") or {}).get("actuator") or {}).get("valve") or {}
    if isinstance(valve, list):
        return np.array([v.get("rated_volts", 10.0) for v in valve], dtype=float)
    return np.full(n, float(valve.get("rated_volts", 10.0)))


def section_v_verdicts(results: dict[str, Result]) -> dict:
    """Per controller and joint: inside the bounds (the true error never on or outside
    them over the logged samples), max |e| / bound, seconds outside, RMS (deg, the run's
    RMS window), the steady-state error (deg: max |e| over the last
    :data:`~ftoc.paper.STEADY_WINDOW_S` s, the last full period of the references) and the
    RMS over that window (deg); the paper's 1.9 deg beside it.  Implementability, from the
    run's start-up time ``sim.startup`` on: the command's RMS (N.m, ``command_rms`` of the
    metrics window), the fraction of the steps with the controller's command beyond its
    saturation (``saturation_after_startup``) and the fraction of the logged samples with the
    valve command at its +-10 V limit (:func:`ftoc.actuators.valve_limit_fraction`; NaN for
    an actuator without valves)."""
    from ftoc.actuators import valve_limit_fraction

    rows = {}
    for name, res in results.items():
        s = res.signals
        m = res.metrics
        t = s["t"]
        e = s["e"]
        n = e.shape[1]
        out = (e <= s["el"]) | (e >= s["eu"])
        dt_log = t[1] - t[0] if t.shape[0] > 1 else 0.0
        ratio = np.where(e >= 0, e / s["eu"], e / s["el"])
        late = t >= t[-1] - STEADY_WINDOW_S - 1e-9
        startup = float(m.get("startup") or 0.0)
        at_limit = (valve_limit_fraction(t, s["volts"], _rated_volts(res.scenario, n), startup)
                    if "volts" in s else np.full(n, np.nan))
        rows[name] = {
            "status": m["status"], "duration_s": float(t[-1]),
            "inside": (~out.any(axis=0)).tolist(),
            "max_error_over_bound": ratio.max(axis=0).tolist(),
            "time_outside_s": (out.sum(axis=0) * dt_log).tolist(),
            "rms_deg": m["rms_deg"],
            "steady_max_abs_deg": np.degrees(np.abs(e[late]).max(axis=0)).tolist(),
            "steady_rms_deg": np.degrees(np.sqrt(np.mean(e[late] ** 2, axis=0))).tolist(),
            "final_bound_deg": float(np.degrees(s["eu"][-1].max())),
            "paper_steady_deg": PAPER_STEADY_STATE_DEG if name == "Proposed" else None,
            "startup_s": startup,
            "command_rms": list(m.get("command_rms", [math.nan] * n)),
            "saturation_after_startup": list(m.get("saturation_after_startup",
                                                   [math.nan] * n)),
            "volts_limit_fraction": at_limit.tolist(),
        }
    return rows


def format_section_v(rows: dict, title: str = "the simulated hydraulic bench") -> str:
    """The verdict table of one bench (rows of :func:`section_v_verdicts`), with the
    proposed controller's steady state against the paper's 1.9 deg."""
    startup = max((r.get("startup_s", 0.0) for r in rows.values()), default=0.0)
    lines = [f"Section V, {title} (docs/reproduction.md, Section V)", "",
             f"steady: max |e| over the last {STEADY_WINDOW_S:g} s (the last period of the "
             f"references; the paper: {PAPER_STEADY_STATE_DEG:g} deg for the proposed "
             f"controller); from t = {startup:g} s on: cmd RMS, the command's RMS (N.m), "
             "sat, the fraction of steps with the command beyond its limit, at 10 V, the "
             "fraction of samples with the valve at +-10 V", ""]
    hdr = (f"{'controller':10s} {'joint':>5s} {'inside':>7s} {'max|e|/bound':>13s} "
           f"{'outside (s)':>12s} {'RMS (deg)':>10s} {'steady (deg)':>13s} "
           f"{'cmd RMS':>8s} {'sat':>6s} {'at 10 V':>8s}")
    lines += [hdr, "-" * len(hdr)]
    for name, r in rows.items():
        for j in range(len(r["rms_deg"])):
            lines.append(f"{name:10s} {j + 1:5d} {'yes' if r['inside'][j] else 'NO':>7s} "
                         f"{r['max_error_over_bound'][j]:13.3f} {r['time_outside_s'][j]:12.3f} "
                         f"{r['rms_deg'][j]:10.3f} {r['steady_max_abs_deg'][j]:13.3f} "
                         f"{r['command_rms'][j]:8.2f} {r['saturation_after_startup'][j]:6.3f} "
                         f"{r['volts_limit_fraction'][j]:8.3f}")
        if r["status"] != "ok":
            lines.append(f"{'':10s} (run stopped at {r['duration_s']:.3f} s: {r['status']})")
    verdicts = []
    for name, r in rows.items():
        bad = [str(j + 1) for j, ok in enumerate(r["inside"]) if not ok]
        verdicts.append(f"{name} " + ("inside the bounds on every joint" if not bad else
                                      "outside the bounds on joint(s) " + ", ".join(bad)))
    lines += ["", "verdicts: " + "; ".join(verdicts)]
    p = rows.get("Proposed")
    if p is not None:
        worst = max(p["steady_max_abs_deg"])
        lines.append(f"proposed steady state: at most {worst:.3f} deg, "
                     f"{worst / PAPER_STEADY_STATE_DEG:.2f} x the paper's "
                     f"{PAPER_STEADY_STATE_DEG:g} deg; valve at +-10 V on "
                     + " / ".join(f"{100 * x:.0f}" for x in p["volts_limit_fraction"])
                     + " % of the samples")
    return "\n".join(lines)


#: the valve command's limit and the supply pressure in the figures
LIMIT_STYLE = {"color": "0.35", "ls": ":", "lw": 0.9}
#: Fig. 10's window (s) for the band and mean of a signal over the whole run (two
#: periods of the valve-only bench's 20 Hz limit cycle)
MEAN_WINDOW_S = 0.1
#: the chamber pressures of Fig. 10 (chamber 1 / A, chamber 2 / B)
PRESSURE_STYLE = ({"color": "#009E73", "ls": "-"}, {"color": "#CC79A7", "ls": "--"})


def section_v_figures(results: dict[str, Result], out_dir: Path, *, svg: bool = False,
                      bench: str | None = None, title: str = "the simulated hydraulic bench"
                      ) -> list[Path]:
    """Fig. 9 and Fig. 10 of one bench, PNG (200 dpi) and PDF (and SVG), with the arrays
    behind each (NPZ): ``fig9_<bench>_errors`` and ``fig10_<bench>_volts`` (``bench``
    given), else ``fig9_bench_errors`` and ``fig10_bench_volts``.

    * Fig. 9: the tracking errors of BC and the proposed controller (deg; each in its
      colour and line style of Fig. 4) with the bounds: the whole run (a band spans each
      signal's minimum to maximum between logged samples), and from 5 s on as each 0.1 s
      window's range (a band) and mean (a line), so that a limit cycle shows as a band.
    * Fig. 10: the proposed controller's valve commands (V) with the +-10 V limits: the
      whole run as each 0.1 s window's range (a band) and mean (a line), so that a limit
      cycle shows as a band, not as a solid block (:func:`ftoc.plots.draw_band_mean`);
      the last 0.25 s at every logged sample (the waveform; without an inner force loop
      with the command's range between samples as a band, the volts being a map of the
      command); the chamber pressures (bar, band and mean) with the supply pressure; with
      an inner force loop, the controller's torque command and the applied torque (N.m)
      over the last 0.25 s.
    """
    from ftoc.actuators import volts_sent
    from ftoc.scenario import scenario_from_dict

    out_dir = Path(out_dir)
    paths: list[Path] = []
    prop = results["Proposed"]
    sp = prop.signals
    t = sp["t"]
    n = sp["e"].shape[1]
    deg = np.degrees
    styles = {name: STYLE.get(name, color_of(i)) for i, name in enumerate(results)}
    base = figure_digest("section_v_figures", _SOURCE,
                         [(name, res.signals) for name, res in results.items()],
                         prop.scenario, title)

    def fig9():
        fig, axes, spare = joint_grid(n, ("all", "zoom"), panel=(3.6, 1.9))
        data = {"t": t, "el": sp["el"], "eu": sp["eu"]}
        t_zoom = 5.0 if t[-1] > 10.0 else 0.5 * t[-1]  # (a short run: its second half)
        banded = False
        for j in range(n):
            for col, t0 in (("all", 0.0), ("zoom", t_zoom)):
                ax = axes[(j, col)]
                for name, res in results.items():
                    s = res.signals
                    ss = s["t"] >= t0
                    lo, hi = envelope(s, "e", j)
                    if col == "zoom":  # each window's range as a band, its mean a line
                        draw_band_mean(ax, s["t"][ss], s["e"][ss, j], MEAN_WINDOW_S,
                                       None if lo is None else lo[ss],
                                       None if hi is None else hi[ss], scale=DEG, lw=0.9,
                                       label=name, **styles[name])
                    else:
                        banded |= draw_signal(ax, s["t"][ss], s["e"][ss, j],
                                              None if lo is None else lo[ss],
                                              None if hi is None else hi[ss], scale=DEG,
                                              lw=0.9, label=name, **styles[name])
                    data[f"e_{name}"] = s["e"]
                sel = t >= t0
                draw_signal(ax, t[sel], sp["eu"][sel, j], scale=DEG, **BOUND_STYLE,
                            label="bounds")
                draw_signal(ax, t[sel], sp["el"][sel, j], scale=DEG, **BOUND_STYLE)
                if col == "zoom":
                    lo, hi = _late_limits(t, [deg(r.signals["e"][:, j]) for r in
                                              results.values()]
                                          + [deg(x) for r in results.values()
                                             for x in envelope(r.signals, "e", j)
                                             if x is not None]
                                          + [deg(sp["el"][:, j]), deg(sp["eu"][:, j])],
                                          t0, pad=0.12)
                    ax.set_ylim(lo, hi)
                    ax.set_xlim(t0, t[-1])
                ax.set_ylabel(f"e{j + 1} (deg)")
                ax.set_title(f"joint {j + 1}: " + ("whole run" if col == "all"
                                                   else f"t >= {t_zoom:g} s"), loc="left")
        for j in range(n):
            axes[(j, "all")].set_xlim(0.0, t[-1])
        h, lab = axes[(0, "all")].get_legend_handles_labels()
        legend_outside(fig, [*h, band_handle()],
                       [*lab, f"range per {MEAN_WINDOW_S:g} s (right; line: mean)"
                        + (", between samples (left)" if banded else "")], spare)
        suptitle(fig, f"Fig. 9: tracking errors of BC and the proposed controller, {title}, "
                      "with the bounds")
        return fig, data

    def fig10():
        plant = scenario_from_dict(prop.scenario).plant
        act = plant.actuator
        if "volts" in sp:  # logged (the inner force loop's valve command too)
            volts = sp["volts"]
        else:  # a run saved before the volts were logged
            volts = volts_sent(act, sp["u_sat"])
        rated = _rated_volts(prop.scenario, n)
        # without an inner force loop the volts are a non-decreasing map of the command:
        # its envelope gives theirs (with one, they are no function of the command alone)
        umax = np.broadcast_to(np.asarray(plant.saturation, dtype=float), (n,))
        vlo = vhi = None
        if "u_cmd_min" in sp and "u_cmd_max" in sp:
            try:
                vlo = volts_sent(act, np.clip(sp["u_cmd_min"], -umax, umax))
                vhi = volts_sent(act, np.clip(sp["u_cmd_max"], -umax, umax))
            except ValueError:
                vlo = vhi = None
        has_p = "p1" in sp and "p2" in sp
        ps = float(getattr(act, "supply_pressure", math.nan))
        # with the inner force loop the controller commands torque: its command against
        # the torque the actuator applies (N.m), over the zoom's window
        has_tau = getattr(act, "force_loop", None) is not None and "tau" in sp
        cols = ("all", "zoom") + (("p",) if has_p else ()) + (("tau",) if has_tau else ())
        fig, axes, spare = joint_grid(n, cols, panel=(3.1, 1.9))
        banded = False
        t_zoom = 0.25
        for j in range(n):
            # the whole run: each 20 ms window's range as a band, its mean as a line
            ax = axes[(j, "all")]
            draw_band_mean(ax, t, volts[:, j], MEAN_WINDOW_S, **styles["Proposed"], lw=0.7,
                           label=f"proposed: mean per {MEAN_WINDOW_S * 1e3:g} ms (first column)")
            # the zoom: every logged sample (with the command's range between them)
            zoom = axes[(j, "zoom")]
            sel = t >= t[-1] - t_zoom
            banded |= draw_signal(zoom, t[sel], volts[sel, j],
                                  None if vlo is None else vlo[sel, j],
                                  None if vhi is None else vhi[sel, j],
                                  **styles["Proposed"], lw=0.8,
                                  label="proposed: every sample (second column)")
            for col, (t0, t1) in (("all", (0.0, t[-1])), ("zoom", (t[-1] - t_zoom, t[-1]))):
                ax = axes[(j, col)]
                for sgn in (1.0, -1.0):
                    ax.axhline(sgn * rated[j], **LIMIT_STYLE,
                               label=f"+-{rated[j]:g} V limits" if sgn > 0 else "_nolegend_")
                ax.set_xlim(t0, t1)
                ax.set_ylim(-1.12 * rated[j], 1.12 * rated[j])
                ax.set_ylabel(f"u{j + 1} (V)")
                ax.set_title(f"joint {j + 1}: " + ("whole run" if col == "all" else
                                                   f"last {t_zoom:g} s"), loc="left")
            if has_p:
                ax = axes[(j, "p")]
                for k, key in enumerate(("p1", "p2")):
                    draw_band_mean(ax, t, sp[key][:, j], MEAN_WINDOW_S, scale=1e-5, lw=0.7,
                                   label=f"chamber {k + 1} (mean)", **PRESSURE_STYLE[k])
                ax.axhline(ps / 1e5, **LIMIT_STYLE)
                ax.set_xlim(0.0, t[-1])
                ax.set_ylim(-5.0, 1.1 * ps / 1e5)
                ax.set_ylabel("pressure (bar)")
                ax.set_title(f"joint {j + 1}: chamber pressures", loc="left")
            if has_tau:
                ax = axes[(j, "tau")]
                sel = t >= t[-1] - t_zoom
                draw_signal(ax, t[sel], sp["u_sat"][sel, j], **styles["Proposed"], lw=0.9,
                            label=f"torque command ({NM})")
                draw_signal(ax, t[sel], sp["tau"][sel, j], color="0.1", ls=":", lw=1.0,
                            label=f"applied torque ({NM})")
                ax.set_xlim(t[-1] - t_zoom, t[-1])
                ax.set_ylabel(f"torque ({NM})")
                ax.set_title(f"joint {j + 1}: torque, last {t_zoom:g} s", loc="left")
        h, lab = axes[(0, "all")].get_legend_handles_labels()
        hz, lz = axes[(0, "zoom")].get_legend_handles_labels()
        h, lab = [h[0], hz[0], *h[1:]], [lab[0], lz[0], *lab[1:]]
        if has_p:
            hp, lp = axes[(0, "p")].get_legend_handles_labels()
            h, lab = h + hp, lab + lp
        if has_tau:
            ht, lt = axes[(0, "tau")].get_legend_handles_labels()
            h, lab = h + ht, lab + lt
        h, lab = [*h, band_handle()], [*lab, "range per window" + (
            ", or between samples" if banded else "")]
        legend_outside(fig, h, lab, spare, ncol=3)
        suptitle(fig, f"Fig. 10: the proposed controller's valve commands (V), {title}; "
                      "the chamber pressures, dotted: the supply"
                 + ("; right: its torque command and the applied torque" if has_tau else ""))
        data = {"t": t, "volts": volts}
        if vlo is not None:
            data.update(volts_min=vlo, volts_max=vhi)
        if has_p:
            data.update(p1=sp["p1"], p2=sp["p2"])
        if has_tau:
            data.update(u_sat=sp["u_sat"], tau=sp["tau"])
        return fig, data

    stems = ((f"fig9_{bench}_errors", f"fig10_{bench}_volts") if bench else
             ("fig9_bench_errors", "fig10_bench_volts"))
    with style():
        for stem, build in zip(stems, (fig9, fig10), strict=True):
            paths.append(_draw_or_reuse(out_dir / stem, figure_digest(base, stem), build,
                                        svg=svg)[0])
    return paths


def section_v(out_dir: Path, progress=print, svg: bool = False) -> dict:
    """Section V on both benches (:data:`SECTION_V_BENCHES`): run BC and the proposed
    controller on each, print and write the verdicts (``section_v.txt``, and
    ``section_v.json`` keyed by bench), write Figs. 9-10 of each.  Returns the rows by
    bench."""
    out = Path(out_dir)
    from ftoc.scenario import load_scenario

    allrows: dict[str, dict] = {}
    texts: list[str] = []
    paths: list[Path] = []
    for key, title, name in SECTION_V_BENCHES:
        base = load_scenario(name)
        progress(f"Section V, {title}: " + base.describe())
        results = run_section_v(out, progress=progress, scenario=base, bench=key)
        rows = section_v_verdicts(results)
        text = format_section_v(rows, title)
        progress("")
        progress(text)
        progress("")
        texts.append(text)
        allrows[key] = rows
        paths += section_v_figures(results, out, svg=svg, bench=key, title=title.split(" (")[0])
    atomic_write(out / "section_v.txt", ("\n\n".join(texts) + "\n").encode())
    atomic_write(out / "section_v.json",
                       json.dumps(json_safe(allrows), indent=2).encode())
    progress("figures 9-10:")
    for p in paths:
        progress(f"  {p}")
    return allrows


def main(out_dir="results/paper", stream=sys.stdout, argv=None, svg: bool = False,
         **overrides) -> dict:
    """Run the reproduction, print Table 1 and the verdicts, write figures and data.

    ``argv`` holds the extra arguments of ``ftoc reproduce`` (``--svg``: also write SVG
    figures); ``overrides`` go to :func:`ftoc.paper.reproduction_scenario`.
    """
    scenario = None
    sections = "all"
    if argv:
        import argparse

        ap = argparse.ArgumentParser(prog="ftoc reproduce")
        ap.add_argument("--svg", action="store_true", help="also write SVG figures")
        ap.add_argument("--scenario", metavar="SCENARIO",
                        help="run the three controllers on this scenario (a file or a shipped "
                        "name, any robot) instead of the paper's")
        ap.add_argument("--section", choices=("all", "iv", "v"), default="all",
                        help="the paper's Section IV (simulations), V (the simulated "
                        "hydraulic bench) or both (default)")
        opts = ap.parse_args(list(argv))
        svg = opts.svg or svg
        sections = opts.section
        if opts.scenario is not None:
            from ftoc.scenario import load_scenario

            scenario = load_scenario(opts.scenario)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def progress(msg, end="\n"):
        print(msg, end=end, file=stream, flush=True)

    t0 = time.perf_counter()
    if sections == "v" and scenario is None:
        rows = section_v(out, progress=progress, svg=svg)
        progress(f"total {time.perf_counter() - t0:.1f} s; runs saved under "
                 f"{out / 'section_v' / 'runs'}")
        return rows
    base = scenario if scenario is not None else reproduction_scenario("Proposed", **overrides)
    progress(("Reproducing Section IV (Tran et al. 2022): " if scenario is None else
              "BC, FBCST and the proposed controller on: ") + base.describe())
    results = run_all(out, progress=progress, scenario=scenario, **overrides)
    # a fourth line, not in the paper: the best-known peer for the same constraint problem
    from ftoc.controllers import PPC

    progress("[+]   PPC (not in the paper) ... ", end="")
    peer = simulate(base.with_(controller=PPC()))
    peer.save(out / "runs" / "PPC")
    progress(f"done ({peer.metrics['loop_time_s']:.2f} s in the loop)")
    rows = table1({**results, "PPC": peer})
    text = format_table(rows)
    progress("")
    progress(text)
    atomic_write(out / "table1.txt", (text + "\n").encode())
    atomic_write(out / "table1.json", json.dumps(json_safe(rows), indent=2).encode())
    progress("")
    progress("writing figures ... ", end="")
    paths = figures(results, out, nominal=base.robot, svg=svg)
    progress("done")
    for p in paths:
        progress(f"  {p}")
    if scenario is None and sections == "all":  # another scenario: Section IV's table only
        progress("")
        section_v(out, progress=progress, svg=svg)
    progress(f"total {time.perf_counter() - t0:.1f} s; runs saved under {out / 'runs'}"
             + (f" and {out / 'section_v' / 'runs'}" if scenario is None else ""))
    return rows
