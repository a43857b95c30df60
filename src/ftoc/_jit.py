"""The one decorator for compiled kernels.

``kernel`` is ``numba.njit(cache=True)`` with numba's reference-counting runtime (NRT) off:
kernels never allocate, they only read and write the arrays they are given, so they need no
reference counts.  With NRT on, every array passed between kernels costs an atomic
increment and decrement; in the closed loop that was about 1000 atomic operations per RK4
step and 80 % of the run time (measured with ``perf``; see docs/design.md).  The loop's
buffers are allocated in Python (:func:`ftoc.loop.new_data`), so every kernel of the loop,
:func:`ftoc.engines.native.integrate` included, runs without NRT.
"""

import time

from numba import njit
from numba.core import event as _event

kernel = njit(cache=True, _nrt=False)

#: the same, inlined into the caller at numba's IR level (small hot kernels of the loop)
kernel_inline = njit(cache=True, _nrt=False, inline="always")


def entry_point(dispatcher, args: tuple):
    """The compiled function of ``dispatcher`` for the types of ``args``, without dispatch.

    Calling a numba dispatcher resolves the types of its arguments at every call; for the
    named bundles of :mod:`ftoc.loop` (NamedTuples of about 40 arrays) that costs about
    30 us per call, six times the kernel itself in :class:`ftoc.stepping.SteppingController`.
    The entry point of the compiled overload skips it: the types are resolved once, here
    (the call compiles, or loads from the cache, if needed).
    """
    from numba import typeof

    sig = tuple(typeof(a) for a in args)
    if sig not in dispatcher.overloads:
        dispatcher.compile(sig)
    return dispatcher.overloads[sig].entry_point


# --- compilation, watched: how long numba compiles, and a notice when it starts ------------
class CompileWatch(_event.Listener):
    """What :func:`watch_compilation` measured: numba's compilations inside its block.

    Attributes
    ----------
    seconds : wall time spent compiling (nested compilations counted once); a kernel loaded
        from numba's on-disk cache is not a compilation and costs nothing here.
    compiled : the kernels compiled, by qualified name, outermost first.
    """

    def __init__(self, on_start=None, on_end=None):
        self.seconds = 0.0
        self.compiled: list[str] = []
        self._depth = 0
        self._t0 = 0.0
        self._on_start = on_start
        self._on_end = on_end

    def on_start(self, event) -> None:
        disp = event.data.get("dispatcher") if event.data else None
        fn = getattr(disp, "py_func", None)
        self.compiled.append(f"{fn.__module__}.{fn.__qualname__}" if fn else "?")
        if self._depth == 0:
            self._t0 = time.perf_counter()
            if self._on_start is not None:
                self._on_start()
        self._depth += 1

    def on_end(self, event) -> None:
        self._depth -= 1
        if self._depth == 0:
            self.seconds += time.perf_counter() - self._t0
            if self._on_end is not None:
                self._on_end()


class watch_compilation:  # noqa: N801 - used as a context manager, like open()
    """Context manager: time numba's compilations inside the block (nothing else changes).

    numba announces every compilation with its event API (``numba.core.event``, event
    ``"numba:compile"``), after its on-disk cache missed and before it compiles; the
    callbacks ``on_start`` / ``on_end`` run when compilation starts from idle and when it
    returns to idle (the command line shows its notice there).  Yields a
    :class:`CompileWatch`.  Blocks may nest.
    """

    def __init__(self, on_start=None, on_end=None):
        self._watch = CompileWatch(on_start, on_end)

    def __enter__(self) -> CompileWatch:
        _event.register("numba:compile", self._watch)
        return self._watch

    def __exit__(self, *exc) -> None:
        _event.unregister("numba:compile", self._watch)
