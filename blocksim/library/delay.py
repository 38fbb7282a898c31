"""Transport delays: a fixed delay and a variable one, on a sampled history buffer.

Both blocks are discrete blocks whose outputs do not hold (``holds_outputs = False``): at
each hit ``t_k = offset + k Ts`` the update stores the input ``u(t_k)`` in a ring buffer
(their discrete state); at every time the output is that history read at ``t - delay`` by
4-point Lagrange (cubic) interpolation on the sample grid. The interpolation is exact at the
sample points, so on a fixed step with ``Ts = dt`` and a delay that is a multiple of ``dt``
the output is the input of exactly ``delay / dt`` steps before. Before the first sample
reaches the output (``t < t_0 + delay``, ``t_0`` the first hit at or after the start) the
output is ``initial``.

The state is ``[count, t_0, ring]``: the number of samples taken, the time of the first one,
then ``N`` slots of ``m`` values (the input's elements; sample ``i`` in slot ``i mod N``).
``N = floor(max_delay / Ts) + 4`` holds every sample the stencil can reach. See
docs/hybrid.md ("Delays").
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from blocksim.errors import DiagramError
from blocksim.library.discrete import port_shape
from blocksim.model.block import Block
from blocksim.model.params import ANY_SIZE, ParamLayout
from blocksim.model.ports import Port
from blocksim.model.sample import discrete

#: ``p`` of a :class:`TransportDelay`: the delay, the sample period, the largest delay the
#: buffer holds, then the output before the history starts, one value per element.
DELAY_PARAMS = ParamLayout(delay=1, Ts=1, max_delay=1, initial=ANY_SIZE)
P_DL_DELAY, P_DL_TS, P_DL_MAX, P_DL_INITIAL = DELAY_PARAMS.offsets()
#: ``p`` of a :class:`VariableDelay`: the same without the delay (an input).
VDELAY_PARAMS = ParamLayout(Ts=1, max_delay=1, initial=ANY_SIZE)
P_VD_TS, P_VD_MAX, P_VD_INITIAL = VDELAY_PARAMS.offsets()
#: The default sample spacing of the history [s] (``Ts = delay / n``, ``n`` whole, at least
#: 2, at most :data:`MAX_DEFAULT_SAMPLES`).
DEFAULT_SPACING = 0.01
MAX_DEFAULT_SAMPLES = 1024
#: Two times closer than this fraction of ``Ts`` are the same sample point.
SNAP = 1e-9


def default_period(delay: float) -> float:
    """The history's default period: ``delay / n`` with ``n = ceil(delay / 0.01 s)``, clipped
    to ``[2, 1024]`` (so that ``Ts <= delay / 2`` and the delay is a whole number of
    samples)."""
    n = min(max(math.ceil(delay / DEFAULT_SPACING - SNAP), 2), MAX_DEFAULT_SAMPLES)
    return delay / n


def ring_slots(max_delay: float, Ts: float) -> int:
    """The buffer's slots: every sample a 4-point stencil at ``t - max_delay`` can reach."""
    return int(math.floor(max_delay / Ts + SNAP)) + 4


def history_at(t, x, p, d, Ts, at_initial, y):  # noqa: ANN001, ANN201 - a kernel helper
    """``y`` = the history in ``x`` (period ``Ts``) read at ``t - d``: ``initial``
    (``p[at_initial:]``) before the first sample, else 4-point Lagrange interpolation over
    the stored samples around it; NaN for a NaN time."""
    m = len(y)
    n_slots = (len(x) - 2) // m
    count = x[0]
    s = (t - d - x[1]) / Ts
    if s != s:
        for e in range(m):
            y[e] = math.nan
        return
    if count < 1.0 or s < -SNAP:
        for e in range(m):
            y[e] = p[at_initial + e]
        return
    near = math.floor(s + 0.5)
    if abs(s - near) <= SNAP:
        s = near
    newest = int(count) - 1
    c = int(math.ceil(s)) - 1
    hi = c + 2
    if hi > newest:
        hi = newest
    lo = hi - 3
    if lo < 0:
        lo = 0
    oldest = newest - n_slots + 1
    if lo < oldest:
        lo = oldest
    hi = lo + 3
    if hi > newest:
        hi = newest
    if hi == lo + 3:  # the usual four points: the cubic's weights in closed form
        v = s - lo
        a0, a1, a2, a3 = v, v - 1.0, v - 2.0, v - 3.0
        w0 = -(a1 * a2 * a3) / 6.0
        w1 = a0 * a2 * a3 / 2.0
        w2 = -(a0 * a1 * a3) / 2.0
        w3 = a0 * a1 * a2 / 6.0
        b0 = 2 + (lo % n_slots) * m
        b1 = 2 + ((lo + 1) % n_slots) * m
        b2 = 2 + ((lo + 2) % n_slots) * m
        b3 = 2 + ((lo + 3) % n_slots) * m
        for e in range(m):
            y[e] = w0 * x[b0 + e] + w1 * x[b1 + e] + w2 * x[b2 + e] + w3 * x[b3 + e]
        return
    for e in range(m):  # fewer samples so far: Lagrange over those there are
        y[e] = 0.0
    for i in range(lo, hi + 1):
        w = 1.0
        for j in range(lo, hi + 1):
            if j != i:
                w *= (s - j) / (i - j)
        base = 2 + (i % n_slots) * m
        for e in range(m):
            y[e] += w * x[base + e]


