"""The table of ``studies/section_v_sensitivity.toml`` for docs/digital.md: per bench and
unknown parameter, each controller's verdict per joint (inside: the true error never on or
beyond a bound; ``max_error_over_bound`` < 1), max |e| / bound per joint, the steady state
(max |e| / bound over the last 2 s: the study's window), the fraction of the logged samples
from the start-up on with the valve at +-10 V (``volts_limit_fraction``) and with the
command beyond its saturation (``saturation_after_startup``, every step), and the flips of
the verdict against the nominal bench.

    ftoc study run studies/section_v_sensitivity.toml --out results/section_v_sensitivity
    ftoc study export results/section_v_sensitivity
    python benchmarks/section_v_sensitivity_table.py results/section_v_sensitivity
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd


def _joint(row, name: str) -> list[float]:
    return [float(row[f"{name}_{j}"]) for j in (1, 2, 3)]


def _verdict(row) -> str:
    if row["status"] != "ok":
        return f"{row['status']}"
    return "/".join("in" if r < 1.0 else "OUT" for r in _joint(row, "max_error_over_bound"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("store", help="the study's output folder (after `ftoc study export`)")
    a = ap.parse_args()
    d = pd.read_csv(Path(a.store) / "points.csv")
    d["design"] = d["cell_label"].str.extract(r"design: ([^;]+);")[0]
    d["level"] = d["cell_label"].str.extract(r"parameter: (.+)$")[0]
    print(f"{len(d)} points, {d['loop_time_s'].sum():.0f} s in the loops (sum over points)")
    # the summary: one row per parameter level, one column per design
    designs = list(dict.fromkeys(d["design"]))
    print("\n| parameter | " + " | ".join(designs) + " |")
    print("|---|" + "---|" * len(designs))
    for level in dict.fromkeys(d["level"]):
        cells = []
        for design in designs:
            r = d[(d["design"] == design) & (d["level"] == level)].iloc[0]
            nom = d[(d["design"] == design) & (d["level"] == "nominal")].iloc[0]
            ratio = _joint(r, "max_error_over_bound")
            flip = _verdict(r) != _verdict(nom)
            txt = _verdict(r) + " (" + " / ".join(f"{x:.2f}" for x in ratio) + ")"
            cells.append(f"**{txt}**" if flip else txt)
        print(f"| {level} | " + " | ".join(cells) + " |")
    for design, g in d.groupby("design", sort=False):
        nominal = g[g["level"] == "nominal"].iloc[0]
        print(f"\n### {design}\n")
        print("| parameter | inside (joints) | max \\|e\\| / bound | last 2 s: max \\|e\\| / bound "
              "| at +-10 V | saturated | flips |")
        print("|---|---|---|---|---|---|---|")
        for _, r in g.iterrows():
            flips = [str(j + 1) for j, (x, y) in enumerate(zip(
                _joint(r, "max_error_over_bound"), _joint(nominal, "max_error_over_bound"),
                strict=True)) if (x < 1.0) != (y < 1.0)]
            print(f"| {r['level']} | {_verdict(r)} | "
                  + " / ".join(f"{x:.2f}" for x in _joint(r, "max_error_over_bound")) + " | "
                  + " / ".join(f"{x:.2f}" for x in _joint(r, "window_max_error_over_bound"))
                  + " | " + " / ".join(f"{x:.2f}" for x in _joint(r, "volts_limit_fraction"))
                  + " | " + " / ".join(f"{x:.2f}" for x in _joint(r, "saturation_after_startup"))
                  + " | " + (("joint " + ", ".join(flips)) if flips else "") + " |")


if __name__ == "__main__":
    main()
