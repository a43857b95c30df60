"""Compare two study stores point by point: the same points, the same status and bit-identical
metrics (every stored metric column, floats compared exactly, NaN equal to NaN).

For checking that a change to how studies run (the cluster, the runner, the store) changes
no stored result: run the same study with both versions, then

    python benchmarks/compare_stores.py OLD/study.sqlite NEW/study.sqlite

It prints the points compared and the metric names, and exits 1 at the first difference.
"""

from __future__ import annotations

import argparse
import json
import math
import sqlite3
import sys


def _same(a, b) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def rows(path: str) -> dict[int, tuple]:
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return {i: (ph, c, json.loads(p), st, sc, json.loads(m) if m else None, tr)
                for i, ph, c, p, st, sc, m, tr in con.execute(
                    "SELECT idx, phase, cell, params, status, status_code, metrics, truncated "
                    "FROM points")}
    finally:
        con.close()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old")
    p.add_argument("new")
    a = p.parse_args()
    old, new = rows(a.old), rows(a.new)
    if old.keys() != new.keys():
        print(f"different points: {sorted(old.keys() ^ new.keys())[:10]} ...")
        return 1
    names: set[str] = set()
    for i in sorted(old):
        if not _same(list(old[i]), list(new[i])):
            print(f"point {i} differs:\n  old {old[i]}\n  new {new[i]}")
            return 1
        names |= set(old[i][5] or {})
    print(f"{len(old)} points identical (params, status, truncation and metrics, bit for bit): "
          f"{', '.join(sorted(names))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
