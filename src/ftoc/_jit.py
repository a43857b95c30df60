"""The one decorator for compiled kernels.

``kernel`` is ``numba.njit(cache=True)`` with numba's reference-counting runtime (NRT) off:
kernels never allocate, they only read and write the arrays they are given, so they need no
reference counts.  With NRT on, every array passed between kernels costs an atomic
increment and decrement; in the closed loop that was about 1000 atomic operations per RK4
step and 80 % of the run time (measured with ``perf``; see docs/design.md).  Only the loop
itself (:func:`ftoc.simulator.run_loop`), which allocates its buffers once, keeps NRT.
"""

from numba import njit

kernel = njit(cache=True, _nrt=False)

#: the same, inlined into the caller at numba's IR level (small hot kernels of the loop)
kernel_inline = njit(cache=True, _nrt=False, inline="always")
