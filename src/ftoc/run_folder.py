"""A saved run's folder: written as one unit, read and checked as one.

A saved run is a folder holding ``signals.npz`` (every logged signal, see
:data:`ftoc.record.SIGNALS`) and ``metrics.json`` (metrics plus the scenario's full parameter
set, :mod:`ftoc.metrics_schema`), written as one unit by :func:`save_run` through
:func:`ftoc._files.new_folder`: both files go into a temporary folder next to the target
(``.NAME.ftoc-tmp-PID-TOKEN``), which is then renamed into place; an existing run is first
renamed aside (``.NAME.ftoc-old-PID-TOKEN``) and deleted only once the new one is in place.
Both files carry the same ``run_id`` (``signals.npz`` as its zip archive comment, which
``np.load`` ignores), so a reader (:func:`load_run`, :func:`inspect_run`, ``ftoc show``) can
prove they belong together.  Folders named ``.*.ftoc-tmp-*`` / ``.*.ftoc-old-*`` are
leftovers of a writer that was killed (SIGKILL, power loss): always safe to delete, removed
by the next save into the same parent folder, and never read.  See ``docs/reliability.md``.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import secrets
import tokenize
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from ftoc import _files
from ftoc._critical import signals_held
from ftoc._files import json_safe, new_folder
from ftoc.errors import OutputError, ResultError
from ftoc.metrics_schema import check_metrics, read_metrics

__all__ = ["RUN_FILES", "check_output", "check_pair", "inspect_run", "load_run", "save_run"]

#: the files a saved run consists of (``plot.png`` is optional)
RUN_FILES = ("metrics.json", "signals.npz", "plot.png", "plot.pdf")

#: what else a run folder may hold: figures (``ftoc plot``) and exports (``ftoc export``) of
#: that run, which a new run into the folder replaces with the rest
_DERIVED_RE = re.compile(r"^(?:signals\.(?:parquet|csv|nc)|[\w.+-]+\.(?:png|pdf|svg))$")
#: temporary files of older ftoc versions (``atomic_write_bytes``'s mkstemp names)
_LEGACY_TMP_RE = re.compile(r"^\.(?:metrics\.json|signals\.npz|plot\.png)\.[0-9a-z_]+\.tmp$")


# --- the output folder ---------------------------------------------------------------------
def check_output(out: str | os.PathLike[str], *, option: str = "--out") -> Path:
    """Check, before any computation, that a run can be saved to the folder ``out``.

    The path is not empty, is not a file (nor below one), is not the current folder or one
    that contains it, and its nearest existing parent accepts a new folder (tried for
    real: a probe folder is made and removed at once). An existing ``out`` must be empty or
    a previous run: the files of :data:`RUN_FILES`, its figures and exports (``*.png``,
    ``*.pdf``, ``*.svg``, ``signals.parquet|csv|nc``) and temporary files that older versions
    of ftoc left there, because saving replaces it as a whole.  Nothing is left behind.

    Returns
    -------
    Path
        ``out`` as an absolute path (the folder it links to, for a link to a folder).

    Raises
    ------
    OutputError
        (a ``ValueError``) Naming the folder and what is wrong with it.
    """
    text = os.fspath(out)
    if not str(text).strip():
        raise OutputError(f"{option} must name a folder, got an empty path", path=text)
    target = Path(os.path.abspath(text))
    if target.is_symlink() and target.is_dir():  # replace the folder the link points to
        target = Path(os.path.realpath(target))
    cwd = Path(os.getcwd())
    if target == cwd or target in cwd.parents:
        raise OutputError(f"{option} {text}: is the current folder (or contains it); a run "
                          f"is saved as a folder of its own, which replaces an old one", path=text)
    if target.exists() or target.is_symlink():
        if not target.is_dir():
            raise OutputError(f"{option} {text}: exists and is not a folder", path=text)
        try:
            names = sorted(os.listdir(target))
        except OSError as err:
            raise OutputError(f"{option} {text}: cannot be read ({err.strerror})",
                              path=text) from None
        foreign = [x for x in names if x not in RUN_FILES and not _LEGACY_TMP_RE.match(x)
                   and not (_DERIVED_RE.match(x) and (target / x).is_file())]
        if foreign:
            shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
            raise OutputError(f"{option} {text}: holds files that are not a ftoc run ({shown}); "
                              f"saving replaces the folder as a whole, so choose a new or "
                              f"empty folder", path=text)
    anc = target.parent
    while not anc.exists():
        if anc.is_symlink():
            raise OutputError(f"{option} {text}: {anc} is a broken link", path=text)
        anc = anc.parent
    if not anc.is_dir():
        raise OutputError(f"{option} {text}: {anc} is a file, not a folder", path=text)
    probe = anc / f".ftoc-probe-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        with signals_held():
            os.mkdir(probe)
            os.rmdir(probe)
    except OSError as err:
        raise OutputError(f"{option} {text}: cannot create a folder in {anc} "
                          f"({err.strerror or err})", path=text) from None
    return target


#: what reading a damaged ``.npz`` can raise (zip, zlib, numpy's header parser)
_ZIP_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, ValueError, OSError,
               EOFError, KeyError, NotImplementedError, SyntaxError, TypeError, OverflowError,
               MemoryError, UnicodeDecodeError, tokenize.TokenError)


#: the archive comment of a ``signals.npz`` that names its run (invisible to ``np.load``)
_ID_PREFIX = b"ftoc-run-id:"


def _comment_id(comment: bytes) -> str | None:
    if comment.startswith(_ID_PREFIX):
        return comment[len(_ID_PREFIX):].decode("ascii", "replace")
    return None


def _incomplete(err: BaseException, file: Path) -> ResultError:
    """The error of a ``.npz`` that zip, zlib or numpy could not read."""
    msg = " ".join(str(err).split())[:120]
    return ResultError(f"not a complete .npz file ({type(err).__name__}: {msg})",
                       key="signals", file=file)


#: the largest ``signals.npz`` (its arrays' bytes, uncompressed) that is read: 4 GiB, or
#: half the memory available when that is less (``FTOC_MAX_SIGNAL_BYTES`` sets it)
MAX_SIGNAL_BYTES = 4 << 30
#: the largest ``.npy`` header (numpy's own limit is 64 kB for version 1.0 files)
_MAX_NPY_HEADER = 1 << 20


def signal_cap() -> int:
    """The cap on a ``signals.npz``'s uncompressed bytes (:data:`MAX_SIGNAL_BYTES`)."""
    env = os.environ.get("FTOC_MAX_SIGNAL_BYTES", "")
    if env.isdigit():
        return int(env)
    from ftoc._files import available_memory

    avail = available_memory()
    return MAX_SIGNAL_BYTES if avail is None else min(MAX_SIGNAL_BYTES, avail // 2)


def _declared(z: zipfile.ZipFile, file: Path, expect_rows: int | None) -> dict[str, tuple]:
    """The shapes of the arrays of an open ``.npz``, from their ``.npy`` headers alone.

    Before anything is decompressed beyond the headers, every member's declared shape is
    checked against its declared size in the zip directory, the rows against
    ``expect_rows`` (the metrics' ``rows``), and the total against :func:`signal_cap`: a
    "decompression bomb" is refused in milliseconds."""
    shapes = {}
    total = 0
    cap = signal_cap()
    for info in z.infolist():
        if not info.filename.endswith(".npy"):
            continue
        with z.open(info) as m:
            version = np.lib.format.read_magic(m)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(m)
            else:
                shape, _, dtype = np.lib.format.read_array_header_2_0(
                    m, max_header_size=_MAX_NPY_HEADER)
        name = info.filename[:-4]
        nbytes = math.prod(shape) * dtype.itemsize
        if dtype.hasobject:
            raise ResultError(f"member {name!r} holds Python objects (refused)",
                              key=f"signals.{name}", file=file)
        if not 0 <= info.file_size - nbytes <= _MAX_NPY_HEADER:
            raise ResultError(f"member {name!r} declares shape {tuple(shape)} "
                              f"({nbytes} bytes) but holds {info.file_size} bytes",
                              key=f"signals.{name}", file=file)
        if expect_rows is not None and (not shape or shape[0] != expect_rows):
            raise ResultError(f"signal {name!r} declares {shape[0] if shape else 0} "
                              f"rows, metrics.json says {expect_rows}: the files are "
                              f"of two different runs", key=f"signals.{name}",
                              file=file)
        total += nbytes
        if total > cap:
            raise ResultError(f"its arrays declare more than {total} bytes, above the "
                              f"cap of {cap} bytes (half the available memory, at "
                              f"most 4 GiB; FTOC_MAX_SIGNAL_BYTES raises it)",
                              key=f"signals.{name}", file=file)
        shapes[name] = (shape, dtype)
    return shapes


def _npz_members(fh: IO[bytes], file: Path,
                 expect_rows: int | None = None) -> tuple[dict[str, tuple], str | None]:
    """Shapes of the arrays of an open ``.npz`` (:func:`_declared`) after checking every
    member's CRC, and the run id of its archive comment (None when it has none)."""
    try:
        with zipfile.ZipFile(fh) as z:
            shapes = _declared(z, file, expect_rows)
            broken = z.testzip()
            if broken is not None:
                raise ResultError(f"member {broken} is corrupt (CRC mismatch)",
                                  key="signals", file=file)
            return shapes, _comment_id(z.comment)
    except ResultError:
        raise
    except _ZIP_ERRORS as err:
        raise _incomplete(err, file) from None


def _rows_of(data: bytes) -> int | None:
    """The ``rows`` a ``metrics.json`` text declares (None when it cannot tell)."""
    try:
        rows = json.loads(data)["metrics"]["rows"]
    except Exception:  # noqa: BLE001 - the full check of the file comes later
        return None
    return rows if isinstance(rows, int) and not isinstance(rows, bool) else None


def check_pair(doc: dict, shapes: dict, folder: str | os.PathLike[str]) -> None:
    """Check that the signals (their shapes) belong to the metrics: run id and row count."""
    file = Path(folder) / "signals.npz"
    m = doc["metrics"]
    if "t" not in shapes:
        raise ResultError("has no time signal 't'", key="signals.t", file=file)
    rows = shapes["t"][0][0] if shapes["t"][0] else 0
    for name, (shape, _) in shapes.items():
        if not shape or shape[0] != rows:
            raise ResultError(f"signal {name!r} has {shape[0] if shape else 0} rows, 't' has "
                              f"{rows}", key=f"signals.{name}", file=file)
    if "rows" in m and m["rows"] != rows:
        raise ResultError(f"holds {rows} rows, but {Path(folder) / 'metrics.json'} says "
                          f"{m['rows']}: the files are of two different runs",
                          key="metrics.rows", file=file)


def inspect_run(path: str | os.PathLike[str], *,
                need_signals: bool | None = None) -> tuple[dict, dict | None, Path]:
    """Check a saved run without loading its signals: ``(doc, shapes or None, metrics file)``.

    ``metrics.json`` is checked (:func:`check_metrics`); ``signals.npz`` beside it, when it
    exists, is checked member by member (CRC), and must have the metrics' run id and row
    count.  A missing ``signals.npz`` is an error for runs saved with a run id
    (``need_signals=None``), since those are always saved as a pair.

    Raises
    ------
    ResultError
        (a ``ValueError``) Naming the file and the entry at fault.
    OSError
        When ``metrics.json`` cannot be read.
    """
    doc, mfile = read_metrics(path)
    folder = mfile.parent
    sfile = folder / "signals.npz"
    m = doc["metrics"]
    if not sfile.exists():
        if need_signals or (need_signals is None and "run_id" in m):
            raise ResultError("is missing: the run is incomplete", key="signals", file=sfile)
        return doc, None, mfile
    rows = m.get("rows")
    with open(sfile, "rb") as fh:
        shapes, rid = _npz_members(fh, sfile, rows if isinstance(rows, int) else None)
    check_pair(doc, shapes, folder)
    if ("run_id" in m or rid is not None) and rid != m.get("run_id"):
        raise ResultError(f"has run id {rid}, {mfile} has {m.get('run_id')}: the files are of "
                          f"two different runs", key="run_id", file=sfile)
    return doc, shapes, mfile


def _read_npz(fh: IO[bytes], file: Path, expect_rows: int | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, tuple], str | None]:
    """The arrays of an open ``.npz``, their shapes, and the run id of its archive comment
    (None when it has none).  The headers are checked first (:func:`_declared`: sizes, rows,
    the cap), then each member is decompressed once, which checks its CRC."""
    try:
        with zipfile.ZipFile(fh) as z:
            _declared(z, file, expect_rows)
            arrays, shapes = {}, {}
            for info in z.infolist():
                try:
                    data = z.read(info)
                except zipfile.BadZipFile as err:
                    if "CRC" not in str(err):
                        raise
                    raise ResultError(f"member {info.filename} is corrupt (CRC mismatch)",
                                      key="signals", file=file) from None
                if not info.filename.endswith(".npy"):
                    continue
                a = np.lib.format.read_array(io.BytesIO(data), allow_pickle=False)
                arrays[info.filename[:-4]] = a
                shapes[info.filename[:-4]] = (a.shape, a.dtype)
            return arrays, shapes, _comment_id(z.comment)
    except ResultError:
        raise
    except _ZIP_ERRORS as err:
        raise _incomplete(err, file) from None


