"""A digital sensor: sampling, scale factor, bias, band-limited noise, quantisation,
latency and output limits, as one discrete block.

The noise is the counter-based sequence of :mod:`blocksim.library.noise` (a function of
``(seed, k)`` alone), so plain, compiled and batched runs give the same bits and a campaign
varies ``seed`` like any other parameter.
"""

from __future__ import annotations

import math

from blocksim.errors import DiagramError
from blocksim.library.noise import gaussian
from blocksim.model.block import Block
from blocksim.model.params import ParamLayout
from blocksim.model.ports import Port
from blocksim.model.sample import discrete

#: ``p`` of a :class:`Sensor`: scale factor, bias, quantisation step (0: none), noise power,
#: period (the noise weight), seed, output limits.
SENSOR_PARAMS = ParamLayout(gain=1, bias=1, quantum=1, power=1, Ts=1, seed=1, lower=1,
                            upper=1)
(P_SN_GAIN, P_SN_BIAS, P_SN_QUANTUM, P_SN_POWER, P_SN_TS, P_SN_SEED, P_SN_LOWER,
 P_SN_UPPER) = SENSOR_PARAMS.offsets()


def measure(u, p, k):
    """The measurement of hit ``k`` before the latency: ``gain u + bias + noise``, rounded to
    the quantum (halves up) and clipped to the limits."""
    m = p[P_SN_GAIN] * u + p[P_SN_BIAS]
    if p[P_SN_POWER] > 0.0:
        m += math.sqrt(p[P_SN_POWER] / p[P_SN_TS]) * gaussian(int(p[P_SN_SEED]), k, 0)
    q = p[P_SN_QUANTUM]
    if q > 0.0:
        m = q * math.floor(m / q + 0.5)
    return min(max(m, p[P_SN_LOWER]), p[P_SN_UPPER])


class Sensor(Block):
    """A sampled sensor: at hit ``k`` (``t_k = offset + k Ts``) it measures
    ``m[k] = clip(Q(gain u(t_k) + bias + sqrt(power / Ts) n_k), lower, upper)`` and outputs
    ``y[k] = m[k - latency]`` (``y0`` for the first ``latency`` hits), held between hits.

    ``Q`` rounds to a multiple of ``quantum`` (halves up; ``quantum = 0``: no rounding).
    ``n_k`` is ``BandLimitedWhiteNoise``'s standard normal
    sequence of ``seed`` (an integer in [0, 2^32)), so the noise alone has the variance
    ``power / Ts``; ``power = 0``: no noise. ``latency`` is a whole number of samples
    (``>= 0``). Discrete states: the hit counter ``k``, then a ring of the ``latency`` last
    measurements (slot ``k mod latency`` holds ``m[k - latency]``). Ports: ``u`` in, ``y``
    out; ``y`` reads ``u`` only without latency, so a sensor with latency breaks a loop.
    """

    #: the period is also a kernel weight: structural, not settable at run time
    rate_params = ("Ts",)

    scalar_kernel = True
    param_layout = SENSOR_PARAMS

    def __init__(self, Ts: float = 0.01, offset: float = 0.0, gain: float = 1.0,
                 bias: float = 0.0, quantum: float = 0.0, power: float = 0.0, seed: int = 0,
                 latency: int = 0, lower: float = -math.inf, upper: float = math.inf,
                 y0: float = 0.0, unit: str | None = None):
        for name, v in (("gain", gain), ("bias", bias), ("y0", y0)):
            if not math.isfinite(v):
                raise DiagramError(f"Sensor: {name} must be finite, got {v!r}")
        if not (math.isfinite(quantum) and quantum >= 0.0):
            raise DiagramError(f"Sensor: quantum must be finite and >= 0, got {quantum!r}")
        if not (math.isfinite(power) and power >= 0.0):
            raise DiagramError(f"Sensor: power must be finite and >= 0, got {power!r}")
        if int(seed) != seed or not 0 <= seed < 2 ** 32:
            raise DiagramError(f"Sensor: seed must be an integer in [0, 2^32), got {seed!r}")
        if int(latency) != latency or latency < 0:
            raise DiagramError(f"Sensor: latency must be a whole number of samples >= 0, got "
                               f"{latency!r}")
        if math.isnan(lower) or math.isnan(upper) or not lower <= upper:
            raise DiagramError(f"Sensor: lower {lower!r} must not exceed upper {upper!r}")
        self.sample_time = discrete(Ts, offset)
        n = int(latency)
        self.latency = n
        super().__init__(inputs={"u": Port(unit=unit)},
                         outputs={"y": Port(unit=unit, reads=("u",) if n == 0 else ())},
                         n_states=1 + n, x0=[0.0] + [float(y0)] * n,
                         state_names=["k"] + [f"ring{i}" for i in range(n)],
                         params={"gain": gain, "bias": bias, "quantum": quantum,
                                 "power": power, "Ts": Ts, "seed": float(seed),
                                 "lower": float(lower), "upper": float(upper)})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        n = len(x) - 1
        k = int(x[0])
        if n == 0:
            y[0] = measure(u[0], p, k)
        else:
            y[0] = x[1 + k % n]

    @staticmethod
    def update_into(t, x, u, p, xn):
        n = len(x) - 1
        k = int(x[0])
        for i in range(n + 1):
            xn[i] = x[i]
        xn[0] = x[0] + 1.0
        if n > 0:
            xn[1 + k % n] = measure(u[0], p, k)
