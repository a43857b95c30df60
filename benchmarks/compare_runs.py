"""Bit-identity of full-rate runs between two versions of ftoc (``PYTHONPATH`` picks one).

A change to the loop that should not change its output is checked with it: each version
saves every signal of a full-rate log (``sim.log_every = 1``) and every numeric metric of
15 runs of 2 s of ``paper_reproduction`` (the force from 1 s): BC, FBCST, the proposed
controller and PPC, each continuous and sampled at 0.1 and 0.2 ms; the proposed controller
with a one-sample delay and with Rodas4; BC with encoders.  ``compare`` lists every array
that is not equal to the bit (NaN equal to NaN) and counts them.  Give each version its own
``NUMBA_CACHE_DIR``: numba's cache does not see edits to kernels in other files.

    PYTHONPATH=/tmp/old/src NUMBA_CACHE_DIR=/tmp/nc_a python benchmarks/compare_runs.py save a.npz
    PYTHONPATH=src NUMBA_CACHE_DIR=/tmp/nc_b python benchmarks/compare_runs.py save b.npz
    python benchmarks/compare_runs.py compare a.npz b.npz
"""
import sys

import numpy as np

CASES = []
for ctrl in ("bc", "fbcst", "proposed", "ppc"):
    CASES.append((ctrl, {"sim.timing": "continuous"}))
    CASES.append((ctrl, {"sim.timing": "sampled", "sim.sample_period": 1e-4}))
    CASES.append((ctrl, {"sim.timing": "sampled", "sim.sample_period": 2e-4}))
CASES.append(("proposed", {"sim.timing": "sampled", "sim.sample_period": 2e-4,
                           "sim.delay": 1}))
CASES.append(("bc", {"sim.timing": "sampled", "sim.sample_period": 1e-4,
                     "plant.encoder.counts_per_rev": 20000}))
CASES.append(("proposed", {"sim.integrator": "rodas4"}))


def save(path):
    import dataclasses

    from ftoc import simulate
    from ftoc.overrides import load_with_sets
    from ftoc.scenario import controller_for
    out = {}
    for i, (ctrl, sets) in enumerate(CASES):
        allsets = [("sim.duration", 2.0), ("sim.log_every", 1),
                   ("plant.force.times", [1.0])] + list(sets.items())
        try:
            sc = load_with_sets("paper_reproduction", allsets)
            sc = dataclasses.replace(sc, controller=controller_for(ctrl, sc.controller))
            res = simulate(sc, raise_on_failure=False)
        except Exception as exc:  # a case this version does not accept: missing in compare
            print(i, ctrl, sets, "ERROR", exc)
            continue
        for name, arr in res.signals.items():
            out[f"{i}:sig:{name}"] = np.asarray(arr)
        for name, v in res.metrics.items():
            if name.endswith("time_s") or isinstance(v, str) or name in ("compile_time_s",):
                continue
            try:
                out[f"{i}:met:{name}"] = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                pass
        print(i, ctrl, sets, res.metrics.get("status"), len(res.signals))
    np.savez(path, **out)


def compare(a, b):
    A = np.load(a)
    B = np.load(b)
    bad = 0
    for k in sorted(set(A.files) | set(B.files)):
        if k not in A.files or k not in B.files:
            print("missing", k)
            bad += 1
            continue
        x, y = A[k], B[k]
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=True):
            print("DIFF", k)
            bad += 1
    print(f"{len(A.files)} arrays, {bad} differ")
    return bad


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "save":
        save(sys.argv[2])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(1 if compare(sys.argv[2], sys.argv[3]) else 0)
    else:
        sys.exit(__doc__)