def history_update(t, x, u, m, xn):  # noqa: ANN001, ANN201 - a kernel helper
    """``xn`` = ``x`` with ``u[:m]`` stored as the next sample (taken at ``t``)."""
    xn[:] = x  # one copy (C speed on every path: a list, an array, rows of a batch)
    n_slots = (len(x) - 2) // m
    k = int(x[0]) if x[0] > 0.0 else 0
    if k == 0:
        xn[1] = t
    base = 2 + (k % n_slots) * m
    for e in range(m):
        xn[base + e] = u[e]
    xn[0] = k + 1.0


def _period(label: str, Ts: Any, longest: float) -> float:
    if Ts is None:
        return default_period(longest)
    try:
        T = float(Ts)
    except (TypeError, ValueError):
        raise DiagramError(f"{label}: Ts must be a number of seconds, got {Ts!r}") from None
    if not (math.isfinite(T) and T > 0.0):
        raise DiagramError(f"{label}: Ts must be a finite positive number of seconds, got "
                           f"{Ts!r}")
    return T


def _seconds(label: str, name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DiagramError(f"{label}: {name} must be a number of seconds, got {value!r}"
                           ) from None
    if not (math.isfinite(v) and v > 0.0):
        raise DiagramError(f"{label}: {name} must be a finite positive number of seconds, "
                           f"got {value!r}")
    return v


def _initial(label: str, initial: Any, shape: Any) -> tuple[tuple[int, ...], np.ndarray]:
    v = np.asarray(initial, dtype=float)
    shp = v.shape if shape is None else port_shape(shape)
    try:
        v = np.broadcast_to(v, shp)
    except ValueError:
        raise DiagramError(f"{label}: initial of shape {v.shape} does not fit the signal's "
                           f"shape {shp}") from None
    if not np.all(np.isfinite(v)):
        raise DiagramError(f"{label}: initial must be finite, got {initial!r}")
    return shp, v.reshape(-1).copy()


class TransportDelay(Block):
    """``y(t) = u(t - delay)``, ``initial`` before the history starts.

    The input is sampled every ``Ts`` into a ring buffer; the output is the buffer read at
    ``t - delay`` by 4-point Lagrange (cubic) interpolation on the sample grid, exact at the
    sample points (on a fixed step, give ``Ts = dt``: the output is then exact when the delay
    is a multiple of ``dt``). Before ``t_0 + delay`` (``t_0``: the first hit at or after the
    start) the output is ``initial`` (scalar, or one value per element), and that time is a
    breakpoint of the run.

    Ports: ``u`` in, ``y`` out, of one shape (``shape``, or that of ``initial``); ``y`` reads
    no input, so a delay breaks an algebraic loop. Parameters: ``delay`` [s]; ``Ts`` the
    history's period [s] (default ``delay / n``, ``n = ceil(delay / 0.01 s)`` within
    ``[2, 1024]``), ``delay >= 2 Ts`` (refused otherwise); ``offset`` of the samples [s];
    ``max_delay`` (default ``delay``): the largest delay a run may set (``params=``, a
    campaign), which sizes the buffer; a run-time delay outside ``[2 Ts, max_delay]`` makes
    the output NaN, and the run stops naming the block and the bounds.
    """

    scalar_kernel = True
    holds_outputs = False
    param_layout = DELAY_PARAMS
    #: the period places the samples: structural, not settable at run time
    rate_params = ("Ts",)

    def __init__(self, delay: float, Ts: float | None = None, initial: Any = 0.0,
                 max_delay: float | None = None, offset: float = 0.0, shape: Any = None,
                 unit: str | None = None):
        label = "TransportDelay"
        d = _seconds(label, "delay", delay)
        dmax = d if max_delay is None else _seconds(label, "max_delay", max_delay)
        if dmax < d:
            raise DiagramError(f"{label}: max_delay {dmax!r} is below the delay {d!r}")
        T = _period(label, Ts, d)
        if d < 2.0 * T * (1.0 - SNAP):
            raise DiagramError(f"{label}: the delay {d!r} s must be at least 2 Ts = "
                               f"{2.0 * T!r} s (the cubic stencil needs two samples after "
                               "the delayed time); give a smaller Ts")
        self.sample_time = discrete(T, offset)
        shp, init = _initial(label, initial, shape)
        m = init.size
        n = ring_slots(dmax, T)
        super().__init__(inputs={"u": Port(shp, unit=unit)},
                         outputs={"y": Port(shp, unit=unit, reads=())},
                         n_states=2 + n * m, x0=np.zeros(2 + n * m),
                         state_names=["count", "t0"] + [f"ring[{i}]" for i in range(n * m)],
                         params={"delay": d, "Ts": T, "max_delay": dmax, "initial": init})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        d = p[P_DL_DELAY]
        if not (d >= 2.0 * p[P_DL_TS] * (1.0 - SNAP) and d <= p[P_DL_MAX] * (1.0 + SNAP)):
            for e in range(len(y)):
                y[e] = math.nan
            return
        history_at(t, x, p, d, p[P_DL_TS], P_DL_INITIAL, y)

    @staticmethod
    def update_into(t, x, u, p, xn):
        history_update(t, x, u, len(u), xn)

    def breakpoints(self, p: np.ndarray) -> list[float]:
        """``offset + delay``: where the first sample (taken at ``offset``, the first hit of
        a run from 0) reaches the output."""
        return [self.sample_time.offset + float(p[P_DL_DELAY])]

    def explain(self, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> str | None:
        """Why the output is NaN: a delay outside ``[2 Ts, max_delay]``."""
        d, T, dmax = float(p[P_DL_DELAY]), float(p[P_DL_TS]), float(p[P_DL_MAX])
        if d >= 2.0 * T * (1.0 - SNAP) and d <= dmax * (1.0 + SNAP):
            return None
        return (f"the delay {d!r} s is outside [2 Ts, max_delay] = [{2.0 * T!r}, {dmax!r}] s "
                "(the buffer was sized for max_delay; build the block with a larger "
                "max_delay, or a smaller Ts)")


class VariableDelay(Block):
    """``y(t) = u(t - d(t))``: a delay given as the second input ``d`` [s], clipped to
    ``[2 Ts, max_delay]``, ``initial`` before the history starts.

    The same buffer and interpolation as ``TransportDelay``: the input is sampled every
    ``Ts`` (default ``max_delay / n``, ``n = ceil(max_delay / 0.01 s)`` within
    ``[2, 1024]``), the output is the history read at ``t - d(t)`` by 4-point Lagrange
    interpolation, ``initial`` while ``t - d(t)`` is before the first sample.

    Ports: ``u`` (``shape``, or that of ``initial``) and ``d`` (scalar, s) in, ``y`` out;
    ``y`` reads ``d`` only (direct feedthrough from the delay, none from the signal).
    Parameters: ``max_delay`` [s] (sizes the buffer), ``Ts`` [s] (``max_delay >= 2 Ts``),
    ``initial``, ``offset`` [s].
    """

    scalar_kernel = True
    holds_outputs = False
    param_layout = VDELAY_PARAMS
    rate_params = ("Ts",)

    def __init__(self, max_delay: float, Ts: float | None = None, initial: Any = 0.0,
                 offset: float = 0.0, shape: Any = None, unit: str | None = None):
        label = "VariableDelay"
        dmax = _seconds(label, "max_delay", max_delay)
        T = _period(label, Ts, dmax)
        if dmax < 2.0 * T * (1.0 - SNAP):
            raise DiagramError(f"{label}: max_delay {dmax!r} s must be at least 2 Ts = "
                               f"{2.0 * T!r} s (the shortest delay is 2 Ts); give a smaller "
                               "Ts")
        self.sample_time = discrete(T, offset)
        shp, init = _initial(label, initial, shape)
        m = init.size
        n = ring_slots(dmax, T)
        super().__init__(inputs={"u": Port(shp, unit=unit), "d": Port(unit="s")},
                         outputs={"y": Port(shp, unit=unit, reads=("d",))},
                         n_states=2 + n * m, x0=np.zeros(2 + n * m),
                         state_names=["count", "t0"] + [f"ring[{i}]" for i in range(n * m)],
                         params={"Ts": T, "max_delay": dmax, "initial": init})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        Ts = p[P_VD_TS]
        d = min(max(u[len(y)], 2.0 * Ts), p[P_VD_MAX])
        history_at(t, x, p, d, Ts, P_VD_INITIAL, y)

    @staticmethod
    def update_into(t, x, u, p, xn):
        history_update(t, x, u, len(u) - 1, xn)


__all__ = ["DEFAULT_SPACING", "DELAY_PARAMS", "MAX_DEFAULT_SAMPLES", "VDELAY_PARAMS",
           "TransportDelay", "VariableDelay", "default_period", "history_at", "history_update",
           "ring_slots"]
