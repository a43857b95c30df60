"""The study's record: an embedded SQLite database ``study.sqlite`` (WAL) in the output folder.

Tables:

- ``meta(key, value)``: the study definition (``study``, JSON, with the base scenario
  embedded), its ``fingerprint``, the ``versions`` of ftoc and its main dependencies, the
  study file's text and the creation time;
- ``cells(idx, label, params)``: the grid cells;
- ``points(idx, phase, cell, sample, params, status, status_code, metrics, wall_time,
  loop_time, error, worker, attempts, finished_at, signals, truncated)``: one row per point;
  ``truncated`` is 1 for a point that stopped at its first violation (``study.stop_on``; its
  metrics are then truncated, :func:`ftoc.result.truncate`), 0 for a whole run (NULL in a
  store written before the column existed, which a writer adds).

``status`` is ``pending`` until the point has run, then ``ok``, ``diverged`` (the run stopped
on numerical trouble; ``error`` holds the reason) or ``error`` (it raised; ``error`` holds
the exception).  Each finished point is committed on its own (``synchronous = NORMAL`` in WAL
mode: a commit survives a crash of the process).

One writer, many readers.  The process that runs the study (``study run``, ``tune``) holds
an exclusive ``fcntl.flock`` on ``DIR/.ftoc.lock`` (:func:`lock_out_dir`); a second run into
the same folder is refused at once, naming the holder's PID.  It checks before each commit
that ``study.sqlite`` is still the file it opened (a store deleted or replaced during the
run stops it).  Readers (``study show``, ``export``, ``plot``: :meth:`StudyStore.open_read`)
open the file read-only (a ``mode=ro`` URI while a write-ahead log is beside it; otherwise,
and on a read-only folder, ``immutable=1``, so that no ``-wal``/``-shm`` file is made), change
nothing (no journal mode, no table, no file), and refuse a file that is not a ftoc store, or is
damaged, with one line naming the file.  Every SQLite error becomes a :class:`StudyError`
naming the file and what to do (a full disk, a damaged file, a read-only folder).
"""

from __future__ import annotations

import fcntl
import json
import os
import sqlite3
import time
import urllib.parse
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ftoc._files import temporary_beside
from ftoc.studies.spec import StudyError, StudySpec
from ftoc.studies.study import study_from_dict

__all__ = ["StudyStore", "STORE_NAME", "LOCK_NAME", "versions", "check_out_dir",
           "lock_out_dir", "store_error"]

STORE_NAME = "study.sqlite"
#: the lock file of the one process that writes a study folder
LOCK_NAME = ".ftoc.lock"
#: the columns a store must have to be read (later versions may add more)
_REQUIRED = {"meta": {"key", "value"}, "cells": {"idx", "label", "params"},
             "points": {"idx", "phase", "cell", "sample", "params", "status", "status_code",
                        "metrics", "wall_time", "loop_time", "error", "worker", "attempts",
                        "finished_at"}}
