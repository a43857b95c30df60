"""The C99 emitter: a scenario's configured controller as ``ftoc_controller.h`` / ``.c``.

The C is not translated from the kernels: it is hand-written beside them, one function per
kernel, in ``templates/controller.c`` (blocks marked ``/*@ block NAME */ ... /*@ end */``),
and mirrors each kernel's order of floating-point operations.  This module

* checks that the scenario is one the templates express (:func:`check_expressible`: a
  sampled controller, one of the four laws, the paper's arm or a URDF tree, a sum of sines,
  exponential bounds, a delay of whole samples), with errors that name the key;
* reads every constant from the compiled :class:`ftoc.loop.LoopModel` of the scenario (the
  packed vectors the kernels read, unpacked by their layouts), so that C and kernels are
  given the same numbers;
* selects the blocks the configuration needs (no unused function: ``-Wall -Werror``) and
  fills their placeholders ``@NAME@``.

How C and kernels are kept from drifting apart: ``docs/design.md`` ("Generated C: one source
of truth") and :mod:`ftoc.codegen.mirrors`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np

from ftoc.config import Scenario
from ftoc.controllers.bc import BC_PARAMS, CTRL_BC
from ftoc.controllers.fbcst import ALPHA_BACKWARD, CTRL_FBCST, FBCST_PARAMS
from ftoc.controllers.ppc import CTRL_PPC, PPC_PARAMS
from ftoc.controllers.proposed import CTRL_PROPOSED
from ftoc.discrete import DISC_EULER, DISC_PARAMS, DISC_RK4, DISC_ZOH
from ftoc.errors import ScenarioError
from ftoc.funnel import FUNNEL_EXPONENTIAL, FUNNEL_PARAMS
from ftoc.loop import Prepared, prepare
from ftoc.observers import DISCRETISATIONS, NESO_PARAMS
from ftoc.plant import PLANT_PARAMS
from ftoc.reference import IP_TERMS, REF_SINES, SINES_PARAMS
from ftoc.robots.elbow import FP_A, FP_B, FP_C, FP_G2, FP_G3
from ftoc.robots.model import KIND_ARM3, KIND_TREE
from ftoc.robots.tree import IP_HEAD

#: ``--precision``: the C type of every number
PRECISIONS = ("double", "float")
#: the laws the templates express, by kind tag -> file spelling
LAWS = {CTRL_BC: "bc", CTRL_FBCST: "fbcst", CTRL_PROPOSED: "proposed", CTRL_PPC: "ppc"}
#: the robots, by kind tag -> scenario spelling
ROBOTS = {KIND_ARM3: "arm3", KIND_TREE: "urdf"}
#: the files :func:`generate` writes into its folder (with the example and the build)
CODE_FILES = ("ftoc_controller.h", "ftoc_controller.c")
#: floats per joint of the tree kernels' workspace (ftoc.robots.tree._W_STRIDE)
TREE_W_STRIDE = 55


class CodegenError(ScenarioError):
    """A scenario the C generator cannot express, or a bad option.

    A ``ScenarioError`` (hence a ``ValueError``) whose ``key`` is the scenario key at fault
    (``sim.timing``, ``controller.type``, ``robot.type``, ``reference.type``,
    ``funnel.type``, ``sim.delay``) or ``precision``.
    """


@dataclass(frozen=True)
class Field:
    """One member of a generated struct: C type name, shape, and what it holds."""

    name: str
    ctype: str  # "real", "u32", "u64", "int", "uchar" or "model"
    shape: tuple[int, ...] = ()
    note: str = ""


@dataclass
class Generated:
    """What :func:`generate` made: the files' text and the facts a checker needs."""

    files: dict[str, str]
    n: int
    ts: float
    delay: int
    precision: str
    law: str
    robot: str
    needs_velocity: bool
    has_observer: bool
    state_fields: list[Field]
    model_fields: list[Field]
    prepared: Prepared = field(repr=False)


# --- templates --------------------------------------------------------------------------
_BLOCK = re.compile(r"/\*@ (?:block )?(\w+) \*/\n(.*?)/\*@ end \*/\n", re.S)


def template(name: str) -> str:
    """The text of a template file of ``ftoc/codegen/templates``."""
    return resources.files("ftoc.codegen").joinpath("templates").joinpath(name).read_text()


