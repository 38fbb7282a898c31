"""Analysis: linearisation to python-control and operating-point (trim) search."""

from .linearize import IOMap, linearize
from .trim import OperatingPoint, find_operating_point

__all__ = ["IOMap", "OperatingPoint", "find_operating_point", "linearize"]
