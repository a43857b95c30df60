"""``--set KEY=VALUE``: change a scenario's values from the command line, as an edited file would.

Each override sets one dotted key (``controller.observer.gamma``, ``plant.robot.payload``,
``sim.duration``: the keys of ``docs/scenarios.md``) in the parsed scenario document *before*
it is validated, so that a run with ``--set`` is the run of the edited file, and bad keys or
values get the same named errors (``unknown key 'plant.frictoin'``, ``sim.duration must be a
number``).  Values are JSON (``500``, ``[1, 2, 3]``, ``true``, ``"fbcst"``); a value that is not
JSON is taken as a string, so ``controller.type=fbcst`` works without quotes; ``null``
removes the key (as deleting its line would), e.g. ``controller.observer=null``.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ftoc.config import Scenario

__all__ = ["parse_set", "apply_sets", "load_with_sets"]


def parse_set(text: str) -> tuple[str, Any]:
    """Split ``"KEY=VALUE"`` into the dotted key and its value (JSON, else the raw string).

    Raises
    ------
    ValueError
        If there is no ``=``, the key is empty or has an empty part (``a..b``).
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ValueError(f"--set takes KEY=VALUE (a dotted key of docs/scenarios.md and a "
                         f"JSON value), got {text!r}")
    if any(not part for part in key.split(".")):
        raise ValueError(f"--set {key}: empty part in the dotted key")
    raw = raw.strip()
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key, value


def apply_sets(doc: Mapping, sets: Iterable[tuple[str, Any] | str]) -> dict:
    """A copy of the scenario document ``doc`` with each ``(dotted key, value)`` set.

    Missing tables on the way are created (an unknown one is then refused by the scenario's
    validation, naming it).  In a run's ``metrics.json`` the keys are those of its
    ``scenario`` entry.

    Raises
    ------
    ValueError
        If a key goes through a value that is not a table (``sim.duration.x``).
    """
    out = copy.deepcopy(dict(doc))
    root = out["scenario"] if "scenario" in out and "metrics" in out else out
    for item in sets:
        key, value = parse_set(item) if isinstance(item, str) else item
        parts = key.split(".")
        node = root
        for i, part in enumerate(parts[:-1]):
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            elif not isinstance(nxt, dict):
                where = ".".join(parts[:i + 1])
                raise ValueError(f"--set {key}: '{where}' is a value, not a table")
            node = nxt
        if value is None:  # TOML has no null: null removes the key, as deleting its line
            node.pop(parts[-1], None)
        else:
            node[parts[-1]] = value
    return out


def load_with_sets(source: str | Path, sets: Iterable[tuple[str, Any] | str] = ()) -> Scenario:
    """Load a scenario file, run folder or shipped name, with the overrides ``sets`` applied.

    Without overrides this is :func:`ftoc.load_scenario`.  Errors are those of the edited
    file, prefixed with the file and the overrides.
    """
    from ftoc.catalog import resolve
    from ftoc.scenario import load_scenario, read_document, scenario_from_dict

    sets = [parse_set(s) if isinstance(s, str) else s for s in sets]
    if not sets:
        return load_scenario(source)
    p = resolve(source)
    doc = apply_sets(read_document(p), sets)
    shown = " ".join(f"{k}={json.dumps(v)}" for k, v in sets)
    try:
        return scenario_from_dict(doc, default_name=p.stem if p.is_file() else p.name)
    except ValueError as err:
        raise ValueError(f"{p} with --set {shown}: {err}") from err
