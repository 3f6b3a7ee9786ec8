"""The import paths that the restructure of 0.2 moved, kept working for one release.

A moved module's old path is an alias of the new module (:func:`install_module_aliases`, set up
by ``uni6d/__init__.py``, so no stub file stands at the old path); a name that moved out of a
module that stays is looked up in its new module (:func:`moved_names`). Either way a
``DeprecationWarning`` names the new path. Everything here goes in the release after.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings
from collections.abc import Callable, Mapping
from types import ModuleType

__all__ = ["MOVED_MODULES", "install_module_aliases", "moved_names"]

MOVED_MODULES = {
    "uni6d.cli": "uni6d.apps.cli",
    "uni6d.pipeline_demo": "uni6d.apps.demo",
    "uni6d.demo": "uni6d.apps.geometry_demo",
    "uni6d.predict": "uni6d.apps.predict",
    "uni6d.streams": "uni6d.apps.streams",
    "uni6d.benchmark": "uni6d.apps.benchmark",
    "uni6d.estimator": "uni6d.inference.estimator",
    "uni6d.export_onnx": "uni6d.inference.onnx",
}
"""Old module path -> new module path (0.2)."""


def _warn(old: str, new: str, stacklevel: int) -> None:
    warnings.warn(
        f"{old} moved to {new}; the old path is removed in the next release", DeprecationWarning, stacklevel=stacklevel
    )


class _ModuleAliases(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds the old paths of :data:`MOVED_MODULES`; importing one gives the new module itself, so
    attributes, private names and monkeypatching all reach it."""

    def __init__(self, aliases: Mapping[str, str]) -> None:
        self.aliases = dict(aliases)
        self._spec_of: dict[str, object] = {}

    def find_spec(self, name: str, path=None, target=None):
        if name not in self.aliases:
            return None
        return importlib.util.spec_from_loader(name, self)

    def create_module(self, spec) -> ModuleType:
        new = self.aliases[spec.name]
        _warn(spec.name, new, stacklevel=6)
        module = importlib.import_module(new)
        self._spec_of[spec.name] = module.__spec__  # importlib sets __spec__ to the alias's: restored below
        return module

    def exec_module(self, module: ModuleType) -> None:
        module.__spec__ = self._spec_of.pop(module.__spec__.name)

    def get_code(self, name: str):
        """``python -m OLD`` runs the new module as ``__main__``."""
        new = self.aliases[name]
        _warn(name, new, stacklevel=2)
        return compile(f"import runpy\nrunpy.run_module({new!r}, run_name='__main__', alter_sys=True)\n", name, "exec")

    def is_package(self, name: str) -> bool:
        return False


def install_module_aliases() -> None:
    """Make the old module paths of :data:`MOVED_MODULES` importable (once per process)."""
    if not any(isinstance(f, _ModuleAliases) for f in sys.meta_path):
        sys.meta_path.append(_ModuleAliases(MOVED_MODULES))


def moved_names(module: str, moved: Mapping[str, str]) -> Callable[[str], object]:
    """A module ``__getattr__`` for the names of ``module`` that moved: ``{name: new module}``."""

    def __getattr__(name: str) -> object:
        target = moved.get(name)
        if target is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        _warn(f"{module}.{name}", f"{target}.{name}", stacklevel=3)
        return getattr(importlib.import_module(target), name)

    return __getattr__
