"""Every file ftoc writes goes through here: one atomic write, one folder commit.

* :func:`atomic_write` -- one file, through a temporary name in the same folder
  (``.NAME.ftoc-tmp-PID-TOKEN.tmp``) and a rename, so that a reader never sees half a file.
  Results' companions, exports, figures, tables, tuning reports and generated C use it;
  :func:`temporary_beside` is its rename, for a file another library writes (a database).
* :func:`new_folder` / :func:`write_new` -- a set of files written
  as one unit (a saved run, :mod:`ftoc.run_folder`): a temporary folder next to the target
  (``.NAME.ftoc-tmp-PID-TOKEN``), renamed into place; an existing target is first renamed
  aside (``.NAME.ftoc-old-PID-TOKEN``) and deleted only once the new one is in place.
  :func:`discard_unfinished` removes the folders of the saves in progress (for a process
  that exits at once on a signal).
* :func:`remove_stale` -- leftovers of killed writers (``.NAME.ftoc-tmp-*`` and
  ``.NAME.ftoc-old-*`` of a process that no longer runs): always safe to delete, and never
  read.

The renames and clean-ups run with SIGINT and SIGTERM held off
(:func:`ftoc._critical.signals_held`).  :func:`json_safe` makes metrics JSON-safe (numpy
scalars to Python, non-finite floats to the strings ``"inf"``/``"-inf"``/``"nan"``), as
``metrics.json`` writes them.  The module imports only the standard library (numpy on the
first call of :func:`json_safe`), so that the command line's signal handler can use it early.
See ``docs/reliability.md``.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import re
import secrets
import shutil
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import IO, Any

from ftoc._critical import signals_held

__all__ = ["atomic_write", "temporary_beside", "discard_unfinished", "interrupt_in", "json_safe",
           "new_folder", "remove_stale", "umask_mode", "write_new", "available_memory"]

#: the temporary and set-aside names of this module's writers
TMP_RE = re.compile(r"^\.(?P<name>.+)\.ftoc-(?:tmp|old)-(?P<pid>\d+)-[0-9a-z_]+(?:-\d+)?"
                    r"(?:\.tmp|\.sqlite)?$")


def umask_mode(base: int = 0o666) -> int:
    """``base`` less the process's umask: the mode ``open`` gives a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return base & ~mask


@contextlib.contextmanager
def temporary_beside(path: str | Path, suffix: str = ".tmp") -> Iterator[Path]:
    """A new temporary name in the folder of ``path``, renamed over ``path`` when the block
    ends: the one way ftoc replaces a file.

    The block creates the file at the yielded name (``.NAME.ftoc-tmp-PID-TOKEN.tmp``, not yet
    existing; ``suffix`` ``".sqlite"`` for a database); the rename runs with signals held.
    On any error or interrupt the temporary file is removed and ``path`` is unchanged.
    Leftovers of killed writers of the same name are removed first (:func:`remove_stale`);
    the folder is created if needed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(path.parent, path.name)
    tmp = path.parent / f".{path.name}.ftoc-tmp-{os.getpid()}-{secrets.token_hex(4)}{suffix}"
    try:
        yield tmp
        with signals_held():
            os.replace(tmp, path)
    except BaseException:
        with signals_held(), contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; create the folder if needed; return the path.

    The data goes to a new file beside ``path`` (:func:`temporary_beside`; fsync'ed, with the
    permissions of the umask, like ``open``), which is then renamed over ``path``.
    """
    path = Path(path)
    with temporary_beside(path) as tmp:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, umask_mode())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return path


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


def remove_stale(parent: str | Path, name: str | None = None) -> list[Path]:
    """Delete leftovers of killed writers (``.NAME.ftoc-tmp-PID-*``, ``.NAME.ftoc-old-PID-*``).

    Only those whose process no longer runs are removed (``name`` limits it to one target).
    Returns the removed paths.
    """
    removed: list[Path] = []
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return removed
    for entry in entries:
        m = TMP_RE.match(entry.name)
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


