"""Analysis: linearisation to python-control and operating-point (trim) search.

The names are imported on first use (python-control and scipy load then, not when a module
of this package is imported for one helper).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from blocksim.analysis.linearize import IOMap, linearize
    from blocksim.analysis.trim import OperatingPoint, find_operating_point

_WHERE = {"IOMap": "blocksim.analysis.linearize", "linearize": "blocksim.analysis.linearize",
          "OperatingPoint": "blocksim.analysis.trim",
          "find_operating_point": "blocksim.analysis.trim"}


def __getattr__(name: str) -> Any:
    """The public names, imported from their modules on first use."""
    if name not in _WHERE:
        raise AttributeError(f"module 'blocksim.analysis' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value
    return value


__all__ = ["IOMap", "OperatingPoint", "find_operating_point", "linearize"]
