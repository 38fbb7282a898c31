"""A run's values, apart from the model: parameter vector, initial state.

A compiled model holds the diagram's structure and its default values; a
:class:`RunContext` holds what one run uses. Building a context copies the defaults and
applies the run's overrides by name; the model is never written, so runs of one model with
different values may run side by side.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from blocksim.errors import DiagramError, suggest


@dataclass(frozen=True)
class RunContext:
    """The values of one run: ``P`` (parameter vector) and ``x0`` (initial state), read-only."""

    P: np.ndarray
    x0: np.ndarray

    def __post_init__(self) -> None:
        for a in (self.P, self.x0):
            a.setflags(write=False)


def check_rate_param(where: str, rate_params: Collection[str], name: str) -> None:
    """Refuse a run-time value for ``name`` when it is a block's sample period
    (:attr:`blocksim.model.block.Block.rate_params`): the rate is structural.

    Raises:
        DiagramError: naming the parameter and saying to set the sample time in the file.
    """
    if name in rate_params:
        block = name.rpartition(".")[0]
        raise DiagramError(
            f"{where}: parameter {name!r} is the sample time of block '{block}' and cannot be "
            f"set at run time (the kernel would see the new value but the block would keep its "
            f"rate): set the sample time in the diagram file, for example through a diagram "
            f"parameter ({name.rpartition('.')[2]} = \"${{Ts}}\" in the block, then "
            f"--set Ts=...), which changes both")


def assign_param(where: str, param_slices: Mapping[str, tuple[slice, tuple[int, ...]]],
                 P: np.ndarray, name: str, value: Any, rate_params: Collection[str] = ()) -> None:
    """Write parameter ``name`` (``"block.param"``) into the vector ``P``, checking its size.

    ``rate_params``: the names that are sample periods (refused, :func:`check_rate_param`).

    Raises:
        DiagramError: an unknown name (with suggestions), a sample period, or a value of the
            wrong size.
    """
    if name not in param_slices:
        raise DiagramError(f"{where}: unknown parameter {name!r}" + suggest(name, param_slices))
    check_rate_param(where, rate_params, name)
    sl, shape = param_slices[name]
    v = np.asarray(value, dtype=float)
    if v.size != sl.stop - sl.start:
        raise DiagramError(f"{where}: parameter {name!r} has shape {shape}, got {v.shape}")
    P[sl] = v.reshape(-1)


def input_param(where: str, inputs: Mapping[str, int], name: str) -> str:
    """The parameter holding the constant value of top-level exposed input ``name``."""
    if name not in inputs:
        raise DiagramError(f"{where}: unknown input {name!r}" + suggest(name, inputs))
    return f"{name}.value"


def initial_state(where: str, x0: np.ndarray, state_slices: Mapping[str, slice],
                  overrides: Mapping[str, Sequence[float]] | Sequence[float] | np.ndarray | None
                  ) -> np.ndarray:
    """A new initial-state vector: ``x0`` with per-block overrides ``{"block": [...]}``, or
    a full vector (an array, list or tuple of ``x0.size`` numbers)."""
    if overrides is not None and not isinstance(overrides, Mapping):
        if isinstance(overrides, (str, bytes)):
            raise DiagramError(f"{where}: x0 must be a vector of {x0.size} numbers or a "
                               f"mapping {{block: values}}, got the text {overrides!r}")
        X0 = _numbers(where, "x0", overrides).copy()
        if X0.size != x0.size:
            raise DiagramError(f"{where}: x0 has {X0.size} elements, the model has "
                               f"{x0.size} states")
        return X0
    x = np.array(x0, dtype=float)
    for blk, val in (overrides or {}).items():
        if blk not in state_slices:
            raise DiagramError(f"{where}: no stateful block {blk!r}" + suggest(blk,
                                                                                 state_slices))
        sl = state_slices[blk]
        v = _numbers(where, f"x0 of block {blk!r}", val)
        if v.size != sl.stop - sl.start:
            raise DiagramError(f"{where}: block {blk!r} has {sl.stop - sl.start} states, "
                               f"initial state given has {v.size}")
        x[sl] = v
    return x


def _numbers(where: str, what: str, value: object) -> np.ndarray:
    """``value`` as a flat float array, or a DiagramError naming ``what``."""
    if isinstance(value, (str, bytes)):
        raise DiagramError(f"{where}: {what} must be numbers, got the text {value!r}")
    try:
        return np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as e:
        raise DiagramError(f"{where}: {what} must be numbers, got {type(value).__name__}: "
                           f"{e}") from None


__all__ = ["RunContext", "assign_param", "check_rate_param", "initial_state", "input_param"]
