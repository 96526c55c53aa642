"""The paper's experiments as scenarios (built on the engine; the engine never imports these)."""

from . import column

SCENARIOS = {"column": column}

__all__ = ["column", "SCENARIOS"]
