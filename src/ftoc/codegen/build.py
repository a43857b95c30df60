"""Compile generated C with the system compiler, and load it with ctypes.

The flags of every build here and in the generated Makefile: ISO C99, every warning an
error, and no floating-point contraction (``-ffp-contract=off``: a fused multiply-add
rounds once where the kernels round twice, which would cost the sample-by-sample agreement
with ftoc's kernels its last digits).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
from pathlib import Path

from ftoc.codegen.emit import Field

#: the warning and language flags of every build
STRICT = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror")
#: floating-point flags that keep the kernels' rounding
FP = ("-ffp-contract=off",)


class CompilerError(RuntimeError):
    """The C compiler is missing or rejected the code (its message is kept)."""


def compilers() -> list[str]:
    """The C compilers found: ``$CC`` if set, else those of ``cc``, ``gcc``, ``clang`` on the
    PATH (one path each)."""
    env = os.environ.get("CC")
    names = [env] if env else ["cc", "gcc", "clang"]
    found, seen = [], set()
    for nm in names:
        path = shutil.which(nm)
        if path and os.path.realpath(path) not in seen:
            seen.add(os.path.realpath(path))
            found.append(path)
    return found


def compiler() -> str:
    """The system C compiler (``$CC``, else ``cc``, ``gcc`` or ``clang``)."""
    found = compilers()
    if not found:
        raise CompilerError("no C compiler found: install gcc or clang, or set CC")
    return found[0]


def run_cc(args: list[str], cwd: Path | None = None, timeout: float = 120.0) -> str:
    """Run the compiler; its output, or :class:`CompilerError` with its message."""
    try:
        out = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                             check=False)
    except (OSError, subprocess.TimeoutExpired) as err:
        raise CompilerError(f"{args[0]}: {err}") from None
    if out.returncode != 0:
        raise CompilerError(f"{' '.join(args)} failed:\n{out.stderr.strip()}")
    return out.stderr


def shared_library(src_dir: Path, out: Path, cc: str | None = None, opt: str = "-O2",
                   extra: tuple[str, ...] = ()) -> Path:
    """Compile ``src_dir/ftoc_controller.c`` into the shared library ``out``."""
    cc = cc or compiler()
    run_cc([cc, *STRICT, *FP, opt, "-fPIC", "-shared", *extra, "-o", str(out),
            str(Path(src_dir) / "ftoc_controller.c"), "-lm"])
    return out


_CT = {"u32": ctypes.c_uint32, "u64": ctypes.c_uint64, "int": ctypes.c_int,
       "uchar": ctypes.c_ubyte}


def struct_type(name: str, fields: list[Field], real, nested=None) -> type:
    """The ctypes mirror of a generated struct (same members, same order: same layout)."""
    members = []
    for f in fields:
        t = real if f.ctype == "real" else nested if f.ctype == "model" else _CT[f.ctype]
        for d in reversed(f.shape):
            t = t * d
        members.append((f.name, t))
    return type(name, (ctypes.Structure,), {"_fields_": members})


class Controller:
    """A compiled controller loaded with ctypes: ``reset(q0)``, ``step(t, q, qd) -> status``.

    ``state`` is the ctypes mirror of ``ftoc_state`` (its members readable by name as numpy
    views through :meth:`view`); :attr:`u` the last command.
    """

    def __init__(self, library: Path, gen):
        self.gen = gen
        real = ctypes.c_float if gen.precision == "float" else ctypes.c_double
        self.real = real
        self.dtype = "float32" if gen.precision == "float" else "float64"
        lib = ctypes.CDLL(str(library))
        self.lib = lib
        model = struct_type("ftoc_model_work", gen.model_fields, real)
        self.State = struct_type("ftoc_state", gen.state_fields, real, model)
        ptr = ctypes.POINTER(real)
        lib.ftoc_state_size.restype = ctypes.c_size_t
        lib.ftoc_state_size.argtypes = []
        lib.ftoc_reset.restype = None
        lib.ftoc_reset.argtypes = [ctypes.c_void_p, ptr]
        lib.ftoc_step.restype = ctypes.c_int
        lib.ftoc_step.argtypes = [ctypes.c_void_p, real, ptr, ptr, ptr]
        lib.ftoc_status_string.restype = ctypes.c_char_p
        lib.ftoc_status_string.argtypes = [ctypes.c_int]
        size = lib.ftoc_state_size()
        if size != ctypes.sizeof(self.State):
            raise CompilerError(f"ftoc_state is {size} bytes in C, {ctypes.sizeof(self.State)} "
                                f"in its ctypes mirror: the library is not of this code")
        self.state = self.State()
        self._sp = ctypes.addressof(self.state)
        n = gen.n
        import numpy as np

        self._q = np.zeros(n, dtype=self.dtype)
        self._qd = np.zeros(n, dtype=self.dtype)
        self.u = np.zeros(n, dtype=self.dtype)
        self._qp = self._q.ctypes.data_as(ptr)
        self._qdp = self._qd.ctypes.data_as(ptr)
        self._up = self.u.ctypes.data_as(ptr)
        self._step = lib.ftoc_step

    def view(self, name: str):
        """A numpy view of member ``name`` of the state (``model.M`` for nested ones)."""
        import numpy as np

        obj = self.state
        for part in name.split("."):
            obj = getattr(obj, part)
        return np.ctypeslib.as_array(obj)

    def reset(self, q0) -> None:
        self._q[:] = q0
        self.lib.ftoc_reset(self._sp, self._qp)

    def step(self, t: float, q, qd=None) -> int:
        self._q[:] = q
        if qd is not None:
            self._qd[:] = qd
        return self._step(self._sp, t, self._qp, self._qdp if qd is not None else None,
                          self._up)

    def status_string(self, status: int) -> str:
        return self.lib.ftoc_status_string(int(status)).decode()
