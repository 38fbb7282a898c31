"""Evaluating one block alone: flat state, input and parameter vectors, and the block's
output and derivative functions called with them, checked against the declared sizes."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from blocksim.errors import suggest
from blocksim.model.block import Block
from blocksim.model.ports import Port

ArrayLike = Any
#: Input values: ``{"port": value}`` (missing ports are zero) or one flat vector.
Inputs = Mapping[str, ArrayLike] | Sequence[float] | np.ndarray | None
#: Parameter values: ``{"param": value}`` overrides or one flat vector.
Params = Mapping[str, ArrayLike] | Sequence[float] | np.ndarray | None


def block_name(block: Block) -> str:
    """The name the harness's messages give the block (its registered type name)."""
    return getattr(block, "type_name", type(block).__name__)


def fmt(v: np.ndarray) -> str:
    """A short one-line rendering of a vector for the harness's messages."""
    return np.array2string(np.asarray(v), precision=6, max_line_width=200, threshold=12)


def state_vector(block: Block, x: ArrayLike | None = None) -> np.ndarray:
    """``x`` as the flat float64 state the block's functions receive (default ``block.x0``)."""
    if x is None:
        return np.array(block.x0, dtype=float).reshape(-1)
    v = np.array(x, dtype=float).reshape(-1)
    if v.size != block.n_states:
        raise ValueError(f"{block_name(block)}: x has {v.size} elements, the block has "
                         f"{block.n_states} states")
    return v


def input_vector(block: Block, u: Inputs = None) -> np.ndarray:
    """``u`` as the flat float64 input vector (ports in declaration order, each flattened).

    ``u`` may be ``None`` (all zero), a mapping ``{"port": value}`` (ports not named are zero;
    a scalar value broadcasts over a port) or one flat vector of ``block.input_size()``.
    """
    n = block.input_size()
    if u is None:
        return np.zeros(n)
    if isinstance(u, Mapping):
        out = np.zeros(n)
        for name, value in u.items():
            if name not in block.input_ports:
                raise ValueError(f"{block_name(block)}: no input port {name!r}"
                                 + suggest(name, block.input_ports))
            out[block.input_slice(name)] = port_value(block, name, block.input_ports[name],
                                                      value)
        return out
    v = np.array(u, dtype=float).reshape(-1)
    if v.size != n:
        raise ValueError(f"{block_name(block)}: u has {v.size} elements, the inputs have {n} "
                         f"({_port_list(block.input_ports)})")
    return v


def param_vector(block: Block, p: Params = None) -> np.ndarray:
    """``p`` as the flat parameter vector: ``None`` (the block's own), overrides or a vector."""
    base = block.param_vector().astype(float)
    if p is None:
        return base
    if isinstance(p, Mapping):
        slices = block.param_slices()
        for name, value in p.items():
            if name not in slices:
                raise ValueError(f"{block_name(block)}: no parameter {name!r}"
                                 + suggest(name, slices))
            sl, shape = slices[name]
            v = np.broadcast_to(np.asarray(value, dtype=float), shape).reshape(-1)
            base[sl] = v
        return base
    v = np.array(p, dtype=float).reshape(-1)
    if v.size != base.size:
        raise ValueError(f"{block_name(block)}: p has {v.size} elements, the block's parameters "
                         f"have {base.size}")
    return v


def port_value(block: Block, name: str, port: Port, value: ArrayLike) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.size == 1:
        return np.full(port.size, float(v.reshape(-1)[0]))
    if v.size != port.size:
        raise ValueError(f"{block_name(block)}: input {name!r} is {_shape_text(port.shape)} "
                         f"({port.size} elements), got {v.size} elements")
    return v.reshape(-1)


def _port_list(ports: Mapping[str, Port]) -> str:
    return ", ".join(f"{k}: {_shape_text(p.shape)}" for k, p in ports.items()) or "none"


def _shape_text(shape: tuple[int, ...]) -> str:
    return "scalar" if shape == () else str(shape)


