"""The one decorator for compiled kernels.

``kernel`` is ``numba.njit(cache=True)`` with numba's reference-counting runtime (NRT) off:
kernels never allocate, they only read and write the arrays they are given, so they need no
reference counts.  With NRT on, every array passed between kernels costs an atomic
increment and decrement; in the closed loop that was about 1000 atomic operations per RK4
step and 80 % of the run time (measured with ``perf``; see docs/design.md).  The loop's
buffers are allocated in Python (:func:`ftoc.loop.new_data`), so every kernel of the loop,
:func:`ftoc.engines.native.integrate` included, runs without NRT.
"""

from numba import njit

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