#: the zlib level of ``signals.npz``, 0 for members stored uncompressed (the default): the
#: signals are mostly noisy floats, which even level 1 compresses only to 66-83 % of their
#: size (a 30 s run's 19 MB to 12.6-15.2 MB) for 0.5 s of CPU per save and 0.08 s more to
#: read; stored, a save takes 0.02 s and reading it 0.04 s (docs/performance.md, "Two cores")
NPZ_LEVEL = 0


def _write_npz(fh: IO[bytes], arrays: dict[str, Any], comment: bytes) -> None:
    """``arrays`` as an ``.npz`` (what :func:`numpy.savez` writes, or
    :func:`numpy.savez_compressed` at :data:`NPZ_LEVEL` > 0) to ``fh``, with the zip comment
    ``comment`` (the run id).  Either is read by :func:`_read_npz` and ``numpy.load``."""
    with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED if NPZ_LEVEL else
                         zipfile.ZIP_STORED, compresslevel=NPZ_LEVEL or None) as z:
        for name, a in arrays.items():
            with z.open(name + ".npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(a), allow_pickle=False)
        z.comment = comment


def save_run(out_dir: str | os.PathLike[str], signals: dict, metrics: dict, scenario: dict, *,
             extra: Callable[[Path], object] | None = None) -> dict:
    """Write ``signals.npz`` and ``metrics.json`` as one unit into the folder ``out_dir``.

    ``out_dir`` must be new, empty or a previous run (:func:`check_output`); see
    :meth:`ftoc.result.Result.save`.  Returns the metrics as saved (with ``run_id`` and
    ``rows``).
    """
    target = check_output(out_dir, option="output folder")
    run_id = metrics.get("run_id") or secrets.token_hex(8)
    metrics = dict(metrics, run_id=run_id, rows=int(len(signals["t"])))
    text = json.dumps(json_safe({"metrics": metrics, "scenario": scenario}), indent=2).encode()
    with new_folder(target) as tmp:
        arrays: dict[str, Any] = {k: np.asarray(v) for k, v in signals.items()}
        _files.write_new(tmp, "signals.npz",
                         lambda fh: _write_npz(fh, arrays, _ID_PREFIX + run_id.encode("ascii")))
        _files.write_new(tmp, "metrics.json", lambda fh: fh.write(text))
        if extra is not None:
            extra(tmp)
    return metrics


def load_run(out_dir: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray], dict]:
    """The signals and the parsed ``metrics.json`` of a saved run (its folder or its
    ``metrics.json``), checked to belong to the same run; see
    :meth:`ftoc.result.Result.load`."""
    p = Path(out_dir)
    folder = p if p.is_dir() else p.parent
    for attempt in range(5):  # a writer may replace the folder between two reads
        try:
            dfd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        except FileNotFoundError:
            if attempt == 4:
                raise
            continue
        try:
            with os.fdopen(os.open("metrics.json", os.O_RDONLY, dir_fd=dfd), "rb") as fh:
                data = fh.read()
            with os.fdopen(os.open("signals.npz", os.O_RDONLY, dir_fd=dfd), "rb") as fh:
                sig, shapes, rid = _read_npz(fh, folder / "signals.npz", _rows_of(data))
        except FileNotFoundError:
            if attempt == 4:
                raise
            continue
        finally:
            os.close(dfd)
        try:
            doc = json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as err:
            raise ResultError(f"not valid JSON ({err})", key="metrics",
                              file=folder / "metrics.json") from None
        check_metrics(doc, folder / "metrics.json")
        if rid != doc["metrics"].get("run_id") and attempt < 4:
            continue  # read across a replacement: read again
        if rid != doc["metrics"].get("run_id"):
            raise ResultError("signals.npz and metrics.json are of two different runs",
                              key="run_id", file=folder)
        check_pair(doc, shapes, folder)
        return sig, doc
    raise AssertionError("unreachable")  # pragma: no cover
