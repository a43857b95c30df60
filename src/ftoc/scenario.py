"""Scenario files: TOML (or JSON) <-> the typed configuration objects of a run.

A scenario file is a TOML document (``docs/scenarios.md`` lists every key) with the tables
``[robot]``, ``[plant]`` (and its sub-tables), ``[reference]``, ``[funnel]``,
``[controller]``, ``[initial]`` and ``[sim]``.  The same structure as a JSON object is what
:meth:`ftoc.config.Scenario.to_dict` produces, so

    scenario_from_dict(sc.to_dict())

rebuilds a scenario that behaves like ``sc``; a run's ``metrics.json`` (``{"metrics": ...,
"scenario": ...}``, non-finite floats written as the strings ``"inf"``/``"nan"``) loads
directly, so a run can be repeated from that file alone.

Each configuration class reads its own table (``Plant.from_dict``, ``SimConfig.from_dict``,
... beside their ``to_dict``) with the one table reader of :mod:`ftoc.schema`, which names
the full dotted key of every unknown key, missing key, wrong type or shape
(``plant.frictoin``); each part's value ranges are then its ``validate`` (no part is
compiled here).  This module dispatches the tables, chooses the controller's defaults (the
paper's gains), and writes TOML.  What only the whole scenario can tell is
:func:`ftoc.config.validate_scenario`'s (:func:`check_scenario`).
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from ftoc.config import Scenario, SimConfig, validate_scenario
from ftoc.controllers import CONTROLLERS, FBCST
from ftoc.errors import TOP_KEYS, ScenarioError
from ftoc.funnel import Funnel
from ftoc.implementable import parse_limits
from ftoc.plant import Plant
from ftoc.reference import Reference
from ftoc.robots import ROBOT_TYPES, robot_from_dict
from ftoc.schema import NONFINITE, Table, choices, field_names, join

__all__ = ["load_scenario", "scenario_from_dict", "scenario_to_toml", "read_document",
           "controller_for", "check_scenario", "ScenarioError", "CONTROLLER_TYPES",
           "ROBOT_TYPES", "MAX_DEPTH"]

#: deepest nesting of tables and lists a scenario document may have (the real ones have 4)
MAX_DEPTH = 32

#: file spelling of each controller type -> name used by :func:`ftoc.paper.paper_controller`
CONTROLLER_TYPES = {typ: cls.name for typ, cls in CONTROLLERS.items()}

#: the top-level keys of a scenario document
_TOP_KEYS = TOP_KEYS


def _controller(t: Table, n: int):
    """``[controller]``: the law of ``type`` with the paper's gains for ``n`` joints as the
    defaults (:func:`ftoc.paper.paper_controller`), changed by the table's keys."""
    from ftoc.paper import paper_controller

    typ = t.string("type")
    if typ.lower() not in CONTROLLER_TYPES:
        t.fail(f"controller.type must be {choices(list(CONTROLLER_TYPES))}, got {typ!r}",
               "type")
    typ = typ.lower()
    base = paper_controller(CONTROLLER_TYPES[typ], n=n)
    return CONTROLLERS[typ].from_dict(t, base)


def _initial(t: Table, n: int) -> tuple[tuple[float, ...], tuple[float, ...] | None]:
    """``[initial]``: ``q0`` (required) and ``qd0``, in ``unit`` (rad or deg)."""
    t.only(("q0", "qd0", "unit"))
    unit = t.string("unit", "rad", options=("rad", "deg"))
    conv = math.radians if unit == "deg" else float
    q0 = t.vector("q0", length=n)
    qd0 = t.vector("qd0", None, length=n)
    return (tuple(conv(x) for x in q0),
            tuple(conv(x) for x in qd0) if qd0 is not None else None)


def controller_for(kind: str, current=None, n: int = 3):
    """The controller of type ``kind`` (``"bc"``, ``"fbcst"``, ``"proposed"``, ``"ppc"``).

    Switching from ``current`` keeps what the two laws share: FBCST and the proposed
    controller share every gain of eqs. (29)-(30), so those are kept (the proposed
    controller's observer then takes the paper's values); any switch to or from another law,
    which has different parameters, gives the paper's defaults
    (:func:`ftoc.paper.paper_controller`) for a robot of ``n`` joints.
    """
    from ftoc.paper import paper_controller

    kind = kind.lower()
    if kind not in CONTROLLER_TYPES:
        raise ValueError(f"controller must be {choices(list(CONTROLLER_TYPES))}, got {kind!r}")
    new = paper_controller(CONTROLLER_TYPES[kind], n=n)
    if current is None:
        return new
    if type(current) is type(new):
        return current
    if isinstance(current, FBCST) and isinstance(new, FBCST):  # FBCST <-> Proposed
        shared = {k: getattr(current, k) for k in field_names(FBCST)}
        return replace(new, **shared)
    return new


