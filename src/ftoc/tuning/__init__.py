"""Robust, constraint-aware controller design: ``ftoc tune`` (docs/design-tuning.md).

A tuning file (TOML) names a base scenario (or a study), the parameters to tune (dotted
scenario keys with bounds and a log or linear scale), an uncertainty set (a study's
``[random]`` and/or ``[grid]`` with a fixed seed: every candidate meets the same samples,
common random numbers), an objective (a statistic over the samples of a tracking metric)
and constraints::

    [tune]
    base = "paper_reproduction"     # or: study = "studies/quick.toml"
    trials = 40                     # candidates in all
    batch = 4                       # candidates evaluated at a time (in parallel)
    sampler = "tpe"                 # "tpe" | "cmaes" | "random"
    seed = 1

    [set]                           # fixed changes of the base, as in a study
    "sim.timing" = "sampled"

    [parameters]
    "controller.K20" = {low = 5.0, high = 200.0, scale = "log"}

    [random]                        # the uncertainty set
    samples = 50
    seed = 2022
    "plant.robot.payload" = {dist = "uniform", low = 0.0, high = 1.5}

    [objective]
    metric = "rms"                  # a per-joint metric; its largest joint value per sample
    statistic = "max"               # "max" (worst case) | "quantile" (with q) | "mean"
    effort = "peak_u"               # optional second objective: Pareto mode
    # objectives = ["p_inside", "command_change_rms", "controller.K20"]: Pareto mode with
    # any number (a metric, p_inside / p_implementable maximised, or a tuned key)

    [constraints]                   # "no sample outside the bounds" always holds
    peak_u = "saturation"           # peak |u_cmd| <= the plant's limit (or a number, N.m)
    saturation_fraction = 0.05      # largest saturated fraction <= 0.05
    command_change_rms = 20.0       # on by default: 1 % of plant.saturation, N.m per sample
    saturation_after_startup = 0.0  # on by default: no saturation after sim.startup

:func:`load_tuning` parses and checks everything (named errors) before anything runs;
:func:`run_tuning` evaluates the candidates on a Dask cluster (each candidate's samples are
points of the study engine, all candidates of a batch at once), records every sample run in
``DIR/study.sqlite`` and every candidate in the optuna study ``DIR/optuna.db``, and writes
``best.toml``, ``report.md`` and the plots.  ``resume=True`` continues an interrupted tuning
and gives the same designs as an uninterrupted one (see :func:`run_tuning`).

The package, one module per job (each imports only those before it):

* :mod:`ftoc.tuning.spec`: the tuning file, parsed and checked;
* :mod:`ftoc.tuning.evaluate`: a design's score on the uncertainty set;
* :mod:`ftoc.tuning.report`: the files a tuning writes;
* :mod:`ftoc.tuning.search`: the optuna / CMA-ES search on the studies' public runner
  (:func:`ftoc.studies.runner.session`), and :func:`run_tuning`.

The shipped tuning files (``ftoc/tuning/shipped``, the repository's ``tuning/`` folder) run
by name: ``ftoc tune payload`` (``ftoc scenarios`` lists them).
"""

from __future__ import annotations

from ftoc.tuning.evaluate import (
    FAIL_RATIO,
    FAIL_VALUE,
    Evaluation,
    TuneResult,
    design_doc,
    evaluate_samples,
    pareto_front,
)
from ftoc.tuning.report import format_report, plot_history, plot_pareto, write_outputs
from ftoc.tuning.search import OPTUNA_DB, OPTUNA_NAME, Tuner, run_tuning
from ftoc.tuning.spec import (
    SAMPLERS,
    Constraints,
    Objective,
    Parameter,
    TuneError,
    TuneSpec,
    load_tuning,
    parse_tuning,
)

__all__ = ["TuneError", "Parameter", "Objective", "Constraints", "TuneSpec", "Evaluation",
           "TuneResult", "parse_tuning", "load_tuning", "evaluate_samples", "run_tuning",
           "design_doc", "pareto_front", "FAIL_VALUE", "FAIL_RATIO", "SAMPLERS", "OPTUNA_DB",
           "OPTUNA_NAME", "Tuner", "write_outputs", "format_report", "plot_history",
           "plot_pareto"]
