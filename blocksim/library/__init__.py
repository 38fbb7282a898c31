"""Generic block library: sources and signals, math, nonlinearities, tables, continuous, LTI,
control, routing, user code."""

from blocksim.library.backlash import Backlash
from blocksim.library.continuous import Integrator, LimitedIntegrator
from blocksim.library.control import PID, Actuator
from blocksim.library.delay import TransportDelay, VariableDelay
from blocksim.library.discrete import (
    DiscreteIntegrator,
    DiscreteStateSpace,
    DiscreteTransferFunction,
    RateTransition,
    UnitDelay,
    ZeroOrderHold,
)
from blocksim.library.discrete_pid import DiscretePID
from blocksim.library.expression import Expression
from blocksim.library.function import Function
from blocksim.library.hybrid import Relay, Switch
from blocksim.library.lti import LTI
from blocksim.library.math import Gain, Product, Sum
from blocksim.library.noise import BandLimitedWhiteNoise
from blocksim.library.nonlinear import (
    Abs,
    DeadZone,
    MinMax,
    Quantizer,
    RateLimiter,
    Saturation,
    Sign,
)
from blocksim.library.routing import Demux, Mux
from blocksim.library.sensor import Sensor
from blocksim.library.signals import Chirp, FromFile, PiecewiseLinear, Pulse, Ramp, Sine, Square
from blocksim.library.sources import Clock, Constant, Step
from blocksim.library.tables import LookupTable1D, LookupTable2D, LookupTableND

#: The library's block types registered for diagram files, in catalogue order (Function is
#: absent: its parameters are Python callables, which a file cannot supply).
FILE_BLOCKS = (Constant, Step, Clock, Sine, Pulse, Square, Ramp, Chirp, PiecewiseLinear,
               FromFile, Sum, Gain, Product, Abs, Sign, MinMax, Saturation, DeadZone,
               Quantizer, RateLimiter, LookupTable1D, LookupTable2D, LookupTableND,
               Integrator, LTI, PID, Actuator, Mux, Demux, Expression,
               # hybrid time: discrete blocks, event-based blocks, sampled noise
               ZeroOrderHold, UnitDelay, DiscreteStateSpace, DiscreteTransferFunction,
               DiscreteIntegrator, DiscretePID, RateTransition, LimitedIntegrator, Relay,
               Switch, Backlash, BandLimitedWhiteNoise, Sensor,
               # delays: a sampled history read live at t - delay
               TransportDelay, VariableDelay)

__all__ = ["FILE_BLOCKS", "LTI", "PID", "Abs", "Actuator", "Backlash", "Chirp", "Clock",
           "Constant", "DeadZone", "Demux", "Expression", "FromFile", "Function", "Gain",
           "Integrator", "LookupTable1D", "LookupTable2D", "LookupTableND", "MinMax", "Mux",
           "PiecewiseLinear", "Product", "Pulse", "Quantizer", "Ramp", "RateLimiter",
           "Saturation", "Sensor", "Sign", "Sine", "Square", "Step", "Sum", "TransportDelay",
           "VariableDelay",
           "BandLimitedWhiteNoise", "DiscreteIntegrator", "DiscretePID", "DiscreteStateSpace",
           "DiscreteTransferFunction", "LimitedIntegrator", "RateTransition", "Relay", "Switch",
           "UnitDelay", "ZeroOrderHold"]
