"""The paper's figures for any number of joints: PNG (>= 200 dpi) and PDF, a wrapping grid,
Fig. 4's zoom holding BC's whole excursion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import ftoc.reproduce as reproduce
import ftoc.reproduce.drawing as drawing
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
    real_save = drawing.save

    def spy(fig, path, **kw):
        captured[path.name] = [ax.get_ylim() for ax in fig.axes]
        return real_save(fig, path, **kw)

    monkeypatch.setattr(drawing, "save", spy)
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


# --- long records: reduced to what a figure shows, envelopes drawn as bands ----------------
def test_reduced_lines_keep_every_bin_extreme():
    from ftoc.plots import reduce_rows

    rng = np.random.default_rng(3)
    t = np.arange(300_001) * 1e-4
    y = rng.standard_normal(t.size)
    lo, hi = y - rng.random(t.size), y + rng.random(t.size)
    tl, yl, (tb, lob, hib) = reduce_rows(t, y, lo, hi, bins=1000)
    assert len(tl) <= 2 * 1001 and np.all(np.diff(tl) >= 0)
    size = -(-t.size // 1000)
    for b in (0, 17, 299, len(lob) // 2 - 1):  # bins, each drawn as two band points
        sel = slice(b * size, (b + 1) * size)
        assert yl[2 * b:2 * b + 2].min() == y[sel].min()
        assert yl[2 * b:2 * b + 2].max() == y[sel].max()
        assert lob[2 * b] == lo[sel].min() and hib[2 * b] == hi[sel].max()
        assert tb[2 * b] == t[sel][0] and tb[2 * b + 1] == t[sel][-1]
    assert yl.max() == y.max() and lob.min() == lo.min() and hib.max() == hi.max()
    # a short record is drawn as it is
    tl, yl, band = reduce_rows(t[:100], y[:100])
    assert np.array_equal(yl, y[:100]) and band is None


def test_chatter_between_samples_shows_as_a_band(tmp_path, monkeypatch):
    """The logged command caught at one phase (-1000 N.m) of a +-1000 N.m chatter: the
    torque panel draws the band between the envelopes and fits its y axis to it."""
    import ftoc.plots as plots

    res = _results(3)["Proposed"]
    s = res.signals
    s["u_cmd"][:] = -1000.0
    s["u_cmd_min"][:], s["u_cmd_max"][:] = -1000.0, 1000.0
    s["tau"][:] = -800.0
    s["tau_min"][:], s["tau_max"][:] = -800.0, 800.0
    s["e_min"], s["e_max"] = s["e"] - 1e-4, s["e"] + 1e-4
    captured = {}

    def spy(fig, path, **kw):  # the figures as drawn, not rendered (rendering is slow)
        captured[Path(path).name] = fig
        return []

    monkeypatch.setattr(plots, "save", spy)
    monkeypatch.setattr(plots, "_blank", lambda fig: None)  # each figure kept as drawn
    plots.run_figures(res, tmp_path)
    ax = captured["torques"].axes[0]
    bands = [c for c in ax.collections if len(c.get_paths())]
    assert len(bands) == 2  # the command's and the torque's
    ys = bands[0].get_paths()[0].vertices[:, 1]
    assert ys.min() == -1000.0 and ys.max() == 1000.0
    lo, hi = ax.get_ylim()
    assert lo < -1000.0 and hi > 1000.0
    assert "N\u00b7m" in ax.get_ylabel()
    labels = [t.get_text() for t in captured["torques"].legends[0].get_texts()]
    assert plots.BAND_LABEL in labels
    assert len(captured["errors"].axes[0].collections) >= 1  # the error's band
    import matplotlib.pyplot as plt

    for fig in captured.values():
        plt.close(fig)


def test_reproduction_run_is_titled_by_its_scenario():
    from ftoc.paper import reproduction_scenario
    from ftoc.plots import signals_figure

    sc = reproduction_scenario("Proposed")
    assert sc.name == "paper_reproduction"
    res = _results(3)["Proposed"]
    res.scenario = sc.to_dict()
    fig = signals_figure(res)
    assert fig._suptitle.get_text().startswith("paper_reproduction: Proposed")


def test_unchanged_figures_are_not_drawn_again(tmp_path):
    import matplotlib.pyplot as plt

    from ftoc.plots import draw_or_reuse, figure_digest

    calls = []

    def build():
        calls.append(1)
        fig, ax = plt.subplots(figsize=(2, 1.5))
        ax.plot([0, 1], [0, 1])
        return fig

    a = np.arange(10.0)
    d1 = figure_digest(a, {"label": "x"})
    assert d1 == figure_digest(a.copy(), {"label": "x"})
    d2 = figure_digest(a + 1e-15 * (a == 3), {"label": "x"})  # one value changed
    assert d2 != d1 and figure_digest(a, {"label": "y"}) != d1
    files = draw_or_reuse(tmp_path / "f", d1, build)
    stamp = [p.stat().st_mtime_ns for p in files]
    assert [p.name for p in files] == ["f.png", "f.pdf"] and len(calls) == 1
    assert draw_or_reuse(tmp_path / "f", d1, build) == files and len(calls) == 1
    assert [p.stat().st_mtime_ns for p in files] == stamp
    draw_or_reuse(tmp_path / "f", d2, build)  # other data: drawn again
    assert len(calls) == 2
    files[1].unlink()  # a file missing: drawn again
    draw_or_reuse(tmp_path / "f", d2, build)
    assert len(calls) == 3 and files[1].is_file()


# --- the drawing's own shortcuts: the same figure as matplotlib's own path ------------------
def test_png_files_hold_the_pixels_matplotlib_draws(tmp_path):
    """ftoc's PNG writer (unfiltered rows, RGB when opaque) against matplotlib's own PNG of
    the same figure, both decoded by PIL: the same pixels; the digest and the resolution are
    in the file; an image with transparency keeps its alpha."""
    import io

    from PIL import Image

    from ftoc.plots import DPI, png_bytes, save, style, up_to_date

    res = _results(2)["Proposed"]
    s = res.signals
    s["u_cmd_min"], s["u_cmd_max"] = s["u_cmd"] - 1.0, s["u_cmd"] + 1.0
    with style():
        fig, axes, _ = joint_grid(2)
        for j in range(2):
            axes[(j, "")].plot(s["t"], s["e"][:, j], label="e")
            axes[(j, "")].fill_between(s["t"], s["u_cmd_min"][:, j], s["u_cmd_max"][:, j],
                                       alpha=0.3)
            axes[(j, "")].set_ylabel(f"torque {j + 1} (N\u00b7m)")
        ours, = save(fig, tmp_path / "f", formats=["png"], digest="abc123")
        theirs = io.BytesIO()
        fig.savefig(theirs, format="png", dpi=DPI)
    a, b = Image.open(ours), Image.open(theirs)
    assert a.mode == "RGB" and a.size == b.size
    assert np.array_equal(np.asarray(a.convert("RGBA")), np.asarray(b.convert("RGBA")))
    assert a.info["Description"] == "ftoc-digest:abc123"
    assert a.info["dpi"] == pytest.approx((DPI, DPI), rel=1e-4)
    assert up_to_date(tmp_path / "f", "abc123", formats=["png"]) == [ours]
    rgba = np.random.default_rng(0).integers(0, 256, (7, 5, 4), dtype=np.uint8)
    back = Image.open(io.BytesIO(png_bytes(rgba, {"k": "v"})))
    assert back.mode == "RGBA" and np.array_equal(np.asarray(back), rgba)
    with pytest.raises(ValueError, match="RGBA"):
        png_bytes(rgba[..., :3])


def test_ticks_in_view_are_the_ticks_matplotlib_draws():
    """in_view_locator leaves out only the locations matplotlib does not draw: the same
    ticks and labels as its AutoLocator, on axes of many ranges."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ftoc.plots import in_view_locator

    fig = Figure()
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for lo, hi in ((-1.5, 31.5), (-0.83, 2.4), (-1123.0, 987.0), (0.0, 1e-4), (3.0, 9.7e3),
                   (-2e-3, 2e-3), (0.5, 0.5004)):
        ax.set_xlim(lo, hi)
        drawn = []
        for loc in (None, in_view_locator()):
            if loc is not None:
                ax.xaxis.set_major_locator(loc)
            else:
                from matplotlib.ticker import AutoLocator

                ax.xaxis.set_major_locator(AutoLocator())
            fig.canvas.draw()
            ticks = ax.xaxis._update_ticks()
            drawn.append(([t.get_loc() for t in ticks], [t.label1.get_text() for t in ticks],
                          ax.xaxis.get_offset_text().get_text()))
        assert drawn[0] == drawn[1], (lo, hi)
        locs = ax.xaxis.get_majorticklocs()
        assert np.all((locs >= lo - 1e-9 * (hi - lo)) & (locs <= hi + 1e-9 * (hi - lo)))