# --- public API ----------------------------------------------------------------------------
def scenario_from_dict(d: Mapping, *, default_name: str = "scenario") -> Scenario:
    """Build and validate a :class:`~ftoc.config.Scenario` from a parsed scenario document.

    Parameters
    ----------
    d : mapping
        A parsed TOML document, the output of ``Scenario.to_dict()`` (possibly through JSON,
        with ``"inf"``/``"nan"`` strings for non-finite floats), or a run's ``metrics.json``
        (``{"metrics": ..., "scenario": ...}``), whose ``scenario`` is used.
    default_name : str
        The scenario's name when ``d`` has no ``name``.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        (a ``ValueError``) On an unknown or missing key, a value of the wrong type, shape or
        range, or a document nested deeper than :data:`MAX_DEPTH`; the message and ``.key``
        name the full dotted key (``plant.friction.b``).  No other exception escapes for any
        input.  What only a run can refuse (the initial error outside the bounds, a noise hold
        that is not a multiple of dt) is checked by :func:`check_scenario`, which the command
        line calls before any computation, and again by the engine.
    """
    section = "scenario"
    try:
        t = Table(d, "", root="scenario")
        _check_depth(t)
        if "scenario" in t and "metrics" in t:  # a run's metrics.json
            t.only(("metrics", "scenario"))
            t = Table(t["scenario"], "", root="scenario")
        t.only(_TOP_KEYS)
        section = "name"
        name = t.string("name", default_name)
        section = "robot"
        robot = robot_from_dict(t.table("robot", {}), "robot")
        n = robot.n
        section = "plant"
        plant = Plant.from_dict(t.table("plant", {}), nominal=robot)
        plant.validate()
        section = "sim"
        sim = SimConfig.from_dict(t.table("sim", {}))
        for key in ("reference", "funnel", "controller", "initial"):
            if key not in t:
                raise ScenarioError(f"missing table '[{key}]'", key=key)
        section = "reference"
        reference = Reference.from_dict(t.table("reference"), n)
        section = "funnel"
        funnel = Funnel.from_dict(t.table("funnel"))
        funnel.validate(n)
        section = "controller"
        controller = _controller(t.table("controller"), n)
        controller.validate(n)
        section = "initial"
        q0, qd0 = _initial(t.table("initial"), n)
        section = "implementable"
        limits = parse_limits(t.table("implementable", {}), "implementable", ScenarioError)
        section = "scenario"
        sc = Scenario(robot=robot, plant=plant, reference=reference, funnel=funnel,
                      controller=controller, q0=q0, qd0=qd0, sim=sim, name=name,
                      implementable=limits)
        limits.resolve_own(sc.to_dict())  # a per-joint list of the wrong length: named
        return sc
    except ScenarioError:
        raise
    except ValueError as err:  # a library's own check, naming no key: the table at fault
        msg = " ".join(str(err).split())
        raise ScenarioError(msg if section in msg else f"{section}: {msg}",
                            key=section) from err
    except (TypeError, OverflowError, KeyError, IndexError, AttributeError, ArithmeticError,
            RecursionError, MemoryError) as err:  # a value no check anticipated
        msg = " ".join(str(err).split())[:200]
        raise ScenarioError(f"{section}: invalid value ({type(err).__name__}: {msg})",
                            key=section) from err


def _check_depth(d: Mapping) -> None:
    """Refuse a document nested deeper than :data:`MAX_DEPTH` (iteratively: no recursion)."""
    stack: list[tuple[Any, str, int]] = [(d, "", 0)]
    while stack:
        v, path, depth = stack.pop()
        if depth > MAX_DEPTH:
            top = path.split(".")[0].split("[")[0] or "scenario"
            raise ScenarioError(f"{path or 'scenario'} is nested deeper than {MAX_DEPTH} "
                                f"levels (a scenario has at most 4)", key=top)
        if isinstance(v, Mapping):
            stack.extend((x, join(path, str(k)), depth + 1) for k, x in v.items())
        elif isinstance(v, list | tuple):
            stack.extend((x, f"{path}[{i}]", depth + 1) for i, x in enumerate(v))


def check_scenario(sc: Scenario) -> None:
    """Check what only the whole scenario can tell, before any computation.

    :func:`ftoc.config.validate_scenario`, the check every engine makes too (through
    :func:`ftoc.loop.prepare`): the true and nominal robots, the reference and the initial
    state have the same joints; the initial state is finite and its error lies strictly
    inside the bounds at t = 0; the noise's hold is a multiple of ``sim.dt``; ...  The
    command line calls it after its overrides (``--duration``, ``--sample-period``,
    ``--set``), before any computation; :func:`scenario_from_dict` does not (a study may
    record such a point as a failed run).

    Raises
    ------
    ScenarioError
        Naming the key at fault (``initial.q0``, ``plant.noise.hold``, ...).
    """
    validate_scenario(sc)


