"""Generic block library: sources, math, nonlinearities, continuous, LTI, routing, user code."""

from .continuous import Integrator
from .expression import Expression
from .function import Function
from .lti import LTI
from .math import Gain, Product, Sum
from .nonlinear import Saturation
from .routing import Demux, Mux
from .sources import Clock, Constant, Step

__all__ = ["Clock", "Constant", "Demux", "Expression", "Function", "Gain", "Integrator", "LTI",
           "Mux", "Product", "Saturation", "Step", "Sum"]
