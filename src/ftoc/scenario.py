"""Scenario files: TOML (or JSON) <-> the typed configuration objects of a run.

A scenario file is a TOML document (``docs/scenarios.md`` lists every key) with the tables
``[robot]``, ``[plant]`` (and its sub-tables), ``[reference]``, ``[funnel]``,
``[controller]``, ``[initial]`` and ``[sim]``.  The same structure as a JSON object is what
:meth:`ftoc.config.Scenario.to_dict` produces, so

    scenario_from_dict(sc.to_dict())

rebuilds a scenario that behaves like ``sc``; a run's ``metrics.json`` (``{"metrics": ...,
"scenario": ...}``, non-finite floats written as the strings ``"inf"``/``"nan"``) loads
directly, so a run can be repeated from that file alone.

This module checks what only the file boundary can check: that every key is known (an
unknown key raises ``ValueError`` naming its full dotted path, e.g. ``plant.frictoin``), that
values have the right type and length, and units.  Value ranges are checked by the
configuration classes themselves (on construction or ``compile``); their errors are re-raised
here with the full dotted key of the file.
"""

from __future__ import annotations

import difflib
import json
import math
import re
import tomllib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

from ftoc.actuators import (
    Actuator,
    ForceLoop,
    HydraulicActuator,
    HydraulicJoint,
    IdealActuator,
    LagActuator,
    ServoValve,
)
from ftoc.config import INTEGRATORS, Scenario, SimConfig, check_digital, multiple_of_dt
from ftoc.controllers import CONTROLLERS, FBCST
from ftoc.errors import ScenarioError, key_in
from ftoc.funnel import ExponentialBound, Funnel
from ftoc.observers import DISCRETISATIONS, NESO, LinearESO
from ftoc.plant import ENGINES, ActuatorFault, ForceProfile, Friction, MeasurementNoise, Plant
from ftoc.reference import Reference
from ftoc.robots import Arm3, RobotModel
from ftoc.sensors import ORDERS, ROUNDINGS, Encoder

__all__ = ["load_scenario", "scenario_from_dict", "scenario_to_toml", "read_document",
           "controller_for", "check_scenario", "ScenarioError", "CONTROLLER_TYPES",
           "ROBOT_TYPES", "MAX_DEPTH"]

#: deepest nesting of tables and lists a scenario document may have (the real ones have 4)
MAX_DEPTH = 32

#: file spelling of each controller type -> name used by :func:`ftoc.paper.paper_controller`
CONTROLLER_TYPES = {typ: cls.name for typ, cls in CONTROLLERS.items()}

_NONFINITE = {"inf": math.inf, "+inf": math.inf, "-inf": -math.inf, "nan": math.nan,
              "infinity": math.inf, "+infinity": math.inf, "-infinity": -math.inf}


# --- key and type checks at the file boundary ----------------------------------------------
def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _table(value: Any, path: str) -> dict:
    if not isinstance(value, Mapping):
        raise ValueError(f"{path} must be a table, got {type(value).__name__} {value!r}")
    return dict(value)


def _check_keys(d: Mapping, path: str, allowed) -> None:
    """Raise ``ValueError`` naming the first key of ``d`` not in ``allowed``."""
    allowed = list(allowed)
    for key in d:
        if key not in allowed:
            hint = difflib.get_close_matches(str(key), allowed, n=1)
            extra = (f" (did you mean '{_join(path, hint[0])}'?)" if hint
                     else f" (expected one of: {', '.join(allowed)})")
            raise ValueError(f"unknown key '{_join(path, str(key))}'{extra}")


def _number(value: Any, key: str) -> float:
    """A float from a TOML/JSON number, or from the strings ``"inf"``/``"-inf"``/``"nan"``."""
    if isinstance(value, bool):
        raise ValueError(f"{key} must be a number, got {value!r}")
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str) and value.strip().lower() in _NONFINITE:
        return _NONFINITE[value.strip().lower()]
    raise ValueError(f"{key} must be a number, got {type(value).__name__} {value!r}")


