"""One figure style for every figure ftoc writes, and the standard figures of runs.

* :func:`style` is the style (fonts, line widths, grid, 200 dpi); every figure of ftoc is
  drawn inside it.
* :func:`joint_grid` lays out panels for any number of joints as a grid that wraps (at most
  :data:`MAX_ROWS` joints per column), optionally several panels per joint side by side.
* :func:`save` writes a figure as PNG (200 dpi) and PDF, and SVG on request
  (:mod:`ftoc.figure_files`, re-exported here with :func:`up_to_date`,
  :func:`draw_or_reuse` and the PNG writer :func:`png_bytes`).
* :func:`run_figures` (``ftoc plot``, :meth:`ftoc.result.Result.plot`) and
  :func:`compare_figure` (``ftoc compare``) are the standard figures of one run and of
  several runs.

Units: angles and errors in rad (mrad in zooms), velocities rad/s, torques N·m, time s.

Long records are drawn as a figure can show them (:mod:`ftoc.envelopes`, re-exported here:
:func:`reduce_rows`): each line keeps the
minimum and maximum of every pixel-wide bin, and a run's envelopes (``e_min``/``e_max``,
``u_cmd_min``/``u_cmd_max``, ``tau_min``/``tau_max``: the extremes between logged samples,
:data:`ftoc.record.ENVELOPES`) are drawn as a band (:func:`draw_signal`), so that a command
chattering between logged samples shows as a band, not as the one phase the samples caught.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np

from ftoc.envelopes import (
    BAND_ALPHA,
    BAND_LABEL,
    BAND_MIN_WIDTH,
    DPI,
    DRAW_BINS,
    band_handle,
    draw_band_mean,
    draw_signal,
    envelope,
    pixel_columns,
    reduce_rows,
)
from ftoc.figure_files import (
    _plt,
    draw_or_reuse,
    png_bytes,
    save,
    up_to_date,
)

__all__ = ["DPI", "MAX_ROWS", "RC", "style", "joint_grid", "legend_outside", "save",
           "add_zoom", "suptitle", "run_figures", "compare_figure", "signals_figure", "color_of",
           "reduce_rows", "draw_signal", "envelope", "band_handle", "DRAW_BINS", "NM",
           "figure_digest", "up_to_date", "draw_or_reuse", "new_figure", "draw_all",
           "BAND_ALPHA", "BAND_MIN_WIDTH", "pixel_columns", "draw_band_mean", "png_bytes",
           "in_view_locator"]

#: joints per column of a :func:`joint_grid` before it wraps into another column
MAX_ROWS = 4
#: the rcParams of :func:`style`
RC = {
    "font.size": 9, "axes.titlesize": 9, "axes.labelsize": 9, "xtick.labelsize": 8,
    "ytick.labelsize": 8, "legend.fontsize": 8, "figure.titlesize": 10,
    "lines.linewidth": 1.0, "axes.grid": True, "grid.alpha": 0.3, "grid.linewidth": 0.5,
    "axes.spines.top": False, "axes.spines.right": False, "legend.frameon": False,
    "savefig.dpi": DPI, "figure.dpi": 100, "pdf.fonttype": 42, "svg.fonttype": "none",
    "axes.formatter.limits": (-3, 4),
    # titles at a fixed height (matplotlib otherwise measures every axis's tick labels to
    # place each title above them: an eighth of a figure's drawing; ftoc's axes have none
    # on top)
    "axes.titley": 1.0,
}
#: line styles of the paper's three controllers (colour-blind safe, distinct dashes)
CONTROLLER_STYLE = {"BC": {"color": "#0072B2", "ls": "--"},
                    "FBCST": {"color": "#CC79A7", "ls": "-."},
                    "Proposed": {"color": "#D55E00", "ls": "-"}}
_CYCLE = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000",
          "#F0E442"]
_DASHES = ["-", "--", "-.", ":"]
BOUND_STYLE = {"color": "0.25", "ls": (0, (4, 2)), "lw": 0.9}
#: the unit of torque in figure labels
NM = "N\u00b7m"
def new_figure(figsize: tuple[float, float], *, pyplot: bool = False):
    """A blank figure of ``figsize`` inches.

    By default a bare ``matplotlib.figure.Figure`` on the Agg canvas, outside pyplot: nothing
    to close, no GUI backend, and no pyplot import (a third of a second: ``ftoc plot`` and the
    figures of ``ftoc reproduce`` never import it).  ``pyplot=True`` makes a pyplot-managed
    figure instead, for interactive use (``plt.show()``, a notebook).
    """
    if pyplot:
        return _plt().figure(figsize=figsize)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


@contextlib.contextmanager
def style() -> Iterator[None]:
    """Draw inside ftoc's figure style (a ``matplotlib.rc_context`` of :data:`RC`)."""
    import matplotlib

    with matplotlib.rc_context(RC):
        yield


