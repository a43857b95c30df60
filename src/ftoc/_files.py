"""Low-level file helpers of the data-out and figure modules (below :mod:`ftoc.result`).

:func:`atomic_write` writes a file through a temporary name in the same folder and a rename,
so that a reader never sees half a file; :func:`json_safe` makes metrics JSON-safe (numpy
scalars to Python, non-finite floats to the strings ``"inf"``/``"-inf"``/``"nan"``), as
``metrics.json`` writes them.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ["atomic_write", "json_safe"]


def atomic_write(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; create the folder if needed; return the path.

    The file gets the permissions of the umask, as :func:`ftoc.result.atomic_write_bytes`
    gives the run's own files (which also holds signals over the rename).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.ftoc-tmp-{os.getpid()}-",
                               suffix=".tmp")
    mask = os.umask(0)
    os.umask(mask)
    os.fchmod(fd, 0o666 & ~mask)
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
    return path


def json_safe(obj):
    """A JSON-safe copy of ``obj`` (dicts, lists, numpy values; non-finite floats as text)."""
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.integer | np.bool_):
        return obj.item()
    if isinstance(obj, float | np.floating):
        f = float(obj)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return f
    return obj
