"""Loading the compiled loops on the workers before the first point.

Each worker process imports ftoc and loads the compiled loop once: the study's kinds of loop
are compiled first, one short run of each spread over the workers (:func:`compile_kinds`),
then every worker, and any that joins later, runs a 10-step version of the base scenario
when it starts (:func:`warmup_plugin`, registered by :func:`register_warmup`).  The
workers' compile announcements (:data:`ftoc.studies.outcome.COMPILE_TOPIC`) are handed to
the progress.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Mapping

from ftoc.studies.cluster import CLUSTER_TIMEOUT, POLL, bounded, load_distributed
from ftoc.studies.outcome import COMPILE_TOPIC, _announce_compiling, run_point
from ftoc.studies.points import base_doc, cells, point_doc
from ftoc.studies.signals import Signals
from ftoc.studies.spec import StudyError, StudySpec

__all__ = ["warmup_plugin", "study_kinds", "compile_kinds", "register_warmup"]


def _tiny(doc: Mapping) -> dict:
    from ftoc.studies.points import set_key

    d = set_key(doc, "sim.duration", 10 * float(doc["sim"]["dt"]))
    d = set_key(d, "sim.rms_window", [0.0, None])
    return set_key(d, "sim.log_every", 1)


def warmup_plugin(doc: Mapping):
    """A ``WorkerPlugin`` that runs a 10-step version of ``doc`` when a worker starts (or
    joins later), so that each worker loads the compiled loop once, before its first point.
    The run is in a thread: the worker's event loop stays free to announce a compile
    (:data:`COMPILE_TOPIC`) and to answer the scheduler's heartbeats meanwhile."""
    dask = load_distributed()

    class WarmUp(dask.WorkerPlugin):  # type: ignore[name-defined]  # (an optional module)
        name = "ftoc-warmup"

        def __init__(self, doc: Mapping):
            self.doc = dict(doc)

        async def setup(self, worker=None) -> None:
            import asyncio

            await asyncio.get_running_loop().run_in_executor(None, _warm_up, self.doc, worker)

    return WarmUp(_tiny(doc))


def study_kinds(spec: StudySpec) -> dict[str, dict]:
    """One 10-step scenario dict per loop the study's base scenario and cells compile (the
    base's first), keyed by the engine, the integrator and the numba type of the loop model
    (with the default kind mode, :func:`ftoc.loop.kind_mode`, one loop per robot and
    integrator: every cell of a study on one robot shares one).  Found
    without compiling anything; a cell whose short version does not build is left out (its
    points compile their own)."""
    from ftoc.loop import loop_key
    from ftoc.scenario import scenario_from_dict

    base = base_doc(spec)
    out: dict[str, dict] = {}
    # the base scenario first: the warm-up plugin's run (it then only loads from the cache)
    for doc in [_tiny(base)] + [_tiny(point_doc(spec, c.params, base=base))
                                for c in cells(spec)]:
        try:
            key = loop_key(scenario_from_dict(doc))
        except Exception:  # noqa: BLE001 - e.g. a window beyond the short run: not warmed
            continue
        out.setdefault(key, doc)
    return out


def compile_kinds(client, spec: StudySpec, stop: Signals | None = None) -> int:
    """Compile the study's loops (:func:`study_kinds`) before any point runs: one short run
    of each, spread over the workers, so that each kind is compiled once (on a cold cache,
    every worker compiling every kind at its first point would multiply the CPU time by the
    workers) and the kinds compile in parallel; the workers then load them from the cache.
    Returns the number of kinds.  A signal (:class:`Signals`) cancels the runs and raises
    :class:`StudyInterrupted`."""
    distributed = load_distributed()
    token = uuid.uuid4().hex[:8]
    futs = [client.submit(run_point, doc, (), key=f"ftoc-compile-{token}-{i}", pure=False)
            for i, doc in enumerate(study_kinds(spec).values())]
    pending = list(futs)
    try:
        while pending:
            if stop is not None:
                stop.check()
            try:
                res = distributed.wait(pending, timeout=POLL)
            except TimeoutError:
                continue
            pending = list(res.not_done)
    except BaseException:  # a signal (raised at once by Signals) or a lost scheduler
        try:
            client.cancel(pending)
        except Exception:  # noqa: BLE001 - a cluster going down: the shutdown ends them
            pass
        raise
    return len(futs)


def _warm_up(doc: Mapping, worker) -> None:
    """The warm-up run of :func:`warmup_plugin`, its compiling announced as ``worker``."""
    from ftoc._jit import watch_compilation

    with watch_compilation(*_announce_compiling(worker)):
        run_point(doc, ())


def register_warmup(client, plugin, timeout: float = CLUSTER_TIMEOUT) -> None:
    """Register the warm-up ``plugin`` with the cluster, again while a worker dies during
    it (the scheduler's broadcast then fails: "Stream is closed"), until ``timeout`` s; then
    wait until at least one worker is there.

    Raises
    ------
    StudyError
        No worker is left, or the cluster does not answer, within ``timeout`` s.
    """
    t_end = time.monotonic() + timeout
    last = ""
    while True:
        left = t_end - time.monotonic()
        try:
            bounded(lambda: client.register_plugin(plugin, name="ftoc-warmup"), max(left, 1.0),
                    "registering the warm-up with the workers")
            if sum(bounded(client.nthreads, max(left, 1.0), "asking the workers").values()):
                return
            last = "no worker connected"
        except StudyError:
            raise
        except Exception as err:  # noqa: BLE001 - a worker lost during the broadcast
            last = f"{type(err).__name__}: {' '.join(str(err).split())[:200]}"
        if time.monotonic() > t_end:
            raise StudyError(f"the Dask workers did not start within {timeout:g} s ({last})")
        time.sleep(POLL)


def _listen_for_compiling(client, progress) -> bool:
    """Hand the workers' compile announcements (:data:`COMPILE_TOPIC`) to
    ``progress.compile_event`` (in the client's event-loop thread), if it has one."""
    handler = getattr(progress, "compile_event", None)
    if handler is None:
        return False

    def on_event(event) -> None:
        _, msg = event
        handler(msg)

    client.subscribe_topic(COMPILE_TOPIC, on_event)
    return True


def _stop_listening(client) -> None:
    try:
        client.unsubscribe_topic(COMPILE_TOPIC)
    except Exception:  # noqa: BLE001 - a client already closing: nothing left to hear
        pass
