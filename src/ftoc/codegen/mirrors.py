"""Which kernel each C function of ``templates/controller.c`` mirrors, and the fingerprint
of each kernel's code when its mirror was last compared with it.

The generated C is hand-written beside the kernels (docs/design.md, "Generated C: one source
of truth").  Two checks keep the two sides together:

* the equivalence tests (tests/test_codegen.py) replay sampled runs through the C, sample by
  sample, and fail on any difference in the branches they run;
* :data:`FINGERPRINTS` records a hash of each mirrored kernel's code (its abstract syntax
  tree without docstring and decorators: comments and docstrings may change freely).  A
  test recomputes them and fails, naming the kernel and its C function, when a kernel's code
  changed: a branch no equivalence test runs (an option nobody uses yet) cannot drift
  silently.  After updating the C mirror and running the equivalence tests, update the
  fingerprint (``python -m ftoc.codegen.mirrors`` prints the current table).
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import inspect

#: kernel (``module:function``) -> its C mirror in templates/controller.c
MIRRORS = {
    "ftoc.robots.elbow:arm3_dynamics": "robot_dynamics (block arm3)",
    "ftoc.robots.elbow:_arm3_mcg": "robot_dynamics (block arm3)",
    "ftoc.robots.tree:_tree_fk": "tree_fk",
    "ftoc.robots.tree:_tree_mcg": "tree_mcg",
    "ftoc.robots.tree:tree_dynamics": "robot_dynamics (block tree)",
    "ftoc.robots.model:cholesky_solve": "cholesky_solve",
    "ftoc.robots.model:_cholesky_solve_n": "cholesky_solve",
    "ftoc.reference:reference_eval": "reference_eval",
    "ftoc.funnel:funnel_eval": "funnel_eval",
    "ftoc.funnel:transform": "transform",
    "ftoc.funnel:guard_error": "guard_error",
    "ftoc.controllers.fbcst:spow": "spow",
    "ftoc.controllers.fbcst:virtual_control": "virtual_control, alpha_analytic, "
                                              "alpha_backward",
    "ftoc.controllers.fbcst:fbcst_law": "fbcst_law",
    "ftoc.controllers.bc:bc_law": "bc_law",
    "ftoc.controllers.ppc:log_transform": "log_transform",
    "ftoc.controllers.ppc:_guard": "ppc_guard",
    "ftoc.controllers.ppc:ppc_law": "ppc_law",
    "ftoc.controllers.proposed:proposed_law": "the - M0 x^3 loop of ftoc_step (emit.py)",
    "ftoc.controllers.dispatch:control_eval": "the law part of ftoc_step (emit.py)",
    "ftoc.observers:g_fal": "g_fal",
    "ftoc.observers:eso_derivative": "eso_derivative",
    "ftoc.discrete:_model": "disc_model",
    "ftoc.discrete:_joint_rhs": "joint_rhs",
    "ftoc.discrete:neso_step": "neso_step (blocks disc_euler, disc_rk4, disc_zoh)",
    "ftoc.plant:saturate": "the saturation loop of ftoc_step",
    "ftoc.loop:control_at": "ftoc_step",
    "ftoc.loop:sample_controller": "ftoc_step",
    "ftoc.loop:observer_step": "the observer part of ftoc_step (emit.py)",
    "ftoc.loop:sample_and_observe": "ftoc_step",
}

#: kernel -> :func:`fingerprint` of its code when the C mirror was last checked against it
FINGERPRINTS = {
    "ftoc.robots.elbow:arm3_dynamics": "49241047df93416d",
    "ftoc.robots.elbow:_arm3_mcg": "8651135122595ef6",
    "ftoc.robots.tree:_tree_fk": "e58b5289ed0a9172",
    "ftoc.robots.tree:_tree_mcg": "f6fe639f5c8a9a9d",
    "ftoc.robots.tree:tree_dynamics": "03221cbc9fb1e440",
    "ftoc.robots.model:cholesky_solve": "0d5d2ac22644aa9f",
    "ftoc.robots.model:_cholesky_solve_n": "8f4f487b05106139",
    "ftoc.reference:reference_eval": "1fb2f3bc5f1750bb",
    "ftoc.funnel:funnel_eval": "436b6dbadff1a22f",
    "ftoc.funnel:transform": "426e65068487f101",
    "ftoc.funnel:guard_error": "dfe53e4564223bb7",
    "ftoc.controllers.fbcst:spow": "2030dbfd080f7998",
    "ftoc.controllers.fbcst:virtual_control": "6da578952e057e26",
    "ftoc.controllers.fbcst:fbcst_law": "d937e368bd7ab038",
    "ftoc.controllers.bc:bc_law": "ec339eb32cbf2cf6",
    "ftoc.controllers.ppc:log_transform": "9ad7d691b2f067b5",
    "ftoc.controllers.ppc:_guard": "7ab5d36d512aa384",
    "ftoc.controllers.ppc:ppc_law": "0d96ac3e47eed872",
    "ftoc.controllers.proposed:proposed_law": "5383041ea074b925",
    "ftoc.controllers.dispatch:control_eval": "31e683aacacf64cd",
    "ftoc.observers:g_fal": "7bb4b3b52fd8dd5e",
    "ftoc.observers:eso_derivative": "50f3d08d444aa0cc",
    "ftoc.discrete:_model": "50133c42f7141f7c",
    "ftoc.discrete:_joint_rhs": "cb01f6f293f8ff12",
    "ftoc.discrete:neso_step": "1cf9613c9cbd9043",
    "ftoc.plant:saturate": "c0f39f37b6fa5934",
    "ftoc.loop:control_at": "3fad7793283e41e9",
    "ftoc.loop:sample_controller": "4ec2f8ca8f1563ae",
    "ftoc.loop:observer_step": "fb35e947bd709935",
    "ftoc.loop:sample_and_observe": "315af346c42f4d2b",
}


def fingerprint(kernel: str) -> str:
    """A hash of the code of ``kernel`` (``module:function``): its syntax tree without the
    docstring and the decorators."""
    mod_name, fn_name = kernel.split(":")
    mod = importlib.import_module(mod_name)
    tree = ast.parse(inspect.getsource(mod))
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name == fn_name:
            node.decorator_list = []
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                node.body = body[1:]
            text = ast.dump(node, annotate_fields=True, include_attributes=False)
            return hashlib.sha256(text.encode()).hexdigest()[:16]
    raise LookupError(f"no function {fn_name} in {mod_name}")


def changed() -> list[str]:
    """The mirrored kernels whose code differs from its fingerprint (or has none)."""
    return [k for k in MIRRORS if FINGERPRINTS.get(k) != fingerprint(k)]


if __name__ == "__main__":  # print the current table
    for k in MIRRORS:
        print(f'    "{k}": "{fingerprint(k)}",')