def read_document(path: str | Path) -> dict:
    """Parse a scenario file: ``.toml``, ``.json`` or a run folder holding ``metrics.json``.

    Raises
    ------
    ScenarioError
        Naming the file when it is not TOML/JSON, not an object, or nested too deeply.
    OSError
        When the file cannot be read.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "metrics.json"
    suffix = p.suffix.lower()
    if suffix not in (".toml", ".json"):
        raise ScenarioError("a scenario file must end in .toml or .json", key="", file=p)
    with open(p, "rb") as fh:
        data = fh.read()
    try:
        if suffix == ".toml":
            doc = tomllib.loads(data.decode("utf-8"))
        else:
            doc = json.loads(data)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as err:
        msg = " ".join(str(err).split())
        raise ScenarioError(f"not valid {suffix[1:].upper()}: {msg}", key="",
                            file=p) from None
    except RecursionError:
        raise ScenarioError(f"not valid {suffix[1:].upper()}: nested too deeply (a scenario "
                            f"has at most {MAX_DEPTH} levels)", key="", file=p) from None
    if not isinstance(doc, dict):
        raise ScenarioError("a scenario must be a JSON object", key="", file=p)
    return doc


def load_scenario(path_or_dict: str | Path | Mapping) -> Scenario:
    """Load a scenario from a TOML/JSON file, a run folder, a shipped scenario's name
    (``"paper_reproduction"``, see :func:`ftoc.catalog.shipped`) or a parsed mapping.

    A file's stem is the scenario's name unless the file sets ``name``.  See
    :func:`scenario_from_dict` for the accepted content; a file's errors are
    :class:`ScenarioError` whose message starts with its path
    (``"x.toml: unknown key 'plant.frictoin'"``) and whose ``.file`` is that path.  A missing
    or unreadable file raises ``OSError``.
    """
    if isinstance(path_or_dict, Mapping):
        return scenario_from_dict(path_or_dict)
    from ftoc.catalog import resolve

    p = resolve(path_or_dict)  # a file or folder, else a shipped scenario's name
    doc = read_document(p)
    try:
        return scenario_from_dict(doc, default_name=p.stem if p.is_file() else p.name)
    except ScenarioError as err:
        raise err.with_file(p) from err


# --- writing TOML --------------------------------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        if v.lower() in NONFINITE:
            return _toml_value(NONFINITE[v.lower()])
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"cannot write {v!r} to TOML")


def _is_table_array(v) -> bool:
    return isinstance(v, list | tuple) and len(v) > 0 and all(isinstance(x, Mapping) for x in v)


def _toml_table(d: Mapping, path: str, out: list[str]) -> None:
    scalars = {k: v for k, v in d.items() if not isinstance(v, Mapping) and v is not None
               and not _is_table_array(v)}
    tables = {k: v for k, v in d.items() if isinstance(v, Mapping)}
    arrays = {k: v for k, v in d.items() if _is_table_array(v)}  # [[path.k]]
    if path and (scalars or not (tables or arrays)):
        out.append(f"\n[{path}]")
    for k, v in scalars.items():
        out.append(f"{k} = {_toml_value(v)}")
    for k, v in tables.items():
        _toml_table(v, join(path, k), out)
    for k, v in arrays.items():
        for x in v:
            out.append(f"\n[[{join(path, k)}]]")
            for kk, vv in x.items():
                if isinstance(vv, Mapping) or _is_table_array(vv):
                    raise ValueError(f"cannot write the nested table {join(path, k)}.{kk} "
                                     f"to TOML")
                if vv is not None:
                    out.append(f"{kk} = {_toml_value(vv)}")


def scenario_to_toml(scenario: Scenario | Mapping) -> str:
    """The scenario (or its ``to_dict()``) as a TOML document that :func:`load_scenario` reads.

    Angles are written in rad (``q0``) and in the reference's own unit.
    """
    d = scenario.to_dict() if isinstance(scenario, Scenario) else dict(scenario)
    if "scenario" in d and "metrics" in d:
        d = dict(d["scenario"])
    sim = dict(d.get("sim", {}))
    for key in ("rms_window", "metrics_window"):
        rw = sim.get(key)
        if isinstance(rw, list) and len(rw) == 2 and rw[1] is None:
            sim[key] = [rw[0], "end"]
    d["sim"] = sim
    out: list[str] = ["# ftoc scenario (docs/scenarios.md)"]
    _toml_table(d, "", out)
    return "\n".join(out) + "\n"
