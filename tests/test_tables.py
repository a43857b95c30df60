"""The printed tables use one number format per quantity: ``ftoc show``/``simulate`` (a row
per metric), ``ftoc compare``, ``ftoc study show`` (a row per metric, quantiles of every
joint), ``ftoc reproduce``'s Table 1 (a column per quantity)."""

from __future__ import annotations

import math
import re
from types import SimpleNamespace

import pytest

from ftoc._format import format_series, series_format
from ftoc.cli.common import format_metrics

_NUM = re.compile(r"^-?(\d+)(?:\.(\d+))?(e[+-]\d+)?$")


def kind(cell: str) -> str | None:
    """The format of a printed number: 'e3' (3 decimals, exponent), 'f4', 'f0'; None for
    nan/inf/'-' and text."""
    m = _NUM.match(cell)
    if m is None:
        return None
    return ("e" if m.group(3) else "f") + str(len(m.group(2) or ""))


def one_format(cells) -> bool:
    return len({k for k in map(kind, cells) if k is not None}) <= 1


def test_kind_tells_the_formats_apart():
    assert kind("8.940e-03") == "e3" and kind("0.314") == "f3" and kind("1237") == "f0"
    assert not one_format(["8.940e-03", "0.314", "0.5373"])
    assert one_format(["0.008940", "0.314000", "nan", "-"])


@pytest.mark.parametrize("values", [
    [8.94e-3, 0.314, 0.5373], [5.117e-05, 3.751e-05, 5.837e-05], [349.5, 1237.0, 1073.0],
    [0.0, 0.0, 0.0], [0.0, 2.5e-4, 1.0], [1e-9, 1e6], [3.0, 7.0, 1e4], [0.0, math.nan, 0.12],
    [123456.0, 0.5], [-0.25, 0.001, 12.0], [math.inf, -1.5e-3],
])
def test_series_have_one_format_and_keep_four_significant_digits(values):
    cells = format_series(values)
    assert one_format(cells), cells
    for v, c in zip(values, cells, strict=True):
        if math.isfinite(v) and v != 0:
            assert math.isclose(float(c), v, rel_tol=5e-4), (v, c)  # >= 4 significant digits
        elif math.isnan(v):
            assert c == "nan"


def test_series_format_passes_text_through():
    f = series_format([1.5, "x"])
    assert f("x") == "x" and f(None) == "None" and f(1.5) == "1.500"


def _rows(text: str, labels) -> dict[str, list[str]]:
    out = {}
    for line in text.splitlines():
        for lab in labels:
            if line.startswith(lab + " "):
                out[lab] = line[len(lab):].split()
    return out


METRICS = {  # a real run's mixed magnitudes (paper_reproduction, 1 s)
    "controller": "Proposed", "status": "ok", "rms": [5.117e-05, 3.751e-05, 5.837e-05],
    "rms_deg": [2.932e-03, 2.149e-03, 3.344e-03], "max_abs_error": [8.94e-3, 0.314, 0.5373],
    "max_error_over_bound": [0.01114, 0.3903, 0.6674], "violation_time": [0.0, 0.0, 0.0],
    "peak_u_cmd": [349.5, 1237.0, 1073.0], "peak_u_applied": [279.6, 989.2, 858.7],
    "saturation_fraction": [0.0, 0.25, 1e-4], "steps": 10000, "loop_time_s": 0.18,
}


def test_show_table_has_one_format_per_metric():
    text = format_metrics(METRICS)
    labels = ["rms (rad)", "rms (deg)", "max |e| (rad)", "max |e|/bound",
              "violation time (s)", "peak |u| (N.m)", "peak |kappa sat(u)| (N.m)",
              "saturated fraction"]
    rows = _rows(text, labels)
    assert set(rows) == set(labels), text
    for lab, cells in rows.items():
        assert len(cells) == 3 and one_format(cells), (lab, cells)
    assert rows["max |e| (rad)"] == ["0.008940", "0.314000", "0.537300"]


