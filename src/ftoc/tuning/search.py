"""The search: the optuna study (TPE or random) or CMA-ES over the tuned parameters, each
candidate scored on the uncertainty set by running its samples as points of a study
(:func:`ftoc.studies.runner.session`, the studies' public runner).  :func:`run_tuning` is
the entry point."""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from ftoc._files import json_safe
from ftoc._optional import require
from ftoc.studies.points import Point
from ftoc.tuning.evaluate import (
    FAIL_VALUE,
    Evaluation,
    TuneResult,
    evaluate_samples,
    joint_max,
    pareto_front,
)
from ftoc.tuning.report import write_outputs
from ftoc.tuning.spec import TuneError, TuneSpec

if TYPE_CHECKING:  # the store and the runner need the studies extra; annotations only
    from ftoc.studies.runner import Runner
    from ftoc.studies.store import StudyStore

__all__ = ["OPTUNA_DB", "OPTUNA_NAME", "Tuner", "run_tuning"]

#: the storage file of the optuna study, and its study name
OPTUNA_DB = "optuna.db"
OPTUNA_NAME = "ftoc-tune"


def _optuna() -> Any:
    return require("optuna", "tuning", "ftoc tune")


def _trial_seed(seed: int, number: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(number)]).generate_state(1)[0])


def _constraints_of(trial: Any) -> list[float]:
    return list(trial.user_attrs.get("constraints", [0.0]))


