"""Where a study point's CPU time goes, per controller and timing, in one process.

The cells of ``studies/robustness.toml`` (Section IV, 30 s runs) with PPC added: BC, FBCST,
the proposed controller and PPC, each continuous or sampled at 0.1 ms and 0.2 ms, on the
study's first ``--samples`` draws.  Each point is run by ``ftoc.studies.outcome.run_point``
(what a worker runs), the cells alternated draw by draw, after one run of each to load its
loop.  Printed per cell, as a Markdown table: the loop's CPU time per point (thread CPU time
inside the calls of ``ftoc.engines.native.Driver``, through bench_study's wrapper) and per
step (300,001 steps), and the
rest of ``run_point`` (the scenario built from its dict, the validation, ``prepare``, the
result and its metrics) per point.  No cluster: the cluster's own costs are
``benchmarks/bench_study.py``'s.

    python benchmarks/bench_study_kinds.py [--samples 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_study import _wrap_loop  # noqa: E402

TIMINGS = [{"label": "continuous", "sim.timing": "continuous"},
           {"label": "sampled 0.1 ms", "sim.timing": "sampled", "sim.sample_period": 1e-4},
           {"label": "sampled 0.2 ms", "sim.timing": "sampled", "sim.sample_period": 2e-4}]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=2)
    a = p.parse_args()

    import ftoc.engines.native as nat
    from ftoc.studies import study_from_dict
    from ftoc.studies.outcome import run_point
    from ftoc.studies.points import base_doc, cells, generate_points, point_doc

    _wrap_loop()  # the compiled loop's thread CPU, counted in nat._bench_loop_cpu
    loop = nat._bench_loop_cpu
    spec = study_from_dict({
        "study": {"base": "paper_reproduction", "window": [15.0]},
        "grid": {"controller.type": ["bc", "fbcst", "proposed", "ppc"], "timing": TIMINGS},
        "random": {"samples": a.samples, "seed": 2022,
                   "plant.robot.payload": {"dist": "uniform", "low": 0.0, "high": 1.5},
                   "plant.force.values[0][2]": {"dist": "uniform", "low": 50.0, "high": 200.0},
                   "plant.fault.factor": {"dist": "uniform", "low": 0.5, "high": 1.0},
                   "plant.noise.seed": {"dist": "seed"}}})
    base = base_doc(spec)
    cell_doc = {c.index: point_doc(spec, c.params, base=base) for c in cells(spec)}
    label = {c.index: c.label for c in cells(spec)}
    docs = [(q, point_doc(spec, q.params, base=cell_doc[q.cell])) for q in generate_points(spec)]
    metrics = list(spec.metrics)
    for c in cells(spec):  # each loop loaded (or compiled) once, outside the figures
        run_point(next(d for q, d in docs if q.cell == c.index), metrics, (), spec.window)
    load0 = os.getloadavg()[0]
    by: dict[int, list] = {}
    for q, d in sorted(docs, key=lambda qd: (qd[0].sample, qd[0].cell)):
        loop[0] = 0.0
        t0 = time.thread_time()
        out = run_point(d, metrics, (), spec.window)
        cpu = time.thread_time() - t0
        r = by.setdefault(q.cell, [0, 0.0, 0.0, 0])
        r[0] += 1
        r[1] += loop[0]
        r[2] += cpu - loop[0]
        r[3] += out["status"] == "ok"
    print("| cell | points | loop CPU per point (ms) | per step (us) | rest of run_point (ms) "
          "| ok |")
    print("|---|---|---|---|---|---|")
    for cell, (n, lp, rest, ok) in sorted(by.items()):
        print(f"| {label[cell]} | {n} | {1e3 * lp / n:.0f} | {1e6 * lp / n / 300_001:.2f} | "
              f"{1e3 * rest / n:.1f} | {ok}/{n} |")
    tot_loop = sum(r[1] for r in by.values())
    tot_rest = sum(r[2] for r in by.values())
    print(f"all: loop {100 * tot_loop / (tot_loop + tot_rest):.1f} % of run_point's CPU; "
          f"load {load0:.1f}-{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
