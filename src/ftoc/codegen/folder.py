"""The folder ``ftoc codegen`` writes: the controller, the example loop, its Makefile, a README.

:func:`write` checks the folder first (:func:`check_out`), then writes each file atomically
(:func:`ftoc._files.atomic_write`); files of other names already in the folder are left
alone, those of ours are replaced.
"""

from __future__ import annotations

import json
import os
import shlex
from pathlib import Path

import numpy as np

from ftoc._files import atomic_write, json_safe
from ftoc.codegen.emit import Generated, array, fill, template
from ftoc.config import Scenario
from ftoc.errors import OutputError
from ftoc.plant import PLANT_PARAMS

#: every file :func:`write` writes
FILES = ("ftoc_controller.h", "ftoc_controller.c", "example_main.c", "Makefile", "README.md",
         "codegen.json")


def check_out(out) -> Path:
    """The folder ``out`` as an absolute path, or an :class:`OutputError` naming it: not an
    empty path, not a file, not below a file."""
    text = os.fspath(out)
    if not str(text).strip():
        raise OutputError("--out must name a folder, got an empty path", path=text)
    target = Path(os.path.abspath(text))
    if target.exists() and not target.is_dir():
        raise OutputError(f"--out {text}: exists and is not a folder", path=text)
    anc = target
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise OutputError(f"--out {text}: {anc} is a file, not a folder", path=text)
    if not os.access(anc, os.W_OK):
        raise OutputError(f"--out {text}: {anc} is not writable", path=text)
    return target


def _observer(sc: Scenario, gen: Generated) -> str:
    if not gen.has_observer:
        return "none (full-state feedback: the measured velocity qd is used)"
    obs = sc.controller.observer  # type: ignore[union-attr]  # (has_observer: the NESO)
    return (f"NESO (eqs. 17-18), gamma {obs.gamma}, eps {obs.eps}, lambda {obs.lam}; "
            f"{obs.discretisation}, {obs.rate} substep(s) per sample")


_LAW_LONG = {"bc": "BC, the backstepping baseline (Section IV.B)",
             "fbcst": "FBCST, eqs. (29)-(30) (full state)",
             "proposed": "the proposed output-feedback law, eqs. (33)-(34), with the NESO",
             "ppc": "PPC (Bechlioulis and Rovithakis, 2014; full state)"}


def write(gen: Generated, sc: Scenario, out, *, command_line: list[str] | None = None,
          provenance: dict | None = None, verified: str = "") -> Path:
    """Write the folder of generated code: the controller, the example loop, the Makefile,
    the README and ``codegen.json``.

    Parameters
    ----------
    gen : what ``generate`` made of ``sc``.
    sc : the scenario (named in the README; its ``initial.q0`` starts the example).
    out : the folder (created if needed; our files in it are replaced atomically, others are
        left alone).
    command_line : the command that made the code, for the README.
    provenance : ``ftoc.provenance.provenance()`` (version and commit), for the README.
    verified : a paragraph on the verification, for the README.

    Returns
    -------
    Path
        The folder, absolute.

    Raises
    ------
    OutputError
        (a ``ValueError``) If ``out`` is a file, below a file, or not writable.
    """
    target = check_out(out)
    prov = provenance or {}
    commit = prov.get("git_commit") or "unknown (not a git checkout)"
    if prov.get("git_dirty"):
        commit += " with uncommitted changes under src"
    cmd = " ".join(shlex.quote(a) for a in (command_line or ["ftoc", "codegen", sc.name]))
    check_cmd = cmd if "--check" in (command_line or []) else f"{cmd} --check"
    umax = np.unique(PLANT_PARAMS.unpack(gen.n, np.asarray(gen.prepared.model.plant_p))["umax"])
    import ctypes

    from ftoc.codegen.build import struct_type

    real = ctypes.c_float if gen.precision == "float" else ctypes.c_double
    size = ctypes.sizeof(struct_type("s", gen.state_fields, real,
                                     struct_type("m", gen.model_fields, real)))
    values = {
        "SCENARIO": sc.name, "VERSION": str(prov.get("ftoc", "?")), "COMMIT": commit,
        "COMMAND": cmd, "CHECK_COMMAND": check_cmd, "LAW_LONG": _LAW_LONG[gen.law],
        "ROBOT_LONG": ("the paper's 3-DOF arm (closed form)" if gen.robot == "arm3" else
                       "a URDF robot (kinematic tree)"),
        "N": str(gen.n), "TS": repr(gen.ts), "OBSERVER": _observer(sc, gen),
        "DELAY": str(gen.delay), "UMAX": ", ".join(f"{u:g}" for u in umax),
        "PRECISION": gen.precision, "STATE_BYTES": str(size),
        "QD_ARG": "qd" if gen.needs_velocity else "NULL",
        "VERIFIED": verified or "Not verified by the command that wrote it.",
        "Q0": array(np.asarray(sc.q0, dtype=float), gen.precision)}
    files = dict(gen.files)
    files["example_main.c"] = fill(template("example_main.c"), values)
    files["Makefile"] = fill(template("Makefile"), values)
    files["README.md"] = fill(template("README.md"), values)
    record = {"scenario": sc.to_dict(), "precision": gen.precision, "law": gen.law,
              "robot": gen.robot, "n": gen.n, "sample_period": gen.ts, "delay": gen.delay,
              "command_line": command_line, "provenance": prov}
    files["codegen.json"] = json.dumps(json_safe(record), indent=2) + "\n"
    for name in FILES:
        atomic_write(target / name, files[name].encode())
    return target
