"""Loading a study: parse the file (:mod:`ftoc.studies.spec`), check its size from its tables
(:func:`check_size`: nothing is expanded), then build and check every point
(:func:`ftoc.studies.points.check_study`) before anything runs."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

from ftoc.schema import read_toml
from ftoc.studies.points import check_study
from ftoc.studies.spec import StudyError, StudySpec, parse_study

__all__ = ["study_from_dict", "load_study", "MAX_POINTS", "study_size", "check_size",
           "size_text"]

#: the most runs a study (grid cells x random samples + grid cells x worst-case budget) or a
#: tuning ((trials + 1) x samples) may have, unless ``--max-points`` raises it
MAX_POINTS = 100_000
#: what one grid cell and one point cost while a study is planned and stored (bytes, rounded
#: up from the cell's scenario dict and a point's row with its index)
_CELL_BYTES, _POINT_BYTES = 16384, 1024


def study_size(spec: StudySpec) -> tuple[int, int]:
    """``(grid cells, runs)`` of a study, computed from its tables (nothing is expanded):
    the runs are the grid/random points plus the worst-case budget of every cell."""
    n_cells = math.prod(len(v) for v in spec.grid.values()) if spec.grid else 1
    total = n_cells * spec.samples
    if spec.worst_case is not None:
        total += n_cells * spec.worst_case.budget
    return n_cells, total


def check_size(total: int, what: str, max_points: int | None = None,
               n_cells: int = 1) -> None:
    """Refuse a study or tuning of ``total`` runs (``what`` says how they add up) above
    ``max_points`` (default :data:`MAX_POINTS`), or whose plan and store would need more
    than half the memory available, before anything is expanded.

    Raises
    ------
    StudyError
        Naming the count, the limit and ``--max-points``.
    """
    limit = MAX_POINTS if max_points is None else int(max_points)
    if total > limit:
        raise StudyError(f"{what} = {total:,} runs, above the limit of {limit:,}: reduce it, or "
                         f"pass --max-points {total} to run it anyway")
    from ftoc._files import available_memory

    need = n_cells * _CELL_BYTES + total * _POINT_BYTES
    avail = available_memory()
    if avail is not None and need > avail // 2:
        raise StudyError(f"{what} = {total:,} runs would need about {need / 1e9:.2g} GB of "
                         f"memory to plan and store, more than half of the "
                         f"{avail / 1e9:.2g} GB available")


def size_text(spec: StudySpec) -> str:
    """How a study's runs add up, for :func:`check_size`'s message."""
    n_cells, _ = study_size(spec)
    text = f"{n_cells:,} grid cells x {spec.samples:,} samples"
    if spec.worst_case is not None:
        text += f" + {n_cells:,} cells x worst_case.budget {spec.worst_case.budget:,}"
    return text



def study_from_dict(d: Mapping, *, source: str | Path | None = None,
                    base_doc: Mapping | None = None,
                    max_points: int | None = None) -> StudySpec:
    """Parse and check a study document.

    Parameters
    ----------
    d : mapping
        The parsed TOML (or :meth:`StudySpec.to_dict`, which embeds ``base_scenario``).
    source : path, optional
        The study file: ``study.base`` paths are relative to its folder; errors start with it.
    base_doc : mapping, optional
        The base scenario's dict, instead of reading ``study.base``.
    max_points : int, optional
        The most runs allowed (default :data:`MAX_POINTS`); checked from
        the tables, before any point is built.

    Returns
    -------
    StudySpec

    Raises
    ------
    StudyError
        Naming the file and the key, for any bad entry; every point of the study is also built
        and checked with :func:`ftoc.scenario.scenario_from_dict` before anything runs.
    """
    prefix = f"{source}: " if source is not None else ""
    try:
        spec = parse_study(d, source, base_doc)
        n_cells, total = study_size(spec)
        check_size(total, size_text(spec), max_points, n_cells)
        check_study(spec)
        return spec
    except StudyError as err:
        raise StudyError(prefix + str(err)) from None
    except ValueError as err:
        raise StudyError(prefix + str(err)) from err


def load_study(path: str | Path, max_points: int | None = None) -> StudySpec:
    """Read and check a study file (see :func:`study_from_dict`), or the shipped study of that
    name (``quick``, ``robustness``: ``ftoc scenarios`` lists them); errors start with its path.

    Raises
    ------
    StudyError
        Bad content, or the file is missing or not TOML.
    """
    from ftoc.catalog import find_study, shipped_studies

    doc, _, p = read_toml(path, StudyError, "study", find_study, shipped_studies)
    return study_from_dict(doc, source=p, max_points=max_points)