def _integer(value: Any, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{key} must be an integer, got {type(value).__name__} {value!r}")
    if isinstance(value, float) and not (math.isfinite(value) and value == int(value)):
        raise ValueError(f"{key} must be an integer, got {value!r}")
    return int(value)


def _string(value: Any, key: str, choices=None) -> str:
    if not isinstance(value, str):
        raise ValueError(f"{key} must be a string, got {type(value).__name__} {value!r}")
    if choices is not None and value not in choices:
        opts = " or ".join(repr(c) for c in choices)
        raise ValueError(f"{key} must be {opts}, got {value!r}")
    return value


def _array(value: Any, key: str, max_depth: int = 2):
    """A number or a rectangular (nested) list of numbers, as floats (up to ``max_depth``)."""
    if not isinstance(value, list | tuple):
        try:
            return _number(value, key)
        except ValueError:
            kinds = ["a number", "a list of numbers", "a list of lists of numbers"]
            raise ValueError(f"{key} must be {' or '.join(kinds[:max_depth + 1])}, got "
                             f"{type(value).__name__} {value!r}") from None
    if max_depth == 0:
        raise ValueError(f"{key} must be a number, got a list {list(value)!r}")
    out = [_array(v, f"{key}[{i}]", max_depth - 1) for i, v in enumerate(value)]
    shapes = {_shape(v) for v in out}
    if len(shapes) > 1:
        raise ValueError(f"{key} must be a rectangular array (entries of equal shape), "
                         f"got {list(value)!r}")
    return out


def _shape(v) -> tuple:
    if not isinstance(v, list):
        return ()
    return (len(v),) + (_shape(v[0]) if v else ())


def _vector(value: Any, key: str, length: int | None = None) -> list[float]:
    """A flat list of numbers (exactly ``length`` of them when given)."""
    if not isinstance(value, list | tuple):
        raise ValueError(f"{key} must be a list of numbers, got {type(value).__name__} "
                         f"{value!r}")
    out = [_number(v, f"{key}[{i}]") for i, v in enumerate(value)]
    if length is not None and len(out) != length:
        raise ValueError(f"{key} must have {length} entries, got {len(out)}")
    return out


@contextmanager
def _named(prefixes: Mapping[str, str]) -> Iterator[None]:
    """Re-raise a configuration class's ``ValueError`` with the file's full dotted key.

    ``prefixes`` maps a key as the class spells it (``"friction."``) to the file's key
    (``"plant.friction."``); every occurrence that starts a name is replaced.
    """
    try:
        yield
    except ValueError as err:
        msg = str(err)
        new_msg = msg
        for old, new in prefixes.items():
            new_msg = re.sub(rf"(?<![\w.]){re.escape(old)}", new, new_msg)
        if new_msg == msg:
            raise
        raise ValueError(new_msg) from err


def _get(d: Mapping, key: str, path: str, conv: Callable, default=None, *, required=False,
         **kw):
    if key not in d:
        if required:
            raise ValueError(f"missing key '{_join(path, key)}'")
        return default
    return conv(d[key], _join(path, key), **kw)


# --- robots --------------------------------------------------------------------------------
_ARM3_KEYS = ("type", "lengths", "masses", "g", "mass_model", "payload", "mass_scale")


def _arm3(d: dict, path: str) -> Arm3:
    _check_keys(d, path, _ARM3_KEYS)
    kw: dict[str, Any] = {}
    for key in ("lengths", "masses", "mass_scale"):
        if key in d:
            kw[key] = tuple(_vector(d[key], _join(path, key), 3))
    for key in ("g", "payload"):
        if key in d:
            kw[key] = _number(d[key], _join(path, key))
    if "mass_model" in d:
        kw["mass_model"] = _string(d["mass_model"], _join(path, "mass_model"),
                                   ("point", "rod"))
    with _named({"Arm3.": f"{path}."}):
        return Arm3(**kw)


_URDF_KEYS = ("type", "path", "example_robot_data", "ee_frame", "locked_joints",
              "locked_positions", "payload", "mass_scale")


def _urdf(d: dict, path: str) -> RobotModel:
    """A URDF manipulator (:class:`ftoc.robots.urdf.UrdfRobot`, needs Pinocchio)."""
    _check_keys(d, path, _URDF_KEYS)
    if ("path" in d) == ("example_robot_data" in d):
        raise ValueError(f"{path} needs exactly one of '{path}.path' (a URDF file) and "
                         f"'{path}.example_robot_data' (a file of that package)")
    from ftoc.robots.urdf import UrdfRobot, _pinocchio, example_robot_data_path

    _pinocchio(f"{path}.type = 'urdf'")  # without Pinocchio: MissingExtra naming the extra
    if "path" in d:
        file = _string(d["path"], f"{path}.path")
    else:
        rel = _string(d["example_robot_data"], f"{path}.example_robot_data")
        try:
            file = str(example_robot_data_path(rel))
        except FileNotFoundError as err:
            raise ValueError(f"{path}.example_robot_data: {err}") from None
    kw: dict[str, Any] = {}
    if d.get("ee_frame") is not None:
        kw["ee_frame"] = _string(d["ee_frame"], f"{path}.ee_frame")
    if "locked_joints" in d:
        joints = d["locked_joints"]
        if not isinstance(joints, list | tuple):
            raise ValueError(f"{path}.locked_joints must be a list of joint names, "
                             f"got {joints!r}")
        kw["locked_joints"] = [_string(j, f"{path}.locked_joints[{i}]")
                               for i, j in enumerate(joints)]
    lp = d.get("locked_positions")
    if isinstance(lp, Mapping):
        kw["locked_positions"] = {str(k): _number(v, f"{path}.locked_positions.{k}")
                                  for k, v in lp.items()}
    elif lp is not None:
        kw["locked_positions"] = _vector(lp, f"{path}.locked_positions")
    for key in ("payload", "mass_scale"):
        if key in d:
            kw[key] = _number(d[key], f"{path}.{key}")
    if not Path(file).is_file():
        raise ValueError(f"{path}.path: no such URDF file: {file}")
    with _named({"UrdfRobot.": f"{path}."}), _quiet_fd2():
        return UrdfRobot.from_urdf(file, **kw)


@contextmanager
def _quiet_fd2() -> Iterator[None]:
    """Hold back what C/C++ code writes to file descriptor 2 (Pinocchio's URDF parser).

    On success the text is passed on to stderr; on an error it is dropped, so the error is
    the one line the caller raises (which names the file).
    """
    import os
    import sys
    import tempfile

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable fd 2: nothing to hold back
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        ok = False
        try:
            yield
            ok = True
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            if ok:
                tmp.seek(0)
                text = tmp.read()
                if text:
                    os.write(2, text)


#: robot builders by ``type``; each takes (table, dotted path) and returns a RobotModel
ROBOT_TYPES: dict[str, Callable[[dict, str], RobotModel]] = {"arm3": _arm3, "urdf": _urdf}
_ROBOT_KEYS = {"arm3": _ARM3_KEYS, "urdf": _URDF_KEYS}


def _robot(value: Any, path: str, base: dict | None = None) -> RobotModel:
    """Build a robot; ``base`` (the nominal robot's table) supplies keys ``value`` omits."""
    d = _table(value, path)
    typ = _get(d, "type", path, _string, None, choices=tuple(ROBOT_TYPES))
    if base is not None:
        base_type = base.get("type", "arm3")
        if typ is None or typ == base_type:
            _check_keys(d, path, _ROBOT_KEYS.get(base_type, ("type",)))  # named under path
            base = dict(base)
            if "path" in d or "example_robot_data" in d:  # another URDF file
                base.pop("path", None)
                base.pop("example_robot_data", None)
            d = {**base, **d}
            typ = base_type
    typ = typ or "arm3"
    d.setdefault("type", typ)
    return ROBOT_TYPES[typ](d, path)


# --- plant ---------------------------------------------------------------------------------
def _plant(value: Any, robot_table: dict, nominal: RobotModel) -> Plant:
    path = "plant"
    d = _table(value, path)
    _check_keys(d, path, ("robot", "friction", "force", "fault", "saturation", "noise",
                          "engine", "actuator", "encoder"))
    kw: dict[str, Any] = {}
    if "engine" in d:
        kw["engine"] = _string(d["engine"], "plant.engine", ENGINES)
    if "robot" in d:
        kw["robot"] = _robot(d["robot"], "plant.robot", base=robot_table)
    else:
        kw["robot"] = nominal
    if "friction" in d:
        p = "plant.friction"
        t = _table(d["friction"], p)
        _check_keys(t, p, ("b", "c", "psi"))
        kw["friction"] = Friction(**{k: _array(v, _join(p, k), 1) for k, v in t.items()})
    if "force" in d:
        p = "plant.force"
        t = _table(d["force"], p)
        _check_keys(t, p, ("times", "values", "sign"))
        times = _get(t, "times", p, _vector, [])
        values = _get(t, "values", p, _array, [])
        if not isinstance(values, list) or any(not isinstance(v, list) or len(v) != 3
                                               for v in values):
            raise ValueError(f"{p}.values must be a list of [fx, fy, fz] vectors (N), "
                             f"got {t.get('values')!r}")
        if len(values) != len(times):
            raise ValueError(f"{p}.values must have one [fx, fy, fz] per entry of {p}.times: "
                             f"{len(times)} times, {len(values)} values")
        sign = _get(t, "sign", p, _number, 1.0)
        kw["force"] = ForceProfile(times=times, values=values, sign=sign)
    if "fault" in d:
        p = "plant.fault"
        t = _table(d["fault"], p)
        _check_keys(t, p, ("factor", "onset"))
        fk: dict[str, Any] = {}
        if "factor" in t:
            fk["factor"] = _array(t["factor"], f"{p}.factor", 1)
        if "onset" in t:
            fk["onset"] = _number(t["onset"], f"{p}.onset")
        kw["fault"] = ActuatorFault(**fk)
    if "saturation" in d:
        kw["saturation"] = _array(d["saturation"], "plant.saturation", 1)
    if "noise" in d:
        p = "plant.noise"
        t = _table(d["noise"], p)
        _check_keys(t, p, ("power", "hold", "seed", "unit"))
        nk: dict[str, Any] = {}
        for key in ("power", "hold"):
            if key in t:
                nk[key] = _number(t[key], f"{p}.{key}")
        if "seed" in t:
            nk["seed"] = _integer(t["seed"], f"{p}.seed")
        if "unit" in t:
            nk["unit"] = _string(t["unit"], f"{p}.unit", ("rad", "deg"))
        kw["noise"] = MeasurementNoise(**nk)
    if "actuator" in d:
        kw["actuator"] = _actuator(d["actuator"])
    if "encoder" in d:
        kw["encoder"] = _encoder(d["encoder"], nominal.n)
    plant = Plant(**kw)
    if plant.robot.n != nominal.n:
        raise ScenarioError(f"plant.robot has {plant.robot.n} joints and robot {nominal.n}: "
                            f"the true and the nominal robot must have the same joints",
                            key="plant.robot")
    with _named({"friction.": "plant.friction.", "fault.": "plant.fault.",
                 "force.": "plant.force.", "noise.": "plant.noise.",
                 "saturation": "plant.saturation"}):
        plant.compile()
    return plant


# --- the actuator ([plant.actuator], ftoc.actuators) ----------------------------------------
_ACTUATOR_KEYS = {
    "ideal": ("torque_per_volt", "volt_limit"),
    "lag": ("torque_per_volt", "volt_limit", "time_constant", "deadband", "gain_pos",
            "gain_neg"),
    "hydraulic": ("torque_per_volt", "supply_pressure", "tank_pressure", "bulk_modulus",
                  "transition_pressure", "cavitation_pressure", "relief_pressure",
                  "relief_override", "valve", "joints", "force_loop"),
}
_VALVE_KEYS = ("rated_flow", "rated_drop", "natural_frequency_hz", "damping", "rated_volts",
               "null_leakage")
_FORCE_LOOP_KEYS = ("gain", "phase_margin_deg", "velocity_feedforward", "pressure_resolution")
_HJOINT_KEYS = ("type", "displacement", "angle_range", "area_a", "area_b", "stroke", "lever",
                "q_mid", "dead_volume", "leak_internal", "leak_external")


def _valve(value: Any, path: str) -> ServoValve:
    t = _table(value, path)
    _check_keys(t, path, _VALVE_KEYS)
    return ServoValve(**{k: _number(v, _join(path, k)) for k, v in t.items()})


def _force_loop(value: Any, path: str) -> ForceLoop:
    """``[plant.actuator.force_loop]``: ftoc.actuators.ForceLoop (docs/digital.md)."""
    t = _table(value, path)
    _check_keys(t, path, _FORCE_LOOP_KEYS)
    kw: dict[str, Any] = {}
    if t.get("gain") is not None:
        kw["gain"] = _array(t["gain"], f"{path}.gain", 1)
    if "phase_margin_deg" in t:
        kw["phase_margin_deg"] = _array(t["phase_margin_deg"], f"{path}.phase_margin_deg", 1)
    if "pressure_resolution" in t:
        kw["pressure_resolution"] = _number(t["pressure_resolution"],
                                            f"{path}.pressure_resolution")
    if "velocity_feedforward" in t:
        if not isinstance(t["velocity_feedforward"], bool):
            raise ValueError(f"{path}.velocity_feedforward must be true or false, got "
                             f"{t['velocity_feedforward']!r}")
        kw["velocity_feedforward"] = t["velocity_feedforward"]
    return ForceLoop(**kw)


def _actuator(value: Any) -> Actuator:
    """``[plant.actuator]``: ``type`` = "ideal" (default), "lag" or "hydraulic"
    (docs/scenarios.md); value ranges are checked by the classes (``compile``)."""
    path = "plant.actuator"
    d = _table(value, path)
    typ = _get(d, "type", path, _string, "ideal", choices=tuple(_ACTUATOR_KEYS))
    if "force_loop" in d and typ != "hydraulic":
        raise ValueError(f"{path}.force_loop needs {path}.type = 'hydraulic' (the inner torque "
                         f"loop closes on the chamber pressures); the {typ!r} actuator has "
                         f"none" + (" and is already the torque source the controller "
                                    "assumes" if typ == "ideal" else ""))
    _check_keys(d, path, ("type", *_ACTUATOR_KEYS[typ]))
    kw: dict[str, Any] = {}
    for key in ("torque_per_volt", "volt_limit", "time_constant", "deadband", "gain_pos",
                "gain_neg"):
        if d.get(key) is not None:  # the hydraulic default k_tv is None (to_dict writes it)
            kw[key] = _array(d[key], _join(path, key), 1)
    if typ == "ideal":
        return IdealActuator(**kw)
    if typ == "lag":
        return LagActuator(**kw)
    for key in ("supply_pressure", "tank_pressure", "bulk_modulus", "transition_pressure",
                "cavitation_pressure", "relief_pressure", "relief_override"):
        if d.get(key) is not None:  # relief_pressure None: the supply pressure
            kw[key] = _number(d[key], _join(path, key))
    if "force_loop" in d:
        kw["force_loop"] = _force_loop(d["force_loop"], f"{path}.force_loop")
    if "valve" in d:  # one table for every joint, or an array of tables (one per joint)
        v = d["valve"]
        if isinstance(v, list | tuple):
            kw["valve"] = tuple(_valve(x, f"{path}.valve[{i}]") for i, x in enumerate(v))
        else:
            kw["valve"] = _valve(v, f"{path}.valve")
    if "joints" in d:
        js = d["joints"]
        if not isinstance(js, list | tuple):
            raise ValueError(f"{path}.joints must be an array of tables ([[{path}.joints]]), "
                             f"got {type(js).__name__} {js!r}")
        joints = []
        for i, j in enumerate(js):
            p = f"{path}.joints[{i}]"
            t = _table(j, p)
            _check_keys(t, p, _HJOINT_KEYS)
            jk: dict[str, Any] = {}
            for k, x in t.items():
                jk[k] = (_string(x, _join(p, k), ("rotary", "cylinder")) if k == "type"
                         else _number(x, _join(p, k)))
            joints.append(HydraulicJoint(**jk))
        kw["joints"] = tuple(joints)
    return HydraulicActuator(**kw)
def _encoder(value: Any, n: int) -> Encoder:
    """``[plant.encoder]``: ftoc.sensors.Encoder (docs/digital.md, docs/scenarios.md)."""
    p = "plant.encoder"
    t = _table(value, p)
    _check_keys(t, p, ("counts_per_rev", "zero", "rounding", "order"))
    ek: dict[str, Any] = {}
    for key in ("counts_per_rev", "zero"):
        if key in t:
            ek[key] = _array(t[key], f"{p}.{key}", 1)
    if "rounding" in t:
        ek["rounding"] = _string(t["rounding"], f"{p}.rounding", ROUNDINGS)
    if "order" in t:
        ek["order"] = _string(t["order"], f"{p}.order", ORDERS)
    enc = Encoder(**ek)
    enc.compile(n)  # counts and zeros, named plant.encoder.<key>
    return enc


# --- reference and funnel ------------------------------------------------------------------
def _reference(value: Any, n: int) -> Reference:
    path = "reference"
    d = _table(value, path)
    typ = _get(d, "type", path, _string, "sines")
    if typ == "callable":
        raise ValueError("reference.type = 'callable' cannot be loaded: the run used a Python "
                         "function for its reference, which a file cannot hold")
    _string(typ, "reference.type", ("sines",))
    _check_keys(d, path, ("type", "unit", "offset", "amplitude", "frequency_hz", "phase"))
    offset = _get(d, "offset", path, _vector, required=True)
    if len(offset) != n:
        raise ValueError(f"reference.offset must have {n} entries (one per joint), "
                         f"got {len(offset)}")
    amplitude = _get(d, "amplitude", path, _array, required=True)
    freq = _get(d, "frequency_hz", path, _array, required=True)
    phase = _get(d, "phase", path, _array)
    unit = _get(d, "unit", path, _string, "rad", choices=("rad", "deg"))
    return Reference.sines(offset=offset, amplitude=amplitude, frequency_hz=freq, phase=phase,
                           unit=unit)


def _bound(value: Any, path: str, n: int) -> ExponentialBound:
    d = _table(value, path)
    _check_keys(d, path, ("rho0", "rho_inf", "rate"))
    kw = {k: _get(d, k, path, _array, required=True, max_depth=1)
          for k in ("rho0", "rho_inf", "rate")}
    b = ExponentialBound(**kw)
    b.arrays(n, path.split(".")[-1])  # range checks, named funnel.<side>.<key>
    return b


def _funnel(value: Any, n: int) -> Funnel:
    path = "funnel"
    d = _table(value, path)
    typ = _get(d, "type", path, _string, "exponential")
    if typ == "callable":
        raise ValueError("funnel.type = 'callable' cannot be loaded: the run used a Python "
                         "function for its bounds, which a file cannot hold")
    _string(typ, "funnel.type", ("exponential",))
    _check_keys(d, path, ("type", "upper", "lower"))
    if "upper" not in d:
        raise ValueError("missing table '[funnel.upper]'")
    upper = _bound(d["upper"], "funnel.upper", n)
    lower = _bound(d["lower"], "funnel.lower", n) if "lower" in d else None
    return Funnel.exponential(upper=upper, lower=lower)


# --- controller ----------------------------------------------------------------------------
_FBCST_KEYS = FBCST.FILE_KEYS


def _choices(names) -> str:
    """'a', 'b' or 'c'."""
    q = [f"'{x}'" for x in names]
    return q[0] if len(q) == 1 else ", ".join(q[:-1]) + " or " + q[-1]
_CONTROLLER_KEYS = {typ: cls.FILE_KEYS for typ, cls in CONTROLLERS.items()}


def _observer(value: Any, base: NESO) -> NESO:
    path = "controller.observer"
    d = _table(value, path)
    _check_keys(d, path, ("type", "gamma", "eps", "lam", "discretisation", "rate"))
    typ = _get(d, "type", path, _string, "neso", choices=("neso", "linear"))
    kw = {k: _array(d[k], _join(path, k), 1) for k in ("gamma", "eps", "lam") if k in d}
    step: dict[str, Any] = {}
    if "discretisation" in d:
        step["discretisation"] = _string(d["discretisation"], f"{path}.discretisation",
                                         DISCRETISATIONS)
    if "rate" in d:
        step["rate"] = _integer(d["rate"], f"{path}.rate")
    if typ == "linear":
        for k in ("eps", "lam"):
            if k in kw:
                raise ValueError(f"{path}.{k} is not used with {path}.type = 'linear' "
                                 f"(the linear ESO never switches)")
        return LinearESO(gamma=kw.get("gamma", base.gamma), **step)
    return replace(base, **kw, **step)


def _controller(value: Any, n: int):
    from ftoc.paper import paper_controller  # the paper's gains are the defaults

    path = "controller"
    d = _table(value, path)
    typ = _get(d, "type", path, _string, required=True)
    if typ.lower() not in CONTROLLER_TYPES:
        raise ValueError(f"controller.type must be {_choices(CONTROLLER_TYPES)}, got {typ!r}")
    typ = typ.lower()
    spec = _CONTROLLER_KEYS[typ]
    _check_keys(d, path, ("type", *spec))
    base = paper_controller(CONTROLLER_TYPES[typ], n=n)
    kw: dict[str, Any] = {}
    for key, kind in spec.items():
        if key not in d:
            continue
        k = _join(path, key)
        if kind == "gain":
            kw[key] = _array(d[key], k, 2)
        elif kind == "number":
            kw[key] = _number(d[key], k)
        elif kind == "string":
            kw[key] = _string(d[key], k)
        else:
            kw[key] = _observer(d[key], base.observer)
    ctrl = replace(base, **kw)
    with _named({"observer.": "controller.observer."}):
        ctrl.compile(n)
    return ctrl


def controller_for(kind: str, current=None, n: int = 3):
    """The controller of type ``kind`` (``"bc"``, ``"fbcst"``, ``"proposed"``).

    Switching from ``current`` keeps what the two laws share: FBCST and the proposed
    controller share every gain of eqs. (29)-(30), so those are kept (the proposed
    controller's observer then takes the paper's values); any switch to or from BC, which
    has different parameters, gives the paper's defaults (:func:`ftoc.paper.paper_controller`)
    for a robot of ``n`` joints.
    """
    from ftoc.paper import paper_controller

    kind = kind.lower()
    if kind not in CONTROLLER_TYPES:
        raise ValueError(f"controller must be {_choices(CONTROLLER_TYPES)}, got {kind!r}")
    new = paper_controller(CONTROLLER_TYPES[kind], n=n)
    if current is None:
        return new
    if type(current) is type(new):
        return current
    if isinstance(current, FBCST) and isinstance(new, FBCST):  # FBCST <-> Proposed
        shared = {k: getattr(current, k) for k in _FBCST_KEYS}
        return replace(new, **shared)
    return new


# --- initial state and settings ------------------------------------------------------------
def _initial(value: Any, n: int) -> tuple[tuple[float, ...], tuple[float, ...] | None]:
    path = "initial"
    d = _table(value, path)
    _check_keys(d, path, ("q0", "qd0", "unit"))
    unit = _get(d, "unit", path, _string, "rad", choices=("rad", "deg"))
    conv = math.radians if unit == "deg" else float
    q0 = _get(d, "q0", path, _vector, required=True, length=n)
    qd0 = _get(d, "qd0", path, _vector, None, length=n)
    return (tuple(conv(x) for x in q0),
            tuple(conv(x) for x in qd0) if qd0 is not None else None)


def _rms_window(value: Any, key: str) -> tuple[float, float | None]:
    if not isinstance(value, list | tuple) or len(value) not in (1, 2):
        raise ValueError(f"{key} must be [start] or [start, end] in s (end may be \"end\"), "
                         f"got {value!r}")
    start = _number(value[0], f"{key}[0]")
    if len(value) == 1 or value[1] is None or value[1] == "end":
        return start, None
    return start, _number(value[1], f"{key}[1]")


def _sim(value: Any) -> SimConfig:
    path = "sim"
    d = _table(value, path)
    _check_keys(d, path, ("duration", "dt", "timing", "sample_period", "log_every",
                          "rms_window", "integrator", "rtol", "atol", "max_step",
                          "min_step", "delay"))
    kw: dict[str, Any] = {}
    for key in ("duration", "dt"):
        if key in d:
            kw[key] = _number(d[key], f"sim.{key}")
    if "timing" in d:
        kw["timing"] = _string(d["timing"], "sim.timing", ("continuous", "sampled"))
    if d.get("sample_period") is not None:
        kw["sample_period"] = _number(d["sample_period"], "sim.sample_period")
    if "log_every" in d:
        kw["log_every"] = _integer(d["log_every"], "sim.log_every")
    if "rms_window" in d:
        kw["rms_window"] = _rms_window(d["rms_window"], "sim.rms_window")
    if "integrator" in d:
        kw["integrator"] = _string(d["integrator"], "sim.integrator", INTEGRATORS)
    for key in ("rtol", "atol"):
        if key in d:
            kw[key] = _number(d[key], f"sim.{key}")
    for key in ("max_step", "min_step"):
        if d.get(key) is not None:
            kw[key] = _number(d[key], f"sim.{key}")
    if "delay" in d:
        kw["delay"] = _number(d["delay"], "sim.delay")
    sim = SimConfig(**kw)
    sim.validate()
    return sim


# --- public API ----------------------------------------------------------------------------
_TOP_KEYS = ("name", "robot", "plant", "reference", "funnel", "controller", "initial", "sim")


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
        d = _table(d, "scenario")
        _check_depth(d)
        if "scenario" in d and "metrics" in d:  # a run's metrics.json
            _check_keys(d, "", ("metrics", "scenario"))
            d = _table(d["scenario"], "scenario")
        _check_keys(d, "", _TOP_KEYS)
        section = "name"
        name = _get(d, "name", "", _string, default_name)
        section = "robot"
        robot_table = _table(d.get("robot", {}), "robot")
        robot = _robot(robot_table, "robot")
        robot_table = robot.to_dict()  # the nominal robot's full table: base of plant.robot
        n = robot.n
        section = "plant"
        plant = _plant(d.get("plant", {}), robot_table, robot)
        section = "sim"
        sim = _sim(d.get("sim", {}))
        for key in ("reference", "funnel", "controller", "initial"):
            if key not in d:
                raise ScenarioError(f"missing table '[{key}]'", key=key)
        section = "reference"
        reference = _reference(d["reference"], n)
        section = "funnel"
        funnel = _funnel(d["funnel"], n)
        section = "controller"
        controller = _controller(d["controller"], n)
        section = "initial"
        q0, qd0 = _initial(d["initial"], n)
        section = "scenario"
        return Scenario(robot=robot, plant=plant, reference=reference, funnel=funnel,
                        controller=controller, q0=q0, qd0=qd0, sim=sim, name=name)
    except ScenarioError:
        raise
    except ValueError as err:
        msg = " ".join(str(err).split())
        raise ScenarioError(msg, key=key_in(msg) or section) from err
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
            stack.extend((x, _join(path, str(k)), depth + 1) for k, x in v.items())
        elif isinstance(v, list | tuple):
            stack.extend((x, f"{path}[{i}]", depth + 1) for i, x in enumerate(v))


def check_scenario(sc: Scenario) -> None:
    """Check what only the whole scenario can tell, before any computation.

    The true and nominal robots, the reference and the initial state have the same joints;
    the initial state is finite and its error lies strictly inside the bounds at t = 0;
    the noise's hold is a multiple of ``sim.dt``.  The command line calls it after its
    overrides (``--duration``, ``--sample-period``, ``--set``), before any computation;
    :func:`scenario_from_dict` does not (a study may record such a point as a failed run).

    Raises
    ------
    ScenarioError
        Naming the key at fault (``initial.q0``, ``plant.noise.hold``, ...).
    """
    import numpy as np

    n = sc.robot.n
    sc.sim.validate()
    check_digital(sc)
    if sc.plant.robot.n != n:
        raise ScenarioError(f"plant.robot has {sc.plant.robot.n} joints and robot {n}",
                            key="plant.robot")
    if sc.reference.n != n:
        raise ScenarioError(f"reference has {sc.reference.n} joints and robot {n}",
                            key="reference")
    for key, v in (("initial.q0", sc.q0), ("initial.qd0", sc.qd0)):
        if v is None:
            continue
        a = np.asarray(v, dtype=float)
        if a.shape != (n,):
            raise ScenarioError(f"{key} must have {n} entries, got {a.size}", key=key)
        if not np.all(np.isfinite(a)):
            raise ScenarioError(f"{key} must be finite, got {a.tolist()}", key=key)
    noise = sc.plant.noise
    if noise.power > 0:
        multiple_of_dt("plant.noise.hold", noise.hold, sc.sim.dt)
    if sc.reference.kind == 0 and sc.funnel.kind == 0:  # file-loadable parts: cheap at t = 0
        r0 = np.asarray(sc.reference.evaluate(0.0))[0]
        b0 = np.asarray(sc.funnel.bounds(0.0, n))
        e0 = np.asarray(sc.q0, dtype=float) - np.reshape(r0, (-1, n))[0]
        lo, hi = np.reshape(b0, (-1, n))[0], np.reshape(b0, (-1, n))[3]
        for i in range(n):
            if not (lo[i] < e0[i] < hi[i]):
                raise ScenarioError(
                    f"initial.q0: the initial error of joint {i + 1} is {e0[i]:.6g} rad, "
                    f"outside its bounds ({lo[i]:.6g}, {hi[i]:.6g}) at t = 0", key="initial.q0")
        # what the law itself needs of the initial state (PPC: its second funnel)
        qd0 = np.zeros(n) if sc.qd0 is None else np.asarray(sc.qd0, dtype=float)
        try:
            sc.controller.check_initial(np.asarray(sc.q0, dtype=float), qd0,
                                        np.reshape(r0, (-1, 4, n))[0],
                                        np.reshape(b0, (-1, 6, n))[0])
        except ValueError as err:
            raise ScenarioError(str(err), key=key_in(str(err)) or "controller") from err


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
        if v.lower() in _NONFINITE:
            return _toml_value(_NONFINITE[v.lower()])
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
        _toml_table(v, _join(path, k), out)
    for k, v in arrays.items():
        for x in v:
            out.append(f"\n[[{_join(path, k)}]]")
            for kk, vv in x.items():
                if isinstance(vv, Mapping) or _is_table_array(vv):
                    raise ValueError(f"cannot write the nested table {_join(path, k)}.{kk} "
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
    rw = sim.get("rms_window")
    if isinstance(rw, list) and len(rw) == 2 and rw[1] is None:
        sim["rms_window"] = [rw[0], "end"]
    d["sim"] = sim
    out: list[str] = ["# ftoc scenario (docs/scenarios.md)"]
    _toml_table(d, "", out)
    return "\n".join(out) + "\n"
