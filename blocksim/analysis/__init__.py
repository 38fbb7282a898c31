"""Analysis: linearisation to python-control and operating-point (trim) search.

The public names are bound here when the package is imported. Their modules import
python-control and scipy only inside the functions that need them, so importing this package
(as :mod:`blocksim.run.simulate` does for the solvers' Jacobian) loads neither. The names are
bound eagerly, not on first use, because importing the submodule
:mod:`blocksim.analysis.linearize` would otherwise leave the package attribute ``linearize``
pointing at the module instead of the function.
"""

from __future__ import annotations

from blocksim.analysis.linearize import IOMap, linearize
from blocksim.analysis.trim import OperatingPoint, find_operating_point

__all__ = ["IOMap", "OperatingPoint", "find_operating_point", "linearize"]
