"""Study throughput: points per second and CPU time per point on a local Dask cluster.

Each point is a 30 s Section IV run (scenarios/paper_reproduction.toml, proposed controller)
with its own noise seed, or, with ``--study NAME``, the first ``--samples`` random points of
every cell of a shipped study (its worst-case search left out).  For each worker count this
prints:

- the points per second, from the first submission to the last commit (the cluster start
  and the workers' one-off load of the compiled loop are excluded and printed apart), and
  the speed-up over the first worker count;
- the CPU time (user + sys) per point, from the first submission to the end of the run (the
  one-off start and warm-up excluded): of this process (the client, the scheduler, the
  nannies, the store), of the workers, and of the loop alone (the thread CPU time inside
  the calls of ``ftoc.engines.native.Driver``, measured in the workers by a wrapper this
  benchmark installs there), so that what is not the loop is measured apart from the load: on a
  shared machine the wall clock is not;
- the wall-clock overhead per point (scheduling, transfer, store), as before:

      overhead = (elapsed x workers / points - mean loop time) / mean loop time

  where the loop time is the simulation loop's own wall time as the run measures it.

``--group 1 auto`` runs each case with each group size (points per Dask task: ``auto`` is
the runner's own choice, :func:`ftoc.studies.runner.group_size`), alternated; the line
gives the tasks the points ran in.  ``--compare`` runs each case twice, alternated, with the
local cluster's Dask settings (:data:`ftoc.studies.cluster.LOCAL_CLUSTER_CONFIG`) and with
distributed's defaults.
``--idle S`` measures instead the CPU time an idle cluster (no point running) takes in S
seconds, in this process and in the workers, with both settings alternated.

    python benchmarks/bench_study.py [--points N] [--workers 1 2] [--rounds R] [--compare]
    python benchmarks/bench_study.py --study robustness --samples 4 --workers 2 --compare
    python benchmarks/bench_study.py --study robustness --samples 16 --workers 2 --group 1 auto
    python benchmarks/bench_study.py --idle 30 --workers 2 --rounds 2
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time


def _wrap_loop() -> bool:
    """In a worker: count the thread CPU time spent in the compiled loop's chunks (each a
    call of the run's ``ftoc.engines.native.Driver``)."""
    import time as _t

    import ftoc.engines.native as nat

    if getattr(nat, "_bench_loop_cpu", None) is None:
        nat._bench_loop_cpu = [0.0]
        call = nat.Driver.__call__

        def timed(*a, **k):
            t0 = _t.thread_time()
            try:
                return call(*a, **k)
            finally:
                nat._bench_loop_cpu[0] += _t.thread_time() - t0

        nat.Driver.__call__ = timed
    return True


def _cpu() -> tuple[float, float]:
    """In a worker: (process CPU time, loop CPU time so far)."""
    import ftoc.engines.native as nat

    t = os.times()
    return t.user + t.system, nat._bench_loop_cpu[0]


def make_spec(study: str | None, points: int, samples: int, duration: float):
    from ftoc.studies import study_from_dict

    if study is None:
        return study_from_dict({
            "study": {"base": "paper_reproduction", "metrics": ["rms", "max_error_over_bound"]},
            "set": {"sim.duration": duration},
            "random": {"samples": points, "seed": 1, "plant.noise.seed": {"dist": "seed"}}})
    from ftoc.catalog import find_study, shipped_studies
    from ftoc.schema import read_toml
    from ftoc.studies.spec import StudyError

    doc, _, path = read_toml(study, StudyError, "study", find_study, shipped_studies)
    doc.pop("worst_case", None)
    doc["random"]["samples"] = samples
    return study_from_dict(doc, source=path)


def bench(spec, workers: int, dask_defaults: bool, group: int | None = None) -> dict:
    from ftoc.studies import cluster
    from ftoc.studies.execute import run_study, shutdown

    saved = dict(cluster.LOCAL_CLUSTER_CONFIG)
    if dask_defaults:
        cluster.LOCAL_CLUSTER_CONFIG.clear()
    try:
        t_open = time.perf_counter()
        client, lc = cluster.open_client(workers=workers)
    finally:
        cluster.LOCAL_CLUSTER_CONFIG.update(saved)
    marks: dict[str, float] = {}
    snap: dict = {}

    def progress(info):
        now = time.perf_counter()
        if info.get("start"):  # the workers warmed up: the CPU counts from here
            snap["workers"] = client.run(_cpu)
            snap["main"] = os.times()
            snap["load"] = os.getloadavg()[0]
            marks["start"] = time.perf_counter()
        else:
            marks["last"] = now

    out = tempfile.mkdtemp(prefix="bench_study_")
    try:
        client.run(_wrap_loop)
        t0 = time.perf_counter()
        kw = {} if group is None else {"group_size": group}  # (a version without groups)
        s = run_study(spec, out, progress=progress, client=client, **kw)
        total = time.perf_counter() - t0
        c1 = os.times()
        w1 = client.run(_cpu)
        load1 = os.getloadavg()[0]
    finally:
        shutdown(client, lc)
        shutil.rmtree(out, ignore_errors=True)
    elapsed = marks["last"] - marks["start"]
    w0, c0, load0 = snap["workers"], snap["main"], snap["load"]
    n = s.ran
    loop = s.loop_time / n
    main_cpu = (c1.user + c1.system) - (c0.user + c0.system)
    worker_cpu = sum(w1[a][0] - w0[a][0] for a in w1)
    loop_cpu = sum(w1[a][1] - w0[a][1] for a in w1)
    return {"workers": workers, "points": n, "elapsed": elapsed, "rate": n / elapsed,
            "loop": loop, "overhead": (elapsed * workers / n - loop) / loop,
            "setup": total - elapsed + (t0 - t_open), "counts": s.counts,
            "main_cpu": main_cpu / n, "worker_cpu": worker_cpu / n, "loop_cpu": loop_cpu / n,
            "load": (load0, load1), "dask": "defaults" if dask_defaults else "ftoc",
            "tasks": getattr(s, "tasks", n), "group": "auto" if group is None else group}


