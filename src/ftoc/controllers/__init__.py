"""Controllers: backstepping baseline (BC), FBCST (eqs. 29-30), proposed (eqs. 33-34), and the
low-complexity prescribed-performance controller (PPC) of Bechlioulis and Rovithakis (2014)."""

from ftoc.controllers.bc import BC
from ftoc.controllers.dispatch import CONTROLLERS, Controller
from ftoc.controllers.fbcst import FBCST
from ftoc.controllers.ppc import PPC
from ftoc.controllers.proposed import Proposed

__all__ = ["BC", "CONTROLLERS", "FBCST", "PPC", "Controller", "Proposed"]
