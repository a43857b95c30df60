"""``ftoc reproduce``: Sections IV and V of the paper in one command.

Section IV (:mod:`ftoc.reproduce.section_iv`): runs BC, FBCST and the proposed controller on
the Section IV scenario with the defaults of :func:`ftoc.paper.reproduction_scenario`
(documented in ``docs/reproduction.md``) and the PPC peer beside them, prints Table 1 beside
the paper's and the constraint verdicts; :mod:`ftoc.reproduce.drawing` writes Figures 3-7 and
their data.  Section V (:mod:`ftoc.reproduce.benches`): BC and the proposed controller on
both simulated hydraulic benches, their verdicts and Figures 9 and 10 of each bench.
"""

from __future__ import annotations

import io
import json
import sys
import time
from pathlib import Path

from ftoc._files import atomic_write, json_safe
from ftoc._fork import run_shared
from ftoc.paper import reproduction_scenario
from ftoc.reproduce.benches import (
    SECTION_V_BENCHES,
    format_section_v,
    run_section_v,
    section_v,
    section_v_figures,
    section_v_scenarios,
    section_v_verdicts,
)
from ftoc.reproduce.drawing import estimate_figure, figures, lumped_estimate
from ftoc.reproduce.section_iv import format_table, run_all, table1, violation_split
from ftoc.result import Result
from ftoc.run import simulate

__all__ = ["main", "run_all", "table1", "format_table", "violation_split", "figures",
           "estimate_figure", "lumped_estimate", "SECTION_V_BENCHES", "section_v",
           "section_v_scenarios", "run_section_v", "section_v_verdicts", "format_section_v",
           "section_v_figures"]


class BackgroundSaves:
    """Save runs in a background thread while the next one simulates (the compression of
    ``signals.npz`` is most of a save, and zlib releases the GIL): a context manager whose
    :meth:`save` queues ``result.save(folder)``; :meth:`wait` (and leaving the block) waits
    for every queued save and raises the first error.  Each save is atomic
    (:func:`ftoc.run_folder.save_run`), so an interruption leaves no half-written run."""

    def __init__(self) -> None:
        from concurrent.futures import Future, ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ftoc-save")
        self._pending: list[Future] = []

    def save(self, result: Result, folder: Path) -> None:
        """Queue ``result.save(folder)``."""
        self._pending.append(self._pool.submit(result.save, folder))

    def wait(self) -> None:
        """Wait for every queued save; raise the first one's error."""
        pending, self._pending = self._pending, []
        for f in pending:
            f.result()

    def __enter__(self) -> BackgroundSaves:
        return self

    def __exit__(self, *exc) -> None:
        try:
            if exc[0] is None:
                self.wait()
        finally:
            self._pool.shutdown(wait=True)


