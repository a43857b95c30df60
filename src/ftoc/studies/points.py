"""Points of a study: dotted-key setting, grid cells, random draws from ``SeedSequence``.

Determinism: sample ``j`` of every grid cell draws its ``[random]`` values from
``numpy.random.default_rng(SeedSequence(seed, spawn_key=(j,)))``, key by key in the order
of the file.  The values depend on (root seed, sample index) only, not on the worker, the
order of completion or the grid cell (so the cells share their draws: controllers are
compared on the same payloads, forces and noise: common random numbers).

Point ``index = cell * samples + j``; the cells are the product of the ``[grid]`` axes in
file order (the last axis varies fastest).
"""

from __future__ import annotations

import copy
import functools
import itertools
import json
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ftoc._files import json_safe
from ftoc.studies.spec import StudyError, StudySpec

__all__ = ["set_key", "get_key", "apply_params", "Point", "Cell", "cells", "point_rng",
           "generate_points", "point_doc", "check_study", "n_points", "with_stop"]

_SEG = re.compile(r"^([A-Za-z_]\w*)((?:\[\d+\])*)$")


def _segments(dotted: str) -> list[str | int]:
    """``"plant.force.values[0][2]"`` -> ``["plant", "force", "values", 0, 2]``."""
    out: list[str | int] = []
    for part in dotted.split("."):
        m = _SEG.match(part)
        if not m:
            raise ValueError(f"bad key '{dotted}': {part!r} is not a name with optional [i] "
                             f"indices")
        out.append(m.group(1))
        out += [int(i) for i in re.findall(r"\[(\d+)\]", m.group(2))]
    return out


def _path_text(segs) -> str:
    text = ""
    for s in segs:
        text += f"[{s}]" if isinstance(s, int) else (f".{s}" if text else s)
    return text


def set_key(doc: Mapping, dotted: str, value: Any) -> dict:
    """A deep copy of ``doc`` with ``dotted`` set to ``value``.

    Parameters
    ----------
    doc : mapping
        A nested scenario dict (``Scenario.to_dict()``).
    dotted : str
        Table keys joined by dots, each optionally followed by list indices:
        ``"plant.noise.seed"``, ``"plant.force.values[0][2]"`` (the z component of the first
        force vector).
    value
        The new value.

    Returns
    -------
    dict

    Raises
    ------
    ValueError
        Naming the key, when a table on the path is missing or an index is out of range.
        (A new last key of an existing table is allowed; the scenario parser then names it
        if it is unknown.)
    """
    out = copy.deepcopy(dict(doc))
    _set_in(out, dotted, value)
    return out


