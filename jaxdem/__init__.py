"""jaxdem: differentiable DEM (and FEM) for dry and wet granular media in JAX.

Importing `jaxdem` is light: jax-md, h5py and matplotlib load only when the modules needing them
are used. SI units everywhere.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "Params": "params", "make_params": "params", "MATERIALS": "params", "PARAM_UNITS": "params",
    "State": "state", "Config": "state", "Status": "state", "make_state": "state",
    "make_walls": "walls", "Walls": "walls",
    "run": "simulate", "rollout": "simulate", "step": "simulate", "resolve_params": "simulate",
    "default_time_step": "simulate", "critical_time_step": "simulate", "kinetic_energy": "simulate",
    "translational_kinetic_energy": "simulate",
    "SimulationError": "loop", "carry_history": "transfer", "Field": "experiment", "Run": "experiment",
    "Phase": "experiment",
}
_SUBMODULES = {"contact", "params", "state", "walls", "neighbors", "forces", "integrate", "simulate",
               "packing", "io", "measure", "scenarios", "cli", "batch", "bench", "fem", "coupling",
               "shpb_analysis", "calibrate", "experiment", "loop", "transfer", "hopkinson", "checkpoint"}

__all__ = sorted(_LAZY) + ["enable_float64", "__version__"]


def enable_float64() -> None:
    """Switch JAX to 64-bit mode (needed for Config dtype 'float64'); call before building arrays."""
    import jax

    jax.config.update("jax_enable_x64", True)


def __getattr__(name):
    if name in _LAZY:
        mod = importlib.import_module(f".{_LAZY[name]}", __name__)
        return getattr(mod, name)
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'jaxdem' has no attribute {name!r}")
