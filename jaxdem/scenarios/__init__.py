"""The paper's experiments as scenarios (built on the engine; the engine never imports these)."""

from . import column, drop, slump

SCENARIOS = {"column": column, "drop": drop, "slump": slump}

__all__ = ["column", "drop", "slump", "SCENARIOS"]
