"""Lookup tables on rectilinear grids: :class:`LookupTable1D`, :class:`LookupTable2D`,
:class:`LookupTableND`.

Data inline (``breakpoints``, ``values``) or from a CSV / ``.npz`` file (``file``; formats and
the folder rule in :mod:`blocksim.library.datafiles`). The kernels are in
:mod:`blocksim.library.interp`; method and extrapolation are codes in ``p``.
"""

from __future__ import annotations

import itertools
from typing import Any, ClassVar, Literal

import numpy as np

from blocksim.errors import DiagramError
from blocksim.library.datafiles import read_grid
from blocksim.library.interp import (
    CLIP,
    CUBIC,
    ERROR,
    EXTRAPOLATIONS,
    LINEAR,
    METHODS,
    NEAREST,
    hermite_slope,
    interp1,
    locate,
    nearest_weight,
)
from blocksim.model.block import Block
from blocksim.model.params import ANY_SIZE, ParamLayout
from blocksim.model.ports import Port

Method = Literal["linear", "nearest", "cubic"]
Extrapolation = Literal["clip", "linear", "error"]

#: ``p`` of a :class:`LookupTable1D`: method and extrapolation codes, then the ``n``
#: breakpoints and the ``n`` values (``n = (len(p) - 2) / 2``).
TABLE1_PARAMS = ParamLayout(method=1, extrapolation=1, breakpoints=ANY_SIZE, values=ANY_SIZE)
P_T1_METHOD, P_T1_EXTRAP, P_T1_BP = TABLE1_PARAMS.offsets()
#: ``p`` of a :class:`LookupTable2D`: codes, the grid's shape ``(n1, n2)``, the breakpoints of
#: ``u1`` then of ``u2``, the values row-major (``u1`` selects the row).
TABLE2_PARAMS = ParamLayout(method=1, extrapolation=1, shape=2, breakpoints1=ANY_SIZE,
                            breakpoints2=ANY_SIZE, values=ANY_SIZE)
P_T2_METHOD, P_T2_EXTRAP, P_T2_SHAPE, P_T2_BP = TABLE2_PARAMS.offsets()
#: ``p`` of a :class:`LookupTableND`: codes, the number of inputs ``N``, the grid's shape (N
#: sizes), every input's breakpoints in turn, the values row-major.
TABLEND_PARAMS = ParamLayout(method=1, extrapolation=1, ndim=1, shape=ANY_SIZE,
                             breakpoints=ANY_SIZE, values=ANY_SIZE)
P_TN_METHOD, P_TN_EXTRAP, P_TN_NDIM, P_TN_SHAPE = TABLEND_PARAMS.offsets()
#: At most this many inputs (the n-D kernel visits 2^N corners).
MAX_TABLE_DIMS = 8


def _codes(kind: str, method: str, extrapolation: str, ndim: int) -> tuple[float, float]:
    if method not in METHODS:
        raise DiagramError(f"{kind}: method must be one of {', '.join(METHODS)}, got "
                           f"{method!r}")
    if extrapolation not in EXTRAPOLATIONS:
        raise DiagramError(f"{kind}: extrapolation must be one of "
                           f"{', '.join(EXTRAPOLATIONS)}, got {extrapolation!r}")
    if method == "cubic" and ndim != 1:
        raise DiagramError(f"{kind}: method 'cubic' is for 1-D tables; use 'linear' or "
                           "'nearest'")
    return METHODS[method], EXTRAPOLATIONS[extrapolation]


def _grid(kind: str, ndim: int, breakpoints: Any, values: Any, file: str | None
          ) -> tuple[list[np.ndarray], np.ndarray]:
    """The checked grid: from the file, or inline."""
    if file is not None:
        if breakpoints is not None or values is not None:
            raise DiagramError(f"{kind}: give the data inline (breakpoints, values) or as a "
                               "file, not both")
        bps, vals = read_grid(file, ndim)
        where = f"{kind} (file {file!r})"
    else:
        if breakpoints is None or values is None:
            raise DiagramError(f"{kind}: give breakpoints and values, or file = "
                               "\"table.csv\"")
        bps = [np.asarray(breakpoints, dtype=float)] if ndim == 1 else [
            np.asarray(b, dtype=float) for b in breakpoints]
        vals = np.asarray(values, dtype=float)
        where = kind
    if len(bps) != ndim:
        raise DiagramError(f"{where}: {len(bps)} lists of breakpoints for {ndim} inputs")
    for d, b in enumerate(bps):
        name = "breakpoints" if ndim == 1 else f"breakpoints of input {d + 1}"
        if b.ndim != 1 or b.size < 2:
            raise DiagramError(f"{where}: {name} must be a list of at least 2 numbers")
        if not np.all(np.isfinite(b)) or np.any(np.diff(b) <= 0):
            raise DiagramError(f"{where}: {name} must be finite and strictly increasing, "
                               f"got {b.tolist()}")
    shape = tuple(b.size for b in bps)
    if vals.shape != shape:
        if vals.size == int(np.prod(shape)) and ndim == 1:
            vals = vals.reshape(shape)
        else:
            raise DiagramError(f"{where}: values have shape {vals.shape}, the breakpoints "
                               f"make a grid of {shape}")
    if not np.all(np.isfinite(vals)):
        raise DiagramError(f"{where}: values must be finite")
    return bps, vals


def _range_note(kind: str, bps: list[np.ndarray], u: np.ndarray, names: list[str]
                ) -> str | None:
    for d, b in enumerate(bps):
        v = float(u[d])
        if v < b[0] or v > b[-1]:
            return (f"input {names[d]} = {v:g} left the table's range [{b[0]:g}, {b[-1]:g}] "
                    f"({kind} with extrapolation = 'error')")
    return None


def _multilinear_gradient(bps: list[np.ndarray], vals: np.ndarray, u: np.ndarray,
                          method: float, extrap: float) -> np.ndarray:
    """d y / d u of the linear (or nearest: zero) table at ``u``; NaN where the kernel is."""
    nd = len(bps)
    grad = np.zeros(nd)
    if method == NEAREST:
        return grad
    flat = np.concatenate(bps)
    idx, wts, dws = [], [], []
    start = 0
    for d, b in enumerate(bps):
        i, w = locate(flat, start, b.size, float(u[d]), extrap)
        inside = b[0] <= u[d] <= b[-1]
        idx.append(i)
        wts.append(w)
        dws.append(0.0 if (extrap == CLIP and not inside) else 1.0 / (b[i + 1] - b[i]))
        start += b.size
    if any(w != w for w in wts):
        return np.full(nd, np.nan)
    for corner in itertools.product((0, 1), repeat=nd):
        f = vals[tuple(i + c for i, c in zip(idx, corner, strict=True))]
        for d in range(nd):
            g = f
            for e in range(nd):
                c, w = corner[e], wts[e]
                if e == d:
                    g *= dws[e] if c else -dws[e]
                else:
                    g *= w if c else 1.0 - w
            grad[d] += g
    return grad


class LookupTable1D(Block):
    """``y = f(u)``: a 1-D lookup table (linear, nearest or cubic).

    Cubic is Hermite with ``numpy.gradient`` slopes. Outside the breakpoints: clip,
    extrapolate linearly or fail (``error``).

    Data inline (``breakpoints``, ``values``) or from ``file`` (CSV of two columns, or .npz
    with ``breakpoints`` and ``values``) beside the diagram.
    """

    scalar_kernel = True
    param_layout = TABLE1_PARAMS
    #: Parameters the catalogue (:mod:`blocksim.files.catalogue`) builds its port table with.
    catalogue_example: ClassVar[dict[str, Any]] = {"breakpoints": [0.0, 1.0],
                                                   "values": [0.0, 1.0]}

    def __init__(self, breakpoints: Any = None, values: Any = None, file: str | None = None,
                 method: Method = "linear", extrapolation: Extrapolation = "clip",
                 unit_in: str | None = None, unit_out: str | None = None):
        m, e = _codes("LookupTable1D", method, extrapolation, 1)
        bps, vals = _grid("LookupTable1D", 1, breakpoints, values, file)
        super().__init__(inputs={"u": Port(unit=unit_in)}, outputs={"y": Port(unit=unit_out)},
                         params={"method": m, "extrapolation": e, "breakpoints": bps[0],
                                 "values": vals})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        n = (len(p) - 2) >> 1
        y[0] = interp1(p, P_T1_BP, P_T1_BP + n, n, u[0], p[P_T1_METHOD], p[P_T1_EXTRAP])

    def jacobian(self, t, x, u, p):
        n = (len(p) - 2) >> 1
        bp, f = p[P_T1_BP:P_T1_BP + n], p[P_T1_BP + n:]
        method, extrap = p[P_T1_METHOD], p[P_T1_EXTRAP]
        if method != CUBIC:
            g = _multilinear_gradient([bp], f, u, method, extrap)
            return {"dy_du": g.reshape(1, 1)}
        i, w = locate(p, P_T1_BP, n, float(u[0]), extrap)
        if w != w:
            return {"dy_du": np.full((1, 1), np.nan)}
        if extrap == CLIP and not bp[0] <= u[0] <= bp[-1]:
            return {"dy_du": np.zeros((1, 1))}
        return {"dy_du": np.array([[hermite_slope(p, P_T1_BP, P_T1_BP + n, n, i, w)]])}

    def explain(self, t, x, u, p):
        if p[P_T1_EXTRAP] != ERROR:
            return None
        n = (len(p) - 2) >> 1
        return _range_note("LookupTable1D", [p[P_T1_BP:P_T1_BP + n]], u, ["u"])


