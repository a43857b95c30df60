"""The record of a run: logged signals, metrics, save/load and plots.

A saved run is a folder holding ``signals.npz`` (every logged signal, see
:data:`ftoc.record.SIGNALS`) and ``metrics.json`` (metrics plus the scenario's full parameter
set), written as one unit: both files go into a temporary folder next to the target
(``.NAME.ftoc-tmp-PID-TOKEN``), which is then renamed into place; an existing run is first
renamed aside (``.NAME.ftoc-old-PID-TOKEN``) and deleted only once the new one is in place.
Both files carry the same ``run_id`` (``signals.npz`` as its zip archive comment, which
``np.load`` ignores), so a reader (:meth:`Result.load`, ``ftoc show``) can
prove they belong together.  Folders named ``.*.ftoc-tmp-*`` / ``.*.ftoc-old-*`` are
leftovers of a writer that was killed (SIGKILL, power loss): always safe to delete, removed
by the next save into the same parent folder, and never read.  See ``docs/reliability.md``.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import re
import secrets
import shutil
import signal
import tempfile
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ftoc._files import json_safe
from ftoc.errors import OutputError, ResultError
from ftoc.provenance import provenance
from ftoc.record import (
    IMPLEMENTABILITY,
    PD_NOMINAL,
    PD_TRUE,
    SIGNALS,
    STATUS_NONFINITE_STATE,
    STATUS_NONFINITE_U,
    STATUS_NOT_PD,
    STATUS_OK,
    STATUS_TEXT,
    implementability_metrics,
    stats_layout,
)

#: the files a saved run consists of (``plot.png`` is optional)
RUN_FILES = ("metrics.json", "signals.npz", "plot.png", "plot.pdf")

#: a run is *meaningless* when its error exceeds its bound by more than this factor ...
MEANINGLESS_RATIO = 10.0
#: ... or when its RMS error on some joint reaches this many rad (half a revolution)
MEANINGLESS_RMS = math.pi

_TMP_RE = re.compile(r"^\.(?P<name>.+)\.ftoc-(?:tmp|old)-(?P<pid>\d+)-[0-9a-z_]+(?:-\d+)?"
                     r"(?:\.tmp)?$")
#: what else a run folder may hold: figures (``ftoc plot``) and exports (``ftoc export``) of
#: that run, which a new run into the folder replaces with the rest
_DERIVED_RE = re.compile(r"^(?:signals\.(?:parquet|csv|nc)|[\w.+-]+\.(?:png|pdf|svg))$")
#: temporary files of older ftoc versions (``atomic_write_bytes``'s mkstemp names)
_LEGACY_TMP_RE = re.compile(r"^\.(?:metrics\.json|signals\.npz|plot\.png)\.[0-9a-z_]+\.tmp$")


# --- signals held off while files are committed or cleaned up ------------------------------
_HELD = {signal.SIGINT, signal.SIGTERM}


#: depth of the critical sections in progress (read by the command line's signal handler)
_CRITICAL = [0]


def in_critical_section() -> bool:
    """True while a commit or a clean-up runs (:func:`signals_held`)."""
    return _CRITICAL[0] > 0


#: the saves in progress: temporary folder -> the parent folders that save created (what an
#: interrupt must remove; read by the command line's fast exit, :func:`discard_unfinished`)
_UNFINISHED: dict[Path, list[Path]] = {}


def discard_unfinished() -> None:
    """Remove the temporary folders (and the parents they needed) of the saves in progress.

    For a process about to exit at once on a signal (``os._exit``, no unwinding): what an
    interrupted :meth:`Result.save` would remove on its way out.  Never call it inside a
    commit (:func:`in_critical_section`): the folder may be being renamed into place.
    """
    for tmp, made in list(_UNFINISHED.items()):
        _remove_save(tmp, made, remove_tmp=True)


def _remove_save(tmp: Path, made: list[Path], *, remove_tmp: bool) -> None:
    """Remove an unfinished save: its temporary folder (if it was created) and the parent
    folders it created, and forget it."""
    if remove_tmp:
        shutil.rmtree(tmp, ignore_errors=True)
    for folder in made:
        with contextlib.suppress(OSError):
            os.rmdir(folder)
    _UNFINISHED.pop(tmp, None)


@contextlib.contextmanager
def signals_held():
    """A short critical section (a commit's renames, a clean-up) that no signal cuts in half.

    SIGINT and SIGTERM are blocked in this thread, and :func:`in_critical_section` is true:
    the command line's handler, which Python runs in the main thread even when another
    thread received the signal, then defers its exception until the section has ended.
    """
    _CRITICAL[0] += 1
    old = (signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
           if hasattr(signal, "pthread_sigmask") else None)
    try:
        yield
    finally:
        if old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        _CRITICAL[0] -= 1


def _umask_mode(base: int = 0o666) -> int:
    mask = os.umask(0)
    os.umask(mask)
    return base & ~mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder + rename).

    The file gets the permissions of the umask (like ``open``), not mkstemp's 0600; the
    temporary file is removed on any error or interrupt.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = None
    try:
        remove_stale(path.parent, path.name)
        with signals_held():
            fd, tmp = tempfile.mkstemp(dir=path.parent,
                                       prefix=f".{path.name}.ftoc-tmp-{os.getpid()}-",
                                       suffix=".tmp")
        os.fchmod(fd, _umask_mode())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        with signals_held():
            os.replace(tmp, path)
            tmp = None
    except BaseException:
        with signals_held():
            if tmp is not None and os.path.exists(tmp):
                os.unlink(tmp)
        raise


# --- the output folder ---------------------------------------------------------------------
def check_output(out, *, option: str = "--out") -> Path:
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


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, but not ours
        return True
    return True


def remove_stale(parent, name: str | None = None) -> list[Path]:
    """Delete leftovers of killed writers (``.NAME.ftoc-tmp-PID-*``, ``.NAME.ftoc-old-PID-*``).

    Only those whose process no longer runs are removed (``name`` limits it to one target).
    Returns the removed paths.
    """
    removed = []
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return removed
    for entry in entries:
        m = _TMP_RE.match(entry.name)
        if not m or (name is not None and m.group("name") != name):
            continue
        if _pid_alive(int(m.group("pid"))):
            continue
        with signals_held():
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    os.unlink(entry.path)
        removed.append(Path(entry.path))
    return removed


def _interrupt_in(err: BaseException) -> BaseException | None:
    """The KeyboardInterrupt (or ``Interrupted``) that ``err`` was raised while handling."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return err
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return None


def _write_file(folder: Path, name: str, write) -> None:
    """A new file (umask permissions) written by ``write(fh)``.

    Not fsync'ed: the commit is atomic against interrupts and crashes of the process; after a
    power loss a run may be incomplete, which :meth:`Result.load` and ``ftoc show`` detect
    (CRC, row counts, run id) and refuse. fsync costs seconds per save on slow disks.
    """
    fd = os.open(folder / name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    with os.fdopen(fd, "wb") as fh:
        write(fh)


def _commit(tmp: Path, target: Path) -> None:
    """Rename the complete folder ``tmp`` to ``target``; an old run there is moved aside and
    deleted once the new one is in place.  Call with signals held."""
    asides = []
    try:
        for attempt in range(1000):
            try:
                os.rename(tmp, target)  # target absent (or an empty folder)
                break
            except OSError as err:
                if err.errno not in (errno.EEXIST, errno.ENOTEMPTY):
                    raise
            aside = target.parent / (f".{target.name}.ftoc-old-{os.getpid()}-"
                                     f"{secrets.token_hex(4)}-{attempt}")
            try:
                os.rename(target, aside)
                asides.append(aside)
            except FileNotFoundError:  # another writer moved it meanwhile: try again
                continue
        else:  # pragma: no cover - a thousand concurrent writers
            raise OSError(errno.EBUSY, "too many concurrent writers", str(target))
    except BaseException:
        # the new run is not in place: put the last old one back where it was
        if asides and not os.path.lexists(target):
            with contextlib.suppress(OSError):
                os.rename(asides.pop(), target)
        raise
    finally:
        for aside in asides:
            shutil.rmtree(aside, ignore_errors=True)


# --- reading -------------------------------------------------------------------------------
_PER_JOINT = ("rms", "rms_deg", "max_abs_error", "violation_time", "max_error_over_bound",
              "peak_u", "peak_u_cmd", "peak_u_applied", "saturation_fraction",
              *IMPLEMENTABILITY)
_NUMBERS = ("loop_time_s", "compile_time_s", "guarded_fraction", "first_guard_time", "end_time",
            "startup")
_INTEGERS = ("status_code", "guarded_evaluations", "controller_evaluations", "steps", "rows",
             "command_samples")
_STRINGS = ("controller", "status", "verdict", "numerics", "constraint", "run_id")


def _is_number(v) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, int | float):
        return True
    return isinstance(v, str) and v.strip().lower() in ("nan", "inf", "-inf", "+inf")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_metrics(doc, file=None) -> dict:
    """Check a parsed ``metrics.json``: the entries ``ftoc show`` reads have their types.

    Returns the document. Raises :class:`~ftoc.errors.ResultError` naming the entry
    (``metrics.rms``) and the file.
    """
    def bad(key, what):
        raise ResultError(f"{key} {what}", key=key, file=file)

    if not isinstance(doc, dict) or "metrics" not in doc:
        raise ResultError("not a run's metrics.json (no 'metrics' entry)", key="metrics",
                          file=file)
    m = doc["metrics"]
    if not isinstance(m, dict):
        bad("metrics", f"must be a table, got {type(m).__name__}")
    rms = m.get("rms")
    if not isinstance(rms, list) or not rms or not all(_is_number(x) for x in rms):
        bad("metrics.rms", f"must be a non-empty list of numbers, got {_short(rms)}")
    n = len(rms)
    for key in _PER_JOINT:
        if key in m:
            v = m[key]
            if not (isinstance(v, list) and len(v) == n and all(_is_number(x) for x in v)):
                bad(f"metrics.{key}", f"must be a list of {n} numbers (one per joint), "
                    f"got {_short(v)}")
    for key in _NUMBERS:
        if key in m and m[key] is not None and not _is_number(m[key]):
            bad(f"metrics.{key}", f"must be a number, got {_short(m[key])}")
    for key in _INTEGERS:
        if key in m and not _is_int(m[key]):
            bad(f"metrics.{key}", f"must be an integer, got {_short(m[key])}")
    for key in _STRINGS:
        if key in m and not isinstance(m[key], str):
            bad(f"metrics.{key}", f"must be a string, got {_short(m[key])}")
    if "guarded_evaluations_per_joint" in m:
        v = m["guarded_evaluations_per_joint"]
        if not (isinstance(v, list) and all(_is_number(x) for x in v)):
            bad("metrics.guarded_evaluations_per_joint", f"must be a list of numbers, "
                f"got {_short(v)}")
    for key in ("rms_window", "rms_window_requested", "metrics_window",
                "metrics_window_requested"):
        w = m.get(key)
        if w is not None and not (isinstance(w, list) and len(w) == 2
                                  and all(x is None or _is_number(x) for x in w)):
            bad(f"metrics.{key}", f"must be [start, end] in s, got {_short(w)}")
    if "failure" in m:
        f = m["failure"]
        if not isinstance(f, dict):
            bad("metrics.failure", f"must be a table, got {_short(f)}")
        for key, check in (("time", _is_number), ("step", _is_int), ("index", _is_int)):
            if key in f and not check(f[key]):
                bad(f"metrics.failure.{key}", f"has the wrong type: {_short(f[key])}")
    for key in ("mass_model", "failing_model", "numerics_reason", "rms_note"):
        if key in m and m[key] is not None and not isinstance(m[key], str):
            bad(f"metrics.{key}", f"must be a string, got {_short(m[key])}")
    if "meaningless" in m and not isinstance(m["meaningless"], bool):
        bad("metrics.meaningless", f"must be true or false, got {_short(m['meaningless'])}")
    sc = doc.get("scenario")
    if sc is not None:
        if not isinstance(sc, dict):
            bad("scenario", f"must be a table, got {type(sc).__name__}")
        if "name" in sc and not isinstance(sc["name"], str | int | float):
            bad("scenario.name", f"must be a string, got {_short(sc['name'])}")
        sim = sc.get("sim", {})
        if not isinstance(sim, dict):
            bad("scenario.sim", f"must be a table, got {type(sim).__name__}")
        for key in ("duration", "dt", "sample_period"):
            if sim.get(key) is not None and not _is_number(sim[key]):
                bad(f"scenario.sim.{key}", f"must be a number, got {_short(sim[key])}")
        if "timing" in sim and not isinstance(sim["timing"], str):
            bad("scenario.sim.timing", f"must be a string, got {_short(sim['timing'])}")
    return doc


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def read_metrics(path) -> tuple[dict, Path]:
    """Parse and check a run's ``metrics.json`` (a file or a run folder); return (doc, file)."""
    p = Path(path)
    if p.is_dir():
        p = p / "metrics.json"
    try:
        data = p.read_bytes()
    except IsADirectoryError:  # pragma: no cover - raced
        raise ResultError("is a folder, not a metrics.json", key="metrics", file=p) from None
    try:
        doc = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        msg = " ".join(str(err).split())
        raise ResultError(f"not valid JSON ({msg})", key="metrics", file=p) from None
    except RecursionError:
        raise ResultError("not valid JSON (nested too deeply)", key="metrics",
                          file=p) from None
    return check_metrics(doc, p), p


#: what reading a damaged ``.npz`` can raise (zip, zlib, numpy's header parser)
_ZIP_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, ValueError, OSError,
               EOFError, KeyError, NotImplementedError, SyntaxError, TypeError, OverflowError,
               MemoryError, UnicodeDecodeError)


