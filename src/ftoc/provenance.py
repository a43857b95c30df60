"""Where a result came from: versions, git commit, platform, command line and time.

:func:`provenance` is stored under ``metrics["provenance"]`` of every run (and so in its
``metrics.json``)::

    {"ftoc": "0.1.0", "git_commit": "9718106...", "git_dirty": false, "python": "3.11.9",
     "numpy": "1.26.4", "numba": "0.60.0", "platform": "Linux-6.1-x86_64-with-glibc2.36",
     "command_line": ["ftoc", "simulate", "paper_reproduction", "--out", "run"],
     "timestamp_utc": "2026-12-14T22:30:00Z"}
"""

from __future__ import annotations

import datetime as _dt
import functools
import platform
import subprocess
import sys
from pathlib import Path

__all__ = ["PROVENANCE_KEYS", "provenance", "set_command_line", "version_string"]

#: the keys of :func:`provenance`, in order
PROVENANCE_KEYS = ("ftoc", "git_commit", "git_dirty", "python", "numpy", "numba", "platform",
                   "command_line", "timestamp_utc")

_command_line: list[str] | None = None


def set_command_line(argv: list[str] | None) -> None:
    """Record the command line to report (the CLI calls this; default: ``sys.argv``)."""
    global _command_line
    _command_line = None if argv is None else [str(a) for a in argv]


def _ftoc_version() -> str:
    from ftoc import __version__

    return __version__


def version_string() -> str:
    """``"ftoc 0.1.0 (Python 3.11.9, numpy 1.26.4, numba 0.60.0)"``, for ``--version``."""
    s = _static()
    return f"ftoc {s['ftoc']} (Python {s['python']}, numpy {s['numpy']}, numba {s['numba']})"


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True,
                             timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


@functools.cache
def _static() -> dict:
    import numba
    import numpy

    here = Path(__file__).resolve().parent
    commit = dirty = None
    # only the repository ftoc itself lives in (an editable install or a checkout), never
    # the user's current folder: a wheel in site-packages has no commit
    top = _git(["rev-parse", "--show-toplevel"], here)
    if top is not None and here.is_relative_to(Path(top).resolve()):
        commit = _git(["rev-parse", "HEAD"], here)
        status = _git(["status", "--porcelain", "--untracked-files=no", "--", "src"],
                      Path(top))
        dirty = None if status is None else bool(status)
    return {"ftoc": _ftoc_version(), "git_commit": commit, "git_dirty": dirty,
            "python": platform.python_version(), "numpy": numpy.__version__,
            "numba": numba.__version__, "platform": platform.platform()}


def provenance() -> dict:
    """The provenance of a run made now, in this process (keys :data:`PROVENANCE_KEYS`).

    ``git_commit`` and ``git_dirty`` (uncommitted changes under ``src``) are None when ftoc
    is not run from a git checkout.  The versions and the commit are looked up once per
    process.
    """
    d = dict(_static())
    d["command_line"] = list(_command_line) if _command_line is not None else list(sys.argv)
    d["timestamp_utc"] = (_dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()
                          .replace("+00:00", "Z"))
    return {k: d[k] for k in PROVENANCE_KEYS}
