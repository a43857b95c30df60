"""The study's record: an embedded SQLite database ``study.sqlite`` (WAL) in the output folder.

Tables:

- ``meta(key, value)``: the study definition (``study``, JSON, with the base scenario
  embedded), its ``fingerprint``, the ``versions`` of ftoc and its main dependencies, the
  study file's text and the creation time;
- ``cells(idx, label, params)``: the grid cells;
- ``points(idx, phase, cell, sample, params, status, status_code, metrics, wall_time,
  loop_time, error, worker, attempts, finished_at, signals)``: one row per point.

``status`` is ``pending`` until the point has run, then ``ok``, ``diverged`` (the run stopped
on numerical trouble; ``error`` holds the reason) or ``error`` (it raised; ``error`` holds
the exception).  Each finished point is committed on its own (``synchronous = NORMAL`` in WAL
mode: a commit survives a crash of the process).  Only the process that runs the study
writes; readers (``study show``) may read while it runs.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ftoc.studies.spec import StudyError, StudySpec
from ftoc.studies.study import study_from_dict

__all__ = ["StudyStore", "STORE_NAME", "versions", "check_out_dir"]

STORE_NAME = "study.sqlite"
_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS cells (idx INTEGER PRIMARY KEY, label TEXT NOT NULL,
                                  params TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS points (
    idx INTEGER PRIMARY KEY, phase TEXT NOT NULL, cell INTEGER NOT NULL,
    sample INTEGER NOT NULL, params TEXT NOT NULL, status TEXT NOT NULL DEFAULT 'pending',
    status_code INTEGER, metrics TEXT, wall_time REAL, loop_time REAL, error TEXT,
    worker TEXT, attempts INTEGER NOT NULL DEFAULT 0, finished_at REAL, signals BLOB);
CREATE INDEX IF NOT EXISTS points_status ON points (status);
"""