_SQLITE_MAGIC = b"SQLite format 3\x00"
_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS cells (idx INTEGER PRIMARY KEY, label TEXT NOT NULL,
                                  params TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS points (
    idx INTEGER PRIMARY KEY, phase TEXT NOT NULL, cell INTEGER NOT NULL,
    sample INTEGER NOT NULL, params TEXT NOT NULL, status TEXT NOT NULL DEFAULT 'pending',
    status_code INTEGER, metrics TEXT, wall_time REAL, loop_time REAL, error TEXT,
    worker TEXT, attempts INTEGER NOT NULL DEFAULT 0, finished_at REAL, signals BLOB,
    truncated INTEGER);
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
    """Raise :class:`StudyError` if ``out`` cannot hold the study (a file, a dangling link,
    not writable)."""
    if out.is_symlink() and not out.exists():
        raise StudyError(f"--out {out}: a symbolic link to {os.readlink(out)}, which does not "
                         f"exist")
    if out.exists() and not out.is_dir():
        raise StudyError(f"--out {out}: is a file, not a folder")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise StudyError(f"--out {out}: folder {parent} is not writable")


@contextmanager
def lock_out_dir(out: str | Path) -> Iterator[Path]:
    """Hold the exclusive lock of the study folder ``out`` (created if needed) while the
    block runs: ``fcntl.flock`` on ``out/.ftoc.lock``, which records the holder's PID.

    Raises
    ------
    StudyError
        Another process holds it (naming its PID), or the folder cannot be written.
    """
    out = Path(out)
    check_out_dir(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise StudyError(f"--out {out}: cannot write there ({err.strerror or err})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise StudyError(f"--out {out}: another run is writing this folder (PID {holder}, "
                             f"lock {out / LOCK_NAME}); wait for it to end, or choose another "
                             f"--out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield out
    finally:
        os.close(fd)  # releases the lock; the file stays (deleting it would race a new holder)


def store_error(path: str | Path, err: sqlite3.Error) -> StudyError:
    """The named error of an SQLite failure on the store ``path``: what is wrong and what to
    do, on one line."""
    msg = " ".join(str(err).split()) or type(err).__name__
    low = msg.lower()
    if "disk is full" in low or "database or disk is full" in low:
        text = (f"the disk is full ({msg}); every point committed before is kept: free some "
                f"space and run again with --resume")
    elif "malformed" in low or "not a database" in low or "file is encrypted" in low:
        text = (f"damaged store ({msg}); it is not readable as a ftoc study: run the study "
                f"again into a new --out")
    elif "readonly" in low or "read-only" in low:
        text = f"cannot write the store ({msg}): the file or its folder is read-only"
    elif "unable to open" in low:
        text = f"cannot open the store ({msg}): check that the file and its folder exist"
    elif "locked" in low or "busy" in low:
        text = f"the store is locked by another process ({msg}); try again when it is done"
    else:
        text = f"SQLite error ({type(err).__name__}: {msg})"
    return StudyError(f"{path}: {text}")


class _Cursor:
    """An ``sqlite3.Cursor`` whose failures are :func:`store_error`'s named errors."""

    def __init__(self, cur: sqlite3.Cursor, path: Path):
        self._cur = cur
        self._path = path

    @property
    def description(self):
        return self._cur.description

    def fetchone(self):
        try:
            return self._cur.fetchone()
        except sqlite3.Error as err:
            raise store_error(self._path, err) from None

    def fetchall(self):
        try:
            return self._cur.fetchall()
        except sqlite3.Error as err:
            raise store_error(self._path, err) from None

    def __iter__(self):
        return iter(self.fetchall())


class _Connection:
    """An ``sqlite3.Connection`` whose failures are :func:`store_error`'s named errors (the
    store's callers use ``execute``, ``executemany`` and ``with conn:`` transactions)."""

    def __init__(self, conn: sqlite3.Connection, path: Path):
        self._conn = conn
        self._path = path

    def execute(self, sql: str, params: Any = ()) -> _Cursor:
        try:
            return _Cursor(self._conn.execute(sql, params), self._path)
        except sqlite3.Error as err:
            raise store_error(self._path, err) from None

    def executemany(self, sql: str, rows: Iterable) -> _Cursor:
        try:
            return _Cursor(self._conn.executemany(sql, rows), self._path)
        except sqlite3.Error as err:
            raise store_error(self._path, err) from None

    def executescript(self, sql: str) -> None:
        try:
            self._conn.executescript(sql)
        except sqlite3.Error as err:
            raise store_error(self._path, err) from None

    def __enter__(self) -> _Connection:
        self._conn.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        try:
            self._conn.__exit__(*exc)
        except sqlite3.Error as err:
            raise store_error(self._path, err) from None

    def close(self) -> None:
        try:
            self._conn.close()
        except sqlite3.Error:  # closing is best effort: what was committed is in the file
            pass


def _dumps(obj: Any) -> str:
    return json.dumps(obj, allow_nan=True)


def _loads(text: Any, where: str) -> Any:
    """``json.loads`` of a stored column; a :class:`StudyError` naming ``where``."""
    try:
        return json.loads(text)
    except (TypeError, ValueError) as err:
        raise StudyError(f"{where}: not valid JSON ({err}); the store is damaged") from None


class StudyStore:
    """A study's SQLite store (see the module docstring).

    Parameters
    ----------
    path : path
        The ``study.sqlite`` file, or its folder.
    """

    def __init__(self, path: str | Path, *, readonly: bool = False):
        p = Path(path)
        self.path = p / STORE_NAME if p.is_dir() or p.suffix != ".sqlite" else p
        self.readonly = readonly
        self._identity: tuple[int, int] | None = None
        self._spec_cache: tuple[str, StudySpec] | None = None  # (stored text, its spec)
        if readonly:
            self.conn = _Connection(self._connect_ro(), self.path)
            return
        try:
            raw = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        except sqlite3.Error as err:
            raise store_error(self.path, err) from None
        self.conn = _Connection(raw, self.path)
        try:
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA synchronous=NORMAL")
            self.conn.executescript(_SCHEMA)
            if "truncated" not in self._columns():  # a store of an older version
                self.conn.execute("ALTER TABLE points ADD COLUMN truncated INTEGER")
            st = os.stat(self.path)
        except BaseException:
            self.conn.close()
            raise
        self._identity = (st.st_dev, st.st_ino)

    def _connect_ro(self) -> sqlite3.Connection:
        """A read-only connection (``mode=ro``; ``immutable=1`` where SQLite cannot make
        the WAL index file: a read-only folder), after checking the file's header."""
        path = self.path
        try:
            with open(path, "rb") as fh:
                head = fh.read(len(_SQLITE_MAGIC))
        except OSError as err:
            raise StudyError(f"{path}: cannot read it ({err.strerror or err})") from None
        if not head:
            raise StudyError(f"{path}: an empty file, not a ftoc study store")
        if head != _SQLITE_MAGIC:
            raise StudyError(f"{path}: not an SQLite database, so not a ftoc study store")
        uri = "file:" + urllib.parse.quote(str(path.resolve()))
        last: sqlite3.Error | None = None
        # no write-ahead log beside the file: no writer has it open (a writer keeps its log
        # until it closes), so the file is read as it is, and SQLite makes no -wal/-shm
        # files; with a log (a run in progress, or one killed), its committed points are read
        live = Path(f"{path}-wal").exists()
        for query in ("?mode=ro", "?mode=ro&immutable=1"):
            if query == "?mode=ro" and not live:
                continue
            if live and query.endswith("immutable=1") and os.access(path.parent, os.W_OK):
                break  # a writable folder: a failure is not the missing WAL index
            try:
                conn = sqlite3.connect(uri + query, uri=True, timeout=30.0,
                                       isolation_level=None)
                conn.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
                return conn
            except sqlite3.Error as err:
                last = err
        assert last is not None
        raise store_error(path, last) from None

    def _columns(self) -> set[str]:
        """The columns of the ``points`` table."""
        return {r[1] for r in self.conn.execute("PRAGMA table_info(points)").fetchall()}

    @classmethod
    def open_read(cls, path: str | Path) -> StudyStore:
        """Open a store for reading only, and check that it is a ftoc study store.

        Raises
        ------
        StudyError
            One line naming the file: not an SQLite file, empty, damaged, another program's
            database, tables or columns missing, the study definition missing or not JSON.
        """
        store = cls(path, readonly=True)
        try:
            store.check()
        except BaseException:
            store.close()
            raise
        return store

    def check(self) -> None:
        """Raise :class:`StudyError` (naming the file) unless this is a readable ftoc store:
        the three tables with their columns, an integrity check of the pages, and the study
        definition in ``meta``."""
        for table, cols in _REQUIRED.items():
            have = {r[1] for r in self.conn.execute(f"PRAGMA table_info({table})").fetchall()}
            if not have:
                raise StudyError(f"{self.path}: not a ftoc study store (no table '{table}')")
            if not cols <= have:
                raise StudyError(f"{self.path}: not a ftoc study store (table '{table}' lacks "
                                 f"{', '.join(sorted(cols - have))})")
        bad = self.conn.execute("PRAGMA quick_check(1)").fetchone()
        if bad is None or bad[0] != "ok":
            raise StudyError(f"{self.path}: damaged store ({bad[0] if bad else 'no answer'} "
                             f"from SQLite's quick_check); run the study again into a new "
                             f"--out")
        for key in ("study", "fingerprint"):
            if self.meta(key) is None:
                raise StudyError(f"{self.path}: not a ftoc study store (no meta '{key}')")
        _loads(self.meta("study"), f"{self.path}: meta 'study'")

    def check_identity(self) -> None:
        """Raise :class:`StudyError` if the store's file was deleted or replaced since it
        was opened (the writer's check before each commit)."""
        if self._identity is None:
            return
        try:
            st = os.stat(self.path)
        except OSError:
            st = None
        if st is None or (st.st_dev, st.st_ino) != self._identity:
            raise StudyError(f"{self.path}: the store was deleted or replaced while this run "
                             f"wrote to it; the run stops (its points since then are lost); "
                             f"run again with --resume on the new store, or into a new --out")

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
        if not db.exists():
            cls._create(db, spec, study_text)
        else:  # --resume: a file that is not a whole ftoc store is refused, not changed
            cls.open_read(db).close()
        store = cls(db)
        old = store.meta("fingerprint")
        if old is not None and old != spec.fingerprint():
            store.close()
            raise StudyError(f"{db}: --resume with a different study definition (stored "
                             f"fingerprint {old}, this study {spec.fingerprint()}; the "
                             f"definition includes the metrics recorded, so a store of an "
                             f"older ftoc version differs too): run it into a new --out")
        if old is None:  # a store of an older version, created empty
            store._write_meta(spec, study_text)
        store.set_meta("versions_last_run", _dumps(versions()))
        return store

    @classmethod
    def _create(cls, db: Path, spec: StudySpec, study_text: str | None) -> None:
        """Write a new store with its tables and ``meta`` under a temporary name, then
        rename it to ``db`` (:func:`ftoc._files.temporary_beside`): a reader finds a whole
        store or none (never an empty file)."""
        with temporary_beside(db, suffix=".sqlite") as tmp:
            try:
                store = cls(tmp)
                try:
                    store._write_meta(spec, study_text)
                finally:
                    store.close()  # the last connection: the WAL is checkpointed into the file
            finally:
                for side in (Path(f"{tmp}-wal"), Path(f"{tmp}-shm")):
                    side.unlink(missing_ok=True)

    def _write_meta(self, spec: StudySpec, study_text: str | None) -> None:
        with self.conn:
            self.conn.execute("BEGIN")
            for key, value in (("study", _dumps(spec.to_dict())),
                               ("fingerprint", spec.fingerprint()),
                               ("versions", _dumps(versions())),
                               ("study_file", study_text or ""),
                               ("created", time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                         time.gmtime()))):
                self.conn.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value))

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
        """The stored study definition (parsed and checked once per open store: the report
        asks for it once per cell, and checking a study builds every point)."""
        text = self.meta("study")
        if text is None:
            raise StudyError(f"{self.path}: not a study store (no definition)")
        cached = self._spec_cache
        if cached is not None and cached[0] == text:
            return cached[1]
        spec = self._parse_spec(text)
        self._spec_cache = (text, spec)
        return spec

    def _parse_spec(self, text: str) -> StudySpec:
        doc = _loads(text, f"{self.path}: meta 'study'")
        if not isinstance(doc, dict):
            raise StudyError(f"{self.path}: meta 'study' is not a study definition")
        try:
            return study_from_dict(doc)
        except StudyError as err:
            raise StudyError(f"{self.path}: meta 'study': {err}") from None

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
        return [(i, _loads(p, f"{self.path}: point {i}, column params")) for i, p in rows]

    def get(self, index: int) -> dict | None:
        """The row of point ``index`` as a dict (``None`` if absent)."""
        cur = self.conn.execute("SELECT * FROM points WHERE idx = ?", (index,))
        row = cur.fetchone()
        if row is None:
            return None
        return self._row(cur.description, row)

    def record(self, index: int, outcome: Mapping) -> None:
        """Store a point's outcome (from :func:`ftoc.studies.outcome.run_point`), committed
        (after checking that the file is still the one opened: :meth:`check_identity`)."""
        self.record_many([(index, outcome)])

    def record_many(self, outcomes: Sequence[tuple[int, Mapping]]) -> None:
        """Store ``(index, outcome)`` pairs (a group's points) in one transaction: every one
        is committed, or none (after :meth:`check_identity`)."""
        self.check_identity()
        now = time.time()
        rows = [(o["status"], o.get("status_code"),
                 None if o.get("metrics") is None else _dumps(o["metrics"]),
                 o.get("wall_time"), o.get("loop_time"), o.get("error"), o.get("worker"), now,
                 o.get("signals"),
                 None if o.get("metrics") is None else int(bool(o.get("truncated"))),
                 int(index)) for index, o in outcomes]
        sql = ("UPDATE points SET status = ?, status_code = ?, metrics = ?, wall_time = ?, "
               "loop_time = ?, error = ?, worker = ?, attempts = attempts + 1, "
               "finished_at = ?, signals = ?, truncated = ? WHERE idx = ?")
        if len(rows) == 1:  # (autocommit: one statement is its own transaction)
            self.conn.execute(sql, rows[0])
            return
        with self.conn:
            self.conn.execute("BEGIN")
            self.conn.executemany(sql, rows)

    def counts(self) -> dict[str, int]:
        """Number of points per status."""
        return dict(self.conn.execute("SELECT status, COUNT(*) FROM points GROUP BY status"))

    def _row(self, description, row) -> dict:
        d = {col[0]: v for col, v in zip(description, row, strict=True)}
        where = f"{self.path}: point {d.get('idx')}, column"
        d["params"] = _loads(d["params"], f"{where} params")
        d["metrics"] = None if d["metrics"] is None else _loads(d["metrics"], f"{where} metrics")
        if not isinstance(d["params"], dict):
            raise StudyError(f"{where} params: not a table of parameters; the store is damaged")
        if d["metrics"] is not None and not isinstance(d["metrics"], dict):
            raise StudyError(f"{where} metrics: not a table of metrics; the store is damaged")
        return d

    def rows(self, *, signals: bool = False) -> list[dict]:
        """Every point, by index (``signals``: with the stored signal blob)."""
        cols = "*" if signals else ("idx, phase, cell, sample, params, status, status_code, "
                                    "metrics, wall_time, loop_time, error, worker, attempts, "
                                    "finished_at" + (", truncated" if "truncated" in
                                                     self._columns() else ""))
        cur = self.conn.execute(f"SELECT {cols} FROM points ORDER BY idx")
        rows = [self._row(cur.description, r) for r in cur.fetchall()]
        for r in rows:
            r.setdefault("truncated", None)  # (a store older than the column)
        return rows

    def cells(self) -> dict[int, dict]:
        """``{cell index: {"label": ..., "axes": ...}}``."""
        return {i: {"label": lab, "axes": _loads(p, f"{self.path}: cell {i}, column params")}
                for i, lab, p in self.conn.execute("SELECT idx, label, params FROM cells "
                                                   "ORDER BY idx")}

