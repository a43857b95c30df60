"""The one decorator for compiled kernels, the compile-time kinds, and the compile watch.

``kernel`` is ``numba.njit(cache=True)`` with numba's reference-counting runtime (NRT) off:
kernels never allocate, they only read and write the arrays they are given, so they need no
reference counts.  With NRT on, every array passed between kernels costs an atomic
increment and decrement; in the closed loop that was about 1000 atomic operations per RK4
step and 80 % of the run time (measured with ``perf``; see docs/design.md).  The loop's
buffers are allocated in Python (:func:`ftoc.loop.new_data`), so every kernel of the loop,
:func:`ftoc.engines.native.integrate` included, runs without NRT.

:class:`Kind` and :func:`static_kind` let one loop body be compiled per robot and controller
kind, with the other kinds' branches pruned (docs/design.md, "Compile only what a run uses");
:class:`watch_compilation` times numba's compilations (``compile_time_s`` of the metrics, the
command line's notice on a cold cache).
"""

import functools
import inspect
import operator
import time
import warnings

import numpy as np
from numba import njit, types
from numba.core import event as _event
from numba.core.datamodel import models
from numba.core.errors import NumbaIRAssumptionWarning
from numba.extending import NativeValue, overload, register_model, typeof_impl, unbox

from ftoc._critical import note_llvm_lock

# (numba's type stubs do not know its _nrt option: the ignores below are for the stubs)
kernel = njit(cache=True, _nrt=False)  # type: ignore[call-overload]

#: the same, inlined into the caller at numba's IR level (small hot kernels of the loop)
kernel_inline = njit(cache=True, _nrt=False, inline="always")  # type: ignore[call-overload]

#: the same, inlined by LLVM (``alwaysinline``) into every compiled caller: numba types and
#: compiles it once, as a :data:`kernel`, and the call passes no array structs at run time
kernel_flat = njit(cache=True, _nrt=False, forceinline=True)  # type: ignore[call-overload]


def entry_point(dispatcher, args: tuple):
    """The compiled function of ``dispatcher`` for the types of ``args``, without dispatch.

    Calling a numba dispatcher resolves the types of its arguments at every call; for the
    named bundles of :mod:`ftoc.loop` (NamedTuples of about 40 arrays) that costs about
    30 us per call, six times the kernel itself in :class:`ftoc.stepping.SteppingController`.
    The entry point of the compiled overload skips it: the types are resolved once, here
    (the call compiles, or loads from the cache, if needed).

    The entry points found are kept for the process, by dispatcher and by :func:`type_key`
    of ``args`` (what numba's ``typeof`` reads of each argument: dtype, dimensions, layout,
    write and alignment flags of an array, the class of a named tuple, the value of a
    :class:`Kind`): resolving the ~117 arguments of the loop's driver with ``typeof`` took
    about 6 ms of every study point.  Arguments of another kind (``type_key`` None) are
    resolved with ``typeof`` every time.
    """
    key = type_key(args)
    if key is not None:
        fn = _ENTRY_POINTS.get((dispatcher, key))
        if fn is not None:
            return fn
    from numba import typeof

    sig = tuple(typeof(a) for a in args)
    if sig not in dispatcher.overloads:
        dispatcher.compile(sig)
    fn = dispatcher.overloads[sig].entry_point
    if key is not None:
        _ENTRY_POINTS[(dispatcher, key)] = fn
    return fn


#: :func:`entry_point`'s entry points, by (dispatcher, :func:`type_key` of the arguments)
_ENTRY_POINTS: dict = {}

_INT64 = 1 << 63