def _set_in(out: dict, dotted: str, value: Any) -> None:
    """:func:`set_key` on ``out`` itself (no copy; the same checks and errors)."""
    segs = _segments(dotted)
    node: Any = out
    for i, seg in enumerate(segs[:-1]):
        if isinstance(seg, int):
            if not isinstance(node, list) or not -len(node) <= seg < len(node):
                raise ValueError(f"key '{dotted}': index [{seg}] out of range for "
                                 f"'{_path_text(segs[:i])}'")
        elif not isinstance(node, dict) or seg not in node:
            raise ValueError(f"unknown key '{_path_text(segs[:i + 1])}' in '{dotted}'")
        node = node[seg]
    last = segs[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or not 0 <= last < len(node):
            raise ValueError(f"key '{dotted}': index [{last}] out of range for "
                             f"'{_path_text(segs[:-1])}'")
    elif not isinstance(node, dict):
        raise ValueError(f"key '{dotted}': '{_path_text(segs[:-1])}' is not a table")
    node[last] = value


def get_key(doc: Mapping, dotted: str) -> Any:
    """The value at ``dotted`` (same syntax as :func:`set_key`); ``KeyError`` if absent."""
    node: Any = doc
    for seg in _segments(dotted):
        try:
            node = node[seg]
        except (KeyError, IndexError, TypeError):
            raise KeyError(dotted) from None
    return node


def apply_params(doc: Mapping, params: Mapping[str, Any]) -> dict:
    """``doc`` with every dotted key of ``params`` set.

    ``controller.type`` is applied first and switches the controller as
    ``ftoc simulate --controller`` does (:func:`ftoc.scenario.controller_for`: FBCST <->
    proposed keep the shared gains, BC gets the paper's); the other keys follow in order, so
    a gain set with the type applies to the new controller.  Setting
    ``sim.timing = "continuous"`` (without ``sim.sample_period``) clears the base's unused
    ``sim.sample_period``.
    """
    # one deep copy, every key then set in it (a copy per key was most of the time of
    # checking a study of thousands of points); each value is copied, so that a later key
    # inside it never changes the caller's ``params``
    if "controller.type" in params:
        out = _switch_controller(doc, params["controller.type"])
    else:
        out = copy.deepcopy(dict(doc))
    for key, value in params.items():
        if key != "controller.type":
            _set_in(out, key, copy.deepcopy(value))
    if params.get("sim.timing") == "continuous" and "sim.sample_period" not in params and \
            isinstance(out.get("sim"), dict) and out["sim"].get("sample_period") is not None:
        _set_in(out, "sim.sample_period", None)
    return out


def _switch_controller(doc: Mapping, kind: Any) -> dict:
    if not isinstance(kind, str):
        raise ValueError(f"controller.type must be 'bc', 'fbcst' or 'proposed', got {kind!r}")
    out = copy.deepcopy(dict(doc))
    out["controller"] = json.loads(_switched(kind.lower(), json.dumps(doc, sort_keys=True)))
    return out


@functools.lru_cache(maxsize=64)
def _switched(kind: str, doc_json: str) -> str:
    """The controller table (JSON) of ``doc`` switched to ``kind`` (cached: a study switches
    the same few base documents many times)."""
    from ftoc.scenario import controller_for, scenario_from_dict

    sc = scenario_from_dict(json.loads(doc_json))
    new = controller_for(kind, sc.controller, n=sc.robot.n)
    return json.dumps(json_safe(sc.with_(controller=new).to_dict()["controller"]))


@dataclass(frozen=True)
class Cell:
    """A grid cell: its index, its dotted-key values and a label (``"controller.type=bc"``)."""

    index: int
    params: dict
    label: str
    axes: dict


@dataclass(frozen=True)
class Point:
    """One run of a study.

    Attributes
    ----------
    index : int
        Its row in the store.
    phase : str
        ``"grid"`` (no ``[random]``), ``"random"`` or ``"worst_case"``.
    cell : int
        Its grid cell.
    params : dict
        Every dotted key set on the base scenario (after ``[set]``): the cell's and the draws.
    sample : int
        The sample index in the cell (random), evaluation index (worst case), else 0.
    """

    index: int
    phase: str
    cell: int
    params: dict
    sample: int = 0


def _fmt(v: Any) -> str:
    return json.dumps(v) if isinstance(v, str) else f"{v}"


def cells(spec: StudySpec) -> list[Cell]:
    """The grid cells (one, with no parameters, when there is no ``[grid]``)."""
    axes = list(spec.grid)
    out = []
    for i, combo in enumerate(itertools.product(*(spec.grid[a] for a in axes))):
        params: dict[str, Any] = {}
        labels = []
        shown: dict[str, Any] = {}
        for axis, value in zip(axes, combo, strict=True):
            if isinstance(value, Mapping):
                entry = {k: v for k, v in value.items() if k != "label"}
                params.update(entry)
                text = value.get("label") or ", ".join(f"{k}={_fmt(v)}"
                                                       for k, v in entry.items())
                labels.append(f"{axis}: {text}" if "." not in axis else text)
                shown[axis] = text
            else:
                params[axis] = value
                labels.append(f"{axis}={_fmt(value)}")
                shown[axis] = value
        out.append(Cell(index=i, params=params, label="; ".join(labels) or "base", axes=shown))
    return out


def n_points(spec: StudySpec) -> int:
    """The number of grid/random points (the worst-case runs come after them)."""
    return len(cells(spec)) * spec.samples


def point_rng(seed: int, sample: int) -> np.random.Generator:
    """The generator of sample ``sample``: ``SeedSequence(seed, spawn_key=(sample,))``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(sample,)))


def draw(spec: StudySpec, sample: int) -> dict:
    """The ``[random]`` values of sample ``sample`` (key order of the file)."""
    rng = point_rng(spec.seed, sample)
    return {k: json_safe(dist.sample(rng)) for k, dist in spec.random.items()}


def base_doc(spec: StudySpec) -> dict:
    """The base scenario with the ``[set]`` overrides."""
    return apply_params(spec.base_doc, spec.overrides) if spec.overrides else \
        copy.deepcopy(spec.base_doc)


def generate_points(spec: StudySpec) -> Iterator[Point]:
    """Every grid/random point of ``spec``, in index order (a generator)."""
    phase = "random" if spec.random else "grid"
    for cell in cells(spec):
        for j in range(spec.samples):
            params = dict(cell.params)
            if spec.random:
                params.update(draw(spec, j))
            yield Point(index=cell.index * spec.samples + j, phase=phase, cell=cell.index,
                        params=params, sample=j)


def point_doc(spec: StudySpec, params: Mapping[str, Any], *, base: dict | None = None) -> dict:
    """The scenario dict of a point with parameters ``params``."""
    return apply_params(base if base is not None else base_doc(spec), params)


def with_stop(spec: StudySpec, doc: dict, index: int) -> dict:
    """The scenario dict of point ``index`` with the study's ``stop_on`` (``sim.stop_on``)
    when it is a grid/random point: the worst-case search's points (after
    :func:`n_points`) run whole, since the search ranks them by a whole run's metric."""
    stop_on = getattr(spec, "stop_on", "end")
    if stop_on == "end" or index >= n_points(spec):
        return doc
    return set_key(doc, "sim.stop_on", stop_on)


