"""Property-based fuzzing (hypothesis) of everything that reads files: scenario documents and
saved runs (``ftoc show``, :meth:`Result.load`).

The property: every input either loads, or raises the library's own error type
(:class:`ftoc.errors.ScenarioError` / :class:`ftoc.errors.ResultError`) naming a key, and the
command line answers with exit status 0 or 1 and one line on stderr. Never another exception,
never a traceback. ``-m slow`` runs the same properties on many more examples.
"""

from __future__ import annotations

import copy
import io
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ftoc.cli import main
from ftoc.errors import TOP_KEYS, ResultError, ScenarioError
from ftoc.result import Result
from ftoc.scenario import scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]
PAPER = tomllib.loads((ROOT / "scenarios" / "paper_sim.toml").read_text())

#: examples per property in ``make test`` (fast) and with ``-m slow``
FAST, SLOW = 150, 5000

# every key a scenario file knows, and some near misses
KEYS = sorted({"name", "robot", "plant", "reference", "funnel", "controller", "initial", "sim",
               "type", "lengths", "masses", "g", "mass_model", "payload", "mass_scale",
               "friction", "force", "fault", "saturation", "noise", "engine", "b", "c", "psi",
               "times", "values", "sign", "factor", "onset", "power", "hold", "seed", "unit",
               "offset", "amplitude", "frequency_hz", "phase", "upper", "lower", "rho0",
               "rho_inf", "rate", "K1", "K2", "K10", "K11", "K20", "K21", "beta", "z_reg",
               "guard", "alpha_dot", "observer", "gamma", "eps", "lam", "q0", "qd0",
               "duration", "dt", "timing", "sample_period", "log_every", "rms_window", "path",
               "example_robot_data", "ee_frame", "locked_joints", "locked_positions",
               "metrics", "scenario", "frictoin", "", " ", "Sim", "dt\x00", "implementable",
               "command_change_rms", "saturation_after_startup", "command_change_max"})

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-10 ** 30, max_value=10 ** 30),
    st.integers(), st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 3, 1e-4, 0.1, 0.5, 30.0, 1e9, 1e-12, 2.0 ** 70, 5e-324,
                     1.7e308, "nan", "inf", "-inf", "end", "rad", "deg", "point", "rod",
                     "arm3", "urdf", "bc", "fbcst", "proposed", "neso", "linear", "sines",
                     "exponential", "sampled", "continuous", "mujoco", "ftoc", "analytic"]),
    st.text(max_size=12),
)
values = st.recursive(
    scalars,
    lambda kids: st.one_of(st.lists(kids, max_size=5),
                           st.dictionaries(st.sampled_from(KEYS) | st.text(max_size=6), kids,
                                           max_size=5)),
    max_leaves=25,
)


def _paths(d, prefix=()):
    """Every path (tuple of keys) of a nested dict."""
    for k, v in d.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))


PAPER_PATHS = sorted(_paths(PAPER))


@st.composite
def mutated_paper(draw):
    """The shipped scenario with a few keys set, added, deleted, or nested deeply."""
    doc = copy.deepcopy(PAPER)
    for _ in range(draw(st.integers(1, 4))):
        action = draw(st.sampled_from(["set", "set", "add", "delete", "deep", "wide"]))
        path = draw(st.sampled_from(PAPER_PATHS))
        parent = doc
        for k in path[:-1]:
            parent = parent.get(k) if isinstance(parent, dict) else None
        if not isinstance(parent, dict):
            continue
        last = path[-1]
        if action == "set":
            parent[last] = draw(values)
        elif action == "add":
            parent[draw(st.sampled_from(KEYS))] = draw(values)
        elif action == "delete":
            parent.pop(last, None)
        elif action == "deep":
            v = draw(scalars)
            for _ in range(draw(st.integers(2, 200))):
                v = {draw(st.sampled_from(KEYS)): v} if draw(st.booleans()) else [v]
            parent[last] = v
        else:  # wide
            parent[last] = {f"k{i}": i for i in range(draw(st.integers(10, 300)))}
    return doc


random_docs = st.dictionaries(st.sampled_from(KEYS), values, max_size=8)


def check_load(doc) -> None:
    try:
        sc = scenario_from_dict(doc)
    except ScenarioError as err:
        assert err.key is not None, str(err)
        head = err.key.split(".")[0].split("[")[0]
        assert head in TOP_KEYS + ("scenario", "metrics", ""), err.key
        assert err.key == "" or head in str(err), (err.key, str(err))
        assert "\n" not in str(err)
    else:
        assert sc.robot.n == len(sc.q0)


