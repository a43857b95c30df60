"""The paper's figures for any number of joints: PNG (>= 200 dpi) and PDF, a wrapping grid,
Fig. 4's zoom holding BC's whole excursion."""

from __future__ import annotations

import numpy as np
import pytest

import ftoc.reproduce as reproduce
from ftoc import Result
from ftoc.plots import joint_grid
from ftoc.record import SIGNALS


class _UnitMass:
    def mass(self, q):
        return np.eye(len(q))


def _results(n: int) -> dict[str, Result]:
    t = np.linspace(0.0, 30.0, 601)
    bound = 0.8 * np.exp(-0.4 * t)[:, None] + 5e-3 + np.zeros((1, n))
    out = {}
    for k, (name, amp) in enumerate((("BC", 2e-2), ("FBCST", 2e-3), ("Proposed", 2e-4))):
        sig = {"t": t, **{s: np.zeros((len(t), n)) for s in SIGNALS}}
        ph = np.arange(n)[None, :] + k
        sig["xd"] = np.sin(t[:, None] + ph)
        sig["e"] = amp * np.sin(3 * t[:, None] + ph)
        sig["q"] = sig["xd"] + sig["e"]
        sig["eu"], sig["el"] = bound, -bound
        sig["qd"] = np.cos(t[:, None] + ph)
        sig["xhat2"] = sig["qd"] + 1e-3 * np.sin(7 * t[:, None])
        sig["x3"] = 10 * np.sin(t[:, None] + ph)
        sig["xhat3"] = sig["x3"] + 0.1
        sig["delta"] = -sig["x3"]
        out[name] = Result(sig, {"controller": name}, {"name": "fake"})
    return out


def test_grid_wraps():
    fig, axes, spare = joint_grid(7, ("a", "b"))
    assert len(axes) == 14 and len(spare) == 2  # 4 rows x (2 joint columns x 2 panels)
    assert fig.axes[0].get_gridspec().get_geometry() == (4, 4)
    import matplotlib.pyplot as plt

    plt.close(fig)


@pytest.mark.parametrize("n", [7])
def test_paper_figures_any_number_of_joints(tmp_path, monkeypatch, n):
    from PIL import Image

    captured = {}
    real_save = reproduce.save

    def spy(fig, path, **kw):
        captured[path.name] = [ax.get_ylim() for ax in fig.axes]
        return real_save(fig, path, **kw)

    monkeypatch.setattr(reproduce, "save", spy)
    results = _results(n)
    paths = reproduce.figures(results, tmp_path, nominal=_UnitMass())
    assert [p.name for p in paths] == ["fig3_positions.png", "fig4_errors.png",
                                       "fig5_velocities.png", "fig6_disturbance_estimates.png",
                                       "fig7_uncertainty.png"]
    for p in paths:
        assert p.stat().st_size > 5000 and p.with_suffix(".pdf").stat().st_size > 5000
        assert p.with_suffix(".npz").is_file()
        with Image.open(p) as im:
            assert min(im.info["dpi"]) >= 199
    # Fig. 4: panels (whole run, zoom) per joint; every zoom holds BC's excursion (mrad)
    lims = captured["fig4_errors"]
    bc = 1e3 * np.abs(results["BC"].signals["e"][results["BC"].signals["t"] >= 5]).max()
    zooms = lims[1::2][:n]
    for lo, hi in zooms:
        assert lo <= -0.99 * bc and hi >= 0.99 * bc


def test_table1_of_another_robot_has_no_paper_column():
    results = _results(7)
    n = 7
    for res in results.values():
        res.metrics.update({"rms": [1e-3] * n, "rms_deg": [0.06] * n,
                            "violation_time": [0.0] * n, "max_error_over_bound": [0.5] * n,
                            "guarded_evaluations": 0})
    rows = reproduce.table1(results)
    assert all(np.isnan(rows["BC"]["paper"])) and len(rows["BC"]["ratio_rad"]) == 7
    text = reproduce.format_table(rows)
    assert "nan" in text and "Proposed       7" in text


def test_run_all_on_a_given_scenario(short_scenario):
    sc = short_scenario("FBCST")
    results = reproduce.run_all(None, progress=lambda *a, **k: None, scenario=sc)
    assert [r.metrics["controller"] for r in results.values()] == ["BC", "FBCST", "Proposed"]
    assert results["FBCST"].scenario["sim"]["duration"] == sc.sim.duration