def check_study(spec: StudySpec) -> None:
    """Build and validate every point (and the corners of the worst-case box) before any run.

    Raises
    ------
    StudyError
        Naming the section, the key and the point.
    """
    from ftoc.scenario import scenario_from_dict

    try:
        base = base_doc(spec)
        scenario_from_dict(base)
    except ValueError as err:
        raise StudyError(f"[set]: {err}") from None
    spec.limits.resolve(base, StudyError)  # a per-joint list of the wrong length: named
    clash = set(spec.random) & {k for c in cells(spec) for k in c.params}
    if clash:
        raise StudyError(f"key {sorted(clash)[0]!r} is both a [grid] axis and a [random] key")
    cell_docs = {}
    for cell in cells(spec):
        try:
            doc = point_doc(spec, cell.params, base=base)
            scenario_from_dict(doc)
        except ValueError as err:
            raise StudyError(f"[grid] cell {cell.index} ({cell.label}): {err}") from None
        cell_docs[cell.index] = doc
        if spec.window is not None:  # a window outside the run: a named error, not NaN
            dur = float(doc["sim"]["duration"])
            t0, t1 = spec.window
            if t0 >= dur or (t1 is not None and t1 > dur):
                raise StudyError(f"study.window = [{t0:g}{'' if t1 is None else f', {t1:g}'}]"
                                 f" s lies outside the run of cell {cell.index} ({cell.label}"
                                 f": sim.duration = {dur:g} s)")
    if spec.random:
        for p in generate_points(spec):
            drawn = {k: p.params[k] for k in spec.random}
            try:
                scenario_from_dict(apply_params(cell_docs[p.cell], drawn))
            except ValueError as err:
                raise StudyError(f"[random] point {p.index} (sample {p.sample}, "
                                 f"{_show(drawn)}): {err}") from None
    if spec.worst_case is not None:
        box = spec.worst_case.box
        for cell in cells(spec):
            for corner in (0, 1):
                params = {k: v[corner] for k, v in box.items()}
                try:
                    scenario_from_dict(apply_params(cell_docs[cell.index], params))
                except ValueError as err:
                    raise StudyError(f"[worst_case] box {'low' if corner == 0 else 'high'} "
                                     f"corner, cell {cell.index} ({cell.label}): {err}"
                                     ) from None


def _show(params: Mapping) -> str:
    return ", ".join(f"{k}={_fmt(v)}" for k, v in params.items())