@pytest.mark.parametrize("strategy", ["mutated", "random"])
@settings(max_examples=FAST, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_scenario_documents_load_or_raise_a_named_error(data, strategy):
    doc = data.draw(mutated_paper() if strategy == "mutated" else random_docs)
    check_load(doc)


@pytest.mark.slow
@settings(max_examples=SLOW, deadline=None, suppress_health_check=list(HealthCheck))
@given(doc=mutated_paper() | random_docs)
def test_scenario_documents_slow(doc):
    check_load(doc)


@settings(max_examples=100, deadline=None, suppress_health_check=list(HealthCheck))
@given(text=st.text(max_size=200) | st.sampled_from(["[", "a = [" * 3000, "x=1\n" * 3]))
def test_scenario_text_files(tmp_path_factory, text, capsys):
    """Arbitrary TOML text through the command line: exit 1 and one line naming the file."""
    p = tmp_path_factory.mktemp("t") / "s.toml"
    p.write_bytes(text.encode("utf-8", "replace"))
    code = main(["simulate", str(p), "--out", str(p.parent / "o"), "--duration", "1e-4"])
    _, err = capsys.readouterr()
    assert code in (0, 1, 3, 4), err
    if code == 1:
        assert err.count("\n") == 1 and str(p) in err


# --- saved runs ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def a_run(tmp_path_factory):
    """The bytes of a real saved run (BC, 0.05 s)."""
    from ftoc import simulate
    from ftoc.config import SimConfig
    from ftoc.paper import paper_scenario

    sc = paper_scenario("BC", sim=SimConfig(duration=0.05, dt=1e-4, rms_window=(0.0, None)))
    out = tmp_path_factory.mktemp("run") / "run"
    simulate(sc).save(out)
    return Files((out / "metrics.json").read_bytes(), (out / "signals.npz").read_bytes())


class Files(tuple):
    """The two files' bytes (short repr: hypothesis prints its arguments)."""

    def __new__(cls, metrics, signals):
        return super().__new__(cls, (metrics, signals))

    def __repr__(self):
        return f"Files(<{len(self[0])} bytes>, <{len(self[1])} bytes>)"


METRIC_KEYS = ["rms", "rms_deg", "max_abs_error", "violation_time", "max_error_over_bound",
               "peak_u", "peak_u_cmd", "peak_u_applied", "saturation_fraction", "status",
               "controller", "failure", "rms_window", "steps", "rows", "run_id",
               "guarded_evaluations", "guarded_fraction", "loop_time_s", "verdict",
               "meaningless", "meaningless_reasons", "end_time", "rms_note", "mass_model"]


@st.composite
def corrupted_metrics(draw, files):
    original = files[0]
    how = draw(st.sampled_from(["entry", "entry", "drop", "truncate", "flip", "random",
                                "scenario"]))
    if how in ("entry", "drop", "scenario"):
        doc = json.loads(original)
        if how == "entry":
            doc["metrics"][draw(st.sampled_from(METRIC_KEYS))] = draw(values)
        elif how == "drop":
            doc["metrics"].pop(draw(st.sampled_from(METRIC_KEYS)), None)
        else:
            path = draw(st.sampled_from(sorted(_paths(doc["scenario"]))))
            t = doc["scenario"]
            for k in path[:-1]:
                t = t[k]
            t[path[-1]] = draw(values)
        return json.dumps(doc, allow_nan=True).encode()
    if how == "truncate":
        return original[: draw(st.integers(0, len(original)))]
    if how == "flip":
        data = bytearray(original)
        for _ in range(draw(st.integers(1, 5))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] = draw(st.integers(0, 255))
        return bytes(data)
    return json.dumps(draw(values)).encode()


@st.composite
def corrupted_signals(draw, files):
    original = files[1]
    how = draw(st.sampled_from(["truncate", "flip", "flip", "zero", "junk", "arrays"]))
    data = bytearray(original)
    if how == "truncate":
        return original[: draw(st.integers(0, len(original) - 1))]
    if how == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= draw(st.integers(1, 255))
        return bytes(data)
    if how == "zero":
        i = draw(st.integers(0, len(data) - 1))
        j = min(len(data), i + draw(st.integers(1, 4096)))
        data[i:j] = bytes(j - i)
        return bytes(data)
    if how == "junk":
        return draw(st.binary(max_size=300))
    with np.load(io.BytesIO(original)) as z:  # other arrays, same names
        arrays = {k: z[k] for k in z.files}
    name = draw(st.sampled_from(sorted(arrays)))
    arrays[name] = np.asarray(draw(st.sampled_from(
        [np.zeros(3), np.zeros((0, 3)), np.array("x"), arrays[name][:-1] if arrays[name].ndim
         else np.array(["a", "b"]), np.zeros((2, 2, 2))])))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def check_show(folder: Path, capsys) -> None:
    for argv in (["show", str(folder)], ["show", str(folder), "--scenario"]):
        code = main(argv)
        out, err = capsys.readouterr()
        assert code in (0, 1), (code, err)
        if code == 1:
            assert err.count("\n") == 1 and err.startswith("ftoc: error: "), err
            assert str(folder) in err and "Traceback" not in err
    try:
        Result.load(folder)
    except ResultError as err:
        assert err.key is not None and err.file is not None


def _write(tmp_path_factory, metrics: bytes, signals: bytes) -> Path:
    folder = tmp_path_factory.mktemp("shown")
    (folder / "metrics.json").write_bytes(metrics)
    (folder / "signals.npz").write_bytes(signals)
    return folder


def _show_metrics_property(n):
    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(data=st.data())
    def prop(a_run, tmp_path_factory, capsys, data):
        folder = _write(tmp_path_factory, data.draw(corrupted_metrics(a_run)), a_run[1])
        check_show(folder, capsys)

    return prop


def _show_signals_property(n):
    @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
    @given(data=st.data())
    def prop(a_run, tmp_path_factory, capsys, data):
        folder = _write(tmp_path_factory, a_run[0], data.draw(corrupted_signals(a_run)))
        check_show(folder, capsys)

    return prop


test_show_corrupted_metrics = _show_metrics_property(FAST)
test_show_corrupted_signals = _show_signals_property(FAST // 2)
test_show_corrupted_metrics_slow = pytest.mark.slow(_show_metrics_property(SLOW))
test_show_corrupted_signals_slow = pytest.mark.slow(_show_signals_property(SLOW // 2))


def test_untouched_run_shows_and_loads(a_run, tmp_path_factory, capsys):
    folder = _write(tmp_path_factory, *a_run)
    assert main(["show", str(folder)]) == 0
    res = Result.load(folder)
    assert math.isfinite(res.metrics["rms"][0]) and "t" in res.signals
