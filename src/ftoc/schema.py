"""One reader for every input table: scenario, study and tuning files.

A :class:`Table` is a mapping read at a dotted path (``plant.friction``).  Each of its
readers (:meth:`Table.number`, :meth:`Table.vector`, :meth:`Table.table`, ...) checks one
entry's type and shape and, on bad input, raises the table's error type itself, naming the
entry's full dotted key in the message and in ``.key``: a scenario's :class:`ScenarioError`,
a study's ``StudyError``, a tuning's ``TuneError``.  No key is ever recovered from the text
of a message.

The configuration classes read their own tables (``Friction.from_dict`` beside
``Friction.to_dict``); :func:`read_fields` reads the plain fields of a dataclass by their
declared type, so a field is declared once (name, type, default) and its file form follows.
Value *ranges* are the classes' own checks (``validate``), which name the same keys.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

from ftoc.errors import ScenarioError

__all__ = ["MISSING", "NONFINITE", "Table", "join", "choices", "number", "integer", "string",
           "boolean", "array", "vector", "field_names", "read_fields", "building", "read_toml"]

#: the error type of a table: called as ``error(message, key=dotted_key)``
ErrorType = Callable[..., Exception]


class _Missing:
    def __repr__(self) -> str:
        return "MISSING"


#: "no default": the entry is required
MISSING: Any = _Missing()

#: the spellings of non-finite floats a document may use (JSON has none of its own)
NONFINITE = {"inf": math.inf, "+inf": math.inf, "-inf": -math.inf, "nan": math.nan,
             "infinity": math.inf, "+infinity": math.inf, "-infinity": -math.inf}


def join(path: str, key: str) -> str:
    """``path.key`` (``key`` alone at the top)."""
    return f"{path}.{key}" if path else key


def choices(names: Sequence[str]) -> str:
    """``'a', 'b' or 'c'``."""
    q = [f"'{x}'" for x in names]
    return q[0] if len(q) == 1 else ", ".join(q[:-1]) + " or " + q[-1]


# --- one entry ------------------------------------------------------------------------------
def number(value: Any, key: str, error: ErrorType = ScenarioError, *,
           finite: bool = False) -> float:
    """A float from a number, or (unless ``finite``) from ``"inf"``/``"-inf"``/``"nan"``.

    ``finite`` refuses the non-finite values (``"KEY must be a finite number"``).
    """
    if finite:
        if (isinstance(value, bool) or not isinstance(value, int | float)
                or not math.isfinite(value)):
            raise error(f"{key} must be a finite number, got {value!r}", key=key)
        return float(value)
    if isinstance(value, bool):
        raise error(f"{key} must be a number, got {value!r}", key=key)
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str) and value.strip().lower() in NONFINITE:
        return NONFINITE[value.strip().lower()]
    raise error(f"{key} must be a number, got {type(value).__name__} {value!r}", key=key)


def integer(value: Any, key: str, error: ErrorType = ScenarioError, *,
            minimum: int | None = None) -> int:
    """An integer (a float of integral value is one); at least ``minimum`` when given."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise error(f"{key} must be an integer, got {type(value).__name__} {value!r}", key=key)
    if isinstance(value, float) and not (math.isfinite(value) and value == int(value)):
        raise error(f"{key} must be an integer, got {value!r}", key=key)
    if minimum is not None and value < minimum:
        raise error(f"{key} must be an integer >= {minimum}, got {value!r}", key=key)
    return int(value)


def string(value: Any, key: str, error: ErrorType = ScenarioError,
           options: Sequence[str] | None = None) -> str:
    """A string (one of ``options`` when given)."""
    if not isinstance(value, str):
        raise error(f"{key} must be a string, got {type(value).__name__} {value!r}", key=key)
    if options is not None and value not in options:
        opts = " or ".join(repr(c) for c in options)
        raise error(f"{key} must be {opts}, got {value!r}", key=key)
    return value


def boolean(value: Any, key: str, error: ErrorType = ScenarioError) -> bool:
    """``true`` or ``false``."""
    if not isinstance(value, bool):
        raise error(f"{key} must be true or false, got {value!r}", key=key)
    return value


def _shape(v: Any) -> tuple:
    if not isinstance(v, list):
        return ()
    return (len(v),) + (_shape(v[0]) if v else ())


def array(value: Any, key: str, error: ErrorType = ScenarioError, max_depth: int = 2) -> Any:
    """A number or a rectangular (nested) list of numbers, as floats, ``max_depth`` deep."""
    if not isinstance(value, list | tuple):
        try:
            return number(value, key, error)
        except Exception as err:
            if not isinstance(err, ValueError):
                raise
            kinds = ["a number", "a list of numbers", "a list of lists of numbers"]
            raise error(f"{key} must be {' or '.join(kinds[:max_depth + 1])}, got "
                        f"{type(value).__name__} {value!r}", key=key) from None
    if max_depth == 0:
        raise error(f"{key} must be a number, got a list {list(value)!r}", key=key)
    out = [array(v, f"{key}[{i}]", error, max_depth - 1) for i, v in enumerate(value)]
    if len({_shape(v) for v in out}) > 1:
        raise error(f"{key} must be a rectangular array (entries of equal shape), got "
                    f"{list(value)!r}", key=key)
    return out