def versions() -> dict[str, str]:
    """The versions of Python, ftoc and its main dependencies (those installed)."""
    import platform
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in ("ftoc", "numpy", "scipy", "numba", "distributed", "dask", "cma", "pandas",
                 "pyarrow"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    import ftoc

    out.setdefault("ftoc", getattr(ftoc, "__version__", "?"))
    return out


def check_out_dir(out: Path) -> None:
    """Raise :class:`StudyError` if ``out`` cannot hold the study (a file, not writable)."""
    if out.exists() and not out.is_dir():
        raise StudyError(f"--out {out}: is a file, not a folder")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise StudyError(f"--out {out}: folder {parent} is not writable")


def _dumps(obj: Any) -> str:
    return json.dumps(obj, allow_nan=True)


class StudyStore:
    """A study's SQLite store (see the module docstring).

    Parameters
    ----------
    path : path
        The ``study.sqlite`` file, or its folder.
    """

    def __init__(self, path: str | Path):
        p = Path(path)
        self.path = p / STORE_NAME if p.is_dir() or p.suffix != ".sqlite" else p
        self.conn = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        self.conn.execute("PRAGMA journal_mode=WAL")
        self.conn.execute("PRAGMA synchronous=NORMAL")
        self.conn.executescript(_SCHEMA)

    # -- creation -------------------------------------------------------------------------
    @classmethod
    def open_for_run(cls, out_dir: str | Path, spec: StudySpec, *, resume: bool,
                     study_text: str | None = None) -> StudyStore:
        """Create the store of ``spec`` in ``out_dir``, or reopen it with ``resume``.

        Raises
        ------
        StudyError
            ``out_dir`` is a file or not writable; it already holds a study and ``resume`` is
            not set; ``resume`` is set and the stored study differs from ``spec``.
        """
        out = Path(out_dir)
        check_out_dir(out)
        db = out / STORE_NAME
        if db.exists() and not resume:
            raise StudyError(f"{db} already exists: pass --resume to continue that study, or "
                             f"choose another --out")
        out.mkdir(parents=True, exist_ok=True)
        store = cls(db)
        old = store.meta("fingerprint")
        if old is not None and old != spec.fingerprint():
            store.close()
            raise StudyError(f"{db}: --resume with a different study definition (stored "
                             f"fingerprint {old}, this study {spec.fingerprint()})")
        if old is None:
            with store.conn:
                store.conn.execute("BEGIN")
                for key, value in (("study", _dumps(spec.to_dict())),
                                   ("fingerprint", spec.fingerprint()),
                                   ("versions", _dumps(versions())),
                                   ("study_file", study_text or ""),
                                   ("created", time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                             time.gmtime()))):
                    store.conn.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                                       (key, value))
        store.set_meta("versions_last_run", _dumps(versions()))
        return store

    def close(self) -> None:
        """Close the connection."""
        self.conn.close()

    def __enter__(self) -> StudyStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- meta -----------------------------------------------------------------------------
    def meta(self, key: str) -> str | None:
        """A ``meta`` entry, or ``None``."""
        row = self.conn.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else row[0]

    def set_meta(self, key: str, value: str) -> None:
        """Set a ``meta`` entry (committed)."""
        self.conn.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value))

    def spec(self) -> StudySpec:
        """The stored study definition."""
        text = self.meta("study")
        if text is None:
            raise StudyError(f"{self.path}: not a study store (no definition)")
        return study_from_dict(json.loads(text))

    # -- points ---------------------------------------------------------------------------
    def add_cells(self, cells: Iterable) -> None:
        """Record the grid cells (once)."""
        with self.conn:
            self.conn.execute("BEGIN")
            self.conn.executemany("INSERT OR IGNORE INTO cells VALUES (?, ?, ?)",
                                  [(c.index, c.label, _dumps(c.axes)) for c in cells])

    def add_points(self, points: Iterable, chunk: int = 10000) -> None:
        """Insert points as ``pending`` (those already stored are kept as they are)."""
        rows: list[tuple] = []

        def flush():
            with self.conn:
                self.conn.execute("BEGIN")
                self.conn.executemany(
                    "INSERT OR IGNORE INTO points (idx, phase, cell, sample, params) "
                    "VALUES (?, ?, ?, ?, ?)", rows)
            rows.clear()

        for p in points:
            rows.append((p.index, p.phase, p.cell, p.sample, _dumps(p.params)))
            if len(rows) >= chunk:
                flush()
        if rows:
            flush()

    def pending(self) -> list[tuple[int, dict]]:
        """``(index, params)`` of every point not yet run, by index."""
        rows = self.conn.execute("SELECT idx, params FROM points WHERE status = 'pending' "
                                 "ORDER BY idx").fetchall()
        return [(i, json.loads(p)) for i, p in rows]

    def get(self, index: int) -> dict | None:
        """The row of point ``index`` as a dict (``None`` if absent)."""
        cur = self.conn.execute("SELECT * FROM points WHERE idx = ?", (index,))
        row = cur.fetchone()
        if row is None:
            return None
        return self._row(cur.description, row)

    def record(self, index: int, outcome: Mapping) -> None:
        """Store a point's outcome (from :func:`ftoc.studies.execute.run_point`), committed."""
        self.conn.execute(
            "UPDATE points SET status = ?, status_code = ?, metrics = ?, wall_time = ?, "
            "loop_time = ?, error = ?, worker = ?, attempts = attempts + 1, finished_at = ?, "
            "signals = ? WHERE idx = ?",
            (outcome["status"], outcome.get("status_code"),
             None if outcome.get("metrics") is None else _dumps(outcome["metrics"]),
             outcome.get("wall_time"), outcome.get("loop_time"), outcome.get("error"),
             outcome.get("worker"), time.time(), outcome.get("signals"), int(index)))

    def counts(self) -> dict[str, int]:
        """Number of points per status."""
        return dict(self.conn.execute("SELECT status, COUNT(*) FROM points GROUP BY status"))

    @staticmethod
    def _row(description, row) -> dict:
        d = {col[0]: v for col, v in zip(description, row, strict=True)}
        d["params"] = json.loads(d["params"])
        d["metrics"] = None if d["metrics"] is None else json.loads(d["metrics"])
        return d

    def rows(self, *, signals: bool = False) -> list[dict]:
        """Every point, by index (``signals``: with the stored signal blob)."""
        cols = "*" if signals else ("idx, phase, cell, sample, params, status, status_code, "
                                    "metrics, wall_time, loop_time, error, worker, attempts, "
                                    "finished_at")
        cur = self.conn.execute(f"SELECT {cols} FROM points ORDER BY idx")
        return [self._row(cur.description, r) for r in cur.fetchall()]

    def cells(self) -> dict[int, dict]:
        """``{cell index: {"label": ..., "axes": ...}}``."""
        return {i: {"label": lab, "axes": json.loads(p)}
                for i, lab, p in self.conn.execute("SELECT * FROM cells ORDER BY idx")}