def blocks() -> dict[str, str]:
    """The named blocks of ``templates/controller.c``."""
    return dict(_BLOCK.findall(template("controller.c")))


def fill(text: str, values: dict[str, str]) -> str:
    """``text`` with every ``@NAME@`` replaced by ``values[NAME]`` (each must be given)."""
    def sub(m):
        key = m.group(1)
        if key not in values:
            raise KeyError(f"template placeholder @{key}@ has no value")
        return values[key]

    out = re.sub(r"@([A-Z0-9_]+)@", sub, text)
    return out


# --- number formatting ------------------------------------------------------------------
def literal(x: float, precision: str) -> str:
    """A C literal of exactly the float64 ``x`` (``repr`` round-trips), or its float."""
    x = float(x)
    if math.isnan(x):
        raise ValueError("a constant of the controller is NaN")
    if math.isinf(x):
        return "INFINITY" if x > 0 else "(-INFINITY)"
    s = repr(x)
    if "e" not in s and "." not in s:
        s += ".0"
    if precision == "float":
        s += "f"
    return f"({s})" if s.startswith("-") else s


def array(a, precision: str, *, integer: bool = False, width: int = 4) -> str:
    """A C initialiser ``{...}`` of a 1-D or 2-D array."""
    a = np.asarray(a)
    if a.ndim == 1:
        items = [str(int(v)) if integer else literal(v, precision) for v in a]
        if len(items) <= width:
            return "{" + ", ".join(items) + "}"
        rows = [", ".join(items[i:i + width]) for i in range(0, len(items), width)]
        return "{\n    " + ",\n    ".join(rows) + "\n}"
    return "{" + ", ".join(array(r, precision, integer=integer, width=1 << 30) for r in a) + "}"


def _math_macros(precision: str) -> str:
    fns = ("sin", "cos", "exp", "log", "pow", "sqrt", "fabs", "copysign")
    suffix = "f" if precision == "float" else ""
    lines = [f"#define {f.upper()} {f}{suffix}" for f in fns]
    lines.append("#define ISFINITE(x) isfinite(x)")
    lines.append("/* a literal of the precision */")
    lines.append("#define R(x) x##f" if precision == "float" else "#define R(x) x")
    return "\n".join(lines)


# --- what can be expressed --------------------------------------------------------------
def check_precision(precision: str) -> str:
    if precision not in PRECISIONS:
        raise CodegenError(f"--precision must be 'double' or 'float', got {precision!r}",
                           key="precision")
    return precision


def check_expressible(sc: Scenario) -> None:
    """Refuse (:class:`CodegenError`, naming the key) a scenario the C cannot express."""
    if sc.sim.timing != "sampled":
        raise CodegenError("sim.timing = 'continuous': the generated controller is a sampled "
                           "one; give its period with --sample-period (or sim.timing = "
                           "'sampled' and sim.sample_period in the scenario)", key="sim.timing")
    ck = int(sc.controller.kind)
    if ck not in LAWS or type(sc.controller).__name__ not in ("BC", "FBCST", "Proposed",
                                                               "PPC"):
        raise CodegenError(f"controller.type: the C generator cannot express the law "
                           f"{sc.controller.name!r} (it expresses {', '.join(LAWS.values())})",
                           key="controller.type")
    for key, robot in (("robot.type", sc.robot),):
        if int(robot.kind) not in ROBOTS:
            raise CodegenError(f"{key}: the C generator cannot express the robot "
                               f"{type(robot).__name__} (it expresses the paper's arm "
                               f"'arm3' and URDF robots 'urdf')", key=key)
    if sc.reference.kind != REF_SINES:
        raise CodegenError("reference.type: the C generator expresses a sum of sines "
                           "(reference.type = 'sines'), not a tabulated reference",
                           key="reference.type")
    if sc.funnel.kind != FUNNEL_EXPONENTIAL:
        raise CodegenError("funnel.type: the C generator expresses exponential bounds "
                           "(funnel.type = 'exponential'), not tabulated ones", key="funnel.type")


