"""The paper's experiments as scenarios (declarations on `jaxdem.experiment`; the engine never
imports these).

A scenario is a module of this package with a `FIELDS` table and a `run_<module name>(out, scale,
seed, dtype, progress, **overrides)` function; `available()` finds them, so a new experiment is
one new module (docs/scenarios.md §11).
"""

from __future__ import annotations

import importlib
import pkgutil

__all__ = ["available", "load"]


def available() -> list[str]:
    """Names of the scenario modules of this package (those with FIELDS and run_<name>), sorted."""
    names = []
    for info in pkgutil.iter_modules(__path__):
        mod = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(mod, "FIELDS") and callable(vars(mod).get(f"run_{info.name}")):
            names.append(info.name)
    return sorted(names)


def load(name: str):
    """The scenario module `name` (`ValueError` naming the known ones if there is none)."""
    if name not in available():
        raise ValueError(f"Unknown scenario {name!r}; known: {available()}")
    return importlib.import_module(f"{__name__}.{name}")
