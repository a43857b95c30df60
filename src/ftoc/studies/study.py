"""Loading a study: parse the file (:mod:`ftoc.studies.spec`), then build and check every
point (:func:`ftoc.studies.points.check_study`) before anything runs."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from ftoc.schema import read_toml
from ftoc.studies.points import check_study
from ftoc.studies.spec import (
    StudyError,
    StudySpec,
    check_size,
    parse_study,
    size_text,
    study_size,
)

__all__ = ["study_from_dict", "load_study"]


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
        The most runs allowed (default :data:`ftoc.studies.spec.MAX_POINTS`); checked from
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
