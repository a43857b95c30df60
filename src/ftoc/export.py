"""A run's signals in the ecosystem's formats: pandas, xarray, Parquet, CSV, netCDF.

:func:`to_pandas` and :func:`to_xarray` copy the signals bit for bit (no resampling, no unit
conversion); :func:`signals_from_pandas` and :func:`signals_from_xarray` invert them, so an
exported file can be read back into ``Result.signals``.  :func:`export` writes a file;
``ftoc export RUN_DIR --format parquet|csv|netcdf`` is the command line of it.

Units and descriptions of every signal are in :data:`SIGNAL_INFO`; the xarray Dataset carries
them as attributes (``units``, ``long_name``), as does the netCDF file.

pandas, xarray and pyarrow come with the ``data`` extra (``pip install 'ftoc[data]'``);
netCDF is written with scipy's netCDF3 writer, part of the core.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from ftoc._files import atomic_write, json_safe
from ftoc._optional import require
from ftoc.record import IMPLEMENTABILITY, SIGNALS

__all__ = ["SIGNAL_INFO", "FORMATS", "to_pandas", "to_xarray", "signals_from_pandas",
           "signals_from_xarray", "export"]

#: unit and description of each logged signal (``t`` is the time index)
SIGNAL_INFO: dict[str, tuple[str, str]] = {
    "t": ("s", "time"),
    "q": ("rad", "joint position (true)"),
    "qd": ("rad/s", "joint velocity (true)"),
    "y": ("rad", "measured joint position (with noise)"),
    "xd": ("rad", "reference joint position"),
    "e": ("rad", "tracking error q - xd (true)"),
    "el": ("rad", "lower error bound"),
    "eu": ("rad", "upper error bound"),
    "u_cmd": ("N.m", "commanded torque (before saturation)"),
    "u_sat": ("N.m", "saturated torque command"),
    "tau": ("N.m", "torque applied at the joint (after the actuator fault)"),
    "delta": ("N.m", "lumped uncertainty Delta of eq. (2)"),
    "x3": ("rad/s^2", "true extended state x3 = -M0^-1 Delta"),
    "z": ("1", "transformed error z (dimensionless)"),
    "alpha1": ("rad/s", "virtual control alpha1"),
    "xhat1": ("rad", "observer estimate of the position"),
    "xhat2": ("rad/s", "observer estimate of the velocity"),
    "xhat3": ("rad/s^2", "observer estimate of the extended state x3"),
    "volts": ("V", "actuator input command (the inner force loop's valve command)"),
    "p1": ("Pa", "hydraulic chamber pressure P1 (NaN without chambers)"),
    "p2": ("Pa", "hydraulic chamber pressure P2 (NaN without chambers)"),
    # the envelopes: extremes over each logged interval (docs/metrics.md)
    "e_min": ("rad", "minimum of the tracking error since the previous logged row"),
    "e_max": ("rad", "maximum of the tracking error since the previous logged row"),
    "u_cmd_min": ("N.m", "minimum of the commanded torque since the previous logged row"),
    "u_cmd_max": ("N.m", "maximum of the commanded torque since the previous logged row"),
    "tau_min": ("N.m", "minimum of the applied torque since the previous logged row"),
    "tau_max": ("N.m", "maximum of the applied torque since the previous logged row"),
}

#: file formats of :func:`export`, with their file suffix
FORMATS = {"parquet": ".parquet", "csv": ".csv", "netcdf": ".nc"}


def _signals(obj) -> dict[str, np.ndarray]:
    return obj.signals if hasattr(obj, "signals") else obj


def _names(sig: dict) -> list[str]:
    """Signal names in the canonical order (``SIGNALS``), then any others, without ``t``."""
    known = [k for k in SIGNALS if k in sig]
    return known + [k for k in sig if k != "t" and k not in known]


def pandas_module(extra: str = "data", feature: str = "exporting to pandas"):
    """The ``pandas`` module.  ftoc imports pandas (and checks for pyarrow,
    :func:`check_pyarrow`) in this module only, a study's export included: a missing package
    gives ``pip install 'ftoc[extra]'`` with ``feature`` as what needs it."""
    return require("pandas", extra, feature)


def check_pyarrow(extra: str = "data", feature: str = "Parquet export") -> None:
    """Raise :class:`ftoc._optional.MissingExtra` unless pyarrow (Parquet files) is installed."""
    require("pyarrow", extra, feature)


def to_pandas(result, form: str = "wide", columns: str = "flat"):
    """The signals of a run as a DataFrame indexed by time ``t`` (s).

    Parameters
    ----------
    result : Result or dict
        A :class:`~ftoc.result.Result` or its ``signals`` dict.
    form : {"wide", "long"}
        ``"wide"``: one row per logged time, one column per signal and joint.  ``"long"``:
        one row per time and joint (columns ``joint`` and one per signal), index ``t``
        repeated.
    columns : {"flat", "multi"}
        For ``form="wide"``: flat names ``q[1]``, ``q[2]``, ... (joints from 1), or a
        two-level MultiIndex ``(signal, joint)``.

    Returns
    -------
    pandas.DataFrame
        The values are the logged float64 arrays, bit for bit.  ``df.attrs["units"]`` maps
        each signal to its unit.

    Raises
    ------
    ValueError
        On an unknown ``form`` or ``columns``.
    ftoc._optional.MissingExtra
        If pandas is not installed (``pip install 'ftoc[data]'``).
    """
    if form not in ("wide", "long"):
        raise ValueError(f"form must be 'wide' or 'long', got {form!r}")
    if columns not in ("flat", "multi"):
        raise ValueError(f"columns must be 'flat' or 'multi', got {columns!r}")
    pd = pandas_module()
    sig = _signals(result)
    t = np.asarray(sig["t"])
    names = _names(sig)
    n = sig[names[0]].shape[1] if names else 0
    if form == "wide":
        data, keys = {}, []
        for name in names:
            for j in range(n):
                key = (name, j + 1) if columns == "multi" else f"{name}[{j + 1}]"
                data[key] = sig[name][:, j]
                keys.append(key)
        df = pd.DataFrame(data, index=pd.Index(t, name="t"), columns=None)
        if columns == "multi":
            df.columns = pd.MultiIndex.from_tuples(keys, names=["signal", "joint"])
    else:
        data = {"joint": np.tile(np.arange(1, n + 1), len(t))}
        for name in names:
            data[name] = np.asarray(sig[name]).reshape(-1)  # row-major: time, then joint
        df = pd.DataFrame(data, index=pd.Index(np.repeat(t, n), name="t"))
    df.attrs["units"] = {k: SIGNAL_INFO.get(k, ("", ""))[0] for k in ["t", *names]}
    return df


def signals_from_pandas(df) -> dict[str, np.ndarray]:
    """The ``signals`` dict back from a DataFrame of :func:`to_pandas` (any form)."""
    pd = pandas_module()
    if "joint" in df.columns and not isinstance(df.columns, pd.MultiIndex):  # long
        n = int(df["joint"].max())
        t = df.index.to_numpy()[::n].copy()
        sig = {"t": t}
        for name in df.columns:
            if name != "joint":
                sig[name] = df[name].to_numpy().reshape(len(t), n).copy()
        return sig
    sig = {"t": df.index.to_numpy().copy()}
    if isinstance(df.columns, pd.MultiIndex):
        for name in dict.fromkeys(df.columns.get_level_values(0)):
            sig[name] = np.ascontiguousarray(df[name].to_numpy())
        return sig
    groups: dict[str, list[str]] = {}
    for col in df.columns:
        name, _, rest = str(col).rpartition("[")
        if not name or not rest.endswith("]"):
            raise ValueError(f"column {col!r} is not of the form signal[joint]")
        groups.setdefault(name, []).append(col)
    for name, cols in groups.items():
        cols = sorted(cols, key=lambda c: int(c.rpartition("[")[2][:-1]))
        sig[name] = np.ascontiguousarray(df[cols].to_numpy())
    return sig


def _attrs(result) -> dict[str, Any]:
    """Global attributes: scenario name, controller, and the metrics/scenario as JSON."""
    if not hasattr(result, "metrics"):
        return {}
    return {"title": f"ftoc run: {result.scenario.get('name', '?')}, "
                     f"{result.metrics.get('controller', '?')}",
            "controller": str(result.metrics.get("controller", "?")),
            "scenario_name": str(result.scenario.get("name", "?")),
            "metrics_json": json.dumps(json_safe(result.metrics)),
            "scenario_json": json.dumps(json_safe(result.scenario)),
            "source": "ftoc (https://doi.org/10.1109/ACCESS.2022.3220237)"}


def to_xarray(result):
    """The signals of a run as an :class:`xarray.Dataset` with dimensions ``time`` and ``joint``.

    Every signal is a variable ``(time, joint)`` with attributes ``units`` and ``long_name``
    (:data:`SIGNAL_INFO`); ``time`` is in s and ``joint`` counts from 1.  For a Result, the
    Dataset's attributes hold the controller, the scenario's name, and the metrics and scenario
    as JSON strings (``metrics_json``, ``scenario_json``), and the implementability metrics
    (:data:`ftoc.record.IMPLEMENTABILITY`, docs/metrics.md) are variables of ``joint`` alone,
    with their units.

    Raises
    ------
    ftoc._optional.MissingExtra
        If xarray is not installed (``pip install 'ftoc[data]'``).
    """
    xr = require("xarray", "data", "exporting to xarray")
    sig = _signals(result)
    names = _names(sig)
    n = sig[names[0]].shape[1] if names else 0
    data_vars = {}
    for name in names:
        unit, desc = SIGNAL_INFO.get(name, ("", name))
        data_vars[name] = (("time", "joint"), np.asarray(sig[name]),
                           {"units": unit, "long_name": desc})
    metrics = getattr(result, "metrics", {})
    for name, (unit, signal, desc) in IMPLEMENTABILITY.items():
        vals = metrics.get(name)
        if isinstance(vals, list) and len(vals) == n:
            data_vars[name] = (("joint",), np.asarray(vals, dtype=float),
                               {"units": unit, "long_name": desc, "signal": signal,
                                "window_s": str(metrics.get("metrics_window"))})
    coords = {"time": ("time", np.asarray(sig["t"]), {"units": "s", "long_name": "time"}),
              "joint": ("joint", np.arange(1, n + 1, dtype=np.int32),
                        {"long_name": "joint number (from 1)"})}
    return xr.Dataset(data_vars, coords=coords, attrs=_attrs(result))


def signals_from_xarray(ds) -> dict[str, np.ndarray]:
    """The ``signals`` dict back from a Dataset of :func:`to_xarray` (or its netCDF file)."""
    sig = {"t": np.asarray(ds["time"].values)}
    for name in ds.data_vars:
        if "time" in ds[name].dims:  # (the per-joint metrics are not signals)
            sig[str(name)] = np.asarray(ds[name].transpose("time", "joint").values)
    return sig


def export(result, path: str | Path, format: str | None = None,
           form: str = "wide") -> Path:
    """Write a run's signals to ``path`` as Parquet, CSV or netCDF.

    Parameters
    ----------
    result : Result
    path : str or Path
        The file to write (written atomically).
    format : {"parquet", "csv", "netcdf"}, optional
        Default: from the suffix of ``path`` (``.parquet``, ``.csv``, ``.nc``).
    form : {"wide", "long"}
        The table's form for Parquet and CSV (see :func:`to_pandas`); netCDF is always
        ``(time, joint)``.

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        On an unknown format (or a suffix that names none).
    ftoc._optional.MissingExtra
        If the format's package is not installed.

    Notes
    -----
    CSV holds the shortest decimal that reads back to the same double, so
    ``pandas.read_csv(path, index_col="t")`` gives the signals exactly (pandas >= 3; add
    ``float_precision="round_trip"`` on pandas 2); a Parquet file reads back exactly with
    ``pandas.read_parquet``, a netCDF file with ``xarray.open_dataset``.
    """
    path = Path(path)
    if format is None:
        by_suffix = {v: k for k, v in FORMATS.items()}
        format = by_suffix.get(path.suffix.lower())
        if format is None:
            raise ValueError(f"{path}: cannot tell the format from the suffix "
                             f"{path.suffix!r}; give one of {', '.join(FORMATS)}")
    if format not in FORMATS:
        raise ValueError(f"unknown export format {format!r}: expected one of "
                         f"{', '.join(FORMATS)}")
    if format == "netcdf":
        ds = to_xarray(result)
        data = ds.to_netcdf(None, engine="scipy")  # netCDF3 in memory, scipy is core
        atomic_write(path, bytes(data))
        return path
    df = to_pandas(result, form=form)
    df.attrs = {}  # pyarrow would store attrs as JSON metadata; units go in the metadata below
    buf = io.BytesIO()
    if format == "parquet":
        check_pyarrow()
        df.to_parquet(buf, engine="pyarrow", index=True)
    else:
        text = df.to_csv(index=True)
        buf.write(text.encode())
    atomic_write(path, buf.getvalue())
    return path
