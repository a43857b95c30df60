"""Section V of the paper on the simulated hydraulic bench: BC and the proposed controller on
both benches (``scenarios/paper_experiment.toml``, valves only, and
``scenarios/paper_experiment_force_loop.toml``, with the inner force loop), the verdicts
(inside the bounds, steady-state error against the paper's 1.9 deg, RMS per joint, the
command's RMS and the fraction of samples at the +-10 V limit) and Figures 9 and 10 of each
bench (:func:`section_v`).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ftoc._files import atomic_write, json_safe
from ftoc.paper import (
    EXPERIMENT_BC,
    EXPERIMENT_CONTROLLERS,
    EXPERIMENT_FORCE_LOOP_SCENARIO,
    EXPERIMENT_SCENARIO,
    PAPER_STEADY_STATE_DEG,
    STEADY_WINDOW_S,
)
from ftoc.plots import (
    BOUND_STYLE,
    NM,
    band_handle,
    color_of,
    draw_band_mean,
    draw_signal,
    envelope,
    figure_digest,
    joint_grid,
    legend_outside,
    style,
    suptitle,
)
from ftoc.record import SimulationError
from ftoc.reproduce.drawing import DEG, SOURCE, STYLE, draw_or_reuse, late_limits
from ftoc.result import Result
from ftoc.run import simulate

#: this module's source and that of the figures' helpers: part of the figures' digests
_SOURCE = Path(__file__).read_bytes() + SOURCE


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
                  bench: str | None = None, *,
                  save: Callable[[Result, Path], object] | None = None) -> dict[str, Result]:
    """BC and the proposed controller on one bench (:func:`section_v_scenarios`: default
    the shipped ``paper_experiment`` scenario, whose controller is the proposed one with the
    bench's gains).  A run that fails (non-finite state) keeps its partial result
    (``metrics["status"]`` says why).  Saved under ``out_dir/section_v/runs/<bench>/<name>``
    (``bench`` given) or ``out_dir/section_v/runs/<name>``, through ``save(result, folder)``
    if given (else :meth:`~ftoc.result.Result.save`)."""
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
            (save or Result.save)(res, (folder / bench if bench else folder) / name)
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
                    lo, hi = late_limits(t, [deg(r.signals["e"][:, j]) for r in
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
            paths.append(draw_or_reuse(out_dir / stem, figure_digest(base, stem), build,
                                        svg=svg)[0])
    return paths


def section_v(out_dir: Path, progress=print, svg: bool = False, *,
              save: Callable[[Result, Path], object] | None = None) -> dict:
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
        results = run_section_v(out, progress=progress, scenario=base, bench=key, save=save)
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
