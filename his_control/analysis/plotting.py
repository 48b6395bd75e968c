"""Plots are files: pyplot on the Agg backend (no display needed), imported on first use so
the tools that plot nothing never load matplotlib."""
from __future__ import annotations

from types import ModuleType


def pyplot() -> ModuleType:
    """``matplotlib.pyplot`` with the Agg backend selected."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt
