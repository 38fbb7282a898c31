"""Interpolation kernels on rectilinear grids, in numba's subset (indexing and ``math`` only).

The grids live in a block's flat parameter vector ``p``: a grid of ``n`` breakpoints is ``n``
consecutive elements starting at ``start``, strictly increasing. Codes (floats in ``p``):

* method: :data:`LINEAR` (0), :data:`NEAREST` (1), :data:`CUBIC` (2: cubic Hermite with the
  slopes of ``numpy.gradient``, one-sided at the ends; 1-D only);
* extrapolation: :data:`CLIP` (0: hold the end value), :data:`EXTRAPOLATE` (1: continue the end
  piece), :data:`ERROR` (2: the result is NaN; the block's ``explain`` says which input left
  the range, and the engine stops the run naming block, port and time).

:func:`locate` finds the interval and the weight; the table blocks
(:mod:`blocksim.library.tables`) and the time-series sources (:mod:`blocksim.library.signals`)
combine them. Nothing here allocates.
"""

from __future__ import annotations

import math

LINEAR = 0.0
NEAREST = 1.0
CUBIC = 2.0
CLIP = 0.0
EXTRAPOLATE = 1.0
ERROR = 2.0

#: Names used in files and constructors -> codes.
METHODS = {"linear": LINEAR, "nearest": NEAREST, "cubic": CUBIC}
EXTRAPOLATIONS = {"clip": CLIP, "linear": EXTRAPOLATE, "error": ERROR}


def interval(p, start, n, v):
    """Index ``i`` in ``[0, n - 2]`` with ``p[start + i] <= v < p[start + i + 1]`` (the end
    intervals for values outside the grid): a binary search."""
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if p[start + mid] <= v:
            lo = mid
        else:
            hi = mid
    return lo


def locate(p, start, n, v, extrap):
    """``(i, w)``: the interval of ``v`` on the grid and the weight of its right end
    (``v = (1 - w) g[i] + w g[i+1]``); ``w`` in ``[0, 1]`` inside, clipped or continued
    outside by ``extrap``, NaN for :data:`ERROR` outside or a NaN ``v``."""
    a = p[start]
    b = p[start + n - 1]
    if v < a or v > b:
        if extrap == ERROR:
            return 0, math.nan
        if extrap == CLIP:
            v = a if v < a else b
    elif v != v:
        return 0, math.nan
    i = interval(p, start, n, v)
    g0 = p[start + i]
    return i, (v - g0) / (p[start + i + 1] - g0)


def nearest_weight(w):
    """The weight of the nearest grid point: 0 or 1 (NaN stays NaN; halves go right)."""
    if w != w:
        return w
    return 0.0 if w < 0.5 else 1.0


def gradient_slope(p, xs, fs, n, k):
    """``numpy.gradient``'s slope at point ``k`` of the 1-D data ``x`` at ``p[xs:]``, ``f`` at
    ``p[fs:]`` (second order inside, one-sided at the ends)."""
    if k == 0:
        return (p[fs + 1] - p[fs]) / (p[xs + 1] - p[xs])
    if k == n - 1:
        return (p[fs + k] - p[fs + k - 1]) / (p[xs + k] - p[xs + k - 1])
    hl = p[xs + k] - p[xs + k - 1]
    hr = p[xs + k + 1] - p[xs + k]
    a = -hr / (hl * (hl + hr))
    b = (hr - hl) / (hl * hr)
    c = hl / (hr * (hl + hr))
    return a * p[fs + k - 1] + b * p[fs + k] + c * p[fs + k + 1]


def hermite(p, xs, fs, n, i, w):
    """The cubic Hermite value on interval ``i`` at weight ``w``; outside ``[0, 1]`` (linear
    extrapolation) the end point's tangent line."""
    h = p[xs + i + 1] - p[xs + i]
    if w < 0.0:
        return p[fs] + gradient_slope(p, xs, fs, n, 0) * w * h
    if w > 1.0:
        return p[fs + n - 1] + gradient_slope(p, xs, fs, n, n - 1) * (w - 1.0) * h
    m0 = gradient_slope(p, xs, fs, n, i)
    m1 = gradient_slope(p, xs, fs, n, i + 1)
    s2 = w * w
    s3 = s2 * w
    return ((2.0 * s3 - 3.0 * s2 + 1.0) * p[fs + i] + (s3 - 2.0 * s2 + w) * h * m0
            + (-2.0 * s3 + 3.0 * s2) * p[fs + i + 1] + (s3 - s2) * h * m1)


def hermite_slope(p, xs, fs, n, i, w):
    """d/dv of :func:`hermite` (the Jacobian of a cubic 1-D table)."""
    h = p[xs + i + 1] - p[xs + i]
    if w < 0.0:
        return gradient_slope(p, xs, fs, n, 0)
    if w > 1.0:
        return gradient_slope(p, xs, fs, n, n - 1)
    m0 = gradient_slope(p, xs, fs, n, i)
    m1 = gradient_slope(p, xs, fs, n, i + 1)
    s2 = w * w
    return ((6.0 * s2 - 6.0 * w) * p[fs + i] + (3.0 * s2 - 4.0 * w + 1.0) * h * m0
            + (-6.0 * s2 + 6.0 * w) * p[fs + i + 1] + (3.0 * s2 - 2.0 * w) * h * m1) / h


def interp1(p, xs, fs, n, v, method, extrap):
    """The 1-D table ``x = p[xs:xs+n]``, ``f = p[fs:fs+n]`` at ``v``."""
    i, w = locate(p, xs, n, v, extrap)
    if method == CUBIC:
        if w != w:
            return w
        return hermite(p, xs, fs, n, i, w)
    if method == NEAREST:
        w = nearest_weight(w)
        if w != w:
            return w
        return p[fs + i + 1] if w == 1.0 else p[fs + i]
    return (1.0 - w) * p[fs + i] + w * p[fs + i + 1]
