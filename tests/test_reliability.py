"""Issue 11, "nothing lost, nothing misleading": one test per defect of the issue (numbered as
there), on real files and, where the behaviour is the process's, real subprocesses.

Defects 2 and 3 (sweep workers orphaned, sweep points lost) belong to the study engine of
issue 7 and are tested there.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from proc_util import wait_for_handlers

from ftoc.cli import EXIT_INPUT, EXIT_MEANINGLESS, EXIT_SIMULATION, main
from ftoc.errors import OutputError, ResultError, ScenarioError
from ftoc.result import Result, check_output, inspect_run, remove_stale
from ftoc.scenario import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]
PAPER_TOML = ROOT / "scenarios" / "paper_sim.toml"
SRC = ROOT / "src"


def edit(text: str, *pairs) -> str:
    for old, new in pairs:
        assert old in text, old
        text = text.replace(old, new)
    return text


@pytest.fixture
def toml(tmp_path):
    """Factory: the shipped Section IV file at 0.2 s with some edits, as a file of its own."""

    def make(*pairs, name="s.toml"):
        p = tmp_path / name
        p.write_text(edit(PAPER_TOML.read_text(), ("duration = 30.0", "duration = 0.2"),
                          *pairs))
        return p

    return make


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line(err: str) -> bool:
    return err.count("\n") == 1 and err.startswith("ftoc: ") and "Traceback" not in err


def cli(*argv, timeout=120, **kw):
    """``python -m ftoc.cli ARGV`` in a real subprocess."""
    env = dict(os.environ, PYTHONPATH=str(SRC))
    return subprocess.run([sys.executable, "-m", "ftoc.cli", *map(str, argv)],
                          capture_output=True, text=True, timeout=timeout, env=env, **kw)


@pytest.fixture
def saved_run(toml, tmp_path, capsys):
    """A complete run folder (0.2 s), saved by the command line."""
    out = tmp_path / "run"
    code, _, err = run(capsys, "simulate", toml(), "--out", out)
    assert code == 0, err
    return out


# --- defect 1: the result pair is one unit ---------------------------------------------------
def test_interrupt_while_saving_keeps_the_old_run_whole(saved_run, monkeypatch):
    """An interrupt at any point of a save leaves the previous run complete, and no file."""
    old = Result.load(saved_run)
    new = Result(dict(old.signals), dict(old.metrics, run_id=None), old.scenario)
    import ftoc._files as files

    real = files.write_new
    for after in range(3):  # interrupt after 0, 1, 2 files were written
        calls = []

        def flaky(folder, name, write, calls=calls, after=after):
            if len(calls) == after:
                raise KeyboardInterrupt
            calls.append(name)
            real(folder, name, write)

        monkeypatch.setattr(files, "write_new", flaky)
        if after < 2:
            with pytest.raises(KeyboardInterrupt):
                new.save(saved_run)
        else:  # both written: an extra file's writer is interrupted instead
            monkeypatch.setattr(files, "write_new", real)
            with pytest.raises(KeyboardInterrupt):
                new.save(saved_run, extra=lambda d: (_ for _ in ()).throw(KeyboardInterrupt))
        back = Result.load(saved_run)
        assert back.metrics["run_id"] == old.metrics["run_id"]
        assert sorted(os.listdir(saved_run.parent)) == ["run", "s.toml"]


def test_failed_rename_puts_the_old_run_back(saved_run, monkeypatch):
    old_id = Result.load(saved_run).metrics["run_id"]
    res = Result.load(saved_run)
    res.metrics["run_id"] = None
    real = os.rename

    def rename(a, b):
        if ".ftoc-tmp-" in str(a):
            raise OSError(5, "I/O error (injected)")
        return real(a, b)

    monkeypatch.setattr(os, "rename", rename)
    with pytest.raises(OSError, match="injected"):
        res.save(saved_run)
    monkeypatch.setattr(os, "rename", real)
    assert Result.load(saved_run).metrics["run_id"] == old_id
    assert sorted(os.listdir(saved_run.parent)) == ["run", "s.toml"]


def test_mixed_pair_is_refused_by_load_and_show(toml, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert run(capsys, "simulate", toml(), "--out", a)[0] == 0
    assert run(capsys, "simulate", toml(), "--out", b, "--duration", "0.15")[0] == 0
    shutil.copy(b / "signals.npz", a / "signals.npz")  # what the old two renames could leave
    with pytest.raises(ResultError, match="two different runs"):
        Result.load(a)
    code, out, err = run(capsys, "show", a)
    assert code == EXIT_INPUT and one_line(err) and "two different runs" in err
    assert str(a / "signals.npz") in err and out == ""


def test_signals_npz_holds_only_the_signals(saved_run):
    """The run id is the archive's comment: np.load sees the signals and nothing else."""
    from ftoc.record import SIGNALS

    with np.load(saved_run / "signals.npz") as z:
        assert sorted(z.files) == sorted(("t", *SIGNALS))
    with zipfile.ZipFile(saved_run / "signals.npz") as z:
        assert z.comment == b"ftoc-run-id:" + Result.load(saved_run).metrics["run_id"].encode()


