"""What ``stop_on = "violation"`` saves on a robustness-like study: CPU time per point.

    PYTHONPATH=src nice -n 10 python benchmarks/bench_stop_on.py [--study robustness]
        [--samples 2]

Takes the first ``--samples`` random points of every grid cell of the study (default the
shipped ``studies/robustness.toml``: 30 s runs, 3 controllers x 3 timings) and runs each in
this process, as a worker does (``ftoc.studies.execute.run_point``), once whole and once with
``sim.stop_on = "violation"``, the two alternated point by point.  Per cell it prints the
CPU time (user + sys of this process) of both, the points stopped, and checks that every
point's verdict (inside or not) is the same.  The compiled loops are warmed first.  Prints
the load average: the machine is shared, so CPU time, not wall time, is the figure.
"""

from __future__ import annotations

import argparse
import os
import time

from ftoc.studies import load_study
from ftoc.studies.execute import run_point
from ftoc.studies.points import cells, draw, point_doc, set_key
from ftoc.studies.report import study_limits, verdicts


def _tiny(doc: dict) -> dict:
    """A 10-step run of ``doc`` (warms its compiled loop)."""
    d = set_key(doc, "sim.duration", 10 * float(doc["sim"]["dt"]))
    return set_key(set_key(d, "sim.rms_window", [0.0, None]), "sim.log_every", 1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--study", default="robustness")
    ap.add_argument("--samples", type=int, default=2)
    a = ap.parse_args()
    spec = load_study(a.study)
    print(f"study {spec.name!r}: the first {a.samples} samples of each cell; load average at "
          f"start {os.getloadavg()}")
    print("| cell | points | stopped | CPU whole (s) | CPU stop_on (s) | saved | verdicts |")
    print("|---|---|---|---|---|---|---|")
    tot = [0.0, 0.0, 0, 0]
    metrics = list(spec.metrics)
    limits = study_limits(spec)
    for cell in cells(spec):
        doc_c = point_doc(spec, cell.params)
        run_point(_tiny(doc_c), metrics)  # warm the compiled loop of this cell's kinds
        run_point(_tiny(set_key(doc_c, "sim.stop_on", "violation")), metrics)
        cpu = [0.0, 0.0]
        stopped = 0
        same = True
        for j in range(a.samples):
            doc = point_doc(spec, draw(spec, j), base=doc_c)
            outs = []
            for k, d in enumerate((doc, set_key(doc, "sim.stop_on", "violation"))):
                c0 = time.process_time()
                out = run_point(d, metrics, (), spec.window)
                cpu[k] += time.process_time() - c0
                outs.append(out)
            whole, stop = outs
            stopped += bool(stop["truncated"])
            verdict = [verdicts(o, limits)[0] for o in outs]
            same &= verdict[0] == verdict[1]
        saved = 1 - cpu[1] / cpu[0] if cpu[0] > 0 else float("nan")
        print(f"| {cell.label} | {a.samples} | {stopped} | {cpu[0]:.2f} | {cpu[1]:.2f} | "
              f"{saved:.0%} | {'same' if same else 'DIFFER'} |", flush=True)
        tot[0] += cpu[0]
        tot[1] += cpu[1]
        tot[2] += a.samples
        tot[3] += stopped
    print(f"| all | {tot[2]} | {tot[3]} | {tot[0]:.2f} | {tot[1]:.2f} | "
          f"{1 - tot[1] / tot[0]:.0%} | |")
    print(f"load average at end {os.getloadavg()}")


if __name__ == "__main__":
    main()