class Tuner:
    """The loop of :func:`run_tuning`: the optuna study in ``out/optuna.db``, and the
    candidates' samples run as points of a study (``store``, ``runner``: an open
    :func:`ftoc.studies.runner.session`'s)."""

    def __init__(self, spec: TuneSpec, out: Path, store: StudyStore, runner: Runner,
                 progress: Callable[[dict], None] | None):
        self.spec = spec
        self.out = out
        self.store = store
        self.runner = runner
        self.progress = progress
        self.S = spec.n_samples
        self.points = list(_sample_points(spec))
        self.ran = 0

    # the optuna study -------------------------------------------------------------------
    def open_study(self, resume: bool) -> None:
        optuna = _optuna()
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        storage = f"sqlite:///{(self.out / OPTUNA_DB).resolve()}"
        kw = ({"directions": list(self.spec.objective.directions)}
              if self.spec.pareto else {"direction": self.spec.objective.directions[0]})
        db = self.out / OPTUNA_DB
        if db.exists():  # --resume: a damaged or foreign file is named, not "internal error"
            with open(db, "rb") as fh:
                head = fh.read(16)
            if head != b"SQLite format 3\x00":
                what = "an empty file" if not head else "damaged, or another program's file"
                raise TuneError(f"{db}: not an SQLite database ({what}), so not the optuna "
                                f"study of a tuning: remove it, or tune into a new --out")
        try:
            self.study = optuna.create_study(storage=storage, study_name=OPTUNA_NAME,
                                             load_if_exists=True, sampler=self.sampler(0),
                                             **kw)
        except Exception as err:  # noqa: BLE001 - SQLAlchemy's and optuna's errors
            msg = " ".join(str(err).split())[:300]
            raise TuneError(f"{db}: cannot open the optuna study ({type(err).__name__}: "
                            f"{msg}); the file is damaged or of another program: remove it, "
                            f"or tune into a new --out") from None
        fp = self.study.user_attrs.get("ftoc_fingerprint")
        if fp is None:
            self.study.set_user_attr("ftoc_fingerprint", self.spec.fingerprint())
            self.study.set_user_attr("ftoc_tuning", self.spec.to_dict())
        elif fp != self.spec.fingerprint():
            raise TuneError(f"{self.out / OPTUNA_DB}: --resume with a different tuning "
                            f"definition (stored fingerprint {fp}, this tuning "
                            f"{self.spec.fingerprint()})")
        self.distributions = {p.key: optuna.distributions.FloatDistribution(
            p.low, p.high, log=p.scale == "log") for p in self.spec.parameters}

    def sampler(self, number: int) -> Any:
        """A sampler seeded by (seed, trial number): a trial's suggestion depends only on
        the trials stored before it, so a resumed tuning asks what an uninterrupted one
        asks."""
        optuna = _optuna()
        seed = _trial_seed(self.spec.seed, number)
        if self.spec.sampler == "random":
            return optuna.samplers.RandomSampler(seed=seed)
        if self.spec.sampler == "nsga2":  # generation 0: tune.startup random trials
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return optuna.samplers.NSGAIISampler(
                    seed=seed, population_size=max(self.spec.startup, 2),
                    constraints_func=_constraints_of)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # constraints_func is "experimental"
            return optuna.samplers.TPESampler(seed=seed, n_startup_trials=self.spec.startup,
                                              constraints_func=_constraints_of,
                                              multivariate=True, constant_liar=True)

    # evaluation on the cluster ----------------------------------------------------------
    def run_designs(self, designs: Sequence[tuple[int, Mapping[str, float]]],
                    samples: Sequence[int]) -> list[Evaluation]:
        """Run samples ``samples`` of every design (``(slot, params)``; slot -1 is the base
        design, slot k >= 0 trial k) on the cluster at once, reusing the stored ones; the
        designs' evaluations on those samples."""
        todo, new = [], []
        for slot, params in designs:
            for j in samples:
                pt = self.points[j]
                idx = (slot + 1) * self.S + j
                full = {**pt.params, **dict(params)}
                row = self.store.get(idx)
                if row is None:
                    new.append(Point(index=idx, phase="random" if slot < 0 else "tune",
                                     cell=pt.cell, params=full, sample=pt.sample))
                    todo.append((idx, pt.cell, full))
                elif row["status"] == "pending":
                    todo.append((idx, pt.cell, full))
                elif json.dumps(row["params"], sort_keys=True) != json.dumps(
                        json.loads(json.dumps(json_safe(full))), sort_keys=True):
                    raise TuneError(f"{self.store.path}: stored sample {idx} has other "
                                    f"parameters than this tuning's (a changed study?)")
        if new:
            self.store.add_points(new)
        self.runner.run_all(todo, keep=False)
        self.ran += len(todo)
        return [evaluate_samples([self._stored((slot + 1) * self.S + j) for j in samples],
                                 self.spec, params) for slot, params in designs]

    def _stored(self, index: int) -> dict:
        """The store's row of a sample that has run."""
        return cast(dict, self.store.get(index))

    def screen_samples(self) -> list[int] | None:
        """The ``tune.screen`` samples a candidate runs first (``None``: no screening): those
        the base design failed, largest max |e|/bound first, then the others by the base
        design's objective metric, largest first (ties: sample order)."""
        k = self.spec.screen
        if k <= 0 or k >= self.S:
            return None
        metric = self.spec.objective.metric
        keyed = []
        for j in range(self.S):
            row = self._stored(j)
            ev = evaluate_samples([row], self.spec)
            outside = ev.inside == 0
            val = joint_max(row.get("metrics"), metric)
            keyed.append((0 if outside else 1, -ev.worst_ratio if outside else
                          -(val if math.isfinite(val) else FAIL_VALUE), j))
        return sorted(j for *_, j in sorted(keyed)[:k])

    def evaluate(self, designs: Sequence[tuple[int, Mapping[str, float]]]) -> list[Evaluation]:
        """Evaluate designs on the uncertainty set.  With ``tune.screen``, a trial runs its
        screening samples first and the rest only if it is feasible on them; a trial that
        fails the screen is recorded infeasible with its evaluation on the screening samples
        (``screened = True``).  Deterministic: the screen depends on the base design only."""
        everything = list(range(self.S))
        screen = self.screen_samples() if all(slot >= 0 for slot, _ in designs) else None
        if screen is None:
            return self.run_designs(designs, everything)
        first = self.run_designs(designs, screen)
        passed = [d for d, ev in zip(designs, first, strict=True) if ev.feasible]
        full = dict(zip([d[0] for d in passed], self.run_designs(passed, everything),
                        strict=True)) if passed else {}
        out = []
        for (slot, _), ev in zip(designs, first, strict=True):
            if slot in full:
                out.append(full[slot])
            else:
                ev.screened = True
                out.append(ev)
        return out

    def tell(self, trial: Any, ev: Evaluation) -> None:
        optuna = _optuna()
        trial.set_user_attr("evaluation", ev.to_dict())
        trial.set_user_attr("constraints", [float(v) for v in ev.constraints.values()]
                            or [0.0])
        values = ev.values if self.spec.pareto else ev.values[0]
        self.study.tell(trial, values, state=optuna.trial.TrialState.COMPLETE)

    # the search -------------------------------------------------------------------------
    def run_tpe(self) -> None:
        """TPE (or random) trials, ``batch`` at a time: batch ``b`` is the trials numbered
        ``b B .. (b + 1) B - 1``, all asked before any is told."""
        optuna = _optuna()
        RUNNING = optuna.trial.TrialState.RUNNING
        B = self.spec.batch
        while True:
            trials = self.study.get_trials(deepcopy=False)
            n = len(trials)
            running = [t for t in trials if t.state == RUNNING]
            start = (min(t.number for t in running) // B * B) if running else n
            end = min(start + B, self.spec.trials) if running or n < self.spec.trials else n
            # a trial asked before an interruption: optuna.trial.Trial(study, trial_id) is
            # how optuna itself reopens a stored trial
            batch = [optuna.trial.Trial(self.study, t._trial_id) for t in running]
            for number in range(n, end):
                self.study.sampler = self.sampler(number)
                t = self.study.ask(dict(self.distributions))
                assert t.number == number, (t.number, number)
                batch.append(t)
            if not batch:
                return
            self._report()
            evs = self.evaluate([(t.number, dict(t.params)) for t in batch])
            for t, ev in zip(batch, evs, strict=True):
                self.tell(t, ev)
            self._report()

    def run_cmaes(self) -> None:
        """CMA-ES (the ``cma`` package, :class:`ftoc.studies.search.CmaSearch`) in the unit
        cube of the parameters (log scale where asked); an infeasible candidate is told
        ``PENALTY + sum of positive constraint values`` so that any feasible one ranks
        better and a less infeasible one better than a more infeasible one.  Replayed on
        ``--resume``: the same seed asks for the same points, whose stored trials are reused."""
        optuna = _optuna()
        from ftoc.studies.search import CmaSearch

        box = {p.key: (0.0, 1.0) for p in self.spec.parameters}
        s = CmaSearch(box, self.spec.trials, sigma0=self.spec.sigma0,
                      popsize=self.spec.batch if self.spec.batch >= 2 else None,
                      seed=self.spec.seed)
        stored = {t.number: t for t in self.study.get_trials(deepcopy=False)
                  if t.state == optuna.trial.TrialState.COMPLETE}
        while not s.done:
            asked = s.ask()
            first = s.used
            designs = []
            for k, u in enumerate(asked):
                params = {p.key: p.from_unit(u[p.key]) for p in self.spec.parameters}
                designs.append((first + k, params))
            self._report()
            evs = self.evaluate(designs)
            scores = []
            for (number, params), ev in zip(designs, evs, strict=True):
                if number not in stored:
                    self.study.add_trial(optuna.trial.create_trial(
                        params=params, distributions=self.distributions,
                        value=ev.values[0],
                        user_attrs={"evaluation": ev.to_dict(),
                                    "constraints": list(ev.constraints.values()) or [0.0]}))
                viol = sum(max(v, 0.0) for v in ev.constraints.values())
                scores.append(ev.values[0] if ev.feasible else _CMA_PENALTY + viol)
            s.tell([-v for v in scores])  # CmaSearch maximises
            self._report()

    def _report(self) -> None:
        if self.progress is not None:
            trials = self.study.get_trials(deepcopy=False)
            feas = [t for t in trials if t.user_attrs.get("evaluation", {}).get("feasible")]
            pick = max if self.spec.objective.directions[0] == "maximize" else min
            best = pick((t.values[0] for t in feas), default=math.nan)
            self.progress({"trials": sum(t.state.is_finished() for t in trials),
                           "feasible": len(feas), "best": best})


#: what CMA-ES is told for an infeasible candidate, plus its total constraint violation
_CMA_PENALTY = 1e3


def _sample_points(spec: TuneSpec) -> Iterator[Point]:
    from ftoc.studies.points import generate_points

    return generate_points(spec.study)


def run_tuning(spec: TuneSpec, out_dir: str | Path, *, workers: int | None = None,
               scheduler: str | None = None, resume: bool = False,
               progress: Callable[[dict], None] | None = None,
               point_progress: Callable[[dict], None] | None = None, client: Any = None,
               write: bool = True, group_size: int | None = None) -> TuneResult:
    """Tune ``spec`` on a Dask cluster; write the results in ``out_dir``.

    The base design (the base scenario with ``[set]``) runs first on every sample (points
    ``0 .. S-1`` of ``DIR/study.sqlite``), then the candidates, ``batch`` at a time: trial
    ``k``'s sample ``j`` is point ``(k + 1) S + j``.  Each candidate's samples are points of
    the study engine, all candidates of a batch in flight together.

    Determinism: every trial is asked with a sampler seeded by (``tune.seed``, trial
    number), and a batch is asked in full before any of it is told, so a trial's
    suggestion depends only on the trials before it.  ``resume=True`` evaluates the
    trials asked but not told (their stored samples are reused), completes the batch and
    goes on: the trials, and the best design, are those of an uninterrupted run.

    Parameters
    ----------
    spec : TuneSpec
        From :func:`load_tuning`.
    out_dir : path
        ``study.sqlite`` (every sample run), ``optuna.db`` (every candidate), and with
        ``write``: ``best.toml``, ``report.md``, ``history.png/.pdf``, ``pareto.png/.pdf``
        (Pareto mode), ``trials.json``.
    workers, scheduler, client, group_size :
        As for :func:`ftoc.studies.execute.run_study`.
    resume : bool
        Continue the tuning in ``out_dir``.
    progress : callable, optional
        Called with ``{"start": True, "total": trials}`` and then ``{"trials", "feasible",
        "best"}`` before and after each batch.
    point_progress : callable, optional
        A :class:`ftoc.studies.progress.StudyProgress`-style callable for the sample runs
        (``total``: (trials + 1) x samples).

    Returns
    -------
    TuneResult

    Raises
    ------
    TuneError
        A store of another tuning, ``resume`` without one, an existing one without
        ``resume``.
    StudyInterrupted
        SIGINT/SIGTERM (the cluster is shut down; ``resume`` continues).
    """
    from ftoc.studies.runner import session
    from ftoc.studies.store import check_out_dir

    _optuna()
    out = Path(out_dir)
    check_out_dir(out)
    if not resume and (out / OPTUNA_DB).exists():
        raise TuneError(f"{out / OPTUNA_DB} already exists: pass --resume to continue that "
                        f"tuning, or choose another --out")
    if resume and not (out / OPTUNA_DB).exists():
        raise TuneError(f"--resume: no tuning in {out} (no {OPTUNA_DB})")
    t0 = time.perf_counter()
    with session(spec.study, out, workers=workers, scheduler=scheduler, resume=resume,
                 study_text=spec.text, client=client, progress=point_progress,
                 group_size=group_size) as run:
        if point_progress is not None:
            point_progress({"start": True, "total": (spec.trials + 1) * spec.n_samples,
                            "skipped": sum(c for status, c in run.store.counts().items()
                                           if status != "pending"), "done": 0,
                            "failed": 0, "in_flight": 0})
        tuner = Tuner(spec, out, run.store, run.runner, progress)
        tuner.open_study(resume)
        if progress is not None:
            progress({"start": True, "total": spec.trials})
        baseline = tuner.evaluate([(-1, {})])[0]
        if spec.sampler == "cmaes":
            tuner.run_cmaes()
        else:
            tuner.run_tpe()
        result = _result(spec, out, tuner, baseline)
        result.ran = tuner.ran
    result.elapsed = time.perf_counter() - t0
    if write:
        result.files = write_outputs(spec, result)
    return result


def _result(spec: TuneSpec, out: Path, tuner: Tuner, baseline: Evaluation) -> TuneResult:
    optuna = _optuna()
    trials = []
    for t in tuner.study.get_trials(deepcopy=False):
        if t.state != optuna.trial.TrialState.COMPLETE:
            continue
        trials.append({"number": t.number, "params": dict(t.params),
                       "evaluation": t.user_attrs["evaluation"]})
    trials.sort(key=lambda r: r["number"])
    feasible = [r for r in trials if r["evaluation"]["feasible"]]
    sign = [-1.0 if d == "maximize" else 1.0 for d in spec.objective.directions]
    best = min(feasible, key=lambda r: (*[s * v for s, v in zip(
        sign, r["evaluation"]["values"], strict=True)], r["number"]), default=None)
    front = pareto_front(feasible, spec.objective.directions) if spec.pareto else []
    return TuneResult(out_dir=out, best=best, baseline=baseline, trials=trials, front=front)
