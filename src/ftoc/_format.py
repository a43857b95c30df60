"""Number formats of the printed tables: one format for every number of one quantity.

A table mixing ``8.940e-03`` and ``0.314`` in one series makes its numbers hard to compare
by eye.  :func:`series_format` picks one format from all the values of a series (a metric's
joints in ``ftoc show``, a metric's quantiles in ``ftoc study show``): fixed point with four
significant digits of the smallest magnitude when every value lies in [1e-3, 1e5),
scientific notation (4 significant digits) otherwise, whole numbers for whole values.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable

__all__ = ["series_format", "format_series", "terminal_safe", "shorten_lists", "one_line"]

#: fixed point is used when every nonzero magnitude lies in [FIXED_LOW, FIXED_HIGH)
FIXED_LOW = 1e-3
FIXED_HIGH = 1e5
#: significant digits of the smallest nonzero magnitude in fixed point, and in scientific
SIGNIFICANT = 4


def _number(v) -> float | None:
    if isinstance(v, bool):
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def _special(x: float) -> str | None:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return None


def series_format(values: Iterable) -> Callable[[object], str]:
    """One formatter for all the numbers of ``values`` (non-numbers are passed through
    ``str``; NaN and infinities print as ``nan``, ``inf``, ``-inf``)."""
    mags = [abs(x) for x in (_number(v) for v in values)
            if x is not None and math.isfinite(x) and x != 0.0]
    whole = all(float(m).is_integer() for m in mags)
    if not mags:
        spec = ".0f"
    elif whole and max(mags) < FIXED_HIGH:
        spec = ".0f"
    elif FIXED_LOW <= min(mags) and max(mags) < FIXED_HIGH:
        decimals = SIGNIFICANT - 1 - math.floor(math.log10(min(mags)))
        spec = f".{max(decimals, 0)}f"
    else:
        spec = f".{SIGNIFICANT - 1}e"

    def fmt(v) -> str:
        x = _number(v)
        if x is None:
            return str(v)
        special = _special(x)
        if special is not None:
            return special
        return format(x, spec)

    return fmt


def format_series(values) -> list[str]:
    """``values`` formatted with their :func:`series_format`."""
    values = list(values)
    fmt = series_format(values)
    return [fmt(v) for v in values]


# --- text for a terminal ---------------------------------------------------------------------
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")
_INNER_LIST = re.compile(r"[\[(]([^\[\]()]*)[\])]")
#: the longest error line printed (characters)
MAX_LINE = 2000


def terminal_safe(text: str, *, keep_newlines: bool = True) -> str:
    """``text`` with every control character but newline and tab (escape sequences, which
    would set a terminal's title or clear its screen) written as ``\\xNN``."""
    out = _CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}", text)
    return out if keep_newlines else out.replace("\n", "\\n")


def shorten_lists(text: str, keep: int = 3, longest: int = 16) -> str:
    """Innermost bracketed lists of more than ``longest`` items cut to their first ``keep``
    items and a count: ``[0.0, 0.1, 0.2, ..., 200000 values]``."""

    def cut(m: re.Match) -> str:
        items = m.group(1).split(",")
        if len(items) <= longest:
            return m.group()
        return (m.group()[0] + ",".join(items[:keep]) + f", ..., {len(items)} values"
                + m.group()[-1])

    return _INNER_LIST.sub(cut, text)


def one_line(text: str, limit: int = MAX_LINE) -> str:
    """An error message for a terminal: on one line, long lists shortened, control
    characters escaped, at most ``limit`` characters."""
    text = terminal_safe(shorten_lists(" ".join(str(text).split())), keep_newlines=False)
    return text if len(text) <= limit else text[: limit - 20] + f"... ({len(text)} characters)"
