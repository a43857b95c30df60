"""The controller registry and the dispatch kernel the compiled loop calls.

Every controller configuration compiles to ``(kind, params)``: its ``kind`` tag and a flat
parameter vector laid out by its module's :class:`~ftoc.layout.Layout`.  One kernel,
:func:`control_eval`, branches on the kind, so that one compiled loop serves every law; the
loop carries the kind as a :class:`ftoc._jit.Kind`, so that each law's loop is compiled (and
cached) with its own branch only.

Adding a controller (docs/design.md): its module (configuration + law kernel), one entry in
:data:`CONTROLLERS` and one branch in :func:`control_eval`.
"""

from __future__ import annotations

import numpy as np

from ftoc._jit import kernel_inline, static_kind
from ftoc.controllers.bc import BC, CTRL_BC, bc_law
from ftoc.controllers.fbcst import CTRL_FBCST, FBCST, fbcst_law, virtual_control
from ftoc.controllers.ppc import CTRL_PPC, PPC, ppc_law
from ftoc.controllers.proposed import CTRL_PROPOSED, Proposed, proposed_law
from ftoc.robots.model import robot_dynamics

Controller = BC | FBCST | Proposed | PPC

#: file spelling of each controller type -> its configuration class
CONTROLLERS: dict[str, type[Controller]] = {"bc": BC, "fbcst": FBCST, "proposed": Proposed,
                                            "ppc": PPC}


@static_kind
@kernel_inline
def control_eval(ck, cp, t, y, qdm, xh, mem, ref, bnd, nk, nip, nfp, M0, C0, G0, v,
                 z, phi, alpha, alphad, gflag, u):  # pragma: no cover - compiled
    """Evaluate controller ``ck`` at time t: torque into u. Returns the guarded-joint count.

    Leaves M0(y), C0(y, v), G0(y) of the nominal model in their buffers (the observer reuses
    them), with v the velocity the law uses (measured, or the NESO's x2^).  Given a
    :class:`ftoc._jit.Kind` (``LoopModel.ctrl_kind``), compiled code gets the branch of that
    controller only (:func:`ftoc._jit.static_kind`).
    """
    n = y.shape[0]
    if ck == CTRL_PPC:  # model-free: no nominal dynamics
        for i in range(n):
            v[i] = qdm[i]
        return ppc_law(cp, t, y, v, ref, bnd, z, alpha, gflag, u)
    for i in range(n):
        v[i] = xh[n + i] if ck == CTRL_PROPOSED else qdm[i]
    robot_dynamics(nk, nip, nfp, y, v, M0, C0, G0)
    if ck == CTRL_BC:
        bc_law(cp, y, v, ref, M0, C0, G0, alpha, alphad, u)
        for i in range(n):
            z[i] = np.nan
            gflag[i] = False
        return 0
    guarded = virtual_control(cp, t, y, v, ref, bnd, mem, z, phi, alpha, alphad, gflag)
    if ck == CTRL_FBCST:
        fbcst_law(cp, v, z, phi, alpha, alphad, M0, C0, G0, u)
    else:
        proposed_law(cp, xh, v, z, phi, alpha, alphad, M0, C0, G0, u)
    return guarded
