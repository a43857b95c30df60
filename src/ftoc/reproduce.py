"""``ftoc reproduce``: Section IV of the paper, Table 1 and Figures 3-7, in one command.

Runs BC, FBCST and the proposed controller on the Section IV scenario with the defaults of
:func:`ftoc.paper.reproduction_scenario` (documented in ``docs/reproduction.md``), prints
Table 1 beside the paper's, the constraint verdicts, and writes the figures and their data.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ftoc.paper import CONTROLLERS, FORCE_ONSET, PAPER_TABLE1, reproduction_scenario
from ftoc.result import Result, _clean, atomic_write_bytes
from ftoc.run import simulate

STYLE = {"BC": dict(color="tab:blue", ls="--"),
         "FBCST": dict(color="tab:pink", ls="-."),
         "Proposed": dict(color="tab:red", ls="-")}


def run_all(out_dir: Path | None = None, progress=print, **overrides) -> dict[str, Result]:
    """Run the three controllers; save each run under ``out_dir/runs/<name>`` if given."""
    results = {}
    for i, name in enumerate(CONTROLLERS, 1):
        progress(f"[{i}/{len(CONTROLLERS)}] {name:8s} ... ", end="")
        t0 = time.perf_counter()
        res = simulate(reproduction_scenario(name, **overrides))
        progress(f"done in {time.perf_counter() - t0:5.1f} s "
                 f"({res.metrics['steps']} steps, {res.metrics['wall_time_s']:.2f} s in the loop)")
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
        rows[name] = {
            "rms_rad": m["rms"], "rms_deg": m["rms_deg"], "paper": list(PAPER_TABLE1[name]),
            "ratio_rad": [o / p for o, p in zip(m["rms"], PAPER_TABLE1[name], strict=True)],
            "ratio_deg": [o / p for o, p in zip(m["rms_deg"], PAPER_TABLE1[name], strict=True)],
            "violation_time": m["violation_time"], "violation_before_force": before.tolist(),
            "violation_after_force": after.tolist(),
            "max_error_over_bound": m["max_error_over_bound"],
            "max_error_over_bound_after_5s": _ratio_after(res, 5.0).tolist(),
            "guarded_evaluations": m["guarded_evaluations"],
        }
    return rows


def _ratio_after(res: Result, t0: float) -> np.ndarray:
    s = res.signals
    sel = s["t"] >= t0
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
        for j in range(len(r["rms_rad"])):
            lines.append(f"{name:10s} {j + 1:5d} {r['rms_rad'][j]:11.3e} {r['rms_deg'][j]:11.3e} "
                         f"{r['paper'][j]:10.3e} {r['ratio_rad'][j]:10.3f} "
                         f"{r['ratio_deg'][j]:10.3f}")
    lines += ["", "Constraint verdicts (true error against its bounds)", ""]
    hdr = f"{'controller':10s} {'joint':>5s} {'outside (s)':>12s} {'before 15 s':>12s} " \
          f"{'after 15 s':>11s} {'max|e|/bound':>13s} {'(t >= 5 s)':>11s}"
    lines += [hdr, "-" * len(hdr)]
    for name, r in rows.items():
        for j in range(len(r["rms_rad"])):
            lines.append(f"{name:10s} {j + 1:5d} {r['violation_time'][j]:12.4f} "
                         f"{r['violation_before_force'][j]:12.3f} "
                         f"{r['violation_after_force'][j]:11.3f} "
                         f"{r['max_error_over_bound'][j]:13.3f} "
                         f"{r['max_error_over_bound_after_5s'][j]:11.3f}")
    return "\n".join(lines)


# --- figures -------------------------------------------------------------------------------
def _save(fig, path: Path, data: dict) -> None:
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    dbuf = io.BytesIO()
    np.savez_compressed(dbuf, **data)
    atomic_write_bytes(path.with_suffix(".npz"), dbuf.getvalue())


def _focus(ax, t, *arrays, t0: float = 0.5) -> None:
    """Scale the y axis to the data after t0 (the start-up transient is off the chart)."""
    sel = t >= t0
    vals = np.concatenate([np.ravel(a[sel]) for a in arrays])
    lo, hi = float(np.nanmin(vals)), float(np.nanmax(vals))
    pad = 0.08 * (hi - lo) if hi > lo else 1.0
    ax.set_ylim(lo - pad, hi + pad)


def figures(results: dict[str, Result], out_dir: Path, nominal=None) -> list[Path]:
    """Write Figures 3-7 (PNG) and the arrays behind each (NPZ of the same name).

    ``nominal`` is the controller's model (for Delta^ = -M0 x3^ in Fig. 7); default: the
    reproduction scenario's.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    paths = []
    t = results["Proposed"].signals["t"]
    n = results["Proposed"].signals["q"].shape[1]
    deg = np.degrees

    # Figure 3: joint positions against references
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.4 * n), sharex=True)
    data = {"t": t, "xd": results["Proposed"].signals["xd"]}
    for i, ax in enumerate(axes):
        ax.plot(t, deg(data["xd"][:, i]), "k:", lw=1.2, label="reference")
        for name, res in results.items():
            ax.plot(res.signals["t"], deg(res.signals["q"][:, i]), lw=0.9, label=name,
                    **STYLE[name])
            data[f"q_{name}"] = res.signals["q"]
        ax.set_ylabel(f"q{i + 1} (deg)")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=4, fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("Fig. 3: joint positions and references (0.5 Hz)")
    fig.tight_layout()
    paths.append(out_dir / "fig3_positions.png")
    _save(fig, paths[-1], data)

    # Figure 4: errors against the bounds (full run, and a zoom after the funnel has closed)
    fig, axes = plt.subplots(n, 2, figsize=(12, 2.4 * n), sharex="col")
    res_p = results["Proposed"].signals
    data = {"t": t, "el": res_p["el"], "eu": res_p["eu"]}
    for i in range(n):
        for col, (t0, scale) in enumerate(((0.0, 1.0), (5.0, 1e3))):
            ax = axes[i, col]
            sel = t >= t0
            for name, res in results.items():
                s = res.signals
                ax.plot(s["t"][sel], scale * s["e"][sel, i], lw=0.8, label=name, **STYLE[name])
                data[f"e_{name}"] = s["e"]
            ax.plot(t[sel], scale * res_p["el"][sel, i], "k-.", lw=0.9, label="bounds")
            ax.plot(t[sel], scale * res_p["eu"][sel, i], "k-.", lw=0.9)
            if col == 1:
                lim = 2.5 * scale * res_p["eu"][-1, i]
                ax.set_ylim(-lim, lim)
            ax.axvline(FORCE_ONSET, color="gray", lw=0.6, alpha=0.6)
            ax.set_ylabel(f"e{i + 1} ({'rad' if scale == 1 else 'mrad'})")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(ncol=4, fontsize=7, loc="upper right")
    axes[0, 0].set_title("whole run")
    axes[0, 1].set_title("zoom, t >= 5 s (force from 15 s)")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle("Fig. 4: tracking errors and the time-varying bounds")
    fig.tight_layout()
    paths.append(out_dir / "fig4_errors.png")
    _save(fig, paths[-1], data)

    # Figure 5: estimated against true velocities (proposed controller's NESO)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.4 * n), sharex=True)
    data = {"t": t, "qd": res_p["qd"], "xhat2": res_p["xhat2"]}
    for i, ax in enumerate(axes):
        ax.plot(t, res_p["qd"][:, i], "k-", lw=1.4, label="true velocity")
        ax.plot(t, res_p["xhat2"][:, i], "r--", lw=0.8, label="NESO estimate")
        _focus(ax, t, res_p["qd"][:, i], res_p["xhat2"][:, i])
        ax.set_ylabel(f"qd{i + 1} (rad/s)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("Fig. 5: velocities estimated by the NESO (proposed controller; "
                 "y axes fit t >= 0.5 s)")
    fig.tight_layout()
    paths.append(out_dir / "fig5_velocities.png")
    _save(fig, paths[-1], data)

    # Figure 6: estimated disturbances x3^ per joint
    fig, ax = plt.subplots(1, 1, figsize=(9, 3.4))
    data = {"t": t, "xhat3": res_p["xhat3"], "x3": res_p["x3"]}
    for i, st in enumerate(("b--", "k-.", "r--")[:n]):
        ax.plot(t, res_p["xhat3"][:, i], st, lw=0.9, label=f"x3^ joint {i + 1}")
    ax.axvline(FORCE_ONSET, color="gray", lw=0.6, alpha=0.6)
    _focus(ax, t, res_p["xhat3"])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("x3^ (rad/s^2)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Fig. 6: disturbance x3^ estimated by the NESO (y axis fits t >= 0.5 s)")
    fig.tight_layout()
    paths.append(out_dir / "fig6_disturbance_estimates.png")
    _save(fig, paths[-1], data)

    # Figure 7: lumped against estimated uncertainty, in torque units: Delta and -M0 x3^
    if nominal is None:
        nominal = reproduction_scenario("Proposed").robot
    delta_hat = np.array([-nominal.mass(q) @ x3 for q, x3 in zip(res_p["q"], res_p["xhat3"],
                                                                 strict=True)])
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.4 * n), sharex=True)
    data = {"t": t, "delta": res_p["delta"], "delta_hat": delta_hat}
    for i, ax in enumerate(axes):
        ax.plot(t, res_p["delta"][:, i], "k-", lw=1.4, label="lumped Delta (true)")
        ax.plot(t, delta_hat[:, i], "r--", lw=0.8, label="estimated -M0 x3^")
        _focus(ax, t, res_p["delta"][:, i], delta_hat[:, i])
        ax.set_ylabel(f"joint {i + 1} (N.m)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("Fig. 7: lumped uncertainty Delta (eq. 2) and its NESO estimate "
                 "(y axes fit t >= 0.5 s)")
    fig.tight_layout()
    paths.append(out_dir / "fig7_uncertainty.png")
    _save(fig, paths[-1], data)
    return paths


def main(out_dir="results/paper", stream=sys.stdout, **overrides) -> dict:
    """Run the reproduction, print Table 1 and the verdicts, write figures and data."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def progress(msg, end="\n"):
        print(msg, end=end, file=stream, flush=True)

    t0 = time.perf_counter()
    progress("Reproducing Section IV (Tran et al. 2022): "
             + reproduction_scenario("Proposed", **overrides).describe())
    results = run_all(out, progress=progress, **overrides)
    rows = table1(results)
    text = format_table(rows)
    progress("")
    progress(text)
    atomic_write_bytes(out / "table1.txt", (text + "\n").encode())
    atomic_write_bytes(out / "table1.json", json.dumps(_clean(rows), indent=2).encode())
    progress("")
    progress("writing figures ... ", end="")
    paths = figures(results, out, nominal=reproduction_scenario("Proposed", **overrides).robot)
    progress("done")
    for p in paths:
        progress(f"  {p}")
    progress(f"total {time.perf_counter() - t0:.1f} s; runs saved under {out / 'runs'}")
    return rows