# --- the emitter ------------------------------------------------------------------------
def _law_constants(ck: int, cp: np.ndarray, n: int, values: dict[str, str], lit: Callable,
                   arr: Callable, b: dict[str, str]) -> str:
    """The control law's constants into ``values``; returns its constants' block."""
    if ck == CTRL_BC:
        part = "consts_bc"
        bv = BC_PARAMS.unpack(n, cp)
        values.update(BC_K1=arr(bv["K1"]), BC_K2=arr(bv["K2"]))
    elif ck == CTRL_PPC:
        part = "consts_ppc"
        pv = PPC_PARAMS.unpack(n, cp)
        values.update(PPC_K1=arr(pv["k1"]), PPC_K2=arr(pv["k2"]),
                      PPC_RHO2_0=arr(pv["rho2_0"]), PPC_RHO2_INF=arr(pv["rho2_inf"]),
                      PPC_L2=arr(pv["l2"]), PPC_GUARD=lit(pv["guard"][0]))
    else:
        part = "consts_fbcst"
        fb = FBCST_PARAMS.unpack(n, cp)
        values.update({k: arr(fb[k]) for k in ("K10", "K11", "K20", "K21")})
        values.update(BETA=arr(fb["beta"]), Z_REG=lit(fb["z_reg"][0]),
                      GUARD=lit(fb["guard"][0]))
        backward = int(fb["alpha_mode"][0]) == ALPHA_BACKWARD
        values["ALPHA_DOT"] = b["alpha_backward" if backward else "alpha_analytic"].rstrip("\n")
    return part


def _observer_constants(m: Any, n: int, values: dict[str, str], parts: list[str],
                        lit: Callable, arr: Callable) -> int | None:
    """The NESO's constants (and its discretisation's) into ``values`` and their blocks into
    ``parts``; returns the discretisation's kind (None: the loop's Euler step)."""
    disc_kind = None
    parts.append("consts_neso")
    ov = NESO_PARAMS.unpack(n, np.asarray(m.obs_p))
    values.update(NESO_GAMMA=arr(ov["gamma"]), NESO_EPS=arr(ov["eps"]),
                  NESO_LAM=arr(ov["lam"]))
    if not m.euler_obs:
        dv = DISC_PARAMS.unpack(n, np.asarray(m.disc_p))
        disc_kind = int(dv["kind"][0])
        rate = int(dv["rate"][0])
        parts.append("consts_disc")
        values.update(DISC_NAME=DISCRETISATIONS[disc_kind], DISC_RATE=str(rate),
                      DISC_H=lit(dv["h"][0]))
        if disc_kind == DISC_ZOH:
            parts.append("consts_zoh")
            phi = np.stack([dv[f"p{r}{c}"] for r in range(3) for c in range(3)], axis=1)
            values.update(ZOH_PHI=arr(phi),
                          ZOH_GW=arr(np.stack([dv[f"gw{r}"] for r in range(3)], axis=1)),
                          ZOH_GY=arr(np.stack([dv[f"gy{r}"] for r in range(3)], axis=1)))
    return disc_kind


def _robot_constants(m: Any, n: int, nk: int, values: dict[str, str], lit: Callable,
                     arr: Callable) -> list[str]:
    """The nominal robot's constants into ``values``; returns its blocks."""
    out: list[str] = []
    nfp = np.asarray(m.nom_fp)
    if nk == KIND_ARM3:
        out.append("consts_arm3")
        values.update(ARM_A=lit(nfp[FP_A]), ARM_B=lit(nfp[FP_B]), ARM_C=lit(nfp[FP_C]),
                      ARM_G2=lit(nfp[FP_G2]), ARM_G3=lit(nfp[FP_G3]))
        out.append("arm3")
    else:
        nip = np.asarray(m.nom_ip)
        out.append("consts_tree")
        values.update(TREE_PARENT=arr(nip[IP_HEAD:IP_HEAD + n], integer=True),
                      TREE_TYPE=arr(nip[IP_HEAD + n:IP_HEAD + 2 * n], integer=True),
                      TREE_FP=arr(nfp))
        out.append("tree")
    return out


