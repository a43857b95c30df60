"""Run one documentation snippet as ``python SNIPPET`` would (tests/test_snippets.py).

    python tests/snippet_runner.py SNIPPET.py

The snippet runs as ``__main__`` with its own folder first on ``sys.path``, exactly as
``python SNIPPET.py`` runs it, with one difference when the environment variable
``FTOC_SNIPPET_DURATION`` is set to a positive number of seconds: every scenario given to
``ftoc.simulate`` (:func:`ftoc.run.simulate`) runs at most that long (its ``sim.duration``
is cut, and an RMS window that ends later is opened to the end of the run).  The snippet's
code is not changed; only the simulated time is shorter, so that the documentation's
examples cost a fraction of a second each in ``make test`` (docs/docs.md, "Snippets").
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.abc
import importlib.machinery
import os
import runpy
import sys

#: the environment variable that shortens the snippets' simulations (seconds; 0 or unset: off)
DURATION_VARIABLE = "FTOC_SNIPPET_DURATION"


def shorten(scenario, cap: float):
    """``scenario`` with at most ``cap`` seconds of simulated time."""
    sim = scenario.sim
    if sim.duration <= cap:
        return scenario
    start, end = sim.rms_window
    window = (start if start < cap else 0.0, end if end is None or end <= cap else None)
    return scenario.with_(sim=dataclasses.replace(sim, duration=cap, rms_window=window))


def _wrap(module, cap: float) -> None:
    simulate = module.simulate

    @functools.wraps(simulate)
    def short_simulate(scenario, *args, **kwargs):
        return simulate(shorten(scenario, cap), *args, **kwargs)

    module.simulate = short_simulate


class _ShortenOnImport(importlib.abc.MetaPathFinder):
    """Wraps ``ftoc.run.simulate`` right after ``ftoc.run`` is executed, before any importer
    sees the name (``from ftoc import simulate`` reads it from ``ftoc.run``)."""

    def __init__(self, cap: float):
        self.cap = cap

    def find_spec(self, name, path, target=None):
        if name != "ftoc.run":
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module
        cap = self.cap

        def exec_and_wrap(module):
            exec_module(module)
            _wrap(module, cap)

        spec.loader.exec_module = exec_and_wrap
        return spec


def main(argv: list[str]) -> None:
    if len(argv) != 1:
        raise SystemExit("usage: python tests/snippet_runner.py SNIPPET.py")
    path = os.path.abspath(argv[0])
    cap = float(os.environ.get(DURATION_VARIABLE) or 0.0)
    if cap > 0:
        sys.meta_path.insert(0, _ShortenOnImport(cap))
    sys.argv = [path]
    sys.path[0] = os.path.dirname(path)
    runpy.run_path(path, run_name="__main__")


if __name__ == "__main__":
    main(sys.argv[1:])
