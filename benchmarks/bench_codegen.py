"""The generated C controller: time per ftoc_step, stack, code size, float accuracy.

    python benchmarks/bench_codegen.py [--calls 1000000] [--cases proposed,panda,...]
                                       [--no-callgrind] [--no-float]

For each case the controller is generated (``ftoc.codegen``), compiled at -O2 with
-ffp-contract=off, and a C driver calls ``ftoc_step`` ``--calls`` times back to back on the
measurements of a sampled ftoc run (one second of them, looped; the controller is reset at
each wrap, outside the timing), timing each call with CLOCK_MONOTONIC:

* p50, p99 and max of the per-call time (the clock's own cost, measured, is printed beside:
  it is included), with the CPU time of the driver and the load average (the machine is
  shared: wall-clock figures move with the load);
* callgrind's instruction count per ftoc_step (repeatable whatever the load);
* the worst-case stack of ftoc_step: gcc's -fstack-usage frames summed along the deepest path
  of its call graph (-fcallgraph-info; no recursion, so the graph is a tree of finite depth);
* the code size of ftoc_controller.o (text + data, ``size``), at -O2 and -Os;
* with --precision float: the largest command error of the float code against the run
  (double kernels), absolute and relative to the run's peak |u|, over the same second;
  beside it, the design's own sensitivity: the double code's largest error when every
  measurement is perturbed by 6e-8 relative (float's epsilon).  Where the two are alike the
  float error is the closed loop's amplification of rounding, not the code's.

Targets: the proposed controller on the 3-DOF arm p99 <= 2 us, the Panda <= 10 us.
Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

DRIVER = r"""
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "ftoc_controller.h"

static ftoc_state s;
static long long ns(void) {
    struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}
