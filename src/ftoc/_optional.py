"""Optional dependencies, imported lazily, with an error naming the extra to install.

Every optional dependency (Pinocchio, MuJoCo, Dask, optuna, pandas, xarray, ...) is imported
through :func:`require`, in exactly one module of ftoc each.
"""

from __future__ import annotations

import importlib
from types import ModuleType


class MissingExtra(ImportError):
    """An optional dependency is not installed; the message says which extra brings it."""


def require(module: str, extra: str, feature: str | None = None) -> ModuleType:
    """Import ``module``, or raise :class:`MissingExtra` naming ``pip install 'ftoc[extra]'``.

    Parameters
    ----------
    module : the module to import (``"mujoco"``, ``"pinocchio"``, ``"distributed"``, ...).
    extra : the ftoc extra that installs it (``"mujoco"``, ``"urdf"``, ``"studies"``, ...).
    feature : what needs it, for the message (default: the module's name).
    """
    try:
        return importlib.import_module(module)
    except ImportError as err:
        what = feature or module
        raise MissingExtra(f"{what} needs the optional package {module!r}, which is not "
                           f"installed: pip install 'ftoc[{extra}]'") from err