def type_key(value):
    """A hashable key that equals another's exactly when numba's ``typeof`` of the two
    values is the same type, for the values the loop passes (arrays, named tuples and
    tuples of them, :class:`Kind` tags, None and Python or numpy scalars); None for any
    other value (its type is then left to ``typeof``)."""
    t = type(value)
    if t is np.ndarray:
        f = value.flags  # numba: dtype, ndim, layout C / F / A, readonly, aligned
        return (t, value.dtype, value.ndim,
                "C" if f.c_contiguous else ("F" if f.f_contiguous else "A"),
                f.writeable, f.aligned)
    if t is Kind:
        return (t, value.value)
    if t is int:  # numba: int64 (a larger int is left to typeof: uint64 or an error)
        return "int64" if -_INT64 <= value < _INT64 else None
    if value is None:
        return "none"
    scalar = _SCALARS.get(t)
    if scalar is not None:
        return scalar
    if isinstance(value, tuple) and (t is tuple or hasattr(t, "_fields")):
        keys = []
        for v in value:
            k = type_key(v)
            if k is None:
                return None
            keys.append(k)
        return (t, tuple(keys))
    return None


#: the scalar types whose numba type is their type alone: that type's name in numba
_SCALARS = {float: "float64", np.float64: "float64", bool: "bool", np.bool_: "bool",
            np.int64: "int64", np.float32: "float32", np.int32: "int32", np.uint64: "uint64",
            np.uint8: "uint8"}


# --- compilation in progress, for the signal handler (ftoc._critical.compiling) ------------
class _LLVMLockDepth(_event.Listener):
    """Tells :mod:`ftoc._critical` when llvmlite takes and releases its lock (around every
    call into LLVM: numba compiling, or loading cached machine code)."""

    def on_start(self, event):
        note_llvm_lock(True)

    def on_end(self, event):
        note_llvm_lock(False)


_event.register("numba:llvm_lock", _LLVMLockDepth())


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


#: what compiling the loop costs on the reference 2-core machine (s of CPU, a quiet machine's
#: wall time): by default one loop serves every controller, timing and actuator of one robot
#: and integrator (:func:`ftoc.loop.kind_mode`, ``robot``; benchmarks/bench_kind_modes.py,
#: docs/performance.md, "First run"); the notices quote it
COLD_START_S = 50

_LABEL: list[str] = []


def compile_label(label: str | None = None) -> str | None:
    """The name of this process in the compile notices, set with ``label`` (a process that a
    command forked names itself, e.g. ``"Section V"``, so that its notice is told from its
    parent's); None if not set."""
    if label is not None:
        _LABEL[:] = [label]
    return _LABEL[0] if _LABEL else None


def compile_message(estimate: float = COLD_START_S) -> str:
    """The one sentence every compile notice starts with (the CLI's and the studies')."""
    return (f"compiling the simulation kernels, about {estimate:.0f} s of CPU, once per "
            f"robot and integrator, for every controller, timing and actuator (cached; `ftoc "
            f"warmup` compiles the shipped ones ahead of time)")


class watch_compilation:  # noqa: N801 - used as a context manager, like open()
    """Context manager: time numba's compilations inside the block (nothing else changes).

    numba announces every compilation with its event API (``numba.core.event``, event
    ``"numba:compile"``), after its on-disk cache missed and before it compiles; the
    callbacks ``on_start`` / ``on_end`` run when compilation starts from idle and when it
    returns to idle (the command line shows its notice there).  Yields a
    :class:`CompileWatch` (``watch``, if given: one made with no callbacks, so that the
    caller holds it even if the block raises, and the callbacks here are its).  Blocks may
    nest.
    """

    def __init__(self, on_start=None, on_end=None, watch: CompileWatch | None = None):
        self._watch = watch if watch is not None else CompileWatch()
        self._watch._on_start, self._watch._on_end = on_start, on_end

    def __enter__(self) -> CompileWatch:
        _event.register("numba:compile", self._watch)
        return self._watch

    def __exit__(self, *exc) -> None:
        _event.unregister("numba:compile", self._watch)


# --- kinds known to the compiler: compile only the branch a run uses ------------------------
class Kind:
    """A kind tag (robot, controller) whose value is part of its numba type, :class:`KindType`.

    The dispatch kernels branch on an integer kind (``if kind == KIND_ARM3``); handed a
    :class:`Kind` instead (as :class:`ftoc.loop.LoopModel` does), a kernel wrapped by
    :func:`static_kind` is compiled for that kind alone: numba specialises on the type, and
    the other branches are pruned before type inference, so the kernels they call (another
    law, the URDF tree) are neither typed nor compiled.  Each kind gets its own cached
    specialisation of the loop.  Use :func:`kind_tag` to make one.
    """

    __slots__ = ("value",)

    def __init__(self, value: int):
        self.value = int(value)

    def __index__(self) -> int:
        return self.value

    __int__ = __index__

    def __eq__(self, other) -> bool:
        try:
            return self.value == int(other)
        except (TypeError, ValueError):
            return NotImplemented

    def __hash__(self) -> int:
        return hash(self.value)

    def __repr__(self) -> str:
        return f"kind_tag({self.value})"

    def __reduce__(self):
        return kind_tag, (self.value,)


@functools.cache
def kind_tag(value: int) -> Kind:
    """The :class:`Kind` of integer ``value`` (one object per value)."""
    return Kind(value)


class KindType(types.Dummy):
    """numba type of a :class:`Kind`: no data, the value is in the type."""

    def __init__(self, value: int):
        self.value = int(value)
        super().__init__(name=f"Kind({self.value})")


@typeof_impl.register(Kind)
def _typeof_kind(val, c):
    return KindType(val.value)


register_model(KindType)(models.OpaqueModel)


@unbox(KindType)
def _unbox_kind(typ, obj, c):
    return NativeValue(c.context.get_dummy_value())


def _kind_compare(op):
    """``kind == k`` / ``kind != k`` in compiled code, a :class:`Kind` against an integer (or
    another Kind): the Kind's value is a constant, so the comparison folds."""

    def typer(a, b):
        if isinstance(a, KindType) and isinstance(b, KindType):
            res = op(a.value, b.value)
            return lambda a, b: res
        if isinstance(a, KindType) and isinstance(b, types.Integer):
            va = a.value
            return lambda a, b: op(va, b)
        if isinstance(b, KindType) and isinstance(a, types.Integer):
            vb = b.value
            return lambda a, b: op(a, vb)
        return None

    overload(op)(typer)


_kind_compare(operator.eq)
_kind_compare(operator.ne)


def static_value(ty) -> int | None:
    """The kind a numba type fixes at compile time (:class:`KindType`, a literal integer),
    or None (an integer known only at run time)."""
    if isinstance(ty, KindType):
        return ty.value
    if isinstance(ty, types.IntegerLiteral):
        return int(ty.literal_value)
    return None


@functools.cache
def _case(disp, value: int | None):
    """A Python function with the signature of kernel ``disp`` that calls it with its first
    argument replaced by the constant ``value`` (None: passed on).  numba inlines ``disp``
    (a :data:`kernel_inline`) into it, sees the kind bound to a constant, and prunes every
    ``if kind == ...`` branch that does not match before it types anything."""
    params = list(inspect.signature(disp.py_func).parameters)
    first = "_KIND" if value is not None else params[0]
    src = (f"def {disp.py_func.__name__}_case({', '.join(params)}):\n"
           f"    return _KERNEL({', '.join([first] + params[1:])})\n")
    ns = {"__name__": __name__, "_KERNEL": disp, "_KIND": value}
    exec(compile(src, f"<ftoc._jit.static_kind {disp.py_func.__qualname__}>", "exec"), ns)
    case = ns[f"{disp.py_func.__name__}_case"]
    case._ftoc_inline_only = True  # typed, never compiled on its own (_type_only_templates)
    return case


