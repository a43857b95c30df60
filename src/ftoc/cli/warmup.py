"""``ftoc warmup``: compile ahead of time, on every core, the loops that the shipped scenarios,
studies and tunings and ``ftoc reproduce`` use (for a first session, CI or a cluster image).

numba compiles the loop once per kind combination (by default once per robot and integrator,
every controller, timing and actuator sharing it: :func:`ftoc.loop.kind_mode`) and caches it
on disk.
The command lists the combinations the shipped files need (one short run stands for each,
keyed by the numba type of its loop model, so two files of one combination count once),
compiles them in parallel processes, one per core, then checks in this process that every
one now loads from the cache.
"""

from __future__ import annotations

import sys
import time

from ftoc.cli.common import EXIT_OK


def register(sub) -> None:
    """Add the ``warmup`` command to the subparsers ``sub``."""
    w = sub.add_parser("warmup", help="compile the simulation kernels now, on every core "
                       "(cached for later runs)",
                       description="Compile and cache, in parallel processes, the simulation "
                       "loop of every kind combination (by default one per robot and "
                       "integrator, which every controller, timing and actuator share) that "
                       "the shipped scenarios, studies and tunings and `ftoc reproduce` use, "
                       "then check that each loads from the cache. "
                       "Later runs of those kinds start without the compile pause; another "
                       "combination (a URDF robot of your own, --set sim.integrator=rodas4) "
                       "compiles on first use. Useful before a first session, or when "
                       "building a CI or cluster image.")
    w.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="processes compiling at once (default: the number of cores)")
    w.set_defaults(func=_cmd_warmup)


def _short(sc):
    """A few steps of ``sc``: the same kinds (and so the same compiled loop)."""
    from dataclasses import replace

    sc = sc.with_(sim=replace(sc.sim, duration=max(0.01, 20 * sc.sim.dt), rms_window=(0.0, None),
                              metrics_window=None))
    return sc.with_(plant=replace(sc.plant, noise=replace(sc.plant.noise, hold=0.01)))


def _candidates():
    """``(label, scenario)`` of every shipped scenario, every cell of every shipped study and
    tuning, and the runs of ``ftoc reproduce``; those that cannot be built here (a missing
    extra) are left out."""
    from ftoc.catalog import shipped, shipped_studies, shipped_tunings
    from ftoc.controllers import CONTROLLERS
    from ftoc.paper import reproduction_scenario
    from ftoc.scenario import load_scenario, scenario_from_dict
    from ftoc.studies.points import base_doc, cells, point_doc

    for cls in CONTROLLERS.values():
        name = cls().name
        yield f"reproduce {name}", lambda name=name: reproduction_scenario(name)
    from ftoc.reproduce import SECTION_V_BENCHES, section_v_scenarios

    for key, _, path in SECTION_V_BENCHES:
        for name, sc in section_v_scenarios(load_scenario(path)).items():
            yield f"reproduce {key} {name}", lambda sc=sc: sc
    for name, item in shipped().items():
        yield f"scenario {name}", lambda p=item.path: load_scenario(p)

    def study_cells(label, load):
        try:
            spec = load()
        except Exception:  # noqa: BLE001 - a missing extra: its runs cannot be warmed here
            return
        base = base_doc(spec)
        for c in cells(spec):
            yield (f"{label} cell {c.index}",
                   lambda c=c: scenario_from_dict(point_doc(spec, c.params, base=base)))

    from ftoc.schema import read_toml
    from ftoc.studies.spec import StudyError, parse_study

    def parsed(p):  # (each point is not checked: only the cells' kinds matter here)
        doc, _, path = read_toml(p, StudyError, "study", lambda n: None, dict)
        return parse_study(doc, path, None)

    for name, item in shipped_studies().items():
        yield from study_cells(f"study {name}", lambda p=item.path: parsed(p))
    try:
        from ftoc.tuning import load_tuning
    except ImportError:
        return
    for name, item in shipped_tunings().items():
        yield from study_cells(f"tuning {name}", lambda p=item.path: load_tuning(p).study)


def combinations() -> dict[str, tuple[str, dict]]:
    """The kind combinations to compile: a key (engine, integrator and the numba type of
    the loop model: :func:`ftoc.loop.loop_key`) -> the first ``(label, scenario dict)`` that
    needs it."""
    from ftoc.loop import loop_key

    out: dict[str, tuple[str, dict]] = {}
    for label, make in _candidates():
        try:
            sc = _short(make())
            key = loop_key(sc)
        except Exception:  # noqa: BLE001 - (a file that needs an extra not installed)
            continue
        out.setdefault(key, (label, sc.to_dict()))
    return out


def _compile_one(doc: dict) -> tuple[float, float]:
    """In a pool process: run ``doc``; return (seconds compiling, CPU seconds)."""
    from ftoc._jit import watch_compilation
    from ftoc.run import simulate
    from ftoc.scenario import scenario_from_dict

    cpu = time.process_time()
    with watch_compilation() as w:
        simulate(scenario_from_dict(doc), raise_on_failure=False)
    return w.seconds, time.process_time() - cpu


def _cmd_warmup(args) -> int:
    import concurrent.futures as cf
    import multiprocessing as mp

    from ftoc._jit import watch_compilation
    from ftoc.run import simulate
    from ftoc.scenario import scenario_from_dict
    from ftoc.studies.cluster import default_workers

    total = time.perf_counter()
    todo = combinations()
    jobs = max(1, min(args.jobs or default_workers(), len(todo)))
    print(f"{len(todo)} kind combinations, compiling on {jobs} processes", file=sys.stderr,
          flush=True)
    cpu = 0.0
    with cf.ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
        futs = {pool.submit(_compile_one, doc): label for label, doc in todo.values()}
        for fut in cf.as_completed(futs):
            seconds, used = fut.result()
            cpu += used
            print(f"  {futs[fut]:28s} " + (f"compiled in {seconds:5.1f} s" if seconds > 0
                                           else "already cached"), file=sys.stderr, flush=True)
    # every combination must now load from the cache (two processes writing numba's index of
    # one function at once could lose an entry: it is compiled again here)
    again = []
    for label, doc in todo.values():
        with watch_compilation() as w:
            simulate(scenario_from_dict(doc), raise_on_failure=False)
        if w.seconds > 0:
            again.append(f"{label} ({w.seconds:.1f} s)")
    if again:
        print(f"  compiled again in this process (the cache had lost them): "
              f"{', '.join(again)}", file=sys.stderr)
    print(f"kernels compiled and cached in {time.perf_counter() - total:.1f} s "
          f"({len(todo)} combinations, {cpu:.0f} s of CPU in the pool)")
    return EXIT_OK