def vector(value: Any, key: str, error: ErrorType = ScenarioError,
           length: int | None = None) -> list[float]:
    """A flat list of numbers (exactly ``length`` of them when given)."""
    if not isinstance(value, list | tuple):
        raise error(f"{key} must be a list of numbers, got {type(value).__name__} {value!r}",
                    key=key)
    out = [number(v, f"{key}[{i}]", error) for i, v in enumerate(value)]
    if length is not None and len(out) != length:
        raise error(f"{key} must have {length} entries, got {len(out)}", key=key)
    return out


# --- a table --------------------------------------------------------------------------------
class Table(Mapping):
    """A mapping read at the dotted ``path``; its errors are ``error`` naming the key.

    Parameters
    ----------
    value : mapping
        The table (anything else raises ``PATH must be a table``).
    path : str
        Its dotted path in the document (``""`` for the document itself).
    error : exception type
        Called as ``error(message, key=...)``: :class:`ScenarioError` (default), or a study's
        or a tuning's error type.
    root : str
        The key named by an error of the document itself (``path == ""``).
    """

    __slots__ = ("_d", "path", "error", "root")
    _d: dict[str, Any]

    def __init__(self, value: Any, path: str = "", error: ErrorType = ScenarioError, *,
                 root: str = "scenario"):
        self.path = path
        self.error = error
        self.root = root
        if isinstance(value, Table):
            value = value._d
        if not isinstance(value, Mapping):
            name = path or root
            raise error(f"{name} must be a table, got {type(value).__name__} {value!r}",
                        key=name)
        self._d = dict(value)

    # the mapping
    def __getitem__(self, name: str) -> Any:
        return self._d[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._d)

    def __len__(self) -> int:
        return len(self._d)

    def __repr__(self) -> str:
        return f"Table({self.path or self.root!r}, {self._d!r})"

    # naming
    def key(self, name: str | None = None) -> str:
        """The dotted key of entry ``name`` (of the table itself without one)."""
        if name is None:
            return self.path or self.root
        return join(self.path, str(name))

    def fail(self, message: str, name: str | None = None) -> NoReturn:
        """Raise the table's error naming entry ``name`` (the table without one)."""
        raise self.error(message, key=self.key(name))

    def only(self, allowed: Sequence[str]) -> Table:
        """Refuse the first key not in ``allowed`` (with the nearest allowed one as a hint)."""
        allowed = [str(a) for a in allowed]
        for name in self._d:
            if name not in allowed:
                hint = difflib.get_close_matches(str(name), allowed, n=1)
                extra = (f" (did you mean '{self.key(hint[0])}'?)" if hint
                         else f" (expected one of: {', '.join(allowed)})")
                key = self.key(str(name)) if self.path else ""  # "": the document itself
                raise self.error(f"unknown key '{self.key(str(name))}'{extra}", key=key)
        return self

    def require(self, name: str) -> Any:
        """The raw entry ``name``, which must be present."""
        if name not in self._d:
            self.fail(f"missing key '{self.key(name)}'", name)
        return self._d[name]

    def _read(self, name: str, default: Any, read: Callable[..., Any], **kw: Any) -> Any:
        if name not in self._d:
            if default is MISSING:
                self.fail(f"missing key '{self.key(name)}'", name)
            return default
        return read(self._d[name], self.key(name), self.error, **kw)

    # typed entries (``default``: the value when absent; MISSING: required)
    def number(self, name: str, default: Any = MISSING, *, finite: bool = False) -> Any:
        """A float (:func:`number`)."""
        return self._read(name, default, number, finite=finite)

    def integer(self, name: str, default: Any = MISSING, *, minimum: int | None = None) -> Any:
        """An integer (:func:`integer`)."""
        return self._read(name, default, integer, minimum=minimum)

    def string(self, name: str, default: Any = MISSING,
               options: Sequence[str] | None = None) -> Any:
        """A string (:func:`string`)."""
        return self._read(name, default, string, options=options)

    def boolean(self, name: str, default: Any = MISSING) -> Any:
        """A boolean (:func:`boolean`)."""
        return self._read(name, default, boolean)

    def array(self, name: str, default: Any = MISSING, max_depth: int = 2) -> Any:
        """A number or nested list of numbers (:func:`array`)."""
        return self._read(name, default, array, max_depth=max_depth)

    def vector(self, name: str, default: Any = MISSING, length: int | None = None) -> Any:
        """A list of numbers (:func:`vector`)."""
        return self._read(name, default, vector, length=length)

    def table(self, name: str, default: Any = MISSING) -> Table:
        """The sub-table ``name`` (``default``, a mapping, when absent)."""
        if name not in self._d:
            if default is MISSING:
                self.fail(f"missing table '[{self.key(name)}]'", name)
            return Table(default, self.key(name), self.error, root=self.root)
        return Table(self._d[name], self.key(name), self.error, root=self.root)

    def tables(self, name: str) -> list[Table]:
        """The array of tables ``name`` (``[[path.name]]``)."""
        v = self.require(name)
        if not isinstance(v, list | tuple):
            self.fail(f"{self.key(name)} must be an array of tables ([[{self.key(name)}]]), "
                      f"got {type(v).__name__} {v!r}", name)
        return [Table(x, f"{self.key(name)}[{i}]", self.error, root=self.root)
                for i, x in enumerate(v)]