def _type_only_templates() -> None:
    """Let numba type the :func:`static_kind` cases without compiling them on their own.

    To type a call of an ``inline="always"`` overload, numba asks the implementation's
    dispatcher for its call template (``Dispatcher.get_call_template``), which compiles the
    implementation, lowering and code generation included (for a ``literally`` inside it,
    numba's comment says), and then types the implementation's IR again for the inlining.
    For the cases of :func:`static_kind`, that standalone compilation is never run and,
    nested (the stage's controller contains the law, which contains the robot), skipping it took a
    BC cold start from 44 to 38 s of CPU (measured 2026-12-15; docs/design.md). The dispatchers of
    the generated cases (marked ``_ftoc_inline_only``) are told not to compile: their
    template then carries no signature, which the always-inline path does not use (it types
    the IR itself). A private numba hook, checked by tests/test_kinds.py; without it
    (another numba), the cases are compiled as before, only slower.
    """
    from numba.core.dispatcher import Dispatcher

    original = Dispatcher.get_call_template
    if getattr(original, "_ftoc", False):
        return

    def get_call_template(self, args, kws):
        if getattr(self, "_can_compile", False) and \
                getattr(self.py_func, "_ftoc_inline_only", False):
            self._can_compile = False  # never called: inlined at every call site
        return original(self, args, kws)

    get_call_template._ftoc = True  # type: ignore[attr-defined]
    Dispatcher.get_call_template = get_call_template  # type: ignore[method-assign]


def _share_inline_copies() -> None:
    """Let numba copy a callee's IR once per inlining, not once per block.

    numba's ``InlineWorker.inline_ir`` copies the callee's IR block by block, each with
    ``copy.deepcopy`` and a fresh memo, so that every block drags along its own deep copy of
    the function's whole scope (every variable): quadratic in the callee's size, and the
    largest single cost of a cold start (a third of the compile in ``cProfile``, for the
    stage of the loop with the law, the robot and the plant inlined in it; sharing took a BC
    cold start from 38 to 31 s of CPU; docs/design.md). During one ``inline_ir`` call, the
    blocks of one IR (one scope) share one memo here, as the blocks of the IR they are
    copied from share their variables and scope; the next call starts afresh. The copies are
    equal to numba's own (the blocks' scopes were equal copies of one scope, and numba
    asserts there is one); numba's behaviour is otherwise unchanged, and tests/test_kinds.py
    runs the loop bit for bit against the integer kinds. Skipped for a numba whose module
    differs.
    """
    import copy

    from numba.core import inline_closurecall as icc
    from numba.core import ir

    original = getattr(icc.InlineWorker, "inline_ir", None)
    if original is None or getattr(original, "_ftoc", False) or \
            getattr(icc, "copy", None) is not copy:
        return

    class _BlockCopies:
        """The ``copy`` module as ``inline_closurecall`` sees it during one ``inline_ir``."""

        def __init__(self):
            self._memos: dict[int, dict] = {}

        def deepcopy(self, x, memo=None):
            if memo is None and isinstance(x, ir.Block):
                memo = self._memos.setdefault(id(x.scope), {})
            return copy.deepcopy(x, memo)

        def __getattr__(self, name):
            return getattr(copy, name)

    @functools.wraps(original)
    def inline_ir(self, *args, **kwargs):
        saved = icc.copy
        icc.copy = _BlockCopies()
        try:
            return original(self, *args, **kwargs)
        finally:
            icc.copy = saved

    inline_ir._ftoc = True  # type: ignore[attr-defined]
    icc.InlineWorker.inline_ir = inline_ir  # type: ignore[method-assign]


#: the numba releases whose private function :func:`_memo_call_types` wraps was read and
#: tested against (older and newer releases keep numba's own function)
_NUMBA_HOOKED = ((0, 59), (0, 70))


def _numba_hookable() -> bool:
    """Whether this numba's release is one :func:`_memo_call_types` was checked for."""
    import numba

    try:
        version = tuple(int(x) for x in numba.__version__.split(".")[:2])
    except ValueError:
        return False
    return _NUMBA_HOOKED[0] <= version < _NUMBA_HOOKED[1]


