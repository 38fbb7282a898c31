"""The Expression block: output(s) given by safe expressions of ``t``, inputs and parameters."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from blocksim.expr import ExpressionError, Vector, compile_function, translate
from blocksim.model.block import Block
from blocksim.model.params import ParamLayout, PortLayout
from blocksim.model.ports import Port


def _param_value(name: str, v: Any) -> np.ndarray:
    """A parameter of an Expression: a number (a scalar) or a flat list of numbers (a vector)."""
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ExpressionError(f"Expression: parameter {name!r} must be a number or a list of "
                              f"numbers, got {v!r:.60}") from None
    if a.ndim > 1 or (a.ndim == 1 and a.size == 0):
        raise ExpressionError(f"Expression: parameter {name!r} must be a number or a non-empty "
                              f"flat list of numbers, got shape {a.shape}")
    return a


class Expression(Block):
    """``y = expr(t, inputs, params)``; a list of expressions gives a vector output.

    Example: ``Expression("0.02*sin(w*t)", params={"w": 0.04})``, or a kinematic bicycle
    ``Expression(["v*cos(q[2])", "v*sin(q[2])", "v/L*tan(gamma)"],
    inputs={"q": 3, "v": 1, "gamma": 1}, params={"L": 1.0})``, or a table
    ``Expression("interp(t, ts, ys)", params={"ts": [0, 1, 2], "ys": [0, 1, 0]})``.
    Each expression is one number; vector inputs and parameters (lists) are indexed
    (``q[2]``, ``tab[k]``) or used as the tables of ``interp``. The expressions go through
    the whitelisted grammar of :mod:`blocksim.expr`; nothing is evaluated with ``eval``.

    The kernel is scalar arithmetic over ``u`` and ``p`` (indexed at constant positions from
    the block's :class:`~blocksim.model.params.ParamLayout` and
    :class:`~blocksim.model.params.PortLayout`), so it runs on the plain path as lists of
    floats and is compiled by the fast path, with vector inputs or not.
    """

    def __init__(self, expr: str | list[str], inputs: Mapping[str, Any] | None = None,
                 params: Mapping[str, float | Sequence[float]] | None = None,
                 unit: str | None = None):
        exprs = [expr] if isinstance(expr, str) else list(expr)
        ins = {k: (v if isinstance(v, Port) else Port(() if v in (None, 1) else (
            (v,) if isinstance(v, int) else tuple(v)))) for k, v in (inputs or {}).items()}
        values = {k: _param_value(k, v) for k, v in (params or {}).items()}
        for k in values:
            if k in ins or k == "t":
                raise ExpressionError(f"Expression: parameter {k!r} has the name of "
                                      f"{'the time' if k == 't' else 'an input'}")
        out_shape = () if isinstance(expr, str) else (len(exprs),)
        # The layouts of p and u, for this instance: the kernel's offsets come from them.
        self.param_layout = ParamLayout(**{k: v.shape for k, v in values.items()})
        self.input_layout = PortLayout(**{k: port.shape for k, port in ins.items()})
        super().__init__(inputs=ins, outputs={"y": Port(out_shape, unit=unit)},
                         params=values)
        names: dict[str, str] = {"t": "t"}
        vectors: dict[str, Vector] = {}
        for name, port in ins.items():
            k = self.input_layout.offset(name)
            if port.size == 1:
                names[name] = f"u[{k}]"
            else:
                vectors[name] = Vector("u", k, port.size)
        for name, v in values.items():
            j = self.param_layout.offset(name)
            if v.ndim == 0:
                names[name] = f"p[{j}]"
            else:
                vectors[name] = Vector("p", j, v.size, tuple(v.tolist()))
        body = ", ".join(translate(e, names, "Expression", vectors) for e in exprs)
        # Every expression is a number: the body is scalar arithmetic, compiled against the
        # math module and fed Python lists by the plain path (Block.scalar_kernel).
        self.scalar_kernel = True
        fn = compile_function(["t", "x", "u", "p"], f"({body},)", "expression", scalar=True)
        # The source compile_function wrote, for the plain path's inliner
        # (blocksim.backends.inline_kernels): a function made by exec has no source file to
        # read it back from.
        fn.__inline_source__ = f"def expression(t, x, u, p):\n    return ({body},)\n"
        self._fn = fn
        self.body = body
        self.exprs = exprs
        if not ins:
            # An expression of t alone: its output does not read anything.
            self.output_ports["y"] = Port(out_shape, unit=unit, reads=())

    def output_function(self):
        return self._fn  # returns a tuple of floats
