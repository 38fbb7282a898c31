"""The continuous part of the state: what the adaptive solvers integrate and measure.

A hybrid diagram's state vector ``X`` holds its continuous states, the discrete states of
its discrete blocks (and sampled subsystems) and the held outputs. The last two have zero
derivative between sample hits: handed to scipy's solvers they would dilute the RMS error
norm (``norm(err) / sqrt(n)``: a 1-state plant beside a 100-tap discrete filter would be
integrated about 10 times looser than asked, and the step sizes would change whenever a
discrete block is added). So the adaptive solvers see only the continuous states
(:attr:`blocksim.plan.layout.Layout.continuous_index`); the rest of ``X`` is held in the
right-hand side's closure, constant within a piece (it changes only at sample hits, which
end pieces, and at event resets, which restart the solver).

A diagram whose states are all continuous (or all discrete) gets :data:`WHOLE`: the
identity, so that its runs are bit for bit what they were.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np


class ContinuousPart:
    """Maps between the full state ``X`` and the solver's vector ``X[index]``;
    ``index=None``: the identity (every state is the solver's)."""

    def __init__(self, index: np.ndarray | None):
        self.index = None if index is None else np.asarray(index, dtype=np.int64)

    def part(self, X: np.ndarray) -> np.ndarray:
        """The solver's vector of the full state ``X`` (``X`` itself for the identity)."""
        return X if self.index is None else X[self.index]

    def full(self, y: np.ndarray, X: np.ndarray) -> np.ndarray:
        """The full state: ``X`` (the held rest) with the solver's vector ``y`` put in; a
        new array (``y`` itself for the identity)."""
        if self.index is None:
            return y
        out = np.array(X, dtype=float)
        out[self.index] = y
        return out

    def dense(self, interp: Callable[[float], np.ndarray],
              X: np.ndarray) -> Callable[[float], np.ndarray]:
        """The solver's dense output ``interp`` as full states (the rest held from ``X``)."""
        if self.index is None:
            return interp
        return lambda t: self.full(np.asarray(interp(t)), X)

    def wrap(self, fun: Callable[[float, np.ndarray], np.ndarray],
             X: np.ndarray) -> Callable[[float, np.ndarray], np.ndarray]:
        """``fun(t, X)`` (full state and derivative) as ``f(t, y)`` on the solver's vector,
        the rest of the state held at its values in ``X``."""
        if self.index is None:
            return fun
        idx = self.index
        work = np.array(X, dtype=float)

        def f(t: float, y: np.ndarray) -> np.ndarray:
            work[idx] = y
            return fun(t, work)[idx]
        return f

    def jac(self, opts: Mapping[str, Any], X: np.ndarray) -> dict[str, Any]:
        """The implicit solvers' Jacobian options (``jac``, ``jac_sparsity``) restricted to
        the solver's vector (the rest held at its values in ``X``)."""
        if self.index is None or not opts:
            return dict(opts)
        idx, full = self.index, self.full
        out: dict[str, Any] = {}
        for key, v in opts.items():
            if key == "jac" and callable(v):
                def jac(t: float, y: np.ndarray, _v=v) -> Any:
                    return _v(t, full(y, X))[idx][:, idx]
                out[key] = jac
            elif key in ("jac", "jac_sparsity") and v is not None:
                out[key] = v[idx][:, idx]
            else:
                out[key] = v
        return out


#: The identity: every state is the solver's.
WHOLE = ContinuousPart(None)


def continuous_part(index: np.ndarray | None) -> ContinuousPart:
    """The :class:`ContinuousPart` of a layout's ``continuous_index`` (``None``: WHOLE)."""
    return WHOLE if index is None else ContinuousPart(index)


__all__ = ["WHOLE", "ContinuousPart", "continuous_part"]