def _memo_call_types() -> None:
    """Let numba's type inference resolve each call signature once per function.

    ``TypeInferer.resolve_call`` types a call from the callee's type and the argument types
    alone, by trying the callee's templates in turn (for ``a[i]`` or ``x * y``, dozens of
    overloads, most failing).  numba runs it for every call site, and again at every sweep
    of its constraint network, with no memory of the answers: in the loop's inlined body the
    same few hundred signatures were resolved about 14,000 times per cold compile, 12,600 of
    them a repeat (12 s of a 58 s compile, measured inclusive).  numba itself remembers the
    failures (``callstack.lookup_resolve_cache``); here the successes are remembered too,
    per ``TypeInferer`` (one function's inference: one set of compiler flags, one call
    stack), keyed by the callee's type and the argument types: a repeat gets the signature
    the first resolution returned, the same object that numba's templates return for equal
    arguments.  Recursive calls, failures, errors and unhashable keys go to numba every
    time.  (Only a warning a template would issue again at a second call site is not
    repeated.)
    """
    from numba.core import typeinfer as ti
    from numba.core import types as nbtypes

    original = getattr(ti.TypeInferer, "resolve_call", None)
    if original is None or getattr(original, "_ftoc", False) or not _numba_hookable():
        return
    recursive = nbtypes.RecursiveCall

    @functools.wraps(original)
    def resolve_call(self, fnty, pos_args, kw_args):
        if isinstance(fnty, recursive):
            return original(self, fnty, pos_args, kw_args)
        key = (fnty, tuple(pos_args), tuple(kw_args.items()))
        memo = self.__dict__.get("_ftoc_call_types")
        if memo is None:
            memo = self.__dict__["_ftoc_call_types"] = {}
        try:
            return memo[key]
        except KeyError:
            pass
        except TypeError:  # an unhashable type: no memory
            return original(self, fnty, pos_args, kw_args)
        sig = original(self, fnty, pos_args, kw_args)
        if sig is not None:
            memo[key] = sig
        return sig

    resolve_call._ftoc = True  # type: ignore[attr-defined]
    ti.TypeInferer.resolve_call = resolve_call  # type: ignore[method-assign]


_type_only_templates()
_share_inline_copies()
_memo_call_types()
# numba's pedantic SSA check ("an internal pedantic check", its text says) flags a variable of
# a generated static_kind case that a run-time kind's other branch does not define (the loop
# with run-time timing and actuator kinds, FTOC_STATIC_KINDS=robot or 0); the loop's numbers
# are those of the tagged one, bit for bit (tests/test_kinds.py): not shown to users
warnings.filterwarnings("ignore", message=r".*variable '.*_case_.*' is not in scope",
                        category=NumbaIRAssumptionWarning)


def static_kind(disp):
    """Decorator of a dispatch kernel (a :data:`kernel_inline` whose first argument is a
    kind): compiled code calling it with a :class:`Kind` (or a literal) gets that kind's
    branch only; an integer kind keeps the run-time branch over every kind.  Python callers
    run the kernel itself (any kind).  The one body serves both: there is no second copy of
    any branch.  See docs/design.md, "Compile only what a run uses"."""
    sig = inspect.signature(disp.py_func)

    @functools.wraps(disp.py_func)
    def stub(*args):
        return disp(int(args[0]), *args[1:])

    stub.__signature__ = sig

    def typer(*args):
        if not isinstance(args[0], KindType | types.Integer):
            return None
        return _case(disp, static_value(args[0]))

    typer.__signature__ = sig
    # the overload is compiled once on its own for numba to type it, then always inlined: that
    # standalone copy is never run, so LLVM need not optimise it (optnone)
    overload(stub, inline="always", jit_options={"_nrt": False, "_dbg_optnone": True})(typer)
    stub.kernel = disp
    return stub
