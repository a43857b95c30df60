"""Long records drawn as a figure can show them, nothing hidden (:mod:`ftoc.plots` draws
every figure with these).

* :func:`reduce_rows`: min-max decimation, one bin per pixel column (:func:`pixel_columns`);
* :func:`draw_signal`: a line with the band between its envelopes (``e_min``/``e_max``,
  ``u_cmd_min``/``u_cmd_max``, ``tau_min``/``tau_max``: the extremes between logged samples,
  :data:`ftoc.record.ENVELOPES`), so that a command chattering between logged samples shows
  as a band, not as the one phase the samples caught; :func:`envelope` finds them;
* :func:`draw_band_mean`: a fast-switching signal as its band and its local mean.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["DPI", "DRAW_BINS", "BAND_ALPHA", "BAND_LABEL", "BAND_MIN_WIDTH", "reduce_rows",
           "pixel_columns", "envelope", "draw_signal", "draw_band_mean", "band_handle"]

#: resolution of every PNG (dots per inch)
DPI = 200
#: the most bins of a drawn line (:func:`reduce_rows`): a panel is at most about 1300 pixels
#: wide at :data:`DPI`; :func:`draw_signal` uses one bin per pixel column of its axes (fewer
#: for a narrow panel), drawing the minimum and maximum of each, so nothing is hidden
DRAW_BINS = 1500
#: the band between a signal's envelopes (its colour is the line's)
BAND_ALPHA = 0.3
BAND_LABEL = "min to max between logged samples"
#: a band narrower than this fraction of its line's range is not drawn there (below a pixel
#: of a panel 1.9 in high at :data:`DPI`)
BAND_MIN_WIDTH = 2e-3


def reduce_rows(t, y, lo=None, hi=None, bins: int = DRAW_BINS):
    """What a figure can show of a long record, nothing hidden.

    Rows are grouped into at most ``bins`` bins of consecutive rows; the line keeps, in time
    order, the row of each bin's minimum and of its maximum (min-max decimation); the band
    (``lo``/``hi``, the envelopes) becomes each bin's minimum of ``lo`` and maximum of ``hi``,
    held over the bin.  A record of at most ``2 bins`` rows is returned as it is.

    Returns
    -------
    (t_line, y_line, band)
        ``band`` is ``(t_band, lo_band, hi_band)``, or None without ``lo``/``hi``.
    """
    t = np.asarray(t)
    y = np.asarray(y)
    N = t.shape[0]
    has_band = lo is not None and hi is not None
    if N <= 2 * bins:
        band = (t, np.asarray(lo), np.asarray(hi)) if has_band else None
        return t, y, band
    size = -(-N // bins)
    m = N // size
    cut = m * size
    starts = np.arange(0, N, size)
    yr = y[:cut].reshape(m, size)
    with np.errstate(invalid="ignore"):
        imin = np.argmin(yr, axis=1) + starts[:m]
        imax = np.argmax(yr, axis=1) + starts[:m]
    if cut < N:  # the last, shorter bin
        tail = y[cut:]
        imin = np.append(imin, cut + int(np.argmin(tail)))
        imax = np.append(imax, cut + int(np.argmax(tail)))
    idx = np.stack([np.minimum(imin, imax), np.maximum(imin, imax)], axis=1).reshape(-1)
    band = None
    if has_band:
        lo_b = np.minimum.reduceat(np.asarray(lo), starts)
        hi_b = np.maximum.reduceat(np.asarray(hi), starts)
        ends = np.minimum(starts + size - 1, N - 1)
        band = (np.stack([t[starts], t[ends]], axis=1).reshape(-1), np.repeat(lo_b, 2),
                np.repeat(hi_b, 2))
    return t[idx], y[idx], band


def pixel_columns(ax) -> int:
    """The pixel columns of ``ax`` at :data:`DPI` (at most :data:`DRAW_BINS`, at least 100):
    the bins of a line that a figure can show (an inset's own width, from its locator)."""
    try:
        locator = ax.get_axes_locator()
        box = locator(ax, None) if locator is not None else ax.get_position()
        width = box.width * ax.get_figure(root=True).get_figwidth() * DPI
    except (AttributeError, TypeError, ValueError):  # an axes of another kind
        return DRAW_BINS
    return int(min(DRAW_BINS, max(100, math.ceil(width))))


def envelope(signals: dict, name: str, j: int):
    """The envelopes (lo, hi) of signal ``name``, joint ``j``, or (None, None) when the run
    has none (runs saved before envelopes were recorded, signals without one)."""
    lo, hi = signals.get(f"{name}_min"), signals.get(f"{name}_max")
    if lo is None or hi is None:
        return None, None
    return lo[:, j], hi[:, j]


def draw_signal(ax, t, y, lo=None, hi=None, *, scale: float = 1.0, band: bool = True,
                semilog_floor: float | None = None, **kw) -> bool:
    """Draw ``y`` (times ``scale``) against ``t`` reduced to what the figure shows
    (:func:`reduce_rows`), with the band between ``lo`` and ``hi`` in the line's colour.

    ``semilog_floor``: draw ``|y|`` on a log axis, floored there (the band becomes the range
    of |y| over each interval: from 0 when it crosses zero).
    Returns True when a band was drawn (where it is wider than :data:`BAND_MIN_WIDTH` of the
    line's range).
    """
    y = scale * np.asarray(y)
    if lo is not None and hi is not None:
        lo = scale * np.asarray(lo)
        hi = scale * np.asarray(hi)
        if semilog_floor is not None:
            crosses = (lo <= 0.0) & (hi >= 0.0)
            lo, hi = (np.where(crosses, 0.0, np.minimum(np.abs(lo), np.abs(hi))),
                      np.maximum(np.abs(lo), np.abs(hi)))
    if semilog_floor is not None:
        y = np.maximum(np.abs(y), semilog_floor)
    tl, yl, bd = reduce_rows(t, y, lo if band else None, hi if band else None,
                             bins=pixel_columns(ax))
    line, = (ax.semilogy if semilog_floor is not None else ax.plot)(tl, yl, **kw)
    if bd is None:
        return False
    tb, lob, hib = bd
    if semilog_floor is not None:
        lob, hib = np.maximum(lob, semilog_floor), np.maximum(hib, semilog_floor)
        lo_v, hi_v, y_v = np.log10(lob), np.log10(hib), np.log10(yl)
    else:
        lo_v, hi_v, y_v = lob, hib, yl
    # what the figure can show: the band where it is wider than about a pixel of the line's
    # range (BAND_MIN_WIDTH); elsewhere the line covers it
    finite = np.isfinite(y_v)
    span = float(np.ptp(y_v[finite])) if finite.any() else 0.0
    with np.errstate(invalid="ignore"):
        wide = (hi_v - lo_v) > BAND_MIN_WIDTH * span if span > 0 else hi_v > lo_v
    if not wide.any():
        return False  # nothing between the samples that the figure could show
    # one polygon: where the band is too narrow to show, it closes onto its middle (zero
    # area, nothing drawn) instead of being cut out with ``where=``, which made one polygon
    # per stretch (a quarter of a figure's drawing time for a band that comes and goes)
    if not wide.all():
        mid = (np.sqrt(lob * hib) if semilog_floor is not None else 0.5 * (lob + hib))
        lob, hib = np.where(wide, lob, mid), np.where(wide, hib, mid)
    ax.fill_between(tb, lob, hib, color=line.get_color(), alpha=BAND_ALPHA, lw=0,
                    label="_nolegend_", zorder=line.get_zorder() - 0.1)
    return True


def draw_band_mean(ax, t, y, width: float, lo=None, hi=None, *, scale: float = 1.0,
                   **kw) -> None:
    """A fast-switching signal as a band and its local mean: ``y`` (times ``scale``) is cut
    into consecutive windows of ``width`` seconds; each window's minimum to maximum is a
    translucent band (:data:`BAND_ALPHA`) and its mean a line in the same colour, so that a
    limit cycle faster than the figure's pixels shows its amplitude and its slow content
    instead of a solid block.  ``lo``, ``hi`` (the signal's envelopes between logged rows,
    optional) widen the band to their range.  ``kw`` styles the line (``label`` names
    it)."""
    t = np.asarray(t, dtype=float)
    y = scale * np.asarray(y, dtype=float)
    lo = y if lo is None else scale * np.asarray(lo, dtype=float)
    hi = y if hi is None else scale * np.asarray(hi, dtype=float)
    if t.shape[0] < 2:
        ax.plot(t, y, **kw)
        return
    edges = np.arange(t[0], t[-1] + width, width)
    starts = np.unique(np.searchsorted(t, edges[:-1]))
    starts = starts[starts < t.shape[0]]
    counts = np.diff(np.append(starts, t.shape[0]))
    mean = np.add.reduceat(y, starts) / counts
    lo = np.minimum.reduceat(np.minimum(lo, y), starts)
    hi = np.maximum.reduceat(np.maximum(hi, y), starts)
    tm = t[starts] + 0.5 * width
    line, = ax.plot(tm, mean, **kw)
    tb = np.stack([t[starts], np.append(t[starts[1:]], t[-1])], axis=1).reshape(-1)
    ax.fill_between(tb, np.repeat(lo, 2), np.repeat(hi, 2), color=line.get_color(),
                    alpha=BAND_ALPHA, lw=0, label="_nolegend_", zorder=line.get_zorder() - 0.1)


def band_handle():
    """A legend entry for the bands of :func:`draw_signal`."""
    from matplotlib.patches import Patch

    return Patch(facecolor="0.55", alpha=BAND_ALPHA + 0.1, lw=0, label=BAND_LABEL)