def generate(sc: Scenario, *, precision: str = "double", provenance: str = "",
             ) -> Generated:
    """The C99 controller of a sampled scenario (nothing is written: see ``write``).

    Parameters
    ----------
    sc : the scenario; its ``sim.timing`` must be ``"sampled"``.
    precision : ``"double"`` or ``"float"``: the C type of every number.
    provenance : a line naming the ftoc version and commit, for the header's comment.

    Returns
    -------
    Generated
        The files' text (``files``: ``ftoc_controller.h``, ``ftoc_controller.c``) and what a
        checker needs (joints, period, delay, the state's layout, the prepared scenario).

    Raises
    ------
    CodegenError
        (a ``ValueError`` naming the key) For a scenario the generator cannot express or a
        bad ``precision``; the scenario's own validation errors as they are.
    """
    check_precision(precision)
    check_expressible(sc)
    pr = prepare(sc)
    m = pr.model
    n = pr.n
    sub = pr.sub
    if pr.delay_steps % sub != 0:
        raise CodegenError(f"sim.delay = {sc.sim.delay}: the generated controller delays "
                           f"whole samples (ftoc_step returns the command of an earlier "
                           f"call), not {pr.delay_steps} steps of {sub} per sample",
                           key="sim.delay")
    delay = pr.delay_steps // sub
    ts = pr.timebase.ts  # the period the loop steps the observer over (ftoc.engines.native)
    ck = int(m.ctrl_kind)
    law = LAWS[ck]
    nk = int(m.nom_kind)
    robot = ROBOTS[nk]
    has_obs = bool(m.has_obs)
    uses_funnel = ck != CTRL_BC
    needs_velocity = ck != CTRL_PROPOSED

    def lit(x) -> str:
        return literal(x, precision)

    def arr(a, **kw) -> str:
        return array(a, precision, **kw)

    real = "float" if precision == "float" else "double"

    values: dict[str, str] = {
        "FILE": "ftoc_controller.c", "SCENARIO": sc.name, "PRECISION": precision,
        "MATH_MACROS": _math_macros(precision), "N": str(n), "TS": lit(ts),
        "DELAY": f"{delay}u", "NEEDS_VELOCITY": "1" if needs_velocity else "0",
        "LAW_NAME": law, "ROBOT_NAME": robot, "REAL": real, "PROVENANCE": provenance}
    b = blocks()
    parts = ["prelude", "consts_saturation", "consts_reference"]
    # saturation (the plant's vector, UMAX block)
    values["UMAX"] = arr(PLANT_PARAMS.unpack(n, m.plant_p)["umax"])
    # reference: the sum of sines
    K = int(m.ref_ip[IP_TERMS])
    rv = SINES_PARAMS.unpack(n, m.ref_fp, terms=K)
    values.update(REF_TERMS=str(K), REF_OFFSET=arr(rv["offset"]),
                  REF_AMPLITUDE=arr(rv["amplitude"]), REF_OMEGA=arr(rv["omega"]),
                  REF_PHASE=arr(rv["phase"]))
    if uses_funnel:
        parts.append("consts_funnel")
        fv = FUNNEL_PARAMS.unpack(n, m.fun_fp)
        values.update(
            FUN_RHO0=arr(np.stack([fv["rho0_lower"], fv["rho0_upper"]])),
            FUN_RHO_INF=arr(np.stack([fv["rho_inf_lower"], fv["rho_inf_upper"]])),
            FUN_RATE=arr(np.stack([fv["rate_lower"], fv["rate_upper"]])))
    parts.append(_law_constants(ck, np.asarray(m.ctrl_p), n, values, lit, arr, b))
    disc_kind = _observer_constants(m, n, values, parts, lit, arr) if has_obs else None
    parts += _robot_constants(m, n, nk, values, lit, arr)
    parts += ["cholesky", "reference"]
    if uses_funnel:
        parts.append("funnel")
    parts.append({CTRL_BC: "bc", CTRL_PPC: "ppc"}.get(ck, "fbcst"))
    if has_obs:
        parts.append("neso")
        if disc_kind is not None:
            parts += ["disc_model", {DISC_EULER: "disc_euler", DISC_RK4: "disc_rk4",
                                     DISC_ZOH: "disc_zoh"}[disc_kind]]
    parts.append("api")
    values.update(_step_snippets(ck, has_obs, disc_kind is not None, needs_velocity, n))
    state, model = state_fields(n, delay, ck, has_obs, disc_kind is not None, nk == KIND_TREE)
    values["STATE_FIELDS"] = c_fields(state)
    values["MODEL_FIELDS"] = c_fields(model)
    source = "\n".join(fill(b[p], values) for p in parts)
    header = fill(template("header.h"), values)
    files = {"ftoc_controller.h": header, "ftoc_controller.c": source}
    return Generated(files=files, n=n, ts=ts, delay=delay, precision=precision, law=law,
                     robot=robot, needs_velocity=needs_velocity, has_observer=has_obs,
                     state_fields=state, model_fields=model, prepared=pr)