static int cmp(const void *a, const void *b) {
    long long x = *(const long long *)a, y = *(const long long *)b;
    return (x > y) - (x < y);
}
int main(int argc, char **argv) {
    long calls = atol(argv[2]);
    FILE *f = fopen(argv[1], "rb");
    long rows, k, i;
    double *data, sink = 0.0;
    long long *lat = malloc(sizeof(long long) * (size_t)calls), clk[1001];
    ftoc_real q[FTOC_N], qd[FTOC_N], u[FTOC_N];
    if (!f || fread(&rows, sizeof rows, 1, f) != 1) return 1;
    data = malloc(sizeof(double) * (size_t)rows * (1 + 2 * FTOC_N));
    if (fread(data, sizeof(double), (size_t)rows * (1 + 2 * FTOC_N), f)
        != (size_t)rows * (1 + 2 * FTOC_N)) return 1;
    fclose(f);
    for (i = 0; i < 1001; ++i) clk[i] = ns();
    for (i = 0; i < 1000; ++i) clk[i] = clk[i + 1] - clk[i];
    qsort(clk, 1000, sizeof clk[0], cmp);
    for (k = 0; k < calls; ++k) {
        long r = k % rows;
        const double *row = data + r * (1 + 2 * FTOC_N);
        long long t0, t1;
        for (i = 0; i < FTOC_N; ++i) {
            q[i] = (ftoc_real)row[1 + i];
            qd[i] = (ftoc_real)row[1 + FTOC_N + i];
        }
        if (r == 0) ftoc_reset(&s, q);
        t0 = ns();
        ftoc_step(&s, (ftoc_real)row[0], q, qd, u);
        t1 = ns();
        lat[k] = t1 - t0;
        sink += (double)u[0];
    }
    qsort(lat, (size_t)calls, sizeof lat[0], cmp);
    printf("%lld %lld %lld %lld %g\n", lat[calls / 2], lat[(long)(0.99 * (double)calls)],
           lat[calls - 1], clk[500], sink);
    return 0;
}
"""

CASES = {
    "proposed": ("paper_sim", "proposed", 1e-3, {}),
    "proposed_0.1ms": ("paper_sim", "proposed", 1e-4, {}),
    "proposed_rk4_delay": ("paper_sim", "proposed", 1e-3,
                           {"controller.observer.discretisation": "rk4", "sim.delay": 1}),
    "bc": ("paper_sim", "bc", 1e-3, {}),
    "fbcst": ("paper_sim", "fbcst", 1e-3, {}),
    "ppc": ("paper_sim", "ppc", 1e-3, {}),
    "panda": ("panda", "proposed", 1e-4, {}),
    "panda_1ms": ("panda", "proposed", 1e-3, {}),
}


def scenario(name: str, law: str, ts: float, sets: dict):
    from ftoc.cli.simulate import _apply_overrides
    from ftoc.overrides import load_with_sets

    sets = {"sim.timing": "sampled", "sim.sample_period": ts, **sets} if sets else {}
    sc = load_with_sets(name, [f"{k}={v}" for k, v in sets.items()])
    ns = argparse.Namespace(controller=law, duration=1.0, timing="sampled", sample_period=ts)
    sc, _ = _apply_overrides(sc, ns)
    return sc.with_(sim=dataclasses.replace(sc.sim, log_every=int(round(ts / sc.sim.dt)),
                                            rms_window=(0.0, None)))


def stack_worst(ci_file: Path, root: str = "ftoc_step") -> tuple[int, str]:
    """The deepest stack of ``root``: its frame plus its callees' deepest, from gcc's
    -fcallgraph-info=su output (VCG text); and the path."""
    text = ci_file.read_text()
    frames, edges = {}, {}
    for m in re.finditer(r'node: \{ title: "([^"]+)" label: "([^"]*)"', text):
        title, label = m.group(1), m.group(2)
        su = re.search(r"(\d+) bytes", label)
        frames[title] = int(su.group(1)) if su else 0
    for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
        edges.setdefault(m.group(1), []).append(m.group(2))

    def deepest(f, seen=()):
        if f in seen:
            raise RuntimeError(f"recursion through {f}")
        best, path = 0, ""
        for g in edges.get(f, []):
            d, p = deepest(g, (*seen, f))
            if d > best:
                best, path = d, p
        return frames.get(f, 0) + best, f.split(":")[-1] + (" > " + path if path else "")

    key = next(k for k in frames if k.endswith(root) or k.split(":")[-1] == root)
    return deepest(key)


def run_case(name: str, calls: int, callgrind: bool, do_float: bool, tmp: Path) -> dict:
    from ftoc.codegen.build import STRICT, Controller, compiler, shared_library
    from ftoc.codegen.check import replay
    from ftoc.codegen.emit import generate
    from ftoc.run import simulate

    scen, law, ts, sets = CASES[name]
    sc = scenario(scen, law, ts, sets)
    res = simulate(sc)
    sig = res.signals
    rows = len(sig["t"])
    data = np.concatenate([sig["t"][:, None], sig["y"], sig["qd"]], axis=1)
    d = tmp / name
    d.mkdir()
    with open(d / "inputs.bin", "wb") as fh:
        np.array([rows], dtype=np.int64).tofile(fh)
        np.ascontiguousarray(data, dtype=np.float64).tofile(fh)
    gen = generate(sc)
    for k, v in gen.files.items():
        (d / k).write_text(v)
    (d / "driver.c").write_text(DRIVER)
    cc = compiler()
    base = [cc, *STRICT, "-ffp-contract=off"]
    subprocess.run([*base, "-O2", "-fstack-usage", "-fcallgraph-info=su", "-c",
                    "ftoc_controller.c"], cwd=d, check=True)
    size = {}
    for opt in ("-O2", "-Os"):
        subprocess.run([*base, opt, "-c", "-o", f"size{opt}.o", "ftoc_controller.c"], cwd=d,
                       check=True)
        out = subprocess.run(["size", f"size{opt}.o"], cwd=d, capture_output=True,
                             text=True, check=True).stdout.split("\n")[1].split()
        size[opt] = int(out[0]) + int(out[1])
    stack, path = stack_worst(d / "ftoc_controller.ci")
    subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", "-o", "driver", "driver.c",
                    "ftoc_controller.o", "-lm"], cwd=d, check=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = subprocess.run(["./driver", "inputs.bin", str(calls)], cwd=d, capture_output=True,
                         text=True, check=True).stdout.split()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    p50, p99, mx, clk = (int(x) for x in out[:4])
    row = {"case": name, "n": gen.n, "ts": ts, "rows": rows, "p50_us": p50 / 1e3,
           "p99_us": p99 / 1e3, "max_us": mx / 1e3, "clock_ns": clk,
           "cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
           "stack": stack, "stack_path": path, "size_O2": size["-O2"], "size_Os": size["-Os"],
           "state_bytes": None}
    if callgrind and subprocess.run(["which", "valgrind"], capture_output=True).returncode == 0:
        n_cg = 2000
        subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=cg.out",
                        "./driver", "inputs.bin", str(n_cg)], cwd=d, capture_output=True,
                       check=True)
        ann = subprocess.run(["callgrind_annotate", "--inclusive=yes", "cg.out"], cwd=d,
                             capture_output=True, text=True, check=True).stdout
        m = re.search(r"^\s*([\d,]+)\s.*\bftoc_step\b", ann, re.M)
        row["instructions"] = int(m.group(1).replace(",", "")) / n_cg if m else None
    lib = shared_library(d, d / "lib.so")
    ctrl = Controller(lib, gen)
    row["state_bytes"] = ctrl.lib.ftoc_state_size()
    rep = replay(ctrl, res)
    row["double_err"] = rep.max_error
    # the design's own sensitivity: the double code on measurements perturbed by 6e-8
    # relative (float's epsilon), for comparison with the float code's error
    rng = np.random.default_rng(0)
    ctrl.reset(sig["y"][0])
    sens = 0.0
    for k in range(rows):
        ctrl.step(float(sig["t"][k]), sig["y"][k] * (1 + 6e-8 * rng.standard_normal(gen.n)),
                  sig["qd"][k] if gen.needs_velocity else None)
        sens = max(sens, float(np.abs(ctrl.view("u_cmd") - sig["u_cmd"][k]).max()))
    row["sensitivity"] = sens
    if do_float:
        genf = generate(sc, precision="float")
        df = d / "float"
        df.mkdir()
        for k, v in genf.files.items():
            (df / k).write_text(v)
        cf = Controller(shared_library(df, df / "lib.so"), genf)
        cf.reset(sig["y"][0])
        err = 0.0
        for k in range(rows):
            cf.step(float(sig["t"][k]), sig["y"][k], sig["qd"][k] if genf.needs_velocity
                    else None)
            err = max(err, float(np.abs(cf.view("u_cmd") - sig["u_cmd"][k]).max()))
        peak = float(np.abs(sig["u_cmd"]).max())
        row["float_abs_err"] = err
        row["float_rel_peak"] = err / peak
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=1_000_000)
    ap.add_argument("--cases", default="proposed,panda,bc,fbcst,ppc,proposed_rk4_delay,"
                    "proposed_0.1ms")
    ap.add_argument("--no-callgrind", action="store_true")
    ap.add_argument("--no-float", action="store_true")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-codegen-") as tmp:
        for name in a.cases.split(","):
            rows.append(run_case(name, a.calls, not a.no_callgrind, not a.no_float,
                                 Path(tmp)))
            r = rows[-1]
            print(f"{r['case']:<20} n={r['n']} Ts={r['ts']:g}: ftoc_step p50 {r['p50_us']:.2f} "
                  f"p99 {r['p99_us']:.2f} max {r['max_us']:.1f} us (clock {r['clock_ns']} ns, "
                  f"cpu {r['cpu_s']:.2f} s); "
                  + (f"{r['instructions']:.0f} instr/step; " if r.get("instructions") else "")
                  + f"stack {r['stack']} B ({r['stack_path']}); code {r['size_O2']} B -O2, "
                  f"{r['size_Os']} B -Os; state {r['state_bytes']} B; replay err "
                  f"{r['double_err']:.3g}"
                  + (f"; float: max |du| {r['float_abs_err']:.3g} N.m = "
                     f"{r['float_rel_peak']:.2e} of peak |u|" if "float_abs_err" in r else "")
                  + f" (double, inputs x (1 + 6e-8 N(0,1)): {r['sensitivity']:.3g} N.m)",
                  flush=True)
    cc = subprocess.run(["cc", "--version"], capture_output=True, text=True).stdout
    print(f"load average {os.getloadavg()}; {a.calls} calls per case; compiler "
          f"{cc.splitlines()[0]}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
