"""Processes of a session, read from /proc: the tests' own view of what a run left behind
(independent of ftoc's clean-up, which they check)."""

from __future__ import annotations

from pathlib import Path


def session_procs(sid: int) -> list[int]:
    """Live (not zombie) processes of session ``sid``."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            if int(fields[3]) == sid and fields[0] != "Z":
                out.append(int(d.name))
    return out
