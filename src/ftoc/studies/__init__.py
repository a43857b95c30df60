"""Studies: Monte Carlo, grids and worst-case search over scenario keys, run on Dask.

A study file (TOML, ``docs/studies.md``) names a base scenario and any of ``[grid]``,
``[random]`` and ``[worst_case]``.  :func:`load_study` parses and checks it (named errors),
:func:`generate_points` expands it into points (deterministic, from
:class:`numpy.random.SeedSequence`), :func:`run_study` runs them on a Dask cluster and
records each in an embedded SQLite store (:class:`StudyStore`), and
:mod:`ftoc.studies.report` summarises the store.

Only :mod:`ftoc.studies.spec` and :mod:`ftoc.studies.points` are light; Dask (``distributed``),
``cma``, ``pandas`` and ``rich`` are imported when first needed, and a missing one raises
:class:`MissingDependency` saying ``pip install 'ftoc[studies]'``.
"""

from __future__ import annotations

from ftoc.studies.points import Point, apply_params, generate_points, set_key
from ftoc.studies.spec import MissingDependency, StudyError, StudySpec, require
from ftoc.studies.study import load_study, study_from_dict

__all__ = ["Point", "apply_params", "generate_points", "set_key", "MissingDependency",
           "StudyError", "StudySpec", "load_study", "study_from_dict", "require",
           "run_study", "run_point", "StudyStore"]


def __getattr__(name: str):
    if name == "run_study":
        from ftoc.studies.execute import run_study

        return run_study
    if name == "run_point":
        from ftoc.studies.execute import run_point

        return run_point
    if name == "StudyStore":
        from ftoc.studies.store import StudyStore

        return StudyStore
    raise AttributeError(f"module 'ftoc.studies' has no attribute {name!r}")
