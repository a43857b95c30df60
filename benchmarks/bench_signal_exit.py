"""Where the time goes between a Ctrl-C and the exit of ``ftoc study run``.

Each trial starts ``ftoc study run`` (2 local workers) in its own session, waits until a
point is committed, sends SIGINT to the whole process group (as a terminal's Ctrl-C does)
and measures, from the signal:

- the wall time to the exit, and the CPU time (user + sys) of the ftoc process, from
  ``os.wait4`` (its workers' CPU is theirs);
- per phase of the shutdown, the wall time and the process's CPU time: the phases are timed
  inside the ftoc process by wrapping its functions (the signal handler, the store's close,
  the worker kills, the client's and the cluster's close, the final kill-and-reap, the
  multiprocessing exit clean-up), each edge written to stderr as it happens;

and prints the median and the maximum of each over the trials, with the load average
before and after.  ``--compare`` alternates the trials between the shutdown as it is (after
a signal the command line ends the process, so the client and the cluster are not closed:
:func:`ftoc.studies.shutdown.ending_process`) and the shutdown that closes them (each close
bounded at 1 s), and prints both.  The machine's load changes the figures: run it alone,
and report the load.

    python benchmarks/bench_signal_exit.py [--trials 5] [--workers 2] [--compare] [--at S]
                                           [--samples N] [--duration S] [--after N]
                                           [--worst-case BUDGET]

With ``--after N`` the moment ``--at`` is counted from the N-th committed point: with
``--after`` = ``--samples``, the signal comes as the finished study closes its cluster, or
after (an exit status 0 is a study that ended before the signal).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STUDY = """
[study]
base = "paper_reproduction"
metrics = ["rms", "max_error_over_bound"]
[set]
"sim.duration" = {duration}
"plant.force.times" = [{force}]
"sim.log_every" = 100
[random]
samples = {samples}
seed = 1
"plant.noise.seed" = {{dist = "seed"}}
"""
#: the worst-case search added by ``--worst-case BUDGET``
WORST_CASE = """
[worst_case]
budget = {budget}
metric = "max_error_over_bound"
"plant.robot.payload" = [0.0, 1.5]
"""

TAG = "bench-signal-exit "


# --- the ftoc process, its phases timed ----------------------------------------------------
def child(argv: list[str]) -> None:
    """Run ``ftoc`` with ``argv``, timing the phases after the signal (to stderr, as one JSON
    line starting with :data:`TAG`, before the process ends)."""
    import multiprocessing.resource_tracker as rt
    import multiprocessing.util as mu

    import ftoc.cli.study as cli_study
    import ftoc.studies.runner as runner
    import ftoc.studies.shutdown as sd
    import ftoc.studies.signals as sig
    import ftoc.studies.store as store

    seen = set()

    def mark(name: str, edge: str) -> None:  # one line at once: the exit may come any time
        os.write(2, (TAG + json.dumps([name, edge, time.monotonic(), time.process_time()])
                     + "\n").encode())

    def timed(owner, attr: str, name: str | None = None, label=None) -> None:
        fn = getattr(owner, attr)

        def wrapper(*a, **k):
            nm = label(*a, **k) if label is not None else (name or attr)
            mark(nm, "start")
            try:
                return fn(*a, **k)
            finally:
                mark(nm, "end")

        setattr(owner, attr, wrapper)

    handle = sig.Signals._handle

    def on_signal(self, signum, frame):
        if not seen:
            seen.add(signum)
            mark("signal", "start")
        return handle(self, signum, frame)

    sig.Signals._handle = on_signal
    timed(store.StudyStore, "close", "store close")
    timed(runner, "shutdown", "shutdown (all)")
    timed(sd, "children", "read /proc")
    timed(sd, "_kill_children", "kill + reap")
    timed(sd, "bounded", label=lambda fn, timeout, what: what)
    timed(mu, "_exit_function", "multiprocessing exit")
    timed(rt._resource_tracker, "_stop", "resource tracker stop")
    if os.environ.get("BENCH_CLOSE") == "1":  # the shutdown that closes (--compare)
        sd.ending_process = lambda on=True: None
    exit_now = cli_study._exit_now

    def report_then_exit(code: int) -> None:
        mark("exit", "start")
        exit_now(code)

    cli_study._exit_now = report_then_exit
    from ftoc.cli import main

    sys.argv = ["ftoc", *argv]  # as the console script runs it (its fast exit included)
    sys.exit(main())


# --- the driver ------------------------------------------------------------------------------
def _ok_points(out: Path) -> int:
    """The points committed ``ok`` in ``out``'s store (0 while there is none)."""
    import sqlite3
    from contextlib import closing

    db = out / "study.sqlite"
    if not db.exists():
        return 0
    try:
        with closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as c:
            return c.execute("SELECT COUNT(*) FROM points WHERE status = 'ok'").fetchone()[0]
    except sqlite3.Error:
        return 0


def _handlers_in_place(pid: int) -> bool:
    bit = 1 << (signal.SIGTERM - 1)
    try:
        with open(f"/proc/{pid}/status") as fh:
            return any(ln.startswith("SigCgt:") and int(ln.split()[1], 16) & bit for ln in fh)
    except OSError:
        return False


