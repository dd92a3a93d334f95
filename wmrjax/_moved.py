"""Import paths of the flat layout before 0.2, kept one release: ``import wmrjax.dynamics``
gives :mod:`wmrjax.plant.dynamics` (the same module object) with a ``DeprecationWarning``.

A finder on ``sys.meta_path`` answers only for the names in :data:`MOVED`; it imports the
new module and hands that very module back, so classes and functions keep one identity
whichever path imported them.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType
from typing import Any

#: old module -> new module.
MOVED: dict[str, str] = {
    "wmrjax.params": "wmrjax.plant.params",
    "wmrjax.dynamics": "wmrjax.plant.dynamics",
    "wmrjax.reference": "wmrjax.plant.reference",
    "wmrjax.rollout": "wmrjax.sim.rollout",
    "wmrjax.trajectory": "wmrjax.sim.trajectory",
    "wmrjax.running": "wmrjax.sim.running",
    "wmrjax.scenarios": "wmrjax.uncertainty.scenarios",
    "wmrjax.streams": "wmrjax.uncertainty.streams",
    "wmrjax.ensemble": "wmrjax.montecarlo.ensemble",
    "wmrjax.metrics": "wmrjax.analysis.metrics",
    "wmrjax.objective": "wmrjax.tune.cost",
    "wmrjax.gain_space": "wmrjax.tune.gain_space",
    "wmrjax.gains_io": "wmrjax.io.gains",
    "wmrjax.cache": "wmrjax.runtime.cache",
    "wmrjax.cpu_codegen": "wmrjax.runtime.cpu_codegen",
    "wmrjax.sharding": "wmrjax.runtime.sharding",
    "wmrjax.distributed": "wmrjax.runtime.distributed",
}


class _MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def __init__(self) -> None:
        self.specs: dict[str, Any] = {}

    def find_spec(self, fullname: str, path: Any, target: Any = None) -> Any:
        if fullname not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec: Any) -> ModuleType:
        new = MOVED[spec.name]
        warnings.warn(f"{spec.name} has moved to {new}; the old path goes in the next "
                      "release", DeprecationWarning, stacklevel=2)
        module = importlib.import_module(new)
        self.specs[new] = module.__spec__
        return module

    def exec_module(self, module: ModuleType) -> None:
        # The import system set __spec__ to the alias's spec: give the module its own back.
        module.__spec__ = self.specs[module.__name__]


def install() -> None:
    """Put the finder on ``sys.meta_path`` once."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