def test_same_rows_other_run_is_refused(toml, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert run(capsys, "simulate", toml(), "--out", a)[0] == 0
    assert run(capsys, "simulate", toml(), "--out", b, "--controller", "bc")[0] == 0
    shutil.copy(b / "signals.npz", a / "signals.npz")
    code, _, err = run(capsys, "show", a)
    assert code == EXIT_INPUT and "run id" in err


def test_stale_temporary_folders_are_removed_and_ignored(saved_run, capsys):
    dead = 2 ** 22 + 12345  # above pid_max: never a live process
    stale = saved_run.parent / f".run.ftoc-tmp-{dead}-deadbeef"
    stale.mkdir()
    (stale / "signals.npz").write_bytes(b"half a file")
    old = saved_run.parent / f".run.ftoc-old-{dead}-cafe0000-0"
    shutil.copytree(saved_run, old)
    mine = saved_run.parent / f".run.ftoc-tmp-{os.getpid()}-00000000"  # a live writer's
    mine.mkdir()
    code, out, _ = run(capsys, "show", saved_run)
    assert code == 0 and "status ok" in out  # show reads the run, never the leftovers
    res = Result.load(saved_run)
    res.save(saved_run)
    assert not stale.exists() and not old.exists() and mine.exists()
    assert remove_stale(saved_run.parent) == []


def test_leftovers_of_older_versions_and_of_atomic_writes(saved_run, tmp_path):
    """Defect 7: the 98 MB ``.signals.npz.XXXX.tmp`` an old interrupted save left in a run
    folder does not block the next save, which removes it with the old run; a killed
    ``atomic_write`` leaves ``.NAME.ftoc-tmp-PID-*.tmp``, removed by the next write."""
    from ftoc._files import atomic_write

    legacy = saved_run / ".signals.npz.k3j_x9a2.tmp"
    legacy.write_bytes(b"\0" * 1000)
    Result.load(saved_run).save(saved_run)
    assert sorted(os.listdir(saved_run)) == ["metrics.json", "signals.npz"]
    dead = 2 ** 22 + 7
    stale = tmp_path / f".table.txt.ftoc-tmp-{dead}-ab_c12.tmp"
    stale.write_text("half")
    atomic_write(tmp_path / "table.txt", b"whole")
    assert not stale.exists() and (tmp_path / "table.txt").read_bytes() == b"whole"
    assert (tmp_path / "table.txt").stat().st_mode & 0o777 == 0o666 & ~_umask()


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def test_result_files_follow_the_umask(toml, tmp_path, capsys):
    old = os.umask(0o022)
    try:
        assert run(capsys, "simulate", toml(), "--out", tmp_path / "r", "--plot")[0] == 0
    finally:
        os.umask(old)
    for name in ("metrics.json", "signals.npz", "plot.png"):
        assert (tmp_path / "r" / name).stat().st_mode & 0o777 == 0o644, name
    assert (tmp_path / "r").stat().st_mode & 0o777 == 0o755


def test_interrupted_save_removes_the_parents_it_made(saved_run, tmp_path, monkeypatch):
    import ftoc._files as files

    res = Result.load(saved_run)

    def boom(folder, name, write):
        raise KeyboardInterrupt

    monkeypatch.setattr(files, "write_new", boom)
    with pytest.raises(KeyboardInterrupt):
        res.save(tmp_path / "a" / "b" / "run")
    assert not (tmp_path / "a").exists()


def test_fast_exit_discards_the_save_in_progress(saved_run, tmp_path):
    """What ``ftoc simulate`` removes when a signal comes inside an import during a save
    (e.g. matplotlib's, for --plot) and it exits at once: the temporary folder and the
    parents that save made, never the committed run."""
    import ftoc._files as files

    res = Result.load(saved_run)
    res.metrics.pop("run_id")
    seen = []

    def extra(folder):
        assert folder in files._UNFINISHED and (folder / "signals.npz").exists()
        files.discard_unfinished()  # what the command line's fast exit calls
        seen.append((folder.exists(), (tmp_path / "new").exists(), dict(files._UNFINISHED)))
        raise KeyboardInterrupt  # os._exit in the real case; here the save unwinds

    with pytest.raises(KeyboardInterrupt):
        res.save(tmp_path / "new" / "deeper" / "run", extra=extra)
    assert seen == [(False, False, {})]  # removed by discard_unfinished itself
    assert not (tmp_path / "new").exists()
    assert files._UNFINISHED == {}
    res.save(saved_run, extra=lambda d: None)
    assert files._UNFINISHED == {} and Result.load(saved_run).metrics["run_id"]


def test_engine_errors_name_the_file(toml, tmp_path, capsys, monkeypatch):
    import ftoc.run

    def picky(*a, **k):
        raise ValueError("controller.k1 is refused by the engine")

    monkeypatch.setattr(ftoc.run, "simulate", picky)
    p = toml()
    code, _, err = run(capsys, "simulate", p, "--out", tmp_path / "x")
    assert code == EXIT_INPUT and one_line(err) and str(p) in err and "controller.k1" in err


def test_save_through_a_link_replaces_the_linked_folder(saved_run, tmp_path):
    link = tmp_path / "link"
    link.symlink_to(saved_run)
    res = Result.load(saved_run)
    res.metrics.pop("run_id")
    res.save(link)
    assert link.is_symlink() and Result.load(link).metrics["run_id"] == res.metrics["run_id"]
    assert sorted(os.listdir(tmp_path)) == ["link", "run", "s.toml"]


def test_a_run_with_its_figures_and_exports_is_replaced_whole(saved_run):
    for name in ("errors.png", "errors.pdf", "errors.svg", "signals.csv"):
        (saved_run / name).write_text("of the old run")
    res = Result.load(saved_run)
    res.metrics.pop("run_id")
    res.save(saved_run)
    assert sorted(os.listdir(saved_run)) == ["metrics.json", "signals.npz"]


def test_save_refuses_a_folder_of_other_files(tmp_path, saved_run):
    res = Result.load(saved_run)
    other = tmp_path / "mine"
    other.mkdir()
    (other / "thesis.tex").write_text("precious")
    with pytest.raises(OutputError, match="not a ftoc run"):
        res.save(other)
    assert (other / "thesis.tex").read_text() == "precious"


# --- defect 4: --out checked before the run ---------------------------------------------------
@pytest.mark.parametrize("kind", ["file", "below_file", "proc", "empty", "cwd"])
def test_bad_out_refused_before_the_run(toml, tmp_path, capsys, forbid_run, monkeypatch, kind):
    f = tmp_path / "afile"
    f.write_text("x")
    monkeypatch.chdir(tmp_path)
    out = {"file": f, "below_file": f / "run", "proc": "/proc/x", "empty": "",
           "cwd": "."}[kind]
    code, _, err = run(capsys, "simulate", toml(), "--out", out)
    assert code == EXIT_INPUT and one_line(err), err
    assert "--out" in err
    with pytest.raises(OutputError):
        check_output(out)
    assert f.read_text() == "x"


# --- defect 5: the memory of the logged signals is checked first ----------------------------
@pytest.mark.parametrize("extra, edits", [
    (["--duration", "1e9"], ()),
    ([], (("dt = 1e-4", "dt = 1e-12"),)),
])
def test_huge_runs_are_refused_with_a_named_error(toml, tmp_path, capsys, forbid_run, extra,
                                                  edits):
    code, _, err = run(capsys, "simulate", toml(*edits), "--out", tmp_path / "x", *extra)
    assert code == EXIT_INPUT and one_line(err)
    assert "sim.log_every" in err and "TiB" in err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("extra", [
    ["--duration", "1e20", "--set", "sim.log_every=1000000000000000000"],  # 1e24 steps
    ["--duration", "1e15", "--set", "sim.log_every=1000000000000000000"],  # 1e19 > 2^63
    ["--duration", "1e300"],  # the memory message used to print a 300-digit row count
])
def test_step_counts_beyond_int64_are_refused_by_key(toml, tmp_path, capsys, forbid_run,
                                                      extra):
    """A step count the loop cannot hold in int64 was "Int value is too large" (no key) for
    1e24 steps, and a second compile of the loop (numba's uint64) for 1e19."""
    code, _, err = run(capsys, "simulate", toml(), "--out", tmp_path / "x", *extra)
    assert code == EXIT_INPUT and one_line(err), err
    assert "--duration: sim.duration" in err and "the loop can count" in err
    assert len(err) < 200
    from ftoc.config import MAX_STEPS, SimConfig

    assert SimConfig(duration=2.0 ** 62, dt=1.0).validate()[0] == 4611686018427388000
    with pytest.raises(ScenarioError, match="the loop can count"):
        SimConfig(duration=2.0 ** 64, dt=1.0).validate()
    assert SimConfig(duration=1.0, log_every=MAX_STEPS).validate()[0] == 10 ** 4
    with pytest.raises(ScenarioError, match="sim.log_every must be an integer >= 1"):
        SimConfig(duration=1.0, log_every=2 ** 63).validate()


def test_memory_estimate_formula():
    from ftoc.config import SimConfig

    sim = SimConfig(duration=300.0, dt=1e-4, log_every=10)
    assert sim.log_bytes(3) == (3_000_000 // 10 + 1) * (1 + 26 * 3) * 8
    sim.check_memory(3, available=10 ** 9)
    with pytest.raises(ScenarioError, match="raise sim.log_every") as info:
        sim.check_memory(3, available=10 ** 8)
    assert info.value.key == "sim.log_every"


# --- defect 6: show on malformed files -------------------------------------------------------
BAD_METRICS = [
    ("not json", None, "not valid JSON"),
    ("[]", None, "no 'metrics' entry"),
    ('{"metrics": 3}', "metrics", "must be a table"),
    ('{"metrics": {}}', "metrics.rms", "must be a non-empty list"),
    ('{"metrics": {"rms": "abc"}}', "metrics.rms", "must be a non-empty list"),
    ('{"metrics": {"rms": [1, "abc"]}}', "metrics.rms", "must be a non-empty list"),
    ('{"metrics": {"rms": [1.0], "rms_deg": [1, 2]}}', "metrics.rms_deg", "1 numbers"),
    ('{"metrics": {"rms": [1.0], "failure": 3}}', "metrics.failure", "must be a table"),
    ('{"metrics": {"rms": [1.0], "steps": "many"}}', "metrics.steps", "integer"),
    ('{"metrics": {"rms": [1.0], "rms_window": 5}}', "metrics.rms_window", "start, end"),
    ('{"metrics": {"rms": [1.0]}, "scenario": {"sim": {"dt": []}}}', "scenario.sim.dt",
     "number"),
    ('{"metrics": {"rms": [1.0]}, "scenario": 7}', "scenario", "must be a table"),
]


@pytest.mark.parametrize("text, key, match", BAD_METRICS)
def test_show_malformed_metrics_is_one_line(tmp_path, capsys, text, key, match):
    p = tmp_path / "metrics.json"
    p.write_text(text)
    code, out, err = run(capsys, "show", p)
    assert code == EXIT_INPUT and one_line(err) and match in err and out == ""
    assert str(p) in err
    if key is not None:
        assert key in err


def test_show_truncated_or_corrupt_signals(saved_run, capsys):
    data = (saved_run / "signals.npz").read_bytes()
    for broken in (data[: len(data) // 2], data[:100], b"",
                   data[:2000] + bytes(1000) + data[3000:]):
        (saved_run / "signals.npz").write_bytes(broken)
        code, _, err = run(capsys, "show", saved_run)
        assert code == EXIT_INPUT and one_line(err) and "signals.npz" in err, err
        with pytest.raises(ResultError):
            Result.load(saved_run)
    (saved_run / "signals.npz").unlink()
    code, _, err = run(capsys, "show", saved_run)
    assert code == EXIT_INPUT and "signals.npz" in err and "missing" in err


def test_load_decompresses_each_signal_once(saved_run, monkeypatch):
    """Result.load reads each member of signals.npz in full once (its CRC checked on that
    read; before it, only the .npy headers), not once to check it and once more to load it."""
    read = []
    real = zipfile.ZipFile.read

    def counting(self, name, *args, **kwargs):
        read.append(name.filename if isinstance(name, zipfile.ZipInfo) else name)
        return real(self, name, *args, **kwargs)

    def no_testzip(self):
        raise AssertionError("testzip decompresses every member a second time")

    monkeypatch.setattr(zipfile.ZipFile, "read", counting)
    monkeypatch.setattr(zipfile.ZipFile, "testzip", no_testzip)
    res = Result.load(saved_run)
    members = [f"{k}.npy" for k in res.signals]
    assert sorted(read) == sorted(members)
    monkeypatch.setattr(zipfile.ZipFile, "read", real)
    with zipfile.ZipFile(saved_run / "signals.npz") as z:  # the same arrays as np.load's
        with np.load(saved_run / "signals.npz") as direct:
            assert sorted(direct.files) == sorted(res.signals) and z.comment
            for k in direct.files:
                assert np.array_equal(direct[k], res.signals[k], equal_nan=True)


def test_compiling_is_true_inside_llvm():
    """The command line's signal handler asks ftoc._critical.compiling(): true while numba
    is inside LLVM (compiling a new kernel here), false after."""
    import numba
    from numba.core import event

    from ftoc import _critical, _jit  # noqa: F401 - _jit registers the counting listener

    seen = []

    class Probe(event.Listener):
        def on_start(self, ev):
            seen.append(_critical.compiling())

        def on_end(self, ev):
            pass

    probe = Probe()
    event.register("numba:llvm_lock", probe)
    try:
        numba.njit(lambda x: x + 1)(1)
    finally:
        event.unregister("numba:llvm_lock", probe)
    assert seen and all(seen)
    assert not _critical.compiling()


def test_show_rejects_signals_with_another_row_count(saved_run, capsys):
    res = Result.load(saved_run)
    rid = res.metrics["run_id"]
    with open(saved_run / "signals.npz", "wb") as fh:
        np.savez_compressed(fh, **{k: v[:-1] for k, v in res.signals.items()})
    with zipfile.ZipFile(saved_run / "signals.npz", "a") as z:
        z.comment = b"ftoc-run-id:" + rid.encode()
    code, _, err = run(capsys, "show", saved_run)
    assert code == EXIT_INPUT and "rows" in err and "two different runs" in err


# --- defect 7: signals stop the run; no traceback; no .tmp --------------------------------
def test_sigint_and_sigterm_exit_codes_one_line(tmp_path):
    """Real signals to a real process (the timing contract is in test_reliability_signals)."""
    import signal
    import time

    for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
        env = dict(os.environ, PYTHONPATH=str(SRC))
        proc = subprocess.Popen([sys.executable, "-m", "ftoc.cli", "simulate", str(PAPER_TOML),
                                 "--out", str(tmp_path / "x"), "--duration", "60"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env)
        wait_for_handlers(proc)
        time.sleep(0.5)  # then inside the imports, the compile or the loop
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == code, err
        assert err == f"ftoc: interrupted by {signal.Signals(sig).name}\n"
        assert sorted(os.listdir(tmp_path)) == []


def test_debug_shows_the_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[sim]\ndtt = 1\n")
    proc = cli("--debug", "simulate", bad, "--out", tmp_path / "x")
    assert proc.returncode == EXIT_INPUT
    assert "Traceback" in proc.stderr and proc.stderr.strip().endswith("'sim.dt'?)")
    proc = cli("simulate", bad, "--out", tmp_path / "x", "--debug")
    assert "Traceback" in proc.stderr


def test_unexpected_exception_is_one_line(monkeypatch, toml, tmp_path, capsys):
    import ftoc.run

    def broken(*a, **k):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(ftoc.run, "simulate", broken)
    code, _, err = run(capsys, "simulate", toml(), "--out", tmp_path / "x")
    assert code == 5 and one_line(err) and "internal error (ZeroDivisionError: a bug)" in err
    assert not (tmp_path / "x").exists()


# --- defect 8: honest metrics for failed runs -------------------------------------------------
def diverging(toml):
    """Huge gains and no saturation: the state leaves the floats at t = 1e-4 s."""
    return toml(("K21 = 60.0", "K21 = 1e9"), ("saturation = 2000.0", "saturation = inf"))


def test_early_failure_reports_nan_rms_and_actual_end(toml, tmp_path, capsys):
    code, out, err = run(capsys, "simulate", diverging(toml), "--out", tmp_path / "x")
    assert code == EXIT_SIMULATION and one_line(err)
    assert "failing model: true" in err
    m = json.loads((tmp_path / "x" / "metrics.json").read_text())["metrics"]
    assert m["verdict"] == "diverged" and m["numerics"] == "diverged"
    assert all(v == "nan" for v in m["rms"]), m["rms"]  # not the old misleading 0
    assert m["rms_window"] is None and m["rms_window_requested"] == [0.1, 0.2]
    assert "no step of the RMS window" in m["rms_note"]
    assert m["end_time"] == pytest.approx(1e-4) == m["failure"]["time"]
    assert m["failing_model"] == "true" and "qd[1]" in m["failing_component"]
    assert "FAILED at t = 1.000e-04 s" in out and "failing: the true robot's state" in out


def test_late_failure_rms_covers_the_completed_part_only(short_scenario):
    import dataclasses

    from ftoc import simulate
    from ftoc.controllers import BC

    sc = short_scenario("BC", duration=1.0, dt=1e-2, log_every=1, rms_window=(0.0, None))
    sc = sc.with_(controller=BC(K1=1e4, K2=1e5),
                  plant=dataclasses.replace(sc.plant, saturation=math.inf))
    res = simulate(sc, raise_on_failure=False)
    m = res.metrics
    assert m["numerics"] == "diverged"
    end = m["end_time"]
    assert 0 < end < 1.0 and m["rms_window"][1] <= end + 1e-12
    assert m["rms_window"][1] < m["rms_window_requested"][1]
    assert "completed part" in m["rms_note"]
    assert all(math.isfinite(x) for x in m["rms"])


class _Robot:
    """A robot whose mass matrix is as given (for the Python-side model diagnosis)."""

    def __init__(self, pd: bool):
        self.pd = pd

    def mass(self, q):
        return np.eye(3) if self.pd else -np.eye(3)


@pytest.mark.parametrize("true_pd, nominal_pd, expected", [
    (False, True, "true"), (True, False, "nominal"), (True, True, "true or nominal")])
def test_not_positive_definite_names_the_model(true_pd, nominal_pd, expected):
    from types import SimpleNamespace

    from ftoc.diagnosis import failing_model as _failing_model
    from ftoc.record import STATUS_NOT_PD

    sc = SimpleNamespace(robot=SimpleNamespace(n=3, mass=_Robot(nominal_pd).mass),
                         plant=SimpleNamespace(robot=_Robot(true_pd), engine="ftoc"),
                         controller=SimpleNamespace(observer=object()))
    sig = {"t": np.zeros(2), "q": np.zeros((2, 3)), "y": np.zeros((2, 3))}
    assert _failing_model(sc, STATUS_NOT_PD, -1, sig)["failing_model"] == expected
    sc.controller = SimpleNamespace()  # no observer: only the true M is factorised
    assert _failing_model(sc, STATUS_NOT_PD, -1, sig)["failing_model"] == "true"


@pytest.mark.parametrize("model", ["true", "nominal"])
def test_the_engine_names_the_model_whose_mass_matrix_failed(model):
    """A real run whose true (or nominal) arm has negated inertial parameters, so that M(q)
    (or the observer's M0(y)) is negative definite: the engine's failure index says which
    (ftoc.record.PD_TRUE / PD_NOMINAL), and the metrics name that model, not "true or
    nominal" (the Python re-check of the last logged row cannot see a matrix that failed
    before the first row)."""
    from dataclasses import replace

    from ftoc import SimConfig
    from ftoc.engines.native import run_prepared
    from ftoc.loop import prepare
    from ftoc.paper import paper_scenario
    from ftoc.record import PD_NOMINAL, PD_TRUE, STATUS_NOT_PD
    from ftoc.result import Result

    sc = paper_scenario("Proposed", sim=SimConfig(duration=0.01, rms_window=(0.0, None)))
    pr = prepare(sc)
    field = "true_fp" if model == "true" else "nom_fp"
    negated = -getattr(pr.model, field)
    negated.setflags(write=False)  # read-only as the robot's own: the loop already compiled
    bad = replace(pr, model=pr.model._replace(**{field: negated}))
    raw = run_prepared(bad)
    res = Result.from_run(sc, raw.log, raw.stats, raw.wall)
    assert res.status == STATUS_NOT_PD
    assert res.metrics["failure"]["index"] == (PD_TRUE if model == "true" else PD_NOMINAL)
    assert res.metrics["failing_model"] == model
    assert model in res.failure_message() and "joint" not in res.failure_message()


# --- defect 9: validation gaps ----------------------------------------------------------------
def test_negative_seed_is_any_integer(toml, tmp_path, capsys):
    p = toml(("power = 0.0", "power = 57e-8"), ("seed = 1", "seed = -1"))
    code, _, err = run(capsys, "simulate", p, "--out", tmp_path / "x")
    assert code == 0, err
    assert load_scenario(p).plant.noise.seed == -1


@pytest.mark.parametrize("edits, key, match", [
    ((("duration = 0.2", "duration = 100.00005"),), "sim.duration", "positive multiple"),
    ((("power = 0.0", "power = 57e-8"), ("hold = 0.1", "hold = 0.10005")), "plant.noise.hold",
     "positive multiple"),
    ((("q0 = [0.0, 22.9, 28.6]", 'q0 = [0.0, "nan", 28.6]'),), "initial.q0", "finite"),
    ((("q0 = [0.0, 22.9, 28.6]", "q0 = [0.0, 100.0, 28.6]"),), "initial.q0",
     "initial error of joint 2"),
    ((("mass_scale = [1.0, 1.0, 1.0]\n", "mass_scale = [1.0, 1.0, 1.0]\n\n[plant.robot]\n"
       "type = \"urdf\"\npath = \"/nonexistent.urdf\"\n"),), "plant.robot", ""),
    ((("[sim]", '[plant.noise.extra]\n[sim]'),), "plant.noise", "unknown key"),
])
def test_errors_name_the_file_and_the_key(toml, tmp_path, capsys, forbid_run, edits, key,
                                          match):
    p = toml(*edits)
    code, _, err = run(capsys, "simulate", p, "--out", tmp_path / "x")
    assert code == EXIT_INPUT and one_line(err), err
    assert str(p) in err and key in err and match in err
    from ftoc.scenario import check_scenario

    with pytest.raises(ScenarioError) as info:
        check_scenario(load_scenario(p))
    assert info.value.file in (None, str(p)) and info.value.key.startswith(key)


def test_duration_multiple_is_exact_not_rounded(toml, tmp_path, capsys, forbid_run):
    from ftoc.config import SimConfig

    assert SimConfig(duration=30.0, dt=1e-4).validate()[0] == 300000
    assert SimConfig(duration=1e4, dt=1e-4).validate()[0] == 10 ** 8
    with pytest.raises(ScenarioError, match="sim.duration = 100.00005"):
        SimConfig(duration=100.00005, dt=1e-4).validate()
    with pytest.raises(ScenarioError, match="sim.sample_period"):
        SimConfig(duration=1.0, dt=1e-4, timing="sampled", sample_period=1.00000001e-3
                  ).validate()
    code, _, err = run(capsys, "simulate", toml(), "--out", tmp_path / "x", "--duration",
                       "0.20000001")
    assert code == EXIT_INPUT and "--duration" in err and "sim.duration" in err


def test_n_mismatch_names_the_key(forbid_run):
    from ftoc.paper import paper_scenario

    d = paper_scenario("BC").to_dict()
    d["plant"]["robot"] = {"type": "arm3"}
    scenario_from_dict(d)  # same n: fine
    d["reference"]["offset"] = [0.0, 0.0]
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(d)
    assert info.value.key == "reference.offset"


def test_deep_nesting_is_one_line(tmp_path, capsys):
    p = tmp_path / "deep.toml"
    p.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    code, _, err = run(capsys, "simulate", p, "--out", tmp_path / "o")
    assert code == EXIT_INPUT and one_line(err) and str(p) in err
    q = tmp_path / "deep.json"
    q.write_text('{"plant": ' + '{"a": ' * 5000 + "1" + "}" * 5001)
    code, _, err = run(capsys, "simulate", q, "--out", tmp_path / "o")
    assert code == EXIT_INPUT and one_line(err) and str(q) in err
    deep: dict = {}
    t = deep
    for _ in range(100):
        t["robot"] = {}
        t = t["robot"]
    with pytest.raises(ScenarioError, match="nested deeper"):
        scenario_from_dict({"plant": deep})


def test_urdf_parse_error_is_one_line(tmp_path):
    pytest.importorskip("pinocchio")
    urdf = tmp_path / "bad.urdf"
    urdf.write_text("<robot name='x'><link></robot>")
    p = tmp_path / "u.toml"
    p.write_text(edit(PAPER_TOML.read_text(), ("[robot]\ntype = \"arm3\"",
                                               f"[robot]\ntype = \"urdf\"\npath = \"{urdf}\"\n"
                                               "[robot_arm3_unused]"))
                 .split("[robot_arm3_unused]")[0] + "\n")
    proc = cli("simulate", p, "--out", tmp_path / "o")
    assert proc.returncode == EXIT_INPUT, proc.stderr
    assert proc.stderr.count("\n") == 1 and "bad.urdf" in proc.stderr, proc.stderr


@pytest.mark.parametrize("edits", [
    (("frequency_hz = 0.5", "frequency_hz = 1e6"),),
])
def test_absurd_runs_are_meaningless_not_ok(toml, tmp_path, capsys, edits):
    code, out, err = run(capsys, "simulate", toml(*edits), "--out", tmp_path / "x")
    assert code == EXIT_MEANINGLESS and one_line(err) and "meaningless" in err
    m = json.loads((tmp_path / "x" / "metrics.json").read_text())["metrics"]
    assert m["status"] == "meaningless" and m["verdict"] == "meaningless"
    assert m["numerics"] == "ok" and m["meaningless"] and m["meaningless_reasons"]
    assert "MEANINGLESS" in out and "verdict meaningless" in out


def test_paper_runs_keep_their_verdicts(toml, tmp_path, capsys):
    """The shipped scenario is ok; BC violates its bounds but is not meaningless."""
    assert run(capsys, "simulate", toml(), "--out", tmp_path / "p")[0] == 0
    m = inspect_run(tmp_path / "p")[0]["metrics"]
    assert (m["verdict"], m["status"], m["constraint"]) == ("ok", "ok", "inside")
    assert m["peak_u_cmd"] == m["peak_u"] and len(m["peak_u_applied"]) == 3
    assert all(a <= 0.8 * 2000 + 1e-9 for a in m["peak_u_applied"])


def test_zip_check_detects_flipped_byte(saved_run, capsys):
    p = saved_run / "signals.npz"
    data = bytearray(p.read_bytes())
    with zipfile.ZipFile(p) as z:
        info = z.getinfo("q.npy")
    data[info.header_offset + 200] ^= 0xFF
    p.write_bytes(bytes(data))
    code, _, err = run(capsys, "show", saved_run)
    assert code == EXIT_INPUT and "signals.npz" in err


# --- determinism ---------------------------------------------------------------------------
def test_a_run_is_a_function_of_its_scenario(toml, tmp_path, capsys):
    """Same scenario (noise on, seed -1), same signals bit for bit, also when repeated from
    the saved metrics.json."""
    p = toml(("power = 0.0", "power = 57e-8"), ("seed = 1", "seed = -1"))
    a, b = tmp_path / "a", tmp_path / "b"
    assert run(capsys, "simulate", p, "--out", a)[0] == 0
    assert run(capsys, "simulate", a / "metrics.json", "--out", b)[0] == 0
    ra, rb = Result.load(a), Result.load(b)
    assert ra.scenario == rb.scenario
    for name in ra.signals:
        np.testing.assert_array_equal(ra.signals[name], rb.signals[name], err_msg=name)
    for key in ("rms", "max_abs_error", "peak_u_cmd", "peak_u_applied", "verdict"):
        assert ra.metrics[key] == rb.metrics[key]