def trial(tmp: Path, k: int, workers: int, close: bool = False,
          at: float | None = None, samples: int = 80, duration: float = 1.0,
          after: int | None = None, worst_case: int = 0) -> dict:
    f = tmp / "s.toml"
    f.write_text(STUDY.format(samples=samples, duration=duration, force=duration / 2)
                 + (WORST_CASE.format(budget=worst_case) if worst_case else ""))
    out = tmp / f"out{k}"
    p = subprocess.Popen([sys.executable, __file__, "--child", "study", "run", str(f),
                          "--out", str(out), "--workers", str(workers), "--quiet"],
                         start_new_session=True, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE,
                         env={**os.environ, "BENCH_CLOSE": str(int(close))})
    t_end = time.monotonic() + 180
    while not _handlers_in_place(p.pid) and time.monotonic() < t_end:
        time.sleep(0.005)
    while (at is None or after is not None) and _ok_points(out) < (after or 1) and \
            time.monotonic() < t_end and p.poll() is None:
        time.sleep(0.005)
    if at is not None:  # a moment of the start-up (or later), after ftoc's handlers
        time.sleep(at)  # (or after that many points are committed)
    t0 = time.monotonic()
    os.killpg(p.pid, signal.SIGINT)
    _, status, ru = os.wait4(p.pid, 0)
    dt = time.monotonic() - t0
    err = p.stderr.read().decode()
    p.stderr.close()
    events = [json.loads(ln[len(TAG):]) for ln in err.splitlines() if ln.startswith(TAG)]
    phases: dict[str, list[float]] = {}
    if events:
        sig0 = next((e for e in events if e[0] == "signal"), None)
        c0 = sig0[3] if sig0 else 0.0
        opened: dict[str, tuple[float, float]] = {}
        for name, edge, t, c in events:
            if name == "signal":
                phases["signal to handler"] = [t - t0, 0.0]
            elif edge == "start":
                opened[name] = (t, c)
            elif name in opened:
                ts, cs = opened.pop(name)
                w, cpu = phases.get(name, [0.0, 0.0])
                phases[name] = [w + t - ts, cpu + c - cs]
        ex = next((e for e in events if e[0] == "exit"), None)
        if ex is not None and sig0 is not None:
            phases["handler to os._exit"] = [ex[2] - sig0[2], ex[3] - c0]
            phases["_exit_now to reaped"] = [t0 + dt - ex[2], float("nan")]
    return {"wall": dt, "cpu": ru.ru_utime + ru.ru_stime, "phases": phases,
            "code": os.waitstatus_to_exitcode(status), "stderr": "" if events else err[-600:]}


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2:])
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--at", type=float, default=None, metavar="SECONDS",
                    help="signal this long after ftoc's handlers are in place (default: once "
                    "a point is committed)")
    ap.add_argument("--samples", type=int, default=80,
                    help="random points of the study (a few: a signal while it ends)")
    ap.add_argument("--duration", type=float, default=1.0, help="each point's seconds")
    ap.add_argument("--worst-case", type=int, default=0, metavar="BUDGET",
                    help="add a worst-case search of BUDGET points on the payload (with "
                    "--after = --samples: a signal as the search starts, 'import cma')")
    ap.add_argument("--after", type=int, default=None, metavar="N",
                    help="count --at from the moment N points are committed (N = --samples: "
                    "the study's end, its cluster's close)")
    ap.add_argument("--compare", action="store_true",
                    help="alternate with the shutdown that closes the client and cluster")
    a = ap.parse_args()
    load0 = os.getloadavg()
    rows: dict[str, list[dict]] = {"as it is": [], "closing": []}
    with tempfile.TemporaryDirectory() as d:
        for k in range(a.trials * (2 if a.compare else 1)):
            close = a.compare and k % 2 == 1
            r = trial(Path(d), k, a.workers, close, a.at, a.samples, a.duration, a.after,
                      a.worst_case)
            rows["closing" if close else "as it is"].append(r)
            print(f"trial {k} ({'closing' if close else 'as it is'}): exit {r['code']} "
                  f"{r['wall']:.2f} s after SIGINT (ftoc's CPU over its whole run "
                  f"{r['cpu']:.2f} s) " + ", ".join(f"{n} {w:.3f}/{c:.3f}" for n, (w, c)
                                                    in r["phases"].items())
                  + (f"\n  {r['stderr']}" if r["stderr"] else ""), flush=True)
    load1 = os.getloadavg()
    for label, rs in rows.items():
        if rs:
            summary(label, rs, a.workers)
    print(f"load average {load0[0]:.1f} before, {load1[0]:.1f} after")


def summary(label: str, rows: list[dict], workers: int) -> None:
    walls = sorted(r["wall"] for r in rows)
    print(f"\n{label}: exit after SIGINT to the group, {len(rows)} trials, {workers} workers: "
          f"median {walls[len(walls) // 2]:.2f} s, max {walls[-1]:.2f} s")
    names: list[str] = []
    for r in rows:
        names += [n for n in r["phases"] if n not in names]
    print("phase (wall s / ftoc's CPU s over the phase), median and max over the trials:")
    for n in names:
        ws = sorted(r["phases"][n][0] for r in rows if n in r["phases"])
        cs = sorted(r["phases"][n][1] for r in rows if n in r["phases"])
        print(f"  {n:28s} wall {ws[len(ws) // 2]:.3f} (max {ws[-1]:.3f})   CPU "
              f"{cs[len(cs) // 2]:.3f} (max {cs[-1]:.3f})")


if __name__ == "__main__":
    main()