def color_of(i: int, name: str | None = None) -> dict:
    """Line style of the ``i``-th run (the paper's controllers keep their own)."""
    if name in CONTROLLER_STYLE:
        return dict(CONTROLLER_STYLE[name])
    return {"color": _CYCLE[i % len(_CYCLE)], "ls": _DASHES[(i // len(_CYCLE)) % 4]}


#: the fixed layout of :func:`joint_grid` figures, in inches: margins left (tick labels and
#: the y label), right, bottom (time axis), the space between panel columns (the next
#: panel's y label) and rows (a panel title), a panel title's height, and a line of the
#: figure title or of the legend below the panels
LAYOUT = {"left": 0.74, "right": 0.16, "bottom": 0.5, "wspace": 0.8, "hspace": 0.36,
          "title": 0.3, "suptitle_line": 0.19, "legend_line": 0.21}


_IN_VIEW: list = []


def in_view_locator():
    """matplotlib's default tick locator (``AutoLocator``) without the ticks outside the
    view: matplotlib makes a tick (two lines, two texts, a grid line) for each location the
    locator gives, formats its label and then leaves out, at every drawing, the one or two
    beyond each end: a fifth of the ticks of a figure, and a sixth of its drawing time.  The
    ticks drawn are the same."""
    if not _IN_VIEW:
        from matplotlib.ticker import AutoLocator

        class InView(AutoLocator):
            def __call__(self):
                locs = np.asarray(super().__call__())
                lo, hi = sorted(self.axis.get_view_interval())
                tol = 1e-9 * (hi - lo)
                return locs[(locs >= lo - tol) & (locs <= hi + tol)]

        _IN_VIEW.append(InView)
    return _IN_VIEW[0]()


def _ticks_in_view(ax) -> None:
    for axis in (ax.xaxis, ax.yaxis):
        if axis.get_scale() == "linear":
            axis.set_major_locator(in_view_locator())


class _Grid:
    """What :func:`joint_grid` remembers of its layout (``fig._ftoc_grid``)."""

    def __init__(self, rows: int, cols: int):
        self.rows, self.cols = rows, cols
        self.top = LAYOUT["title"] + 0.05  # no figure title yet
        self.bottom = LAYOUT["bottom"]

    def apply(self, fig) -> None:
        W, H = fig.get_size_inches()
        L = LAYOUT
        aw = (W - L["left"] - L["right"] - (self.cols - 1) * L["wspace"]) / self.cols
        ah = (H - self.top - self.bottom - (self.rows - 1) * L["hspace"]) / self.rows
        fig.subplots_adjust(left=L["left"] / W, right=1.0 - L["right"] / W,
                            bottom=self.bottom / H, top=1.0 - self.top / H,
                            wspace=L["wspace"] / max(aw, 0.1), hspace=L["hspace"] / max(ah, 0.1))


def joint_grid(n: int, per_joint: Sequence[str] = ("",), *, panel=(3.4, 1.9),
               max_rows: int = MAX_ROWS, sharex: bool | str = "col", pyplot: bool = False):
    """A figure with panels for ``n`` joints, wrapping after ``max_rows`` joints per column.

    The layout is fixed (:data:`LAYOUT`: margins sized for ftoc's labels), not computed from
    the drawn text as matplotlib's constrained layout does, which took a fifth of the time
    of a figure; :func:`suptitle` and :func:`legend_outside` make room for themselves.

    Parameters
    ----------
    n : int
        Number of joints (>= 1).
    per_joint : sequence of str
        One panel per entry for each joint, side by side (e.g. ``("error", "torque")``).
    panel : (width, height)
        Size of one panel in inches.
    sharex : bool or str
        Passed to ``Figure.subplots``: by default each column shares its time axis.
    pyplot : bool
        A pyplot-managed figure (:func:`new_figure`), for interactive use.

    Returns
    -------
    fig : matplotlib Figure
    axes : dict
        ``axes[(joint, kind)]`` for joint ``0 .. n-1`` and each entry of ``per_joint``.
    spare : list of Axes
        The grid's unused cells, hidden (a legend can go into the first).
    """
    if n < 1:
        raise ValueError(f"need at least one joint, got {n}")
    k = len(per_joint)
    rows = min(n, max_rows)
    jcols = math.ceil(n / rows)
    width = panel[0] * jcols * k
    height = panel[1] * rows + 0.6
    fig = new_figure((width, height), pyplot=pyplot)
    ax = fig.subplots(rows, jcols * k, squeeze=False, sharex=sharex)
    fig._ftoc_grid = _Grid(rows, jcols * k)
    fig._ftoc_grid.apply(fig)
    for a in ax.flat:
        _ticks_in_view(a)
    axes = {}
    used = set()
    for j in range(n):
        r, c = j % rows, (j // rows) * k
        for i, kind in enumerate(per_joint):
            axes[(j, kind)] = ax[r, c + i]
            used.add((r, c + i))
    spare = []
    for r in range(rows):
        for c in range(jcols * k):
            if (r, c) not in used:
                ax[r, c].set_axis_off()
                spare.append(ax[r, c])
    # time labels on the lowest used panel of each column
    for c in range(jcols * k):
        col = [r for r in range(rows) if (r, c) in used]
        if col:
            ax[max(col), c].set_xlabel("time t (s)")
            ax[max(col), c].tick_params(labelbottom=True)
    grid = fig._ftoc_grid
    grid.axes, grid.spare, grid.all_axes = axes, spare, list(ax.flat)
    grid.xlabels = [a.get_xlabel() for a in grid.all_axes]
    return fig, axes, spare


def _blank(fig):
    """``fig``, a saved :func:`joint_grid` figure, made blank for another figure of the same
    layout, as ``(fig, axes, spare)`` as :func:`joint_grid` returns them: what was drawn on
    it is removed (lines, bands, insets, legends, titles, labels), its axes autoscale again
    and their colour cycles start over.  Its axes and their ticks stay: making them is about
    a quarter of drawing a figure.  None (not reusable) when ``fig`` holds anything else:
    axes of its own, log scales, figure-level artists."""
    grid = getattr(fig, "_ftoc_grid", None)
    if grid is None or getattr(grid, "all_axes", None) is None or fig.canvas.manager:
        return None
    axs = grid.all_axes
    if ([id(a) for a in fig.axes] != [id(a) for a in axs]
            or any(a.get_xscale() != "linear" or a.get_yscale() != "linear" for a in axs)
            or [t for t in fig.texts if t is not fig._suptitle]
            or fig.lines or fig.patches or fig.images or fig.artists):
        return None
    for leg in list(fig.legends):
        leg.remove()
    if fig._suptitle is not None:
        fig._suptitle.remove()
        fig._suptitle = None
    for a, xlabel in zip(axs, grid.xlabels, strict=True):
        for child in list(a.child_axes):
            child.remove()
        for artist in [*a.lines, *a.collections, *a.patches, *a.texts, *a.images,
                       *a.artists, *a.tables]:
            artist.remove()
        if a.get_legend() is not None:
            a.get_legend().remove()
        a.set_prop_cycle(None)
        a.relim()
        a.set_autoscale_on(True)
        a.set_xlabel(xlabel)
        a.set_ylabel("")
        for loc in ("left", "center", "right"):
            a.set_title("", loc=loc)
    grid.top = LAYOUT["title"] + 0.05
    grid.bottom = LAYOUT["bottom"]
    grid.apply(fig)
    return fig, grid.axes, grid.spare


def suptitle(fig, text: str) -> None:
    """A figure title, wrapped to the figure's width (room made for it in a
    :func:`joint_grid` figure)."""
    import textwrap

    width = max(30, int(fig.get_figwidth() * 13))
    lines = textwrap.wrap(text, width)
    grid = getattr(fig, "_ftoc_grid", None)
    if grid is None:
        fig.suptitle("\n".join(lines))
        return
    H = fig.get_figheight()
    fig.suptitle("\n".join(lines), y=1.0 - 0.06 / H, va="top")
    grid.top = 0.1 + len(lines) * LAYOUT["suptitle_line"] + LAYOUT["title"]
    grid.apply(fig)


def legend_outside(fig, handles, labels, spare=None, ncol: int | None = None) -> None:
    """Put the legend off the data: in a spare grid cell if there is one, else below."""
    if spare:
        spare[0].legend(handles, labels, loc="center", ncol=1)
        return
    ncol = ncol or min(len(labels), 5)
    grid = getattr(fig, "_ftoc_grid", None)
    if grid is None:
        fig.legend(handles, labels, loc="outside lower center", ncol=ncol)
        return
    H = fig.get_figheight()
    fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.03 / H), ncol=ncol)
    grid.bottom = LAYOUT["bottom"] + 0.05 + math.ceil(len(labels) / ncol) * LAYOUT["legend_line"]
    grid.apply(fig)


def add_zoom(ax, t, lines, t0: float, ylim: tuple[float, float], *, scale: float = 1.0,
             unit: str = "", loc=(0.45, 0.6, 0.53, 0.33)):
    """An inset of ``ax`` showing ``t >= t0`` at ``ylim`` (values times ``scale``).

    ``lines`` is a list of ``(y, kwargs)`` or ``(y, kwargs, lo, hi)`` (with a band between
    the envelopes ``lo`` and ``hi``); the inset redraws them.  Returns the inset axes.
    """
    ins = ax.inset_axes(loc)
    _ticks_in_view(ins)
    sel = t >= t0
    for entry in lines:
        y, kw = entry[0], entry[1]
        lo, hi = (entry[2], entry[3]) if len(entry) > 2 else (None, None)
        draw_signal(ins, t[sel], np.asarray(y)[sel],
                    None if lo is None else np.asarray(lo)[sel],
                    None if hi is None else np.asarray(hi)[sel], scale=scale, **kw)
    ins.set_xlim(t0, t[-1])
    ins.set_ylim(*ylim)
    ins.tick_params(labelsize=6.5, pad=1)
    ins.grid(alpha=0.3, lw=0.4)
    ins.set_facecolor("white")
    if unit:
        ins.set_title(f"t >= {t0:g} s ({unit})", fontsize=6.5, pad=2)
    for s in ("top", "right"):
        ins.spines[s].set_visible(True)
    return ins


_SOURCE_DIGEST: list[bytes] = []


def figure_digest(*parts) -> str:
    """A digest of what a figure is drawn from: its data (arrays, numbers, text, dicts of
    them), the drawing code (the sources of this module and of :mod:`ftoc.envelopes`, plus
    any source passed in ``parts``), matplotlib's version and :data:`RC`.  Equal digests
    draw equal figures.
    """
    import matplotlib

    if not _SOURCE_DIGEST:
        from ftoc import envelopes, figure_files

        _SOURCE_DIGEST.append(hashlib.sha256(Path(__file__).read_bytes()
                                             + Path(envelopes.__file__).read_bytes()
                                             + Path(figure_files.__file__).read_bytes()
                                             + matplotlib.__version__.encode()
                                             + repr(sorted(RC.items())).encode()).digest())
    # SHA-256: about twice as fast as BLAKE2b where the CPU has SHA instructions (19 ms
    # against 40 ms for a 30 s run's 19 MB of signals)
    h = hashlib.sha256(_SOURCE_DIGEST[0])

    def add(part) -> None:
        if isinstance(part, np.ndarray):
            h.update(f"{part.dtype.str}{part.shape}".encode())
            h.update(np.ascontiguousarray(part).view(np.uint8).reshape(-1).data)
        elif isinstance(part, Mapping):
            h.update(b"{")
            for k in sorted(part, key=str):
                h.update(repr(k).encode())
                add(part[k])
            h.update(b"}")
        elif isinstance(part, list | tuple):
            h.update(b"[")
            for x in part:
                add(x)
            h.update(b"]")
        elif isinstance(part, bytes):
            h.update(part)
        else:
            h.update(repr(part).encode())

    for part in parts:
        add(part)
    return h.hexdigest()[:32]


# --- the standard figures ------------------------------------------------------------------
def _zoom_start(t, el, eu) -> float | None:
    """Time after which the bounds are within 3 times their final width (None: no funnel)."""
    w = eu - el
    if not np.all(np.isfinite(w)) or w[0] <= 3 * w[-1]:
        return None
    late = np.nonzero(w <= 3 * w[-1])[0]
    return float(t[late[0]]) if len(late) else None


def _run_styles(runs) -> list[dict]:
    """A line style per run: the paper's controller styles when the controllers differ."""
    names = [res.metrics.get("controller") for _, res in runs]
    own = len(runs) > 1 and len(set(names)) == len(names)
    return [color_of(i, names[i] if own else None) for i in range(len(runs))]


def _error_panel(ax, runs, j, *, bounds_from=0, inset=True) -> bool:
    """Errors of every run on joint ``j`` with the bounds, and a zoom once they have closed;
    each error with the band of its envelope.  Returns True when a band was drawn."""
    s0 = runs[bounds_from][1].signals
    t = s0["t"]
    lines = []
    styles = _run_styles(runs)
    banded = False
    for i, (label, res) in enumerate(runs):
        s = res.signals
        kw = dict(styles[i], lw=0.9, label=label)
        lo, hi = envelope(s, "e", j)
        banded |= draw_signal(ax, s["t"], s["e"][:, j], lo, hi, **kw)
        lines.append((s["e"][:, j], kw, lo, hi))
    finite = np.isfinite(s0["eu"][:, j]).all() and np.isfinite(s0["el"][:, j]).all()
    if finite:
        draw_signal(ax, t, s0["eu"][:, j], **BOUND_STYLE, label="bounds")
        draw_signal(ax, t, s0["el"][:, j], **BOUND_STYLE)
        lines += [(s0["eu"][:, j], BOUND_STYLE), (s0["el"][:, j], BOUND_STYLE)]
    ax.set_ylabel(f"error e{j + 1} (rad)")
    t0 = _zoom_start(t, s0["el"][:, j], s0["eu"][:, j]) if finite else None
    if inset and t0 is not None and all(len(r.signals["t"]) == len(t) for _, r in runs):
        t0 = float(np.ceil(t0))
        sel = t >= t0
        if sel.sum() < 2:
            return banded
        # the zoom frames the final bounds and every run's late error, its band included
        # (not the early bounds)
        final = 1e3 * max(abs(s0["el"][-1, j]), abs(s0["eu"][-1, j]))
        early = 1e3 * max(np.abs(s0["el"][sel, j]).max(), np.abs(s0["eu"][sel, j]).max())
        emax = max(1e3 * max(np.abs(x[sel]).max() for x in (e, lo, hi) if x is not None)
                   for e, _, lo, hi in lines[:len(runs)])
        lim = min(max(2.5 * final, 1.15 * emax), 1.1 * max(early, emax))
        add_zoom(ax, t, [(entry[0], {**entry[1], "label": None}, *entry[2:])
                         for entry in lines], t0, (-lim, lim), scale=1e3, unit="mrad")
        lo, hi = ax.get_ylim()  # headroom above the data for the inset
        ax.set_ylim(lo, hi + 0.9 * (hi - lo))
    return banded


def _legend(fig, ax, spare, banded: bool, ncol: int | None = None) -> None:
    """The legend of ``ax``'s lines, with the band's entry when a band was drawn."""
    h, lab = ax.get_legend_handles_labels()
    if banded:
        h, lab = [*h, band_handle()], [*lab, BAND_LABEL]
    legend_outside(fig, h, lab, spare, ncol=ncol)


def run_figures(result, out_dir: str | Path, *, svg: bool = False,
                label: str | None = None, pdf: bool = True) -> list[Path]:
    """The standard figures of one run, written to ``out_dir`` (PNG + PDF each, SVG opt.).

    ``errors``: the tracking error of each joint with its bounds and a zoom (mrad) once the
    bounds have closed; ``positions``: joint positions and references; ``torques``: the
    commanded and the applied torque; ``observer`` (runs with an observer): velocity
    estimation error.  Any number of joints (a wrapping grid).  The error and the torques
    are drawn with the bands of their envelopes.  A figure whose files are up to date with
    the run and the drawing code is not drawn again (:func:`draw_or_reuse`).  ``pdf=False``
    leaves out the PDF files (rendering a PDF costs about as much as the PNG).

    Returns the paths written.
    """
    out = Path(out_dir)
    s = result.signals
    n = s["q"].shape[1]
    name = label or result.metrics.get("controller", "run")
    title = f"{result.scenario.get('name', '')}: {name}".strip(": ")
    t = s["t"]
    panel = (6.4, 1.9) if n <= MAX_ROWS else (3.4, 1.9)  # one column: use a page's width
    base = _digest_while_importing(out, ("run_figures", s, name, title))

    # the four figures share one layout: each process draws its second figure on the grid
    # of its first, made blank (_blank), instead of making the axes and their ticks again
    blank: list = []

    def grid():
        return blank.pop() if blank else joint_grid(n, panel=panel)

    def keep(fig) -> None:
        again = _blank(fig)
        if again is not None:
            blank.append(again)

    def errors():
        fig, axes, spare = grid()
        banded = False
        for j in range(n):
            banded |= _error_panel(axes[(j, "")], [(name, result)], j)
            axes[(j, "")].set_title(f"joint {j + 1}", loc="left")
        _legend(fig, axes[(0, "")], spare, banded)
        suptitle(fig, f"{title}: tracking errors and bounds")
        return fig

    def positions():
        fig, axes, spare = grid()
        for j in range(n):
            ax = axes[(j, "")]
            draw_signal(ax, t, s["xd"][:, j], color="0.2", ls=":", lw=1.3, label="reference xd")
            draw_signal(ax, t, s["q"][:, j], color=_CYCLE[1], lw=0.9, label="position q")
            ax.set_ylabel(f"q{j + 1} (rad)")
            ax.set_title(f"joint {j + 1}", loc="left")
        _legend(fig, axes[(0, "")], spare, False)
        suptitle(fig, f"{title}: joint positions and references")
        return fig

    def torques():
        fig, axes, spare = grid()
        banded = False
        for j in range(n):
            ax = axes[(j, "")]
            ulo, uhi = envelope(s, "u_cmd", j)
            tlo, thi = envelope(s, "tau", j)
            banded |= draw_signal(ax, t, s["u_cmd"][:, j], ulo, uhi, color=_CYCLE[0], lw=0.8,
                                  label="commanded u")
            banded |= draw_signal(ax, t, s["tau"][:, j], tlo, thi, color=_CYCLE[1], lw=0.8,
                                  ls="--", label="applied tau (after saturation and fault)")
            ax.set_ylabel(f"torque {j + 1} ({NM})")
            ax.set_title(f"joint {j + 1}", loc="left")
            _fit_late(ax, t, s["u_cmd"][:, j], s["tau"][:, j],
                      *(x for x in (ulo, uhi, tlo, thi) if x is not None))
        _legend(fig, axes[(0, "")], spare, banded)
        suptitle(fig, f"{title}: torques (y axes fit t >= 2 % of the run; "
                      "peaks in metrics.json)")
        return fig

    def observer():
        fig, axes, spare = grid()
        for j in range(n):
            ax = axes[(j, "")]
            draw_signal(ax, t, s["xhat2"][:, j] - s["qd"][:, j], color=_CYCLE[2], lw=0.8,
                        label="velocity estimation error xhat2 - qd")
            ax.set_ylabel(f"xhat2{j + 1} - qd{j + 1} (rad/s)")
            ax.set_title(f"joint {j + 1}", loc="left")
            _fit_late(ax, t, s["xhat2"][:, j] - s["qd"][:, j])
        _legend(fig, axes[(0, "")], spare, False)
        suptitle(fig, f"{title}: velocity estimation error of the observer "
                      "(y axes fit t >= 2 % of the run)")
        return fig

    figures = [("errors", errors), ("positions", positions), ("torques", torques)]
    if np.any(np.isfinite(s["xhat2"]) & (s["xhat2"] != 0)):  # a run with an observer (BC's
        figures.append(("observer", observer))              # xhat2 is NaN: no figure)
    formats = ["png"] + (["pdf"] if pdf else []) + (["svg"] if svg else [])
    # drawn in the order that shares them best between two processes (the errors, with
    # their zooms, cost most: errors + positions here, torques + observer in the other),
    # returned in the figures' order
    drawn = sorted(range(len(figures)), key=lambda i: (0, 2, 1, 3)[i])
    paths = draw_all([(out / figures[i][0], figure_digest(base, figures[i][0]), figures[i][1])
                      for i in drawn], formats=formats, saved=keep)
    per = len(formats)
    return [p for i in range(len(figures))
            for p in paths[drawn.index(i) * per:(drawn.index(i) + 1) * per]]


def _digest_while_importing(out: Path, parts) -> str:
    """:func:`figure_digest` of ``parts``; when a figure will be drawn (``out`` has no PNG
    yet) and matplotlib's figure modules are not loaded, the digest (hashing releases the
    GIL) runs in a thread while this one imports them (0.3-0.5 s): the other core is idle
    there, before :func:`draw_all` forks."""
    import sys
    import threading

    if "matplotlib.figure" in sys.modules or (out.is_dir() and any(out.glob("*.png"))):
        return figure_digest(*parts)
    import matplotlib  # (imported here: the thread finds it loaded)

    digest: list = []
    worker = threading.Thread(target=lambda: digest.append(figure_digest(*parts)))
    worker.start()
    try:
        import matplotlib.backends.backend_agg  # noqa: F401
        import matplotlib.figure  # noqa: F401
    finally:
        worker.join()
    return digest[0] if digest else figure_digest(*parts)


def draw_all(figures: Sequence[tuple[Path, str, Callable[[], object]]], *,
             formats: Sequence[str] | None = None, svg: bool = False,
             n_workers: int | None = None,
             saved: Callable[[object], None] | None = None) -> list[Path]:
    """:func:`draw_or_reuse` for each ``(path, digest, build)``, the figures to draw shared
    between the cores (:func:`ftoc._fork.run_shared`: forked processes that already hold
    the data; ``FTOC_PROCESSES=1`` draws them here).  Each is drawn in :func:`style`;
    ``saved(fig)``, if given, is called with each figure once its files are written, in the
    process that drew it.  Returns the paths of every figure, in order."""
    from ftoc._fork import paused_gc

    with paused_gc():  # (:func:`ftoc._fork.paused_gc`: drawing makes many objects)
        return _draw_all(figures, formats, svg, n_workers, saved)


def _draw_all(figures, formats, svg, n_workers, saved) -> list[Path]:
    from ftoc._fork import run_shared

    found = [up_to_date(path, digest, svg=svg, formats=formats)
             for path, digest, _ in figures]
    todo = [i for i, f in enumerate(found) if f is None]
    if todo:  # imported once, before any fork (0.4 s of CPU, else paid in every process)
        import matplotlib.backends.backend_agg  # noqa: F401
        import matplotlib.figure  # noqa: F401

    def task(i: int) -> Callable[[], list[Path]]:
        path, digest, build = figures[i]

        def draw() -> list[Path]:
            with style():
                fig = build()
                files = save(fig, path, svg=svg, formats=formats, digest=digest)
                if saved is not None:
                    saved(fig)
                return files

        return draw

    for i, files in zip(todo, run_shared([task(i) for i in todo], n_workers), strict=True):
        found[i] = files
    return [p for files in found for p in files]


def _fit_late(ax, t, *ys, frac: float = 0.02) -> None:
    """Fit the y axis to the data after the first ``frac`` of the run (start-up off chart)."""
    sel = t >= t[0] + frac * (t[-1] - t[0])
    vals = np.concatenate([np.asarray(y)[sel] for y in ys])
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return
    lo, hi = float(vals.min()), float(vals.max())
    pad = 0.08 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.1
    ax.set_ylim(lo - pad, hi + pad)


_SIGNAL_LABEL = {"e": "error e{j} (rad)", "u_cmd": "commanded u{j} (" + NM + ")",
                 "u_sat": "saturated u{j} (" + NM + ")", "tau": "applied tau{j} (" + NM + ")",
                 "q": "position q{j} (rad)", "qd": "velocity qd{j} (rad/s)"}


def signals_figure(result, signals: Sequence[str] = ("e", "u_cmd"), *, pyplot: bool = False):
    """One panel per joint and signal (side by side), errors with their bounds and a zoom.

    Returns the figure (drawn in :func:`style`; pyplot-managed with ``pyplot=True``, see
    :func:`new_figure`); :meth:`ftoc.result.Result.plot` saves it.
    """
    from ftoc.export import SIGNAL_INFO

    s = result.signals
    for name in signals:
        if name not in s:
            raise ValueError(f"unknown signal {name!r}; the signals are "
                             f"{', '.join(k for k in s if k != 't')}")
    n = s["q"].shape[1]
    label = str(result.metrics.get("controller", "run"))
    with style():
        fig, axes, spare = joint_grid(n, tuple(signals), pyplot=pyplot)
        banded = False
        for j in range(n):
            for name in signals:
                ax = axes[(j, name)]
                if name == "e":
                    banded |= _error_panel(ax, [(label, result)], j)
                else:
                    lo, hi = envelope(s, name, j)
                    banded |= draw_signal(ax, s["t"], s[name][:, j], lo, hi, color=_CYCLE[0],
                                          lw=0.8, label=label)
                    _fit_late(ax, s["t"], s[name][:, j],
                              *(x for x in (lo, hi) if x is not None))
                unit = SIGNAL_INFO.get(name, ("", ""))[0].replace("N.m", NM)
                ax.set_ylabel(_SIGNAL_LABEL.get(name, name + "{j} (" + unit + ")")
                              .format(j=j + 1))
                ax.set_title(f"joint {j + 1}", loc="left")
        _legend(fig, axes[(0, signals[0])], spare, banded)
        rms = ", ".join(f"{x:.3g}" for x in result.metrics.get("rms", []))
        suptitle(fig, f"{result.scenario.get('name', '')}: {label}, RMS error {rms} rad"
                     .strip(": "))
    return fig


def compare_figure(runs: Sequence[tuple[str, object]], path: str | Path, *,
                   svg: bool = False) -> list[Path]:
    """Overlay several runs: per joint, the errors with the bounds and the applied torques.

    Parameters
    ----------
    runs : sequence of (label, Result)
        At least one run; all with the same number of joints.
    path : str or Path
        Written as ``path.png`` and ``path.pdf`` (and ``.svg``), its suffix replaced.

    Raises
    ------
    ValueError
        If the runs have different numbers of joints.
    """
    ns = {res.signals["q"].shape[1] for _, res in runs}
    if len(ns) != 1:
        detail = ", ".join(f"{lab}: {res.signals['q'].shape[1]}" for lab, res in runs)
        raise ValueError(f"cannot compare runs with different numbers of joints ({detail})")
    n = ns.pop()
    digest = figure_digest("compare_figure", [(label, res.metrics.get("controller"),
                                               res.signals) for label, res in runs])
    with style():
        return draw_or_reuse(path, digest, lambda: _compare(runs, n), svg=svg)


def _compare(runs, n: int):
    """The figure of :func:`compare_figure`."""
    fig, axes, spare = joint_grid(n, ("error", "torque"), panel=(3.3, 1.9))
    banded = False
    for j in range(n):
        banded |= _error_panel(axes[(j, "error")], runs, j)
        axes[(j, "error")].set_title(f"joint {j + 1}: error", loc="left")
        ax = axes[(j, "torque")]
        pairs = list(zip(runs, _run_styles(runs), strict=True))
        t = runs[0][1].signals["t"]
        fit = []
        for (label, res), kw in reversed(pairs):  # the first run drawn last, on top
            s = res.signals
            lo, hi = envelope(s, "tau", j)
            banded |= draw_signal(ax, s["t"], s["tau"][:, j], lo, hi, lw=0.8, label=label,
                                  **kw)
            if len(s["t"]) == len(t):
                fit += [x for x in (s["tau"][:, j], lo, hi) if x is not None]
        ax.set_ylabel(f"applied tau{j + 1} ({NM})")
        ax.set_title(f"joint {j + 1}: applied torque", loc="left")
        _fit_late(ax, t, *fit)
    h, _ = axes[(0, "error")].get_legend_handles_labels()
    _legend(fig, axes[(0, "error")], spare, banded, ncol=min(len(h) + banded, 6))
    suptitle(fig, "Tracking errors with bounds (insets: after the bounds have closed) "
                 "and applied torques")
    return fig