#: the archive comment of a ``signals.npz`` that names its run (invisible to ``np.load``)
_ID_PREFIX = b"ftoc-run-id:"


def _comment_id(comment: bytes) -> str | None:
    if comment.startswith(_ID_PREFIX):
        return comment[len(_ID_PREFIX):].decode("ascii", "replace")
    return None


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
    from ftoc.config import available_memory

    avail = available_memory()
    return MAX_SIGNAL_BYTES if avail is None else min(MAX_SIGNAL_BYTES, avail // 2)


def _npz_members(fh, file, expect_rows: int | None = None) -> tuple[dict[str, tuple],
                                                                    str | None]:
    """Shapes of the arrays of an open ``.npz`` and the run id of its archive comment (None
    when it has none).

    Before anything is decompressed beyond the ``.npy`` headers, every member's declared
    shape is checked against its declared size in the zip directory, the rows against
    ``expect_rows`` (the metrics' ``rows``), and the total against :func:`signal_cap`: a
    "decompression bomb" is refused in milliseconds.  Then every member's CRC is checked."""
    try:
        with zipfile.ZipFile(fh) as z:
            shapes = {}
            total = 0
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
                cap = signal_cap()
                if total > cap:
                    raise ResultError(f"its arrays declare more than {total} bytes, above the "
                                      f"cap of {cap} bytes (half the available memory, at "
                                      f"most 4 GiB; FTOC_MAX_SIGNAL_BYTES raises it)",
                                      key=f"signals.{name}", file=file)
                shapes[name] = (shape, dtype)
            broken = z.testzip()
            if broken is not None:
                raise ResultError(f"member {broken} is corrupt (CRC mismatch)",
                                  key="signals", file=file)
            return shapes, _comment_id(z.comment)
    except ResultError:
        raise
    except _ZIP_ERRORS as err:
        msg = " ".join(str(err).split())[:120]
        raise ResultError(f"not a complete .npz file ({type(err).__name__}: {msg})",
                          key="signals", file=file) from None


def _rows_of(data: bytes) -> int | None:
    """The ``rows`` a ``metrics.json`` text declares (None when it cannot tell)."""
    try:
        rows = json.loads(data)["metrics"]["rows"]
    except Exception:  # noqa: BLE001 - the full check of the file comes later
        return None
    return rows if isinstance(rows, int) and not isinstance(rows, bool) else None


def check_pair(doc: dict, shapes: dict, folder) -> None:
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


def inspect_run(path, *, need_signals: bool | None = None) -> tuple[dict, dict | None, Path]:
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


class Result:
    """Signals and metrics of one run.

    Attributes
    ----------
    signals : dict of arrays; ``t`` (N,) and each name of ``SIGNALS`` (N, n).
    metrics : dict, the content of ``metrics.json`` (without the scenario).
    scenario : dict, the scenario's parameters (``Scenario.to_dict()``).
    """

    def __init__(self, signals: dict, metrics: dict, scenario: dict):
        self.signals = signals
        self.metrics = metrics
        self.scenario = scenario

    # -- construction --------------------------------------------------------------------
    @classmethod
    def from_run(cls, sc, log: np.ndarray, stats: np.ndarray, wall: float,
                 compile_time: float = 0.0) -> Result:
        """Signals and metrics of a raw run (see :mod:`ftoc.record`).

        The signals are views of ``log`` (no copy: the log is the largest allocation of a
        run). The metrics separate the numerical outcome (``numerics``: ``ok``/``diverged``,
        ``numerics_reason``, ``failing_model``) from the constraint verdict (``constraint``:
        ``inside``/``violated``) and flag runs that are outside their bounds by far
        (``meaningless``, see :data:`MEANINGLESS_RATIO` and :data:`MEANINGLESS_RMS`);
        ``verdict`` sums them up in one word and ``status`` is ``"ok"``, ``"meaningless"`` or
        the numerical failure. A failed run's RMS covers the completed part of the window
        only (NaN, with ``rms_note``, when none of it was reached) and ``end_time`` is the
        time the run stopped.  ``loop_time_s`` is ``wall``, the engine's time in the loop, and
        ``compile_time_s`` the time numba spent compiling for this run (0 on a warm cache).
        The implementability metrics (:data:`ftoc.record.IMPLEMENTABILITY`, over
        ``metrics_window``; docs/metrics.md) come from the engine's every step, not from the
        logged rows.
        """
        n = sc.robot.n
        sig = {"t": log[:, 0]}
        for j, name in enumerate(SIGNALS):
            sig[name] = log[:, 1 + j * n: 1 + (j + 1) * n]
        lay = stats_layout(n)

        def s(name):
            return stats[lay[name]]

        dt = sc.sim.dt
        count = float(s("rms_count")[0])
        steps_done = int(s("steps_done")[0])
        evals = max(s("evals")[0], 1.0)
        status = int(s("status")[0])
        uses_funnel = sc.controller.uses_funnel
        t0, t1 = sc.sim.rms_window
        t1 = sc.sim.duration if t1 is None else t1
        fail_step = int(s("fail_step")[0]) if status != STATUS_OK else -1
        end_time = fail_step * dt if status != STATUS_OK else sc.sim.duration
        if count > 0:
            rms = np.sqrt(s("sum_e2") / count)
            if status == STATUS_OK:
                window = [t0, t1]
            else:  # the completed part: steps k0.. (rk4), or a quadrature weight (in dt)
                k0 = int(math.ceil(t0 / dt - 1e-9))
                reached = ((k0 + count - 1) * dt if getattr(sc.sim, "integrator", "rk4") == "rk4"
                           else t0 + count * dt)
                window = [t0, min(reached, t1, end_time)]
            note = (None if status == STATUS_OK else
                    f"over the completed part of the window only ({window[0]:.6g} to "
                    f"{window[1]:.6g} s of {t0:.6g} to {t1:.6g} s)")
        else:
            rms = np.full(n, np.nan)
            window = None
            note = (f"no step of the RMS window ({t0:.6g} to {t1:.6g} s) was reached: the run "
                    f"stopped at t = {end_time:.6g} s")
        peak_cmd = s("peak_u")
        peak_tau = s("peak_tau")
        viol = s("viol_steps") * dt
        ratio = s("max_ratio")
        metrics = {
            "controller": sc.controller.name,
            "status": STATUS_TEXT[status],
            "status_code": status,
            "rms": rms.tolist(),
            "rms_deg": np.degrees(rms).tolist(),
            "rms_window": window,
            "rms_window_requested": [t0, t1],
            "rms_note": note,
            "max_abs_error": s("max_abs_e").tolist(),
            "violation_time": viol.tolist(),
            "max_error_over_bound": ratio.tolist(),
            "peak_u": peak_cmd.tolist(),
            "peak_u_cmd": peak_cmd.tolist(),
            "peak_u_applied": peak_tau.tolist(),
            "saturation_fraction": (s("sat_steps") / max(steps_done + 1, 1)).tolist(),
            "guarded_evaluations": int(s("guard_evals")[0]) if uses_funnel else 0,
            "guarded_evaluations_per_joint": (s("guard_joint_evals").astype(int).tolist()
                                              if uses_funnel else [0] * n),
            "guarded_fraction": float(s("guard_evals")[0] / evals) if uses_funnel else 0.0,
            "first_guard_time": float(s("first_guard_t")[0]),
            "controller_evaluations": int(s("evals")[0]),
            "steps": steps_done,
            "rows": int(log.shape[0]),
            "end_time": end_time,
            "loop_time_s": wall,
            "compile_time_s": float(compile_time),
            "mass_model": sc.plant.robot.to_dict().get("mass_model"),
            "provenance": provenance(),  # ftoc.provenance: versions, commit, command, time
        }
        # the implementability metrics (docs/metrics.md; ftoc.record.IMPLEMENTABILITY)
        metrics.update(implementability_metrics(stats, n, dt, sc.sim.metrics_window_s(),
                                                max(sc.sim.metrics_window_s()[0],
                                                    sc.sim.startup_s()), end_time))
        metrics.update(_verdict(status, rms, ratio, viol))
        if status != STATUS_OK:
            fi = int(s("fail_index")[0])
            metrics["failure"] = {"step": fail_step, "time": end_time, "index": fi}
            metrics.update(_failing_model(sc, status, fi, sig))
        return cls(sig, metrics, sc.to_dict())

    # -- queries ---------------------------------------------------------------------------
    @property
    def status(self) -> int:
        """The engine's numerical status code (:data:`ftoc.record.STATUS_OK` = 0: no trouble)."""
        return int(self.metrics["status_code"])

    @property
    def ok(self) -> bool:
        """True when the run completed without numerical trouble (it may still be
        ``meaningless`` or violate its bounds: see ``metrics["verdict"]``)."""
        return self.status == STATUS_OK

    @property
    def verdict(self) -> str:
        """``"ok"``, ``"violated"``, ``"meaningless"`` or ``"diverged"``."""
        return str(self.metrics.get("verdict", "ok" if self.ok else "diverged"))

    def failure_message(self) -> str:
        """One line: where and why the run stopped, and which model failed."""
        if self.ok:
            return "ok"
        f = self.metrics["failure"]
        n = len(self.metrics["rms"])
        idx = f["index"]
        what = ""
        if idx >= 0:
            if self.status == STATUS_NONFINITE_STATE:
                names = ["q", "qd", "xhat1", "xhat2", "xhat3"]
                what = f" ({names[idx // n]}[{idx % n + 1}])" if idx // n < 5 else ""
            elif self.status == STATUS_NOT_PD:
                what = ""  # the index names the model (PD_TRUE, PD_NOMINAL): said below
            else:
                what = f" (joint {idx + 1})"
        model = self.metrics.get("failing_model")
        who = f"; failing model: {model}" if model else ""
        return (f"simulation stopped at t = {f['time']:.6g} s (step {f['step']}): "
                f"{self.metrics['status']}{what}{who}")

    # -- files ---------------------------------------------------------------------------
    def save(self, out_dir, *, extra=None) -> Path:
        """Write ``signals.npz`` and ``metrics.json`` as one unit into the folder ``out_dir``.

        The files are written to a temporary folder next to ``out_dir`` and renamed into
        place (an existing run there is moved aside first and deleted after), with SIGINT and
        SIGTERM held off during the rename; on any error or interrupt before it, the
        temporary folder is removed and ``out_dir`` is unchanged.  ``out_dir`` must be new,
        empty or a previous run (:func:`check_output`).

        Parameters
        ----------
        out_dir : path
            The run's folder.
        extra : callable, optional
            Called with the temporary folder before the commit, to add files of the run
            (e.g. ``lambda d: res.plot(d / "plot.png")``); they are committed with the pair.

        Returns
        -------
        Path
            ``out_dir``.
        """
        target = check_output(out_dir, option="output folder")
        parent = target.parent
        made = []  # parent folders this save creates (removed again if it does not complete)
        p = parent
        while not p.exists():
            made.append(p)
            p = p.parent
        parent.mkdir(parents=True, exist_ok=True)
        remove_stale(parent, target.name)
        run_id = self.metrics.get("run_id") or secrets.token_hex(8)
        metrics = dict(self.metrics, run_id=run_id, rows=int(len(self.signals["t"])))
        doc = {"metrics": metrics, "scenario": self.scenario}
        text = json.dumps(json_safe(doc), indent=2).encode()
        tmp = parent / f".{target.name}.ftoc-tmp-{os.getpid()}-{secrets.token_hex(4)}"
        created = False
        try:
            with signals_held():
                os.mkdir(tmp)
                created = True
                _UNFINISHED[tmp] = made
            arrays = {k: np.asarray(v) for k, v in self.signals.items()}
            _write_file(tmp, "signals.npz", lambda fh: np.savez_compressed(fh, **arrays))
            with zipfile.ZipFile(tmp / "signals.npz", "a") as z:  # the run id, as a comment
                z.comment = _ID_PREFIX + run_id.encode("ascii")
            _write_file(tmp, "metrics.json", lambda fh: fh.write(text))
            if extra is not None:
                extra(tmp)
            mode = _umask_mode()
            for entry in os.scandir(tmp):  # extras may come from mkstemp (0600)
                if entry.is_file(follow_symlinks=False):
                    os.chmod(entry.path, mode)
            with signals_held():
                _commit(tmp, target)
                created = False
                _UNFINISHED.pop(tmp, None)
        except BaseException as err:
            with signals_held():
                _remove_save(tmp, made, remove_tmp=created)
            intr = _interrupt_in(err)
            if intr is not None and intr is not err:  # e.g. zipfile's close() failing while
                raise intr from None                  # an interrupt unwinds through it
            raise
        self.metrics = metrics
        return Path(out_dir)

    @classmethod
    def load(cls, out_dir) -> Result:
        """Read a saved run (its folder or its ``metrics.json``), checking that both files
        belong to the same run.

        Raises
        ------
        ResultError
            (a ``ValueError``) When a file is malformed, truncated, or of another run; it
            names the file and the entry.
        OSError
            When a file cannot be read.
        """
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
                    shapes, rid = _npz_members(fh, folder / "signals.npz", _rows_of(data))
                    fh.seek(0)
                    try:
                        with np.load(fh, allow_pickle=False) as z:
                            sig = {k: z[k] for k in z.files}
                    except _ZIP_ERRORS as err:
                        raise ResultError(f"cannot be read ({err})", key="signals",
                                          file=folder / "signals.npz") from None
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
            return cls(sig, doc["metrics"], doc.get("scenario", {}))
        raise AssertionError("unreachable")  # pragma: no cover

    # -- data out (ftoc.export) ------------------------------------------------------------
    def to_pandas(self, form: str = "wide", columns: str = "flat"):
        """The signals as a pandas DataFrame indexed by time; see :func:`ftoc.export.to_pandas`.

        ``form="wide"`` (columns ``q[1]``, ... or, with ``columns="multi"``, a MultiIndex
        ``(signal, joint)``) or ``form="long"`` (one row per time and joint).  Needs the
        ``data`` extra.
        """
        from ftoc.export import to_pandas

        return to_pandas(self, form=form, columns=columns)

    def to_xarray(self):
        """The signals as an xarray Dataset ``(time, joint)`` with units and descriptions.

        See :func:`ftoc.export.to_xarray`.  Needs the ``data`` extra.
        """
        from ftoc.export import to_xarray

        return to_xarray(self)

    # -- plots ---------------------------------------------------------------------------
    def plot(self, path=None, signals=("e", "u_cmd")):
        """Plot each joint's tracking error with its bounds, and other signals beside it.

        Parameters
        ----------
        path : str or Path, optional
            Where to write the figure (format from the suffix, 200 dpi); a ``.png`` is
            accompanied by a ``.pdf`` of the same name.  Nothing is written when None.
        signals : sequence of str
            The panels of each joint, side by side (names of ``Result.signals``).  ``"e"``
            gets the bounds and, once they have closed, a zoom in mrad.

        Returns
        -------
        matplotlib.figure.Figure
            The figure (left open when ``path`` is None, closed after writing otherwise).
        """
        from ftoc.plots import save, signals_figure

        fig = signals_figure(self, tuple(signals))
        if path is not None:
            p = Path(path)
            fmt = p.suffix.lower().lstrip(".") or "png"
            save(fig, p, formats=[fmt, "pdf"] if fmt == "png" else [fmt])
        return fig


def _verdict(status: int, rms, ratio, viol) -> dict:
    """The numerics outcome, the constraint verdict and the meaningless flag of a run."""
    numerics = "ok" if status == STATUS_OK else "diverged"
    reasons = []
    if status == STATUS_OK:
        worst = float(np.max(ratio)) if len(ratio) else 0.0
        if not math.isfinite(worst) or worst > MEANINGLESS_RATIO:
            j = int(np.nanargmax(ratio)) if np.any(np.isfinite(ratio)) else 0
            reasons.append(f"max |e|/bound = {worst:.3g} on joint {j + 1} exceeds "
                           f"{MEANINGLESS_RATIO:g}")
        big = [i for i, r in enumerate(rms) if not (math.isnan(r) or r < MEANINGLESS_RMS)]
        if big:
            reasons.append(f"rms = {float(rms[big[0]]):.3g} rad on joint {big[0] + 1} reaches "
                           f"pi rad")
    meaningless = bool(reasons)
    constraint = "violated" if np.any(np.asarray(viol) > 0) else "inside"
    if numerics == "diverged":
        verdict = "diverged"
    elif meaningless:
        verdict = "meaningless"
    else:
        verdict = "ok" if constraint == "inside" else "violated"
    out = {"verdict": verdict, "numerics": numerics,
           "numerics_reason": None if status == STATUS_OK else STATUS_TEXT[status],
           "constraint": constraint, "meaningless": meaningless,
           "meaningless_reasons": reasons}
    if meaningless:
        out["status"] = "meaningless"
    return out


def _is_pd(M) -> bool:
    M = np.asarray(M, dtype=float)
    if not np.all(np.isfinite(M)):
        return False
    try:
        np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return False
    return True


def _failing_model(sc, status: int, index: int, sig: dict) -> dict:
    """Which model failed (``true``, ``nominal`` or both candidates), as far as the Python side
    can tell from the scenario and the last logged state."""
    n = sc.robot.n
    has_obs = hasattr(sc.controller, "observer")
    if status == STATUS_NONFINITE_STATE:
        if 0 <= index < 2 * n:
            return {"failing_model": "true",
                    "failing_component": f"the true robot's state "
                                         f"{'q' if index < n else 'qd'}[{index % n + 1}]"}
        if index >= 2 * n:
            return {"failing_model": "nominal",
                    "failing_component": f"the observer's state (nominal model) "
                                         f"xhat{(index - 2 * n) // n + 1}[{index % n + 1}]"}
    if status == STATUS_NONFINITE_U:
        return {"failing_model": "nominal",
                "failing_component": f"the controller (nominal model), joint {index + 1}"}
    if status == STATUS_NOT_PD:
        if index == PD_TRUE:  # the engine says which (runs of older versions: index -1)
            return {"failing_model": "true",
                    "failing_component": "the true robot's mass matrix M(q)"}
        if index == PD_NOMINAL:
            return {"failing_model": "nominal",
                    "failing_component": "the nominal mass matrix M0 of the observer"}
        if sc.plant.engine == "ftoc" and not has_obs:
            return {"failing_model": "true",
                    "failing_component": "the true robot's mass matrix M(q) (the nominal M0 "
                                         "is not factorised without an observer)"}
        # both are factorised: look at the last logged state
        bad = []
        rows = np.flatnonzero(np.all(np.isfinite(sig["q"]), axis=1)) if len(sig["t"]) else []
        if len(rows):
            r = rows[-1]
            with contextlib.suppress(Exception):
                if not _is_pd(sc.plant.robot.mass(sig["q"][r])):
                    bad.append("true")
            with contextlib.suppress(Exception):
                if not _is_pd(sc.robot.mass(sig["y"][r])):
                    bad.append("nominal")
        if len(bad) == 1:
            which = bad[0]
            comp = ("the true robot's mass matrix M(q)" if which == "true"
                    else "the nominal mass matrix M0(y) of the observer")
            return {"failing_model": which, "failing_component": comp}
        return {"failing_model": "true or nominal",
                "failing_component": "the true M(q) or the observer's nominal M0(y): the "
                                     "engine does not say which"}
    return {"failing_model": None, "failing_component": None}