def main(out_dir="results/paper", stream=sys.stdout, argv=None, svg: bool = False,
         **overrides) -> dict:
    """Run the reproduction, print Table 1 and the verdicts, write figures and data.

    ``argv`` holds the extra arguments of ``ftoc reproduce`` (``--svg``: also write SVG
    figures); ``overrides`` go to :func:`ftoc.paper.reproduction_scenario`.
    """
    scenario = None
    sections = "all"
    if argv:
        import argparse

        ap = argparse.ArgumentParser(prog="ftoc reproduce")
        ap.add_argument("--svg", action="store_true", help="also write SVG figures")
        ap.add_argument("--scenario", metavar="SCENARIO",
                        help="run the three controllers on this scenario (a file or a shipped "
                        "name, any robot) instead of the paper's")
        ap.add_argument("--section", choices=("all", "iv", "v"), default="all",
                        help="the paper's Section IV (simulations), V (the simulated "
                        "hydraulic bench) or both (default)")
        opts = ap.parse_args(list(argv))
        svg = opts.svg or svg
        sections = opts.section
        if opts.scenario is not None:
            from ftoc.scenario import load_scenario

            scenario = load_scenario(opts.scenario)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def progress(msg, end="\n"):
        print(msg, end=end, file=stream, flush=True)

    t0 = time.perf_counter()
    if sections == "v" and scenario is None:
        with BackgroundSaves() as saves:
            rows = section_v(out, progress=progress, svg=svg, save=saves.save)
        progress(f"total {time.perf_counter() - t0:.1f} s; runs saved under "
                 f"{out / 'section_v' / 'runs'}")
        return rows
    base = (scenario if scenario is not None
            else reproduction_scenario("Proposed", **overrides))

    def section_iv() -> dict:
        with BackgroundSaves() as saves:
            return _section_iv(out, base, scenario, progress, svg, saves, overrides)

    if scenario is None and sections == "all":
        # Section V in a second process when there is a core for it (ftoc._fork): its output
        # is printed after Section IV's, as one process prints it
        in_child = [False]

        def section_v_part() -> str:
            buf = io.StringIO()
            show = progress if not in_child[0] else (
                lambda msg, end="\n": print(msg, end=end, file=buf, flush=True))
            show("")
            with BackgroundSaves() as saves:
                section_v(out, progress=show, svg=svg, save=saves.save)
            return buf.getvalue()

        # what both sections import, imported once before the fork (else in each process:
        # about a second of CPU): the engine and its loop module, and matplotlib (the
        # figures' digests)
        import matplotlib  # noqa: F401

        import ftoc.engines.native  # noqa: F401

        # one loop for both sections (the default kind mode): compiled here, once, before
        # the fork (each process would compile it again); loops of their own (another
        # FTOC_STATIC_KINDS) compile in parallel, one in each process
        shared_loop_compile(base)

        def child_setup() -> None:
            from ftoc._jit import compile_label

            in_child[0] = True
            compile_label("Section V")

        rows, later = run_shared([section_iv, section_v_part], child_setup=child_setup)
        stream.write(later)
    else:  # another scenario: Section IV's table only
        rows = section_iv()
    progress(f"total {time.perf_counter() - t0:.1f} s; runs saved under {out / 'runs'}"
             + (f" and {out / 'section_v' / 'runs'}" if scenario is None else ""))
    return rows


def _short(sc):
    """A few steps of ``sc``: the same kinds, so the same compiled loop."""
    from dataclasses import replace

    sc = sc.with_(sim=replace(sc.sim, duration=max(0.01, 20 * sc.sim.dt), rms_window=(0.0, None),
                              metrics_window=None))
    return sc.with_(plant=replace(sc.plant, noise=replace(sc.plant.noise, hold=0.01)))


def shared_loop_compile(base) -> bool:
    """If Section IV's ``base`` and every run of Section V need one compiled loop (the same
    engine, integrator and numba type of the loop model: :func:`ftoc.loop.kind_mode`), load
    or compile it now, with a few steps of ``base``, and return True; else do nothing and
    return False (each section compiles its own loop)."""
    from ftoc.loop import loop_key
    from ftoc.scenario import load_scenario

    short = _short(base)
    first = loop_key(short)
    for _, _, path in SECTION_V_BENCHES:
        for sc in section_v_scenarios(load_scenario(path)).values():
            if loop_key(_short(sc)) != first:
                return False
    simulate(short, raise_on_failure=False)
    return True


def _section_iv(out: Path, base, scenario, progress, svg: bool, saves: BackgroundSaves,
                overrides: dict) -> dict:
    """Section IV: the three controllers and the PPC peer, Table 1, Figures 3-7."""
    progress(("Reproducing Section IV (Tran et al. 2022): " if scenario is None else
              "BC, FBCST and the proposed controller on: ") + base.describe())
    results = run_all(out, progress=progress, scenario=scenario, save=saves.save,
                      **overrides)
    # a fourth line, not in the paper: the best-known peer for the same constraint problem
    from ftoc.controllers import PPC

    progress("[+]   PPC (not in the paper) ... ", end="")
    peer = simulate(base.with_(controller=PPC()))
    saves.save(peer, out / "runs" / "PPC")
    progress(f"done ({peer.metrics['loop_time_s']:.2f} s in the loop)")
    rows = table1({**results, "PPC": peer})
    text = format_table(rows)
    progress("")
    progress(text)
    atomic_write(out / "table1.txt", (text + "\n").encode())
    atomic_write(out / "table1.json", json.dumps(json_safe(rows), indent=2).encode())
    progress("")
    progress("writing figures ... ", end="")
    paths = figures(results, out, nominal=base.robot, svg=svg)
    progress("done")
    for p in paths:
        progress(f"  {p}")
    return rows