# --- dataclasses: a field's file form from its declared type -------------------------------
def field_names(cls: type) -> tuple[str, ...]:
    """The names of the dataclass ``cls``'s constructor fields (its file keys)."""
    return tuple(f.name for f in dataclasses.fields(cls) if f.init)


def _reader(annotation: str, options: Sequence[str] | None = None
            ) -> Callable[[Table, str], Any] | None:
    """How a field declared with ``annotation`` (its text: ``from __future__ import
    annotations``) is read; None for a type the class reads itself.  ``options`` (the
    field's ``metadata["options"]``) are the values a string may take."""
    a = annotation.replace(" ", "")
    if a in ("float", "int|float", "float|int"):
        return lambda t, k: t.number(k)
    if a == "float|None":
        return lambda t, k: None if t[k] is None else t.number(k)
    if a == "int":
        return lambda t, k: t.integer(k)
    if a == "str":
        return lambda t, k: t.string(k, options=options)
    if a == "bool":
        return lambda t, k: t.boolean(k)
    if a == "Gain":  # a scalar, a vector or a diagonal matrix per joint
        return lambda t, k: t.array(k, max_depth=2)
    if a == "float|Sequence[float]":
        return lambda t, k: t.array(k, max_depth=1)
    if a == "tuple[float,float,float]":
        return lambda t, k: tuple(t.vector(k, length=3))
    if a in ("Sequence[float]", "tuple[float,...]"):
        return lambda t, k: t.vector(k)
    return None


def read_fields(t: Table, cls: type, skip: Sequence[str] = ()) -> dict[str, Any]:
    """The constructor arguments of dataclass ``cls`` that ``t`` gives, each read by its
    declared type (``Gain``: an array two deep; ``float | Sequence[float]``: one deep;
    ``float``, ``int``, ``str``, ``bool``; ``float | None``; a 3-tuple of floats).  A string
    field's ``metadata["options"]`` lists the values it may take.

    Fields in ``skip`` are the caller's to read; a field of another type raises
    ``TypeError`` (a bug of the class, not of the file).
    """
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init or f.name in skip or f.name not in t:
            continue
        read = _reader(f.type if isinstance(f.type, str) else getattr(f.type, "__name__", ""),
                       f.metadata.get("options"))
        if read is None:
            raise TypeError(f"{cls.__name__}.{f.name}: no file form for the type {f.type!r}; "
                            f"the class must read it itself")
        out[f.name] = read(t, f.name)
    return out


@contextmanager
def building(path: str, own: str | None = None) -> Iterator[None]:
    """Errors of a class built from the table at ``path``, named at ``path``.

    A :class:`ScenarioError` whose key is under ``own`` (the class's own name for its
    table, ``"Arm3"`` for a robot that may be the nominal ``robot`` or the true
    ``plant.robot``) is re-keyed under ``path`` (:meth:`ScenarioError.moved`); any other
    ``ValueError`` (a library's, naming no key) is keyed ``path``.
    """
    try:
        yield
    except ScenarioError as err:
        if own is not None and err.key is not None and (
                err.key == own or err.key.startswith((own + ".", own + "["))):
            raise err.moved(own, path) from err
        raise
    except ValueError as err:
        msg = " ".join(str(err).split())
        raise ScenarioError(msg if path in msg else f"{path}: {msg}", key=path) from err


def read_toml(path: str | Path, error: ErrorType, what: str,
              find: Callable[[str], Path | None], shipped: Callable[[], Iterable[str]]
              ) -> tuple[dict[str, Any], str, Path]:
    """``(document, text, file)`` of a TOML input file: ``path``, or the shipped file of that
    name (``find``; ``shipped`` lists the names for the error).

    Errors are ``error`` starting with the path: ``PATH: no such study file, and no shipped
    study of that name (shipped: ...)``, ``PATH: not valid TOML: ...`` (``what``: "study").
    """
    p = Path(path)
    if not p.is_file():
        found = find(str(path)) if not p.exists() else None
        if found is None:
            raise error(f"{p}: no such {what} file, and no shipped {what} of that name "
                        f"(shipped: {', '.join(shipped())})", key="")
        p = found
    try:
        text = p.read_text(encoding="utf-8")
        return tomllib.loads(text), text, p
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise error(f"{p}: not valid TOML: {err}", key="") from None