def idle(workers: int, seconds: float, dask_defaults: bool) -> dict:
    """CPU time of an idle local cluster over ``seconds`` (after a 3 s settling)."""
    from ftoc.studies import cluster
    from ftoc.studies.execute import shutdown

    saved = dict(cluster.LOCAL_CLUSTER_CONFIG)
    if dask_defaults:
        cluster.LOCAL_CLUSTER_CONFIG.clear()
    try:
        client, lc = cluster.open_client(workers=workers)
    finally:
        cluster.LOCAL_CLUSTER_CONFIG.update(saved)
    try:
        client.run(_wrap_loop)
        time.sleep(3.0)
        w0, c0, t0 = client.run(_cpu), os.times(), time.perf_counter()
        time.sleep(seconds)
        w1, c1, t1 = client.run(_cpu), os.times(), time.perf_counter()
    finally:
        shutdown(client, lc)
    return {"main": (c1.user + c1.system) - (c0.user + c0.system),
            "workers": [w1[a][0] - w0[a][0] for a in w1], "seconds": t1 - t0}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--points", type=int, default=16)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--duration", type=float, default=30.0, help="simulated s per point")
    p.add_argument("--study", help="a shipped study: its first --samples points per cell")
    p.add_argument("--samples", type=int, default=2, help="with --study: points per cell")
    p.add_argument("--rounds", type=int, default=1)
    p.add_argument("--compare", action="store_true",
                   help="also run with distributed's default settings, alternated")
    p.add_argument("--group", nargs="+", default=None, metavar="N|auto",
                   help="points per Dask task, each alternated (default: the runner's own)")
    p.add_argument("--idle", type=float, metavar="S",
                   help="only measure an idle cluster's CPU time over S seconds")
    a = p.parse_args()
    if a.idle:
        print(f"{os.cpu_count()} cores; an idle cluster of {a.workers[-1]} workers, {a.idle:g} s")
        for rnd in range(a.rounds):
            for v in ([False, True] if rnd % 2 == 0 else [True, False]):
                r = idle(a.workers[-1], a.idle, v)
                cores = (r["main"] + sum(r["workers"])) / r["seconds"]
                print(f"round {rnd + 1} dask {'defaults' if v else 'ftoc'}: CPU in "
                      f"{r['seconds']:.1f} s: main {r['main']:.2f} s, workers "
                      f"{', '.join(f'{w:.2f}' for w in r['workers'])} s: {100 * cores:.1f} % of "
                      f"a core; load {os.getloadavg()[0]:.1f}", flush=True)
        return
    spec = make_spec(a.study, a.points, a.samples, a.duration)
    what = (f"{a.study}: {a.samples} points per cell" if a.study else
            f"{a.points} points of {a.duration:g} s (Section IV)")
    print(f"{os.cpu_count()} cores; {what}")
    groups = [None if g == "auto" else int(g) for g in (a.group or ["auto"])]
    variants = [(d, g) for d in ([False, True] if a.compare else [False]) for g in groups]
    rows = []
    for rnd in range(a.rounds):
        for w in a.workers:
            for v, g in (variants if rnd % 2 == 0 else variants[::-1]):
                r = bench(spec, w, v, g)
                r["round"] = rnd + 1
                rows.append(r)
                print(f"round {r['round']} workers {r['workers']} dask {r['dask']} group "
                      f"{r['group']} ({r['points']} points in {r['tasks']} tasks): "
                      f"{r['rate']:.3f} points/s; CPU per point: main {1e3 * r['main_cpu']:.0f} "
                      f"ms, workers {1e3 * r['worker_cpu']:.0f} ms, of which the loop "
                      f"{1e3 * r['loop_cpu']:.0f} ms; not the loop "
                      f"{1e3 * (r['main_cpu'] + r['worker_cpu'] - r['loop_cpu']):.0f} ms "
                      f"({100 * (1 - r['loop_cpu'] / (r['main_cpu'] + r['worker_cpu'])):.1f} %); "
                      f"loop wall {r['loop']:.3f} s/point; overhead {100 * r['overhead']:.1f} % "
                      f"of the loop's wall time; cluster start + load {r['setup']:.1f} s; "
                      f"load {r['load'][0]:.1f}-{r['load'][1]:.1f}; {r['counts']}", flush=True)
    base = rows[0]["rate"]
    for r in rows:
        if r["dask"] == rows[0]["dask"] and r["round"] == 1:
            print(f"workers {r['workers']}: x{r['rate'] / base:.2f} points/s against "
                  f"{rows[0]['workers']}")


if __name__ == "__main__":
    main()
