"""Studies and tuning that never hang, never write when asked to read, and refuse what would
exhaust the machine (docs/reliability.md, "Studies and tuning").

Real parts only: a real LocalCluster, real ``dask scheduler`` / ``dask worker`` processes,
real SQLite files, real signals to real ``ftoc`` processes, a real full (tmpfs) and a real
read-only file system when the tests run as root.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import random
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from _procs import interrupt_group, procs_where
from proc_util import wait_for_handlers

from ftoc.studies import StudyError, study_from_dict
from ftoc.studies.report import open_store

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
BIN = Path(sys.executable).parent


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _study(samples: int = 6, duration: float = 0.2) -> dict:
    return {"study": {"base": "paper_reproduction",
                      "metrics": ["rms", "violation_time", "max_error_over_bound"]},
            "set": {"sim.duration": duration, "plant.force.times": [0.1],
                    "sim.log_every": 50},
            "grid": {"controller.type": ["bc", "proposed"]},
            "random": {"samples": samples, "seed": 4,
                       "plant.robot.payload": {"dist": "uniform", "low": 0.0, "high": 1.5}}}


def _toml(d: dict) -> str:
    """The study dict as a TOML file's text (the two-level tables used here)."""
    lines = []
    for table, body in d.items():
        lines.append(f"[{table}]")
        for k, v in body.items():
            if isinstance(v, dict):
                inner = ", ".join(f"{ik} = {json.dumps(iv)}" for ik, iv in v.items())
                lines.append(f'{json.dumps(k)} = {{{inner}}}')
            else:
                lines.append(f'{json.dumps(k)} = {json.dumps(v)}')
    return "\n".join(lines) + "\n"


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _metrics(out) -> dict[int, str]:
    with open_store(out) as st:
        return {r["idx"]: json.dumps(r["metrics"]) for r in st.rows()
                if r["status"] != "pending"}


def _cli(*argv: str, capsys) -> tuple[int, str]:
    from ftoc.cli import main

    code = main(list(argv))
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def one_worker():
    from ftoc.studies.execute import open_client, shutdown

    client, cluster = open_client(workers=1)
    yield client
    shutdown(client, cluster)


@pytest.fixture(scope="module")
def finished(tmp_path_factory, one_worker):
    """A finished study (12 points) and its spec."""
    from ftoc.studies.execute import run_study

    spec = study_from_dict(_study())
    out = tmp_path_factory.mktemp("finished")
    run_study(spec, out, client=one_worker)
    return spec, out


# --- limits before work ----------------------------------------------------------------------
@pytest.mark.parametrize("change, match", [
    ({"random": {"samples": 1e12}}, r"1,000,000,000,000 samples .* above the limit of 100,000"),
    ({"grid": {"plant.robot.payload": list(np.linspace(0, 1, 3000)),
               "plant.force.values[0][2]": list(np.linspace(50, 200, 3000))}},
     r"9,000,000 grid cells"),
    ({"worst_case": {"budget": 1e12, "plant.robot.payload": [0.0, 1.5]}},
     r"worst_case.budget 1,000,000,000,000"),
])
def test_sizes_refused_before_anything_is_expanded(change, match):
    d = _study()
    d.pop("grid")
    for table, body in change.items():
        d[table] = {**d.get(table, {}), **body}
        if table == "grid":
            d.pop("random")
    t0 = time.process_time()
    with pytest.raises(StudyError, match=match) as err:
        study_from_dict(d)
    assert time.process_time() - t0 < 1.0  # CPU time: the machine is shared
    assert "--max-points" in str(err.value)


def test_a_study_larger_than_the_memory_is_refused_even_with_max_points():
    """The plan's and store's memory (1 kB a point) against MemAvailable, read here from
    /proc/meminfo: a study that needs about all of it is refused (the limit is half), before
    anything is expanded, however far --max-points is raised."""
    avail = next(int(ln.split()[1]) * 1024 for ln in Path("/proc/meminfo").read_text()
                 .splitlines() if ln.startswith("MemAvailable:"))
    d = _study()
    d.pop("grid")
    big = avail // 1024  # about the memory available
    d["random"]["samples"] = big
    t0 = time.process_time()
    with pytest.raises(StudyError, match=r"would need about .* GB of memory to plan and "
                                         r"store, more than half of the .* GB available"):
        study_from_dict(d, max_points=big)
    assert time.process_time() - t0 < 1.0


