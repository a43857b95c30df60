"""Controllers: backstepping baseline (BC), FBCST (eqs. 29-30), proposed (eqs. 33-34)."""

from ftoc.controllers.base import BC, FBCST, Controller, Proposed

__all__ = ["BC", "FBCST", "Controller", "Proposed"]