def _check_not_bare_scalar(block: Block, kind: str, raw: Any, t: float, x: np.ndarray,
                           u: np.ndarray) -> None:
    # The contract is "tuples/arrays out": the compiled plan stores a one-element result as
    # value[0] (the cheapest store from Python), which a bare float cannot do.
    if np.ndim(raw) == 0:
        raise AssertionError(
            f"{block_name(block)}: the {kind} function returned a bare scalar ({raw!r}); return a "
            f"tuple or an array, e.g. (value,), as the engine indexes the result "
            f"(at t={t:g}, x={fmt(x)}, u={fmt(u)})")


def flat_outputs(block: Block, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray
                 ) -> np.ndarray:
    """The block's outputs as one flat vector, checked against the declared total size."""
    raw = block.output_function()(float(t), x, u, p)
    _check_not_bare_scalar(block, "output", raw, t, x, u)
    y = np.asarray(raw, dtype=float).reshape(-1)
    n = block.output_size()
    if y.size != n:
        raise AssertionError(
            f"{block_name(block)}: the output function returned {y.size} element(s), the declared "
            f"outputs ({_port_list(block.output_ports)}) have {n} in total "
            f"(at t={t:g}, x={fmt(x)}, u={fmt(u)})")
    return y


def _no_state(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.zeros(0)


def state_function(block: Block) -> tuple[str, Any]:
    """``("derivative", x' kernel)`` of a continuous block, ``("update", x[k+1] kernel)`` of a
    discrete one (a discrete block's state changes only through its update)."""
    if block.sample_time.is_discrete:
        return "update", block.update_function() or _no_state
    return "derivative", block.derivative_function()


def flat_derivatives(block: Block, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray
                     ) -> np.ndarray:
    """The block's state derivative (a discrete block: its update) as a flat vector, checked
    against ``n_states``."""
    kind, fn = state_function(block)
    raw = fn(float(t), x, u, p)
    _check_not_bare_scalar(block, kind, raw, t, x, u)
    d = np.asarray(raw, dtype=float).reshape(-1)
    if d.size != block.n_states:
        raise AssertionError(
            f"{block_name(block)}: the {kind} function returned {d.size} element(s), the block "
            f"declares {block.n_states} state(s) (at t={t:g}, x={fmt(x)}, u={fmt(u)})")
    return d


def flat_guards(block: Block, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray
                ) -> np.ndarray:
    """The block's guard values as a flat vector, checked against ``n_guards``."""
    d = np.asarray(block.guard_function()(float(t), x, u, p), dtype=float).reshape(-1)
    if d.size != block.n_guards:
        raise AssertionError(
            f"{block_name(block)}: the guard function returned {d.size} element(s), the block "
            f"declares {block.n_guards} guard(s) (at t={t:g}, x={fmt(x)}, u={fmt(u)})")
    return d


def split_outputs(block: Block, y: np.ndarray) -> dict[str, np.ndarray]:
    """Split a flat output vector into ``{"port": array of the declared shape}``."""
    return {name: y[block.output_slice(name)].reshape(port.shape).copy()
            for name, port in block.output_ports.items()}


def evaluate_block(
    block: Block,
    t: float = 0.0,
    x: ArrayLike | None = None,
    u: Inputs = None,
    p: Params = None,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Evaluate one block at fixed ``t``, state, inputs and parameters.

    Args:
        block: the block under test.
        t: time.
        x: state (default ``block.x0``).
        u: inputs, ``{"port": value}`` or one flat vector (default zeros).
        p: parameters, ``{"param": value}`` overrides or one flat vector (default the block's).

    Returns:
        ``(outputs, dx)``: outputs by port name, each an array of the port's declared shape
        (0-d for a scalar port), and the state derivative (length ``n_states``).

    Raises:
        AssertionError: the functions return the wrong number of elements.
        ValueError: the arguments do not fit the block.
    """
    xv, uv, pv = state_vector(block, x), input_vector(block, u), param_vector(block, p)
    y = flat_outputs(block, t, xv.copy(), uv.copy(), pv.copy())
    d = flat_derivatives(block, t, xv.copy(), uv.copy(), pv.copy())
    return split_outputs(block, y), d

