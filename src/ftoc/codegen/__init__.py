"""``ftoc codegen``: the configured controller of a scenario as dependency-free C99.

:func:`~ftoc.codegen.emit.generate` makes the files, :mod:`ftoc.codegen.build` compiles and
loads them, :mod:`ftoc.codegen.check` verifies them against the kernels (the replay of a
sampled run, sample by sample, and the software-in-the-loop run); docs/realtime.md.
"""