def test_max_points_raises_the_limit_and_tuning_is_counted(tmp_path):
    from ftoc.tuning.spec import TuneError, parse_tuning

    d = _study(samples=3)  # 2 cells x 3 samples = 6 runs
    with pytest.raises(StudyError, match="= 6 runs, above the limit of 5"):
        study_from_dict(d, max_points=5)
    assert study_from_dict(d, max_points=6).samples == 3
    tune = {"tune": {"base": "paper_reproduction", "trials": 1e9},
            "random": {"samples": 2, "seed": 1,
                       "plant.robot.payload": {"dist": "uniform", "low": 0.0, "high": 1.5}},
            "parameters": {"controller.K20": {"low": 5.0, "high": 200.0, "scale": "log"}}}
    t0 = time.process_time()
    with pytest.raises(TuneError, match=r"tune.trials 1,000,000,000 \+ the base design"):
        parse_tuning(tune)
    assert time.process_time() - t0 < 2.0


def _bomb_run(tmp_path: Path) -> Path:
    """A saved run whose signals.npz is replaced by a decompression bomb: a 3 MB member
    that inflates to 3 GiB of zeros, declaring 402,653,184 rows."""
    from ftoc import simulate
    from ftoc.scenario import load_scenario, scenario_from_dict

    doc = load_scenario("paper_reproduction").to_dict()
    doc["sim"].update(duration=0.02, rms_window=[0.0, None])
    res = simulate(scenario_from_dict(doc))
    run = tmp_path / "run"
    res.save(run)
    rows = 402_653_184  # x 8 bytes = 3 GiB
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False,
                                                  "shape": (rows,)})
    head = header.getvalue()
    co = zlib.compressobj(9, zlib.DEFLATED, -15)
    mb = bytes(1 << 20)
    first = co.compress(head + mb) + co.flush(zlib.Z_SYNC_FLUSH)
    block = co.compress(mb) + co.flush(zlib.Z_SYNC_FLUSH)  # the window is all zeros again
    n_blocks = rows * 8 // (1 << 20)
    body = first + block * (n_blocks - 1) + co.flush(zlib.Z_FINISH)
    size = len(head) + rows * 8
    name = b"t.npy"
    local = (b"PK\x03\x04" + (20).to_bytes(2, "little") + bytes(2) + (8).to_bytes(2, "little")
             + bytes(4) + bytes(4) + len(body).to_bytes(4, "little")
             + size.to_bytes(4, "little") + len(name).to_bytes(2, "little") + bytes(2) + name)
    central = (b"PK\x01\x02" + (20).to_bytes(2, "little") * 2 + bytes(2)
               + (8).to_bytes(2, "little") + bytes(4) + bytes(4)
               + len(body).to_bytes(4, "little") + size.to_bytes(4, "little")
               + len(name).to_bytes(2, "little") + bytes(12) + (0).to_bytes(4, "little") + name)
    end = (b"PK\x05\x06" + bytes(4) + (1).to_bytes(2, "little") * 2
           + len(central).to_bytes(4, "little") + (len(local) + len(body)).to_bytes(4, "little")
           + bytes(2))
    (run / "signals.npz").write_bytes(local + body + central + end)
    with zipfile.ZipFile(run / "signals.npz") as z:  # a well-formed archive (CRC aside)
        assert z.infolist()[0].file_size == size
    return run


def test_decompression_bomb_refused_fast_and_small(tmp_path):
    run = _bomb_run(tmp_path)
    assert (run / "signals.npz").stat().st_size < 8 << 20
    probe = ("import resource, sys, time\n"
             "from ftoc.result import Result\n"
             "from ftoc.cli import main\n"
             "base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
             "t0 = time.perf_counter()\n"
             "try:\n"
             "    Result.load(sys.argv[1])\n"
             "except ValueError as err:\n"
             "    msg = str(err)\n"
             "dt = time.perf_counter() - t0\n"
             "code = main(['show', sys.argv[1]])\n"
             "code2 = main(['export', sys.argv[1], '--format', 'csv', '--out', sys.argv[2]])\n"
             "peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base\n"
             "print(repr((dt, time.perf_counter() - t0, peak, code, code2, msg)))\n")
    r = subprocess.run([sys.executable, "-c", probe, str(run), str(tmp_path / "x.csv")],
                       env=_env(), capture_output=True, text=True, timeout=120)
    dt, total, peak_kb, code, code2, msg = eval(r.stdout.strip().splitlines()[-1])
    assert "402653184 rows" in msg and "signals.npz" in msg, msg
    assert dt < 1.0 and total < 3.0, (dt, total)  # Result.load; and load + show + export
    assert peak_kb < 200 * 1024, peak_kb
    assert code == 1 and code2 == 1 and not (tmp_path / "x.csv").exists()
    assert r.stderr.count("ftoc: error:") == 2 and "signals.npz" in r.stderr


