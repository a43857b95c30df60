"""Study throughput: points per second on a local Dask cluster with 1 and 2 workers.

Each point is a 30 s Section IV run (scenarios/paper_reproduction.toml, proposed controller)
with its own noise seed.  For each worker count this prints the points per second (from the
first submission to the last commit: the cluster start and the workers' one-off load of the
compiled loop are excluded and printed apart), the speed-up over 1 worker, and the overhead
per point (scheduling, transfer and store):

    overhead = (elapsed x workers / points - mean loop time) / mean loop time

where the loop time is the simulation loop's own time as the run measures it.

    python benchmarks/bench_study.py [--points N] [--workers 1 2]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time


def bench(points: int, workers: int, duration: float) -> dict:
    from ftoc.studies import study_from_dict
    from ftoc.studies.execute import run_study

    spec = study_from_dict({
        "study": {"base": "paper_reproduction", "metrics": ["rms", "max_error_over_bound"]},
        "set": {"sim.duration": duration},
        "random": {"samples": points, "seed": 1, "plant.noise.seed": {"dist": "seed"}}})
    marks: dict[str, float] = {}

    def progress(info):
        now = time.perf_counter()
        if info.get("start"):
            marks["start"] = now
        else:
            marks["last"] = now

    out = tempfile.mkdtemp(prefix="bench_study_")
    try:
        t0 = time.perf_counter()
        s = run_study(spec, out, workers=workers, progress=progress)
        total = time.perf_counter() - t0
    finally:
        shutil.rmtree(out, ignore_errors=True)
    elapsed = marks["last"] - marks["start"]
    loop = s.loop_time / s.ran
    return {"workers": workers, "points": s.ran, "elapsed": elapsed, "rate": s.ran / elapsed,
            "loop": loop, "overhead": (elapsed * workers / s.ran - loop) / loop,
            "setup": total - elapsed, "counts": s.counts}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--points", type=int, default=16)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--duration", type=float, default=30.0, help="simulated s per point")
    a = p.parse_args()
    print(f"{os.cpu_count()} cores; {a.points} points of {a.duration:g} s (Section IV)")
    rows = [bench(a.points, w, a.duration) for w in a.workers]
    base = rows[0]["rate"]
    for r in rows:
        print(f"workers {r['workers']}: {r['rate']:.3f} points/s  (x{r['rate'] / base:.2f}); "
              f"loop {r['loop']:.3f} s/point; overhead {100 * r['overhead']:.1f} % of the loop "
              f"time; cluster start + load {r['setup']:.1f} s; {r['counts']}")


if __name__ == "__main__":
    main()