# --- a folder written as one unit --------------------------------------------------------
#: the folder writes in progress: temporary folder -> the parent folders that write created
#: (what an interrupt must remove; read by :func:`discard_unfinished`)
_UNFINISHED: dict[Path, list[Path]] = {}


def discard_unfinished() -> None:
    """Remove the temporary folders (and the parents they needed) of the saves in progress.

    For a process about to exit at once on a signal (``os._exit``, no unwinding): what an
    interrupted save would remove on its way out.  Never call it inside a commit
    (:func:`ftoc._critical.in_critical_section`): the folder may be being renamed into place.
    """
    for tmp, made in list(_UNFINISHED.items()):
        _remove_unfinished(tmp, made, remove_tmp=True)


def _remove_unfinished(tmp: Path, made: list[Path], *, remove_tmp: bool) -> None:
    """Remove an unfinished folder write: its temporary folder (if it was created) and the
    parent folders it created, and forget it."""
    if remove_tmp:
        shutil.rmtree(tmp, ignore_errors=True)
    for folder in made:
        with contextlib.suppress(OSError):
            os.rmdir(folder)
    _UNFINISHED.pop(tmp, None)


def interrupt_in(err: BaseException | None) -> BaseException | None:
    """The KeyboardInterrupt (or ``Interrupted``) that ``err`` was raised while handling."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return err
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return None


def write_new(folder: Path, name: str, write: Callable[[IO[bytes]], Any]) -> None:
    """A new file ``folder / name`` (umask permissions) written by ``write(fh)``.

    Not fsync'ed: a folder commit is atomic against interrupts and crashes of the process;
    after a power loss a run may be incomplete, which its readers detect (CRC, row counts,
    run id) and refuse. fsync costs seconds per save on slow disks.
    """
    fd = os.open(folder / name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    with os.fdopen(fd, "wb") as fh:
        write(fh)


def _rename_into_place(tmp: Path, target: Path) -> None:
    """Rename the complete folder ``tmp`` to ``target``; an old folder there is moved aside
    and deleted once the new one is in place.  Call with signals held."""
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
        # the new folder is not in place: put the last old one back where it was
        if asides and not os.path.lexists(target):
            with contextlib.suppress(OSError):
                os.rename(asides.pop(), target)
        raise
    finally:
        for aside in asides:
            shutil.rmtree(aside, ignore_errors=True)


@contextlib.contextmanager
def new_folder(target: Path) -> Iterator[Path]:
    """Write a folder as one unit: yields a new temporary folder next to ``target``.

    The files written into it (:func:`write_new`) get the umask's permissions, and the folder
    replaces ``target`` as a whole when the block ends (renamed with signals held; an old
    ``target`` is moved aside first and deleted after); on any error
    or interrupt before that, the temporary folder and the parents of ``target`` that were
    created for it are removed, and ``target`` is unchanged.
    """
    parent = target.parent
    made = []  # parent folders this write creates (removed again if it does not complete)
    p = parent
    while not p.exists():
        made.append(p)
        p = p.parent
    parent.mkdir(parents=True, exist_ok=True)
    remove_stale(parent, target.name)
    tmp = parent / f".{target.name}.ftoc-tmp-{os.getpid()}-{secrets.token_hex(4)}"
    created = False
    try:
        with signals_held():
            os.mkdir(tmp)
            created = True
            _UNFINISHED[tmp] = made
        yield tmp
        mode = umask_mode()
        for entry in os.scandir(tmp):  # extras may come from mkstemp (0600)
            if entry.is_file(follow_symlinks=False):
                os.chmod(entry.path, mode)
        with signals_held():
            _rename_into_place(tmp, target)
            created = False
            _UNFINISHED.pop(tmp, None)
    except BaseException as err:
        with signals_held():
            _remove_unfinished(tmp, made, remove_tmp=created)
        intr = interrupt_in(err)
        if intr is not None and intr is not err:  # e.g. zipfile's close() failing while
            raise intr from None                  # an interrupt unwinds through it
        raise


def json_safe(obj: Any) -> Any:
    """A JSON-safe copy of ``obj`` (dicts, lists, numpy values; non-finite floats as text)."""
    import numpy as np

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


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (``MemAvailable``), or None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None
