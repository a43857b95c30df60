"""What the controller configurations share: gain types and their plain (JSON) form."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ftoc.checks import vector
from ftoc.schema import Table, field_names, read_fields

__all__ = ["Gain", "LawConfig", "plain", "vector"]

#: a per-joint gain: a scalar, a length-n vector or a diagonal n x n matrix
Gain = float | Sequence[float] | Sequence[Sequence[float]]


def plain(v):
    """A gain as a float or a (nested) list, for files."""
    a = np.asarray(v, dtype=float)
    return float(a) if a.ndim == 0 else a.tolist()


class LawConfig:
    """What every controller configuration answers, with the common answers.

    A law without states of its own that reads the funnel and has no observer; override
    where a law differs (BC ignores the funnel; the proposed controller has the NESO).
    """

    @classmethod
    def from_dict(cls, d: Mapping | Table, base: Any = None) -> Any:
        """The ``[controller]`` table of this law (the inverse of ``to_dict``): ``type`` and
        the law's fields, each read by its declared type (``Gain``: a scalar, a vector or a
        diagonal matrix; ``float``; ``str``); the fields the table omits are ``base``'s
        (default: the class defaults).  Value ranges are :meth:`validate`'s."""
        t = Table(d, "controller").only(("type", *field_names(cls)))
        return dataclasses.replace(cls() if base is None else base,  # type: ignore[type-var]
                                   **read_fields(t, cls))

    def validate(self, n: int) -> None:
        """Check the parameters for ``n`` joints (``ScenarioError`` naming
        ``controller.<key>``), without compiling them (each law overrides this; the
        fallback checks by compiling)."""
        self.compile(n)  # type: ignore[attr-defined]

    def state_size(self, n: int) -> int:
        """Integrated controller states (the observer's) for ``n`` joints."""
        return 0

    def check_initial(self, q0, qd0, ref0, bnd0) -> None:
        """Refuse (``ValueError`` naming the key) an initial state the law cannot start from.

        ``q0, qd0`` (n,): the initial state; ``ref0`` (4, n): xd and its derivatives at
        t = 0; ``bnd0`` (6, n): the bounds (el, el', el'', eu, eu', eu'') at t = 0, which
        the error already lies strictly inside.  Most laws need nothing more.
        """

    @property
    def uses_funnel(self) -> bool:
        """The law reads the bounds (their guarded evaluations are then counted)."""
        return True

    @property
    def has_observer(self) -> bool:
        """The law runs an observer (``observer_params`` gives its parameter vector)."""
        return False