def test_figures_drawn_on_a_reused_grid_are_the_figures_drawn_afresh(tmp_path, monkeypatch):
    """run_figures draws each figure after the first on the blanked grid of the one before
    (plots._blank): the files are byte for byte those of figures made afresh, bands,
    insets, legends and the torques' fitted axes included."""
    import ftoc.plots as plots
    from ftoc._fork import ENV

    res = _results(3)["Proposed"]
    s = res.signals
    s["u_cmd_min"], s["u_cmd_max"] = s["u_cmd"] - 5.0, s["u_cmd"] + 5.0
    s["e_min"], s["e_max"] = s["e"] - 1e-4, s["e"] + 1e-4
    monkeypatch.setenv(ENV, "1")
    grids = []
    monkeypatch.setattr(plots, "_blank", lambda fig, real=plots._blank: grids.append(1)
                        or real(fig))
    reused = plots.run_figures(res, tmp_path / "reused", pdf=False)
    assert len(grids) == 4
    monkeypatch.setattr(plots, "_blank", lambda fig: None)
    fresh = plots.run_figures(res, tmp_path / "fresh", pdf=False)
    for a, b in zip(reused, fresh, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name
    # a grid holding what _blank does not know is not reused
    monkeypatch.undo()
    fig, axes, _ = joint_grid(2)
    axes[(0, "")].set_yscale("log")
    assert plots._blank(fig) is None
    fig, axes, _ = joint_grid(2)
    fig.text(0.5, 0.5, "a note")
    assert plots._blank(fig) is None
    fig, axes, spare = joint_grid(2)
    axes[(1, "")].plot([0, 1], [2, 3])
    again = plots._blank(fig)
    assert again is not None and again[0] is fig and again[1] == axes
    assert not axes[(1, "")].lines and axes[(1, "")].get_xlabel() == "time t (s)"
