"""The windows of a callgrind run, read from its dump files (shared by the benchmarks).

The benchmarks switch callgrind's collection on around each measured window with a client
request whose text names the window, fields separated by ``|``
(``CALLGRIND_DUMP_STATS_AT("BC|ftoc|1")``); each window is then its own dump file, whose
``desc: Trigger: Client Request:`` line carries that name and whose ``summary``/``totals``
line its instruction count.
"""

from __future__ import annotations

import glob
import re
from pathlib import Path


def callgrind_windows(pattern: str) -> list[tuple[list[str], int]]:
    """The (name's ``|``-separated fields, instructions) of each dump file matching
    ``pattern`` (a glob) that a named client request wrote, in the files' sorted order."""
    out = []
    for f in sorted(glob.glob(pattern)):
        text = Path(f).read_text(errors="replace")
        m = re.search(r"^desc: Trigger: Client Request: (.*)$", text, re.M)
        s = re.search(r"^(?:summary|totals): (\d+)", text, re.M)
        if m and s and "|" in m.group(1):
            out.append((m.group(1).split("|"), int(s.group(1))))
    return out