def _step_snippets(ck: int, has_obs: bool, stepped: bool, needs_velocity: bool,
                   n: int) -> dict[str, str]:
    """The law and observer parts of ``ftoc_step`` (ftoc.loop.sample_and_observe)."""
    I4 = "    "
    law = [f"{I4}/* the law: ftoc.controllers.dispatch.control_eval ({LAWS[ck]}) */",
           f"{I4}reference_eval(t, s->ref);"]
    if ck != CTRL_BC:
        law.append(f"{I4}funnel_eval(t, s->bnd);")
    vel = "s->xhat[FTOC_N + i]" if ck == CTRL_PROPOSED else "qd[i]"
    law += [f"{I4}for (i = 0; i < FTOC_N; ++i) {{", f"{I4}    s->v[i] = {vel};", f"{I4}}}"]
    if ck == CTRL_PPC:
        law.append(f"{I4}guarded = ppc_law(s, t, q, ucmd);")
    else:
        law.append(f"{I4}robot_dynamics(&s->model, q, s->v);")
        if ck == CTRL_BC:
            law += [f"{I4}bc_law(s, q, ucmd);", f"{I4}for (i = 0; i < FTOC_N; ++i) {{",
                    f"{I4}    s->z[i] = NAN;", f"{I4}    s->guard[i] = 0;", f"{I4}}}"]
        else:
            law += [f"{I4}guarded = virtual_control(s, t, q);", f"{I4}fbcst_law(s, ucmd);"]
        if ck == CTRL_PROPOSED:  # eq. (34): - M0 x^3 (ftoc.controllers.proposed.proposed_law)
            law += [f"{I4}for (i = 0; i < FTOC_N; ++i) {{",
                    f"{I4}    ftoc_real acc = R(0.0);",
                    f"{I4}    int j;",
                    f"{I4}    for (j = 0; j < FTOC_N; ++j) {{",
                    f"{I4}        acc += s->model.M[i][j] * s->xhat[2 * FTOC_N + j];",
                    f"{I4}    }}", f"{I4}    ucmd[i] -= acc;", f"{I4}}}"]
    obs = []
    if has_obs and not stepped:
        obs += [f"{I4}/* the observer's derivative: ftoc.observers.eso_derivative */",
                f"{I4}if (!eso_derivative(&s->model, q, s->xhat, usat, s->dxh)) {{",
                f"{I4}    return fail(s, FTOC_ERR_SINGULAR, u);", f"{I4}}}"]
    if ck in (CTRL_FBCST, CTRL_PROPOSED):
        obs += [f"{I4}/* commit the backward-difference memory of alpha1 */",
                f"{I4}for (i = 0; i < FTOC_N + 1; ++i) {{",
                f"{I4}    s->mem[0][i] = s->mem[1][i];", f"{I4}}}"]
    if has_obs:
        if stepped:
            obs += [f"{I4}/* the observer over the sample: ftoc.discrete.neso_step */",
                    f"{I4}if (!neso_step(s, q, usat)) {{",
                    f"{I4}    return fail(s, FTOC_ERR_SINGULAR, u);", f"{I4}}}"]
        else:
            obs += [f"{I4}/* one forward-Euler step over the sample: "
                    f"ftoc.loop.observer_step */",
                    f"{I4}for (i = 0; i < 3 * FTOC_N; ++i) {{",
                    f"{I4}    s->xhat[i] += FTOC_TS * s->dxh[i];", f"{I4}}}"]
        obs += [f"{I4}for (i = 0; i < 3 * FTOC_N; ++i) {{",
                f"{I4}    if (!ISFINITE(s->xhat[i])) {{",
                f"{I4}        return fail(s, FTOC_ERR_NONFINITE, u);", f"{I4}    }}", f"{I4}}}"]
    reset = []
    if has_obs:
        reset += [f"{I4}{{", f"{I4}    int i;", f"{I4}    for (i = 0; i < FTOC_N; ++i) {{",
                  f"{I4}        s->xhat[i] = q0[i]; /* the NESO starts at (q0, 0, 0) */",
                  f"{I4}    }}", f"{I4}}}"]
    else:
        reset.append(f"{I4}(void)q0; /* a full-state law keeps no state of q0 */")
    if ck in (CTRL_FBCST, CTRL_PROPOSED):
        reset.append(f"{I4}s->mem[0][0] = -INFINITY; /* no previous alpha1 */")
    if needs_velocity:
        check = [f"{I4}if (qd == NULL) {{", f"{I4}    return 0;", f"{I4}}}"]
        qd_check = " || !ISFINITE(qd[i])"
    else:
        check = [f"{I4}(void)qd; /* output feedback: the velocity is the NESO's */"]
        qd_check = ""
    return {"LAW": "\n".join(law), "OBSERVE": "\n".join(obs), "RESET": "\n".join(reset),
            "INPUT_CHECK": "\n".join(check), "QD_CHECK": qd_check}


