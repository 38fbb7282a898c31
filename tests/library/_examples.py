"""One example instance per built-in block type (the catalogue), for the tests over the registry.

A type registered by blocksim without an entry here fails ``test_every_type_has_an_example``:
add one when you register a block.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from blocksim.library import (
    LTI,
    PID,
    Abs,
    Actuator,
    Backlash,
    Chirp,
    Clock,
    Constant,
    DeadZone,
    Demux,
    Expression,
    FromFile,
    Gain,
    Integrator,
    LookupTable1D,
    LookupTable2D,
    LookupTableND,
    MinMax,
    Mux,
    PiecewiseLinear,
    Product,
    Pulse,
    Quantizer,
    Ramp,
    RateLimiter,
    Saturation,
    Sensor,
    Sign,
    Sine,
    Square,
    Step,
    Sum,
    TransportDelay,
    VariableDelay,
)
from blocksim.library.continuous import LimitedIntegrator
from blocksim.library.discrete import (
    DiscreteIntegrator,
    DiscreteStateSpace,
    DiscreteTransferFunction,
    RateTransition,
    UnitDelay,
    ZeroOrderHold,
)
from blocksim.library.discrete_pid import DiscretePID
from blocksim.library.hybrid import Relay, Switch
from blocksim.library.noise import BandLimitedWhiteNoise
from blocksim.model.block import Block


def series_csv(folder: Path) -> Path:
    """A two-signal time series file (with a header row)."""
    p = folder / "series.csv"
    t = np.linspace(0.0, 2.0, 9)
    rows = ["t,a,b"] + [f"{a!r},{math.sin(3 * a)!r},{a * a!r}" for a in t.tolist()]
    p.write_text("\n".join(rows) + "\n")
    return p


#: type name -> factory(folder) of an example (folder: where data files may be written).
EXAMPLES: dict[str, Callable[[Path], Block]] = {
    "Constant": lambda f: Constant([1.0, -2.0]),
    "Step": lambda f: Step(0.75, -1.0, 2.0),
    "Clock": lambda f: Clock(),
    "Sine": lambda f: Sine(1.5, 2.0, 0.3, 0.1),
    "Pulse": lambda f: Pulse(2.0, -0.5, 0.3, 0.25, 0.1),
    "Square": lambda f: Square(1.0, 0.4, 0.05),
    "Ramp": lambda f: Ramp(2.0, 0.5, -1.0),
    "Chirp": lambda f: Chirp(1.0, 0.2, 2.0, 1.5),
    "PiecewiseLinear": lambda f: PiecewiseLinear([0.0, 0.5, 0.5, 1.5], [[0, 1], [1, 0],
                                                                      [2, 2], [0, 3]]),
    "FromFile": lambda f: FromFile(str(series_csv(f))),
    "Sum": lambda f: Sum("+-"),
    "Gain": lambda f: Gain([[1.0, 2.0], [-0.5, 3.0]]),
    "Product": lambda f: Product("*/"),
    "Abs": lambda f: Abs(),
    "Sign": lambda f: Sign(),
    "MinMax": lambda f: MinMax("max", 3),
    "Saturation": lambda f: Saturation(-0.5, 0.8),
    "DeadZone": lambda f: DeadZone(-0.3, 0.6),
    "Quantizer": lambda f: Quantizer(0.3),
    "RateLimiter": lambda f: RateLimiter(1.0, 0.5, tau=0.05),
    "LookupTable1D": lambda f: LookupTable1D([-1.0, 0.0, 0.5, 2.0], [1.0, 0.0, 2.0, -1.0],
                                             method="cubic", extrapolation="linear"),
    "LookupTable2D": lambda f: LookupTable2D([-1.0, 0.0, 1.0], [-2.0, 0.0, 1.0, 2.0],
                                             [[1, 2, 3, 4], [0, 1, 0, 1], [2, 2, 1, 0]],
                                             extrapolation="linear"),
    "LookupTableND": lambda f: LookupTableND([[-1, 1], [-1, 0, 1], [0, 1]],
                                             np.arange(12.0).reshape(2, 3, 2)),
    "Integrator": lambda f: Integrator(x0=0.5),
    "LTI": lambda f: LTI(num=[1.0, 2.0], den=[1.0, 3.0, 2.0]),
    "PID": lambda f: PID(2.0, 1.0, 0.3, 20.0, 0.5, 0.2, -1.0, 1.0, "back-calculation", kb=2.0),
    "Actuator": lambda f: Actuator(20.0, 0.6, -1.0, 1.0, 3.0),
    "Mux": lambda f: Mux([1, 2]),
    "Demux": lambda f: Demux([2, 1]),
    "Expression": lambda f: Expression("u * u + sin(t)", inputs={"u": 1}),
    # hybrid time (tests/hybrid/test_blocks_*.py test them against their analytic answers)
    "ZeroOrderHold": lambda f: ZeroOrderHold(0.05, shape=2),
    "UnitDelay": lambda f: UnitDelay(0.02, x0=[0.5, -1.0]),
    "DiscreteStateSpace": lambda f: DiscreteStateSpace([[0.9, 0.1], [0.0, 0.7]],
                                                       [[1.0], [0.5]], [[1.0, -1.0]],
                                                       [[0.2]], Ts=0.01),
    "DiscreteTransferFunction": lambda f: DiscreteTransferFunction([0.1, 0.05], [1.0, -0.8],
                                                                   0.02, offset=0.005),
    "DiscreteIntegrator": lambda f: DiscreteIntegrator(0.01, 2.0, "backward", 0.1, -0.5, 0.5),
    "DiscretePID": lambda f: DiscretePID(0.01, 2.0, 3.0, 0.1, 50.0, -1.0, 1.0,
                                         "back_calculation", kb=2.0),
    "RateTransition": lambda f: RateTransition(0.01, 0.03),
    "LimitedIntegrator": lambda f: LimitedIntegrator(0.0, lower=-0.3, upper=0.4),
    "Relay": lambda f: Relay(0.3, -0.2, 2.0, -1.0),
    "Switch": lambda f: Switch(0.1),
    "Backlash": lambda f: Backlash(0.4, 0.1),
    "BandLimitedWhiteNoise": lambda f: BandLimitedWhiteNoise(0.01, 0.02, seed=5, shape=2),
    "Sensor": lambda f: Sensor(0.02, 0.005, gain=1.05, bias=0.1, quantum=0.01, power=1e-4,
                               seed=7, latency=2, lower=-2.0, upper=2.0),
    # delays: the history read live between the samples (cubic interpolation)
    "TransportDelay": lambda f: TransportDelay(0.05, Ts=0.01, initial=[0.5, -1.0]),
    "VariableDelay": lambda f: VariableDelay(0.2, Ts=0.02, initial=0.3),
}