def _bilinear(p, i, j, wi, wj, f0, n2):
    return ((1.0 - wi) * ((1.0 - wj) * p[f0 + i * n2 + j] + wj * p[f0 + i * n2 + j + 1])
            + wi * ((1.0 - wj) * p[f0 + (i + 1) * n2 + j] + wj * p[f0 + (i + 1) * n2 + j + 1]))


class LookupTable2D(Block):
    """``y = f(u1, u2)``: a 2-D lookup table on a rectilinear grid (bilinear or nearest).

    Outside the grid: clip, extrapolate linearly or fail (``error``).

    ``values[i][j]`` is the value at ``(breakpoints1[i], breakpoints2[j])``. From ``file``:
    CSV whose first row holds ``breakpoints2`` (first cell ignored) and first column
    ``breakpoints1``, or .npz with ``breakpoints1``, ``breakpoints2`` and ``values``.
    """

    scalar_kernel = True
    param_layout = TABLE2_PARAMS
    catalogue_example: ClassVar[dict[str, Any]] = {
        "breakpoints1": [0.0, 1.0], "breakpoints2": [0.0, 1.0], "values": [[0, 1], [1, 2]]}

    def __init__(self, breakpoints1: Any = None, breakpoints2: Any = None, values: Any = None,
                 file: str | None = None, method: Method = "linear",
                 extrapolation: Extrapolation = "clip", unit_in1: str | None = None,
                 unit_in2: str | None = None, unit_out: str | None = None):
        m, e = _codes("LookupTable2D", method, extrapolation, 2)
        inline = None if breakpoints1 is None and breakpoints2 is None else [
            breakpoints1, breakpoints2]
        if inline is not None and (breakpoints1 is None or breakpoints2 is None):
            raise DiagramError("LookupTable2D: give both breakpoints1 and breakpoints2")
        bps, vals = _grid("LookupTable2D", 2, inline, values, file)
        self._grid = bps
        super().__init__(inputs={"u1": Port(unit=unit_in1), "u2": Port(unit=unit_in2)},
                         outputs={"y": Port(unit=unit_out)},
                         params={"method": m, "extrapolation": e,
                                 "shape": [float(b.size) for b in bps],
                                 "breakpoints1": bps[0], "breakpoints2": bps[1],
                                 "values": vals})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        n1 = int(p[P_T2_SHAPE])
        n2 = int(p[P_T2_SHAPE + 1])
        extrap = p[P_T2_EXTRAP]
        i, wi = locate(p, P_T2_BP, n1, u[0], extrap)
        j, wj = locate(p, P_T2_BP + n1, n2, u[1], extrap)
        if p[P_T2_METHOD] == NEAREST:
            wi = nearest_weight(wi)
            wj = nearest_weight(wj)
        y[0] = _bilinear(p, i, j, wi, wj, P_T2_BP + n1 + n2, n2)

    def _unpack(self, p: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        n1, n2 = int(p[P_T2_SHAPE]), int(p[P_T2_SHAPE + 1])
        b = P_T2_BP
        return [p[b:b + n1], p[b + n1:b + n1 + n2]], p[b + n1 + n2:].reshape(n1, n2)

    def jacobian(self, t, x, u, p):
        bps, vals = self._unpack(p)
        g = _multilinear_gradient(bps, vals, u, p[P_T2_METHOD], p[P_T2_EXTRAP])
        return {"dy_du": g.reshape(1, 2)}

    def explain(self, t, x, u, p):
        if p[P_T2_EXTRAP] != ERROR:
            return None
        return _range_note("LookupTable2D", self._unpack(p)[0], u, ["u1", "u2"])


class LookupTableND(Block):
    """``y = f(u[0], ..., u[N-1])``: an N-D lookup table on a rectilinear grid.

    Multilinear or nearest over the 2^N corners of the cell; outside the grid: clip,
    extrapolate linearly or fail (``error``).

    ``breakpoints`` is a list of N lists, ``values`` nested N deep; from ``file``: .npz with
    ``breakpoints1`` ... ``breakpointsN`` and ``values`` (shape ``(n1, ..., nN)``), with
    ``ndim`` the number of inputs.
    """

    scalar_kernel = True
    param_layout = TABLEND_PARAMS
    catalogue_example: ClassVar[dict[str, Any]] = {
        "breakpoints": [[0.0, 1.0]] * 3, "values": [[[0, 1], [1, 2]], [[1, 2], [2, 3]]]}

    def __init__(self, breakpoints: Any = None, values: Any = None, file: str | None = None,
                 ndim: int | None = None, method: Method = "linear",
                 extrapolation: Extrapolation = "clip", unit_in: str | None = None,
                 unit_out: str | None = None):
        if ndim is None:
            if breakpoints is None:
                raise DiagramError("LookupTableND: with a file, give ndim (the number of "
                                   "inputs)")
            ndim = len(breakpoints)
        if not 1 <= ndim <= MAX_TABLE_DIMS:
            raise DiagramError(f"LookupTableND: ndim must be 1 to {MAX_TABLE_DIMS}, got {ndim}")
        m, e = _codes("LookupTableND", method, extrapolation, ndim)
        bps, vals = _grid("LookupTableND", ndim, breakpoints if ndim > 1 or breakpoints is None
                          else breakpoints[0], values, file)
        self._shape = vals.shape
        shp = () if ndim == 1 else (ndim,)
        super().__init__(inputs={"u": Port(shp, unit=unit_in)},
                         outputs={"y": Port(unit=unit_out)},
                         params={"method": m, "extrapolation": e, "ndim": float(ndim),
                                 "shape": [float(b.size) for b in bps],
                                 "breakpoints": np.concatenate(bps), "values": vals})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        nd = int(p[P_TN_NDIM])
        extrap = p[P_TN_EXTRAP]
        nearest = p[P_TN_METHOD] == NEAREST
        f0 = P_TN_SHAPE + nd
        for d in range(nd):
            f0 += int(p[P_TN_SHAPE + d])
        acc = 0.0
        for c in range(1 << nd):
            wgt = 1.0
            flat = 0
            b0 = P_TN_SHAPE + nd
            for d in range(nd):
                n = int(p[P_TN_SHAPE + d])
                i, w = locate(p, b0, n, u[d], extrap)
                if nearest:
                    w = nearest_weight(w)
                if (c >> d) & 1:
                    wgt *= w
                    i += 1
                else:
                    wgt *= 1.0 - w
                flat = flat * n + i
                b0 += n
            acc += wgt * p[f0 + flat]
        y[0] = acc

    def _unpack(self, p: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        nd = int(p[P_TN_NDIM])
        sizes = [int(v) for v in p[P_TN_SHAPE:P_TN_SHAPE + nd]]
        k = P_TN_SHAPE + nd
        bps = []
        for n in sizes:
            bps.append(p[k:k + n])
            k += n
        return bps, p[k:].reshape(sizes)

    def jacobian(self, t, x, u, p):
        bps, vals = self._unpack(p)
        g = _multilinear_gradient(bps, vals, u, p[P_TN_METHOD], p[P_TN_EXTRAP])
        return {"dy_du": g.reshape(1, len(bps))}

    def explain(self, t, x, u, p):
        if p[P_TN_EXTRAP] != ERROR:
            return None
        bps = self._unpack(p)[0]
        return _range_note("LookupTableND", bps, u, [f"u[{d}]" for d in range(len(bps))])


__all__ = ["LINEAR", "LookupTable1D", "LookupTable2D", "LookupTableND", "MAX_TABLE_DIMS"]
