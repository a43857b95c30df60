"""Where the time goes between a SIGINT/SIGTERM and the exit of ``ftoc simulate`` in its
start-up (imports, the cached loop's load, the loop's first chunks).

Each trial starts ``python -m ftoc.cli simulate`` on the Section IV scenario (60 s of
simulated time, so the run outlives the trial), waits until ftoc's handlers are in place
(``SigCgt`` in ``/proc/PID/status``, as the tests do), sleeps a delay, sends the signal and
measures the wall time to the exit.  Inside the child, a sampler thread records every 2 ms
the main thread's innermost frame (which phase it is in), and the moment ftoc's handler
runs is written down: a gap in the samples is a stretch in which the sampler could not get
the GIL (a long C call holding it, or no CPU at all); the report prints, per trial, the phase
at the signal, the time from the signal to the handler and from the handler to the exit,
and the longest gap of the samples around the signal.

    python benchmarks/bench_signal_start_up.py [--repeat 5] [--delays 0,0.05,...] [--no-sample]
    python benchmarks/bench_signal_start_up.py --timeline S     (one run's phases over time)
    python benchmarks/bench_signal_start_up.py --llvm-calls warm|cold   (how long LLVM's calls are)
    python benchmarks/bench_signal_start_up.py --in-long-call S   (a signal S s into one, cold)

The child's environment is the tests' (``FTOC_STATIC_KINDS=0``: the generic loop, warm in
numba's cache once the tests have run).  The delays default to the ones of
``tests/test_reliability_signals.py::test_signal_during_start_up_stops_within_half_a_second``.
Run it quiet and under load (e.g. two ``python -c "while 1: pass"``), and report the load.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_signal_exit import _handlers_in_place  # noqa: E402  (stdlib only)

ROOT = Path(__file__).resolve().parents[1]
DELAYS = (0.0, 0.05, 0.15, 0.3, 0.5, 0.8, 1.2, 1.8)


# --- the ftoc process, sampled --------------------------------------------------------------
def child(argv: list[str], trace: str, sample: bool) -> None:
    fd = os.open(trace, os.O_WRONLY | os.O_CREAT | os.O_APPEND)

    def mark(*rec) -> None:  # one write: the process may end any time
        os.write(fd, (json.dumps([time.monotonic(), *rec]) + "\n").encode())

    main_id = threading.get_ident()

    def where() -> str:
        f = sys._current_frames().get(main_id)
        top = id(f)  # the same frame object over consecutive samples: one call still running
        names = []
        while f is not None and len(names) < 60:
            fn = f.f_code.co_filename
            if fn == __file__:  # the handler's wrapper, the sampler
                f = f.f_back
                continue
            names.append(f"{Path(fn).parent.name}/{Path(fn).name}:{f.f_code.co_name}")
            f = f.f_back
        # innermost ftoc frame, and the innermost frame
        ftoc = next((n for n in names if "ftoc" in n and "cli/__init__" not in n), "")
        return f"{names[0] if names else '?'} | {ftoc} | {top:x}"

    main_clock = time.pthread_getcpuclockid(main_id)

    def sampler() -> None:
        while True:
            mark("s", where(), time.clock_gettime(main_clock))
            time.sleep(0.002)

    if sample:
        threading.Thread(target=sampler, daemon=True).start()
    import ftoc._critical as critical
    import ftoc.cli as cli

    note = critical.note_llvm_lock

    def noted(start: bool) -> None:  # each call into LLVM (ftoc._jit imports it from here)
        mark("l0" if start else "l1")
        note(start)

    critical.note_llvm_lock = noted

    on_signal = cli._on_signal

    def traced(signum, frame):
        mark("h", signum, where())
        return on_signal(signum, frame)

    cli._on_signal = traced
    sys.argv = ["ftoc", *argv]
    sys.exit(cli.main())


# --- the driver -----------------------------------------------------------------------------
def _reap(p: subprocess.Popen) -> tuple[int, resource.struct_rusage, float, str]:
    """Wait for the child ``p``: its wait status, resource usage, the time it ended
    (``time.monotonic``) and its stderr."""
    _, status, ru = os.wait4(p.pid, 0)
    t1 = time.monotonic()
    assert p.stderr is not None  # (started with stderr=PIPE)
    err = p.stderr.read()
    p.stderr.close()
    return status, ru, t1, err


def trial(tmp: Path, k: int, delay: float, sig: int, sample: bool, keep: bool = False) -> dict:
    text = (ROOT / "scenarios" / "paper_sim.toml").read_text()
    sc = tmp / "s.toml"
    sc.write_text(text.replace("duration = 30.0", "duration = 60.0"))
    trace = tmp / f"trace{k}"
    out = tmp / f"out{k}"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    for k_, v in (("FTOC_STATIC_KINDS", "0"), ("FTOC_PROCESSES", "1")):  # as the tests run
        env.setdefault(k_, v)
    p = subprocess.Popen([sys.executable, __file__, "--child", str(trace), str(int(sample)),
                          "simulate", str(sc), "--out", str(out)], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t_ready0 = time.monotonic()
    while not _handlers_in_place(p.pid) and p.poll() is None:
        time.sleep(0.002)
    t_ready = time.monotonic()
    time.sleep(delay)
    t0 = time.monotonic()
    p.send_signal(sig)
    status, ru, t1, err = _reap(p)
    recs = [json.loads(ln) for ln in trace.read_text().splitlines()] if trace.exists() else []
    samples = [(r[0], r[2], r[3]) for r in recs if r[1] == "s"]
    # the calls into LLVM (outermost), and the one the signal came in, if any
    calls, depth, c0 = [], 0, 0.0
    for r in recs:
        if r[1] == "l0":
            depth += 1
            if depth == 1:
                c0 = r[0]
        elif r[1] == "l1" and depth:
            depth -= 1
            if depth == 0:
                calls.append((c0, r[0]))
    # the call into LLVM the signal came in (what remained of it), the longest one, all
    in_llvm = next((b - t0 for a, b in calls if a <= t0 <= b), float("nan"))
    llvm_longest = max((b - a for a, b in calls), default=float("nan"))
    llvm_total = sum(b - a for a, b in calls)
    handler = next((r for r in recs if r[1] == "h"), None)
    before = [s for s in samples if s[0] <= t0]
    after = [s for s in samples if s[0] > t0]
    # the gap in the samples that holds the signal (the sampler had no GIL or no CPU)
    gap = (after[0][0] - before[-1][0]) if before and after else float("nan")
    # the main thread's CPU time over that gap: about the gap when it ran (holding the GIL),
    # about 0 when it had no CPU
    gap_cpu = (after[0][2] - before[-1][2]) if before and after else float("nan")
    # the longest gap over the whole run up to the exit
    longest, where_l = 0.0, ""
    longest_cpu = float("nan")
    for a, b in zip(samples, samples[1:], strict=False):
        if b[0] - a[0] > longest:
            longest, where_l, longest_cpu = b[0] - a[0], a[1], b[2] - a[2]
    return {"delay": delay, "sig": sig, "wall": t1 - t0, "ready": t_ready - t_ready0,
            "cpu": ru.ru_utime + ru.ru_stime, "code": os.waitstatus_to_exitcode(status),
            "err": err, "at": before[-1][1] if before else "(no sample yet)",
            "to_handler": handler[0] - t0 if handler else float("nan"),
            "handler_at": handler[3] if handler else "",
            "handler_to_exit": t1 - handler[0] if handler else float("nan"),
            "gap": gap, "gap_cpu": gap_cpu, "in_llvm": in_llvm, "llvm_longest": llvm_longest,
            "llvm_total": llvm_total, "llvm_calls": len(calls), "longest": longest,
            "longest_cpu": longest_cpu,
            "longest_at": where_l,
            "out_left": out.exists(), "samples": samples if keep else None, "t0": t0}


def llvm_calls(cold: bool) -> None:
    """One whole run (0.2 s of simulated time, sampled), on numba's cache or an empty one:
    the longest spans of llvmlite's lock, and the longest single calls into C that the
    sampler saw (the same ``binding/ffi.py:__call__`` frame over consecutive samples: a
    signal then waits for the call to return before the main thread's handler runs)."""
    with tempfile.TemporaryDirectory() as d:
        trace = Path(d) / "trace"
        text = (ROOT / "scenarios" / "paper_sim.toml").read_text()
        (Path(d) / "s.toml").write_text(text.replace("duration = 30.0", "duration = 0.2"))
        env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
        env.setdefault("FTOC_STATIC_KINDS", "0")
        env.setdefault("FTOC_PROCESSES", "1")
        if cold:
            env["NUMBA_CACHE_DIR"] = str(Path(d) / "cache")
        t0 = time.monotonic()
        subprocess.run([sys.executable, __file__, "--child", str(trace), "1", "simulate",
                        str(Path(d) / "s.toml"), "--out", str(Path(d) / "out")], env=env,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        wall = time.monotonic() - t0
        recs = [json.loads(ln) for ln in trace.read_text().splitlines()]
    spans, depth, a = [], 0, 0.0
    for r in recs:
        if r[1] == "l0":
            depth += 1
            a = r[0] if depth == 1 else a
        elif r[1] == "l1" and depth:
            depth -= 1
            if depth == 0:
                spans.append(r[0] - a)
    ffi, run_at, run_w, last = [], None, None, 0.0
    for r in recs:
        if r[1] != "s":
            continue
        if r[2].startswith("binding/ffi.py:__call__"):
            if run_w != r[2]:
                if run_at is not None:
                    ffi.append(last - run_at)
                run_at, run_w = r[0], r[2]
            last = r[0]
        elif run_at is not None:
            ffi.append(r[0] - run_at)
            run_at = run_w = None
    spans.sort()
    ffi.sort()
    print(f"{'cold' if cold else 'warm'} cache: run {wall:.1f} s; llvmlite's lock taken "
          f"{len(spans)} times, {sum(spans):.2f} s in all, longest spans "
          f"{', '.join(f'{x:.3f}' for x in spans[-5:])} s; the longest single calls into LLVM "
          f"seen by the sampler {', '.join(f'{x:.3f}' for x in ffi[-5:])} s")


def in_long_call(after: float, sig: int = signal.SIGINT) -> None:
    """On an empty numba cache: send the signal once one span of llvmlite's lock has lasted
    ``after`` s (the parent reads the child's trace as it is written), and time the exit."""
    with tempfile.TemporaryDirectory() as d:
        trace = Path(d) / "trace"
        text = (ROOT / "scenarios" / "paper_sim.toml").read_text()
        (Path(d) / "s.toml").write_text(text.replace("duration = 30.0", "duration = 0.2"))
        env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), NUMBA_CACHE_DIR=str(Path(d) / "c"))
        env.setdefault("FTOC_STATIC_KINDS", "0")
        env.setdefault("FTOC_PROCESSES", "1")
        out = Path(d) / "out"
        p = subprocess.Popen([sys.executable, __file__, "--child", str(trace), "0", "simulate",
                              str(Path(d) / "s.toml"), "--out", str(out)], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        depth, opened, pos, t0 = 0, None, 0, None
        while p.poll() is None and t0 is None:
            time.sleep(0.005)
            if trace.exists():
                with open(trace) as fh:
                    fh.seek(pos)
                    chunk = fh.read()
                lines = chunk.split("\n")
                pos += len(chunk) - len(lines[-1])
                for ln in lines[:-1]:
                    r = json.loads(ln)
                    if r[1] == "l0":
                        depth += 1
                        opened = r[0] if depth == 1 else opened
                    elif r[1] == "l1" and depth:
                        depth -= 1
                        opened = None if depth == 0 else opened
            if opened is not None and time.monotonic() - opened > after:
                t0 = time.monotonic()
                p.send_signal(sig)
        status, _, t1, err = _reap(p)
        if t0 is None:
            print("no span of llvmlite's lock lasted that long: the run ended")
            return
        print(f"signal {t0 - opened:.2f} s into a span of llvmlite's lock: exit "
              f"{os.waitstatus_to_exitcode(status)} {t1 - t0:.3f} s after the signal, stderr "
              f"{err!r}, output folder left: {out.exists()}")


def timeline(delay: float) -> None:
    with tempfile.TemporaryDirectory() as d:
        row = trial(Path(d), 0, delay, signal.SIGINT, True, keep=True)
        t_start = row["samples"][0][0] if row["samples"] else 0.0
        last = last_w = None
        prev_t = prev_c = None
        for t, w, c in row["samples"]:
            phase = w.split(" | ")[1] or w.split(" | ")[0]
            w = " | ".join(w.split(" | ")[:2])
            if prev_t is not None and t - prev_t > 0.015:
                print(f"{prev_t - t_start:7.3f} .. {t - t_start:7.3f}  GAP {t - prev_t:.3f} s "
                      f"(main thread's CPU {c - prev_c:.3f}) after {last_w!r}")
            if phase != last:
                print(f"{t - t_start:7.3f}  {w}")
                last = phase
            prev_t, prev_c, last_w = t, c, w
        print(f"signal at {row['t0'] - t_start:.3f}, exit {row['wall']:.3f} s later")


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[4:], sys.argv[2], sys.argv[3] == "1")
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--delays", default=",".join(map(str, DELAYS)))
    ap.add_argument("--no-sample", action="store_true", help="no sampler thread in the child")
    ap.add_argument("--timeline", type=float, default=None, metavar="S",
                    help="instead: one run signalled after S s; print its phases over time "
                    "(each change of the innermost ftoc frame, and every gap over 15 ms)")
    ap.add_argument("--llvm-calls", choices=("warm", "cold"), default=None,
                    help="instead: one short run, and the length of its calls into LLVM")
    ap.add_argument("--in-long-call", type=float, default=None, metavar="S",
                    help="instead: on an empty cache, signal once a call into LLVM has lasted "
                    "S s, and time the exit")
    a = ap.parse_args()
    if a.in_long_call is not None:
        in_long_call(a.in_long_call)
        return
    if a.llvm_calls is not None:
        llvm_calls(a.llvm_calls == "cold")
        return
    if a.timeline is not None:
        timeline(a.timeline)
        return
    delays = [float(x) for x in a.delays.split(",")]
    load0 = os.getloadavg()
    worst: dict[float, float] = {}
    with tempfile.TemporaryDirectory() as d:
        k = 0
        for r in range(a.repeat):
            walls = []
            for i, delay in enumerate(delays):
                sig = (signal.SIGINT, signal.SIGTERM)[i % 2]
                row = trial(Path(d), k, delay, sig, not a.no_sample)
                k += 1
                walls.append(row["wall"])
                worst[delay] = max(worst.get(delay, 0.0), row["wall"])
                ok = (row["code"] == 128 + sig and row["err"] ==
                      f"ftoc: interrupted by {signal.Signals(sig).name}\n"
                      and not row["out_left"])
                print(f"[{r}] delay {delay:4.2f} {signal.Signals(sig).name:7s} exit "
                      f"{row['code']} {'ok ' if ok else 'BAD'} {row['wall']:.3f} s "
                      f"(signal->handler {row['to_handler']:.3f}, handler->exit "
                      f"{row['handler_to_exit']:.3f}; sample gap at the signal "
                      f"{row['gap']:.3f} (main thread's CPU {row['gap_cpu']:.3f}); longest "
                      f"gap {row['longest']:.3f} (CPU {row['longest_cpu']:.3f}) after "
                      f"{row['longest_at']!r}; CPU {row['cpu']:.2f} s)\n"
                      f"      LLVM: {row['llvm_calls']} calls, {row['llvm_total']:.3f} s in all, "
                      f"longest {row['llvm_longest']:.3f} s; the signal came "
                      + (f"{row['in_llvm']:.3f} s before the end of one" if row['in_llvm'] ==
                         row['in_llvm'] else "outside them") + "\n"
                      f"      at the signal: {row['at']}\n      handler in: "
                      f"{row['handler_at']}" + ("" if ok else f"\n      stderr {row['err']!r}"),
                      flush=True)
            print(f"[{r}] stop after the signal: {', '.join(f'{w:.3f}' for w in walls)} s",
                  flush=True)
    load1 = os.getloadavg()
    print("worst per delay: " + ", ".join(f"{d:g}: {w:.3f}" for d, w in worst.items()))
    print(f"load average {load0[0]:.2f} before, {load1[0]:.2f} after")


if __name__ == "__main__":
    main()
