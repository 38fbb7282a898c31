"""Signal sources: Sine, Pulse, Square, Ramp, Chirp, PiecewiseLinear and FromFile.

Each declares its discontinuities in time (of value or of slope) through
:meth:`~blocksim.model.block.Block.breakpoints`, so the solvers restart there and fixed-step
runs land on them.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from blocksim.errors import DiagramError
from blocksim.library.datafiles import read_columns
from blocksim.library.interp import interval
from blocksim.model.block import Block
from blocksim.model.params import ANY_SIZE, ParamLayout
from blocksim.model.ports import Port

#: A periodic source declares at most this many edges (from its delay on); later edges are
#: found by the solver's step control like any other discontinuity.
MAX_PERIODIC_EDGES = 10_000

#: ``p`` of a :class:`Sine`.
SINE_PARAMS = ParamLayout(amplitude=1, omega=1, phase=1, bias=1)
P_SIN_AMP, P_SIN_OMEGA, P_SIN_PHASE, P_SIN_BIAS = SINE_PARAMS.offsets()


def _finite(kind: str, **values: float) -> None:
    for name, v in values.items():
        if not np.isfinite(v):
            raise DiagramError(f"{kind}: {name} must be a finite number, got {v!r}")


class Sine(Block):
    """``y = bias + amplitude * sin(omega * t + phase)``, ``omega`` in rad/s."""

    scalar_kernel = True
    param_layout = SINE_PARAMS

    def __init__(self, amplitude: float = 1.0, omega: float = 1.0, phase: float = 0.0,
                 bias: float = 0.0, unit: str | None = None):
        _finite("Sine", amplitude=amplitude, omega=omega, phase=phase, bias=bias)
        super().__init__(outputs={"y": Port(unit=unit, reads=())},
                         params={"amplitude": amplitude, "omega": omega, "phase": phase,
                                 "bias": bias})

    @staticmethod
    def outputs(t, x, u, p):
        return (p[P_SIN_BIAS] + p[P_SIN_AMP] * math.sin(p[P_SIN_OMEGA] * t + p[P_SIN_PHASE]),)


#: ``p`` of a :class:`Pulse` (and :class:`Square`).
PULSE_PARAMS = ParamLayout(high=1, low=1, period=1, duty=1, delay=1)
P_PU_HIGH, P_PU_LOW, P_PU_PERIOD, P_PU_DUTY, P_PU_DELAY = PULSE_PARAMS.offsets()


class Pulse(Block):
    """``y = high`` for the first ``duty * period`` of each period, else ``low``.

    Periods start at ``delay`` (``low`` before it); a breakpoint at every edge (the first
    :data:`MAX_PERIODIC_EDGES`).

    Edge ``k`` rises at ``delay + k * period`` and falls at ``delay + k * period + duty *
    period``, computed by the kernel in the same floating-point operations, so at an edge time
    the output is already the new value (like ``Step``).
    """

    scalar_kernel = True
    param_layout = PULSE_PARAMS

    def __init__(self, high: float = 1.0, low: float = 0.0, period: float = 1.0,
                 duty: float = 0.5, delay: float = 0.0, unit: str | None = None):
        _finite(type(self).__name__, high=high, low=low, delay=delay)
        if not (period > 0 and np.isfinite(period)):
            raise DiagramError(f"{type(self).__name__}: period must be positive, got "
                               f"{period!r}")
        if not 0 < duty < 1:
            raise DiagramError(f"{type(self).__name__}: duty must be between 0 and 1 "
                               f"(exclusive), got {duty!r}")
        super().__init__(outputs={"y": Port(unit=unit, reads=())},
                         params={"high": high, "low": low, "period": period, "duty": duty,
                                 "delay": delay})

    @staticmethod
    def outputs(t, x, u, p):
        d0 = p[P_PU_DELAY]
        if t < d0:
            return (p[P_PU_LOW],)
        T = p[P_PU_PERIOD]
        k = math.floor((t - d0) / T)
        if t < d0 + k * T:  # the division rounded up across an edge
            k -= 1.0
        elif t >= d0 + (k + 1.0) * T:
            k += 1.0
        if t < d0 + k * T + p[P_PU_DUTY] * T:
            return (p[P_PU_HIGH],)
        return (p[P_PU_LOW],)

    def breakpoints(self, p):
        d0, T, w = float(p[P_PU_DELAY]), float(p[P_PU_PERIOD]), float(p[P_PU_DUTY])
        out = []
        for k in range(MAX_PERIODIC_EDGES // 2):
            s = d0 + float(k) * T
            out += [s, s + w * T]
        return tuple(out)


class Square(Pulse):
    """Square wave: ``+amplitude`` for the first half of each period, then ``-amplitude``.

    Periods start at ``delay`` (``-amplitude`` before it); a breakpoint at every edge (as
    :class:`Pulse`)."""

    def __init__(self, amplitude: float = 1.0, period: float = 1.0, delay: float = 0.0,
                 unit: str | None = None):
        super().__init__(high=amplitude, low=-amplitude, period=period, duty=0.5, delay=delay,
                         unit=unit)


#: ``p`` of a :class:`Ramp`.
RAMP_PARAMS = ParamLayout(slope=1, start=1, initial=1)
P_RAMP_SLOPE, P_RAMP_START, P_RAMP_INITIAL = RAMP_PARAMS.offsets()


class Ramp(Block):
    """``y = initial + slope * max(t - start, 0)``; a breakpoint at ``start``."""

    scalar_kernel = True
    param_layout = RAMP_PARAMS

    def __init__(self, slope: float = 1.0, start: float = 0.0, initial: float = 0.0,
                 unit: str | None = None):
        _finite("Ramp", slope=slope, start=start, initial=initial)
        super().__init__(outputs={"y": Port(unit=unit, reads=())},
                         params={"slope": slope, "start": start, "initial": initial})

    @staticmethod
    def outputs(t, x, u, p):
        if t <= p[P_RAMP_START]:
            return (p[P_RAMP_INITIAL],)
        return (p[P_RAMP_INITIAL] + p[P_RAMP_SLOPE] * (t - p[P_RAMP_START]),)

    def breakpoints(self, p):
        return (float(p[P_RAMP_START]),)


#: ``p`` of a :class:`Chirp`.
CHIRP_PARAMS = ParamLayout(amplitude=1, f0=1, f1=1, t1=1)
P_CH_AMP, P_CH_F0, P_CH_F1, P_CH_T1 = CHIRP_PARAMS.offsets()


class Chirp(Block):
    """Linear chirp ``y = amplitude * sin(2 pi (f0 t + (f1 - f0) t^2 / (2 t1)))``.

    The frequency (Hz) sweeps from ``f0`` at ``t = 0`` to ``f1`` at ``t1``, and on at that
    rate."""

    scalar_kernel = True
    param_layout = CHIRP_PARAMS

    def __init__(self, amplitude: float = 1.0, f0: float = 0.1, f1: float = 1.0,
                 t1: float = 10.0, unit: str | None = None):
        _finite("Chirp", amplitude=amplitude, f0=f0, f1=f1)
        if not (t1 > 0 and np.isfinite(t1)):
            raise DiagramError(f"Chirp: t1 must be positive, got {t1!r}")
        super().__init__(outputs={"y": Port(unit=unit, reads=())},
                         params={"amplitude": amplitude, "f0": f0, "f1": f1, "t1": t1})

    @staticmethod
    def outputs(t, x, u, p):
        k = (p[P_CH_F1] - p[P_CH_F0]) / p[P_CH_T1]
        return (p[P_CH_AMP] * math.sin(2.0 * math.pi * (p[P_CH_F0] * t + 0.5 * k * t * t)),)


#: ``p`` of a time series (:class:`PiecewiseLinear`, :class:`FromFile`): 1.0 to hold each
#: sample until the next (else linear), the number of samples ``n``, the ``n`` times, then
#: the values row by row (``len(y)`` per time).
SERIES_PARAMS = ParamLayout(hold=1, n_samples=1, times=ANY_SIZE, values=ANY_SIZE)
P_SER_HOLD, P_SER_N, P_SER_T = SERIES_PARAMS.offsets()


def _series(kind: str, times: Any, values: Any) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times, dtype=float).reshape(-1)
    v = np.asarray(values, dtype=float)
    if t.size < 1:
        raise DiagramError(f"{kind}: needs at least one sample")
    if v.ndim == 1 and v.size == t.size:
        v = v.reshape(-1, 1)
    if v.ndim != 2 or v.shape[0] != t.size:
        raise DiagramError(f"{kind}: {t.size} times but values of shape {v.shape} (one value, "
                           "or one list of values, per time)")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
        raise DiagramError(f"{kind}: times and values must be finite")
    steps = np.diff(t)
    if np.any(steps < 0):
        k = int(np.argmax(steps < 0))
        raise DiagramError(f"{kind}: times must not decrease (sample {k + 1} at {t[k + 1]:g} "
                           f"follows {t[k]:g})")
    if np.any((steps[1:] == 0) & (steps[:-1] == 0)):
        raise DiagramError(f"{kind}: at most two samples may share a time (a jump)")
    return t, v


class _Series(Block):
    """A time series held in ``p`` (the shared kernel of PiecewiseLinear and FromFile)."""

    scalar_kernel = True
    param_layout = SERIES_PARAMS

    def _setup(self, t: np.ndarray, v: np.ndarray, hold: bool, unit: str | None) -> None:
        shp = () if v.shape[1] == 1 else (v.shape[1],)
        Block.__init__(self, outputs={"y": Port(shp, unit=unit, reads=())},
                       params={"hold": 1.0 if hold else 0.0, "n_samples": float(t.size),
                               "times": t, "values": v})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        n = int(p[P_SER_N])
        m = len(y)
        f0 = P_SER_T + n
        if t <= p[P_SER_T]:
            for j in range(m):
                y[j] = p[f0 + j]
            return
        if t >= p[P_SER_T + n - 1]:
            for j in range(m):
                y[j] = p[f0 + (n - 1) * m + j]
            return
        i = interval(p, P_SER_T, n, t)
        w = 0.0
        if p[P_SER_HOLD] == 0.0:
            w = (t - p[P_SER_T + i]) / (p[P_SER_T + i + 1] - p[P_SER_T + i])
        for j in range(m):
            y[j] = (1.0 - w) * p[f0 + i * m + j] + w * p[f0 + (i + 1) * m + j]

    def breakpoints(self, p):
        n = int(p[P_SER_N])
        return tuple(float(v) for v in p[P_SER_T:P_SER_T + n])


class PiecewiseLinear(_Series):
    """``y(t)`` linear between the points ``(times[k], values[k])``; a breakpoint at each.

    With ``hold``, each value is held until the next time. The first value before the
    points, the last after. ``values`` holds one number per time (a scalar output) or one
    list per time (a vector output). Two equal times make a jump: from that time on, the
    second value.
    """

    def __init__(self, times: Any = (0.0, 1.0), values: Any = (0.0, 1.0), hold: bool = False,
                 unit: str | None = None):
        t, v = _series("PiecewiseLinear", times, values)
        self._setup(t, v, hold, unit)


class FromFile(_Series):
    """``y(t)`` from a time series in a CSV or .npz file; a breakpoint at every sample.

    CSV: time, then one column per output element, an optional header row; .npz: ``t`` and
    ``y``. The file lies beside the diagram. Linear between samples (``method = "hold"``:
    each sample held until the next), the end values outside."""

    def __init__(self, file: str, method: Literal["linear", "hold"] = "linear",
                 unit: str | None = None):
        if method not in ("linear", "hold"):
            raise DiagramError(f"FromFile: method must be 'linear' or 'hold', got {method!r}")
        times, values = read_columns(file)
        t, v = _series(f"FromFile (file {file!r})", times, values)
        self._setup(t, v, method == "hold", unit)


__all__ = ["MAX_PERIODIC_EDGES", "Chirp", "FromFile", "PiecewiseLinear", "Pulse", "Ramp",
           "Sine", "Square"]
