"""Band-limited white noise: a seeded, counter-based Gaussian sequence at a sample time.

The value at hit ``k`` is a function of ``(seed, k, element)`` alone, computed in the kernel
with 32-bit integer arithmetic kept below 2^49 (so Python integers and numba's int64 agree
exactly): an integer hash (the "lowbias32" mixer) gives two uniform numbers, Box-Muller turns
them into a standard normal value. Plain, compiled and batched runs therefore give the same
bits, a run can start anywhere without replaying the sequence, and a campaign varies the
``seed`` parameter like any other.
"""

from __future__ import annotations

import math
from typing import Any

from blocksim.errors import DiagramError
from blocksim.library.discrete import port_shape
from blocksim.model.block import Block
from blocksim.model.params import ParamLayout
from blocksim.model.ports import Port
from blocksim.model.sample import discrete

#: ``p`` of a :class:`BandLimitedWhiteNoise`: the noise power (the PSD height), the period
#: and the seed (an integer below 2^32 held as a float).
NOISE_PARAMS = ParamLayout(power=1, Ts=1, seed=1)
P_NOISE_POWER, P_NOISE_TS, P_NOISE_SEED = NOISE_PARAMS.offsets()
#: 2^-32: a 32-bit hash as a fraction of one.
TWO_M32 = 1.0 / 4294967296.0
MASK16 = 0xFFFF
MASK32 = 0xFFFFFFFF


def mul32(a, c):
    """``(a * c) mod 2^32`` for ``a, c < 2^32`` without an intermediate above 2^49."""
    return ((a & MASK16) * c + ((((a >> 16) * c) & MASK16) << 16)) & MASK32


def mix32(h):
    """The lowbias32 integer hash of a 32-bit value (a bijection of [0, 2^32))."""
    h ^= h >> 16
    h = mul32(h, 0x7FEB352D)
    h ^= h >> 15
    h = mul32(h, 0x846CA68B)
    h ^= h >> 16
    return h


def gaussian(seed, k, i):
    """The standard normal value of draw ``k``, element ``i``, for ``seed`` (integers)."""
    h = mix32((seed & MASK32) ^ 0x9E3779B9)
    h = mix32(h ^ (k & MASK32))
    h = mix32(h ^ ((k >> 32) & MASK32))
    h = mix32(h ^ (i & MASK32))
    u1 = (mix32(h ^ 0x85EBCA6B) + 0.5) * TWO_M32
    u2 = mix32(h ^ 0xC2B2AE35) * TWO_M32
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


class BandLimitedWhiteNoise(Block):
    """White noise of power ``power`` held over each period ``Ts``, as Simulink's block.

    ``y[k] = sqrt(power / Ts) * n_k`` with ``n_k`` independent standard normal values (each
    element of ``shape`` its own sequence), so ``var(y) = power / Ts`` and the held signal has
    the spectral density ``power`` at low frequency. State: the hit counter ``k`` (a float,
    exact to 2^53). The sequence depends on ``seed`` (an integer in [0, 2^32)) only. Ports:
    ``y`` out.
    """

    #: the period is also a kernel weight: structural, not settable at run time
    rate_params = ("Ts",)

    scalar_kernel = True
    param_layout = NOISE_PARAMS

    def __init__(self, power: float = 1.0, Ts: float = 0.1, seed: int = 0,
                 offset: float = 0.0, shape: Any = None, unit: str | None = None):
        if not (math.isfinite(power) and power >= 0.0):
            raise DiagramError(f"BandLimitedWhiteNoise: power must be finite and >= 0, got "
                               f"{power!r}")
        if int(seed) != seed or not 0 <= seed < 2 ** 32:
            raise DiagramError(f"BandLimitedWhiteNoise: seed must be an integer in [0, 2^32), "
                               f"got {seed!r}")
        self.sample_time = discrete(Ts, offset)
        shp = port_shape(shape)
        super().__init__(outputs={"y": Port(shp, unit=unit, reads=())}, n_states=1,
                         x0=[0.0], state_names=["k"],
                         params={"power": power, "Ts": Ts, "seed": float(seed)})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        scale = math.sqrt(p[P_NOISE_POWER] / p[P_NOISE_TS])
        seed = int(p[P_NOISE_SEED])
        k = int(x[0])
        for i in range(len(y)):
            y[i] = scale * gaussian(seed, k, i)

    @staticmethod
    def update(t, x, u, p):
        return (x[0] + 1.0,)