def state_fields(n: int, delay: int, ck: int, has_obs: bool, stepped: bool, tree: bool
                 ) -> tuple[list[Field], list[Field]]:
    """The members of ``ftoc_state`` and ``ftoc_model_work``, in order."""
    F = Field
    st = [F("magic", "u32", (), "scratch: FTOC_MAGIC once reset"),
          F("status", "int", (), "read: 0, or the error that stopped the controller"),
          F("steps", "u64", (), "read: successful calls since the reset"),
          F("guarded_steps", "u64", (), "read: calls whose guard acted")]
    if has_obs:
        st.append(F("xhat", "real", (3 * n,), "read: the NESO state [x^1, x^2, x^3]"))
    st += [F("u_cmd", "real", (n,), "read: the last command output, before saturation"),
           F("u", "real", (n,), "read: the last command output (saturated)"),
           F("z", "real", (n,), "read: transformed errors z (eq. 11; PPC: T(xi1); BC: NaN)"),
           F("alpha1", "real", (n,), "read: the virtual control (eq. 29)"),
           F("guard", "uchar", (n,), "read: 1 where the last call's guard acted")]
    st += [F("uq", "real", (delay + 1, n), "commands in flight (raw)"),
           F("sq", "real", (delay + 1, n), "commands in flight (saturated)")]
    if ck in (CTRL_FBCST, CTRL_PROPOSED):
        st.append(F("mem", "real", (2, n + 1), "(t, alpha1) of the last call and this one"))
    st.append(F("ref", "real", (4, n), "scratch: xd and its derivatives"))
    if ck != CTRL_BC:
        st.append(F("bnd", "real", (6, n), "scratch: the bounds and their derivatives"))
    st.append(F("v", "real", (n,), "scratch: the velocity the law uses"))
    if ck in (CTRL_FBCST, CTRL_PROPOSED):
        st.append(F("phi", "real", (n,), "scratch: Phi of eq. (14)"))
    if ck != CTRL_PPC:
        st.append(F("alphad", "real", (n,), "scratch: alpha1' (eq. 30)"))
    if has_obs:
        st.append(F("dxh", "real", (3 * n,), "scratch: the observer's derivative"))
        if stepped:
            st += [F("ov", "real", (n,), "scratch: x^2 of a substep"),
                   F("ow", "real", (5, 3 * n), "scratch: the observer step's stages")]
    st.append(F("model", "model", (), "scratch: the nominal model"))
    mo = [F("M", "real", (n, n), "M0"), F("C", "real", (n, n), "C0"), F("G", "real", (n,), "G0"),
          F("L", "real", (n, n), "Cholesky factor"), F("rhs", "real", (n,), ""),
          F("acc", "real", (n,), "")]
    if tree:
        mo.append(F("tree", "real", (TREE_W_STRIDE * n,), "the tree kernels' workspace"))
    return st, mo


_CTYPES_C = {"u32": "uint32_t", "u64": "uint64_t", "int": "int", "uchar": "unsigned char",
             "model": "ftoc_model_work"}


def c_fields(fields: list[Field]) -> str:
    """The C member declarations of ``fields``."""
    lines = []
    for f in fields:
        ct = "ftoc_real" if f.ctype == "real" else _CTYPES_C[f.ctype]
        dims = "".join(f"[{d}]" for d in f.shape)
        note = f" /* {f.note} */" if f.note else ""
        lines.append(f"    {ct} {f.name}{dims};{note}")
    return "\n".join(lines)
