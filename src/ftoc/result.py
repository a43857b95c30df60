"""The record of a run: logged signals, metrics, save/load and plots.

Files: ``signals.npz`` (every logged signal, see :data:`ftoc.simulator.SIGNALS`) and
``metrics.json`` (metrics plus the scenario's full parameter set). Both are written to a
temporary name in the target folder and moved into place, so a reader never sees half a file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from ftoc.provenance import provenance
from ftoc.record import SIGNALS, STATUS_OK, STATUS_TEXT, stats_layout


def _clean(obj):
    """JSON-safe copy: numpy types to Python, non-finite floats to strings."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        f = float(obj)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return f
    return obj


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class Result:
    """Signals and metrics of one run.

    Attributes
    ----------
    signals : dict of arrays; ``t`` (N,) and each name of ``SIGNALS`` (N, n).
    metrics : dict, the content of ``metrics.json`` (without the scenario).
    scenario : dict, the scenario's parameters (``Scenario.to_dict()``).
    """

    def __init__(self, signals: dict, metrics: dict, scenario: dict):
        self.signals = signals
        self.metrics = metrics
        self.scenario = scenario

    # -- construction --------------------------------------------------------------------
    @classmethod
    def from_run(cls, sc, log: np.ndarray, stats: np.ndarray, wall: float) -> Result:
        n = sc.robot.n
        sig = {"t": log[:, 0].copy()}
        for j, name in enumerate(SIGNALS):
            sig[name] = log[:, 1 + j * n: 1 + (j + 1) * n].copy()
        lay = stats_layout(n)

        def s(name):
            return stats[lay[name]]

        dt = sc.sim.dt
        cnt = max(s("rms_count")[0], 1.0)
        rms = np.sqrt(s("sum_e2") / cnt)
        steps_done = int(s("steps_done")[0])
        evals = max(s("evals")[0], 1.0)
        status = int(s("status")[0])
        uses_funnel = sc.controller.uses_funnel
        t1 = sc.sim.rms_window[1]
        metrics = {
            "controller": sc.controller.name,
            "status": STATUS_TEXT[status],
            "status_code": status,
            "rms": rms.tolist(),
            "rms_deg": np.degrees(rms).tolist(),
            "rms_window": [sc.sim.rms_window[0], sc.sim.duration if t1 is None else t1],
            "max_abs_error": s("max_abs_e").tolist(),
            "violation_time": (s("viol_steps") * dt).tolist(),
            "max_error_over_bound": s("max_ratio").tolist(),
            "peak_u": s("peak_u").tolist(),
            "saturation_fraction": (s("sat_steps") / max(steps_done + 1, 1)).tolist(),
            "guarded_evaluations": int(s("guard_evals")[0]) if uses_funnel else 0,
            "guarded_evaluations_per_joint": (s("guard_joint_evals").astype(int).tolist()
                                              if uses_funnel else [0] * n),
            "guarded_fraction": float(s("guard_evals")[0] / evals) if uses_funnel else 0.0,
            "first_guard_time": float(s("first_guard_t")[0]),
            "controller_evaluations": int(s("evals")[0]),
            "steps": steps_done,
            "wall_time_s": wall,
            "mass_model": sc.plant.robot.to_dict().get("mass_model"),
            "provenance": provenance(),  # ftoc.provenance: versions, commit, command, time
        }
        if status != STATUS_OK:
            fs = int(s("fail_step")[0])
            metrics["failure"] = {"step": fs, "time": fs * dt,
                                  "index": int(s("fail_index")[0])}
        return cls(sig, metrics, sc.to_dict())

    # -- queries ---------------------------------------------------------------------------
    @property
    def status(self) -> int:
        return int(self.metrics["status_code"])

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK

    def failure_message(self) -> str:
        if self.ok:
            return "ok"
        f = self.metrics["failure"]
        n = len(self.metrics["rms"])
        idx = f["index"]
        what = ""
        if idx >= 0:
            if self.status == 1:
                names = ["q", "qd", "xhat1", "xhat2", "xhat3"]
                what = f" ({names[idx // n]}[{idx % n + 1}])"
            else:
                what = f" (joint {idx + 1})"
        return (f"simulation stopped at t = {f['time']:.6g} s (step {f['step']}): "
                f"{self.metrics['status']}{what}")

    # -- files ---------------------------------------------------------------------------
    def save(self, out_dir) -> Path:
        """Write ``signals.npz`` and ``metrics.json`` atomically into ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        import io

        buf = io.BytesIO()
        np.savez_compressed(buf, **self.signals)
        atomic_write_bytes(out / "signals.npz", buf.getvalue())
        doc = {"metrics": self.metrics, "scenario": self.scenario}
        atomic_write_bytes(out / "metrics.json",
                           json.dumps(_clean(doc), indent=2).encode())
        return out

    @classmethod
    def load(cls, out_dir) -> Result:
        out = Path(out_dir)
        doc = json.loads((out / "metrics.json").read_text())
        with np.load(out / "signals.npz") as z:
            sig = {k: z[k] for k in z.files}
        return cls(sig, doc["metrics"], doc["scenario"])

    # -- data out (ftoc.export) ------------------------------------------------------------
    def to_pandas(self, form: str = "wide", columns: str = "flat"):
        """The signals as a pandas DataFrame indexed by time; see :func:`ftoc.export.to_pandas`.

        ``form="wide"`` (columns ``q[1]``, ... or, with ``columns="multi"``, a MultiIndex
        ``(signal, joint)``) or ``form="long"`` (one row per time and joint).  Needs the
        ``data`` extra.
        """
        from ftoc.export import to_pandas

        return to_pandas(self, form=form, columns=columns)

    def to_xarray(self):
        """The signals as an xarray Dataset ``(time, joint)`` with units and descriptions.

        See :func:`ftoc.export.to_xarray`.  Needs the ``data`` extra.
        """
        from ftoc.export import to_xarray

        return to_xarray(self)

    # -- plots ---------------------------------------------------------------------------
    def plot(self, path=None, signals=("e", "u_cmd")):
        """Plot each joint's tracking error with its bounds, and other signals beside it.

        Parameters
        ----------
        path : str or Path, optional
            Where to write the figure (format from the suffix, 200 dpi); a ``.png`` is
            accompanied by a ``.pdf`` of the same name.  Nothing is written when None.
        signals : sequence of str
            The panels of each joint, side by side (names of ``Result.signals``).  ``"e"``
            gets the bounds and, once they have closed, a zoom in mrad.

        Returns
        -------
        matplotlib.figure.Figure
            The figure (left open when ``path`` is None, closed after writing otherwise).
        """
        from ftoc.plots import save, signals_figure

        fig = signals_figure(self, tuple(signals))
        if path is not None:
            p = Path(path)
            fmt = p.suffix.lower().lstrip(".") or "png"
            save(fig, p, formats=[fmt, "pdf"] if fmt == "png" else [fmt])
        return fig