def test_npz_cap_refuses_large_declared_arrays(tmp_path, monkeypatch):
    from ftoc.result import Result, ResultError

    run = _bomb_run(tmp_path)
    doc = json.loads((run / "metrics.json").read_text())
    doc["metrics"]["rows"] = 402_653_184  # metrics that agree with the bomb
    (run / "metrics.json").write_text(json.dumps(doc))
    monkeypatch.setenv("FTOC_MAX_SIGNAL_BYTES", str(1 << 30))
    t0 = time.perf_counter()
    with pytest.raises(ResultError, match=r"above the cap of 1073741824 bytes"):
        Result.load(run)
    assert time.perf_counter() - t0 < 1.0


# --- readers never write ----------------------------------------------------------------------
def _damage(kind: str, db: Path) -> None:
    if kind == "empty":
        db.write_bytes(b"")
    elif kind == "truncated":
        data = db.read_bytes()
        db.write_bytes(data[: len(data) // 2])
    elif kind == "garbage":
        db.write_bytes(random.Random(1).randbytes(8192))
    elif kind == "garbage_after_header":
        data = bytearray(db.read_bytes())
        data[100:] = random.Random(2).randbytes(len(data) - 100)
        db.write_bytes(bytes(data))
    elif kind == "foreign":
        db.unlink()
        with contextlib.closing(sqlite3.connect(db)) as c:
            c.execute("CREATE TABLE inventory (item TEXT, n INTEGER)")
            c.commit()
    else:
        sql = {"no_cells_table": "DROP TABLE cells",
               "no_metrics_column": "ALTER TABLE points DROP COLUMN metrics",
               "no_fingerprint": "DELETE FROM meta WHERE key = 'fingerprint'",
               "bad_json_meta": "UPDATE meta SET value = '{\"name\": ' WHERE key = 'study'",
               "bad_json_params": "UPDATE points SET params = '[1, ' WHERE idx = 3",
               "bad_json_metrics": "UPDATE points SET metrics = 'nan nan' WHERE idx = 5",
               "bad_json_cells": "UPDATE cells SET params = '{' WHERE idx = 1"}[kind]
        with contextlib.closing(sqlite3.connect(db)) as c:
            c.execute(sql)
            c.commit()


KINDS = ["empty", "truncated", "garbage", "garbage_after_header", "foreign", "no_cells_table",
         "no_metrics_column", "no_fingerprint", "bad_json_meta", "bad_json_params",
         "bad_json_metrics", "bad_json_cells"]


@pytest.mark.parametrize("kind", KINDS)
def test_damaged_store_one_line_naming_the_file(kind, finished, tmp_path, capsys):
    _, src = finished
    d = tmp_path / "st"
    d.mkdir()
    shutil.copy(src / "study.sqlite", d / "study.sqlite")
    db = d / "study.sqlite"
    _damage(kind, db)
    before = _sha(db)
    for argv in (["study", "show", str(d)], ["study", "export", str(d)],
                 ["study", "plot", str(d)]):
        code, err = _cli(*argv, capsys=capsys)
        lines = err.strip().splitlines()
        assert code == 1 and len(lines) == 1, (argv, err)
        assert lines[0].startswith("ftoc: error: ") and str(db) in lines[0], lines[0]
        assert "internal error" not in lines[0]
    assert _sha(db) == before  # the damaged file is left as it was
    assert sorted(p.name for p in d.iterdir()) == ["study.sqlite"]  # no csv, no worst/, no -wal


def test_resume_refuses_a_damaged_store_unchanged(finished, tmp_path, one_worker):
    from ftoc.studies.execute import run_study

    spec, src = finished
    shutil.copy(src / "study.sqlite", tmp_path / "study.sqlite")
    _damage("no_cells_table", tmp_path / "study.sqlite")
    before = _sha(tmp_path / "study.sqlite")
    with pytest.raises(StudyError, match="no table 'cells'"):
        run_study(spec, tmp_path, resume=True, client=one_worker)
    assert _sha(tmp_path / "study.sqlite") == before


@contextlib.contextmanager
def _mount_tmpfs(where: Path, size: str):
    """A real tmpfs at ``where`` (root only); unmounted on the way out."""
    if os.geteuid() != 0:
        pytest.skip("needs root to mount a tmpfs")
    where.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def test_readers_on_read_only_media_change_nothing(finished, tmp_path, capsys):
    _, src = finished
    with _mount_tmpfs(tmp_path / "ro", "8m") as ro:
        shutil.copy(src / "study.sqlite", ro / "study.sqlite")
        subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
        with pytest.raises(OSError):
            (ro / "probe").write_text("x")
        before = _sha(ro / "study.sqlite")
        code, err = _cli("study", "show", str(ro), capsys=capsys)
        assert code == 0 and "read-only" in err
        code, err = _cli("study", "export", str(ro), "--to", str(tmp_path / "x"), capsys=capsys)
        assert code == 0, err
        code, err = _cli("study", "plot", str(ro), "--to", str(tmp_path / "x"), capsys=capsys)
        assert code == 0, err
        assert _sha(ro / "study.sqlite") == before
        assert sorted(p.name for p in ro.iterdir()) == ["study.sqlite"]
    # and on a writable copy: the file is byte for byte the same after every reader
    d = tmp_path / "rw"
    d.mkdir()
    shutil.copy(src / "study.sqlite", d / "study.sqlite")
    before = _sha(d / "study.sqlite")
    for argv in (["study", "show", str(d)], ["study", "export", str(d)],
                 ["study", "plot", str(d)]):
        assert _cli(*argv, capsys=capsys)[0] == 0
    assert _sha(d / "study.sqlite") == before


# --- storage faults ---------------------------------------------------------------------------
def test_full_disk_is_a_named_error_and_committed_points_stay(finished, tmp_path):
    from ftoc.studies.points import generate_points
    from ftoc.studies.store import StudyStore

    spec, _ = finished
    with _mount_tmpfs(tmp_path / "small", "256k") as small:
        out = small / "study"
        store = StudyStore.open_for_run(out, spec, resume=False)
        store.add_points(generate_points(spec))
        blob = np.random.default_rng(0).bytes(16384)  # incompressible signals
        committed = 0
        with pytest.raises(StudyError) as err:
            for i in range(12):
                store.record(i, {"status": "ok", "status_code": 0, "metrics": {"rms": [1.0]},
                                 "signals": blob})
                committed += 1
        store.close()
        msg = str(err.value)
        assert "disk is full" in msg and str(out / "study.sqlite") in msg and "--resume" in msg
        assert 0 < committed < 12
        with open_store(out) as st:
            assert st.counts().get("ok", 0) == committed


def test_one_writer_per_folder(finished, tmp_path, one_worker, capsys):
    from ftoc.studies.execute import run_study

    spec, _ = finished
    out = tmp_path / "out"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from ftoc.studies.store import lock_out_dir\n"
         "with lock_out_dir(sys.argv[1]):\n    print('locked', flush=True); time.sleep(60)",
         str(out)], env=_env(), stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        t0 = time.monotonic()
        with pytest.raises(StudyError, match=f"another run is writing this folder "
                                             f"\\(PID {holder.pid}"):
            run_study(spec, out, client=one_worker)
        f = tmp_path / "s.toml"
        f.write_text(_toml(_study()))
        code, err = _cli("study", "run", str(f), "--out", str(out), "--workers", "1",
                         "--quiet", capsys=capsys)
        assert code == 1 and f"PID {holder.pid}" in err and len(err.strip().splitlines()) == 1
        assert time.monotonic() - t0 < 20  # refused before any cluster starts
        assert not (out / "study.sqlite").exists()
    finally:
        holder.kill()
        holder.wait(timeout=10)
    run_study(spec, out, client=one_worker)  # the lock went with its holder
    assert _metrics(out) == _metrics(finished[1])


def test_store_replaced_during_a_run_stops_it(tmp_path, one_worker):
    from ftoc.studies.execute import run_study

    spec = study_from_dict(_study(samples=10, duration=1.0))
    out = tmp_path / "out"
    box: dict = {}

    def run():
        try:
            run_study(spec, out, client=one_worker, max_in_flight=1)
        except BaseException as err:  # noqa: BLE001 - examined below
            box["err"] = err

    th = threading.Thread(target=run)
    th.start()
    t_end = time.monotonic() + 120
    while time.monotonic() < t_end:
        try:
            with open_store(out) as st:
                if st.counts().get("ok", 0) >= 1:
                    break
        except StudyError:
            pass
        time.sleep(0.05)
    shutil.copy(out / "study.sqlite", tmp_path / "copy.sqlite")
    os.replace(tmp_path / "copy.sqlite", out / "study.sqlite")
    th.join(timeout=60)
    assert not th.is_alive()
    assert isinstance(box.get("err"), StudyError), box
    assert "deleted or replaced" in str(box["err"]) and str(out / "study.sqlite") in str(box["err"])


# --- signals to the process group -------------------------------------------------------------
def _ok_points(out: Path) -> int:
    try:
        with open_store(out) as st:
            return st.counts().get("ok", 0)
    except StudyError:
        return 0


def _interrupt_at(study: Path, out: Path, delay: float | None) -> tuple[int, float, str,
                                                                       list[int]]:
    """Run ``ftoc study run`` in its own session, SIGINT the whole group ``delay`` s after
    ftoc's handlers are in place (``None``: once a point is committed): (exit status,
    seconds from the signal to the exit, stderr, processes left 2 s later)."""
    p = subprocess.Popen([str(BIN / "ftoc"), "study", "run", str(study), "--out", str(out),
                          "--workers", "2", "--quiet"], env=_env(), start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wait_for_handlers(p)  # before that, Python's own SIGINT (an import's KeyboardInterrupt)
    if delay is None:
        t_end = time.monotonic() + 120
        while _ok_points(out) < 1 and time.monotonic() < t_end and p.poll() is None:
            time.sleep(0.02)
    else:
        time.sleep(delay)
    when = "once a point is committed" if delay is None else f"at {delay:.2f} s"
    dt, err, left = interrupt_group(p, f"ftoc study run (SIGINT {when})")
    return p.returncode, dt, err, left


def _process_group_trials(tmp_path: Path, one_worker, moments: list[float | None]
                          ) -> list[float]:
    from ftoc.studies.execute import run_study

    d = _study(samples=4, duration=0.5)
    f = tmp_path / "s.toml"
    f.write_text(_toml(d))
    spec = study_from_dict(d)
    ref = tmp_path / "ref"
    run_study(spec, ref, client=one_worker)
    oracle = _metrics(ref)
    times = []
    for k, delay in enumerate(moments):
        out = tmp_path / f"out{k}"
        code, dt, err, left = _interrupt_at(f, out, delay)
        assert code in (130, 0), (delay, code, err)
        assert left == [], (delay, left)
        if code == 130:  # ftoc's line
            assert any(ln.startswith("ftoc: ") and "interrupted by SIGINT" in ln
                       for ln in err.splitlines()), err
            times.append(dt)
        if delay is None:  # while points run, the workers ignore SIGINT: no traceback of
            assert "Traceback" not in err and "KeyboardInterrupt" not in err, err  # theirs
        if (out / "study.sqlite").exists():
            before = _metrics(out)
            assert all(oracle[i] == m for i, m in before.items())  # nothing committed wrong
            run_study(spec, out, resume=True, client=one_worker)
            with open_store(out) as st:
                assert all(r["attempts"] == 1 for r in st.rows())  # nothing committed ran again
            assert _metrics(out) == oracle  # the same as an uninterrupted run
    return times


def test_sigint_to_the_process_group_while_points_run(tmp_path, one_worker):
    times = _process_group_trials(tmp_path, one_worker, [None])
    assert len(times) == 1 and times[0] < 10


def test_a_signal_during_the_normal_close_cuts_it_short(tmp_path, monkeypatch):
    """A finished study closes its cluster (about 2 s); a SIGINT then takes the fast
    shutdown at once (workers killed, the close given up), the points all committed."""
    import ftoc.studies.shutdown as sd
    from ftoc.studies.execute import run_study
    from ftoc.studies.signals import StudyInterrupted

    real, calls = sd._shutdown, []

    def closing(client, cluster, pids, fast, close=True):
        calls.append((fast, time.monotonic()))
        if not fast and len(calls) == 1:  # the normal close, in its thread: Ctrl-C now
            os.kill(os.getpid(), signal.SIGINT)
        return real(client, cluster, pids, fast, close)

    monkeypatch.setattr(sd, "_shutdown", closing)
    before = sd.children()
    spec = study_from_dict(_study(samples=1))
    with pytest.raises(StudyInterrupted, match="SIGINT"):
        run_study(spec, tmp_path / "out", workers=1)
    t_end = time.monotonic()
    assert [fast for fast, _ in calls] == [False, True]  # cut short for the fast one
    assert calls[1][1] - calls[0][1] < 0.5  # the signal seen at once
    assert t_end - calls[0][1] < 5.0  # (kills, then 1 s for each close at most)
    assert sd.children() - before == set()  # no worker left
    with open_store(tmp_path / "out") as st:
        assert st.counts() == {"ok": 2}  # nothing committed lost


def _spawned_children(pid: int) -> list[int]:
    """The worker processes (multiprocessing's spawn) whose parent is ``pid``."""
    return procs_where(lambda d, fields: int(fields[1]) == pid
                       and b"spawn_main" in (d / "cmdline").read_bytes())


def _sig_masks(pid: int) -> dict[str, int]:
    return {ln.split(":")[0]: int(ln.split()[1], 16)
            for ln in Path(f"/proc/{pid}/status").read_text().splitlines()
            if ln.startswith(("SigBlk:", "SigIgn:"))}


def test_sigint_as_the_first_worker_starts_prints_no_traceback(tmp_path):
    """A Ctrl-C to the process group the moment the first worker process exists (its
    interpreter starting, before the hook that ignores SIGINT): the worker has SIGINT
    blocked from its first instruction, so no KeyboardInterrupt traceback of its own."""
    f = tmp_path / "s.toml"
    f.write_text(_toml(_study(samples=2)))
    bit = 1 << (signal.SIGINT - 1)
    for k in range(2):  # at once, and 0.3 s later (amid the worker's imports)
        p = subprocess.Popen([str(BIN / "ftoc"), "study", "run", str(f), "--out",
                              str(tmp_path / f"out{k}"), "--workers", "2", "--quiet"],
                             env=_env(), start_new_session=True, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
        t_end = time.monotonic() + 120
        workers: list[int] = []
        while not workers and time.monotonic() < t_end and p.poll() is None:
            workers = _spawned_children(p.pid)
        assert workers, p.communicate()[1].decode()[-2000:]
        try:
            masks = _sig_masks(workers[0])
        except OSError:  # (gone already: nothing to check in it)
            masks = {"SigBlk": bit}
        assert (masks["SigBlk"] | masks["SigIgn"]) & bit, masks  # it cannot take SIGINT
        time.sleep(0.3 * k)
        dt, err, left = interrupt_group(p, "ftoc study run (SIGINT as a worker starts)")
        assert p.returncode == 130, err
        assert left == []
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
        assert dt < 10


@pytest.mark.slow
def test_sigint_to_the_process_group_at_30_moments(tmp_path, one_worker):
    rng = random.Random(23)
    times = _process_group_trials(tmp_path, one_worker, [rng.uniform(0.0, 10.0)
                                                         for _ in range(30)])
    print(f"exit after SIGINT: {len(times)} interrupted, max {max(times):.2f} s, median "
          f"{sorted(times)[len(times) // 2]:.2f} s; all: {sorted(round(t, 2) for t in times)}")
    assert all(t < 10 for t in times)


# --- workers and schedulers that go away ------------------------------------------------------
def _in_thread(fn) -> tuple[threading.Thread, dict]:
    box: dict = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as err:  # noqa: BLE001 - examined by the test
            box["err"] = err

    th = threading.Thread(target=run)
    th.start()
    return th, box


def test_worker_killed_at_start_up_then_scheduler_lost(external_cluster, tmp_path):
    from ftoc.studies.execute import run_study

    addr, procs = external_cluster
    spec = study_from_dict(_study(samples=4))
    db = tmp_path / "a" / "study.sqlite"
    th, box = _in_thread(lambda: run_study(spec, tmp_path / "a", scheduler=addr))
    t_end = time.monotonic() + 60
    while not db.exists() and time.monotonic() < t_end:
        time.sleep(0.005)
    time.sleep(0.2)  # the warm-up is being registered and run (issue: 0.2-0.6 s)
    procs[1].kill()  # worker "wa"
    th.join(timeout=180)
    assert not th.is_alive() and "err" not in box, box
    assert box["value"].counts == {"ok": 8}
    # the scheduler goes away while points run: a named error, committed points kept
    spec2 = study_from_dict(_study(samples=12, duration=1.0))
    th, box = _in_thread(lambda: run_study(spec2, tmp_path / "b", scheduler=addr,
                                           max_in_flight=1))
    t_end = time.monotonic() + 120
    while time.monotonic() < t_end:
        try:
            with open_store(tmp_path / "b") as st:
                if st.counts().get("ok", 0) >= 1:
                    break
        except StudyError:
            pass
        time.sleep(0.05)
    procs[0].kill()  # the scheduler
    t0 = time.monotonic()
    th.join(timeout=120)
    assert not th.is_alive()
    err = box.get("err")
    assert isinstance(err, StudyError) and "lost the Dask scheduler" in str(err), box
    assert addr in str(err) and "--resume" in str(err)
    print(f"lost scheduler reported {time.monotonic() - t0:.1f} s after the kill")
    with open_store(tmp_path / "b") as st:
        c = st.counts()
    assert c.get("ok", 0) >= 1 and c.get("ok", 0) + c.get("pending", 0) == 24


# --- output hygiene ---------------------------------------------------------------------------
def test_long_values_and_control_characters_in_error_lines(tmp_path, capsys):
    from ftoc.scenario import load_scenario

    doc = load_scenario("paper_reproduction").to_dict()
    doc["sim"]["dt"] = [0.5] * 200_000
    f = tmp_path / "big.json"
    f.write_text(json.dumps(doc))
    code, err = _cli("simulate", str(f), "--out", str(tmp_path / "o"), capsys=capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1
    assert len(err) < 2100 and "200000 values" in err, err[:300]
    d = _study()
    d["grid"] = {"controller.type": ["bc"], "\x1b]0;pwned\x07\x1b[2J": [1, 2]}
    f = tmp_path / "s.toml"
    f.write_text(_toml(d))
    code, err = _cli("study", "run", str(f), "--out", str(tmp_path / "s"), capsys=capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert "\x1b" not in err and "\x07" not in err and "\\x1b]0;pwned\\x07" in err, err


# --- fuzz: study and tuning files ---------------------------------------------------------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_STUDY_KEYS = ["base", "name", "metrics", "signals", "window", "samples", "seed", "budget",
               "metric", "popsize", "sigma0", "controller.type", "plant.robot.payload",
               "sim.duration", "sim.dt", "plant.force.values[0][2]", "dist", "low", "high",
               "mean", "std", "trials", "batch", "sampler", "screen", "startup",
               "controller.K20", "scale", "effort", "peak_u", "", "x\x1b[2J"]
_scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(),
                     st.sampled_from([0, 1, -1, 1e12, 1e-12, 0.5, "uniform", "seed", "bc",
                                      "tpe", "random", "log", "paper_reproduction", "nan"]),
                     st.text(max_size=8))
_values = st.recursive(_scalars, lambda kids: st.one_of(
    st.lists(kids, max_size=4),
    st.dictionaries(st.sampled_from(_STUDY_KEYS), kids, max_size=4)), max_leaves=12)
_edits = st.lists(st.tuples(st.sampled_from(["study", "set", "grid", "random", "worst_case",
                                              "tune", "parameters", "objective",
                                              "constraints", "gird"]),
                            st.sampled_from(_STUDY_KEYS), _values), min_size=1, max_size=4)


def _tuning_doc() -> dict:
    return {"tune": {"base": "paper_reproduction", "trials": 4},
            "set": {"sim.duration": 0.2},
            "random": {"samples": 2, "seed": 1,
                       "plant.robot.payload": {"dist": "uniform", "low": 0.0, "high": 1.5}},
            "parameters": {"controller.K20": {"low": 5.0, "high": 200.0, "scale": "log"}}}


def _apply(doc: dict, edits) -> dict:
    for table, key, value in edits:
        if not isinstance(doc.get(table), dict):
            doc[table] = {}
        doc[table][key] = value
    return doc


def _fuzz_study_and_tuning(edits) -> None:
    from ftoc.tuning.spec import parse_tuning

    try:
        study_from_dict(_apply(_study(samples=2), edits), max_points=50)
    except ValueError:  # StudyError (a ValueError) naming the key: fine
        pass
    try:
        parse_tuning(_apply(_tuning_doc(), edits), max_points=50)
    except ValueError:
        pass


@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
@given(_edits)
def test_fuzz_study_and_tuning_files_no_traceback(edits):
    _fuzz_study_and_tuning(edits)


@pytest.mark.slow
@settings(max_examples=500, deadline=None, suppress_health_check=list(HealthCheck))
@given(_edits)
def test_fuzz_study_and_tuning_files_no_traceback_many(edits):
    _fuzz_study_and_tuning(edits)


@pytest.mark.parametrize("content", [b"", b"garbage " * 512, b"SQLite format 3\x00" + bytes(400)])
def test_damaged_optuna_db_is_named(content, tmp_path):
    from ftoc.tuning.search import Tuner
    from ftoc.tuning.spec import TuneError, parse_tuning

    spec = parse_tuning(_tuning_doc())
    (tmp_path / "optuna.db").write_bytes(content)
    with pytest.raises(TuneError, match=f"{tmp_path / 'optuna.db'}: ") as err:
        Tuner(spec, tmp_path, None, None, None).open_study(resume=True)
    assert "remove it, or tune into a new --out" in str(err.value)
    assert len(str(err.value).splitlines()) == 1


def test_dangling_link_as_out_refused_before_the_cluster(tmp_path, capsys):
    link = tmp_path / "out"
    link.symlink_to(tmp_path / "nowhere")
    f = tmp_path / "s.toml"
    f.write_text(_toml(_study(samples=1)))
    t0 = time.monotonic()
    code, err = _cli("study", "run", str(f), "--out", str(link), "--workers", "1",
                     capsys=capsys)
    assert code == 1 and "symbolic link to" in err and "does not exist" in err, err
    assert time.monotonic() - t0 < 30 and not (tmp_path / "nowhere").exists()


def test_garbage_scheduler_answer_is_one_line(tmp_path):
    import socket

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    conns = []

    def serve():  # answers every connection with bytes that are not Dask's protocol
        while True:
            try:
                c, _ = srv.accept()
            except OSError:
                return
            c.sendall(b"\xff" * 64 + bytes(range(256)) * 4)
            conns.append(c)

    threading.Thread(target=serve, daemon=True).start()
    f = tmp_path / "s.toml"
    f.write_text(_toml(_study(samples=1)))
    t0 = time.monotonic()
    try:
        r = subprocess.run([str(BIN / "ftoc"), "study", "run", str(f), "--out",
                            str(tmp_path / "o"), "--scheduler",
                            f"tcp://127.0.0.1:{srv.getsockname()[1]}"],
                           env=_env(), capture_output=True, text=True, timeout=60)
    finally:
        srv.close()
        for c in conns:
            c.close()
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "no Dask scheduler answered" in r.stderr and "Exception ignored" not in r.stderr
    assert time.monotonic() - t0 < 30


# --- a cluster that never answers -------------------------------------------------------------
#: the deadline of a call on the cluster in these tests' ``ftoc`` processes (docs/studies.md,
#: FTOC_CLUSTER_TIMEOUT; 60 s by default)
SHORT_TIMEOUT = 8.0


def test_silent_listener_as_scheduler_is_a_named_error_within_the_deadline(tmp_path):
    """A TCP listener that accepts and never says a word: one named line, within the
    connect deadline (``min(6 s, FTOC_CLUSTER_TIMEOUT)``) of the connection."""
    import socket

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    accepted: list[float] = []
    conns = []

    def serve():  # accepts every connection and keeps it open, silent
        while True:
            try:
                c, _ = srv.accept()
            except OSError:
                return
            accepted.append(time.monotonic())
            conns.append(c)

    threading.Thread(target=serve, daemon=True).start()
    f = tmp_path / "s.toml"
    f.write_text(_toml(_study(samples=1)))
    try:
        r = subprocess.run([str(BIN / "ftoc"), "study", "run", str(f), "--out",
                            str(tmp_path / "o"), "--scheduler",
                            f"tcp://127.0.0.1:{srv.getsockname()[1]}"],
                           env={**_env(), "FTOC_CLUSTER_TIMEOUT": "2"}, capture_output=True,
                           text=True, timeout=60)
        t_exit = time.monotonic()
    finally:
        srv.close()
        for c in conns:
            c.close()
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "no Dask scheduler answered within 2 s" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr
    assert accepted and t_exit - accepted[0] < 2 + 3, t_exit - accepted[0]
    assert not (tmp_path / "o" / "study.sqlite").exists()


@pytest.mark.slow  # (40 s: an external cluster, a CLI run, the deadline)
def test_frozen_scheduler_while_points_run_is_a_named_error(external_cluster, tmp_path):
    """A real scheduler stopped (SIGSTOP: its connections stay open, it answers nothing)
    while points run: ``ftoc study run`` ends with one named line within the deadline
    (FTOC_CLUSTER_TIMEOUT, the runner asking every PING s), the committed points kept."""
    from ftoc.studies.cluster import PING

    addr, procs = external_cluster
    f = tmp_path / "s.toml"
    f.write_text(_toml(_study(samples=12, duration=1.0)))
    out = tmp_path / "o"
    p = subprocess.Popen([str(BIN / "ftoc"), "study", "run", str(f), "--out", str(out),
                          "--scheduler", addr, "--quiet"],
                         env={**_env(), "FTOC_CLUSTER_TIMEOUT": str(SHORT_TIMEOUT)},
                         start_new_session=True, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)
    try:
        t_end = time.monotonic() + 120
        while _ok_points(out) < 1 and time.monotonic() < t_end and p.poll() is None:
            time.sleep(0.05)
        assert p.poll() is None, p.stderr.read().decode()
        os.kill(procs[0].pid, signal.SIGSTOP)  # the scheduler
        t0 = time.monotonic()
        try:
            p.wait(timeout=SHORT_TIMEOUT + PING + 30)
        except subprocess.TimeoutExpired:
            pytest.fail("ftoc study run hung on a frozen scheduler")
        dt = time.monotonic() - t0
        err = p.stderr.read().decode()
    finally:
        os.kill(procs[0].pid, signal.SIGCONT)
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        p.stderr.close()
    print(f"frozen scheduler reported {dt:.1f} s after SIGSTOP (deadline {SHORT_TIMEOUT:g} s "
          f"+ a question every {PING:g} s)")
    # (the others: the dashboard's link and the progress, plain lines under --quiet)
    lines = [ln for ln in err.splitlines() if ln.startswith("ftoc: ")]
    assert p.returncode == 1 and len(lines) == 1 and "Traceback" not in err, err
    assert "lost the Dask scheduler" in err and addr in err and "--resume" in err, err
    assert f"no answer within {SHORT_TIMEOUT:g} s" in err, err
    assert dt < SHORT_TIMEOUT + PING + 5, dt
    with open_store(out) as st:
        c = st.counts()
    assert c.get("ok", 0) >= 1 and c.get("ok", 0) + c.get("pending", 0) == 24, c