def test_compare_table_has_one_format():
    import numpy as np

    from ftoc.cli.compare import metrics_table

    runs = []
    for lab, scale in (("a", 1.0), ("b", 1e-4)):
        m = {k: ([v * scale for v in vals] if isinstance(vals, list) else vals)
             for k, vals in METRICS.items()}
        m["peak_u"] = m["peak_u_cmd"]
        runs.append((lab, SimpleNamespace(metrics=m, signals={"q": np.zeros((2, 3))})))
    text = metrics_table(runs)
    cells = [c for line in text.splitlines()[3:] for c in line.split()[-2:]]
    assert cells and one_format(cells), text


def test_reproduce_table_has_one_format_per_column():
    from ftoc.reproduce import format_table

    rows = {}
    for name, s in (("BC", 1.0), ("FBCST", 1e-3), ("Proposed", 1e-5)):
        v = [0.5 * s, 0.02 * s, 3e-4 * s]
        rows[name] = {"rms_rad": v, "rms_deg": [math.degrees(x) for x in v],
                      "paper": [1e-3, 2e-3, 3e-3], "ratio_rad": [x / 1e-3 for x in v],
                      "ratio_deg": [math.degrees(x) / 1e-3 for x in v],
                      "violation_time": [0.0, 1.25 * s, 0.0],
                      "violation_before_force": [0.0, 0.0, 0.0],
                      "violation_after_force": [0.0, 1.25 * s, 0.0],
                      "max_error_over_bound": [0.5, 1.5 * s, 0.25],
                      "max_error_over_bound_after_5s": [0.5, 1.0, 0.25]}
    text = format_table(rows)
    table = [line.split() for line in text.splitlines()
             if line.split() and line.split()[0] in rows]
    assert len(table) == 18  # 3 controllers x 3 joints x 2 tables
    for part in (table[:9], table[9:]):
        for col in range(2, len(part[0])):
            assert one_format([r[col] for r in part]), [r[col] for r in part]


class _FakeStore:
    """What format_report reads of a store: two cells of two controllers."""

    def __init__(self):
        self._rows = []
        i = 0
        for cell, scale in ((0, 1.0), (1, 1e-4)):
            for k in range(5):
                m = {"controller": "FBCST", "rms": [1e-5 * (k + 1), 0.02 * scale, 0.3],
                     "max_error_over_bound": [0.01 * (k + 1), 0.9 * scale, 0.5],
                     "violation_time": [0.0, 0.0, 0.01 * k], "peak_u": [12.5, 800.0, 1e-3],
                     "saturation_fraction": [0.0, 0.5, 0.0],
                     "command_change_rms": [0.5 * k, 1.0, 30.0 * scale],
                     "saturation_after_startup": [0.0, 0.0, 0.0]}
                self._rows.append({"idx": i, "cell": cell, "phase": "random", "status": "ok",
                                   "metrics": m, "params": {"plant.robot.payload": 0.1 * k}})
                i += 1

    def spec(self):
        from ftoc.studies.spec import Limits

        return SimpleNamespace(name="fake", window=None, worst_case=None, limits=Limits(),
                               overrides=None,
                               base_doc={"initial": {"q0": [0.0, 0.0, 0.0]},
                                         "plant": {"saturation": 2000.0}})

    def counts(self):
        return {"ok": len(self._rows)}

    def rows(self):
        return self._rows

    def cells(self):
        return {0: {"label": "continuous", "axes": {}}, 1: {"label": "sampled", "axes": {}}}


def test_study_show_has_one_format_per_metric_row():
    from ftoc.studies.report import format_report

    text = format_report(_FakeStore())
    rows = [line for line in text.splitlines()
            if line.startswith("  ") and not line.startswith("  quantile")
            and not line.startswith(("  inside", "  implementable"))]
    # 2 cells x (rms, max |e|/bound, peak |u|, saturated fraction, du per sample, saturated
    # after start-up)
    assert len(rows) == 12, text
    for line in rows:
        cells = [c for c in re.split(r"[\s/]+", line[30:]) if c]
        assert len(cells) == 9 and one_format(cells), line
    for line in text.splitlines():
        if line.startswith(("  inside", "  implementable")):
            nums = re.findall(r"= (\S+)\s+Wilson 95 % \[(\S+), (\S+)\]", line)[0]
            assert one_format(nums), line
