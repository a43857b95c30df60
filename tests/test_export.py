"""Data out: pandas and xarray copies of the signals are exact, files read back exactly,
provenance is recorded, and a missing extra names what to install."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from ftoc import Result, simulate
from ftoc._optional import MissingExtra
from ftoc.export import (
    FORMATS,
    SIGNAL_INFO,
    export,
    signals_from_pandas,
    signals_from_xarray,
    to_pandas,
)
from ftoc.provenance import PROVENANCE_KEYS
from ftoc.record import SIGNALS

pd = pytest.importorskip("pandas")
xr = pytest.importorskip("xarray")


@pytest.fixture(scope="module")
def result():
    from dataclasses import replace

    from ftoc import SimConfig
    from ftoc.paper import reproduction_scenario

    sc = reproduction_scenario("Proposed")
    sc = sc.with_(sim=SimConfig(duration=0.05, dt=1e-4, rms_window=(0.0, None), log_every=2),
                  plant=replace(sc.plant, noise=replace(sc.plant.noise, hold=0.01)))
    return simulate(sc)


def _same(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        # bit for bit; the ideal actuator's chamber pressures p1, p2 are NaN, read back NaN
        assert np.array_equal(a[k], b[k], equal_nan=True), k


@pytest.mark.parametrize("form,columns", [("wide", "flat"), ("wide", "multi"),
                                          ("long", "flat")])
def test_to_pandas_round_trips_exactly(result, form, columns):
    df = result.to_pandas(form=form, columns=columns)
    n = result.signals["q"].shape[1]
    assert df.index.name == "t"
    if form == "wide":
        assert df.shape == (len(result.signals["t"]), n * len(SIGNALS))
        col = "q[2]" if columns == "flat" else ("q", 2)
        assert np.array_equal(df[col].to_numpy(), result.signals["q"][:, 1])
    else:
        assert df.shape == (len(result.signals["t"]) * n, 1 + len(SIGNALS))
        assert list(df["joint"][:n]) == list(range(1, n + 1))
    assert df.attrs["units"]["tau"] == "N.m"
    _same(signals_from_pandas(df), result.signals)


def test_to_xarray_has_units_and_round_trips(result):
    ds = result.to_xarray()
    assert ds["q"].dims == ("time", "joint")
    assert list(ds["joint"].values) == [1, 2, 3]
    for name in SIGNALS:
        assert ds[name].attrs["units"] == SIGNAL_INFO[name][0]
        assert ds[name].attrs["long_name"]
    assert ds["time"].attrs["units"] == "s"
    assert json.loads(ds.attrs["metrics_json"])["controller"] == "Proposed"
    # the implementability metrics, one value per joint with their units
    assert ds["command_change_rms"].dims == ("joint",)
    assert ds["command_change_rms"].attrs["units"] == "N.m"
    assert ds["mechanical_work"].values.tolist() == result.metrics["mechanical_work"]
    _same(signals_from_xarray(ds), result.signals)


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_files_read_back_exactly(result, tmp_path, fmt):
    path = export(result, tmp_path / f"s{FORMATS[fmt]}")
    assert path.stat().st_size > 0
    if fmt == "parquet":
        back = signals_from_pandas(pd.read_parquet(path))
    elif fmt == "csv":
        kw = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
        back = signals_from_pandas(pd.read_csv(path, index_col="t", **kw))
    else:
        with xr.open_dataset(path, engine="scipy") as ds:
            assert ds["tau"].attrs["units"] == "N.m"
            back = signals_from_xarray(ds.load())
    _same(back, result.signals)


def test_bad_format_and_form(result, tmp_path):
    with pytest.raises(ValueError, match="unknown export format 'xlsx'.*parquet, csv, netcdf"):
        export(result, tmp_path / "a.xlsx", format="xlsx")
    with pytest.raises(ValueError, match="cannot tell the format from the suffix '.xlsx'"):
        export(result, tmp_path / "a.xlsx")
    with pytest.raises(ValueError, match="form must be 'wide' or 'long'"):
        to_pandas(result, form="tidy")


def test_missing_pandas_names_the_extra(result, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas now raises ImportError
    with pytest.raises(MissingExtra, match=r"pip install 'ftoc\[data\]'"):
        result.to_pandas()


def test_provenance_in_metrics_and_file(result, tmp_path):
    prov = result.metrics["provenance"]
    assert tuple(prov) == PROVENANCE_KEYS
    import numba

    assert prov["numpy"] == np.__version__ and prov["numba"] == numba.__version__
    assert prov["python"].count(".") == 2 and prov["platform"]
    assert prov["timestamp_utc"].endswith("Z") and "T" in prov["timestamp_utc"]
    assert prov["git_commit"] is None or len(prov["git_commit"]) == 40
    result.save(tmp_path / "run")
    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert doc["metrics"]["provenance"] == prov
    assert Result.load(tmp_path / "run").metrics["provenance"] == prov
