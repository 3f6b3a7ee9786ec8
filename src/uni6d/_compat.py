"""The import paths that the restructure of 0.2 moved, kept working for one release.

An old module path is the new module itself (:func:`alias_module`); a name that moved out of a
module that stays is looked up in its new module (:func:`moved_names`). Either way a
``DeprecationWarning`` names the new path. Everything here goes in the release after.
"""

from __future__ import annotations

import importlib
import sys
import warnings
from collections.abc import Callable, Mapping
from types import ModuleType

__all__ = ["alias_module", "moved_names"]


def _warn(old: str, new: str, stacklevel: int) -> None:
    warnings.warn(
        f"{old} moved to {new}; the old path is removed in the next release", DeprecationWarning, stacklevel=stacklevel
    )


def alias_module(old: str, new: str) -> ModuleType:
    """Called by the stub at the old path ``old``: warn, import ``new`` and make ``old`` that
    module (``sys.modules``), so attributes, private names and monkeypatching all reach it."""
    _warn(old, new, stacklevel=4)
    module = importlib.import_module(new)
    sys.modules[old] = module
    return module


def moved_names(module: str, moved: Mapping[str, str]) -> Callable[[str], object]:
    """A module ``__getattr__`` for the names of ``module`` that moved: ``{name: new module}``."""

    def __getattr__(name: str) -> object:
        target = moved.get(name)
        if target is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        _warn(f"{module}.{name}", f"{target}.{name}", stacklevel=3)
        return getattr(importlib.import_module(target), name)

    return __getattr__
